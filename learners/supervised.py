"""Supervised learning of the covariance network through the differentiable multi-sensor KF.

DMSTrack's training (``docs/tracker-spec.md``, "Training loss"): the tracker runs over
sub-sequences of ``T`` frames (truncated BPTT: the track bank is detached between windows); after
each frame's updates the ground-truth boxes are greedily matched to the live tracks by BEV centre
distance, pairs closer than ``gate`` contribute ``|| x[:7] - gt ||_2`` (yaw difference after the
orientation correction), and the window's loss is the sum divided by the number of pairs.
Gradients flow through every prediction, update and birth of the window into the network's
residuals ``s = action_scale * tanh(z)``, ``d = (sqrt(diag(P0_def)) + s)^2`` (clamped),
``P0 = diag(d)``, ``R = diag(d[:7])``.

The filter runs batched over ``B`` lanes (segments of sequences) in lockstep, on the compact
covariance of :mod:`trackenv.kalman` and the association of :mod:`trackenv.association`; the
network's residuals depend only on the detections, so one forward pass per window gives them all.
The same code without gradients is the evaluation tracker (validation AMOTA on held-out train
sequences; the test split is only ever reported).

Usage::

    python -m learners.supervised --config configs/supervised_v2v4real.yaml [--resume]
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

from learners.common import (
    RunLog,
    add_learner_arguments,
    atomic_torch_save,
    atomic_write_text,
    learner_overrides,
    plot_learning_curve,
    progress,
    resume_checkpoint,
    save_checkpoint,
    ship_policy,
)
from trackenv import geometry, kalman
from trackenv.association import associate
from trackenv.config import load_config, to_dict
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
    load_label_folder,
    read_seqmap,
)
from trackenv.features import positional_feature
from trackenv.metrics import evaluate
from trackenv.policy import CHECKPOINT_FORMAT, CovarianceNet, CovarianceNetConfig, load_policy

__all__ = [
    "FilterParams",
    "DataConfig",
    "SupervisedConfig",
    "SequenceTensors",
    "sequence_tensors",
    "Lanes",
    "load_v2v4real",
    "load_synthetic",
    "make_lanes",
    "load_data",
    "observation",
    "variances",
    "init_bank",
    "predict_bank",
    "update_bank",
    "end_frame",
    "loss_pairs",
    "run_tracker",
    "evaluate_sequences",
    "train_epoch",
    "detection_errors",
    "nll_epoch",
    "save_shipped_policy",
    "freeze_velocity",
    "report",
    "train",
    "main",
]

INPUTS = ("score", "cav")  # observation entries an ablation may blank out
# Validation metric that picks the epoch: AMOTA, or the recall of all output boxes (AMOTA is a
# sum over the recall levels 1/40, 2/40, ... that the tracks reach, so the highest reachable
# level, set by this recall, dominates it), ties broken by AMOTA.
SELECT = ("amota", "recall")
# "tracking": DMSTrack's loss through the filter; "nll": per-detection Gaussian negative
# log-likelihood of the detection's error against its ground-truth box (and of the zero initial
# velocity against the true one), which makes d the expected squared error given the features.
LOSSES = ("tracking", "nll")


# ----------------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class FilterParams:
    """The ``dmstrack`` preset of the tracker spec (float32 filter, GIoU 3D, Hungarian)."""

    q: tuple[float, ...] = (1.0,) * 7 + (0.01,) * 3  # diag Q
    p0_default: tuple[float, ...] = (1.0,) * 10  # diag P0_def (R_def = its first 7)
    min_variance: float = 0.01
    metric: str = "giou_3d"
    threshold: float = -0.2
    algorithm: str = "hungarian"
    min_hits: int = 3
    max_age: int = 2
    capacity: int = 192  # track slots per lane

    def __post_init__(self):
        if len(self.q) != kalman.DIM_X or len(self.p0_default) != kalman.DIM_X:
            raise ValueError(f"q and p0_default need {kalman.DIM_X} values, got "
                             f"{len(self.q)} and {len(self.p0_default)}")
        if min(self.p0_default) <= 0 or min(self.q) < 0:
            raise ValueError(f"p0_default must be > 0 and q >= 0 ({self.p0_default}, {self.q})")
        if self.min_hits < 0 or self.max_age < 1 or self.capacity < 1:
            raise ValueError(f"bad life cycle: min_hits={self.min_hits}, max_age={self.max_age}, "
                             f"capacity={self.capacity}")


@dataclass(frozen=True)
class DataConfig:
    """Where the data comes from.

    ``source``: ``"v2v4real"`` (folders ``detections`` per CAV, ego first, ``labels`` with its
    ``seqmap.txt``; ``val_sequences`` of them are held out for choosing the epoch) or
    ``"synthetic"`` (:func:`trackenv.data.synthetic.generate`: ``synth_sequences`` training
    sequences of seed ``synth_seed``, ``synth_val_sequences`` validation sequences of seed
    ``synth_seed + 1``, and ``synth_test_sequences`` test sequences of ``synth_test_seed``, each
    ``synth_frames`` long). ``use_poses``: give the network the CAV poses (synthetic only).
    ``test_detections``/``test_labels``: the split that is only reported (V2V4Real test).
    """

    source: str = "synthetic"
    detections: tuple[str, ...] = ()
    labels: str = ""
    val_sequences: tuple[str, ...] = ()
    test_detections: tuple[str, ...] = ()
    test_labels: str = ""
    synth_seed: int = 0
    synth_sequences: int = 8
    synth_val_sequences: int = 2
    synth_test_seed: int = 1000
    synth_test_sequences: int = 4
    synth_frames: int = 150
    use_poses: bool = False

    def __post_init__(self):
        if self.source not in ("v2v4real", "synthetic"):
            raise ValueError(f"source must be 'v2v4real' or 'synthetic', got {self.source!r}")
        if self.source == "v2v4real" and not (self.detections and self.labels):
            raise ValueError("source 'v2v4real' needs detections (one folder per CAV) and labels")
        if min(self.synth_sequences, self.synth_val_sequences, self.synth_frames) < 1:
            raise ValueError("synthetic sequence counts and frames must be >= 1")


@dataclass(frozen=True)
class SupervisedConfig:
    """Everything of one supervised run (``configs/supervised_*.yaml`` field for field).

    ``window``: frames per truncated-BPTT window; ``segment_frames``: lane length (sequences are
    cut into segments at a random offset each epoch, each segment a fresh tracker);
    ``batch_segments``: lanes run together (one optimiser step per window). ``gate``: the loss's
    BEV matching distance (m). ``blank_inputs``: observation entries replaced by zeros (ablation:
    ``score``, ``cav``). ``constant``: no training, the constant covariance (ablation row).
    ``select``: the validation metric that picks the epoch.
    """

    data: DataConfig = field(default_factory=DataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    filter: FilterParams = field(default_factory=FilterParams)
    action_scale: float = 1.0
    window: int = 10
    segment_frames: int = 100
    batch_segments: int = 8
    epochs: int = 20
    lr: float = 1e-3
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    gate: float = 2.0
    seed: int = 0
    blank_inputs: tuple[str, ...] = ()
    constant: bool = False
    select: str = "recall"
    loss: str = "tracking"
    learn_velocity: bool = True
    nll_batch: int = 4096
    protocol: str = "reference"
    out_dir: str = "runs/supervised"
    checkpoint: str = ""
    threads: int = 1
    progress: bool = True

    def __post_init__(self):
        if self.window < 1 or self.segment_frames < self.window or self.batch_segments < 1:
            raise ValueError(f"need window >= 1, segment_frames >= window, batch_segments >= 1 "
                             f"({self.window}, {self.segment_frames}, {self.batch_segments})")
        if self.epochs < 0 or not self.lr > 0 or self.weight_decay < 0 or not self.grad_clip > 0:
            raise ValueError(f"bad optimiser settings: epochs={self.epochs}, lr={self.lr}, "
                             f"weight_decay={self.weight_decay}, grad_clip={self.grad_clip}")
        if not self.gate > 0 or not self.action_scale > 0:
            raise ValueError(f"gate and action_scale must be > 0 ({self.gate}, "
                             f"{self.action_scale})")
        bad = sorted(set(self.blank_inputs) - set(INPUTS))
        if bad:
            raise ValueError(f"blank_inputs may name {INPUTS}, got {bad[0]!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.nll_batch < 1:
            raise ValueError(f"nll_batch must be >= 1, got {self.nll_batch}")
        if self.select not in SELECT:
            raise ValueError(f"select must be one of {SELECT}, got {self.select!r}")


# ----------------------------------------------------------------------------------- data


@dataclass(frozen=True)
class SequenceTensors:
    """One sequence as padded arrays (numpy): ``T`` frames, ``C`` CAVs, ``D``/``G`` padded.

    ``boxes (T, C, D, 7)`` float32 internal order, ``score (T, C, D)``, ``mask (T, C, D)`` bool
    (detections in file order within a frame), ``pose (T, C, 4)``, ``pose_valid (T, C)``,
    ``bev (T, C, D, ch, S, S)`` or None, ``oracle (T, C, D, 10)`` residuals or None,
    ``gt (T, G, 7)``, ``gt_mask (T, G)``, ``labels`` the ground-truth table; ``pos``,
    ``pos_valid (T, C, D, 18)`` the positional feature
    (:func:`trackenv.features.positional_feature`).
    """

    name: str
    boxes: np.ndarray
    score: np.ndarray
    mask: np.ndarray
    pose: np.ndarray
    pose_valid: np.ndarray
    pos: np.ndarray
    pos_valid: np.ndarray
    bev: np.ndarray | None
    oracle: np.ndarray | None
    gt: np.ndarray
    gt_mask: np.ndarray
    labels: TrackTable

    @property
    def num_frames(self) -> int:
        return int(self.boxes.shape[0])


def _rank_in_frame(frame: np.ndarray) -> np.ndarray:
    """Position of each row among the rows of its frame, in file order ``(N,)``."""
    order = np.argsort(frame, kind="stable")
    sorted_f = frame[order]
    start = np.searchsorted(sorted_f, sorted_f, side="left")
    rank = np.empty_like(frame)
    rank[order] = np.arange(len(frame)) - start
    return rank


def _scatter(frame, rank, values, shape, dtype):
    out = np.zeros(shape + values.shape[1:], dtype=dtype)
    out[frame, rank] = values
    return out


def sequence_tensors(name: str, n_frames: int, tables: list[DetectionTable], labels: TrackTable,
                     *, pose=None, bev=None, oracle=None) -> SequenceTensors:
    """Pad one sequence of ``n_frames`` frames: ``tables`` one per CAV (receiver first);
    ``pose (C, T, 4)`` or None (only the receiver's identity pose known), ``bev``/``oracle`` a
    list per CAV aligned with the rows of its table."""
    c = len(tables)
    ranks = [_rank_in_frame(t.frame) for t in tables]
    d = max([int(r.max()) + 1 for r in ranks if len(r)] + [1])
    boxes = np.zeros((n_frames, c, d, 7), np.float32)
    score = np.zeros((n_frames, c, d), np.float32)
    mask = np.zeros((n_frames, c, d), bool)
    bev_out = oracle_out = None
    if bev is not None:
        bev_out = np.zeros((n_frames, c, d) + bev[0].shape[1:], np.float32)
    if oracle is not None:
        oracle_out = np.zeros((n_frames, c, d, kalman.DIM_X), np.float32)
    for k, (t, r) in enumerate(zip(tables, ranks, strict=True)):
        boxes[t.frame, k, r] = geometry.file_to_internal(t.box3d).astype(np.float32)
        score[t.frame, k, r] = t.score
        mask[t.frame, k, r] = True
        if bev is not None:
            bev_out[t.frame, k, r] = bev[k]
        if oracle is not None:
            oracle_out[t.frame, k, r] = oracle[k]
    g_rank = _rank_in_frame(labels.frame)
    g = max(int(g_rank.max()) + 1 if len(g_rank) else 1, 1)
    gt = _scatter(labels.frame, g_rank, geometry.file_to_internal(labels.box3d), (n_frames, g),
                  np.float32)
    gt_mask = _scatter(labels.frame, g_rank, np.ones(len(g_rank), bool), (n_frames, g), bool)
    if pose is None:
        pose_arr = np.zeros((n_frames, c, 4), np.float32)
        pose_valid = np.zeros((n_frames, c), bool)
        pose_valid[:, 0] = True  # the receiver's own pose is the identity
    else:
        pose_arr = np.ascontiguousarray(np.asarray(pose, np.float32).transpose(1, 0, 2))
        pose_valid = np.ones((n_frames, c), bool)
    pos, pos_ok = positional_feature(torch.from_numpy(boxes),
                                     torch.from_numpy(pose_arr)[:, :, None],
                                     torch.from_numpy(pose_valid)[:, :, None])
    return SequenceTensors(name, boxes, score, mask, pose_arr, pose_valid, pos.numpy(),
                           pos_ok.numpy(), bev_out, oracle_out, gt, gt_mask, labels)


def load_v2v4real(detections, labels, *, names=None) -> list[SequenceTensors]:
    """The V2V4Real sequences of ``labels/seqmap.txt`` (only ``names`` if given)."""
    seqmap = read_seqmap(Path(labels) / "seqmap.txt")
    if names is not None:
        missing = sorted(set(names) - {e.name for e in seqmap})
        if missing:
            raise ValueError(f"sequence {missing[0]!r} is not in {labels}/seqmap.txt")
        seqmap = [e for e in seqmap if e.name in set(names)]
    dets = load_detection_folders(list(detections), seqmap)
    labs = load_label_folder(labels, seqmap)
    return [sequence_tensors(e.name, e.num_frames, dets[e.name], labs[e.name]) for e in seqmap]


def load_synthetic(*, seed: int, sequences: int, frames: int, split: str,
                   use_poses: bool) -> list[SequenceTensors]:
    """Synthetic sequences (poses if ``use_poses``, BEV maps and oracle residuals always)."""
    from trackenv.data.synthetic import SynthConfig, generate, oracle_residuals

    scen = generate(SynthConfig.default(sequences=sequences, frames=frames), seed=seed,
                    split=split)
    out = []
    for s in scen.sequences:
        out.append(sequence_tensors(
            f"{s.name}", s.num_frames, list(s.detections), s.labels,
            pose=s.cav_pose if use_poses else None, bev=[c.bev for c in s.cav],
            oracle=[oracle_residuals(c.noise_std) for c in s.cav]))
    return out


@dataclass(frozen=True)
class Lanes:
    """``B`` lanes of ``L`` frames as torch tensors (shapes of :class:`SequenceTensors` with a
    leading ``B``); ``valid (B, L)`` marks real frames; ``origin`` names ``(sequence, first)``."""

    boxes: torch.Tensor
    score: torch.Tensor
    mask: torch.Tensor
    pose: torch.Tensor
    pose_valid: torch.Tensor
    pos: torch.Tensor
    pos_valid: torch.Tensor
    bev: torch.Tensor | None
    oracle: torch.Tensor | None
    gt: torch.Tensor
    gt_mask: torch.Tensor
    valid: torch.Tensor
    origin: tuple[tuple[str, int], ...]


def _pad_to(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    out = np.zeros(shape, a.dtype)
    out[tuple(slice(0, n) for n in a.shape)] = a
    return out


def make_lanes(pieces: list[tuple[SequenceTensors, int, int]]) -> Lanes:
    """Stack sequence pieces ``(seq, first, length)`` into padded lanes."""
    n_l = max(n for _, _, n in pieces)
    n_c = max(s.boxes.shape[1] for s, _, _ in pieces)
    n_d = max(s.boxes.shape[2] for s, _, _ in pieces)
    n_g = max(s.gt.shape[1] for s, _, _ in pieces)

    def stack(attr, tail):
        if getattr(pieces[0][0], attr) is None:
            return None
        arrs = [getattr(s, attr)[a:a + n] for s, a, n in pieces]
        return torch.from_numpy(np.stack([_pad_to(x, (n_l,) + tail(x)) for x in arrs]))

    valid = np.zeros((len(pieces), n_l), bool)
    for i, (_, _, n) in enumerate(pieces):
        valid[i, :n] = True
    return Lanes(
        boxes=stack("boxes", lambda x: (n_c, n_d, 7)),
        score=stack("score", lambda x: (n_c, n_d)),
        mask=stack("mask", lambda x: (n_c, n_d)),
        pose=stack("pose", lambda x: (n_c, 4)),
        pose_valid=stack("pose_valid", lambda x: (n_c,)),
        pos=stack("pos", lambda x: (n_c, n_d, 18)),
        pos_valid=stack("pos_valid", lambda x: (n_c, n_d, 18)),
        bev=stack("bev", lambda x: (n_c, n_d) + x.shape[3:]),
        oracle=stack("oracle", lambda x: (n_c, n_d, kalman.DIM_X)),
        gt=stack("gt", lambda x: (n_g, 7)),
        gt_mask=stack("gt_mask", lambda x: (n_g,)),
        valid=torch.from_numpy(valid),
        origin=tuple((s.name, a) for s, a, _ in pieces),
    )


def observation(lanes: Lanes, frames: slice, *, blank=()) -> dict[str, torch.Tensor]:
    """The network's observation for ``frames`` of every lane: ``pos (B, t, C, D, 18)``,
    ``pos_valid``, ``score``, ``cav`` (int64), ``det_mask`` ``(B, t, C, D)``, ``bev`` if any.
    Entries named in ``blank`` are zeros."""
    score = lanes.score[:, frames]
    n_c = score.shape[2]
    cav = torch.arange(n_c).view(1, 1, n_c, 1).expand(score.shape)
    obs = {"pos": lanes.pos[:, frames], "pos_valid": lanes.pos_valid[:, frames], "score": score,
           "cav": cav,
           "det_mask": lanes.mask[:, frames]}
    if lanes.bev is not None:
        obs["bev"] = lanes.bev[:, frames]
    for key in blank:
        obs[key] = torch.zeros_like(obs[key])
    return obs


def _net_on_valid(net: CovarianceNet, obs: dict) -> torch.Tensor:
    """``net`` on the valid detections only: per CAV ``c`` its ``N_c`` valid entries are packed
    into row ``c`` of a ``(1, C, max N_c)`` observation, and the output ``(..., C, D, 10)`` is
    scattered back (0 at padded detections)."""
    mask = obs["det_mask"]
    n_c, n_d = mask.shape[-2:]
    lead = mask.shape[:-2]
    flat_mask = mask.reshape((-1, n_c, n_d)).transpose(0, 1).reshape(n_c, -1)  # (C, n D)
    index = [torch.nonzero(flat_mask[c]).squeeze(-1) for c in range(n_c)]
    width = max(max(len(i) for i in index), 1)
    packed_idx = torch.zeros((n_c, width), dtype=torch.int64)
    packed_ok = torch.zeros((n_c, width), dtype=torch.bool)
    for c, i in enumerate(index):
        packed_idx[c, :len(i)] = i
        packed_ok[c, :len(i)] = True
    rows = torch.arange(n_c).unsqueeze(-1)
    packed = {}
    for key in net.config.in_keys:
        v = obs[key]
        tail = v.shape[len(lead) + 2:]
        v = v.reshape((-1, n_c, n_d) + tail).transpose(0, 1).reshape((n_c, -1) + tail)
        packed[key] = v[rows, packed_idx].unsqueeze(0)
    packed["det_mask"] = packed_ok.unsqueeze(0)
    z = net(*(packed[k] for k in net.config.in_keys))[0]  # (C, width, 10)
    out = z.new_zeros((n_c, flat_mask.shape[1], kalman.DIM_X))
    out = out.index_put((rows.expand(n_c, width)[packed_ok], packed_idx[packed_ok]), z[packed_ok])
    n = flat_mask.shape[1] // n_d
    return out.reshape(n_c, n, n_d, kalman.DIM_X).transpose(0, 1).reshape(
        lead + (n_c, n_d, kalman.DIM_X))


def variances(net: CovarianceNet | None, obs: dict, params: FilterParams, *,
              action_scale: float, residuals: torch.Tensor | None = None) -> torch.Tensor:
    """Per-detection diagonal ``d (..., C, D, 10)``: ``d = (sqrt(p0) + s)^2`` clamped, with
    ``s = action_scale tanh(net(obs))``, or the given ``residuals``, or 0 (constant)."""
    mask = obs["det_mask"]
    if residuals is None and net is None:
        residuals = torch.zeros(mask.shape + (kalman.DIM_X,))
    elif residuals is None:
        residuals = action_scale * torch.tanh(_net_on_valid(net, obs))
    return kalman.diagonal_from_residuals(residuals.float(), params.p0_default,
                                          min_variance=params.min_variance)


# ----------------------------------------------------------------------------------- filter
#
# The track bank of ``B`` lanes, ``K`` slots: a dict of tensors, live tracks first in creation
# order (so association sees them in the order AB3DMOT's list holds them).
#   x (B, K, 10), Pc (B, K, 16) compact covariance, alive (B, K), hits, since (B, K) int64,
#   score (B, K), ids (B, K) int64, next_id (B,), frame_count (B,)


def init_bank(n_lanes: int, params: FilterParams) -> dict[str, torch.Tensor]:
    """An empty track bank."""
    b, k = n_lanes, params.capacity
    zi = torch.zeros((b, k), dtype=torch.int64)
    return {"x": torch.zeros((b, k, kalman.DIM_X)), "Pc": torch.zeros((b, k, kalman.N_PACKED)),
            "alive": torch.zeros((b, k), dtype=torch.bool), "hits": zi, "since": zi.clone(),
            "score": torch.zeros((b, k)), "ids": zi.clone(),
            "next_id": torch.zeros(b, dtype=torch.int64),
            "frame_count": torch.zeros(b, dtype=torch.int64)}


def detach_bank(bank: dict) -> dict:
    """The bank cut from the graph (between windows)."""
    return {k: v.detach() for k, v in bank.items()}


def predict_bank(bank: dict, params: FilterParams) -> dict:
    """New frame: ``frame_count += 1``; ``x = F x``, ``P = F P F^T + Q``, yaw wrapped;
    ``since += 1`` for live tracks."""
    q = torch.tensor(params.q, dtype=bank["x"].dtype)
    x, pc = kalman.predict_cv(bank["x"], bank["Pc"], q)
    x = torch.cat([x[..., :3], geometry.wrap_angle(x[..., 3:4]), x[..., 4:]], -1)
    out = dict(bank)
    out.update(x=x, Pc=pc, since=bank["since"] + bank["alive"].long(),
               frame_count=bank["frame_count"] + 1)
    return out


def update_bank(bank: dict, boxes, score, mask, var, params: FilterParams) -> dict:
    """One CAV's detections ``boxes (B, D, 7)``, ``score``, ``mask (B, D)``, variances
    ``var (B, D, 10)``: associate (GIoU 3D, Hungarian, reject below the threshold), update the
    matched tracks (orientation-corrected prior yaw, ``R = diag(var[:7])``), then birth of the
    unmatched detections (``x = (z, 0)``, ``P0 = diag(var)``) after the live tracks."""
    x, pc, alive = bank["x"], bank["Pc"], bank["alive"]
    n_b, n_k = alive.shape
    m = associate(boxes, mask, x[..., :7], alive, metric=params.metric,
                  threshold=params.threshold, algorithm=params.algorithm)
    t2d = torch.from_numpy(m.trk_to_det)
    matched = t2d >= 0
    idx = t2d.clamp(min=0)
    z = torch.gather(boxes, 1, idx.unsqueeze(-1).expand(n_b, n_k, 7))
    r = torch.gather(var[..., :7], 1, idx.unsqueeze(-1).expand(n_b, n_k, 7))
    pre, obs = geometry.orientation_correction(x[..., 3], z[..., 3])
    x_pre = torch.cat([x[..., :3], pre.unsqueeze(-1), x[..., 4:]], -1)
    z = torch.cat([z[..., :3], obs.unsqueeze(-1), z[..., 4:]], -1)
    x_upd, pc_upd = kalman.update_cv(x_pre, pc, z, r, joseph=False)
    x_upd = torch.cat([x_upd[..., :3], geometry.wrap_angle(x_upd[..., 3:4]), x_upd[..., 4:]], -1)
    mk = matched.unsqueeze(-1)
    x = torch.where(mk, x_upd, x)
    pc = torch.where(mk, pc_upd, pc)
    hits = bank["hits"] + matched.long()
    since = torch.where(matched, 0, bank["since"])
    trk_score = torch.where(matched, torch.gather(score, 1, idx), bank["score"])
    ids, next_id = bank["ids"], bank["next_id"]
    if m.num_births.sum() > 0:
        n_alive = alive.sum(-1).numpy()
        if int((n_alive + m.num_births).max()) > n_k:
            raise ValueError(f"track bank full: capacity {n_k} < "
                             f"{int((n_alive + m.num_births).max())} tracks")
        lane = np.repeat(np.arange(n_b), m.num_births)
        j = np.concatenate([np.arange(n) for n in m.num_births])
        det = m.births[lane, j]
        slot = n_alive[lane] + j
        lane_t, slot_t, det_t = (torch.from_numpy(a) for a in (lane, slot, det))
        new_x = torch.cat([boxes[lane_t, det_t], boxes.new_zeros((len(lane), 3))], -1)
        new_pc = torch.cat([var[lane_t, det_t], var.new_zeros((len(lane), 6))], -1)
        x = x.index_put((lane_t, slot_t), new_x)
        pc = pc.index_put((lane_t, slot_t), new_pc)
        alive = alive.index_put((lane_t, slot_t), torch.tensor(True))
        hits = hits.index_put((lane_t, slot_t), torch.tensor(1))
        since = since.index_put((lane_t, slot_t), torch.tensor(0))
        trk_score = trk_score.index_put((lane_t, slot_t), score[lane_t, det_t])
        ids = ids.index_put((lane_t, slot_t), next_id[lane_t] + torch.from_numpy(j))
        next_id = next_id + torch.from_numpy(m.num_births)
    out = dict(bank)
    out.update(x=x, Pc=pc, alive=alive, hits=hits, since=since, score=trk_score, ids=ids,
               next_id=next_id)
    return out


def end_frame(bank: dict, params: FilterParams) -> tuple[dict, torch.Tensor]:
    """Output rule and death after all CAVs: returns the bank (dead tracks removed, live ones
    compacted in creation order) and ``out (B, K)``, the slots emitted this frame (indices of
    the bank *before* compaction)."""
    alive, since, hits = bank["alive"], bank["since"], bank["hits"]
    young = (bank["frame_count"] <= params.min_hits).unsqueeze(-1)
    out = alive & (since < params.max_age) & ((hits >= params.min_hits) | young)
    keep = alive & (since < params.max_age)
    order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)
    new = dict(bank)
    for key in ("x", "Pc", "hits", "since", "score", "ids"):
        v = bank[key]
        index = order.view(order.shape + (1,) * (v.dim() - 2)).expand_as(v)
        new[key] = torch.gather(v, 1, index)
    new["alive"] = torch.gather(keep, 1, order)
    return new, out


def loss_pairs(bank: dict, gt, gt_mask, gate: float) -> tuple[torch.Tensor, int]:
    """DMSTrack's loss terms of one frame: greedy BEV-centre matching of ``gt (B, G, 7)`` to the
    live tracks (pairs by increasing distance, first come first served, distance < ``gate``);
    returns ``(sum of || x[:7] - gt ||_2 over the pairs, number of pairs)``."""
    x, alive = bank["x"], bank["alive"]
    with torch.no_grad():
        dist = geometry.center_distance_bev(gt.unsqueeze(2), x[..., :7].unsqueeze(1))
        ok = gt_mask.unsqueeze(2) & alive.unsqueeze(1) & (dist < gate)
    b, g, k = (t.numpy() for t in torch.nonzero(ok, as_tuple=True))
    if len(b) == 0:
        return x.new_zeros(()), 0
    dv = dist.numpy()[b, g, k]
    order = np.lexsort((dv, b))
    used_g, used_k, keep = set(), set(), []
    for i in order.tolist():
        kg, kk = (b[i], g[i]), (b[i], k[i])
        if kg in used_g or kk in used_k:
            continue
        used_g.add(kg)
        used_k.add(kk)
        keep.append(i)
    keep = np.asarray(keep)
    bt, gt_i, kt = (torch.from_numpy(a[keep]) for a in (b, g, k))
    trk = x[bt, kt, :7]
    ref = gt[bt, gt_i]
    pre, obs = geometry.orientation_correction(trk[:, 3], ref[:, 3])
    diff = torch.cat([trk[:, :3] - ref[:, :3], (pre - obs).unsqueeze(-1), trk[:, 4:] - ref[:, 4:]],
                     -1)
    # || x[:7] - gt ||_2 (a tiny epsilon keeps the gradient finite at 0)
    return torch.sqrt((diff * diff).sum(-1) + 1e-12).sum(), len(keep)


# ----------------------------------------------------------------------------------- running


def run_tracker(sequences: list[SequenceTensors], *, net: CovarianceNet | None,
                params: FilterParams, action_scale: float, blank=(), oracle: bool = False,
                chunk: int = 50) -> dict[str, TrackTable]:
    """The tracker without gradients over whole sequences (one lane each); the result tables
    ``{name: TrackTable}`` in the evaluation's format. ``oracle``: use the data's residuals."""
    lanes = make_lanes([(s, 0, s.num_frames) for s in sequences])
    n_b, n_l, n_c = lanes.boxes.shape[:3]
    bank = init_bank(n_b, params)
    rows: list[tuple[np.ndarray, ...]] = []
    with torch.no_grad():
        for start in range(0, n_l, chunk):
            frames = slice(start, min(start + chunk, n_l))
            obs = observation(lanes, frames, blank=blank)
            res = lanes.oracle[:, frames] if oracle else None
            var = variances(net, obs, params, action_scale=action_scale, residuals=res)
            for t in range(frames.stop - frames.start):
                f = start + t
                bank = predict_bank(bank, params)
                for c in range(n_c):
                    bank = update_bank(bank, lanes.boxes[:, f, c], lanes.score[:, f, c],
                                       lanes.mask[:, f, c], var[:, t, c], params)
                emitted = bank
                bank, out = end_frame(bank, params)
                out = out & lanes.valid[:, f].unsqueeze(-1)
                lane, slot = (a.numpy() for a in torch.nonzero(out, as_tuple=True))
                rows.append((lane, np.full(len(lane), f), emitted["ids"][lane, slot].numpy(),
                             emitted["x"][lane, slot, :7].numpy(),
                             emitted["score"][lane, slot].numpy()))
    lane, frame, ids, box, score = (np.concatenate([r[i] for r in rows]) for i in range(5))
    tables = {}
    for i, s in enumerate(sequences):
        sel = lane == i
        n = int(sel.sum())
        tables[s.name] = TrackTable(
            frame=frame[sel].astype(np.int64), track_id=ids[sel].astype(np.int64),
            type=np.full(n, "Car"), truncation=np.zeros(n), occlusion=np.zeros(n),
            alpha=np.zeros(n), box2d=np.zeros((n, 4)),
            box3d=geometry.internal_to_file(box[sel].astype(np.float64)),
            score=score[sel].astype(np.float64))
    return tables


def evaluate_sequences(sequences: list[SequenceTensors], tables: dict[str, TrackTable], *,
                       protocol: str) -> dict:
    """The metrics of ``tables`` against the sequences' labels."""
    seqmap = [SeqMapEntry(s.name, 0, s.num_frames - 1) for s in sequences]
    return evaluate(tables, {s.name: s.labels for s in sequences}, seqmap, protocol=protocol)


def _segments(sequences: list[SequenceTensors], length: int, rng: np.random.Generator):
    """Cut every sequence into pieces of ``length`` frames starting at a random offset."""
    pieces = []
    for s in sequences:
        offset = int(rng.integers(0, length))
        starts = [0] + list(range(offset, s.num_frames, length))[int(offset == 0):]
        ends = starts[1:] + [s.num_frames]
        pieces += [(s, a, b - a) for a, b in zip(starts, ends, strict=True) if b - a > 0]
    return [pieces[i] for i in rng.permutation(len(pieces))]


def detection_errors(seq: SequenceTensors, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Each detection's error against its ground-truth box: ``err (T, C, D, 10)`` and
    ``ok (T, C, D)``.

    Per frame and CAV, detections and ground truth are matched greedily by BEV centre distance
    (pairs below ``gate``); ``err[:7] = det - gt`` (yaw after the orientation correction) and
    ``err[7:]`` the object's true displacement to the next frame (the error of a new track's zero
    velocity; not ok where the object is absent in the next frame).
    """
    n_t, n_c, n_d, _ = seq.boxes.shape
    err = np.zeros((n_t, n_c, n_d, kalman.DIM_X), np.float32)
    ok = np.zeros((n_t, n_c, n_d), bool)
    lab = seq.labels
    box = geometry.file_to_internal(lab.box3d)
    key = {(int(f), int(i)): box[r] for r, (f, i) in enumerate(zip(lab.frame, lab.track_id,
                                                                  strict=True))}
    rank = _rank_in_frame(lab.frame)
    gt_id = np.full(seq.gt_mask.shape, -1, np.int64)
    gt_id[lab.frame, rank] = lab.track_id
    for t in range(n_t):
        g_ok = seq.gt_mask[t]
        if not g_ok.any():
            continue
        for c in range(n_c):
            d_ok = seq.mask[t, c]
            dist = geometry.center_distance_bev(seq.boxes[t, c][:, None], seq.gt[t][None])
            cand = np.argwhere(d_ok[:, None] & g_ok[None] & (dist < gate))
            order = np.argsort(dist[cand[:, 0], cand[:, 1]], kind="stable")
            used_d, used_g = set(), set()
            for di, gi in cand[order].tolist():
                if di in used_d or gi in used_g:
                    continue
                used_d.add(di)
                used_g.add(gi)
                det, ref = seq.boxes[t, c, di], seq.gt[t, gi]
                pre, obs = geometry.orientation_correction(np.float64(det[3]), np.float64(ref[3]))
                e = det[:7] - ref[:7]
                e[3] = pre - obs
                nxt = key.get((t + 1, int(gt_id[t, gi])))
                if nxt is None:
                    continue
                err[t, c, di, :7] = e
                err[t, c, di, 7:] = nxt[:3] - ref[:3]
                ok[t, c, di] = True
    return err, ok


def _detection_pool(sequences: list[SequenceTensors], gate: float) -> dict:
    """All matched detections of ``sequences`` per CAV: ``{key: [tensor (N_c, ...)] per CAV}``
    with the observation keys, ``err (N_c, 10)``."""
    n_c = sequences[0].boxes.shape[1]
    parts: dict[str, list[list[np.ndarray]]] = {}
    for seq in sequences:
        err, ok = detection_errors(seq, gate)
        fields = {"pos": seq.pos, "pos_valid": seq.pos_valid, "score": seq.score, "err": err}
        if seq.bev is not None:
            fields["bev"] = seq.bev
        for k, v in fields.items():
            per_cav = parts.setdefault(k, [[] for _ in range(n_c)])
            for c in range(n_c):
                per_cav[c].append(v[:, c][ok[:, c]])
    return {k: [torch.from_numpy(np.concatenate(v[c])) for c in range(n_c)]
            for k, v in parts.items()}


def _descend(loss: torch.Tensor, net: CovarianceNet, optimizer: torch.optim.Optimizer,
             grad_clip: float) -> None:
    """One optimiser step on ``loss``: gradients clipped to norm ``grad_clip``."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    optimizer.step()


def nll_epoch(net: CovarianceNet, optimizer: torch.optim.Optimizer | None, pool: dict,
              config: SupervisedConfig, *, epoch: int) -> dict:
    """One pass of the Gaussian NLL ``0.5 sum_i (log d_i + e_i^2 / d_i)`` (mean over detections)
    over the detection pool, minibatches of ``nll_batch`` detections per CAV."""
    rng = np.random.default_rng([config.seed, epoch])
    n_c = len(pool["err"])
    sizes = [len(e) for e in pool["err"]]
    perms = [torch.from_numpy(rng.permutation(n)) for n in sizes]
    n_steps = max(math.ceil(n / config.nll_batch) for n in sizes)
    losses, start = [], time.perf_counter()
    net.train(optimizer is not None)
    for step in range(n_steps):
        idx = [p[(step * config.nll_batch) % max(len(p), 1):][:config.nll_batch] for p in perms]
        width = min(len(i) for i in idx)
        if width == 0:
            continue
        obs = {k: torch.stack([pool[k][c][idx[c][:width]] for c in range(n_c)]).unsqueeze(0)
               for k in pool}
        obs["cav"] = torch.arange(n_c).view(1, n_c, 1).expand(1, n_c, width)
        obs["det_mask"] = torch.ones((1, n_c, width), dtype=torch.bool)
        for key in config.blank_inputs:
            obs[key] = torch.zeros_like(obs[key])
        with torch.set_grad_enabled(optimizer is not None):
            z = net(*(obs[k] for k in net.config.in_keys))
            d = variances(None, obs, config.filter, action_scale=config.action_scale,
                          residuals=config.action_scale * torch.tanh(z))
            e = obs["err"]
            loss = 0.5 * (torch.log(d) + e * e / d).sum(-1).mean()  # Gaussian NLL
            if optimizer is not None:
                _descend(loss, net, optimizer, config.grad_clip)
        losses.append(float(loss.detach()))
    return {"train_loss": float(np.mean(losses)), "pairs": int(sum(sizes)), "steps": n_steps,
            "seconds": time.perf_counter() - start}


def train_epoch(net: CovarianceNet | None, optimizer: torch.optim.Optimizer | None,
                sequences: list[SequenceTensors], config: SupervisedConfig, *, epoch: int
                ) -> dict:
    """One pass over the training sequences; returns ``{"train_loss", "pairs", "steps",
    "seconds"}`` (the loss averaged over windows). Deterministic given ``(config.seed, epoch)``.
    Without ``optimizer`` nothing is updated (the loss of ``net``, or of the constant covariance
    when ``net`` is None, on the same windows)."""
    with torch.set_grad_enabled(optimizer is not None):
        return _epoch(net, optimizer, sequences, config, epoch=epoch)


def _epoch(net, optimizer, sequences, config: SupervisedConfig, *, epoch: int) -> dict:
    params, t_w = config.filter, config.window
    rng = np.random.default_rng([config.seed, epoch])
    pieces = _segments(sequences, config.segment_frames, rng)
    batches = [pieces[i:i + config.batch_segments]
               for i in range(0, len(pieces), config.batch_segments)]
    n_windows = sum(math.ceil(max(n for _, _, n in b) / t_w) for b in batches)
    bar = progress(range(n_windows), desc=f"epoch {epoch}", enabled=config.progress)
    it = iter(bar)
    losses, pairs, start = [], 0, time.perf_counter()
    if net is not None:
        net.train(optimizer is not None)
    for batch in batches:
        lanes = make_lanes(batch)
        n_b, n_l, n_c = lanes.boxes.shape[:3]
        bank = init_bank(n_b, params)
        for w0 in range(0, n_l, t_w):
            frames = slice(w0, min(w0 + t_w, n_l))
            obs = observation(lanes, frames, blank=config.blank_inputs)
            var = variances(net, obs, params, action_scale=config.action_scale)
            total, count = var.new_zeros(()), 0
            for t in range(frames.stop - frames.start):
                f = w0 + t
                bank = predict_bank(bank, params)
                for c in range(n_c):
                    bank = update_bank(bank, lanes.boxes[:, f, c], lanes.score[:, f, c],
                                       lanes.mask[:, f, c], var[:, t, c], params)
                bank, _ = end_frame(bank, params)
                s, n = loss_pairs(bank, lanes.gt[:, f], lanes.gt_mask[:, f], config.gate)
                total, count = total + s, count + n
            if count > 0:
                loss = total / count
                if optimizer is not None:
                    _descend(loss, net, optimizer, config.grad_clip)
                losses.append(float(loss.detach()))
                pairs += count
            bank = detach_bank(bank)
            next(it, None)
    if hasattr(bar, "close"):
        bar.close()
    return {"train_loss": float(np.mean(losses)) if losses else float("nan"), "pairs": pairs,
            "steps": len(losses), "seconds": time.perf_counter() - start}


def save_shipped_policy(path, net: CovarianceNet, *, action_scale: float, extra=None) -> None:
    """The policy file (``trackenv.policy.load_policy`` reads it) plus ``action_scale``,
    written atomically."""
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), "action_scale": float(action_scale),
               **(extra or {})}
    atomic_torch_save(payload, path)


