"""Compiled loops over the track slots: the inference path of predict, update and birth.

Each loop applies, per slot, the compiled copies of the formulas that the gradient path calls
(:func:`trackenv.kalman.predict_cv_row` / :func:`~trackenv.kalman.update_cv_row` beside
:func:`~trackenv.kalman.predict_cv` / :func:`~trackenv.kalman.update_cv`; for the dense motion
models :func:`trackenv.tracker.dense_kalman.predict_dense_row` / ``update_dense_row`` beside
``predict_dense`` / ``update_dense``;
:func:`trackenv.geometry.orientation_correction_scalar` and
:func:`~trackenv.geometry.wrap_angle_scalar` beside their array forms), in the filter's dtype
(every constant comes in that dtype: a Python float would promote float32 to float64), so both
paths give bitwise-identical banks (tests/test_tracker.py). The update and birth loops write in
place into arrays the step has made itself, never into the caller's bank.
"""

from __future__ import annotations

import numba
import numpy as np

from trackenv import kalman
from trackenv.geometry import orientation_correction_scalar, wrap_angle_scalar
from trackenv.tracker import dense_kalman
from trackenv.tracker.confidence import refine_scalar

__all__ = ["appended", "ordered_slots"]  # the loops of predict, update and birth: for bank.py

_jit = numba.njit(cache=True, nogil=True)
_inline = numba.njit(cache=True, nogil=True, inline="always")
_YAW = 3
SCORE_MODE_CODE = {"last": 0, "mean": 1, "max": 2, "refine": 3}


@_jit
def predict_kernel(x, pc, q, angles):
    """``x (B, K, 10)``, ``pc (B, K, 16)`` -> new arrays ``F x`` (yaw wrapped) and
    ``F P F^T + Q``."""
    x_out, pc_out = np.empty_like(x), np.empty_like(pc)
    for b in range(x.shape[0]):
        for k in range(x.shape[1]):
            kalman.predict_cv_row(x[b, k], pc[b, k], q, x_out[b, k], pc_out[b, k])
            x_out[b, k, _YAW] = wrap_angle_scalar(x_out[b, k, _YAW], angles[0], angles[1])
    return x_out, pc_out


@_inline
def _matched(score, hits, since, cavs, bk, det_score, score_mode, cav_bit, n_hits, one):
    """A matched slot ``bk = (b, k)``: its confidence (``score_mode`` 0 last, 1 running mean, 2
    max, 3 refined; ``one``: 1 in the filter's dtype) and counters (``hits += 1``,
    ``since_update = 0``, ``cavs |= cav_bit``)."""
    old = score[bk]
    if score_mode == 2:
        score[bk] = det_score if det_score > old else old
    elif score_mode == 1:  # running mean over the matched detections
        n_hits[0] = hits[bk] + 1
        score[bk] = old + (det_score - old) / n_hits[0]
    elif score_mode == 3:
        score[bk] = refine_scalar(old, det_score, one)  # c <- 1 - (1 - c)(1 - s)
    else:
        score[bk] = det_score
    hits[bk] += 1
    since[bk] = 0
    cavs[bk] |= cav_bit


@_jit
def update_kernel(x, pc, score, hits, since, cavs, trk_to_det, z_c, score_c, r_c, joseph,
                  score_mode, cav_bit, angles):
    """In place: each slot ``(b, k)`` with ``d = trk_to_det[b, k] >= 0`` takes the update with
    detection ``z_c[b, d]`` (``R = diag(r_c[b, d])``): orientation correction, Kalman update,
    yaw wrap, confidence (``score_mode`` 0 last, 1 running mean, 2 max, 3 refined:
    :func:`trackenv.tracker.confidence.refine_scalar`), counters (``hits += 1``,
    ``since_update = 0``, ``cavs |= cav_bit``)."""
    one = angles[4]
    z = np.empty(kalman.DIM_Z, x.dtype)
    n_hits = np.empty(1, x.dtype)
    for b in range(trk_to_det.shape[0]):
        for k in range(trk_to_det.shape[1]):
            d = trk_to_det[b, k]
            if d < 0:
                continue
            xr = x[b, k]
            for j in range(kalman.DIM_Z):
                z[j] = z_c[b, d, j]
            xr[_YAW], z[_YAW] = orientation_correction_scalar(xr[_YAW], z[_YAW], angles)
            kalman.update_cv_row(xr, pc[b, k], z, r_c[b, d], joseph, one)
            xr[_YAW] = wrap_angle_scalar(xr[_YAW], angles[0], angles[1])
            _matched(score, hits, since, cavs, (b, k), score_c[b, d], score_mode, cav_bit, n_hits,
                     one)


@_inline
def _born(score, ints, alive, at, det_score, new_id, first_id, cav_bit):
    """The new track at slot ``at = (b, k)`` (both birth kernels): its confidence
    ``det_score``, id ``new_id`` and creation order ``new_id - first_id``, one hit, age 0,
    CAV ``cav_bit``, alive. ``ints = (track_id, order, hits, age, since_update, cavs)``."""
    track_id, order, hits, age, since, cavs = ints
    score[at] = det_score
    track_id[at] = new_id
    order[at] = new_id - first_id
    hits[at] = 1
    age[at] = 0
    since[at] = 0
    cavs[at] = cav_bit
    alive[at] = True


