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

from trackenv import geometry
from trackenv.backend import to_numpy

__all__ = [
    "METRICS",
    "OVERLAP_METRICS",
    "DISTANCE_METRICS",
    "ALGORITHMS",
    "BatchMatching",
    "affinity",
    "pairwise_affinity",
    "min_affinity",
    "greedy_assign",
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
    ``[-pi/2, pi/2]`` as AB3DMOT does. Numpy (the centre distances also torch).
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


@numba.njit(cache=True, nogil=True)
def _pairs_kernel(det_valid, trk_valid):
    """All valid pairs of every environment: ``(det_slot, trk_slot, n_d, n_k)``, the pairs
    environment-major and detection-major within an environment, as flat slot indices into
    ``(B * D)`` and ``(B * K)``, and each environment's valid detections and tracks ``(B,)``."""
    n_env, n_det = det_valid.shape
    n_trk = trk_valid.shape[1]
    n_d, n_k = np.zeros(n_env, np.int64), np.zeros(n_env, np.int64)
    for b in range(n_env):
        for d in range(n_det):
            n_d[b] += det_valid[b, d]
        for k in range(n_trk):
            n_k[b] += trk_valid[b, k]
    total = 0
    for b in range(n_env):
        total += n_d[b] * n_k[b]
    det_slot, trk_slot = np.empty(total, np.int64), np.empty(total, np.int64)
    q = 0
    for b in range(n_env):
        for d in range(n_det):
            if det_valid[b, d]:
                for k in range(n_trk):
                    if trk_valid[b, k]:
                        det_slot[q], trk_slot[q] = b * n_det + d, b * n_trk + k
                        q += 1
    return det_slot, trk_slot, n_d, n_k


@numba.njit(cache=True, nogil=True)
def _matching_kernel(det_valid, n_trk, det_slot, trk_slot, values, min_aff):
    """AB3DMOT's bookkeeping of all environments: the assigned pairs ``det_slot, trk_slot``
    (flat slots, environment by environment in match order) whose affinity ``values`` passes
    the gate (``min_aff`` or more, compared in float64, as numpy 1.x does) are matches; the births
    of each environment are its never-assigned valid detections in index order, then its
    rejected ones in match order. Returns ``(trk_to_det (B, K), det_to_trk (B, D), births (B,
    D), num_births (B,))``."""
    n_env, n_det = det_valid.shape
    trk_to_det = np.full(n_env * n_trk, -1, np.int64)
    det_to_trk = np.full(n_env * n_det, -1, np.int64)
    births, num_births = np.full((n_env, n_det), -1, np.int64), np.zeros(n_env, np.int64)
    assigned = np.zeros(n_env * n_det, np.bool_)
    ok = np.empty(len(det_slot), np.bool_)
    for m in range(len(det_slot)):
        assigned[det_slot[m]] = True
        ok[m] = np.float64(values[m]) >= min_aff
        if ok[m]:
            trk_to_det[trk_slot[m]] = det_slot[m] % n_det
            det_to_trk[det_slot[m]] = trk_slot[m] % n_trk
    for b in range(n_env):
        n = 0
        for d in range(n_det):
            if det_valid[b, d] and not assigned[b * n_det + d]:
                births[b, n] = d
                n += 1
        num_births[b] = n
    for m in range(len(det_slot)):
        if not ok[m]:
            b = det_slot[m] // n_det
            births[b, num_births[b]] = det_slot[m] % n_det
            num_births[b] += 1
    return trk_to_det.reshape(n_env, n_trk), det_to_trk.reshape(n_env, n_det), births, \
        num_births


@numba.njit(cache=True, nogil=True)
def _augment(cost, cur, duals, path, row4col, spc, seen, remaining):
    """One shortest augmenting path from row ``cur`` of ``cost (R, C)`` (``R <= C``) under
    the duals ``duals = (u (R,), v (C,))``; ``spc (C,)`` gets the path costs, ``seen = (SR
    (R,), SC (C,))`` the rows and columns scanned (``remaining (C,)``: scratch). Returns
    ``(sink, min_val)`` (sink -1: no path)."""
    u, v = duals
    n_col = cost.shape[1]
    for it in range(n_col):  # reversed: a constant matrix gives the identity
        remaining[it] = n_col - 1 - it
    seen[0][:] = False
    seen[1][:] = False
    spc[:] = np.inf
    min_val, i, n_left, sink = 0.0, cur, n_col, -1
    while sink == -1:
        index, lowest = -1, np.inf
        seen[0][i] = True
        for it in range(n_left):
            j = remaining[it]
            r = min_val + cost[i, j] - u[i] - v[j]
            if r < spc[j]:
                path[j], spc[j] = i, r
            if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):  # a free column
                lowest, index = spc[j], it
        min_val = lowest
        if min_val == np.inf:
            return -1, min_val
        j = remaining[index]
        if row4col[j] == -1:
            sink = j
        else:
            i = row4col[j]
        seen[1][j] = True
        n_left -= 1
        remaining[index] = remaining[n_left]
    return sink, min_val


