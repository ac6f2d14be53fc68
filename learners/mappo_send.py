"""MAPPO of the sending decision (issue 32): every CAV but the receiver an agent choosing which
detections to send (:class:`trackenv.envs.multiagent_torchrl.SendEnv`).

TorchRL's multi-agent PPO recipe on the ``"agents"`` group: the policy is one network shared by
the agents (:class:`trackenv.policy.send_network.SendNet`, per detection a Bernoulli send
decision; ``log pi`` of an agent's action the sum over its detections), the critic a
centralised ``torchrl.modules.MultiAgentMLP`` (``centralised=True``, shared parameters) on each
agent's pooled detection features (mean and max of the policy's inputs over its real
detections, their count, the frame), ``torchrl.objectives.value.GAE`` on ``("agents",
"reward")`` with per-agent done flags, ``torchrl.objectives.ClipPPOLoss`` with the group's keys
(``("agents", "action")``, ``("agents", "action_log_prob")``, ``("agents", "state_value")``).
The reward is the env's shared team reward: the receiver's tracking reward (``send.reward``,
default ``count``: matched minus unmatched output boxes) minus ``send.byte_price`` per byte.

Each iteration collects ``num_envs`` episodes of ``window`` frames (``frames_per_env``), then
``epochs`` passes of shuffled minibatches. Every ``eval_every`` iterations the deterministic
policy (send where ``logit > 0``) tracks the held-out sequences whole; the kept policy
(``out_dir/best_policy.pt``) is the iteration with the best held-out AMOTA (``protocol``) among
those sending at most ``max_byte_fraction`` of "send all"'s bytes on the held-out part.
Synthetic data: ``num_cavs`` CAVs (``num_cavs - 1`` agents), train seed ``synth_seed``,
held-out ``synth_seed + 1``, test ``synth_test_seed``; V2V4Real: ``data.val_sequences`` of the
train split held out.

Usage::

    python -m learners.mappo_send --config configs/mappo_send_synthetic.yaml [--ship]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule, set_interaction_type
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from learners.common import (
    add_learner_arguments,
    atomic_torch_save,
    check_logger,
    learner_overrides,
    progress,
    reseed_iteration,
    set_fields,
    ship_policy,
)
from learners.pg_common import PPOFields, check_optimisation
from learners.runs import IterationRun
from learners.sets import DataConfig, EvalSet, load_eval_sets
from trackenv.config_io import load_config, to_dict
from trackenv.data import synthetic
from trackenv.envs import functional as core
from trackenv.envs.multiagent_torchrl import SendEnv
from trackenv.envs.send_env import send_data
from trackenv.envs.send_runs import run_sending
from trackenv.envs.sending import SendConfig, send_policy
from trackenv.metrics import evaluate
from trackenv.policy.send_network import (
    OBS_KEYS,
    SendNet,
    SendNetConfig,
    numpy_policy,
    save_send_policy,
    send_actor,
)

__all__ = ["SendPPOConfig", "PooledCritic", "build_agent", "send_sets", "evaluate_sending",
           "run", "main"]

PROTOCOLS = ("reference", "strict")


@dataclass(frozen=True)
class SendPPOConfig(PPOFields):
    """One MAPPO run of the sending policy."""

    data: DataConfig = field(default_factory=DataConfig)
    """Training / held-out / test data (:class:`learners.sets.DataConfig`)."""
    num_cavs: int = 4
    """Synthetic data: CAVs per scenario (the receiver and ``num_cavs - 1`` agents)."""
    send: SendConfig = field(default_factory=lambda: SendConfig(reward="count"))
    """Price, budget and tracking reward (:class:`trackenv.envs.sending.SendConfig`)."""
    net: SendNetConfig = field(default_factory=SendNetConfig)
    """The policy network."""
    window: int = 30
    """Frames per training episode (= ``frames_per_env``)."""
    gamma: float = 0.95
    """GAE discount."""
    lmbda: float = 0.9
    """GAE lambda."""
    max_byte_fraction: float = 0.5
    """The kept iteration sends at most this fraction of "send all"'s held-out bytes."""
    protocol: str = "reference"
    """The held-out AMOTA's protocol."""
    out_dir: str = "runs/mappo_send"
    """Where the run writes (last.pt, best_policy.pt, log, curve)."""

    def __post_init__(self):
        check_logger(self.logger, "SendPPOConfig.logger")
        check_optimisation(self)
        if self.num_cavs < 2 or self.window < 1 or self.frames_per_env != self.window:
            raise ValueError(f"need num_cavs >= 2 and frames_per_env == window >= 1"
                             f" ({self.num_cavs}, {self.frames_per_env}, {self.window})")
        for name in ("gamma", "lmbda", "max_byte_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"SendPPOConfig.{name} must lie in [0, 1]"
                                 f" ({getattr(self, name)})")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"SendPPOConfig.protocol must be one of {PROTOCOLS}"
                             f" ({self.protocol!r})")

    def env_config(self) -> core.EnvConfig:
        return core.EnvConfig(window=self.window)


