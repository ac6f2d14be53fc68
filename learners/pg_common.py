"""What REINFORCE (:mod:`learners.reinforce`) and PPO (:mod:`learners.ppo`) share.

- :class:`PGConfig`: one frozen config for both (``configs/{ppo,reinforce}_*.yaml``);
- :func:`load_sets`: the training :class:`trackenv.core.TrackData` and the held-out
  :class:`EvalSet` (synthetic: other seeds; V2V4Real: held-out TRAIN sequences; the test split
  is only reported, never used for a choice);
- :class:`ValueNet`: the critic, a small MLP on a per-environment summary of the observation;
- :func:`build_agent`: the Gaussian policy around the covariance network (optionally initialised
  from a supervised policy file) and the value module;
- :func:`evaluate_policy`: AMOTA of the deterministic policy (the mode) over whole sequences,
  through :func:`trackenv.core.rollout_tracks` (the env's own tracker), or of the constant /
  oracle covariance;
- :func:`run`: the training loop (the collector of :mod:`learners.ray_collect` on ``TrackEnv``
  with ``B`` environments, ``torchrl.objectives.value.GAE``, a per-algorithm update), with atomic
  checkpoints, ``--resume``, ``RunLog`` JSON/CSV and a learning-curve PNG.

Value summary (:class:`ValueNet`): per detection ``f = (pos * pos_valid (18), score, 1)``,
masked mean over the ``C x D`` valid detections ``(B, 20)``, plus the fraction of valid slots
and ``t / time_scale`` (frames since the episode's reset); MLP -> ``state_value (B, 1)``.

Reward: the env's ``-`` mean tracking error of each frame (:func:`trackenv.core.step`).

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

import numpy as np
import torch
import yaml
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives.value import GAE

from learners.common import (
    RunLog,
    atomic_torch_save,
    load_checkpoint,
    plot_learning_curve,
    progress,
    save_checkpoint,
)
from learners.ray_collect import COLLECTORS, make_collector
from trackenv import core
from trackenv.config import from_dict, load_config, to_dict
from trackenv.data.v2v4real import SeqMapEntry, TrackTable, load_label_folder
from trackenv.features import POS_DIM, extra_dim, extra_features
from trackenv.metrics import evaluate
from trackenv.policy import (
    CHECKPOINT_FORMAT,
    CovarianceNet,
    CovarianceNetConfig,
    covariance_module,
    gaussian_policy,
    load_policy,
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


@dataclass(frozen=True)
class PGDataConfig:
    """Where the data comes from.

    ``source``: ``"synthetic"`` (training: ``synth_sequences`` of seed ``synth_seed``;
    held-out: ``synth_val_sequences`` of seed ``synth_seed + 1``; reported: ``synth_test_sequences``
    of ``synth_test_seed``, split ``test``; each ``synth_frames`` long) or ``"v2v4real"``
    (``root``'s ``split`` split, ``val_sequences`` held out for evaluation; ``test_split`` only
    reported).
    """

    source: str = "synthetic"
    root: str = ""
    split: str = "train"
    cavs: tuple[str, ...] = ("ego", "1")
    detector: str = "pointpillars"
    val_sequences: tuple[str, ...] = ()
    test_split: str = "test"
    synth_seed: int = 0
    synth_sequences: int = 4
    synth_val_sequences: int = 2
    synth_test_seed: int = 1000
    synth_test_sequences: int = 4
    synth_frames: int = 150

    def __post_init__(self):
        if self.source not in ("synthetic", "v2v4real"):
            raise ValueError(f"source must be 'synthetic' or 'v2v4real', got {self.source!r}")
        if self.source == "v2v4real" and not self.root:
            raise ValueError("source 'v2v4real' needs root (the folder with detections/, labels/)")
        if min(self.synth_sequences, self.synth_val_sequences, self.synth_frames) < 1:
            raise ValueError("synthetic sequence counts and frames must be >= 1")


@dataclass(frozen=True)
class PGConfig:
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
    ``"ray"`` with ``collector_workers`` env workers (:mod:`learners.ray_collect`).
    """

    algorithm: str = "ppo"
    data: PGDataConfig = field(default_factory=PGDataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    init_policy: str = ""
    preset: str = "dmstrack"
    action_scale: float = 2.0
    window: int = 10
    gate: float = 2.0
    num_envs: int = 16
    frames_per_env: int = 10
    iterations: int = 20
    init_std: float = 0.3
    distribution: str = "tanh_normal"
    value_hidden: tuple[int, ...] = (64, 64)
    time_scale: float = 10.0
    credit: str = "frame"
    detection_reward: str = "error"
    gamma: float = 0.95
    lmbda: float = 0.95
    lr: float = 3e-4
    value_lr: float = 1e-3
    epochs: int = 4
    minibatch: int = 40
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.0
    critic_coef: float = 1.0
    grad_clip: float = 1.0
    eval_every: int = 5
    protocol: str = "reference"
    seed: int = 0
    out_dir: str = "runs/ppo"
    checkpoint: str = ""
    threads: int = 1
    progress: bool = True
    collector: str = "local"
    collector_workers: int = 1

    def __post_init__(self):
        if self.collector not in COLLECTORS or self.collector_workers < 1 \
                or self.num_envs % self.collector_workers:
            raise ValueError(f"need collector in {COLLECTORS} and collector_workers >= 1 "
                             f"dividing num_envs ({self.collector!r}, {self.collector_workers}, "
                             f"{self.num_envs})")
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
        if self.window < 1 or not self.gate > 0 or not self.action_scale > 0:
            raise ValueError(f"need window >= 1, gate > 0, action_scale > 0 ({self.window}, "
                             f"{self.gate}, {self.action_scale})")
        if not (0 < self.gamma <= 1 and 0 <= self.lmbda <= 1):
            raise ValueError(f"need 0 < gamma <= 1 and 0 <= lmbda <= 1 ({self.gamma}, "
                             f"{self.lmbda})")
        if not (self.lr > 0 and self.value_lr > 0 and self.grad_clip > 0 and self.init_std > 0):
            raise ValueError(f"lr, value_lr, grad_clip, init_std must be > 0 ({self.lr}, "
                             f"{self.value_lr}, {self.grad_clip}, {self.init_std})")
        if self.epochs < 1 or self.minibatch < 1 or self.eval_every < 1:
            raise ValueError(f"need epochs, minibatch, eval_every >= 1 ({self.epochs}, "
                             f"{self.minibatch}, {self.eval_every})")
        if not (0 < self.clip_epsilon < 1) or self.entropy_coef < 0 or self.critic_coef < 0:
            raise ValueError(f"need 0 < clip_epsilon < 1, entropy_coef >= 0, critic_coef >= 0 "
                             f"({self.clip_epsilon}, {self.entropy_coef}, {self.critic_coef})")
        if not self.time_scale > 0 or any(h < 1 for h in self.value_hidden):
            raise ValueError(f"need time_scale > 0 and value_hidden widths >= 1 "
                             f"({self.time_scale}, {self.value_hidden})")

    def env_config(self, action_scale: float | None = None) -> core.EnvConfig:
        return core.EnvConfig(preset=self.preset, window=self.window, gate=self.gate,
                              action_scale=self.action_scale if action_scale is None
                              else action_scale,
                              detection_reward=self.detection_reward
                              if self.credit == "detection" else None)


# ----------------------------------------------------------------------------------- data


@dataclass(frozen=True)
class EvalSet:
    """Sequences evaluated as a whole: ``data``, their ``labels`` and ``seqmap``; ``oracle``
    the true residuals ``s (N, T, C, D, 10)`` where the data is synthetic, else None."""

    data: core.TrackData
    labels: dict[str, TrackTable]
    seqmap: tuple[SeqMapEntry, ...]
    oracle: torch.Tensor | None = None


def subset(data: core.TrackData, names) -> core.TrackData:
    """The sequences of ``data`` named ``names`` (in ``data``'s order)."""
    wanted = set(names)
    missing = sorted(wanted - set(data.names))
    if missing:
        raise ValueError(f"sequence {missing[0]!r} is not in the data")
    idx = [i for i, n in enumerate(data.names) if n in wanted]
    t = torch.as_tensor(idx)
    tensors = {f: getattr(data, f)[t] for f in ("length", "boxes", "score", "det_mask", "row",
                                                 "pose", "pose_valid", "gt_boxes", "gt_mask")}
    return dataclasses.replace(
        data, entries=tuple(data.entries[i] for i in idx),
        tables=tuple(data.tables[i] for i in idx),
        bev=None if data.bev is None else data.bev[t], **tensors)


def _synthetic_set(d: PGDataConfig, *, seed: int, sequences: int, split: str) -> EvalSet:
    from trackenv.data import synthetic

    scen = synthetic.generate(synthetic.SynthConfig.default(sequences=sequences,
                                                            frames=d.synth_frames),
                              seed=seed, split=split)
    data = core.from_scenario(scen)
    oracle = torch.zeros(data.boxes.shape[:-1] + (core.ACTION_DIM,), dtype=torch.float64)
    for i, s in enumerate(scen.sequences):
        table = torch.from_numpy(np.concatenate(
            [synthetic.oracle_residuals(c.noise_std) for c in s.cav]))
        row = data.row[i]
        ok = row >= 0
        oracle[i][ok] = table[row[ok]]
    return EvalSet(data, dict(scen.labels), tuple(scen.seqmap), oracle)


def _v2v4real_set(d: PGDataConfig, split: str, names=None) -> EvalSet:
    data = core.load_v2v4real(d.root, split=split, cavs=d.cavs, detector=d.detector)
    if names is not None:
        data = subset(data, names)
    labels = load_label_folder(Path(d.root) / "labels" / split, list(data.entries))
    return EvalSet(data, labels, data.entries)


def load_sets(d: PGDataConfig, *, test: bool = False):
    """``(train_data, val_set, test_set)``; ``test_set`` is None unless ``test``."""
    if d.source == "synthetic":
        train = _synthetic_set(d, seed=d.synth_seed, sequences=d.synth_sequences, split="train")
        val = _synthetic_set(d, seed=d.synth_seed + 1, sequences=d.synth_val_sequences,
                             split="train")
        tst = (_synthetic_set(d, seed=d.synth_test_seed, sequences=d.synth_test_sequences,
                              split="test") if test else None)
        return train.data, val, tst
    full = core.load_v2v4real(d.root, split=d.split, cavs=d.cavs, detector=d.detector)
    held = set(d.val_sequences)
    train = subset(full, [n for n in full.names if n not in held])
    val = None
    if held:
        data = subset(full, sorted(held))
        val = EvalSet(data, load_label_folder(Path(d.root) / "labels" / d.split,
                                              list(data.entries)), data.entries)
    tst = _v2v4real_set(d, d.test_split) if test else None
    return train, val, tst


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
    (``pos * pos_valid``, 18) and :func:`trackenv.features.extra_features` (score, sending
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


def detection_advantage(batch: TensorDictBase, value: TensorDictModule) -> None:
    """Write ``advantage`` and ``value_target`` ``(B, T, C, D, 1)`` and ``scored (B, T, C, D)``
    into ``batch`` for ``detection`` credit: ``A = (r - V(det) - mean) / std`` over the scored
    detections, 0 elsewhere; the target of ``V`` is ``r``."""
    r = batch["next", "detection_reward"]
    scored = batch["next", "detection_scored"]
    with torch.no_grad():
        v = value(batch.select(*value.in_keys).clone(False))["detection_value"].squeeze(-1)
    a = r - v
    mean = masked_mean(a, scored)
    std = masked_mean((a - mean) ** 2, scored).sqrt()
    batch["advantage"] = torch.where(scored, (a - mean) / (std + _EPS), 0.0).unsqueeze(-1)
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
        payload = torch.load(config.init_policy, map_location="cpu", weights_only=True)
        action_scale = float(payload.get("action_scale", action_scale))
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


def _oracle_policy(es: EvalSet, action_scale: float):
    """Actions ``s / action_scale`` of the true residuals; valid for rollouts of all of
    ``es.data``'s sequences as one batch in order (environment ``b`` runs sequence ``b``)."""
    seq = torch.arange(es.data.num_sequences)

    def policy(obs: TensorDictBase) -> TensorDictBase:
        t = torch.minimum(obs["t"], es.data.length - 1)
        a = (es.oracle[seq, t] / action_scale).clamp(-1.0, 1.0).to(obs["boxes"].dtype)
        return TensorDict(action=torch.where(obs["det_mask"].unsqueeze(-1), a, 0.0),
                          batch_size=obs.batch_size)

    return policy


def track_policy(es: EvalSet, net: CovarianceNet | None, *, config: core.EnvConfig,
                 oracle: bool = False) -> dict[str, TrackTable]:
    """Whole-sequence tracking of ``es`` with the network's deterministic action ``tanh(z)``
    (``net``), the constant covariance (``net`` None) or the true residuals (``oracle``)."""
    cfg = dataclasses.replace(config, window=None)
    if oracle:
        if es.oracle is None:
            raise ValueError("this data has no oracle residuals (synthetic only)")
        policy = _oracle_policy(es, cfg.action_scale)
    else:
        policy = None if net is None else covariance_module(net.eval())
    return core.rollout_tracks(es.data.to(cfg.torch_dtype), config=cfg, policy=policy)


def evaluate_policy(es: EvalSet, net: CovarianceNet | None, *, config: core.EnvConfig,
                    protocol: str = "reference", oracle: bool = False) -> dict:
    """The metrics of :func:`track_policy`'s tables under ``protocol``."""
    tables = track_policy(es, net, config=config, oracle=oracle)
    return evaluate(tables, es.labels, list(es.seqmap), protocol=protocol)


def save_pg_policy(path, net: CovarianceNet, *, action_scale: float, extra=None) -> None:
    """The policy file (:func:`trackenv.policy.load_policy` reads it) with ``action_scale``."""
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), "action_scale": float(action_scale),
               **(extra or {})}
    atomic_torch_save(payload, path)


