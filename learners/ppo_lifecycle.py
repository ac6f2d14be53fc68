"""PPO of the track life cycle (issue 19) with per-track credit.

The env runs with ``EnvConfig(track_actions=True)`` behind the strict tracker of a run config
(``tracker:`` preset, overrides, existence checkpoint; ``configs/ppo_lifecycle_*.yaml``): each
live track slot gets an action ``[score residual, terminate, confirm]``
(:mod:`trackenv.policy.lifecycle_network`; the covariance residuals stay 0) and, in the next
observation, its own reward ``track_reward (B, M)`` where ``track_scored``: ``+p`` for a true
positive, ``-p`` for a false positive of the track's output this frame (``p`` its output score;
strict-protocol matching), 0 when terminated.

Credit, per slot, in two parts (:meth:`TrackActionDistribution.log_prob_parts`). What acts on
this frame's output only (the score residual, confirm) is credited one step:

    A_now = norm(r' - V_now(s))     over the scored slots not terminated (0 elsewhere)

with ``r'`` the log score ``y log p + (1 - y) log(1 - p)`` of the output (``y = track_true``,
``p = |r|``; ``score_reward: log``, a proper scoring rule: the env's ``+-p`` is largest at
``p`` in {0, 1} and would flatten the ranking AMOTA reads) or ``r`` itself (``signed``).

The terminate decision acts on the track's future: it is credited with the track's own
discounted return, followed by its id through the window (``gamma``; a terminated track's
return is 0; bootstrapped with ``V_term`` of the next observation at the window's end):

    G_t = r_t + gamma * G_{t+1}(same track),  A_term = norm(G - V_term(s))   over live slots

with ``r`` the env's ``+-p`` (``term_reward: signed``) or the box count (``count``: +1 for a
true positive output, ``track_true``, -1 for a false one, 0 otherwise). The count is what
strict AMOTA weighs: a track's box counts at every threshold its mean score passes, however
low that score, so a low-scored false track costs a full false positive at the high recall
levels, which ``+-p`` discounts to almost nothing (docs/notes/lcppo.md).

``norm``: minus the mean, over the std, of the batch's credited slots; the first ``burn_in``
frames of each episode (a fresh tracker's young tracks) are not credited. ``V = (V_now,
V_term)`` is a per-slot critic (:class:`TrackValueNet`, an MLP on the policy's standardised
inputs) fitted to ``(r', G)`` by squared error. The update is PPO's clipped surrogate per
part, with the per-slot ratios ``rho = exp(log pi(a | s) - log pi_old(a | s))`` of that part:

    L = -sum_parts mean_credited min(rho A, clip(rho, 1 - eps, 1 + eps) A)
        - entropy_coef * mean_live H(pi) + critic_coef * mean_credited (V - target)^2

for ``epochs`` passes of shuffled minibatches of ``minibatch`` frames. The policy starts as the
pass-through (the tracker as configured: PPO starts from the shipped existence model); held-out
AMOTA (``protocol``, ``eval_every``) picks the policy kept in ``out_dir/best_policy.pt``
(:func:`trackenv.policy.lifecycle_network.load_lifecycle_policy` reads it; the last iteration's in
``last_policy.pt``). ``--report`` evaluates both and the pass-through tracker on the test part
(``strict``, ``reference``).

Usage::

    python -m learners.ppo_lifecycle --config configs/ppo_lifecycle_synthetic.yaml [--resume]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn

from learners.checks import check_count, check_optimisation
from learners.common import (
    add_learner_arguments,
    atomic_torch_save,
    atomic_write_text,
    check_logger,
    learner_overrides,
    log_warnings,
    progress,
    reseed_iteration,
    set_fields,
    ship_policy,
)
from learners.pg_common import PPOFields, masked_mean, masked_standardise
from learners.ray_collect import make_collector
from learners.runs import IterationRun
from learners.sets import DataConfig, EvalSet, TrackerSpec, load_eval_sets
from trackenv.config_io import load_config, to_dict
from trackenv.envs import functional as core
from trackenv.metrics import evaluate
from trackenv.policy.lifecycle_network import (
    MAX_TRACK_SCORE_SCALE,
    LifecycleActor,
    LifecycleNet,
    LifecycleNetConfig,
    load_lifecycle_policy,
    save_lifecycle_policy,
)
from trackenv.tracker.existence_model import EXISTENCE_FEATURES, load_existence

__all__ = ["LifecycleConfig", "TrackValueNet", "build_agent", "track_returns", "track_advantage",
           "ppo_update",
           "evaluate_lifecycle", "run", "report", "main"]

PROTOCOLS = ("strict", "reference")
SCORE_REWARDS = ("signed", "log")
TERM_REWARDS = ("signed", "count")
_P_EPS = 1e-4  # p clamped to [eps, 1 - eps] in the log score


@dataclass(frozen=True)
class LifecycleConfig(PPOFields):
    """One PPO run of the life-cycle policy."""

    data: DataConfig = field(default_factory=DataConfig)
    """Training / held-out / test data (:class:`learners.sets.DataConfig`)."""
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    """The tracker behind the env (preset, overrides, existence checkpoint)."""
    net: LifecycleNetConfig = field(default_factory=LifecycleNetConfig)
    """The policy network and its initial law."""
    track_score_scale: float = 4.0
    """``EnvConfig.track_score_scale``: score residual = this x action (logit units)."""
    window: int = 10
    """Frames per training episode."""
    burn_in: int = 0
    """Frames at each episode's start that are tracked but not credited: an episode starts a
    fresh tracker, whose young tracks the evaluation's whole sequences do not have."""
    score_reward: str = "log"
    """The reward of the score residual and confirm (what acts on this frame only): ``signed``
    (the env's ``+p`` / ``-p``), or ``log``: the log score ``y log p + (1 - y) log(1 - p)``
    (``y = track_true``, ``p = |r|``), whose expectation is largest at the calibrated ``p``."""
    term_reward: str = "count"
    """The reward summed into the terminate decision's return: ``signed`` (the env's ``+p`` /
    ``-p``) or ``count`` (``+1`` / ``-1`` per true / false positive output, the box counts
    that MOTA adds up at every threshold the track passes, whatever its score)."""
    gamma: float = 0.99
    """Discount of a track's own future rewards in the terminate decision's credit (0: one
    step)."""
    protocol: str = "strict"
    """The held-out AMOTA's evaluation protocol (``strict`` or ``reference``)."""
    out_dir: str = "runs/ppo_lifecycle"
    """Where the run writes (last.pt, best_policy.pt, log, curve)."""

    def __post_init__(self):
        check_logger(self.logger, "LifecycleConfig.logger")
        check_optimisation(self)
        if not (math.isfinite(self.track_score_scale)
                and 0 < self.track_score_scale <= MAX_TRACK_SCORE_SCALE):
            raise ValueError(f"LifecycleConfig.track_score_scale must lie in (0,"
                             f" {MAX_TRACK_SCORE_SCALE:g}] ({self.track_score_scale})")
        if self.num_envs < 1 or self.iterations < 0 or self.window < 1 \
                or self.frames_per_env < 1 or self.frames_per_env % self.window:
            raise ValueError(f"need num_envs >= 1, iterations >= 0, window >= 1 dividing"
                             f" frames_per_env ({self.num_envs}, {self.iterations},"
                             f" {self.window}, {self.frames_per_env})")
        if not 0 <= self.burn_in < self.window:
            raise ValueError(f"LifecycleConfig.burn_in must lie in [0, window) ({self.burn_in},"
                             f" window {self.window})")
        if self.score_reward not in SCORE_REWARDS:
            raise ValueError(f"LifecycleConfig.score_reward must be one of {SCORE_REWARDS}"
                             f" ({self.score_reward!r})")
        if self.term_reward not in TERM_REWARDS:
            raise ValueError(f"LifecycleConfig.term_reward must be one of {TERM_REWARDS}"
                             f" ({self.term_reward!r})")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"LifecycleConfig.gamma must lie in [0, 1] ({self.gamma})")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"LifecycleConfig.protocol must be one of {PROTOCOLS}"
                             f" ({self.protocol!r})")

    def env_config(self, *, track_actions: bool = True) -> core.EnvConfig:
        """The env: the configured tracker, with (or without) the life-cycle actions."""
        return core.EnvConfig(tracker=self.tracker.tracker_config(), window=self.window,
                              track_actions=track_actions,
                              track_score_scale=self.track_score_scale, link_seed=self.seed)