class PooledCritic(nn.Module):
    """``V (..., A, 1)``: a centralised :class:`~torchrl.modules.MultiAgentMLP` on each agent's
    pooled detection features ``[mean_d u, max_d u, count / D, t / window]`` (``u`` the
    policy's inputs, :meth:`SendNet.features`)."""

    def __init__(self, n_agents: int, window: int, hidden=(64, 64)):
        super().__init__()
        self.window = window
        width = 2 * 4 + 2
        self.mlp = MultiAgentMLP(n_agent_inputs=width, n_agent_outputs=1, n_agents=n_agents,
                                 centralised=True, share_params=True, depth=len(hidden),
                                 num_cells=list(hidden), activation_class=nn.Tanh)

    def forward(self, score, receiver_gap, track_gap, boxes, det_mask, t) -> torch.Tensor:
        u = SendNet.features(score, receiver_gap, track_gap, boxes)  # (..., A, D, 4)
        m = det_mask.unsqueeze(-1).float()
        n = m.sum(-2)
        mean = (u * m).sum(-2) / n.clamp_min(1.0)
        top = torch.where(det_mask.unsqueeze(-1), u, torch.zeros_like(u)).amax(-2)
        x = torch.cat([mean, top, n / det_mask.shape[-1],
                       t.float().unsqueeze(-1) / self.window], -1)
        return self.mlp(x)


def build_agent(config: SendPPOConfig, n_agents: int):
    """``(net, actor, critic)``: the shared policy, its TorchRL actor and the critic module."""
    net = SendNet(config.net)
    keys = [("agents", "observation", k) for k in (*OBS_KEYS, "t")]
    critic = TensorDictModule(PooledCritic(n_agents, config.window, config.value_hidden),
                              in_keys=keys, out_keys=[("agents", "state_value")])
    return net, send_actor(net), critic


def send_sets(config: SendPPOConfig, *, test: bool = False):
    """``(train_set, val_set, test_set)`` as :class:`learners.sets.EvalSet`: V2V4Real through
    :func:`learners.sets.load_eval_sets`, synthetic with ``num_cavs`` CAVs (``test_set`` None
    unless ``test``)."""
    d = config.data
    if d.source == "v2v4real":
        return load_eval_sets(d, test=test)

    def part(seed, sequences, split):
        scen = synthetic.generate(synthetic.SynthConfig.default(
            sequences=sequences, frames=d.synth_frames, cavs=config.num_cavs),
            seed=seed, split=split)
        return EvalSet(core.from_scenario(scen), dict(scen.labels), tuple(scen.seqmap))

    return (part(d.synth_seed, d.synth_sequences, "train"),
            part(d.synth_seed + 1, d.synth_val_sequences, "train"),
            part(d.synth_test_seed, d.synth_test_sequences, "test") if test else None)


