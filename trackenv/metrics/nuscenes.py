"""The nuScenes tracking metrics (nuscenes-devkit 1.2.0, ``nuscenes.eval.tracking``) on
KITTI-format files, numpy only: per class and over the classes, AMOTA / AMOTP over the recall
points and the CLEAR-style fields at the best MOTA.

Per class (``TrackingEvaluation.accumulate``): one unfiltered matching gives the scores of the
matched (MATCH, not SWITCH) tracker boxes; the score thresholds are ``np.interp`` of those scores,
sorted descending, at the recall points ``linspace(min_recall, 1, num_thresholds)`` (recall
``k / num_gt`` after ``k`` scores), ``nan`` beyond the recall reached. Each distinct threshold
is evaluated once (tracker boxes with score ``>=`` it); a repeated threshold repeats its values.
Then (``TrackingEval.evaluate``): ``AMOTA`` = mean of MOTAR over the points, ``AMOTP`` = mean of
MOTP (an unreached point counts MOTAR 0, MOTP 2 m); the other fields are those of the point of
the highest MOTA (the first, i.e. the highest recall, among equals). A class without ground
truth has ``nan`` fields; the mean over the classes (``TrackingMetrics.compute_metric``) skips
``nan`` and sums MT, ML, TP, FP, FN, IDS and FRAG. Box preparation:
:mod:`trackenv.metrics.nuscenes_boxes`; matching: :mod:`trackenv.metrics.nuscenes_match`.
"""

from __future__ import annotations

import math

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics.nuscenes_boxes import ClassBoxes, NuscParams, prepare_classes
from trackenv.metrics.nuscenes_match import ThresholdCounts, match_threshold, threshold_counts

__all__ = ["NUSC_KEYS", "NUSC_SUMMED", "nusc_recall_thresholds", "threshold_fields",
           "evaluate_class", "mean_over_classes", "evaluate_nuscenes"]

# the per-threshold fields (the devkit's MOT_METRIC_MAP values, its names in comments)
CURVE_KEYS = ("MOTAR", "MOTA", "MOTP", "Recall", "GT", "TP", "FP", "FN", "IDS", "FRAG", "MT",
              "ML", "FAF", "TID", "LGD")
NUSC_KEYS = ("AMOTA", "AMOTP") + CURVE_KEYS  # the devkit's TRACKING_METRICS
NUSC_SUMMED = ("MT", "ML", "TP", "FP", "FN", "IDS", "FRAG")  # summed over classes, else mean
COUNTS = NUSC_SUMMED + ("GT",)
# the devkit's metric_worst for an unreached recall point (amota, amotp) or class
WORST = {"AMOTA": 0.0, "AMOTP": 2.0, "MOTAR": 0.0, "MOTA": 0.0, "MOTP": 2.0, "Recall": 0.0,
         "MT": 0.0, "FAF": 500.0, "TP": 0.0, "TID": 20.0, "LGD": 20.0}


def nusc_recall_thresholds(scores: np.ndarray, num_gt: int,
                           params: NuscParams) -> tuple[np.ndarray, np.ndarray]:
    """``(thresholds, recall points)``, each ``(num_thresholds,)``, the highest recall first,
    as ``TrackingEvaluation.compute_thresholds``; ``nan`` thresholds where the recall point is
    not reached (all ``nan`` without scores)."""
    n = params.num_thresholds
    rec_interp = np.linspace(params.min_recall, 1, n).round(12)
    if len(scores) == 0:
        return np.full(n, np.nan), np.full(n, np.nan)
    ordered = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    rec = np.arange(1, ordered.size + 1) / num_gt  # recall after k scores: k / num_gt
    thresholds = np.interp(rec_interp, rec, ordered, right=0)
    thresholds[rec_interp > rec.max()] = np.nan
    return thresholds[::-1].copy(), rec_interp[::-1].copy()


def threshold_fields(c: ThresholdCounts, sample_period: float) -> dict:
    """The devkit's per-threshold metrics of one class (its ``metrics.py``, py-motmetrics)."""
    recall = c.matches / c.n_gt  # motar's recall: num_matches / num_objects
    nominator = (c.misses + c.switches + c.fp) - (1 - recall) * c.n_gt
    denominator = recall * c.n_gt
    # MOTAR = max(0, 1 - (FN + IDS + FP - (1 - r) GT) / (r GT))
    motar = math.nan if denominator == 0 else max(0.0, 1 - nominator / denominator)
    detections = c.matches + c.switches
    n_obj = c.n_tracked_obj
    return {
        "MOTAR": motar,
        "MOTA": max(0.0, 1.0 - (c.misses + c.switches + c.fp) / c.n_gt),  # clipped at 0
        "MOTP": c.dist_sum / detections if detections else math.nan,  # mean match distance
        "Recall": detections / c.n_gt,  # (matches + switches) / GT
        "GT": c.n_gt, "TP": c.matches, "FP": c.fp, "FN": c.misses, "IDS": c.switches,
        "FRAG": c.frag, "MT": c.mt, "ML": c.ml,
        "FAF": c.fp / c.n_frames * 100,  # false alarms per 100 frames
        "TID": c.tid_frames * sample_period / n_obj if n_obj else math.nan,
        "LGD": c.lgd_frames * sample_period / n_obj if n_obj else math.nan,
    }


