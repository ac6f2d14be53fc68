"""Per-frame matching of ground truth and tracker boxes, as the AB3DMOT / KITTI evaluation does
(numpy): the same-frame candidate pairs with their 3D IoU (:func:`overlapping_pairs`), the
optimal per-frame assignment of a whole run (:func:`match_run`) and of one frame
(:func:`frame_true_positives`, the life-cycle env's per-track credit). One matcher: lone pairs
directly, the rest by the Hungarian method on ``1 - IoU`` with blocked entries.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from trackenv.metrics.iou import iou_3d
from trackenv.metrics.prepared_run import PreparedRun

__all__ = ["CIRCLE_MARGIN", "same_frame_pairs", "overlapping_pairs", "match_run",
           "frame_true_positives"]

CIRCLE_MARGIN = 1e-6  # metres added to the circumscribed-circle test before the exact IoU


def same_frame_pairs(frame_a: np.ndarray, frame_b: np.ndarray, n_frames: int):
    """All index pairs ``(ia, ib)`` with ``frame_a[ia] == frame_b[ib]``, in the order of ``a``."""
    order_b = np.argsort(frame_b, kind="stable")
    count_b = np.bincount(frame_b, minlength=n_frames)
    start_b = np.cumsum(count_b) - count_b
    reps = count_b[frame_a]
    ia = np.repeat(np.arange(frame_a.size), reps)
    offset = np.arange(ia.size) - np.repeat(np.cumsum(reps) - reps, reps)
    ib = order_b[start_b[frame_a[ia]] + offset]
    return ia, ib


def overlapping_pairs(gt_frame, gt_box, trk_frame, trk_box, n_frames):
    """Same-frame pairs with IoU > 0: ``(gt index, tracker index, IoU)``, each ``(S,)``.

    Pairs whose circumscribed ground circles do not meet (IoU exactly 0) skip the clipping.
    """
    return _overlapping(*same_frame_pairs(gt_frame, trk_frame, n_frames), gt_box, trk_box)


def _overlapping(ig: np.ndarray, it: np.ndarray, gt_box: np.ndarray, trk_box: np.ndarray):
    """The candidate pairs ``(ig, it)`` with IoU > 0, as :func:`overlapping_pairs` returns
    them."""
    # circumscribed radius r = sqrt(l^2 + w^2) / 2 ; centres (x, z)
    radius_g = 0.5 * np.hypot(gt_box[:, 1], gt_box[:, 2])
    radius_t = 0.5 * np.hypot(trk_box[:, 1], trk_box[:, 2])
    dist = np.hypot(gt_box[ig, 3] - trk_box[it, 3], gt_box[ig, 5] - trk_box[it, 5])
    near = dist <= radius_g[ig] + radius_t[it] + CIRCLE_MARGIN
    ig, it = ig[near], it[near]
    iou = iou_3d(gt_box[ig], trk_box[it])
    overlap = iou > 0.0
    return ig[overlap], it[overlap], iou[overlap]


def _solve_frame(pair_gt: np.ndarray, pair_trk: np.ndarray, pair_cost: np.ndarray,
                 group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian matching of one frame's shared candidate pairs ``group (n,)`` (indices into
    the ``pair_*`` arrays).

    Returns the matched ground-truth boxes and their pair indices. The cost matrix holds ``1 - IoU``
    for gated pairs and a blocking cost above any sum of gated costs elsewhere.
    """
    rows, ri = np.unique(pair_gt[group], return_inverse=True)
    cols, ci = np.unique(pair_trk[group], return_inverse=True)
    blocked = 1.0 + min(rows.size, cols.size)  # gated costs are below 1 each
    cost = np.full((rows.size, cols.size), blocked)
    cost[ri, ci] = pair_cost[group]
    pair_of = np.full((rows.size, cols.size), -1, dtype=np.int64)
    pair_of[ri, ci] = group
    r, c = linear_sum_assignment(cost)
    ok = pair_of[r, c] >= 0
    return rows[r[ok]], pair_of[r[ok], c[ok]]


