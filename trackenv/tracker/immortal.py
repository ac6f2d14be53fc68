"""Life cycle by confidence: a gate on the coasting tracks' output, deaths by confidence, and
the immortal life cycle (ImmortalTracker: tracks never die).

``since`` is each slot's frames since its last update (0: updated this frame, so not
coasting), ``c`` its confidence (:mod:`trackenv.tracker.confidence`; the detector's units).

| option | output (``recent``) | survives the frame |
|---|---|---|
| defaults (AB3DMOT) | ``since < max_age`` | ``since < max_age`` |
| ``coast_min_score`` ``g`` | and ``since == 0 or c >= g`` | (unchanged) |
| ``death_score`` ``e`` | (unchanged) | and ``c >= e`` |
| ``immortal`` | ``since == 0 or c >= g`` (no ``g``: ``since == 0``) | ``c >= e`` (no ``e``: all) |

``immortal`` (Wang et al., "Immortal Tracker: Tracklet never dies", 2021): a track is kept by
prediction however long it coasts, so a detection of its object that comes back continues it
instead of starting a new id; ``max_age`` no longer applies. ImmortalTracker outputs only the
tracks matched in the frame (no ``coast_min_score``); with ``coast_min_score`` the coasting
ones are output while their (decaying) confidence stays above the gate. Without a
``death_score`` the bank grows with every track ever born (the association's cost with it).

The rest of the output rule (``min_hits``, ``emit_coasting``) applies unchanged. Comparisons
only: numpy arrays or torch tensors alike.
"""

from __future__ import annotations

import math

__all__ = ["recent", "survives", "check_options"]


def recent(since, c, *, max_age: int, immortal: bool, coast_min_score: float | None):
    """``(B, K)`` bool: the slots whose age since the update (``since (B, K)``) and confidence
    ``c (B, K)`` let them be output this frame (the table above)."""
    fresh = since == 0
    gated = fresh if coast_min_score is None else fresh | (c >= coast_min_score)
    if immortal:
        return gated
    young = since < max_age
    return young if coast_min_score is None else young & gated


def survives(since, c, *, max_age: int, immortal: bool, death_score: float | None):
    """``(B, K)`` bool: the slots that are not ended by this frame's deaths (the table above;
    ``&`` with ``alive``)."""
    confident = None if death_score is None else c >= death_score
    if immortal:
        return since >= 0 if confident is None else confident  # since >= 0: every slot
    young = since < max_age
    return young if confident is None else young & confident


def check_options(immortal, coast_min_score, death_score) -> None:
    """ValueError naming ``TrackerConfig.immortal`` / ``coast_min_score`` / ``death_score``."""
    if not isinstance(immortal, bool):
        raise ValueError(f"TrackerConfig.immortal must be a bool ({immortal!r})")
    for name, value in (("coast_min_score", coast_min_score), ("death_score", death_score)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)
                                  or not math.isfinite(value)):
            raise ValueError(f"TrackerConfig.{name} must be a finite number or None ({value!r})")