def _number(key: str, value: float) -> int | float:
    """A count as an integer (where defined), the rest as floats."""
    value = float(value)
    return int(value) if key in COUNTS and math.isfinite(value) and value == int(value) else value


def _curves(b: ClassBoxes, thresholds: np.ndarray, params: NuscParams,
            solved: dict[tuple, tuple]) -> dict:
    """Each per-threshold field over the recall points ``(num_thresholds,)`` (``nan`` where a
    point is not reached; the worst values where none is)."""
    n = thresholds.size
    valid = ~np.isnan(thresholds)
    if not valid.any():
        worst = {k: WORST.get(k, math.nan) for k in CURVE_KEYS}
        worst.update(ML=b.n_obj, GT=b.gt_frame.size, FN=b.gt_frame.size)
        return {k: np.full(n, float(v)) for k, v in worst.items()}
    curves = {k: np.full(n, np.nan) for k in CURVE_KEYS}
    for t in np.unique(thresholds[valid]):
        counts = threshold_counts(b, b.trk_score >= t, solved=solved)
        fields = threshold_fields(counts, params.sample_period)
        at = thresholds == t
        for k in CURVE_KEYS:
            curves[k][at] = fields[k]
    return curves


def evaluate_class(b: ClassBoxes, params: NuscParams) -> dict:
    """The devkit's fields of one class, plus ``best_threshold`` and ``per_threshold`` (the
    recall points, highest first: threshold, recall point and the per-threshold fields)."""
    n = params.num_thresholds
    if b.gt_frame.size == 0:
        fields = dict.fromkeys(NUSC_KEYS, math.nan)
        fields.update(best_threshold=math.nan, per_threshold=[])
        return fields
    # the devkit's accumulate_threshold(None): every tracker box
    solved: dict[tuple, tuple] = {}  # frames solved, shared by the thresholds
    match, switch = match_threshold(b, np.ones(b.trk_frame.size, dtype=bool), solved=solved)
    scores = b.trk_score[b.pair_trk[match[(match >= 0) & ~switch]]]
    thresholds, recalls = nusc_recall_thresholds(scores, b.gt_frame.size, params)
    curves = _curves(b, thresholds, params, solved)
    best = int(np.nanargmax(curves["MOTA"]))
    fields = {
        # AMOTA = mean MOTAR, AMOTP = mean MOTP over the points, unreached ones the worst
        "AMOTA": float(np.mean(np.where(np.isnan(curves["MOTAR"]), WORST["AMOTA"],
                                        curves["MOTAR"]))),
        "AMOTP": float(np.mean(np.where(np.isnan(curves["MOTP"]), WORST["AMOTP"],
                                        curves["MOTP"]))),
    }
    fields.update({k: _number(k, curves[k][best]) for k in CURVE_KEYS})
    fields["best_threshold"] = float(thresholds[best])
    fields["per_threshold"] = [
        {"threshold": float(thresholds[i]), "recall_point": float(recalls[i]),
         **{k: _number(k, curves[k][i]) for k in CURVE_KEYS}} for i in range(n)]
    return fields


def mean_over_classes(per_class: dict[str, dict]) -> dict:
    """``TrackingMetrics.compute_metric(m, 'all')``: ``nan``-skipping sums of MT, ML, TP, FP,
    FN, IDS, FRAG, means of the rest (``nan`` where no class has a value)."""
    out = {}
    for key in NUSC_KEYS:
        values = np.array([fields[key] for fields in per_class.values()], dtype=np.float64)
        known = ~np.isnan(values)
        if key in NUSC_SUMMED:
            out[key] = _number(key, values[known].sum())
        else:  # np.nanmean: the sum of the known values over their count
            out[key] = float(values[known].sum() / known.sum()) if known.any() else math.nan
    return out


def evaluate_nuscenes(tracks: dict[str, TrackTable], labels: dict[str, TrackTable],
                      seqmap: list[SeqMapEntry], params: NuscParams | None = None) -> dict:
    """The nuScenes tracking metrics of a run: ``{"classes": {class: fields}, "mean": fields,
    "settings": ...}`` (fractions; AMOTP, MOTP in metres; TID, LGD in ``sample_period``
    seconds per frame; FAF per 100 frames; integer counts).

    ``tracks``, ``labels``: ``{sequence name: table}`` for every sequence of ``seqmap``.
    """
    params = NuscParams() if params is None else params
    classes = prepare_classes(tracks, labels, seqmap, params)
    per_class = {name: evaluate_class(b, params) for name, b in classes.items()}
    return {
        "classes": per_class,
        "mean": mean_over_classes(per_class),
        "settings": {
            "dist_threshold": params.dist_threshold, "min_recall": params.min_recall,
            "num_thresholds": params.num_thresholds, "sample_period": params.sample_period,
            "class_range": None if params.class_range is None else dict(params.class_range),
        },
    }