# ----------------------------------------------------------------------------------- loop


def run(config: PGConfig, update: UpdateFn, *, resume: bool = False, iterations: int | None = None,
        data=None, log=print) -> dict:
    """Train with ``update(batch, actor=, value=, net=, optimizer=, config=) -> stats`` (the
    batch of shape ``(B, frames_per_env)`` already carries ``advantage``/``value_target``).

    Writes ``out_dir/{last.pt, best_policy.pt, log.json, log.csv, curve.png}``, copies the best
    held-out policy to ``config.checkpoint`` if set. ``data``: ``(train_data, val_set)``.
    """
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train_data, val = data if data is not None else load_sets(config.data)[:2]
    torch.manual_seed(config.seed)
    net, actor, value, action_scale = build_agent(config)
    env_cfg = config.env_config(action_scale)
    optimizer = torch.optim.Adam([
        {"params": list(net.parameters()), "lr": config.lr},
        {"params": list(value.parameters()), "lr": config.value_lr}])
    gae = GAE(gamma=config.gamma, lmbda=1.0 if config.algorithm == "reinforce" else config.lmbda,
              value_network=value, average_gae=False)
    runlog = RunLog(out / "log")
    best = {"iteration": -1, "amota": -math.inf}
    first, env_steps, wall = 1, 0, 0.0
    n_iter = config.iterations if iterations is None else iterations
    if resume and (out / "last.pt").is_file():
        payload = load_checkpoint(out / "last.pt", modules={"net": net, "value": value},
                                  optimizers={"adam": optimizer})
        runlog = RunLog(out / "log", payload["history"])
        best, env_steps, wall = (payload["extra"][k] for k in ("best", "env_steps", "wall"))
        first = payload["epoch"] + 1
        log(f"resumed after iteration {payload['epoch']}")
    if first == 1 and not runlog.records and val is not None:
        m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
        runlog.append({"iteration": 0, "env_steps": 0, "val_amota": float(m["AMOTA"]),
                       "val_recall": float(m["Recall"]), "seconds": 0.0})
        best = {"iteration": 0, "amota": float(m["AMOTA"])}
        save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                       extra={"iteration": 0})
        log(f"iteration 0 (initial policy): val AMOTA {m['AMOTA']:.4f}")
    remaining = n_iter - first + 1
    if remaining > 0:
        collector = make_collector(config, actor, train_data, env_cfg, first=first,
                                   iterations=remaining)
        bar = progress(range(remaining), desc=config.algorithm, enabled=config.progress)
        it = iter(bar)
        t0 = time.perf_counter()
        for i, batch in zip(range(first, n_iter + 1), collector, strict=False):
            net.train()
            if config.credit == "detection":
                detection_advantage(batch, value)
            else:
                with torch.no_grad():
                    gae(batch)
            stats = update(batch, actor=actor, value=value, net=net, optimizer=optimizer,
                           config=config)
            env_steps += batch.numel()
            rec = {"iteration": i, "env_steps": env_steps,
                   "mean_reward": float(batch["next", "reward"].mean()),
                   "std": float(net.log_std.detach().exp().mean()), **stats}
            if val is not None and (i % config.eval_every == 0 or i == n_iter):
                m = evaluate_policy(val, net, config=env_cfg, protocol=config.protocol)
                rec.update(val_amota=float(m["AMOTA"]), val_recall=float(m["Recall"]))
                if rec["val_amota"] > best["amota"]:
                    best = {"iteration": i, "amota": rec["val_amota"]}
                    save_pg_policy(out / "best_policy.pt", net, action_scale=action_scale,
                                   extra={"iteration": i})
            wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            rec["seconds"] = wall
            runlog.append(rec)
            save_checkpoint(out / "last.pt", epoch=i, modules={"net": net, "value": value},
                            optimizers={"adam": optimizer}, history=runlog.records,
                            extra={"best": best, "env_steps": env_steps, "wall": wall,
                                   "config": to_dict(config)})
            plot_learning_curve(runlog.records, out / "curve.png", x="iteration",
                                panels=(("mean_reward",), ("val_amota",), ("std",)),
                                title=f"{config.algorithm} ({config.data.source})")
            log(f"iteration {i}: reward {rec['mean_reward']:.4f}, std {rec['std']:.3f}"
                + (f", val AMOTA {rec['val_amota']:.4f}" if "val_amota" in rec else ""))
            next(it, None)
        collector.shutdown()
        if hasattr(bar, "close"):
            bar.close()
    if config.checkpoint and (out / "best_policy.pt").is_file():
        payload = torch.load(out / "best_policy.pt", weights_only=True)
        atomic_torch_save({**payload, "env_steps": env_steps, "wall_seconds": wall},
                          config.checkpoint)
    return {"best": best, "history": runlog.records, "env_steps": env_steps, "wall": wall,
            "out_dir": str(out)}


