"""One evaluation call of the AB3DMOT / KITTI 3D MOT protocol, batched over a whole run (numpy).

``prepare_run`` turns the label and result tables of every sequence into flat arrays (one row per
box, frames numbered globally across sequences) and computes the 3D IoUs of all same-frame
(ground truth, tracker) pairs once. ``evaluate_call`` then evaluates one score threshold: Hungarian
matching per frame, the CLEAR counts, the sticky ``valid`` flags of the published script and the
trajectory metrics (IDS, FRAG, MT/PT/ML). ``clear_metrics`` turns the counts into the scalar
metrics. The threshold sweep lives in :mod:`trackenv.metrics.recall_sweep`. See
``docs/evaluation-spec.md`` for the rules, which are implemented here line for line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics.matching import (
    match_run,
    overlapping_pairs,
    same_frame_pairs,
)
from trackenv.metrics.prepared_run import PreparedRun

__all__ = [
    "CategoryRule",
    "CATEGORIES",
    "Protocol",
    "PROTOCOLS",
    "EvalParams",
    "PreparedRun",
    "CallCounts",
    "lower_types",
    "kept_types",
    "prepare_run",
    "match_run",
    "ignored_tracker_boxes",
    "evaluate_call",
    "clear_metrics",
]

DONTCARE = "dontcare"
NO_THRESHOLD = -10000.0  # the reference's "no score filter" threshold (call 0)


@dataclass(frozen=True)
class CategoryRule:
    """Lines a category keeps (a substring of the lower-cased type) and its neighbour class."""

    names: tuple[str, ...]
    neighbour: str | None


CATEGORIES = {
    "car": CategoryRule(("car", "van", DONTCARE), "van"),
    "pedestrian": CategoryRule(("pedestrian", "person_sitting", DONTCARE), "person_sitting"),
    "cyclist": CategoryRule(("cyclist", DONTCARE), None),
}


@dataclass(frozen=True)
class Protocol:
    """``height_rule``: ignore unmatched, never-matched tracker boxes whose 2D height is small."""

    name: str
    height_rule: bool


PROTOCOLS = {
    "reference": Protocol("reference", height_rule=True),
    "strict": Protocol("strict", height_rule=False),
}


@dataclass(frozen=True)
class EvalParams:
    """The evaluation's constants (defaults: the published KITTI 3D MOT settings)."""

    iou_threshold: float = 0.25
    category: str = "car"
    max_truncation: int = 0
    max_occlusion: int = 2
    min_height: float = 25.0  # px, the 2D-height rule
    dontcare_overlap: float = 0.5  # fraction of a tracker 2D box inside a DontCare box
    num_sample_points: int = 41  # recall levels k / (num_sample_points - 1)

    def __post_init__(self):
        if not 0.0 < self.iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in (0, 1] ({self.iou_threshold!r})")
        if self.category not in CATEGORIES:
            raise ValueError(
                f"category must be one of {sorted(CATEGORIES)} ({self.category!r})"
            )
        if self.num_sample_points < 2:
            raise ValueError(f"num_sample_points must be >= 2 ({self.num_sample_points!r})")


@dataclass(frozen=True)
class CallCounts:
    """Counts of one evaluation call (the reference's names in comments)."""

    tp: int  # tp, matches including ignored ground truth
    itp: int  # itp
    fn: int  # fn
    ifn: int  # ifn
    fp: int  # fp
    n_gt: int  # n_gt, ground truth minus ignored
    n_igt: int  # n_igt
    n_tr: int  # n_tr, tracker boxes that passed the score filter
    n_itr: int  # n_itr
    iou_sum: float  # total_cost, sum of 1 - cost over all matches
    modp_sum: float  # sum(MODP_t)
    ids: int  # id_switches
    frag: int  # fragments
    mt: int
    pt: int
    ml: int
    n_traj: int  # n_gt_trajectories minus wholly ignored ones
    n_gt_traj: int
    n_trk_traj: int
    tp_scores: np.ndarray  # (tp,) the matched tracker boxes' scores