@numba.njit(cache=True, nogil=True)
def _hungarian_block(aff):
    """Hungarian assignment ``(rows, cols)`` ``(M,)`` of the affinities ``aff (R, C)``
    maximising their total, in row order: the shortest augmenting path algorithm (Crouse,
    IEEE TAES 52(4), 2016), operation for operation as ``scipy.optimize.linear_sum_assignment
    (-aff)`` runs it (a tall matrix transposed, the costs shifted to be non-negative), so the
    same pairs, ties included (tests/test_association.py against scipy)."""
    n_row, n_col = aff.shape
    transpose = n_col < n_row
    cost = -(aff.T if transpose else aff).astype(np.float64)
    for c in cost.ravel():
        if np.isnan(c) or c == -np.inf:
            raise ValueError("association affinities must not be nan or +inf")
    cost = cost - cost.min()
    nr, nc = cost.shape
    u, v = np.zeros(nr), np.zeros(nc)
    spc, path = np.empty(nc), np.full(nc, -1)
    col4row, row4col = np.full(nr, -1), np.full(nc, -1)
    seen, remaining = (np.zeros(nr, np.bool_), np.zeros(nc, np.bool_)), np.empty(nc, np.int64)
    for cur in range(nr):
        sink, min_val = _augment(cost, cur, (u, v), path, row4col, spc, seen, remaining)
        if sink < 0:
            raise ValueError("association affinities allow no complete assignment (-inf)")
        u[cur] += min_val  # the duals
        for i in range(nr):
            if seen[0][i] and i != cur:
                u[i] += min_val - spc[col4row[i]]
        for j in range(nc):
            if seen[1][j]:
                v[j] -= min_val - spc[j]
        j = sink  # augment the previous solution along the path
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    if not transpose:
        return np.arange(nr), col4row
    order = np.argsort(col4row)  # distinct columns: any sort gives this order
    return col4row[order], order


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


@numba.njit(cache=True, nogil=True)
def _greedy_block(aff):
    """Greedy assignment ``(rows, cols)`` ``(M,)`` of the affinities ``aff (R, C)``: pairs by
    increasing cost ``-aff`` (stable sort of the flattened matrix), first come first served,
    in match order (:func:`greedy_assign` of one environment)."""
    n_row, n_col = aff.shape
    cost = -aff.astype(np.float64).reshape(1, n_row, n_col)
    size = min(n_row, n_col)
    env, row, col = np.empty(size, np.int64), np.empty(size, np.int64), np.empty(size, np.int64)
    n = _greedy_kernel(cost, np.ones(cost.shape, np.bool_), env, row, col)
    return row[:n], col[:n]


ALGORITHM_CODES = {name: code for code, name in enumerate(ALGORITHMS)}  # for the compiled loop


