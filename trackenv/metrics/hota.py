"""HOTA, DetA, AssA, LocA (Luiten et al., IJCV 2021) on 3D IoU, numpy.

Written in the accumulate -> final-fields style of TrackEval's ``metrics/hota.py``, whose rules
it follows: the similarity is the 3D IoU of :mod:`trackenv.metrics.iou`; per frame, one
assignment maximizes ``A(i, j) * S`` (``A``: the trajectories' global alignment, ``S``: the
similarity) over all overlapping pairs; at each ``alpha`` of 0.05, 0.10, ..., 0.95 a matched pair
is a true positive when ``S >= alpha``. :func:`hota_counts` accumulates per-alpha sums over a
run (trajectories numbered over the run never meet across sequences, so this equals TrackEval's
per-sequence evaluation and ``combine_sequences``); :func:`hota_fields` gives the metrics, each
the mean over the alphas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from trackenv.metrics.identity import IdData

__all__ = ["ALPHAS", "HOTA_KEYS", "HotaCounts", "hota_counts", "hota_fields"]

ALPHAS = np.arange(0.05, 0.99, 0.05)  # TrackEval's localization thresholds (19)
EPS = np.finfo(float).eps
TINY = 1e-10  # TrackEval's floor in LocA = max(TINY, sum S) / max(TINY, TP)
HOTA_KEYS = ("HOTA", "DetA", "AssA", "LocA")


@dataclass(frozen=True)
class HotaCounts:
    """Per-alpha sums of a run, each ``(A,)`` for the ``A`` thresholds of :data:`ALPHAS`."""

    tp: np.ndarray  # matched pairs with similarity >= alpha
    fn: np.ndarray  # ground-truth boxes not matched at alpha
    fp: np.ndarray  # tracker boxes not matched at alpha
    ass_sum: np.ndarray  # sum over true positives of their trajectory pair's association IoU
    loc_sum: np.ndarray  # sum over true positives of their similarity


def _assign_frames(frame: np.ndarray, pg: np.ndarray, pt: np.ndarray,
                   score: np.ndarray) -> np.ndarray:
    """Indices of the pairs of a per-frame maximum-``score`` assignment (all scores > 0).

    A pair whose two boxes have no other pair is in every optimal assignment; the other frames go
    to the Hungarian solver.
    """
    deg_g = np.bincount(pg)
    deg_t = np.bincount(pt)
    lone = (deg_g[pg] == 1) & (deg_t[pt] == 1)
    chosen = [np.flatnonzero(lone)]
    shared = np.flatnonzero(~lone)
    if shared.size:
        bounds = np.flatnonzero(np.diff(frame[shared])) + 1
        for group in np.split(shared, bounds):
            rows, ri = np.unique(pg[group], return_inverse=True)
            cols, ci = np.unique(pt[group], return_inverse=True)
            mat = np.zeros((rows.size, cols.size))
            mat[ri, ci] = score[group]
            pair_of = np.full((rows.size, cols.size), -1, dtype=np.int64)
            pair_of[ri, ci] = group
            r, c = linear_sum_assignment(mat, maximize=True)
            chosen.append(pair_of[r, c][pair_of[r, c] >= 0])
    return np.concatenate(chosen)


def hota_counts(data: IdData) -> HotaCounts:
    """The per-alpha sums of :class:`HotaCounts` over the run ``data``."""
    n_gt, n_trk = data.gt_id.size, data.trk_id.size
    zeros = np.zeros(ALPHAS.size)
    if n_gt == 0 or n_trk == 0 or data.pair_sim.size == 0:
        return HotaCounts(tp=zeros, fn=zeros + n_gt, fp=zeros + n_trk, ass_sum=zeros,
                          loc_sum=zeros)
    pg, pt, s = data.pair_gt, data.pair_trk, data.pair_sim
    # per-frame soft IoU of boxes: S_ij / (sum_j' S_ij' + sum_i' S_i'j - S_ij)
    denom = np.bincount(pg, weights=s, minlength=n_gt)[pg] + \
        np.bincount(pt, weights=s, minlength=n_trk)[pt] - s
    soft = np.where(denom > EPS, s / np.where(denom > EPS, denom, 1.0), 0.0)
    combo, inv = np.unique(data.gt_id[pg] * data.n_trk_ids + data.trk_id[pt], return_inverse=True)
    inv = inv.ravel()
    gt_count = np.bincount(data.gt_id, minlength=data.n_gt_ids)[combo // data.n_trk_ids]
    trk_count = np.bincount(data.trk_id, minlength=data.n_trk_ids)[combo % data.n_trk_ids]
    potential = np.bincount(inv, weights=soft, minlength=combo.size)
    # global alignment A = potential / (|gt traj| + |trk traj| - potential)
    align = potential / (gt_count + trk_count - potential)
    matched = _assign_frames(data.pair_frame, pg, pt, align[inv] * s)
    ms, mcombo = s[matched], inv[matched]
    hit = ms[None, :] >= ALPHAS[:, None] - EPS  # (A, M)
    tp = hit.sum(axis=1).astype(np.float64)
    ass_sum = np.empty(ALPHAS.size)
    for a in range(ALPHAS.size):
        count = np.bincount(mcombo[hit[a]], minlength=combo.size)
        # association IoU of a trajectory pair: matches / (|gt| + |trk| - matches)
        ass_sum[a] = (count * count / np.maximum(1, gt_count + trk_count - count)).sum()
    return HotaCounts(tp=tp, fn=n_gt - tp, fp=n_trk - tp, ass_sum=ass_sum,
                      loc_sum=(hit * ms[None, :]).sum(axis=1))


def hota_fields(c: HotaCounts) -> dict:
    """HOTA, DetA, AssA, LocA: each the mean over the alphas of TrackEval's final fields."""
    det_a = c.tp / np.maximum(1.0, c.tp + c.fn + c.fp)  # DetA = TP / (TP + FN + FP)
    ass_a = c.ass_sum / np.maximum(1.0, c.tp)  # AssA = sum_TP A(c) / TP
    loc_a = np.maximum(TINY, c.loc_sum) / np.maximum(TINY, c.tp)  # LocA = sum_TP S / TP
    hota = np.sqrt(det_a * ass_a)  # HOTA_alpha = sqrt(DetA_alpha AssA_alpha)
    return {"HOTA": float(hota.mean()), "DetA": float(det_a.mean()),
            "AssA": float(ass_a.mean()), "LocA": float(loc_a.mean())}
