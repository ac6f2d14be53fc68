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
(_CONF, _LOG_HITS, _LOG_AGE, _MATCH_RATE, _COASTING, _MULTI_CAV, _RECEIVER, _RANGE, _NEAR,
 _BOTTOM_Y, _LENGTH, _WIDTH, _HEIGHT, _SPEED) = range(len(EXISTENCE_FEATURES))  # the columns


def seen_by_two_cavs(cavs):
    """``cavs (B, K)`` CAV bit sets -> whether at least two bits are set (two CAVs matched)."""
    return (cavs & (cavs - 1)) != 0


_seen_by_two_cavs_scalar = numba.njit(cache=True, nogil=True, inline="always")(seen_by_two_cavs)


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
    looks at the live slots of the row's own environment). The gathers, the arithmetic and the
    pairs in one compiled loop (:func:`_row_features`); ``log1p``, ``hypot``, ``exp`` and the
    score map in numpy (their bits are numpy's)."""
    env, slot = (np.asarray(r, dtype=np.int64) for r in rows)
    phi, u, pair_row = _row_features(
        bank["x"], bank["score"], bank["hits"], bank["age"], bank["since_update"], bank["cavs"],
        bank["order"], np.asarray(alive, dtype=np.bool_), env, slot, 2.0 * _NEAR_SCALE ** 2)
    x = bank["x"][env, slot]  # (n, 10)
    if score_map is not None:
        phi[:, _CONF] = score_map(phi[:, _CONF])
    phi[:, _LOG_HITS] = np.log1p(phi[:, _LOG_HITS])  # the kernel wrote hits
    phi[:, _LOG_AGE] = np.log1p(phi[:, _LOG_AGE])  # and age
    phi[:, _RANGE] = np.hypot(x[:, 0].astype(np.float64),
                              x[:, 2].astype(np.float64)) / _RANGE_SCALE
    phi[:, _NEAR] = _row_max(np.exp(u), pair_row, len(env))  # max exp(-d^2 / (2 s^2))
    phi[:, _SPEED] = ground_speed(x, motion_model)
    return phi


@numba.njit(cache=True, nogil=True)
def _row_features(x, score, hits, age, since, cavs, order, alive, env, slot, two_s2):
    """``(phi (n, F), u (P,), row (P,))``: the features of the rows ``(env, slot)`` that need no
    transcendental function (confidence, hits and age still raw, ``hits / (age + 1)``, the
    flags, ``y l w h``; the other columns filled by :func:`existence_rows`), and over the pairs
    of a row and an older live slot of its environment ``u = -d^2 / (2 s^2)`` (``two_s2 = 2
    s^2``) with each pair's row, in row order."""
    n, batch = len(env), alive.shape[0]
    start, count = np.zeros(batch, np.int64), np.zeros(batch, np.int64)
    live = np.empty(alive.size, np.int64)  # the live slots, environment by environment
    total = 0
    for b in range(batch):
        start[b] = total
        for k in range(alive.shape[1]):
            if alive[b, k]:
                live[total] = k
                total += 1
        count[b] = total - start[b]
    phi = np.zeros((n, _SPEED + 1))
    pairs = 0
    for i in range(n):
        pairs += count[env[i]]
    u, row, p = np.empty(pairs), np.empty(pairs, np.int64), 0
    for i in range(n):
        b, k = env[i], slot[i]
        h, a, c = hits[b, k], age[b, k], cavs[b, k]
        phi[i, _CONF], phi[i, _LOG_HITS], phi[i, _LOG_AGE] = score[b, k], h, a
        phi[i, _MATCH_RATE] = h / (a + 1.0)  # hits / (age + 1)
        phi[i, _COASTING] = since[b, k] > 0
        phi[i, _MULTI_CAV] = _seen_by_two_cavs_scalar(c)
        phi[i, _RECEIVER] = (c & 1) != 0
        for column, state in ((_BOTTOM_Y, 1), (_LENGTH, 4), (_WIDTH, 5), (_HEIGHT, 6)):
            phi[i, column] = x[b, k, state]  # y, l, w, h
        xi, zi = np.float64(x[b, k, 0]), np.float64(x[b, k, 2])
        for j in live[start[b]:start[b] + count[b]]:
            if order[b, j] < order[b, k]:
                dx, dz = xi - np.float64(x[b, j, 0]), zi - np.float64(x[b, j, 2])
                u[p] = -(dx * dx + dz * dz) / two_s2  # -d^2 / (2 s^2)
                row[p] = i
                p += 1
    return phi, u[:p], row[:p]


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
