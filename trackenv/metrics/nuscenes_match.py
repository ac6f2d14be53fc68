"""One score threshold of the nuScenes tracking evaluation (numpy): the per-frame matching of
py-motmetrics 1.4.0's ``MOTAccumulator.update`` (as nuscenes-devkit 1.2.0 calls it) over a whole
class, and the counts its metrics are computed from.

``MOTAccumulator.update``, per frame: (1) an object keeps the hypothesis it was last matched to
when that hypothesis is in the frame within the gate (objects in frame order, a hypothesis taken
once); (2) the rest by the Hungarian method on the distances (scipy, the gate's blocked entries
replaced by ``2 r c + 1``, ``c = max |d| + 1``, ``r = min(shape)``); a step-2 match of an object
that was matched before to another hypothesis is a SWITCH, else a MATCH; (3) the rest of the
objects are MISSes, of the hypotheses FPs. A frame whose candidate pairs are all lone (each box in
one pair at most) matches them all whatever came before; only the other frames are solved one by
one, in order, with the full frame matrix the library builds (a frame's solution is reused by
the thresholds under which its kept boxes and its objects' last hypotheses are the same).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from trackenv.metrics.nuscenes_boxes import ClassBoxes

__all__ = ["ThresholdCounts", "match_threshold", "threshold_counts"]


@dataclass(frozen=True)
class ThresholdCounts:
    """py-motmetrics' counts of one class at one score threshold (its names in comments)."""

    n_frames: int  # num_frames: frames with a ground-truth or a kept tracker box
    n_gt: int  # num_objects
    n_obj: int  # len(obj_frequencies), ground-truth tracks
    matches: int  # num_matches
    switches: int  # num_switches
    misses: int  # num_misses
    fp: int  # num_false_positives
    dist_sum: float  # noraw D.sum(): distances of the matches and switches
    mt: int  # mostly_tracked: tracked ratio >= 0.8
    ml: int  # mostly_lost: tracked ratio < 0.2
    frag: int  # num_fragmentations_custom
    n_tracked_obj: int  # objects matched at least once
    tid_frames: int  # sum over them of the frames before their first match
    lgd_frames: int  # sum over them of their longest run of missed frames


