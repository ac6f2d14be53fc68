"""The track life cycle as actions: per-track decisions on one frame step of the bank.

``track_action`` of :func:`trackenv.tracker.step_frame` is a mapping over the bank's slots
``(B, K)`` (the bank as passed in) with any of

| key | dtype | meaning (0 / False: the rule) |
|---|---|---|
| ``score`` | float | residual ``r`` on the output score: with an existence model the track's
probability is ``sigmoid(logit + r)``, else its confidence ``+ r``; then ``single_cav_factor`` |
| ``terminate`` | bool | the track dies at the start of the frame, before association: never
associated, never output again |
| ``confirm`` | bool | a tentative track (``hits < min_hits``) is output this frame as if confirmed
(the rest of the output rule, ``max_age`` and ``emit_coasting``, still applies) |

Decisions apply to the tracks alive in the bank passed in (born in an earlier frame); slots
empty then, and so the tracks born in this frame, get the rule. All zero / False (or None)
gives the default tracker exactly.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from trackenv.backend import backend_for, to_numpy
from trackenv.tracker import existence_model as existence
from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["TRACK_ACTION_KEYS", "output_score"]

TRACK_ACTION_KEYS = ("score", "terminate", "confirm")


def bank_action(track_action: Mapping | None, alive: np.ndarray) -> dict | None:
    """The decisions as numpy ``(B, K)`` arrays (``score`` float64, ``terminate``, ``confirm``
    bool; missing keys: the rule), cleared where ``alive (B, K)`` is False; None stays None.
    Unknown keys, other shapes and non-finite scores are ValueErrors."""
    if track_action is None:
        return None
    unknown = sorted(set(track_action) - set(TRACK_ACTION_KEYS))
    if unknown:
        raise ValueError(f"track_action keys must be among {TRACK_ACTION_KEYS}, got {unknown}")
    out = {}
    for key in TRACK_ACTION_KEYS:
        dtype = np.float64 if key == "score" else bool
        value = track_action.get(key)
        value = np.zeros(alive.shape, dtype) if value is None else to_numpy(value).astype(dtype)
        if value.shape != alive.shape:
            raise ValueError(f"track_action[{key!r}] must have the bank's shape (B, K) = "
                             f"{alive.shape}, got {value.shape}")
        out[key] = np.where(alive, value, np.zeros((), dtype))
    bad = ~np.isfinite(out["score"])
    if bad.any():
        b, k = np.argwhere(bad)[0]
        raise ValueError(f"track_action['score'] must be finite: environment {b}, slot {k} is "
                         f"{out['score'][b, k]}")
    return out


def existence_score(slots: Mapping, config: TrackerConfig, residual=None, phi=None):
    """Existence probability ``(B, K)`` of the live tracks (``config.existence``; 0 elsewhere) of
    a bank's slot arrays ``slots`` (:meth:`trackenv.tracker.bank.TrackBank.slot_arrays`):
    ``p = sigmoid(logit + residual)`` (``residual (B, K)`` numpy or None: 0). ``phi (n, F)``:
    the :func:`trackenv.tracker.existence_model.existence_rows` of the live slots (in
    ``np.nonzero(alive)`` order) where the caller has them (None: computed here)."""
    xp = backend_for(slots["x"])
    alive = xp.numpy(slots["alive"])
    if phi is None:
        phi = existence.existence_rows({k: xp.numpy(v) for k, v in slots.items()
                                        if k != "extra"}, alive, np.nonzero(alive),
                                       config.existence_score_map(), config.motion_model)
    logit = np.zeros(alive.shape)
    logit[alive] = existence.existence_logit(phi, config.existence_params,
                                             config.existence_hidden)
    if residual is not None:
        logit = logit + residual  # logit + r
    p = np.where(alive, existence.sigmoid(logit), 0.0)
    return xp.asarray(p.astype(xp.numpy(slots["x"]).dtype))


def output_score(slots: Mapping, config: TrackerConfig, xp=None, residual=None, phi=None):
    """The output score ``(B, K)`` of every slot of a bank's slot arrays ``slots`` (a mapping:
    :meth:`~trackenv.tracker.bank.TrackBank.slot_arrays`, or the bank dict; ``xp``: their
    backend, None: found from them): the confidence, or the existence probability
    (``config.existence``; ``phi``: the live slots' existence features if already computed,
    as :func:`existence_score`), moved by the score residual ``residual (B, K)`` (numpy or None),
    times ``single_cav_factor`` for tracks matched by one CAV only."""
    xp = backend_for(slots["score"]) if xp is None else xp
    if config.existence:
        score = existence_score(slots, config, residual, phi)
    else:
        score = slots["score"]
        if residual is not None:
            score = score + xp.asarray(residual.astype(xp.numpy(score).dtype))  # confidence + r
    if config.single_cav_factor != 1.0:
        supported = existence.seen_by_two_cavs(slots["cavs"])
        score = xp.where(supported, score, score * config.single_cav_factor)
    return score
