"""Data association of AB3DMOT: affinity matrices, gating, Hungarian and greedy matching.

Affinities are similarities (larger is better): the geometric measures of
:mod:`trackenv.geometry` (``giou_3d``, ``iou_3d``, ``giou_bev``, ``iou_bev``) or minus a distance
(``dist_3d``, ``dist_bev``, ``mahalanobis``). A metric's ``threshold`` is its own unit: an overlap
for the overlap metrics (a match needs ``affinity >= threshold``), a distance for the distance
metrics (a match needs ``distance <= threshold``); :func:`min_affinity` converts it.

Matching follows AB3DMOT exactly: assign on the whole matrix (Hungarian on ``-affinity`` or
greedy), then reject the assigned pairs below the threshold. Unmatched detections come out in
the order that decides new track ids: the never-assigned ones in index order, then the rejected
ones in match order.

Nothing here needs gradients: indices are computed in numpy (torch inputs are detached).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from trackenv import geometry

__all__ = [
    "METRICS",
    "DISTANCE_METRICS",
    "ALGORITHMS",
    "Matching",
    "BatchMatching",
    "affinity",
    "pairwise_affinity",
    "min_affinity",
    "gate",
    "hungarian_match",
    "greedy_match",
    "greedy_assign",
    "match",
    "associate",
]

OVERLAP_METRICS = ("giou_3d", "iou_3d", "giou_bev", "iou_bev")
DISTANCE_METRICS = ("dist_3d", "dist_bev", "mahalanobis")
METRICS = OVERLAP_METRICS + DISTANCE_METRICS
ALGORITHMS = ("hungarian", "greedy")


def affinity(det, trk, metric: str, *, innovation=None):
    """Affinity of broadcastable boxes ``det (..., 7)`` and ``trk (..., 7)`` -> ``(...)``.

    ``mahalanobis`` needs ``innovation (..., 7)``, the diagonal of ``S = H P H^T + R``; its
    distance is ``sqrt(sum(d^2 / S))`` with ``d = det - trk`` and the yaw difference folded into
    ``[-pi/2, pi/2]`` as AB3DMOT does. Numpy or torch.
    """
    if metric in OVERLAP_METRICS or metric in ("dist_3d", "dist_bev"):
        value = geometry.MEASURES[metric](det, trk)
        return value if metric in OVERLAP_METRICS else -value
    if metric != "mahalanobis":
        raise ValueError(f"unknown affinity metric {metric!r}; expected one of {METRICS}")
    if innovation is None:
        raise ValueError("metric 'mahalanobis' needs the innovation variances (innovation=...)")
    diff = det - trk
    yaw = geometry.yaw_difference_correction(diff[..., 3])
    sq = diff * diff
    sq_yaw = yaw * yaw
    terms = sq / innovation
    total = terms[..., :3].sum(-1) + sq_yaw / innovation[..., 3] + terms[..., 4:].sum(-1)
    return -(total ** 0.5)


def pairwise_affinity(det, trk, metric: str, *, innovation=None):
    """All pairs ``det (..., D, 7)`` x ``trk (..., K, 7)`` -> ``(..., D, K)``.

    ``innovation`` (mahalanobis only) broadcasts to ``(..., D, K, 7)``.
    """
    return affinity(det[..., :, None, :], trk[..., None, :, :], metric, innovation=innovation)


def min_affinity(metric: str, threshold: float) -> float:
    """The smallest affinity a match may have: ``threshold``, or ``-threshold`` for distances."""
    if metric not in METRICS:
        raise ValueError(f"unknown affinity metric {metric!r}; expected one of {METRICS}")
    return -float(threshold) if metric in DISTANCE_METRICS else float(threshold)


def gate(aff, min_aff: float):
    """Pairs allowed to match: ``aff >= min_aff`` (compared in float64, as numpy 1.x does)."""
    return np.asarray(aff, dtype=np.float64) >= min_aff


@dataclass(frozen=True)
class Matching:
    """One association: ``matches (M, 2)`` rows ``(det, trk)`` in match order (int64),
    ``unmatched_dets (U,)`` in birth order, ``num_trks`` tracks (``unmatched_trks``, ascending,
    on demand)."""

    matches: np.ndarray
    unmatched_dets: np.ndarray
    num_trks: int

    @property
    def unmatched_trks(self) -> np.ndarray:
        free = np.ones(self.num_trks, dtype=bool)
        free[self.matches[:, 1]] = False
        return np.flatnonzero(free)


def _finish(pairs: np.ndarray, aff: np.ndarray, min_aff: float) -> Matching:
    """AB3DMOT's bookkeeping after an assignment ``pairs (M, 2)`` in match order."""
    n_det, n_trk = aff.shape
    ok = gate(aff[pairs[:, 0], pairs[:, 1]], min_aff)
    unassigned = np.ones(n_det, dtype=bool)
    unassigned[pairs[:, 0]] = False
    unmatched_dets = np.concatenate([np.flatnonzero(unassigned), pairs[~ok, 0]])
    return Matching(pairs[ok].astype(np.int64), unmatched_dets.astype(np.int64), n_trk)