def lower_types(types: np.ndarray) -> np.ndarray:
    """Lower-cased type names ``(N,)`` (computed once per distinct name)."""
    uniq, inverse = np.unique(np.asarray(types, dtype=str), return_inverse=True)
    return np.char.lower(uniq)[inverse]


def kept_types(lower: np.ndarray, rule: CategoryRule) -> np.ndarray:
    """A line is kept when one of the category's names is a substring of its lower-cased type."""
    uniq, inverse = np.unique(lower, return_inverse=True)
    keep = np.array([any(n in t for n in rule.names) for t in uniq], dtype=bool)
    return keep[inverse]


def _fraction_inside(box: np.ndarray, area_box: np.ndarray) -> np.ndarray:
    """The reference ``boxoverlap(a, b, "a")``: ``|a n b| / |a|`` of 2D boxes ``(P, 2, 4)``."""
    a, b = box[:, 0], box[:, 1]
    w = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    overlap = (w > 0) & (h > 0)
    return np.where(overlap, w * h / np.where(overlap, area_box, 1.0), 0.0)


def _group_index(seq: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Index ``0..n-1`` of each row's distinct ``(sequence, id)`` -> ``(N,)``."""
    if ids.size == 0:
        return np.zeros(0, dtype=np.int64)
    _, group = np.unique(np.stack([seq, ids], axis=1), axis=0, return_inverse=True)
    return group.ravel()


def _track_means(seq: np.ndarray, ids: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Each box takes the mean score of its (sequence, track id), averaged once (``math.fsum``)."""
    if ids.size == 0:
        return score.copy()
    track = _group_index(seq, ids)
    order = np.argsort(track, kind="stable")
    bounds = np.flatnonzero(np.diff(track[order])) + 1
    means = np.array([math.fsum(group) / group.size for group in np.split(score[order], bounds)])
    return means[track]


def _check_frames(name: str, what: str, frames: np.ndarray, entry: SeqMapEntry) -> None:
    bad = np.flatnonzero((frames < entry.first) | (frames > entry.last))
    if bad.size:
        raise ValueError(
            f"sequence {name}: {what} frame {int(frames[bad[0]])} outside the sequence map's "
            f"{entry.first}..{entry.last}"
        )


def _sequence_rows(
    entry: SeqMapEntry, offset: int, gt: TrackTable, trk: TrackTable, params: EvalParams
) -> tuple[dict, dict, dict]:
    """Columns of one sequence's ground truth, DontCare boxes and tracker boxes (global frames)."""
    rule = CATEGORIES[params.category]
    name = entry.name
    _check_frames(name, "label", gt.frame, entry)
    _check_frames(name, "tracker", trk.frame, entry)
    frame = offset + gt.frame - entry.first
    lower = lower_types(gt.type)
    dontcare = lower == DONTCARE
    # the reference skips non-DontCare objects with track id -1
    keep = kept_types(lower, rule) & (dontcare | (gt.track_id != -1))
    obj = keep & ~dontcare
    ignored = (
        (np.trunc(gt.occlusion) > params.max_occlusion)
        | (np.trunc(gt.truncation) > params.max_truncation)
        | (lower == rule.neighbour)
    )
    gt_cols = {"frame": frame[obj], "id": gt.track_id[obj], "ignored": ignored[obj],
               "box": gt.box3d[obj]}
    dc_cols = {"frame": frame[keep & dontcare], "box2d": gt.box2d[keep & dontcare]}

    lower = lower_types(trk.type)
    keep = kept_types(lower, rule)
    if (trk.track_id[keep] < 0).any():
        i = int(np.flatnonzero(keep & (trk.track_id < 0))[0])
        raise ValueError(
            f"sequence {name}: tracker box {i} (frame {int(trk.frame[i])}) has track id"
            f" {int(trk.track_id[i])}; every tracker box needs an id >= 0"
        )
    height = np.abs(trk.box2d[:, 1] - trk.box2d[:, 3])  # |y1 - y2|
    trk_cols = {
        "frame": (offset + trk.frame - entry.first)[keep], "id": trk.track_id[keep],
        "raw_score": trk.score[keep], "neighbour": (lower == rule.neighbour)[keep],
        "small": (height <= params.min_height)[keep], "box2d": trk.box2d[keep],
        "box": trk.box3d[keep], "dontcare": (lower == DONTCARE)[keep],
    }
    return gt_cols, dc_cols, trk_cols


def _stack_by_frame(parts: list[dict], seq_index: list[int]) -> dict:
    """Concatenate per-sequence columns (adding ``seq``) and sort the rows by frame (stable)."""
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    cols["seq"] = np.concatenate([np.full(p["frame"].size, i) for p, i in
                                  zip(parts, seq_index, strict=True)])
    order = np.argsort(cols["frame"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


def prepare_run(
    tracks: dict[str, TrackTable],
    labels: dict[str, TrackTable],
    seqmap: list[SeqMapEntry],
    params: EvalParams,
) -> PreparedRun:
    """Flatten a run and compute its candidate pairs (IoUs once, reused by every call)."""
    parts = []
    offset = 0
    for entry in seqmap:
        for source, tables in (("labels", labels), ("tracks", tracks)):
            if entry.name not in tables:
                raise ValueError(f"sequence {entry.name} of the sequence map has no {source}")
        parts.append(
            _sequence_rows(entry, offset, labels[entry.name], tracks[entry.name], params)
        )
        offset += entry.num_frames
    n_frames = offset
    index = list(range(len(seqmap)))
    gt, dc, trk = (_stack_by_frame([p[k] for p in parts], index) for k in range(3))
    trk_score = _track_means(trk["seq"], trk["id"], trk["raw_score"])

    # tracker boxes more than half inside a DontCare box (2D)
    it, idc = same_frame_pairs(trk["frame"], dc["frame"], n_frames)
    box2d = trk["box2d"]
    area = (box2d[:, 2] - box2d[:, 0]) * (box2d[:, 3] - box2d[:, 1])
    inside = _fraction_inside(np.stack([box2d[it], dc["box2d"][idc]], axis=1), area[it])
    trk_in_dc = np.zeros(trk["frame"].size, dtype=bool)
    trk_in_dc[it[inside > params.dontcare_overlap]] = True

    # trajectories: distinct (sequence, id), boxes sorted by (trajectory, frame)
    traj = _group_index(gt["seq"], gt["id"])
    traj_order = np.lexsort((gt["frame"], traj))
    not_dc = ~trk["dontcare"]
    n_trk_traj = int(_group_index(trk["seq"][not_dc], trk["id"][not_dc]).max(initial=-1)) + 1

    sim_gt, sim_trk, sim_iou = overlapping_pairs(
        gt["frame"], gt["box"], trk["frame"], trk["box"], n_frames
    )
    # the gate: cost c = 1 - IoU <= 1 - threshold
    cost = 1.0 - sim_iou
    gate = cost <= 1.0 - params.iou_threshold
    pair_gt, pair_trk, pair_cost = sim_gt[gate], sim_trk[gate], cost[gate]
    return PreparedRun(
        n_frames=n_frames,
        gt_frame=gt["frame"],
        gt_ignored=gt["ignored"],
        traj_order=traj_order,
        traj_of=traj[traj_order],
        n_gt_traj=int(traj.max(initial=-1)) + 1,
        trk_frame=trk["frame"],
        trk_id=trk["id"],
        trk_score=trk_score,
        trk_exempt=trk["neighbour"] | trk_in_dc,
        trk_small=trk["small"],
        trk_traj=_group_index(trk["seq"], trk["id"]),
        n_trk_traj=n_trk_traj,
        sim_gt=sim_gt,
        sim_trk=sim_trk,
        sim_iou=sim_iou,
        pair_gt=pair_gt,
        pair_trk=pair_trk,
        pair_cost=pair_cost,
        pair_frame=gt["frame"][pair_gt],
    )


def _trajectory_counts(run: PreparedRun, g_sorted: np.ndarray, ign: np.ndarray):
    """IDS, FRAG, MT, PT, ML and the trajectory count, vectorized over all trajectories.

    ``g_sorted (G,)``: matched tracker id (-1 if none) of each box in (trajectory, frame) order;
    ``ign (G,)`` the boxes' ignore flags in that order. The reference loop keeps ``last`` (the
    last seen tracker id, reset to -1 by ignored frames); ``last`` before frame ``f`` is the value
    of the latest "event" before ``f``, an event being the first frame (value ``g[0]``), an
    ignored frame (-1) or a matched frame (``g[f]``).
    """
    n = g_sorted.size
    if n == 0:
        return 0, 0, 0, 0, 0, 0
    traj = run.traj_of
    start = np.ones(n, dtype=bool)
    start[1:] = traj[1:] != traj[:-1]
    end = np.ones(n, dtype=bool)
    end[:-1] = start[1:]
    matched = g_sorted != -1
    event = start | ign | matched
    event_value = np.where(start | ~ign, g_sorted, -1)
    latest = np.maximum.accumulate(np.where(event, np.arange(n), 0))
    last = np.empty(n, dtype=np.int64)
    last[1:] = event_value[latest[:-1]]
    last[0] = -1
    prev = np.roll(g_sorted, 1)
    nxt = np.roll(g_sorted, -1)
    body = ~start & ~ign  # frames f >= 1 the loop does not skip
    # IDS: last != g[f] and last != -1 and g[f] != -1 and g[f-1] != -1
    ids_f = body & (last != g_sorted) & (last != -1) & matched & (prev != -1)
    # FRAG (f < len-1): g[f-1] != g[f] and last != -1 and g[f] != -1 and g[f+1] != -1
    frag_f = body & ~end & (prev != g_sorted) & (last != -1) & matched & (nxt != -1)
    # FRAG at the last frame (len > 1): g[f-1] != g[f] and g[f] != -1 and not ign[f]
    frag_f |= body & end & (prev != g_sorted) & matched

    n_traj_all = int(traj[-1]) + 1
    length = np.bincount(traj, minlength=n_traj_all)
    n_ign = np.bincount(traj, weights=ign, minlength=n_traj_all)
    tracked = np.bincount(traj, weights=(start & matched) | (body & matched), minlength=n_traj_all)
    counted = n_ign < length  # trajectories not ignored in all their frames
    ids = int(np.bincount(traj, weights=ids_f, minlength=n_traj_all)[counted].sum())
    frag = int(np.bincount(traj, weights=frag_f, minlength=n_traj_all)[counted].sum())
    # ratio = tracked / (len - ignored frames): MT if > 0.8, ML if < 0.2, else PT
    ratio = tracked[counted] / (length[counted] - n_ign[counted])
    mt = int((ratio > 0.8).sum())
    ml = int((ratio < 0.2).sum())
    pt = int(counted.sum()) - mt - ml
    return ids, frag, mt, pt, ml, int(counted.sum())


def ignored_tracker_boxes(
    run: PreparedRun, kept: np.ndarray, valid: np.ndarray, protocol: Protocol
) -> np.ndarray:
    """Kept tracker boxes ``(T,)`` that a call ignores: never matched (``valid`` after the call)
    and exempt, or small under a protocol with the 2D-height rule."""
    rule = run.trk_exempt | run.trk_small if protocol.height_rule else run.trk_exempt
    return kept & ~valid & rule


def evaluate_call(
    run: PreparedRun,
    threshold: float,
    ever_matched: np.ndarray,
    protocol: Protocol,
    *,
    match: np.ndarray | None = None,
) -> tuple[CallCounts, np.ndarray]:
    """One call of the reference's ``compute3rdPartyMetrics(threshold)``.

    ``ever_matched (T,)``: the sticky ``valid`` flags left by the earlier calls of the run.
    Returns the counts and the updated flags (a new array). A tracker box is kept when its track's
    mean score is not below ``threshold``. ``match``: ``match_run``'s result for this threshold,
    when already known (it does not depend on the flags or the protocol).
    """
    kept = ~(run.trk_score < threshold)
    if match is None:
        match = match_run(run, kept)
    has = match >= 0
    pairs = match[has]
    trk_matched = np.zeros(run.trk_frame.size, dtype=bool)
    trk_matched[run.pair_trk[pairs]] = True
    valid = ever_matched | trk_matched

    gi = run.gt_ignored
    tp = int(has.sum())
    itp = int((has & gi).sum())
    ifn = int((~has & gi).sum())
    fn = int((~has & ~gi).sum())
    n_igt = int(gi.sum())
    n_gt = gi.size - n_igt

    ignored_trk = ignored_tracker_boxes(run, kept, valid, protocol)
    n_tr = int(kept.sum())
    n_itr = int(ignored_trk.sum())
    fp = n_tr - tp - n_itr

    overlap = 1.0 - run.pair_cost[pairs]
    iou_sum = float(overlap.sum())
    # MODP_t = mean overlap of the frame's non-ignored matches, 1 for a frame with none
    counted = ~gi[has]
    frame = run.gt_frame[has][counted]
    n_match = np.bincount(frame, minlength=run.n_frames)
    s = np.bincount(frame, weights=overlap[counted], minlength=run.n_frames)
    modp_sum = float(np.where(n_match > 0, s / np.maximum(n_match, 1), 1.0).sum())

    g = np.full(match.size, -1, dtype=np.int64)  # matched tracker id per GT box, -1 if none
    g[has] = run.trk_id[run.pair_trk[pairs]]
    ids, frag, mt, pt, ml, n_traj = _trajectory_counts(
        run, g[run.traj_order], gi[run.traj_order]
    )
    counts = CallCounts(
        tp=tp, itp=itp, fn=fn, ifn=ifn, fp=fp, n_gt=n_gt, n_igt=n_igt, n_tr=n_tr, n_itr=n_itr,
        iou_sum=iou_sum, modp_sum=modp_sum, ids=ids, frag=frag, mt=mt, pt=pt, ml=ml,
        n_traj=n_traj, n_gt_traj=run.n_gt_traj, n_trk_traj=run.n_trk_traj,
        tp_scores=run.trk_score[run.pair_trk[pairs]],
    )
    return counts, valid


def clear_metrics(c: CallCounts, n_frames: int, recall_level: float = 1.0) -> dict:
    """Scalar metrics of one call, as the reference computes them (fractions)."""
    if c.fp + c.tp == 0 or c.tp + c.fn == 0:
        recall = precision = 0.0
    else:
        recall = c.tp / (c.tp + c.fn)  # recall = tp / (tp + fn)
        precision = c.tp / (c.fp + c.tp)  # precision = tp / (tp + fp)
    f1 = 0.0 if recall + precision == 0 else 2.0 * precision * recall / (precision + recall)
    if c.n_gt == 0:
        mota = moda = smota = motal = -math.inf
    else:
        mota = 1.0 - (c.fn + c.fp + c.ids) / c.n_gt  # MOTA = 1 - (fn + fp + ids) / n_gt
        moda = 1.0 - (c.fn + c.fp) / c.n_gt  # MODA = 1 - (fn + fp) / n_gt
        # sMOTA = min(1, max(0, 1 - (fn + fp + ids - (1 - r) n_gt) / (r n_gt)))
        smota = min(1.0, max(0.0, 1.0 - (c.fn + c.fp + c.ids - (1.0 - recall_level) * c.n_gt)
                             / (recall_level * c.n_gt)))
        log_ids = math.log10(c.ids) if c.ids > 0 else 0.0
        motal = 1.0 - (c.fn + c.fp + log_ids) / c.n_gt  # MOTAL = 1 - (fn + fp + log10 ids) / n_gt
    denom = c.n_traj
    return {
        "sMOTA": smota,
        "MOTA": mota,
        "MOTP": c.iou_sum / c.tp if c.tp else 0.0,  # MOTP = sum of TP IoUs / tp
        "MOTAL": motal,
        "MODA": moda,
        "MODP": c.modp_sum / n_frames,
        "Recall": recall,
        "Precision": precision,
        "F1": f1,
        "FAR": c.fp / n_frames,  # FAR = fp / frames
        "MT": c.mt / denom if denom else 0.0,
        "PT": c.pt / denom if denom else 0.0,
        "ML": c.ml / denom if denom else 0.0,
    }
