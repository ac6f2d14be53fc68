"""The data every learner trains and evaluates on, and the tracker it trains behind.

- :class:`DataConfig`: where the data comes from (synthetic seeds, or a V2V4Real split with
  held-out TRAIN sequences; the test split is only reported, never used for a choice);
- :class:`TrackerSpec`: the tracker configuration, named as a run config names it
  (``preset``, ``overrides``, optional ``existence`` checkpoint; ``trackenv track --config``);
- :func:`load_sets` / :func:`load_eval_sets`: the :class:`trackenv.envs.track_data.TrackData` of
  each part, the evaluated parts as :class:`EvalSet` (data, labels, sequence map, oracle
  residuals);
- :func:`track_policy` / :func:`evaluate_policy`: whole-sequence tracking through
  :func:`trackenv.envs.rollout.rollout_tracks` (the env's own step) with the network's
  deterministic action ``tanh(z)``, the constant covariance or the true residuals, and its metrics;
- :func:`save_policy_file`: the policy file
  :func:`trackenv.policy.covariance_network.load_policy` reads.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from learners.checks import check_numbers
from learners.common import atomic_torch_save
from trackenv.config_io import to_dict
from trackenv.data.v2v4real import SeqMapEntry, TrackTable, load_label_folder
from trackenv.envs import functional as core
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import CHECKPOINT_FORMAT, CovarianceNet, covariance_module
from trackenv.tracker import TrackerConfig
from trackenv.tracker.existence_model import load_existence

__all__ = [
    "DataConfig",
    "TrackerSpec",
    "INPUTS",
    "EvalSet",
    "subset",
    "load_sets",
    "load_eval_sets",
    "blanked",
    "track_policy",
    "evaluate_policy",
    "save_policy_file",
]

_PRESETS = ("ab3dmot", "dmstrack")
INPUTS = ("score", "cav")  # observation entries an ablation may blank out


# ----------------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class DataConfig:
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
        check_numbers(self)
        if self.source not in ("synthetic", "v2v4real"):
            raise ValueError(f"source must be 'synthetic' or 'v2v4real', got {self.source!r}")
        if self.source == "v2v4real" and not self.root:
            raise ValueError("source 'v2v4real' needs root (the folder with detections/, labels/)")
        sizes = (self.synth_sequences, self.synth_val_sequences, self.synth_test_sequences,
                 self.synth_frames)
        if min(sizes) < 1:
            raise ValueError(f"synthetic sequence counts and frames must be >= 1 ({sizes})")



@dataclass(frozen=True)
class TrackerSpec:
    """The tracker a learner trains and evaluates behind, as a run config names it.

    ``preset``: :meth:`trackenv.tracker.TrackerConfig.preset`; ``overrides``: any of its fields
    (``min_hits``, ``score_mode``, ``birth_score``, ``joseph``, ``capacity``, ``dtype``, ...);
    ``existence``: an existence checkpoint (:func:`trackenv.tracker.existence_model.load_existence`;
    relative to the working directory) whose model becomes the output score.
    """

    preset: str = "dmstrack"
    overrides: dict[str, Any] = field(default_factory=dict)
    existence: str | None = None

    def __post_init__(self):
        if self.preset not in _PRESETS:
            raise ValueError(f"tracker.preset must be one of {_PRESETS} ({self.preset!r})")
        if not isinstance(self.overrides, dict):
            raise ValueError(f"tracker.overrides must be a mapping ({self.overrides!r})")

    def tracker_config(self) -> TrackerConfig:
        """The full configuration (errors name the bad field)."""
        fields = {**TrackerConfig.preset(self.preset).to_dict(), **self.overrides}
        if self.existence is not None:
            fields["existence"], fields["existence_hidden"] = load_existence(self.existence)
        try:
            return TrackerConfig.from_dict(fields)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"tracker.overrides: {exc}") from None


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


def _synthetic_set(d: DataConfig, *, seed: int, sequences: int, split: str) -> EvalSet:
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


def _v2v4real_set(d: DataConfig, split: str, names=None) -> EvalSet:
    data = core.load_v2v4real(d.root, split=split, cavs=d.cavs, detector=d.detector)
    if names is not None:
        data = subset(data, names)
    labels = load_label_folder(Path(d.root) / "labels" / split, list(data.entries))
    return EvalSet(data, labels, data.entries)


def load_eval_sets(d: DataConfig, *, test: bool = False):
    """``(train_set, val_set, test_set)`` as :class:`EvalSet` (the training part with its labels,
    e.g. for per-detection targets); ``val_set`` is None without held-out sequences,
    ``test_set`` None unless ``test``."""
    if d.source == "synthetic":
        train = _synthetic_set(d, seed=d.synth_seed, sequences=d.synth_sequences, split="train")
        val = _synthetic_set(d, seed=d.synth_seed + 1, sequences=d.synth_val_sequences,
                             split="train")
        tst = (_synthetic_set(d, seed=d.synth_test_seed, sequences=d.synth_test_sequences,
                              split="test") if test else None)
        return train, val, tst
    full = core.load_v2v4real(d.root, split=d.split, cavs=d.cavs, detector=d.detector)
    labels = load_label_folder(Path(d.root) / "labels" / d.split, list(full.entries))
    held = set(d.val_sequences)

    def part(names) -> EvalSet:
        data = subset(full, names)
        return EvalSet(data, {n: labels[n] for n in data.names}, data.entries)

    train = part([n for n in full.names if n not in held])
    val = part(sorted(held)) if held else None
    tst = _v2v4real_set(d, d.test_split) if test else None
    return train, val, tst


def load_sets(d: DataConfig, *, test: bool = False):
    """``(train_data, val_set, test_set)``: :func:`load_eval_sets` with the training part as its
    :class:`trackenv.envs.functional.TrackData` only."""
    train, val, tst = load_eval_sets(d, test=test)
    return train.data, val, tst


# ----------------------------------------------------------------------------------- tracking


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


def blanked(module, blank=()):
    """``module`` (a TensorDict policy) applied to the observation with the entries named in
    ``blank`` (:data:`INPUTS`) replaced by zeros (an ablation); ``module`` itself without."""
    bad = sorted(set(blank) - set(INPUTS))
    if bad:
        raise ValueError(f"blank_inputs may name {INPUTS}, got {bad[0]!r}")
    if not blank:
        return module

    def policy(obs: TensorDictBase) -> TensorDictBase:
        seen = obs.clone(False)
        for key in blank:
            seen[key] = torch.zeros_like(obs[key])
        return module(seen)

    return policy


def track_policy(es: EvalSet, net: CovarianceNet | None, *, config: core.EnvConfig,
                 oracle: bool = False, blank=()) -> dict[str, TrackTable]:
    """Whole-sequence tracking of ``es`` with the network's deterministic action ``tanh(z)``
    (``net``; its inputs ``blank`` zeroed), the constant covariance (``net`` None) or the true
    residuals (``oracle``)."""
    cfg = dataclasses.replace(config, window=None)
    if oracle:
        if es.oracle is None:
            raise ValueError("this data has no oracle residuals (synthetic only)")
        policy = _oracle_policy(es, cfg.action_scale)
    else:
        policy = None if net is None else blanked(covariance_module(net.eval()), blank)
    return core.rollout_tracks(es.data.to(cfg.torch_dtype), config=cfg, policy=policy)


def evaluate_policy(es: EvalSet, net: CovarianceNet | None, *, config: core.EnvConfig,
                    protocol: str = "reference", oracle: bool = False, blank=()) -> dict:
    """The metrics of :func:`track_policy`'s tables under ``protocol``."""
    tables = track_policy(es, net, config=config, oracle=oracle, blank=blank)
    return evaluate(tables, es.labels, list(es.seqmap), protocol=protocol)


def save_policy_file(path, net: CovarianceNet, *, action_scale: float, extra=None) -> None:
    """The policy file (:func:`trackenv.policy.covariance_network.load_policy` reads it) with
    ``action_scale``."""
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), "action_scale": float(action_scale),
               **(extra or {})}
    atomic_torch_save(payload, path)