def main(argv, update: UpdateFn, algorithm: str) -> int:
    parser = argparse.ArgumentParser(prog=f"python -m learners.{algorithm}")
    parser.add_argument("--config", required=True, help="YAML file (PGConfig)")
    parser.add_argument("--resume", action="store_true", help="continue from out_dir/last.pt")
    parser.add_argument("--iterations", type=int, default=None, help="override iterations")
    parser.add_argument("--init-policy", default=None, help="override init_policy")
    parser.add_argument("--out-dir", default="", help="override out_dir")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--set", nargs="*", default=(), metavar="KEY=VALUE",
                        help="override top-level config fields (VALUE read as YAML)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config, PGConfig)
        if args.set:
            fields = to_dict(config)
            for item in args.set:
                key, sep, value = item.partition("=")
                if not sep or key not in fields:
                    raise ValueError(f"--set needs KEY=VALUE with a config field, got {item!r}")
                fields[key] = yaml.safe_load(value) if value else ""
            config = from_dict(PGConfig, fields, where="--set")
        changes = {"algorithm": algorithm}
        if args.out_dir:
            changes["out_dir"] = args.out_dir
        if args.init_policy is not None:
            changes["init_policy"] = args.init_policy
        if args.no_progress:
            changes["progress"] = False
        config = dataclasses.replace(config, **changes)
        summary = run(config, update, resume=args.resume, iterations=args.iterations)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"best iteration {summary['best']['iteration']}: val AMOTA "
          f"{summary['best']['amota']:.4f}; {summary['env_steps']} env steps, "
          f"{summary['wall']:.0f} s; outputs in {summary['out_dir']}")
    return 0
