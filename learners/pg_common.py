"""What REINFORCE (:mod:`learners.reinforce`) and PPO (:mod:`learners.ppo`) share.

- :class:`PGConfig`: one frozen config for both (``configs/{ppo,reinforce}_*.yaml``);
- :func:`load_sets`: the training :class:`trackenv.envs.functional.TrackData` and the held-out
  :class:`EvalSet` (synthetic: other seeds; V2V4Real: held-out TRAIN sequences; the test split
  is only reported, never used for a choice); with :func:`evaluate_policy`, :func:`subset`,
  :data:`PGDataConfig` and :func:`save_pg_policy` these live in :mod:`learners.sets`, shared
  with the supervised learner, and are re-exported here;
- :class:`ValueNet`: the critic, a small MLP on a per-environment summary of the observation;
- :func:`build_agent`: the Gaussian policy around the covariance network (optionally initialised
  from a supervised policy file) and the value module;
- :func:`evaluate_policy`: AMOTA of the deterministic policy (the mode) over whole sequences,
  through :func:`trackenv.envs.functional.rollout_tracks` (the env's own tracker), or of the
  constant / oracle covariance (:mod:`learners.sets`);
- :func:`run`: the training loop (the collector of :mod:`learners.ray_collect` on ``TrackEnv``
  with ``B`` environments, ``torchrl.objectives.value.GAE``, a per-algorithm update), with atomic
  checkpoints, ``--resume`` (exact with the local collector: episodes seeded per iteration),
  ``--ship`` (to update the config's shipped checkpoint), ``RunLog`` JSON/CSV and a
  learning-curve PNG.

Value summary (:class:`ValueNet`): per detection ``f = (pos * pos_valid (18), score, 1)``,
masked mean over the ``C x D`` valid detections ``(B, 20)``, plus the fraction of valid slots
and ``t / time_scale`` (frames since the episode's reset); MLP -> ``state_value (B, 1)``.

Reward: the env's ``-`` mean tracking error of each frame (:func:`trackenv.envs.functional.step`).

Credit (``PGConfig.credit``):

| credit | reward | log-probability per | advantage | critic |
|---|---|---|---|---|
| ``frame`` | ``reward (B, T, 1)`` | frame (``C x D x 10``) | ``GAE`` | :class:`ValueNet` |
| ``detection`` | ``detection_reward (B, T, C, D)`` | detection (10) | ``r - V`` | per detection |

With one scalar per frame the policy gradient of each of the ``C x D x 10`` action values is
buried under the noise of all others. ``detection`` credits each detection's action with the
error of the track it updated, right after the update (the env's ``detection_reward``, where
``detection_scored``): a one-step return (``gamma = 0``), so the advantage is the reward minus
a per-detection baseline, normalised over the scored detections of the batch; unscored
detections (births, tracks without ground truth) get advantage 0. The update's effect on later
frames is not credited.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives.value import GAE

from learners.checks import check_count, check_optimisation
from learners.common import (
    add_learner_arguments,
    check_logger,
    learner_overrides,
    log_warnings,
    progress,
    reseed_iteration,
    set_fields,
    ship_policy,
)
from learners.ray_collect import make_collector
from learners.runs import IterationRun
from learners.sets import DataConfig as PGDataConfig
from learners.sets import (
    EvalSet,
    evaluate_policy,
    load_sets,
    subset,
    track_policy,
)
from learners.sets import save_policy_file as save_pg_policy
from trackenv.config_io import load_config, to_dict
from trackenv.envs import functional as core
from trackenv.envs.features import POS_DIM, extra_dim, extra_features
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    gaussian_policy,
    load_policy,
    stored_action_scale,
)

__all__ = [
    "PGDataConfig",
    "PGConfig",
    "EvalSet",
    "subset",
    "load_sets",
    "ValueNet",
    "value_module",
    "DetectionValueNet",
    "detection_value_module",
    "detection_advantage",
    "critic_loss",
    "masked_mean",
    "masked_standardise",
    "build_agent",
    "track_policy",
    "evaluate_policy",
    "save_pg_policy",
    "run",
    "main",
]

UpdateFn = Callable[..., dict]
CREDITS = ("frame", "detection")
_EPS = 1e-8


# ----------------------------------------------------------------------------------- configs


_LINK_FIELDS = ("latency_ms", "jitter_ms", "packet_loss", "loss_model", "burst_length")


@dataclass(frozen=True)
class PPOFields:
    """The fields every PPO-style run shares (:class:`PGConfig`,
    :class:`learners.ppo_lifecycle.LifecycleConfig`), validated by :func:`check_optimisation`."""

    num_envs: int = 16
    """``B``, environments side by side."""
    frames_per_env: int = 10
    """Steps per environment per iteration (one batch of ``B * frames_per_env`` frames)."""
    iterations: int = 20
    """Collected batches."""
    value_hidden: tuple[int, ...] = (64, 64)
    """Widths of the critic's hidden layers."""
    lr: float = 3e-4
    """Adam learning rate of the policy."""
    value_lr: float = 1e-3
    """Adam learning rate of the critic."""
    epochs: int = 4
    """PPO passes over each batch."""
    minibatch: int = 40
    """Frames (``B x T`` entries) per minibatch."""
    clip_epsilon: float = 0.2
    """PPO ratio clip."""
    entropy_coef: float = 0.0
    """Entropy bonus weight (0: none)."""
    critic_coef: float = 1.0
    """Weight of the critic's squared error."""
    grad_clip: float = 1.0
    """Gradient norm clip."""
    eval_every: int = 5
    """Iterations between held-out evaluations (the best one is kept)."""
    seed: int = 0
    """Seed of the network, the episodes and the actions."""
    checkpoint: str = ""
    """The shipped policy file ``--ship`` updates (empty: none)."""
    threads: int = 1
    """Torch threads."""
    progress: bool = True
    """Show a progress bar."""
    collector: str = "local"
    """``local`` or ``ray`` with ``collector_workers`` env workers (:mod:`learners.ray_collect`)."""
    collector_workers: int = 1
    """Env workers (dividing ``num_envs``)."""
    logger: str = "csv"
    """The curve's TorchRL logger (:func:`learners.common.make_logger`: ``csv`` or
    ``tensorboard``) under ``out_dir/metrics/``."""