def load_data(config: SupervisedConfig):
    """``(train, val, test)`` sequence lists (test may be empty)."""
    d = config.data
    if d.source == "synthetic":
        kw = {"frames": d.synth_frames, "use_poses": d.use_poses}
        train = load_synthetic(seed=d.synth_seed, sequences=d.synth_sequences, split="train",
                               **kw)
        val = load_synthetic(seed=d.synth_seed + 1, sequences=d.synth_val_sequences,
                             split="train", **kw)
        test = load_synthetic(seed=d.synth_test_seed, sequences=d.synth_test_sequences,
                              split="test", **kw)
        return train, val, test
    seqs = load_v2v4real(d.detections, d.labels)
    held = set(d.val_sequences)
    train = [s for s in seqs if s.name not in held]
    val = [s for s in seqs if s.name in held]
    test = load_v2v4real(d.test_detections, d.test_labels) if d.test_detections else []
    return train, val, test


def _score(metrics: dict, select: str) -> tuple[float, float]:
    if select == "amota":
        return float(metrics["AMOTA"]), float(metrics["Recall"])
    return float(metrics["Recall"]), float(metrics["AMOTA"])


def _val_record(metrics: dict) -> dict:
    keys = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "Recall", "TP", "FP", "FN", "IDS",
            "num_recall_points")
    return {f"val_{k.lower()}": (metrics[k] if k in metrics else float("nan")) for k in keys}


