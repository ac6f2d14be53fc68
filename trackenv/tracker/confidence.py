"""Track confidence as a state: refined by each matched detection, decayed at each prediction.

The bank's ``score`` is the track's confidence ``c`` (the output score without an existence
model, the existence model's ``confidence`` feature with one). Two options beside
``score_mode`` ``last`` / ``mean`` / ``max``:

- refinement, ``score_mode = "refine"``: a matched detection of score ``s`` gives
  ``c <- 1 - (1 - c)(1 - s)`` (the probability that at least one of two independent
  detections is right: CBMOT's ``multiplication`` update, Benbarka, Schroeder and Zell,
  "Score refinement for confidence-based 3D multi-object tracking", IROS 2021); a new track
  starts at ``c = s``;
- decay, ``score_decay`` ``f`` and ``score_decay_step`` ``d``: at every prediction,
  ``c <- f c - d`` (clipped at 0 when ``d > 0``), before the frame's association: with
  ``score_mode = "last"`` a matched track then takes its detection's score, so only coasting
  tracks keep the decay (Poly-MOT, Li et al., IROS 2023: ``score <- score * decay_rate`` in
  its prediction, the detection's score on an update); with ``refine`` the decayed confidence
  is the one refined (CBMOT: ``c - noise`` every frame, then the update). Decay assumes
  non-negative scores (probabilities).

:func:`refine` and :func:`decay` are array formulas for numpy arrays and torch tensors alike;
:func:`refine_scalar` is the compiled copy the update loop calls (tested bitwise).
"""

from __future__ import annotations

import math

import numba

from trackenv.backend import backend_for

__all__ = ["refine", "refine_scalar", "decay", "decays", "check_options"]


def refine(c, s):
    """``(...)`` refined confidence: ``1 - (1 - c)(1 - s)`` (numpy or torch, elementwise)."""
    return 1 - (1 - c) * (1 - s)  # c <- 1 - (1 - c)(1 - s)


@numba.njit(cache=True, nogil=True)
def refine_scalar(c, s, one):
    """:func:`refine` of one pair (``one``: 1 in the filter's dtype, so float32 stays float32)."""
    return one - (one - c) * (one - s)


def decays(factor: float, step: float) -> bool:
    """Whether ``c <- factor c - step`` changes anything (``factor != 1`` or ``step != 0``)."""
    return factor != 1.0 or step != 0.0


def decay(c, factor: float, step: float):
    """``(...)`` decayed confidence ``factor c - step``, clipped at 0 when ``step > 0`` (numpy or
    torch, through :func:`trackenv.backend.backend_for`; the Python floats take the array's
    dtype)."""
    if not step:
        return c * factor  # c <- f c
    return backend_for(c).clamp_min(c * factor - step, 0.0)  # c <- max(f c - d, 0)


def check_options(factor: float, step: float) -> None:
    """ValueError naming ``TrackerConfig.score_decay`` / ``score_decay_step`` and the value."""
    if not (math.isfinite(factor) and 0.0 <= factor <= 1.0):
        raise ValueError(f"TrackerConfig.score_decay must lie in [0, 1] (1: none) ({factor})")
    if not (math.isfinite(step) and step >= 0.0):
        raise ValueError(f"TrackerConfig.score_decay_step must be finite and >= 0 ({step})")