@dataclass(frozen=True)
class PGConfig(PPOFields):
    """One REINFORCE or PPO run.

    Env: ``num_envs`` (``B``) environments of ``window`` frames, ``action_scale``, reward gate
    ``gate``. Collection: ``frames_per_env`` steps per environment per iteration (one batch of
    ``B * frames_per_env`` frames), ``iterations`` batches. Policy: ``net`` (ignored when
    ``init_policy`` names a policy file, whose network and ``action_scale`` are used),
    ``init_std`` (initial ``exp(log_std)``), ``distribution``. Value: ``value_hidden``,
    ``time_scale``. ``credit``: ``"frame"`` or ``"detection"`` (module docstring), the latter
    with the env's ``detection_reward`` (``"error"`` or ``"iou"``). Returns
    (``frame`` credit): ``gamma``, ``lmbda`` (REINFORCE uses ``lmbda = 1``: Monte-Carlo
    returns minus the value baseline). Updates: ``lr`` (policy), ``value_lr``, ``epochs``
    and ``minibatch`` (PPO passes over each batch), ``clip_epsilon``, ``entropy_coef``
    (0: no entropy bonus), ``critic_coef``, ``grad_clip``. ``eval_every``: iterations between
    held-out AMOTA evaluations (the best one is kept). ``collector``: ``"local"`` or
    ``"ray"`` with ``collector_workers`` env workers (:mod:`learners.ray_collect`). ``link``:
    the V2V link of the training env and of the held-out evaluation (``EnvConfig``'s
    ``latency_ms``, ``jitter_ms``, ``packet_loss``, ``loss_model``, ``burst_length``; drawn with
    ``seed``; empty: a perfect link). ``logger``: the TorchRL logger of the curve
    (:func:`learners.common.make_logger`: ``csv`` or ``tensorboard``, into ``out_dir/metrics``).
    """

    algorithm: str = "ppo"
    data: PGDataConfig = field(default_factory=PGDataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    init_policy: str = ""
    preset: str = "dmstrack"
    action_scale: float = 2.0
    window: int = 10
    gate: float = 2.0
    init_std: float = 0.3
    distribution: str = "tanh_normal"
    time_scale: float = 10.0
    credit: str = "frame"
    detection_reward: str = "error"
    gamma: float = 0.95
    lmbda: float = 0.95
    protocol: str = "reference"
    out_dir: str = "runs/ppo"
    link: dict = field(default_factory=dict)

    def __post_init__(self):
        check_logger(self.logger, "logger")
        unknown = sorted(set(self.link) - set(_LINK_FIELDS))
        if unknown:
            raise ValueError(f"link: unknown fields {unknown}; expected some of {_LINK_FIELDS}")
        check_optimisation(self)
        if self.credit not in CREDITS:
            raise ValueError(f"credit must be one of {CREDITS}, got {self.credit!r}")
        if self.detection_reward not in ("error", "iou"):
            raise ValueError(f"detection_reward must be 'error' or 'iou', got "
                             f"{self.detection_reward!r}")
        if self.algorithm not in ("ppo", "reinforce"):
            raise ValueError(f"algorithm must be 'ppo' or 'reinforce', got {self.algorithm!r}")
        if self.num_envs < 1 or self.frames_per_env < 1 or self.iterations < 0:
            raise ValueError(f"need num_envs >= 1, frames_per_env >= 1, iterations >= 0 "
                             f"({self.num_envs}, {self.frames_per_env}, {self.iterations})")
        # each iteration starts fresh episodes: a window longer than a batch would be cut
        if (self.window < 1 or self.frames_per_env % self.window or not self.gate > 0
                or not self.action_scale > 0):
            raise ValueError(f"need window >= 1 dividing frames_per_env, gate > 0, action_scale"
                             f" > 0 ({self.window}, {self.frames_per_env}, {self.gate},"
                             f" {self.action_scale})")
        if not (0 < self.gamma <= 1 and 0 <= self.lmbda <= 1):
            raise ValueError(f"need 0 < gamma <= 1 and 0 <= lmbda <= 1 ({self.gamma}, "
                             f"{self.lmbda})")
        if not (self.init_std > 0 and self.time_scale > 0):
            raise ValueError(f"need init_std > 0 and time_scale > 0 ({self.init_std}, "
                             f"{self.time_scale})")
        self.env_config()  # the env's own bounds (action_scale, gate, the link) up front

    def env_config(self, action_scale: float | None = None) -> core.EnvConfig:
        return core.EnvConfig(preset=self.preset, window=self.window, gate=self.gate,
                              action_scale=self.action_scale if action_scale is None
                              else action_scale,
                              detection_reward=self.detection_reward
                              if self.credit == "detection" else None,
                              link_seed=self.seed, **self.link)


# ----------------------------------------------------------------------------------- modules


class ValueNet(nn.Module):
    """``V(obs)``: an MLP on the masked mean of per-detection features (module docstring).

    Inputs ``pos, pos_valid (B, C, D, 18)``, ``score, det_mask (B, C, D)``, ``t (B,)``; output
    ``(B, 1)``.
    """

    FEATURES = 18 + 2 + 2

    def __init__(self, hidden=(64, 64), *, time_scale: float = 10.0):
        super().__init__()
        self.time_scale = float(time_scale)
        layers: list[nn.Module] = []
        width = self.FEATURES
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def summary(self, pos, pos_valid, score, det_mask, t) -> torch.Tensor:
        """``(B, 22)``: masked mean of ``(pos, score, 1)``, valid fraction, ``t / time_scale``."""
        m = det_mask.unsqueeze(-1).to(pos.dtype)
        f = torch.cat([torch.where(pos_valid, pos, 0.0), score.unsqueeze(-1),
                       torch.ones_like(score).unsqueeze(-1)], -1)
        n = m.sum((-3, -2))
        mean = (f * m).sum((-3, -2)) / n.clamp_min(1.0)
        frac = n / (det_mask.shape[-1] * det_mask.shape[-2])
        tt = t.to(pos.dtype).unsqueeze(-1) / self.time_scale
        return torch.cat([mean, frac, tt], -1)

    def forward(self, pos, pos_valid, score, det_mask, t) -> torch.Tensor:
        return self.mlp(self.summary(pos, pos_valid, score, det_mask, t))


def value_module(value: ValueNet) -> TensorDictModule:
    return TensorDictModule(value, in_keys=["pos", "pos_valid", "score", "det_mask", "t"],
                            out_keys=["state_value"])


class DetectionValueNet(nn.Module):
    """``V(det)``: the baseline of one detection's reward, an MLP on its positional feature
    (``pos * pos_valid``, 18) and :func:`trackenv.envs.features.extra_features` (score, sending
    CAV, range). Inputs ``(B, C, D, ...)``; output ``detection_value (B, C, D, 1)``."""

    def __init__(self, hidden=(64, 64), *, num_cavs: int = 2):
        super().__init__()
        self.num_cavs = int(num_cavs)
        layers: list[nn.Module] = []
        width = POS_DIM + extra_dim(self.num_cavs)
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, pos, pos_valid, score, cav) -> torch.Tensor:
        f = torch.cat([torch.where(pos_valid, pos, 0.0),
                       extra_features(score, cav, pos, pos_valid, num_cavs=self.num_cavs)], -1)
        return self.mlp(f)