def freeze_velocity(net: CovarianceNet) -> None:
    """Keep the velocity outputs (7..9) of every head at their initial 0 (``P0``'s velocity part
    stays the default): their rows of the last layer get no gradient (Adam then never moves them,
    weight decay of 0 is 0)."""
    for head in net.heads:
        last = head.mlp[-1]
        keep = torch.ones_like(last.bias)
        keep[kalman.DIM_Z:] = 0.0
        last.weight.register_hook(lambda g, k=keep: g * k.unsqueeze(-1))
        last.bias.register_hook(lambda g, k=keep: g * k)


def train(config: SupervisedConfig, *, resume: bool = False, epochs: int | None = None,
          data=None, log=print, ship: bool = False) -> dict:
    """Train (or resume) and write ``out_dir/{last.pt, best_policy.pt, log.json, log.csv,
    curve.png}``; copies the best policy to ``config.checkpoint`` if set and ``ship``. Returns a
    summary with the best epoch and its validation metrics. ``data``: ``(train, val, test)`` to skip
    loading."""
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train_seqs, val_seqs, _ = data if data is not None else load_data(config)
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    if not config.learn_velocity:
        freeze_velocity(net)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr,
                                 weight_decay=config.weight_decay)
    runlog = RunLog(out / "log")
    best = {"epoch": 0, "score": (-math.inf, -math.inf), "metrics": {}}
    first = 1
    identity = {"learner": "supervised", "network": to_dict(config.net)}
    settings = {"lr": config.lr, "seed": config.seed}
    payload = resume_checkpoint(out, resume=resume, modules={"net": net},
                                optimizers={"adam": optimizer}, identity=identity,
                                settings=settings)
    if payload is not None:
        runlog = RunLog(out / "log", payload["history"])
        best = payload["extra"]["best"]
        first = payload["epoch"] + 1
        log(f"resumed after epoch {payload['epoch']}")
    n_epochs = config.epochs if epochs is None else epochs
    if first == 1 and not runlog.records:
        metrics = evaluate_sequences(val_seqs, run_tracker(
            val_seqs, net=None, params=config.filter, action_scale=config.action_scale),
            protocol=config.protocol) if val_seqs else {}
        rec = {"epoch": 0, "train_loss": float("nan"), **_val_record(metrics), "seconds": 0.0}
        runlog.append(rec)
        if metrics:
            best = {"epoch": 0, "score": _score(metrics, config.select), "metrics": metrics}
            save_shipped_policy(out / "best_policy.pt", net, action_scale=config.action_scale)
        log(f"epoch 0 (constant covariance): val AMOTA {rec['val_amota']:.4f}, recall "
            f"{rec['val_recall']:.4f}")
    pool = _detection_pool(train_seqs, config.gate) if config.loss == "nll" else None
    for epoch in range(first, n_epochs + 1):
        if pool is not None:
            stats = nll_epoch(net, optimizer, pool, config, epoch=epoch)
        else:
            stats = train_epoch(net, optimizer, train_seqs, config, epoch=epoch)
        net.eval()
        rec = {"epoch": epoch, **stats}
        if val_seqs:
            t0 = time.perf_counter()
            metrics = evaluate_sequences(val_seqs, run_tracker(
                val_seqs, net=net, params=config.filter, action_scale=config.action_scale,
                blank=config.blank_inputs), protocol=config.protocol)
            rec.update(_val_record(metrics), val_seconds=time.perf_counter() - t0)
            save_shipped_policy(out / "policies" / f"epoch{epoch:03d}.pt", net,
                                action_scale=config.action_scale,
                                extra={"epoch": epoch,
                                       "blank_inputs": list(config.blank_inputs)})
            score = _score(metrics, config.select)
            if score > best["score"]:
                best = {"epoch": epoch, "score": score, "metrics": metrics}
                save_shipped_policy(out / "best_policy.pt", net,
                                    action_scale=config.action_scale,
                                    extra={"epoch": epoch,
                                           "blank_inputs": list(config.blank_inputs)})
        runlog.append(rec)
        save_checkpoint(out / "last.pt", epoch=epoch, modules={"net": net},
                        optimizers={"adam": optimizer}, history=runlog.records,
                        extra={"best": best, "config": to_dict(config)}, identity=identity,
                        settings=settings)
        plot_learning_curve(runlog.records, out / "curve.png",
                            panels=(("train_loss",), ("val_amota",), ("val_recall",)),
                            title=f"supervised covariance ({config.data.source})")
        log(f"epoch {epoch}: loss {stats['train_loss']:.4f} ({stats['seconds']:.0f} s, "
            f"{stats['steps']} steps), val AMOTA {rec.get('val_amota', float('nan')):.4f}, "
            f"recall {rec.get('val_recall', float('nan')):.4f}"
            f" (best epoch {best['epoch']})")
    ship_policy(out / "best_policy.pt", config.checkpoint, ship=ship, log=log)
    return {"best_epoch": best["epoch"], "best_val": best["metrics"], "out_dir": str(out),
            "history": runlog.records}