def _hungarian_pairs(aff: np.ndarray) -> np.ndarray:
    """Hungarian assignment ``(M, 2)`` maximising the total affinity
    (``linear_sum_assignment(-aff)``), in row order."""
    if aff.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    rows, cols = linear_sum_assignment(-aff)
    return np.stack([rows, cols], 1)


@numba.njit(cache=True, nogil=True)
def _greedy_kernel(cost, valid, env, row, col):
    """Greedy pairs of every ``cost[b] (R, C)`` over its ``valid`` entries into ``env, row,
    col``; returns how many. See :func:`greedy_assign`."""
    n_env, n_row, n_col = cost.shape
    flat, value = np.empty(n_row * n_col, np.int64), np.empty(n_row * n_col)
    row_used, col_used = np.zeros(n_row, np.bool_), np.zeros(n_col, np.bool_)
    n = 0
    for b in range(n_env):
        m = 0
        for r in range(n_row):
            for c in range(n_col):
                if valid[b, r, c]:
                    flat[m], value[m] = r * n_col + c, cost[b, r, c]
                    m += 1
        row_used[:] = False
        col_used[:] = False
        for q in np.argsort(value[:m], kind="mergesort"):
            r, c = flat[q] // n_col, flat[q] % n_col
            if row_used[r] or col_used[c]:
                continue
            row_used[r] = col_used[c] = True
            env[n], row[n], col[n] = b, r, c
            n += 1
    return n


