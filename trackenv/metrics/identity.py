"""Identity metrics IDF1 / IDP / IDR (Ristani et al., ECCV 2016 workshops) on 3D IoU (numpy).

Written in the accumulate -> final-fields style of TrackEval's ``metrics/identity.py``:
:func:`id_data` selects the boxes that one evaluation call counts (the ground truth and tracker
boxes behind its TP, FN and FP) with trajectories numbered over the whole run,
:func:`identity_counts` accumulates IDTP / IDFN / IDFP, :func:`identity_fields` turns the counts
into the metrics. Trajectories are distinct (sequence, track id) pairs and never share a frame
across sequences, so one accumulation over the run equals TrackEval's per-sequence evaluation
followed by ``combine_sequences`` (a sum of the counts).

A (ground truth, tracker) pair may be an identity true positive in a frame when it passes the
CLEAR gate ``1 - IoU <= 1 - iou_threshold``; trajectories are paired once for the whole run by
the assignment maximizing the number of such frames (IDTP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from trackenv.metrics.clear import Protocol, ignored_tracker_boxes
from trackenv.metrics.prepared_run import PreparedRun

__all__ = [
    "IdData",
    "IdentityCounts",
    "IDENTITY_KEYS",
    "counted_boxes",
    "id_data",
    "identity_counts",
    "identity_fields",
]

IDENTITY_KEYS = ("IDF1", "IDP", "IDR", "IDTP", "IDFN", "IDFP")


@dataclass(frozen=True)
class IdData:
    """The boxes an identity or HOTA evaluation sees; ``G`` ground truth, ``T`` tracker boxes."""

    gt_id: np.ndarray  # (G,) trajectory of each ground-truth box, 0..n_gt_ids-1
    trk_id: np.ndarray  # (T,) trajectory of each tracker box, 0..n_trk_ids-1
    n_gt_ids: int  # ground-truth trajectories
    n_trk_ids: int  # tracker trajectories
    pair_gt: np.ndarray  # (S,) ground-truth box of each same-frame pair with similarity > 0
    pair_trk: np.ndarray  # (S,) tracker box of each pair
    pair_sim: np.ndarray  # (S,) the pair's similarity (3D IoU) in (0, 1]
    pair_frame: np.ndarray  # (S,) the pair's frame, non-decreasing

    def __post_init__(self):
        s = self.pair_sim.shape
        for name in ("pair_gt", "pair_trk", "pair_frame"):
            if getattr(self, name).shape != s:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, pair_sim {s}")
        for name, ids, n in (("gt_id", self.gt_id, self.n_gt_ids),
                             ("trk_id", self.trk_id, self.n_trk_ids)):
            if ids.size and (ids.min() < 0 or ids.max() >= n):
                raise ValueError(f"{name} must lie in 0..{n - 1} ({ids.min()}..{ids.max()})")
        if s[0] and not (self.pair_sim > 0).all():
            raise ValueError(f"pair_sim must be > 0 (min {self.pair_sim.min()!r})")
        if s[0] and (np.diff(self.pair_frame) < 0).any():
            raise ValueError("pair_frame must be sorted (non-decreasing)")


@dataclass(frozen=True)
class IdentityCounts:
    """Identity counts of a run (sums over sequences)."""

    idtp: int  # ground-truth boxes matched to their trajectory's assigned tracker trajectory
    idfn: int  # ground-truth boxes that are not identity true positives
    idfp: int  # tracker boxes that are not identity true positives


def counted_boxes(
    run: PreparedRun, threshold: float, valid: np.ndarray, protocol: Protocol, match: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The boxes one call counts: ground truth ``(G,)`` and tracker boxes ``(T,)`` masks.

    ``valid (T,)``: the sticky flags after the call; ``match (G,)``: its ``match_run`` result.
    Ignored ground truth, the tracker boxes the call ignores and the tracker boxes matched to
    ignored ground truth (TrackEval's KITTI preprocessing) are left out, so the rest are exactly
    the call's ``TP + FN`` ground-truth and ``TP + FP`` tracker boxes.
    """
    kept = ~(run.trk_score < threshold)
    trk = kept & ~ignored_tracker_boxes(run, kept, valid, protocol)
    has = match >= 0
    trk[run.pair_trk[match[has & run.gt_ignored]]] = False
    return ~run.gt_ignored, trk


def id_data(run: PreparedRun, gt_mask: np.ndarray, trk_mask: np.ndarray) -> IdData:
    """The boxes ``gt_mask (G,)``, ``trk_mask (T,)`` of ``run`` and their overlapping pairs."""
    gt_traj = np.empty(run.traj_order.size, dtype=np.int64)
    gt_traj[run.traj_order] = run.traj_of
    _, gt_id = np.unique(gt_traj[gt_mask], return_inverse=True)
    _, trk_id = np.unique(run.trk_traj[trk_mask], return_inverse=True)
    keep = gt_mask[run.sim_gt] & trk_mask[run.sim_trk]
    new_gt = np.cumsum(gt_mask) - 1  # index among the kept boxes
    new_trk = np.cumsum(trk_mask) - 1
    return IdData(
        gt_id=gt_id.ravel(), trk_id=trk_id.ravel(),
        n_gt_ids=int(gt_id.max(initial=-1)) + 1, n_trk_ids=int(trk_id.max(initial=-1)) + 1,
        pair_gt=new_gt[run.sim_gt[keep]], pair_trk=new_trk[run.sim_trk[keep]],
        pair_sim=run.sim_iou[keep], pair_frame=run.gt_frame[run.sim_gt[keep]],
    )


def identity_counts(data: IdData, iou_threshold: float) -> IdentityCounts:
    """IDTP of the trajectory assignment maximizing the gated co-occurrences; IDFN, IDFP.

    ``overlap[i, j]`` = frames where trajectories ``i`` and ``j`` pass the gate; minimizing
    ``IDFN + IDFP = G + T - 2 sum overlap[i, j]`` over assignments maximizes IDTP.
    """
    gate = 1.0 - data.pair_sim <= 1.0 - iou_threshold
    g = data.gt_id[data.pair_gt[gate]]
    t = data.trk_id[data.pair_trk[gate]]
    idtp = 0
    if g.size:
        rows, gi = np.unique(g, return_inverse=True)
        cols, ti = np.unique(t, return_inverse=True)
        overlap = np.zeros((rows.size, cols.size))
        np.add.at(overlap, (gi, ti), 1.0)
        r, c = linear_sum_assignment(overlap, maximize=True)
        idtp = int(overlap[r, c].sum())
    return IdentityCounts(idtp=idtp, idfn=data.gt_id.size - idtp, idfp=data.trk_id.size - idtp)


def identity_fields(c: IdentityCounts) -> dict:
    """IDF1, IDP, IDR (fractions) and the counts, as TrackEval's ``_compute_final_fields``."""
    return {
        # IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN)
        "IDF1": c.idtp / max(1.0, c.idtp + 0.5 * c.idfp + 0.5 * c.idfn),
        "IDP": c.idtp / max(1.0, c.idtp + c.idfp),  # IDP = IDTP / (IDTP + IDFP)
        "IDR": c.idtp / max(1.0, c.idtp + c.idfn),  # IDR = IDTP / (IDTP + IDFN)
        "IDTP": c.idtp,
        "IDFN": c.idfn,
        "IDFP": c.idfp,
    }