REPORT_KEYS = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "MT", "ML", "IDS", "FRAG", "FP", "FN",
               "Recall", "num_recall_points")


def report(config: SupervisedConfig, policy_path=None, *, data=None) -> dict:
    """Metrics on the reported split (V2V4Real test / synthetic test seeds) under ``reference``
    and ``strict``: ``{"constant": ..., "learned": ..., "oracle": ...}`` (``learned`` when
    ``policy_path`` is given, ``oracle`` when the data carries the true noise)."""
    test = data if data is not None else load_data(config)[2]
    if not test:
        raise ValueError("the config names no test split (data.test_detections)")
    rows: dict[str, dict] = {}
    runs = {"constant": {"net": None}}
    if test[0].oracle is not None:
        runs["oracle"] = {"net": None, "oracle": True}
    if policy_path is not None:
        payload = torch.load(Path(policy_path), map_location="cpu", weights_only=True)
        runs["learned"] = {"net": load_policy(policy_path).eval(),
                           "action_scale": float(payload["action_scale"]),
                           "blank": tuple(payload.get("blank_inputs", ()))}
    for name, kw in runs.items():
        kw = {"action_scale": config.action_scale, **kw}
        tables = run_tracker(test, params=config.filter, **kw)
        rows[name] = {proto: {k: evaluate_sequences(test, tables, protocol=proto)[k]
                              for k in REPORT_KEYS}
                      for proto in ("reference", "strict")}
    return rows


