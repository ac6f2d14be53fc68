"""The recall sweep (AMOTA, AMOTP, sAMOTA) and the public entry points ``evaluate``,
``evaluate_folders``.

Beside the published fields, the identity (IDF1, IDP, IDR) and HOTA (HOTA, DetA, AssA, LocA)
metrics are computed at the best single threshold on the boxes that its CLEAR counts count.

The calls run in the reference's order, the sticky ``valid`` flags carried from one to the next:
call 0 without score filter, one call per recorded recall level, then the final call at the best
single threshold. Matches depend only on the threshold, so they are computed once per threshold.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import (
    DataFormatError,
    SeqMapEntry,
    TrackTable,
    check_frames_in_range,
    load_label_folder,
    read_seqmap,
    read_tracking,
)
from trackenv.metrics.clear import (
    CATEGORIES,
    NO_THRESHOLD,
    PROTOCOLS,
    EvalParams,
    Protocol,
    clear_metrics,
    evaluate_call,
    kept_types,
    lower_types,
    match_run,
    prepare_run,
)
from trackenv.metrics.hota import HOTA_KEYS, hota_counts, hota_fields
from trackenv.metrics.identity import (
    IDENTITY_KEYS,
    counted_boxes,
    id_data,
    identity_counts,
    identity_fields,
)
from trackenv.metrics.nuscenes import evaluate_nuscenes
from trackenv.metrics.nuscenes_boxes import NuscParams
from trackenv.metrics.prepared_run import PreparedRun
from trackenv.metrics.result_checks import (
    CHECK_KEYS,
    output_census,
    result_warnings,
    score_ranking_problem,
    tied_score_levels,
)

__all__ = [
    "PUBLISHED_KEYS",
    "EXTRA_KEYS",
    "METRIC_KEYS",
    "METRIC_SETS",
    "metric_sets",
    "recall_thresholds",
    "sweep",
    "evaluate",
    "evaluate_folders",
    "load_track_folder",
]

FRACTION_KEYS = (
    "sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "MOTAL", "MODA", "MODP", "Recall", "Precision",
    "F1", "FAR", "MT", "PT", "ML",
)
COUNT_KEYS = (
    "TP", "iTP", "FP", "FN", "iFN", "IDS", "FRAG", "GT", "iGT", "GT_trajectories", "TR", "iTR",
    "TR_trajectories",
)
# the fields of the published script's output (reference/metrics.json)
PUBLISHED_KEYS = FRACTION_KEYS + COUNT_KEYS + (
    "best_threshold", "best_recall_level", "num_recall_points", "per_threshold",
)
# the fields the field also reports, and what the result says about its own trustworthiness
EXTRA_KEYS = IDENTITY_KEYS + HOTA_KEYS + CHECK_KEYS
METRIC_KEYS = PUBLISHED_KEYS + EXTRA_KEYS
# kitti: the fields above; nuscenes: nuscenes-devkit's tracking metrics, under "nuscenes"
METRIC_SETS = ("kitti", "nuscenes")


def metric_sets(metrics: str | Sequence[str]) -> tuple[str, ...]:
    """The metric sets asked for (a sequence or a comma-separated string), checked."""
    names = metrics.split(",") if isinstance(metrics, str) else list(metrics)
    names = [str(n).strip().lower() for n in names]
    bad = [n for n in names if n not in METRIC_SETS]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f"metrics must be distinct names of {list(METRIC_SETS)}"
                         f" ({metrics!r})")
    return tuple(names)


def recall_thresholds(
    scores: np.ndarray, num_gt: int, *, num_sample_points: int = 41
) -> tuple[list[float], list[float]]:
    """Score thresholds and their recall levels, the reference's ``getThresholds``.

    Scores sorted descending; for ``i``: ``l = (i + 1) / num_gt``, ``r = (i + 2) / num_gt``
    (``r = l`` for the last); skip ``i`` when ``(r - cur) < (cur - l)`` and ``i`` is not the last,
    else record ``(score_i, cur)`` and ``cur += 1 / (num_sample_points - 1)``. The first record
    (recall 0) is dropped.
    """
    ordered = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    step = 1 / (num_sample_points - 1.0)
    last = ordered.size - 1
    current = 0.0
    thresholds, recalls = [], []
    for i, score in enumerate(ordered.tolist()):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < last else l_recall
        if (r_recall - current) < (current - l_recall) and i < last:
            continue
        thresholds.append(score)
        recalls.append(current)
        current += step
    return thresholds[1:], recalls[1:]


def _protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)} ({name!r})")
    return PROTOCOLS[name]


def sweep(
    run: PreparedRun,
    protocol: Protocol,
    params: EvalParams,
    *,
    match_cache: dict[float, np.ndarray] | None = None,
) -> dict:
    """All calls of one evaluation of ``run``; the result dict of :func:`evaluate`.

    ``match_cache`` (threshold -> ``match_run`` result) may be shared between protocols of the
    same run: the matching does not depend on the protocol.
    """
    cache = {} if match_cache is None else match_cache
    solved: dict[bytes, tuple] = {}

    def call(threshold, valid):
        if threshold not in cache:
            cache[threshold] = match_run(run, ~(run.trk_score < threshold), solved=solved)
        return evaluate_call(run, threshold, valid, protocol, match=cache[threshold])

    valid = np.zeros(run.trk_frame.size, dtype=bool)
    first, valid = call(NO_THRESHOLD, valid)
    thresholds, recalls = recall_thresholds(
        first.tp_scores, first.tp + first.fn, num_sample_points=params.num_sample_points
    )
    divisor = params.num_sample_points - 1  # the same whatever the number of recorded points
    sum_smota = sum_mota = sum_motp = 0.0
    best_mota, best_threshold, best_recall = 0.0, NO_THRESHOLD, 0.0
    per_threshold = []
    for threshold, recall_level in zip(thresholds, recalls, strict=True):
        counts, valid = call(threshold, valid)
        m = clear_metrics(counts, run.n_frames, recall_level)
        sum_smota += m["sMOTA"]
        sum_mota += m["MOTA"]
        sum_motp += m["MOTP"]
        per_threshold.append({
            "threshold": threshold, "recall_level": recall_level, "sMOTA": m["sMOTA"],
            "MOTA": m["MOTA"], "MOTP": m["MOTP"], "MT": m["MT"], "ML": m["ML"],
            "IDS": counts.ids, "FRAG": counts.frag, "F1": m["F1"], "Prec": m["Precision"],
            "Recall": m["Recall"], "FAR": m["FAR"], "TP": counts.tp, "FP": counts.fp,
            "FN": counts.fn,
        })
        if m["MOTA"] > best_mota:  # the first threshold that beats the best so far
            best_mota, best_threshold, best_recall = m["MOTA"], threshold, recall_level
    final, valid = call(best_threshold, valid)
    m = clear_metrics(final, run.n_frames)
    result = {
        "sAMOTA": sum_smota / divisor,
        "AMOTA": sum_mota / divisor,
        "AMOTP": sum_motp / divisor,
    }
    result.update({k: m[k] for k in FRACTION_KEYS[3:]})
    result.update({
        "TP": final.tp, "iTP": final.itp, "FP": final.fp, "FN": final.fn, "iFN": final.ifn,
        "IDS": final.ids, "FRAG": final.frag, "GT": final.n_gt + final.n_igt, "iGT": final.n_igt,
        "GT_trajectories": final.n_gt_traj, "TR": final.n_tr, "iTR": final.n_itr,
        "TR_trajectories": final.n_trk_traj,
        "best_threshold": best_threshold, "best_recall_level": best_recall,
        "num_recall_points": len(thresholds), "per_threshold": per_threshold,
        "protocol": protocol.name,
    })
    n_tied, _ = tied_score_levels(per_threshold)
    kept = ~(run.trk_score < best_threshold)
    height = kept & ~valid & run.trk_small & ~run.trk_exempt  # the 2D-height rule's ignored
    result.update(tied_score_levels=n_tied,
                  height_ignored_boxes=int(height.sum()) if protocol.height_rule else 0)
    counted = counted_boxes(run, best_threshold, valid, protocol, cache[best_threshold])
    data = id_data(run, *counted)
    result.update(identity_fields(identity_counts(data, params.iou_threshold)))
    result.update(hota_fields(hota_counts(data)))
    return result


def evaluate(
    tracks: dict[str, TrackTable],
    labels: dict[str, TrackTable],
    seqmap: list[SeqMapEntry],
    *,
    protocol: str = "reference",
    iou_threshold: float = 0.25,
    category: str = "car",
    metrics: str | Sequence[str] = ("kitti",),
    nuscenes: NuscParams | None = None,
    where: str = "the results",
) -> dict:
    """Evaluate tracking results against ground truth (``docs/evaluation-spec.md``).

    ``tracks``, ``labels``: ``{sequence name: table}`` for every sequence of ``seqmap``.
    With ``"kitti"`` in ``metrics`` (the default): fractions (not percentages) and integer
    counts under the keys of ``reference/metrics.json`` (:data:`METRIC_KEYS`), plus
    ``"protocol"``, the checks of :mod:`trackenv.metrics.result_checks` and their one-line
    ``warnings`` (``where`` names the results in them). With ``"nuscenes"``: the nuScenes
    tracking metrics under ``"nuscenes"`` (:func:`~trackenv.metrics.nuscenes.evaluate_nuscenes`,
    settings ``nuscenes``; every class of the files, whatever ``category``, ``protocol`` and
    ``iou_threshold``).
    """
    sets = metric_sets(metrics)
    proto = _protocol(protocol)
    params = EvalParams(iou_threshold=iou_threshold, category=category)
    if not seqmap:
        raise ValueError("the sequence map is empty")
    result = {}
    if "kitti" in sets:
        result = sweep(prepare_run(tracks, labels, seqmap, params), proto, params)
        census = output_census(tracks, labels, seqmap, category)
        result.update({k: census[k] for k in ("other_class_boxes", "sequences_without_output")})
        result["warnings"] = result_warnings(result, census,
                                             score_ranking_problem(tracks, where), category,
                                             where)
    if "nuscenes" in sets:
        result["nuscenes"] = evaluate_nuscenes(tracks, labels, seqmap, nuscenes)
    return result


def _line_of_row(path: Path, row: int) -> int:
    """1-based line number of table row ``row`` (the readers skip blank lines)."""
    with open(path, encoding="utf-8") as fh:
        nonblank = (n for n, line in enumerate(fh, start=1) if line.strip())
        for i, lineno in enumerate(nonblank):
            if i == row:
                return lineno
    raise ValueError(f"{path}: row {row} not found")


def load_track_folder(
    folder: str | os.PathLike, seqmap: list[SeqMapEntry], *, category: str = "car",
    every_class: bool = False,
) -> dict[str, TrackTable]:
    """Tracking results of every sequence of ``seqmap``; a missing file, a frame outside the map
    or a ``category`` box (with ``every_class``: any box but DontCare) without a track id (-1)
    is a :class:`DataFormatError`."""
    if category not in CATEGORIES:
        raise ValueError(f"category must be one of {sorted(CATEGORIES)} ({category!r})")
    out: dict[str, TrackTable] = {}
    for entry in seqmap:
        path = Path(folder) / f"{entry.name}.txt"
        if not path.is_file():
            raise DataFormatError(
                path, None, f"sequence {entry.name} of the sequence map has no file"
            )
        table = read_tracking(path)
        check_frames_in_range(path, table.frame, entry)
        lower = lower_types(table.type)
        tracked = (lower != "dontcare") if every_class else kept_types(lower,
                                                                        CATEGORIES[category])
        bad = np.flatnonzero(tracked & (table.track_id < 0))
        if bad.size:
            raise DataFormatError(path, _line_of_row(path, int(bad[0])),
                                  f"field 2: a tracked box needs a track id >= 0"
                                  f" ({int(table.track_id[bad[0]])})")
        out[entry.name] = table
    return out


def evaluate_folders(
    tracks_dir: str | os.PathLike,
    labels_dir: str | os.PathLike,
    *,
    seqmap: str | os.PathLike | list[SeqMapEntry] | None = None,
    protocol: str = "reference",
    iou_threshold: float = 0.25,
    category: str = "car",
    warn: Callable[[str], None] | None = None,
    metrics: str | Sequence[str] = ("kitti",),
    nuscenes: NuscParams | None = None,
) -> dict:
    """:func:`evaluate` on a folder of result files and a folder of label files.

    ``seqmap``: a sequence-map file or its entries; by default ``seqmap.txt`` in ``labels_dir``.
    ``warn``: called with each line of the result's ``warnings`` (the KITTI set's checks).
    """
    _protocol(protocol)
    sets = metric_sets(metrics)
    if seqmap is None:
        seqmap = Path(labels_dir) / "seqmap.txt"
    entries = seqmap if isinstance(seqmap, list) else read_seqmap(seqmap)
    labels = load_label_folder(labels_dir, entries)
    tracks = load_track_folder(tracks_dir, entries, category=category,
                               every_class="nuscenes" in sets)
    result = evaluate(tracks, labels, entries, protocol=protocol, iou_threshold=iou_threshold,
                      category=category, metrics=sets, nuscenes=nuscenes, where=str(tracks_dir))
    for line in result.get("warnings", ()) if warn is not None else ():
        warn(line)
    return result