def greedy_assign(cost, valid):
    """Greedy one-to-one pairs per environment: the ``valid (B, R, C)`` entries of ``cost
    (B, R, C)`` by increasing cost (stable: ties in row-major order), first come first served.
    Returns ``(env, row, col)`` ``(M,)`` each, environment by environment in match order."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    valid = np.ascontiguousarray(np.broadcast_to(valid, cost.shape))
    size = cost.shape[0] * min(cost.shape[1], cost.shape[2])
    env, row, col = (np.empty(size, dtype=np.int64) for _ in range(3))
    n = _greedy_kernel(cost, valid, env, row, col)
    return env[:n], row[:n], col[:n]


def _greedy_pairs(aff: np.ndarray) -> np.ndarray:
    """Greedy assignment ``(M, 2)``: pairs by increasing cost ``-aff`` (stable sort of the
    flattened matrix), first come first served, in match order."""
    _, rows, cols = greedy_assign(-aff[None], True)
    return np.stack([rows, cols], 1)


_ASSIGN = {"hungarian": _hungarian_pairs, "greedy": _greedy_pairs}


def _assigner(algorithm: str):
    if algorithm not in _ASSIGN:
        raise ValueError(f"unknown matching algorithm {algorithm!r}; expected one of {ALGORITHMS}")
    return _ASSIGN[algorithm]


def hungarian_match(aff: np.ndarray, min_aff: float) -> Matching:
    """Hungarian assignment maximising the total affinity (``linear_sum_assignment(-aff)``)."""
    aff = np.asarray(aff)
    return _finish(_hungarian_pairs(aff), aff, min_aff)


def greedy_match(aff: np.ndarray, min_aff: float) -> Matching:
    """Greedy assignment: pairs by increasing cost ``-aff`` (stable sort of the flattened
    matrix), first come first served."""
    aff = np.asarray(aff)
    return _finish(_greedy_pairs(aff), aff, min_aff)


def match(aff: np.ndarray, min_aff: float, algorithm: str) -> Matching:
    """:func:`hungarian_match` or :func:`greedy_match` by name."""
    aff = np.asarray(aff)
    return _finish(_assigner(algorithm)(aff), aff, min_aff)


@dataclass(frozen=True)
class BatchMatching:
    """Association of ``B`` environments (index arrays, ``-1`` = none).

    ``trk_to_det (B, K)``: the detection matched to each track slot; ``det_to_trk (B, D)``: the
    track slot matched to each detection; ``births (B, D)``: unmatched valid detections in birth
    order, padded with -1; ``num_births (B,)``.
    """

    trk_to_det: np.ndarray
    det_to_trk: np.ndarray
    births: np.ndarray
    num_births: np.ndarray


def _numpy(x, dtype=None):
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def associate(
    det, det_valid, trk, trk_valid, *, metric: str, threshold: float, algorithm: str,
    det_var=None, trk_var=None, affinity_dtype=np.float32,
) -> BatchMatching:
    """Associate detections ``det (B, D, 7)`` with tracks ``trk (B, K, 7)`` per environment.

    Only valid detections (``det_valid (B, D)``) and tracks (``trk_valid (B, K)``) take part,
    tracks in slot order. The affinities of all valid pairs of all environments are computed in
    one vectorized float64 call and stored as ``affinity_dtype`` (float32, as AB3DMOT does).
    ``mahalanobis`` needs ``det_var (B, D, 7)`` (diag R) and ``trk_var (B, K, 7)`` (diag of
    ``H P H^T``). Inputs may be numpy or torch; the result is numpy.
    """
    det_valid = _numpy(det_valid, bool)
    trk_valid = _numpy(trk_valid, bool)
    assign = _assigner(algorithm)
    n_env, n_det = det_valid.shape
    n_trk = trk_valid.shape[1]
    min_aff = min_affinity(metric, threshold)
    # compact the valid boxes (environment-major); pairs index into them
    det_slots = np.flatnonzero(det_valid.reshape(-1))
    trk_slots = np.flatnonzero(trk_valid.reshape(-1))
    det_c = _numpy(det, np.float64).reshape(-1, 7)[det_slots]
    trk_c = _numpy(trk, np.float64).reshape(-1, 7)[trk_slots]
    n_d, n_k = det_valid.sum(1), trk_valid.sum(1)
    off_d = np.concatenate([[0], n_d.cumsum()])
    off_k = np.concatenate([[0], n_k.cumsum()])
    # all pairs of each environment, detection-major (the row order of its block), as indices
    # into the compact arrays: pair q of block b is (q // n_k[b], q % n_k[b])
    sizes = n_d * n_k
    env = np.repeat(np.arange(n_env), sizes)
    q = np.arange(int(sizes.sum())) - np.repeat(sizes.cumsum() - sizes, sizes)
    dc = off_d[env] + q // n_k[env]
    tc = off_k[env] + q % n_k[env]
    if metric in OVERLAP_METRICS:  # one compiled loop, each box's footprint computed once
        values = geometry.gathered(metric, det_c, trk_c, dc, tc)
    else:
        innovation = None
        if metric == "mahalanobis":
            if det_var is None or trk_var is None:
                raise ValueError("metric 'mahalanobis' needs det_var and trk_var")
            innovation = (_numpy(trk_var, np.float64).reshape(-1, 7)[trk_slots][tc]
                          + _numpy(det_var, np.float64).reshape(-1, 7)[det_slots][dc])
        with np.errstate(divide="ignore", invalid="ignore"):
            values = affinity(det_c[dc], trk_c[tc], metric, innovation=innovation)
    values = values.astype(affinity_dtype)
    # assign block by block, then gate and collect the births of all environments at once
    starts = sizes.cumsum() - sizes
    blocks = np.flatnonzero(sizes)
    found = [assign(values[s:s + z].reshape(d, k)) for s, z, d, k in zip(
        starts[blocks].tolist(), sizes[blocks].tolist(), n_d[blocks].tolist(),
        n_k[blocks].tolist(), strict=True)]
    pairs = np.concatenate([np.zeros((0, 2), dtype=np.int64), *found])  # (M, 2) block-local
    block_of = np.repeat(blocks, [len(f) for f in found])
    rows = pairs[:, 0] + off_d[block_of]  # compact indices
    cols = pairs[:, 1] + off_k[block_of]
    ok = gate(values[starts[block_of] + pairs[:, 0] * n_k[block_of] + pairs[:, 1]], min_aff)
    det_local = det_slots % n_det  # compact -> slot within its environment
    trk_local = trk_slots % n_trk
    trk_to_det = np.full(n_env * n_trk, -1, dtype=np.int64)
    det_to_trk = np.full(n_env * n_det, -1, dtype=np.int64)
    trk_to_det[trk_slots[cols[ok]]] = det_local[rows[ok]]
    det_to_trk[det_slots[rows[ok]]] = trk_local[cols[ok]]
    # births per environment: never-assigned detections in index order, then rejected ones in
    # match order (a stable sort by environment keeps both orders)
    never = np.ones(len(det_slots), dtype=bool)
    never[rows] = False
    born = np.concatenate([np.flatnonzero(never), rows[~ok]])
    det_env = det_slots // n_det
    born = born[np.argsort(det_env[born], kind="stable")]
    num_births = np.bincount(det_env[born], minlength=n_env)
    births = np.full((n_env, n_det), -1, dtype=np.int64)
    rank = np.arange(len(born)) - np.repeat(num_births.cumsum() - num_births, num_births)
    births[det_env[born], rank] = det_local[born]
    return BatchMatching(trk_to_det.reshape(n_env, n_trk), det_to_trk.reshape(n_env, n_det),
                         births, num_births)