def _override(config: SupervisedConfig, args) -> SupervisedConfig:
    changes = learner_overrides(args)
    return dataclasses.replace(config, **changes) if changes else config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learners.supervised", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_learner_arguments(parser, "SupervisedConfig")
    parser.add_argument("--epochs", type=int, default=None, help="override config.epochs")
    parser.add_argument("--report", metavar="POLICY", default=None,
                        help="no training: evaluate POLICY (and the constant/oracle covariance) "
                             "on the reported test split, write out_dir/report.json")
    args = parser.parse_args(argv)
    try:
        config = _override(load_config(args.config, SupervisedConfig), args)
        torch.set_num_threads(config.threads)
        if args.report is not None:
            rows = report(config, args.report)
            atomic_write_text(Path(config.out_dir) / "report.json",
                              json.dumps(rows, indent=1, default=float) + "\n")
            for name, row in rows.items():
                print(f"{name:9s} " + "  ".join(
                    f"{proto} AMOTA {m['AMOTA']:.4f} MOTA {m['MOTA']:.4f} recall "
                    f"{m['Recall']:.4f}" for proto, m in row.items()))
            return 0
        summary = train(config, resume=args.resume, epochs=args.epochs, ship=args.ship)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    val = summary["best_val"]
    print(f"best epoch {summary['best_epoch']}: val AMOTA "
          f"{val.get('AMOTA', float('nan')):.4f}, recall {val.get('Recall', float('nan')):.4f};"
          f" outputs in {summary['out_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
