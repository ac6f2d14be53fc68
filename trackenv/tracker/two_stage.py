"""Two-stage association (ByteTrack, SimpleTrack): high-score detections first, low ones after.

Per CAV (and per age of its detections), the tracker runs these stages in order on the bank
as it stands:

1. the detections with score ``>= two_stage_score`` against every live track (association
   threshold ``threshold``); matched tracks are updated;
2. the detections below it against the live tracks that stage 1 left unmatched (threshold
   ``two_stage_threshold``, by default the first stage's); matched tracks are updated;
3. births from stage 1's unmatched detections only: a low-score detection extends an existing
   track or is dropped, it never starts one (ByteTrack: ``Zhang et al., ECCV 2022``, sec. 3;
   SimpleTrack: ``Pang et al., 2021``, "two-stage association").

Without ``two_stage_score`` there is one stage, all detections against all tracks: the
published tracker, operation for operation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from trackenv import association

__all__ = ["Stage", "stages", "unmatched_tracks", "check_options"]


class Stage(NamedTuple):
    """One association stage."""

    mask: np.ndarray
    """``(B, D)`` its detections"""
    threshold: float
    """its association threshold"""
    births: bool
    """whether its unmatched detections may start tracks"""


def stages(score_c: np.ndarray, mask_c: np.ndarray, split: float | None, threshold: float,
           second_threshold: float | None) -> list[Stage]:
    """The stages of one CAV's detections ``mask_c (B, D)`` with scores ``score_c (B, D)``:
    one stage of all of them when ``split`` is None, else the high (``score >= split``) and
    the low ones (their threshold ``second_threshold``, None: ``threshold``)."""
    if split is None:
        return [Stage(mask_c, threshold, True)]
    high = mask_c & (score_c >= split)
    low = mask_c & ~high
    return [Stage(high, threshold, True),
            Stage(low, threshold if second_threshold is None else second_threshold, False)]


def unmatched_tracks(tracks: np.ndarray, trk_to_det: np.ndarray) -> np.ndarray:
    """``(B, K)``: the tracks of ``tracks (B, K)`` that a stage's matching ``trk_to_det (B, K)``
    (-1: unmatched) left free for the next stage."""
    return tracks & (trk_to_det < 0)


def check_options(split, second_threshold, metric: str) -> None:
    """ValueError naming ``TrackerConfig.two_stage_score`` / ``two_stage_threshold`` and the bad
    value (the second threshold obeys the first one's rule for ``metric``)."""
    for name, value in (("two_stage_score", split), ("two_stage_threshold", second_threshold)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)
                                  or not math.isfinite(value)):
            raise ValueError(f"TrackerConfig.{name} must be a finite number or None ({value!r})")
    if second_threshold is None:
        return
    if metric in association.DISTANCE_METRICS and second_threshold <= 0:
        raise ValueError(f"TrackerConfig.two_stage_threshold is a distance for metric {metric!r}"
                         f" and must be > 0 ({second_threshold})")
    if metric in association.OVERLAP_METRICS and not -1.0 <= second_threshold <= 1.0:
        raise ValueError(f"TrackerConfig.two_stage_threshold of overlap metric {metric!r} must"
                         f" lie in [-1, 1] ({second_threshold})")