@numba.njit(cache=True, nogil=True)
def _assigned_pairs(values, n_d, n_k, code):
    """``(M,)`` the indices into the pairs' affinities ``values`` (block by block, ``n_d[b] x
    n_k[b]`` for environment ``b``) of the pairs each block's assignment picks (``code``: 0
    Hungarian, 1 greedy), block by block in match order."""
    q, m, start = np.empty(int(np.minimum(n_d, n_k).sum()), np.int64), 0, 0
    for b in range(len(n_d)):
        d, k = n_d[b], n_k[b]
        if d * k == 0:
            continue
        block = values[start:start + d * k].reshape(d, k)
        rows, cols = _hungarian_block(block) if code == 0 else _greedy_block(block)
        for i in range(len(rows)):
            q[m] = start + rows[i] * k + cols[i]  # pair index
            m += 1
        start += d * k
    return q[:m]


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

    def birth_order(self) -> tuple[np.ndarray, np.ndarray]:
        """``(env, det)`` ``(M,)``: every environment's births, environment by environment in
        birth order."""
        return _flat_births(self.births, self.num_births)


@numba.njit(cache=True, nogil=True)
def _flat_births(births, num_births):
    """:meth:`BatchMatching.birth_order` of ``births (B, D)``, ``num_births (B,)``."""
    env, det = np.empty(num_births.sum(), np.int64), np.empty(num_births.sum(), np.int64)
    m = 0
    for b in range(len(num_births)):
        for i in range(num_births[b]):
            env[m], det[m] = b, births[b, i]
            m += 1
    return env, det


def associate(
    det, det_valid, trk, trk_valid, *, metric: str, threshold: float, algorithm: str,
    det_var=None, trk_var=None, affinity_dtype=np.float32,
) -> BatchMatching:
    """Associate detections ``det (B, D, 7)`` with tracks ``trk (B, K, 7)`` per environment.

    Only valid detections (``det_valid (B, D)``) and tracks (``trk_valid (B, K)``) take part,
    tracks in slot order. The affinities of all valid pairs of all environments are computed in
    one float64 call (compiled for the overlap metrics) and stored as ``affinity_dtype``
    (float32, as AB3DMOT does); each environment's block is then assigned on its own.
    ``mahalanobis`` needs ``det_var (B, D, 7)`` (diag R) and ``trk_var (B, K, 7)`` (diag of
    ``H P H^T``). Inputs may be numpy or torch; the result is numpy.
    """
    det_valid = np.ascontiguousarray(to_numpy(det_valid, bool))
    trk_valid = np.ascontiguousarray(to_numpy(trk_valid, bool))
    if algorithm not in ALGORITHM_CODES:
        raise ValueError(f"unknown matching algorithm {algorithm!r}; expected one of {ALGORITHMS}")
    min_aff = min_affinity(metric, threshold)
    # every valid pair, block by block (environment-major, detection-major within a block)
    det_slot, trk_slot, n_d, n_k = _pairs_kernel(det_valid, trk_valid)
    det_flat = to_numpy(det, np.float64).reshape(-1, 7)
    trk_flat = to_numpy(trk, np.float64).reshape(-1, 7)
    if metric in OVERLAP_METRICS:  # one compiled loop, each box's footprint computed once
        values = geometry.gathered(metric, det_flat, trk_flat, det_slot, trk_slot)
    else:
        innovation = None
        if metric == "mahalanobis":
            if det_var is None or trk_var is None:
                raise ValueError("metric 'mahalanobis' needs det_var and trk_var")
            innovation = (to_numpy(trk_var, np.float64).reshape(-1, 7)[trk_slot]
                          + to_numpy(det_var, np.float64).reshape(-1, 7)[det_slot])
        with np.errstate(divide="ignore", invalid="ignore"):
            values = affinity(det_flat[det_slot], trk_flat[trk_slot], metric,
                              innovation=innovation)
    values = values.astype(affinity_dtype)
    q = _assigned_pairs(values, n_d, n_k, ALGORITHM_CODES[algorithm])
    trk_to_det, det_to_trk, births, num_births = _matching_kernel(
        det_valid, trk_valid.shape[1], det_slot[q], trk_slot[q], values[q], min_aff)
    return BatchMatching(trk_to_det, det_to_trk, births, num_births)