def evaluate_sending(es: EvalSet, policy, *, config: core.EnvConfig | None = None,
                     send_config: SendConfig | None = None, sd=None) -> dict[str, float]:
    """AMOTA (fractions; ``reference``, ``strict``) and ``bytes_per_frame`` of whole-sequence
    tracking of ``es`` with the sending ``policy`` (:func:`trackenv.envs.send_runs.run_sending`;
    ``sd``: the :func:`~trackenv.envs.send_env.send_data` of ``es`` made once)."""
    cfg = dataclasses.replace(config or core.EnvConfig(), window=None)
    sd = send_data(es.data, cfg) if sd is None else sd
    result = run_sending(sd, policy, config=cfg, send_config=send_config)
    out = {p: float(evaluate(result.tables, es.labels, list(es.seqmap), protocol=p)["AMOTA"])
           for p in PROTOCOLS}
    return {**out, "bytes_per_frame": result.bytes_per_frame, "dropped": result.dropped}


def _loss(actor, critic, config: SendPPOConfig) -> ClipPPOLoss:
    loss = ClipPPOLoss(actor, critic, clip_epsilon=config.clip_epsilon,
                       entropy_bonus=config.entropy_coef > 0,
                       entropy_coeff=config.entropy_coef if config.entropy_coef > 0 else None,
                       critic_coeff=config.critic_coef, loss_critic_type="l2",
                       normalize_advantage=True)
    loss.set_keys(reward=("agents", "reward"), action=("agents", "action"),
                  sample_log_prob=("agents", "action_log_prob"),
                  value=("agents", "state_value"), done=("agents", "done"),
                  terminated=("agents", "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=config.gamma, lmbda=config.lmbda)
    return loss


def ppo_update(batch, loss: ClipPPOLoss, optimizer, config: SendPPOConfig,
               iteration: int) -> dict:
    """GAE advantages, then ``epochs`` passes of minibatch ClipPPOLoss steps (``minibatch``
    frames of ``B x T``)."""
    with torch.no_grad():
        loss.value_estimator(batch, params=loss.critic_network_params,
                             target_params=loss.target_critic_network_params)
    flat = batch.reshape(-1)
    gen = torch.Generator().manual_seed(int(config.seed) * 100_003 + iteration)
    params = [p for g in optimizer.param_groups for p in g["params"]]
    stats: dict[str, list[float]] = {}
    for _ in range(config.epochs):
        perm = torch.randperm(flat.shape[0], generator=gen)
        for lo in range(0, flat.shape[0], config.minibatch):
            out = loss(flat[perm[lo:lo + config.minibatch]])
            total = sum(v for k, v in out.items() if k.startswith("loss_"))
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            optimizer.step()
            for k in ("loss_objective", "loss_critic", "kl_approx", "clip_fraction"):
                if k in out.keys():
                    stats.setdefault(k, []).append(float(out[k].detach().mean()))
    return {k: float(np.mean(v)) for k, v in stats.items()}


def _save(path, net: SendNet, config: SendPPOConfig, iteration: int) -> None:
    atomic_torch_save(save_send_policy(None, net, extra={
        "iteration": iteration, "send": to_dict(config.send), "num_cavs": config.num_cavs}),
        path)


def _iteration_record(i: int, batch, stats: dict, env_steps: int) -> dict:
    info = batch["next", "agents", "info"]
    return {"iteration": i, "env_steps": env_steps,
            "team_reward": float(info["team_reward"].mean()),
            "bytes": float(info["bytes"].mean()), **stats}


def _held_out(rec: dict, val: EvalSet, val_sd, net, config, send_all_bytes: float) -> bool:
    """Evaluate into ``rec``; whether the iteration may be kept (within the byte fraction)."""
    m = evaluate_sending(val, numpy_policy(net.eval()), config=config.env_config(),
                         send_config=config.send, sd=val_sd)
    net.train()
    rec.update({f"val_{k}": v for k, v in m.items()})
    return m["bytes_per_frame"] <= config.max_byte_fraction * send_all_bytes


def run(config: SendPPOConfig, *, resume: bool = False, iterations: int | None = None,
        sets=None, log=print, ship: bool = False) -> dict:
    """Train (module docstring); writes ``out_dir/{last.pt, best_policy.pt, last_policy.pt,
    log.json, log.csv, curve.png}``. ``sets``: ``(train, val)`` EvalSets (default
    :func:`send_sets`)."""
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train, val = sets if sets is not None else send_sets(config)[:2]
    torch.manual_seed(config.seed)
    env = SendEnv(batch_size=[config.num_envs], data=train.data, config=config.env_config(),
                  send_config=config.send, seed=config.seed)
    net, actor, critic = build_agent(config, env.n_agents)
    identity = {"learner": "mappo_send", "network": to_dict(net.config)}
    state = IterationRun(config, out, net=net, value=critic, identity=identity, resume=resume,
                         log=log)
    val_sd = send_data(val.data, dataclasses.replace(config.env_config(), window=None))
    send_all = evaluate_sending(val, send_policy("all"), sd=val_sd, config=config.env_config())
    key = f"val_{config.protocol}"
    loss = _loss(actor, critic, config)
    n_iter = config.iterations if iterations is None else iterations
    bar = iter(progress(range(max(n_iter - state.first + 1, 0)), desc="mappo_send",
                        enabled=config.progress))
    t0 = time.perf_counter()
    for i in range(state.first, n_iter + 1):
        reseed_iteration(env, config.seed, i, rng=state.payload and state.payload["rng"]
                         if i == state.first else None)
        with torch.no_grad(), set_interaction_type(ExplorationType.RANDOM):
            batch = env.rollout(config.frames_per_env, actor, break_when_any_done=False)
        stats = ppo_update(batch, loss, state.optimizer, config, i)
        state.env_steps += batch.numel()
        rec = _iteration_record(i, batch, stats, state.env_steps)
        if i % config.eval_every == 0 or i == n_iter:
            within = _held_out(rec, val, val_sd, net, config, send_all["bytes_per_frame"])
            if within and rec[key] > state.best["amota"]:
                state.best = {"iteration": i, "amota": rec[key]}
                _save(out / "best_policy.pt", net, config, i)
        state.wall += time.perf_counter() - t0
        t0 = time.perf_counter()
        rec["seconds"] = state.wall
        state.end_iteration(i, rec, title=f"mappo_send ({config.data.source})",
                            panels=(("team_reward",), ("bytes",),
                                    ("val_reference", "val_strict"),
                                    ("kl_approx", "clip_fraction")))
        log(f"iteration {i}: team reward {rec['team_reward']:.3f}, bytes {rec['bytes']:.1f}"
            + (f", val {config.protocol} AMOTA {100 * rec[key]:.2f} %, val bytes/frame"
               f" {rec['val_bytes_per_frame']:.0f} (send all {send_all['bytes_per_frame']:.0f})"
               if key in rec else ""))
        next(bar, None)
    _save(out / "last_policy.pt", net, config, n_iter)
    state.runlog.close()
    if math.isfinite(state.best["amota"]):
        ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log,
                    extra={"env_steps": state.env_steps, "wall_seconds": state.wall})
    return {**state.summary(), "send_all": send_all}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learners.mappo_send")
    add_learner_arguments(parser, "SendPPOConfig")
    parser.add_argument("--iterations", type=int, default=None, help="override iterations")
    args = parser.parse_args(argv)
    try:
        config = set_fields(load_config(args.config, SendPPOConfig), args.set)
        config = dataclasses.replace(config, **learner_overrides(args))
        summary = run(config, resume=args.resume, iterations=args.iterations, ship=args.ship)
        print(f"best iteration {summary['best']['iteration']}: val {config.protocol} AMOTA "
              f"{100 * summary['best']['amota']:.2f} %; {summary['env_steps']} env steps, "
              f"{summary['wall']:.0f} s; outputs in {summary['out_dir']}")
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