def _match_pairs(pair_gt, pair_trk, pair_cost, pair_frame, alive: np.ndarray, n_gt: int,
                 n_trk: int, solved: dict[bytes, tuple]) -> np.ndarray:
    """The optimal per-frame assignment among the candidate pairs ``alive`` (indices into the
    ``pair_*`` arrays, sorted by frame): for each of the ``n_gt`` ground-truth boxes the index
    of its matched pair, or -1 ``(n_gt,)`` (:func:`match_run`)."""
    pg, pt = pair_gt[alive], pair_trk[alive]
    deg_g = np.bincount(pg, minlength=n_gt)
    deg_t = np.bincount(pt, minlength=n_trk)
    lone = (deg_g[pg] == 1) & (deg_t[pt] == 1)
    match = np.full(n_gt, -1, dtype=np.int64)
    match[pg[lone]] = alive[lone]
    shared = alive[~lone]
    if shared.size:
        bounds = np.flatnonzero(np.diff(pair_frame[shared])) + 1
        for group in np.split(shared, bounds):
            key = group.tobytes()
            if key not in solved:
                solved[key] = _solve_frame(pair_gt, pair_trk, pair_cost, group)
            rows, pairs = solved[key]
            match[rows] = pairs
    return match


def match_run(
    run: PreparedRun, kept: np.ndarray, *, solved: dict[bytes, tuple] | None = None
) -> np.ndarray:
    """Optimal per-frame assignment among the tracker boxes ``kept (T,)``.

    Returns, for each ground-truth box, the index of its matched candidate pair, or -1 ``(G,)``.
    Munkres on the cost matrix with blocked entries (``1e9`` in the reference) maximizes the
    number of gated matches first, then minimizes their summed cost; connected components of the
    gated-pair graph are independent, so a pair whose two boxes have no other gated partner is
    matched directly and only the remaining frames go to the Hungarian solver. ``solved`` caches
    those frames' solutions across calls (keyed by the frame's surviving pairs).
    """
    solved = {} if solved is None else solved
    alive = np.flatnonzero(kept[run.pair_trk])
    return _match_pairs(run.pair_gt, run.pair_trk, run.pair_cost, run.pair_frame, alive,
                        run.gt_frame.size, run.trk_frame.size, solved)


def frame_true_positives(trk_box: np.ndarray, gt_box: np.ndarray,
                         iou_threshold: float) -> np.ndarray:
    """``(T,)`` whether each tracker box of one frame ``trk_box (T, 7)`` is matched to one of
    ``gt_box (G, 7)`` (file convention ``h w l x y z ry``) as :func:`match_run` matches a frame:
    the candidate pairs of :func:`trackenv.metrics.clear.prepare_run` (IoU > 0,
    ``1 - IoU <= 1 - iou_threshold``), lone pairs directly, the rest by the Hungarian method.
    No category, ignored or DontCare handling (the boxes are taken as they are)."""
    trk, gt = np.asarray(trk_box, dtype=np.float64), np.asarray(gt_box, dtype=np.float64)
    tp = np.zeros(len(trk), dtype=bool)
    if not len(trk) or not len(gt):
        return tp
    every = np.arange(len(gt) * len(trk))  # one frame: every pair, in the order of gt
    ig, it, iou = _overlapping(every // len(trk), every % len(trk), gt, trk)
    cost = 1.0 - iou
    gate = cost <= 1.0 - iou_threshold
    pair_gt, pair_trk = ig[gate], it[gate]
    match = _match_pairs(pair_gt, pair_trk, cost[gate], np.zeros(len(pair_gt), dtype=np.int64),
                         np.arange(len(pair_gt)), len(gt), len(trk), {})
    tp[pair_trk[match[match >= 0]]] = True
    return tp