class TrackValueNet(nn.Module):
    """``V(slot) = (V_now, V_term)``: the baselines of a slot's reward and of its return, an
    MLP on :meth:`LifecycleNet.inputs` ``(..., M, F + 1)`` -> ``(..., M, 2)``."""

    def __init__(self, hidden=(64, 64)):
        super().__init__()
        layers: list[nn.Module] = []
        width = len(EXISTENCE_FEATURES) + 1
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        self.mlp = nn.Sequential(*layers, nn.Linear(width, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)


def build_agent(config: LifecycleConfig) -> tuple[LifecycleNet, LifecycleActor, TrackValueNet]:
    """The pass-through policy network (features standardised by the existence checkpoint's
    mean and std where the tracker has one), its actor, and the critic."""
    net = LifecycleNet(config.net)
    if config.tracker.existence:
        params, _ = load_existence(config.tracker.existence)
        n = len(EXISTENCE_FEATURES)
        net.set_standardisation(params[:n], params[n:2 * n])
    return net, LifecycleActor(net), TrackValueNet(config.value_hidden)


def _value_inputs(net: LifecycleNet, td: TensorDictBase) -> torch.Tensor:
    x = net.inputs(td["track_features"], td["track_score"])
    return torch.where(td["track_mask"].unsqueeze(-1), x, 0.0)


def track_returns(batch: TensorDictBase, v_next: torch.Tensor, gamma: float,
                  reward: torch.Tensor | None = None) -> torch.Tensor:
    """``G (B, T, M)``: ``G_t = r_t + gamma * G_{t+1}`` of the same track (matched by
    ``track_track_id`` in the next observation; 0 once it is gone), ``v_next (B, T, M)`` (the
    value of each slot of the next observation) in place of ``G_{t+1}`` where the episode was
    done or the batch ends. ``reward (B, T, M)``: ``r`` (default: the env's
    ``track_reward``)."""
    r = (batch["next", "track_reward"] if reward is None else reward).to(v_next.dtype)
    ids, mask = batch["track_track_id"], batch["track_mask"]
    next_ids, next_mask = batch["next", "track_track_id"], batch["next", "track_mask"]
    cut = batch["next", "done"].reshape(r.shape[:2])
    g = torch.zeros_like(r)
    for t in reversed(range(r.shape[1])):
        last = cut[:, t:t + 1] | (t == r.shape[1] - 1)
        ahead = torch.where(last, v_next[:, t], g[:, min(t + 1, r.shape[1] - 1)])  # (B, M')
        same = ((ids[:, t, :, None] == next_ids[:, t, None, :]) & mask[:, t, :, None]
                & next_mask[:, t, None, :])  # (B, M, M'): at most one match per row
        g[:, t] = r[:, t] + gamma * (same.to(r.dtype) * ahead[:, None, :]).sum(-1)
    return torch.where(mask, g, 0.0)


def track_advantage(batch: TensorDictBase, actor: LifecycleActor, value: TrackValueNet, *,
                    gamma: float, score_reward: str = "log", term_reward: str = "count",
                    burn_in: int = 0) -> None:
    """Write the credit of both parts into ``batch`` (module docstring): ``adv_now``,
    ``credit_now`` (the scored slots not terminated), ``target_now`` (``r`` or its log score,
    ``score_reward``), ``adv_term``, ``credit_term`` (the live slots), ``target_term`` (``G`` of
    ``r`` or, ``term_reward`` ``count``, of +1 / -1 per true / false positive box output),
    and the behaviour policy's ``lp_now``, ``lp_term`` (all ``(B, T, M)``); frames before
    ``burn_in`` of each episode are not credited."""
    r = batch["next", "track_reward"].to(torch.float32)
    live = batch["track_mask"] & (batch["t"] >= burn_in).unsqueeze(-1)
    # the score part of a terminated track does not act: not credited
    credit_now = batch["next", "track_scored"] & live & ~(batch["action", "track"][..., 1] > 0)
    r_now = r
    if score_reward == "log":  # y log p + (1 - y) log(1 - p), y = track_true, p = |r|
        p = r.abs().clamp(_P_EPS, 1.0 - _P_EPS)
        y = batch["next", "track_true"]
        r_now = torch.where(credit_now, torch.where(y, p.log(), (1.0 - p).log()), 0.0)
    with torch.no_grad():
        v = value(_value_inputs(actor.net, batch))
        v_next = value(_value_inputs(actor.net, batch["next"]))[..., 1]
        r_term = r
        if term_reward == "count":  # +1 / -1 per true / false positive box output
            output = batch["next", "track_scored"] & ~(batch["action", "track"][..., 1] > 0)
            r_term = torch.where(batch["next", "track_true"], 1.0,
                                 torch.where(output, -1.0, 0.0))
        g = track_returns(batch, torch.where(batch["next", "track_mask"], v_next, 0.0), gamma,
                          r_term)
        lp_now, lp_term = actor.distribution(batch).log_prob_parts(batch["action", "track"])
    batch.update({"adv_now": masked_standardise(r_now - v[..., 0], credit_now),
                  "credit_now": credit_now, "target_now": r_now,
                  "adv_term": masked_standardise(g - v[..., 1], live), "credit_term": live,
                  "target_term": g, "lp_now": lp_now, "lp_term": lp_term})


def _clipped(log_ratio, adv, credited, eps) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(-mean min(rho A, clip(rho) A), approximate KL, clip fraction)`` over ``credited``."""
    rho = torch.exp(log_ratio.clamp(-20.0, 20.0))
    surrogate = torch.minimum(rho * adv, rho.clamp(1.0 - eps, 1.0 + eps) * adv)
    return (-masked_mean(surrogate, credited), masked_mean(-log_ratio, credited).detach(),
            masked_mean(((rho - 1).abs() > eps).float(), credited).detach())


def _minibatch_loss(mb: TensorDictBase, actor: LifecycleActor, value: TrackValueNet,
                    config: LifecycleConfig) -> dict[str, torch.Tensor]:
    """The clipped surrogates, entropy and critic terms of one minibatch (module docstring)."""
    dist = actor.distribution(mb)
    now, term = dist.log_prob_parts(mb["action", "track"])
    eps = config.clip_epsilon
    obj_now, kl, clip = _clipped(now - mb["lp_now"], mb["adv_now"], mb["credit_now"], eps)
    obj_term, kl_term, clip_term = _clipped(term - mb["lp_term"], mb["adv_term"],
                                            mb["credit_term"], eps)
    v = value(_value_inputs(actor.net, mb))
    critic = (masked_mean((v[..., 0] - mb["target_now"]) ** 2, mb["credit_now"])
              + masked_mean((v[..., 1] - mb["target_term"]) ** 2, mb["credit_term"]))
    return {"objective": obj_now + obj_term,
            "entropy": masked_mean(dist.entropy(), mb["track_mask"]), "critic": critic,
            "kl_approx": kl + kl_term, "clip_fraction": torch.maximum(clip, clip_term)}


def ppo_update(batch: TensorDictBase, *, actor: LifecycleActor, value: TrackValueNet,
               optimizer, config: LifecycleConfig, iteration: int) -> dict:
    """``epochs`` passes of shuffled minibatch steps over one batch (with
    :func:`track_advantage` written); returns the mean of each term."""
    flat = batch.reshape(-1)
    n = flat.shape[0]
    gen = torch.Generator().manual_seed(int(config.seed) * 100_003 + iteration)
    params = list(actor.net.parameters()) + list(value.parameters())
    stats: dict[str, list[float]] = {}
    for _ in range(config.epochs):
        perm = torch.randperm(n, generator=gen)
        for lo in range(0, n, config.minibatch):
            terms = _minibatch_loss(flat[perm[lo:lo + config.minibatch]], actor, value, config)
            total = (terms["objective"] - config.entropy_coef * terms["entropy"]
                     + config.critic_coef * terms["critic"])
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            optimizer.step()
            for k, v in terms.items():
                stats.setdefault(k, []).append(float(v.detach()))
    return {f"loss_{k}" if k in ("objective", "entropy", "critic") else k: float(np.mean(v))
            for k, v in stats.items()}


def evaluate_lifecycle(es: EvalSet, actor: LifecycleActor | None, *, config: LifecycleConfig,
                       protocols=PROTOCOLS, log=None, what: str = "held-out"
                       ) -> dict[str, float]:
    """AMOTA (fractions) under each protocol of whole-sequence tracking of ``es`` with the
    actor's deterministic action, or (``actor`` None) of the tracker as configured, without
    the life-cycle actions (the pass-through); with ``log`` the results' warnings are logged
    (:func:`learners.common.log_warnings`, ``what`` naming the evaluation)."""
    env_cfg = dataclasses.replace(config.env_config(track_actions=actor is not None),
                                  window=None)
    if actor is not None:
        actor.net.eval()
    with torch.no_grad():
        tables = core.rollout_tracks(es.data.to(env_cfg.torch_dtype), config=env_cfg,
                                     policy=actor)
    results = {p: evaluate(tables, es.labels, list(es.seqmap), protocol=p) for p in protocols}
    for p, m in results.items() if log is not None else ():
        log_warnings(m, log, f"{what}, {p}")
    return {p: float(m["AMOTA"]) for p, m in results.items()}


def _save_best(path, net: LifecycleNet, config: LifecycleConfig, iteration: int) -> None:
    atomic_torch_save(save_lifecycle_policy(None, net, extra={
        "iteration": iteration, "tracker": to_dict(config.tracker),
        "track_score_scale": float(config.track_score_scale)}), path)


def _evaluate_into(rec: dict, val: EvalSet | None, actor, config: LifecycleConfig,
                   log) -> None:
    if val is not None:
        m = evaluate_lifecycle(val, actor, config=config, log=log,
                               what=f"held-out, iteration {rec['iteration']}")
        rec.update({f"val_{p}": v for p, v in m.items()})


def run(config: LifecycleConfig, *, resume: bool = False, iterations: int | None = None,
        data=None, log=print, ship: bool = False) -> dict:
    """Train (module docstring); writes ``out_dir/{last.pt, best_policy.pt, last_policy.pt,
    log.json, log.csv, curve.png}``. ``data``: ``(train_data, val_set)`` (default:
    :func:`load_eval_sets`)."""
    n_iter = config.iterations if iterations is None else check_count("iterations", iterations)
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if data is None:
        train, val, _ = load_eval_sets(config.data)
        data = (train.data, val)
    train_data, val = data
    torch.manual_seed(config.seed)
    net, actor, value = build_agent(config)
    identity = {"learner": "ppo_lifecycle", "network": to_dict(net.config)}
    state = IterationRun(config, out, net=net, value=value, identity=identity, resume=resume,
                         log=log)
    key = f"val_{config.protocol}"
    if state.first == 1 and not state.runlog.records and val is not None:
        rec = {"iteration": 0, "env_steps": 0, "seconds": 0.0}
        _evaluate_into(rec, val, actor, config, log)
        state.runlog.append(rec)
        state.best = {"iteration": 0, "amota": rec[key]}
        _save_best(out / "best_policy.pt", net, config, 0)
        log(f"iteration 0 (pass-through): val {config.protocol} AMOTA {100 * rec[key]:.2f} %")
    remaining = n_iter - state.first + 1
    if remaining > 0:
        collector, env = make_collector(config, actor, train_data, config.env_config(),
                                        first=state.first, iterations=remaining)
        bar = iter(progress(range(remaining), desc="ppo_lifecycle", enabled=config.progress))
        t0 = time.perf_counter()
        reseed_iteration(env, config.seed, state.first,
                         rng=state.payload and state.payload["rng"])
        for i, batch in zip(range(state.first, n_iter + 1), collector, strict=False):
            net.train()
            track_advantage(batch, actor, value, gamma=config.gamma,
                            score_reward=config.score_reward,
                            term_reward=config.term_reward, burn_in=config.burn_in)
            stats = ppo_update(batch, actor=actor, value=value, optimizer=state.optimizer,
                               config=config, iteration=i)
            state.env_steps += batch.numel()
            scored = batch["next", "track_scored"]
            rec = {"iteration": i, "env_steps": state.env_steps,
                   "mean_track_reward": float(masked_mean(batch["next", "track_reward"], scored)),
                   "terminated": float(masked_mean((batch["action", "track"][..., 1] > 0).float(),
                                                   batch["track_mask"])),
                   "std": float(net.log_std.detach().exp()), **stats}
            if i % config.eval_every == 0 or i == n_iter:
                _evaluate_into(rec, val, actor, config, log)
                if key in rec and rec[key] > state.best["amota"]:
                    state.best = {"iteration": i, "amota": rec[key]}
                    _save_best(out / "best_policy.pt", net, config, i)
            state.wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            rec["seconds"] = state.wall
            state.end_iteration(i, rec, title=f"ppo_lifecycle ({config.data.source})",
                                panels=(("mean_track_reward",), ("val_strict", "val_reference"),
                                        ("terminated", "std"), ("kl_approx", "clip_fraction")))
            log(f"iteration {i}: track reward {rec['mean_track_reward']:.4f}, terminated"
                f" {rec['terminated']:.3f}, std {rec['std']:.3f}"
                + (f", val {config.protocol} AMOTA {100 * rec[key]:.2f} %" if key in rec else ""))
            next(bar, None)
            reseed_iteration(env, config.seed, i + 1)
        collector.shutdown()
        _save_best(out / "last_policy.pt", net, config, n_iter)
    state.runlog.close()
    ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log,
                extra={"env_steps": state.env_steps, "wall_seconds": state.wall})
    return state.summary()


def report(config: LifecycleConfig, out_dir, *, log=print) -> dict:
    """Test-part AMOTA (strict, reference) of the pass-through tracker (the configured existence
    model) and of ``out_dir``'s ``best_policy.pt`` (chosen on the held-out part) and
    ``last_policy.pt`` (the last iteration's); written to ``out_dir/report.json``."""
    out = Path(out_dir)
    tst = load_eval_sets(config.data, test=True)[2]
    result = {"tracker": to_dict(config.tracker),
              "pass_through": evaluate_lifecycle(tst, None, config=config, log=log,
                                                 what="test, pass-through")}
    for name in ("best_policy", "last_policy"):
        if (out / f"{name}.pt").is_file():
            actor = load_lifecycle_policy(out / f"{name}.pt")
            result[name] = evaluate_lifecycle(tst, actor, config=config, log=log,
                                              what=f"test, {name}")
    atomic_write_text(out / "report.json", json.dumps(result, indent=1) + "\n")
    for kind, m in result.items():
        if kind != "tracker":
            log(f"test {kind}: " + ", ".join(f"{p} AMOTA {100 * v:.2f} %" for p, v in m.items()))
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learners.ppo_lifecycle")
    add_learner_arguments(parser, "LifecycleConfig")
    parser.add_argument("--iterations", type=int, default=None, help="override iterations")
    parser.add_argument("--report", action="store_true",
                        help="after training, evaluate the pass-through tracker and"
                             " out_dir/{best,last}_policy.pt on the test part"
                             " (out_dir/report.json)")
    args = parser.parse_args(argv)
    try:
        config = set_fields(load_config(args.config, LifecycleConfig), args.set)
        config = dataclasses.replace(config, **learner_overrides(args))
        summary = run(config, resume=args.resume, iterations=args.iterations, ship=args.ship)
        print(f"best iteration {summary['best']['iteration']}: val {config.protocol} AMOTA "
              f"{100 * summary['best']['amota']:.2f} %; {summary['env_steps']} env steps, "
              f"{summary['wall']:.0f} s; outputs in {summary['out_dir']}")
        if args.report:
            report(config, config.out_dir)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