def _lsa_motmetrics(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """py-motmetrics' ``linear_sum_assignment`` (scipy solver) of a matrix with ``nan`` blocks."""
    valid = np.isfinite(dist)
    if not valid.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if valid.all():
        costs = dist
    else:
        c = np.abs(dist[valid]).max() + 1  # c = max |d| + 1
        costs = np.where(valid, dist, 2 * min(dist.shape) * c + 1)  # l = 2 r c + 1
    rows, cols = linear_sum_assignment(costs)
    ok = valid[rows, cols]
    return rows[ok], cols[ok]


def _solve_frame(b: ClassBoxes, kept: np.ndarray, pairs: np.ndarray, prev: np.ndarray,
                 gt_span: tuple[int, int], trk_span: tuple[int, int]) -> tuple:
    """Steps 1 and 2 of ``update`` for one frame: ``(matched gt boxes, their pair indices)``.

    ``pairs``: the frame's alive candidate pairs; ``prev``: the last matched hypothesis of each
    of the frame's objects (-1: none); ``gt_span``, ``trk_span``: the frame's box index ranges."""
    g0, g1 = gt_span
    cols = np.flatnonzero(kept[trk_span[0]:trk_span[1]]) + trk_span[0]
    col_of = np.full(trk_span[1] - trk_span[0], -1, dtype=np.int64)
    col_of[cols - trk_span[0]] = np.arange(cols.size)
    pair_at = np.full((g1 - g0, cols.size), -1, dtype=np.int64)
    pair_at[b.pair_gt[pairs] - g0, col_of[b.pair_trk[pairs] - trk_span[0]]] = pairs
    # 1. an object keeps its last hypothesis if it is here within the gate (first object wins)
    hyps = b.trk_hyp[cols]
    order = np.argsort(hyps)
    at = np.minimum(np.searchsorted(hyps[order], prev), max(cols.size - 1, 0))
    col = order[at]
    keeps = (prev >= 0) & (hyps[col] == prev)
    keeps[keeps] = pair_at[np.flatnonzero(keeps), col[keeps]] >= 0
    rows1 = np.flatnonzero(keeps)
    _, first = np.unique(col[rows1], return_index=True)
    rows1 = rows1[first]
    cols1 = col[rows1]
    # 2. the rest by the Hungarian method
    dist = np.where(pair_at >= 0, b.pair_dist[np.maximum(pair_at, 0)], np.nan)
    dist[rows1, :] = np.nan
    dist[:, cols1] = np.nan
    rows2, cols2 = _lsa_motmetrics(dist)
    rows = np.concatenate([rows1, rows2])
    return rows + g0, pair_at[rows, np.concatenate([cols1, cols2])]


def _latest(last_hyp: np.ndarray, obj: np.ndarray, hyp: np.ndarray) -> None:
    """``last_hyp[obj] = hyp`` in order (the last assignment of an object wins)."""
    u, i = np.unique(obj[::-1], return_index=True)
    last_hyp[u] = hyp[::-1][i]


def match_threshold(b: ClassBoxes, kept: np.ndarray, *,
                    solved: dict[tuple, tuple] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The events of one threshold, tracker boxes ``kept (T,)``: for each ground-truth box its
    matched pair index or -1 ``(G,)`` (-1: MISS), and whether the match is a SWITCH ``(G,)``.

    ``solved`` caches the solved frames across thresholds, keyed by what a frame's solution
    depends on: its kept tracker boxes and its objects' last hypotheses."""
    solved = {} if solved is None else solved
    alive = np.flatnonzero(kept[b.pair_trk])
    pg, pt = b.pair_gt[alive], b.pair_trk[alive]
    deg_g = np.bincount(pg, minlength=b.gt_frame.size)
    deg_t = np.bincount(pt, minlength=b.trk_frame.size)
    pair_frame = b.gt_frame[pg]
    hard = np.unique(pair_frame[(deg_g[pg] > 1) | (deg_t[pt] > 1)])
    easy = ~np.isin(pair_frame, hard)
    match = np.full(b.gt_frame.size, -1, dtype=np.int64)
    match[pg[easy]] = alive[easy]
    if hard.size:
        easy_pairs, easy_frame = alive[easy], pair_frame[easy]
        gt_start = np.searchsorted(b.gt_frame, np.r_[hard, hard + 1])
        trk_start = np.searchsorted(b.trk_frame, np.r_[hard, hard + 1])
        pair_start = np.searchsorted(pair_frame, np.r_[hard, hard + 1])
        upto = np.searchsorted(easy_frame, hard)
        last_hyp = np.full(b.n_obj, -1, dtype=np.int64)
        done = 0
        for k in range(hard.size):
            chunk = easy_pairs[done:upto[k]]  # lone matches of the frames before
            _latest(last_hyp, b.gt_obj[b.pair_gt[chunk]], b.trk_hyp[b.pair_trk[chunk]])
            done = upto[k]
            gt_span = (gt_start[k], gt_start[k + hard.size])
            trk_span = (trk_start[k], trk_start[k + hard.size])
            prev = last_hyp[b.gt_obj[gt_span[0]:gt_span[1]]]
            key = (int(trk_span[0]), kept[trk_span[0]:trk_span[1]].tobytes(), prev.tobytes())
            if key not in solved:
                solved[key] = _solve_frame(
                    b, kept, alive[pair_start[k]:pair_start[k + hard.size]], prev, gt_span,
                    trk_span)
            rows, pairs = solved[key]
            match[rows] = pairs
            last_hyp[b.gt_obj[rows]] = b.trk_hyp[b.pair_trk[pairs]]
    # a match is a SWITCH when the object's previous match was another hypothesis
    g = np.flatnonzero(match >= 0)
    g = g[np.argsort(b.gt_obj[g], kind="stable")]  # by object, then frame
    hyp = b.trk_hyp[b.pair_trk[match[g]]]
    switch = np.zeros(b.gt_frame.size, dtype=bool)
    same = b.gt_obj[g[1:]] == b.gt_obj[g[:-1]]
    switch[g[1:]] = same & (hyp[1:] != hyp[:-1])
    return match, switch


def _object_counts(b: ClassBoxes, tracked: np.ndarray) -> tuple[int, ...]:
    """MT, ML, FRAG, matched objects, TID and LGD frame sums from ``tracked (G,)``."""
    if tracked.size == 0:
        return 0, 0, 0, 0, 0, 0
    order = np.argsort(b.gt_obj, kind="stable")  # by object, then frame (contiguous frames)
    obj, t = b.gt_obj[order], tracked[order]
    n = t.size
    start = np.r_[True, obj[1:] != obj[:-1]]
    starts = np.flatnonzero(start)
    length = np.diff(np.r_[starts, n])
    hits = np.add.reduceat(t.astype(np.int64), starts)
    ratio = hits / length  # track_ratios
    idx = np.arange(n)
    # FRAG: tracked -> missed transitions before the object's last tracked frame
    last_hit = np.maximum.reduceat(np.where(t, idx, -1), starts)[np.cumsum(start) - 1]
    frag = int((~start & np.r_[False, t[:-1]] & ~t & (idx < last_hit)).sum())
    # TID: frames before the first match; LGD: the longest run of misses
    first_hit = np.minimum.reduceat(np.where(t, idx, n), starts)
    since_hit = idx - np.maximum.accumulate(np.where(t, idx, np.where(start, idx - 1, -1)))
    longest_gap = np.maximum.reduceat(since_hit, starts)
    seen = hits > 0
    return (int((ratio >= 0.8).sum()), int((ratio < 0.2).sum()), frag, int(seen.sum()),
            int((first_hit - starts)[seen].sum()), int(longest_gap[seen].sum()))


def threshold_counts(b: ClassBoxes, kept: np.ndarray, *,
                     solved: dict[tuple, tuple] | None = None) -> ThresholdCounts:
    """The counts of one threshold (tracker boxes ``kept (T,)``; ``solved``: as
    :func:`match_threshold`)."""
    match, switch = match_threshold(b, kept, solved=solved)
    tracked = match >= 0
    busy = np.zeros(b.n_frames, dtype=bool)
    busy[b.gt_frame] = True
    busy[b.trk_frame[kept]] = True
    mt, ml, frag, n_seen, tid, lgd = _object_counts(b, tracked)
    return ThresholdCounts(
        n_frames=int(busy.sum()), n_gt=int(match.size), n_obj=b.n_obj,
        matches=int((tracked & ~switch).sum()), switches=int(switch.sum()),
        misses=int((~tracked).sum()), fp=int(kept.sum() - tracked.sum()),
        dist_sum=float(b.pair_dist[match[tracked]].sum()), mt=mt, ml=ml, frag=frag,
        n_tracked_obj=n_seen, tid_frames=tid, lgd_frames=lgd,
    )
