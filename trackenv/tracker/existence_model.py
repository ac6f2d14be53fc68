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

import numba
import numpy as np

from trackenv.tracker.motion_models import ground_speed

__all__ = [
    "EXISTENCE_FEATURES", "existence_features", "existence_rows", "existence_probability",
    "existence_param_count",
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
    (:func:`trackenv.tracker.motion_models.ground_speed`). :func:`existence_rows` gives the
    same values for chosen slots only."""
    b, k = np.indices(alive.shape).reshape(2, -1)
    phi = existence_rows(bank, alive, (b, k), score_map, motion_model)
    return phi.reshape(*alive.shape, len(EXISTENCE_FEATURES))


def existence_rows(bank: Mapping, alive: np.ndarray, rows, score_map=None,
                   motion_model: str = "cv") -> np.ndarray:
    """The :func:`existence_features` ``(n, F)`` of the slots ``rows = (env (n,), slot (n,))``
    only, bit for bit the same values (every feature is elementwise but ``near_older``, which
    looks at the live slots of the row's own environment)."""
    env, slot = rows
    x = bank["x"][env, slot]  # (n, 10)
    hits, age, cavs = bank["hits"][env, slot], bank["age"][env, slot], bank["cavs"][env, slot]
    score = bank["score"][env, slot]
    xz = x[:, [0, 2]].astype(np.float64)
    phi = np.empty((len(env), len(EXISTENCE_FEATURES)))  # each column cast to float64
    for column, value in enumerate((
        score if score_map is None else score_map(score),
        np.log1p(hits), np.log1p(age), hits / (age + 1.0),
        bank["since_update"][env, slot] > 0, seen_by_two_cavs(cavs), (cavs & 1) != 0,
        np.hypot(xz[:, 0], xz[:, 1]) / _RANGE_SCALE,
        _near_older(bank, alive, env, bank["order"][env, slot], xz),
        x[:, 1], x[:, 4], x[:, 5], x[:, 6], ground_speed(x, motion_model),
    )):
        phi[:, column] = value
    return phi


def _near_older(bank: Mapping, alive: np.ndarray, env: np.ndarray, order: np.ndarray,
                xz: np.ndarray) -> np.ndarray:
    """``near_older (n,)`` of rows in environments ``env (n,)`` with creation indices ``order
    (n,)`` and centres ``xz (n, 2)``: ``max exp(-d^2 / (2 s^2))`` over the live tracks of the
    same environment created before it (0 if none), over the pairs (row, live slot) only."""
    live = np.nonzero(alive)  # sorted by environment
    live_xz = bank["x"][live][:, [0, 2]].astype(np.float64)
    u, row = _older_pairs(xz, env, order, live_xz, live[0], bank["order"][live], len(alive),
                          2.0 * _NEAR_SCALE ** 2)
    return _row_max(np.exp(u), row, len(env))  # exp(-d^2 / (2 s^2)) in numpy: its bits


@numba.njit(cache=True, nogil=True)
def _older_pairs(xz, env, order, live_xz, live_env, live_order, batch, two_s2):
    """``(u (P,), row (P,))`` over the pairs of a row and an older live slot of its environment
    (``live_env`` sorted), in row order: ``u = -d^2 / (2 s^2)`` (``two_s2 = 2 s^2``)."""
    start, stop = np.zeros(batch, np.int64), np.zeros(batch, np.int64)
    for j in range(len(live_env) - 1, -1, -1):
        start[live_env[j]] = j
    for j in range(len(live_env)):
        stop[live_env[j]] = j + 1
    total = 0
    for i in range(len(env)):
        total += stop[env[i]] - start[env[i]]
    u, row, p = np.empty(total), np.empty(total, np.int64), 0
    for i in range(len(env)):
        for j in range(start[env[i]], stop[env[i]]):
            if live_order[j] < order[i]:
                dx, dz = xz[i, 0] - live_xz[j, 0], xz[i, 1] - live_xz[j, 1]
                u[p] = -(dx * dx + dz * dz) / two_s2  # -d^2 / (2 s^2)
                row[p] = i
                p += 1
    return u[:p], row[:p]


@numba.njit(cache=True, nogil=True)
def _row_max(value, row, n):
    """``(n,)`` the largest ``value`` of each row (0 for a row without one; values >= 0)."""
    out = np.zeros(n)
    for p in range(len(value)):
        if value[p] > out[row[p]]:
            out[row[p]] = value[p]
    return out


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