@_jit
def birth_kernel(bank_x, bank_pc, score, ints, alive, env, det, slot, new_id, z_c, score_c,
                 p0_c, first_id, cav_bit):
    """In place: slot ``slot[m]`` of environment ``env[m]`` becomes a new track from detection
    ``det[m]``: ``x0 = (z, 0, 0, 0)``, ``P0 = diag(p0_c[env, det])``, one hit. ``ints`` holds
    ``(track_id, order, hits, age, since_update, cavs)`` arrays ``(B, K)``."""
    for m in range(env.shape[0]):
        b, d, k = env[m], det[m], slot[m]
        bank_x[b, k, :] = 0
        bank_pc[b, k, :] = 0
        for j in range(kalman.DIM_Z):
            bank_x[b, k, j] = z_c[b, d, j]
        for j in range(kalman.DIM_X):
            bank_pc[b, k, j] = p0_c[b, d, j]
        _born(score, ints, alive, (b, k), score_c[b, d], new_id[m], first_id, cav_bit)


@_jit
def predict_dense_kernel(x, P, q, code, mc, angles):
    """The dense models' :func:`predict_kernel`: ``x (B, K, n)``, ``P (B, K, n, n)`` -> new
    arrays ``f(x)`` (yaw wrapped) and ``F P F^T + diag(q)``
    (:func:`trackenv.tracker.dense_kalman.predict_dense_row`)."""
    x_out, P_out = np.empty_like(x), np.empty_like(P)
    scratch = dense_kalman.dense_scratch(x.shape[2], x)
    for b in range(x.shape[0]):
        for k in range(x.shape[1]):
            dense_kalman.predict_dense_row(x[b, k], P[b, k], q, code, mc, scratch, x_out[b, k],
                                           P_out[b, k])
            x_out[b, k, _YAW] = wrap_angle_scalar(x_out[b, k, _YAW], angles[0], angles[1])
    return x_out, P_out


@_jit
def update_dense_kernel(x, P, score, hits, since, cavs, trk_to_det, z_c, score_c, r_c, joseph,
                        score_mode, cav_bit, angles, mc, yaw_follows):
    """The dense models' :func:`update_kernel`, in place: the innovation ``y = z - x[:7]`` with
    the orientation-corrected yaw ``obs - pre`` (the state's yaw set to ``pre`` where
    ``yaw_follows``), the update
    (:func:`trackenv.tracker.dense_kalman.update_dense_row`), yaw wrap, confidence, counters."""
    y = np.empty(kalman.DIM_Z, x.dtype)
    n_hits = np.empty(1, x.dtype)
    scratch = dense_kalman.dense_scratch(x.shape[2], x)
    for b in range(trk_to_det.shape[0]):
        for k in range(trk_to_det.shape[1]):
            d = trk_to_det[b, k]
            if d < 0:
                continue
            xr = x[b, k]
            pre, obs = orientation_correction_scalar(xr[_YAW], z_c[b, d, _YAW], angles)
            if yaw_follows:
                xr[_YAW] = pre
            for j in range(kalman.DIM_Z):
                y[j] = z_c[b, d, j] - xr[j]  # z - H x
            y[_YAW] = obs - pre
            dense_kalman.update_dense_row(xr, P[b, k], y, r_c[b, d], joseph, mc, scratch)
            xr[_YAW] = wrap_angle_scalar(xr[_YAW], angles[0], angles[1])
            _matched(score, hits, since, cavs, (b, k), score_c[b, d], score_mode, cav_bit, n_hits,
                     angles[4])


@_jit
def birth_dense_kernel(bank_x, bank_P, score, ints, alive, births, z_c, score_c, p0_c, p0_extra,
                       first_id, cav_bit):
    """The dense models' :func:`birth_kernel`, in place: ``births = (env, det, slot, new_id)``;
    ``x0 = (z, 0, ...)``, ``P0 = diag(p0_c[env, det, :7 + s], p0_extra)`` (``s`` the model's
    shared entries)."""
    env, det, slot, new_id = births
    n, e = bank_x.shape[2], p0_extra.shape[0]
    for m in range(env.shape[0]):
        b, d, k = env[m], det[m], slot[m]
        bank_x[b, k, :] = 0
        bank_P[b, k, :, :] = 0
        for j in range(kalman.DIM_Z):
            bank_x[b, k, j] = z_c[b, d, j]
        for j in range(n - e):
            bank_P[b, k, j, j] = p0_c[b, d, j]
        for j in range(e):
            bank_P[b, k, n - e + j, n - e + j] = p0_extra[j]
        _born(score, ints, alive, (b, k), score_c[b, d], new_id[m], first_id, cav_bit)


@_jit
def appended(env, slot_end, next_id):
    """``(slot, new_id (M,), added (B,))`` of new tracks in the environments ``env (M,)``
    (ascending): the ``i``-th new track of environment ``b`` takes slot ``slot_end[b] + i`` and
    id ``next_id[b] + i``; ``added[b]`` of them."""
    slot, new_id = np.empty(len(env), np.int64), np.empty(len(env), np.int64)
    added = np.zeros(len(slot_end), np.int64)
    for m in range(len(env)):
        b = env[m]
        slot[m], new_id[m] = slot_end[b] + added[b], next_id[b] + added[b]
        added[b] += 1
    return slot, new_id, added


@_jit
def ordered_slots(mask, order):
    """``(env, m, slot)`` ``(E,)``: the slots where ``mask (B, K)`` of each environment by
    decreasing creation ``order (B, K)`` (newest first; stable), ``m`` their rank: the output
    order of the emitted tracks, and of the observed live tracks of the life-cycle actions."""
    batch, k = mask.shape
    env, rank, slot = np.empty(batch * k, np.int64), np.empty(batch * k, np.int64), \
        np.empty(batch * k, np.int64)
    n = 0
    for b in range(batch):
        key = np.where(mask[b], order[b], -1)
        by_key = np.argsort(-key, kind="mergesort")
        for m in range(k):
            if key[by_key[m]] < 0:
                break
            env[n], rank[n], slot[n] = b, m, by_key[m]
            n += 1
    return env[:n], rank[:n], slot[:n]
