"""The track existence model: per-track features, the model's probability, and its checkpoint.

A learned existence score (``TrackerConfig.existence``) replaces a track's output score by the
probability that its box is a true positive given :func:`existence_features` of the track bank;
``learners/existence.py`` fits it and writes the JSON checkpoint that ``trackenv track --config``
reads (the ``existence:`` key of a run config).

Checkpoint fields: ``format`` (:data:`FORMAT`), ``features`` (:data:`EXISTENCE_FEATURES` at
fitting time), ``hidden`` widths, ``params`` (the flat layout of :func:`existence_probability`),
``tracker`` (the preset and overrides it was fitted behind) and ``fit`` (what it was fitted on,
held-out scores).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from trackenv.tracker.motion_models import ground_speed

__all__ = [
    "EXISTENCE_FEATURES", "existence_features", "existence_probability", "existence_param_count",
    "FORMAT", "load_existence",
]

FORMAT = "trackenv-existence-1"
EXISTENCE_FEATURES = (
    "confidence", "log_hits", "log_age", "match_rate", "coasting", "multi_cav", "receiver",
    "range", "near_older", "bottom_y", "length", "width", "height", "speed",
)
_RANGE_SCALE = 100.0  # m: range feature in units of the labelled area's size
_NEAR_SCALE = 1.0  # m: near_older = max exp(-d^2 / (2 s^2)) over older live tracks
MAX_HIDDEN = 4096  # widest hidden layer a checkpoint may declare (the fitted ones: 32)


def seen_by_two_cavs(cavs):
    """``cavs (B, K)`` CAV bit sets -> whether at least two bits are set (two CAVs matched)."""
    return (cavs & (cavs - 1)) != 0


def existence_features(bank: Mapping, alive: np.ndarray, score_map=None,
                       motion_model: str = "cv") -> np.ndarray:
    """Per-slot features ``(B, K, F)`` of :data:`EXISTENCE_FEATURES` (numpy, no gradients) from
    a track bank's named arrays (``x (B, K, 10)``, ``score``, ``hits``, ``age``,
    ``since_update``, ``cavs``, ``order`` ``(B, K)``; :mod:`trackenv.tracker.bank`) and the
    live slots ``alive (B, K)``: confidence (a probability for a model fitted on probabilities:
    ``score_map(score)``, the config's
    :meth:`~trackenv.tracker.TrackerConfig.existence_score_map`; None: the score as it is),
    ``log(1 + hits)``, ``log(1 + age)``,
    ``hits / (age + 1)``, coasting (not updated this frame), matched by two CAVs, matched by the
    receiver, range / 100 m, closeness to an older live track ``max exp(-d^2 / 2)`` (``d`` the
    ground-plane centre distance in m: duplicates), the box's bottom ``y``, ``l``, ``w``, ``h``
    and the ground-plane speed (m per frame) of the states of ``motion_model``
    (:func:`trackenv.tracker.motion_models.ground_speed`)."""
    x, hits, age, cavs = bank["x"], bank["hits"], bank["age"], bank["cavs"]
    xz = x[..., [0, 2]].astype(np.float64)
    d2 = ((xz[:, :, None] - xz[:, None]) ** 2).sum(-1)  # (B, K, K)
    order = bank["order"]
    older = alive[:, None, :] & (order[:, None, :] < order[:, :, None])
    near = np.zeros(d2.shape)
    near[older] = np.exp(-d2[older] / (2.0 * _NEAR_SCALE ** 2))  # only pairs with a live track
    near = near.max(-1)
    phi = [
        bank["score"] if score_map is None else score_map(bank["score"]),
        np.log1p(hits), np.log1p(age), hits / (age + 1.0),
        bank["since_update"] > 0, seen_by_two_cavs(cavs), (cavs & 1) != 0,
        np.hypot(xz[..., 0], xz[..., 1]) / _RANGE_SCALE, near,
        x[..., 1], x[..., 4], x[..., 5], x[..., 6], ground_speed(x, motion_model),
    ]
    return np.stack([np.asarray(f, dtype=np.float64) for f in phi], -1)


def _layers(hidden: tuple[int, ...]) -> list[tuple[int, int]]:
    widths = (len(EXISTENCE_FEATURES), *hidden, 1)
    return list(zip(widths[:-1], widths[1:], strict=True))


def existence_param_count(hidden: tuple[int, ...] = ()) -> int:
    """Parameters of an existence model with hidden widths ``hidden``: the feature mean and
    standard deviation ``(F,)`` each, then per layer ``W (in, out)`` row-major and ``b (out,)``."""
    return 2 * len(EXISTENCE_FEATURES) + sum(i * o + o for i, o in _layers(hidden))


def existence_probability(phi: np.ndarray, params, hidden: tuple[int, ...] = ()) -> np.ndarray:
    """``(...)`` probabilities from features ``phi (..., F)``: ``sigmoid`` of
    :func:`existence_logit`."""
    return sigmoid(existence_logit(phi, params, hidden))


def sigmoid(u: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(-u))``: the existence model's output map."""
    return 1.0 / (1.0 + np.exp(-u))


def existence_logit(phi: np.ndarray, params, hidden: tuple[int, ...] = ()) -> np.ndarray:
    """``(...)`` logits from features ``phi (..., F)``: standardise ``u = (phi - mu) / sd``, then
    ``u <- tanh(u W + b)`` per hidden layer and ``u W + b`` at the end."""
    params = np.asarray(params, dtype=np.float64)
    n = len(EXISTENCE_FEATURES)
    u = (phi - params[:n]) / params[n:2 * n]
    at = 2 * n
    for k, (i, o) in enumerate(_layers(hidden)):
        w, b = params[at:at + i * o].reshape(i, o), params[at + i * o:at + i * o + o]
        at += i * o + o
        u = u @ w + b
        if k < len(hidden):
            u = np.tanh(u)
    return u[..., 0]


def load_existence(path) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """``(params, hidden)`` of an existence checkpoint; errors name the file and the field."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable existence checkpoint ({exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint (format"
                         f" {payload.get('format') if isinstance(payload, dict) else None!r})")
    features = payload.get("features")
    if not isinstance(features, list) or tuple(features) != EXISTENCE_FEATURES:
        raise ValueError(f"{path}: features {features!r} differ from this"
                         f" trackenv's {list(EXISTENCE_FEATURES)}")
    hidden = payload.get("hidden", [])
    if not isinstance(hidden, list) or not all(
            isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= MAX_HIDDEN
            for h in hidden):
        raise ValueError(f"{path}: hidden must be a list of widths, integers in [1, {MAX_HIDDEN}]"
                         f" ({hidden!r})"[:200])
    params = payload.get("params")
    if not isinstance(params, list):
        raise ValueError(f"{path}: params must be a list of numbers ({params!r})"[:200])
    bad = [i for i, v in enumerate(params) if isinstance(v, bool) or not isinstance(v, int | float)]
    if bad:
        raise ValueError(f"{path}: params[{bad[0]}] must be a number ({params[bad[0]]!r})"[:200])
    hidden, params = tuple(hidden), tuple(float(v) for v in params)
    if len(params) != existence_param_count(hidden):
        raise ValueError(f"{path}: params has {len(params)} values, hidden {list(hidden)} needs"
                         f" {existence_param_count(hidden)}")
    return params, hidden