def detection_value_module(value: DetectionValueNet) -> TensorDictModule:
    return TensorDictModule(value, in_keys=["pos", "pos_valid", "score", "cav"],
                            out_keys=["detection_value"])


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over the entries where ``mask`` (same shape; 0 when none)."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def masked_standardise(a: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(a - mean) / std`` over the entries where ``mask`` (:func:`masked_mean`, population
    std), 0 elsewhere."""
    mean = masked_mean(a, mask)
    std = masked_mean((a - mean) ** 2, mask).sqrt()
    return torch.where(mask, (a - mean) / (std + _EPS), 0.0)


def detection_advantage(batch: TensorDictBase, value: TensorDictModule) -> None:
    """Write ``advantage`` and ``value_target`` ``(B, T, C, D, 1)`` and ``scored (B, T, C, D)``
    into ``batch`` for ``detection`` credit: ``A = (r - V(det) - mean) / std`` over the scored
    detections, 0 elsewhere; the target of ``V`` is ``r``."""
    r = batch["next", "detection_reward"]
    scored = batch["next", "detection_scored"]
    with torch.no_grad():
        v = value(batch.select(*value.in_keys).clone(False))["detection_value"].squeeze(-1)
    batch["advantage"] = masked_standardise(r - v, scored).unsqueeze(-1)
    batch["value_target"] = r.unsqueeze(-1)
    batch["scored"] = scored


def critic_loss(value: TensorDictModule, td: TensorDictBase) -> torch.Tensor:
    """``mean (V - target)^2``: over the scored detections for ``detection`` credit (``td``
    has ``scored``), over all frames otherwise."""
    v = value(td.select(*value.in_keys).clone(False))[value.out_keys[0]]
    err = (v - td["value_target"]) ** 2
    if "scored" in td.keys():
        return masked_mean(err.squeeze(-1), td["scored"])
    return err.mean()


def build_agent(config: PGConfig):
    """``(net, actor, value, action_scale)``: the covariance network (from ``init_policy`` or
    fresh with ``config.net``; ``log_std = log(init_std)``), its Gaussian policy, the value
    module, and the action scale the network goes with."""
    action_scale = config.action_scale
    if config.init_policy:
        net = load_policy(config.init_policy)
        action_scale = stored_action_scale(config.init_policy, action_scale)
    else:
        net = CovarianceNet(config.net)
    with torch.no_grad():
        net.log_std.fill_(math.log(config.init_std))
    per_detection = config.credit == "detection"
    actor = gaussian_policy(net, distribution=config.distribution, per_detection=per_detection)
    if per_detection:
        value = detection_value_module(DetectionValueNet(config.value_hidden,
                                                         num_cavs=net.config.num_cavs))
    else:
        value = value_module(ValueNet(config.value_hidden, time_scale=config.time_scale))
    return net, actor, value, action_scale


# ----------------------------------------------------------------------------------- loop


def run(config: PGConfig, update: UpdateFn, *, resume: bool = False, iterations: int | None = None,
        data=None, log=print, ship: bool = False) -> dict:
    """Train with ``update(batch, actor=, value=, net=, optimizer=, config=) -> stats`` (the
    batch of shape ``(B, frames_per_env)`` already carries ``advantage``/``value_target``).

    Writes ``out_dir/{last.pt, best_policy.pt, log.json, log.csv, curve.png}``, copies the best
    held-out policy to ``config.checkpoint`` if set and ``ship``. ``data``: ``(train_data,
    val_set)``.
    """
    n_iter = config.iterations if iterations is None else check_count("iterations", iterations)
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train_data, val = data if data is not None else load_sets(config.data)[:2]
    torch.manual_seed(config.seed)
    net, actor, value, action_scale = build_agent(config)
    env_cfg = config.env_config(action_scale)
    gae = GAE(gamma=config.gamma, lmbda=1.0 if config.algorithm == "reinforce" else config.lmbda,
              value_network=value, average_gae=False)
    identity = {"learner": config.algorithm, "network": to_dict(net.config),
                "credit": config.credit}
    state = IterationRun(config, out, net=net, value=value, identity=identity, resume=resume,
                         log=log)
    if state.first == 1 and not state.runlog.records and val is not None:
        m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
        state.runlog.append({"iteration": 0, "env_steps": 0, "val_amota": float(m["AMOTA"]),
                             "val_recall": float(m["Recall"]), "seconds": 0.0,
                             "val_warnings": log_warnings(m, log, "held-out, iteration 0")})
        state.best = {"iteration": 0, "amota": float(m["AMOTA"])}
        save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                       extra={"iteration": 0})
        log(f"iteration 0 (initial policy): val AMOTA {100 * m['AMOTA']:.2f} %")
    remaining = n_iter - state.first + 1
    if remaining > 0:
        collector, env = make_collector(config, actor, train_data, env_cfg, first=state.first,
                                        iterations=remaining)
        bar = progress(range(remaining), desc=config.algorithm, enabled=config.progress)
        it = iter(bar)
        t0 = time.perf_counter()
        reseed_iteration(env, config.seed, state.first,
                         rng=state.payload and state.payload["rng"])
        for i, batch in zip(range(state.first, n_iter + 1), collector, strict=False):
            net.train()
            if config.credit == "detection":
                detection_advantage(batch, value)
            else:
                with torch.no_grad():
                    gae(batch)
            stats = update(batch, actor=actor, value=value, net=net, optimizer=state.optimizer,
                           config=config)
            state.env_steps += batch.numel()
            rec = {"iteration": i, "env_steps": state.env_steps,
                   "mean_reward": float(batch["next", "reward"].mean()),
                   "std": float(net.log_std.detach().exp().mean()), **stats}
            if val is not None and (i % config.eval_every == 0 or i == n_iter):
                m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
                rec.update(val_amota=float(m["AMOTA"]), val_recall=float(m["Recall"]),
                           val_warnings=log_warnings(m, log, f"held-out, iteration {i}"))
                if rec["val_amota"] > state.best["amota"]:
                    state.best = {"iteration": i, "amota": rec["val_amota"]}
                    save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                                   extra={"iteration": i})
            state.wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            rec["seconds"] = state.wall
            state.end_iteration(i, rec, title=f"{config.algorithm} ({config.data.source})",
                                panels=(("mean_reward",), ("val_amota",), ("std",))
                                + ((("kl_approx", "clip_fraction"),) if "kl_approx" in rec
                                   else ()))
            log(f"iteration {i}: reward {rec['mean_reward']:.4f}, std {rec['std']:.3f}"
                + (f", val AMOTA {100 * rec['val_amota']:.2f} %" if "val_amota" in rec else ""))
            next(it, None)
            reseed_iteration(env, config.seed, i + 1)
        collector.shutdown()
        if hasattr(bar, "close"):
            bar.close()
    state.runlog.close()
    ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log,
                extra={"env_steps": state.env_steps, "wall_seconds": state.wall})
    return state.summary()


def main(argv, update: UpdateFn, algorithm: str) -> int:
    parser = argparse.ArgumentParser(prog=f"python -m learners.{algorithm}")
    add_learner_arguments(parser, "PGConfig")
    parser.add_argument("--iterations", type=int, default=None, help="override iterations")
    parser.add_argument("--init-policy", default=None, help="override init_policy")
    args = parser.parse_args(argv)
    try:
        config = set_fields(load_config(args.config, PGConfig), args.set)
        changes = {"algorithm": algorithm, **learner_overrides(args)}
        if args.init_policy is not None:
            changes["init_policy"] = args.init_policy
        config = dataclasses.replace(config, **changes)
        summary = run(config, update, resume=args.resume, iterations=args.iterations,
                      ship=args.ship)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"best iteration {summary['best']['iteration']}: val AMOTA "
          f"{100 * summary['best']['amota']:.2f} %; {summary['env_steps']} env steps, "
          f"{summary['wall']:.0f} s; outputs in {summary['out_dir']}")
    return 0
