"""What an evaluation result says about its own trustworthiness: the fields :data:`CHECK_KEYS`
and the one-line ``warnings`` that every consumer of a result carries (``trackenv eval`` and its
JSON, ``trackenv track``'s table, the learners' held-out logs, ``sweep``'s ``summary.json``).

The arithmetic stays the reference's; these fields only say where it misleads:

- ``tied_score_levels``: recall levels of the sweep that share their score threshold with the
  level before (a group of tied track scores spans more than one recall step: AMOTA, AMOTP and
  sAMOTA then depend on how the ties are broken and overstate the tracker);
- ``other_class_boxes``: result lines of another class than the evaluated one (not evaluated);
- ``sequences_without_output``: sequences with ground truth of the class but no output box of
  it (their ground truth is all missed);
- ``height_ignored_boxes``: output boxes of the final call that the reference's 2D-height rule
  ignored (never matched, 2D height at most 25 px; they cost no false positive, so a duplicate
  with a new id costs nothing; 0 under ``strict``). V2V4Real's files have no 2D boxes, so every
  such box is ignored there. Not a warning (it is the published protocol): its line is
  :func:`height_rule_note`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, TrackTable
from trackenv.metrics.clear import CATEGORIES, DONTCARE, kept_types, lower_types

__all__ = ["CHECK_KEYS", "FEW_OF_CLASS", "output_census", "tied_score_levels",
           "score_ranking_problem", "result_warnings", "height_rule_note", "check_finite_table"]

CHECK_KEYS = ("tied_score_levels", "other_class_boxes", "sequences_without_output",
              "height_ignored_boxes", "warnings")
FEW_OF_CLASS = 0.1  # warn when fewer than this share of the output boxes have the class


def tied_score_levels(per_threshold) -> tuple[int, float | None]:
    """``(n, score)``: how many recall levels share their threshold with the level before, and
    the first such threshold (None without)."""
    thresholds = [row["threshold"] for row in per_threshold]
    tied = [b for a, b in zip(thresholds[:-1], thresholds[1:], strict=True) if a == b]
    return len(tied), (tied[0] if tied else None)


def output_census(tracks: Mapping[str, TrackTable], labels: Mapping[str, TrackTable],
                  seqmap: list[SeqMapEntry], category: str) -> dict:
    """``other_class_boxes``, ``sequences_without_output`` (module docstring) and, for the
    warnings, ``output_boxes`` (all result lines), ``class_boxes`` (those of the class) and
    ``other_types`` (a Counter of the other classes' type names)."""
    rule = CATEGORIES[category]
    total = kept = empty = n_other = 0
    others: Counter = Counter()
    for entry in seqmap:
        trk, gt = tracks[entry.name], labels[entry.name]
        lower = lower_types(trk.type)
        keep = kept_types(lower, rule)
        mine = keep & (lower != DONTCARE)
        total, kept = total + len(trk), kept + int(mine.sum())
        other = np.asarray(trk.type, dtype=str)[~keep]
        others.update(other.tolist())
        n_other += other.size
        gt_lower = lower_types(gt.type)
        has_gt = bool((kept_types(gt_lower, rule) & (gt_lower != DONTCARE)).any())
        empty += int(has_gt and not mine.any())
    return {"other_class_boxes": n_other, "sequences_without_output": empty,
            "output_boxes": total, "class_boxes": kept, "other_types": others,
            "sequences": len(seqmap)}


def score_ranking_problem(tracks: Mapping[str, TrackTable], where="the results") -> str | None:
    """A one-line warning when the track scores of ``tracks`` rank nothing (no score column, or
    every score equal): AMOTA's recall sweep then keeps all boxes at every threshold, which
    inflates it. None without."""
    scores = np.concatenate([t.score for t in tracks.values()] or [np.zeros(0)])
    if scores.size == 0:
        return None
    if (scores == -1.0).all():
        why = "the result files have no score column (17 fields)"
    elif (scores == scores[0]).all():
        why = f"every track score is {scores[0]:g}"
    else:
        return None
    return (f"AMOTA needs a ranking of track scores: {why} in {where}; AMOTA, AMOTP and sAMOTA"
            " are computed as the reference does but overstate the tracker")


def result_warnings(result: Mapping, census: Mapping, ranking: str | None, category: str,
                    where: str = "the results") -> list[str]:
    """The one-line warnings of an evaluation ``result`` (its :data:`CHECK_KEYS` counts), its
    :func:`output_census` and the :func:`score_ranking_problem` line ``ranking``."""
    out = [ranking] if ranking is not None else []
    n_tied, tied_at = tied_score_levels(result["per_threshold"])
    if n_tied and ranking is None:
        out.append(f"{n_tied} of the {len(result['per_threshold'])} recall levels share their"
                   f" score threshold with the level before (tied scores, e.g. {tied_at:g}) in"
                   f" {where}: AMOTA, AMOTP and sAMOTA depend on how the ties are broken and"
                   " overstate the tracker")
    total, mine = census["output_boxes"], census["class_boxes"]
    if total and mine < FEW_OF_CLASS * total:
        found = ", ".join(f"{t} {n}" for t, n in census["other_types"].most_common(3))
        out.append(f"only {mine} of the {total} output boxes in {where} are {category}"
                   f" (others: {found}): the metrics of {category} say little about these"
                   " results; evaluate their class (--category) or check the result files")
    empty, n_seq = census["sequences_without_output"], census["sequences"]
    if 2 * empty > n_seq:
        out.append(f"{empty} of the {n_seq} sequences have {category} ground truth but no"
                   f" {category} output box in {where}: all of their ground truth counts as"
                   " missed; check that the result files are complete")
    return out


def height_rule_note(result: Mapping) -> str | None:
    """The line saying how many output boxes the reference's 2D-height rule ignored (None when
    none were, or for a result without the KITTI set): not a warning (it is the published
    protocol), but a duplicate box with a new id costs nothing under it."""
    ignored = result.get("height_ignored_boxes")
    if not ignored:
        return None
    return (f"{result['protocol']}: {ignored} of the {result['TR']} output boxes at the best"
            " threshold ignored by the 2D-height rule (never matched, 2D height <= 25 px: no"
            " false positive; strict counts them)")


def check_finite_table(name: str, table: TrackTable) -> None:
    """Refuse to write a result table with a non-finite number (``trackenv eval`` would refuse
    the file): a one-line ``ValueError`` naming the sequence, frame, track and field."""
    if len(table) == 0:  # a class with no tracks in this sequence: nothing to check
        return
    for field_name in ("score", "box3d", "alpha", "box2d"):
        values = np.asarray(getattr(table, field_name), dtype=np.float64)
        bad = ~np.isfinite(values.reshape(len(table), -1)).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"sequence {name}, frame {int(table.frame[i])}, track"
                             f" {int(table.track_id[i])}: the tracker gave a non-finite"
                             f" {field_name} ({values[i]}); no result file written (the policy"
                             " or the configuration drove it out of float range)")
