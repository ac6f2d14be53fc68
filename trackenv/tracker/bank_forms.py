"""The two forms of the track bank's hot operations: predict, update and birth.

Each operation is written as a compiled form (numpy: one loop of
:mod:`trackenv.tracker.bank_kernels` that writes into the bank's arrays where the bank is fresh,
:meth:`~trackenv.tracker.bank.TrackBank._writable`) and an array form (torch: out of place,
differentiable), with the same arguments and results; :meth:`trackenv.backend.Backend.form`
picks one (:data:`FORMS`). Constant velocity works on the packed covariance
(:mod:`trackenv.kalman`), the other motion models on a dense one
(:mod:`trackenv.tracker.dense_kalman`). The ``bank`` arguments are
:class:`~trackenv.tracker.bank.TrackBank` objects, ``consts``
:class:`~trackenv.tracker.step_inputs.FilterConstants`, ``dets``
:class:`~trackenv.tracker.step_inputs.CavDetections`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from trackenv import geometry, kalman
from trackenv.backend import backend_for
from trackenv.tracker import bank_kernels as kernels
from trackenv.tracker import confidence, dense_kalman
from trackenv.tracker.step_inputs import CavDetections

if TYPE_CHECKING:
    from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["FORMS", "INT_KEYS", "SLOT_KEYS", "empty_slots"]

INT_KEYS = ("track_id", "order", "hits", "age", "since_update", "cavs")
SLOT_KEYS = ("x", "Pc", "score", "alive") + INT_KEYS  # every (B, K, ...) array but extra
_YAW = 3  # column of the yaw ry in a state and a box
_UPDATED = ("x", "Pc", "score", "hits", "since_update", "cavs")  # what an update writes
_BORN = SLOT_KEYS  # what a birth writes


def empty_slots(config: TrackerConfig, batch: int, slots: int) -> dict[str, np.ndarray]:
    """Numpy arrays of empty slots: ``x = 0``, ``P = P0`` (packed for ``cv``, dense for the
    other motion models), score 0, ids and order -1."""
    fdt = np.dtype(config.dtype).type
    model = config.motion()
    if model.dense:
        pc = np.zeros((batch, slots, model.dim, model.dim), dtype=fdt)
        pc[..., range(model.dim), range(model.dim)] = config.state_p0()
    else:
        pc = np.zeros((batch, slots, kalman.N_PACKED), dtype=fdt)
        pc[..., :kalman.DIM_X] = config.p0_diag
    rows = {"x": np.zeros((batch, slots, model.dim), dtype=fdt), "Pc": pc,
            "score": np.zeros((batch, slots), dtype=fdt),
            "alive": np.zeros((batch, slots), dtype=bool)}
    for key in INT_KEYS:
        rows[key] = np.full((batch, slots), -1 if key in ("track_id", "order") else 0,
                            dtype=np.int64)
    return rows


# ----------------------------------------------------------------------------- the two forms
#
# Each operation below as a compiled form (numpy; writes into the bank's arrays where it is
# fresh, :meth:`TrackBank._writable`) and an array form (torch; out of place, differentiable),
# the same arguments and results; :meth:`trackenv.backend.Backend.form` picks one.


def _with_yaw(xp, v, yaw):
    """``v (..., n)`` with column 3 replaced by ``yaw (...)`` (out of place)."""
    return xp.cat([v[..., :_YAW], yaw[..., None], v[..., _YAW + 1:]])


def _predict_compiled(bank, consts):
    """``(x, Pc, copies)``: the predicted arrays (:func:`~trackenv.tracker.bank_kernels.
    predict_kernel`) and copies of the other slot arrays that an update or birth writes."""
    x, pc = kernels.predict_kernel(bank.x, bank.Pc, consts.q, consts.angles)
    return x, pc, _written_copies(bank)


def _written_copies(bank) -> dict:
    """Copies of the slot arrays other than ``x`` and ``Pc`` that an update or birth of the
    fresh bank writes in place (the carried ``extra`` too)."""
    copies = {k: getattr(bank, k).copy()
              for k in ("score", "alive", "hits", "track_id", "order", "cavs")}
    return {**copies, "extra": {k: v.copy() for k, v in bank.extra.items()}}


def _predict_arrays(bank, consts):
    """:func:`_predict_compiled` with :func:`trackenv.kalman.predict_cv` (no copies needed)."""
    x, pc = kalman.predict_cv(bank.x, bank.Pc, consts.q)
    return _with_yaw(bank.xp, x, geometry.wrap_angle(x[..., _YAW])), pc, {}


def _update_compiled(bank, t2d, matched, dets: CavDetections, consts):
    """:meth:`TrackBank.update` in one compiled loop (:func:`~trackenv.tracker.bank_kernels.
    update_kernel`)."""
    bank = bank._writable(_UPDATED)
    config = consts.config
    kernels.update_kernel(bank.x, bank.Pc, bank.score, bank.hits, bank.since_update, bank.cavs,
                          t2d, dets.boxes, dets.score, dets.r, config.joseph,
                          kernels.SCORE_MODE_CODE[config.score_mode], 1 << dets.cav,
                          consts.angles)
    return bank


def _update_arrays(bank, t2d, matched, dets: CavDetections, consts):
    """:meth:`TrackBank.update`: the matched rows gathered, updated and written back."""
    xp, config = bank.xp, consts.config
    env, slot, det = matched
    env_x, slot_x, det_x = xp.asarray(env), xp.asarray(slot), xp.asarray(det)
    x, pc = bank.x[env_x, slot_x], bank.Pc[env_x, slot_x]  # (M, 10), (M, 16)
    z, r = dets.boxes[env_x, det_x], dets.r[env_x, det_x]  # (M, 7)
    pre, obs = geometry.orientation_correction(x[:, _YAW], z[:, _YAW])
    x, pc = kalman.update_cv(_with_yaw(xp, x, pre), pc, _with_yaw(xp, z, obs), r,
                             joseph=config.joseph)
    x = _with_yaw(xp, x, geometry.wrap_angle(x[:, _YAW]))
    return _matched_rows(bank, (env, slot), (x, pc), dets.score[env_x, det_x], dets.cav, config)


def _matched_rows(bank, index, state, det_score, cav: int, config: TrackerConfig):
    """The bank with the matched slots ``index = (env, slot)`` holding their updated ``state =
    (x, pc)``, the confidence from ``det_score (M,)`` (``score_mode``), ``hits += 1``,
    ``since_update = 0`` and CAV ``cav`` among their CAVs."""
    xp = bank.xp
    env_x, slot_x = xp.asarray(index[0]), xp.asarray(index[1])
    hits = bank.hits[env_x, slot_x]
    conf = _confidence(bank.score[env_x, slot_x], det_score, hits, config)
    return bank._replace(
        x=xp.index_put(bank.x, index, state[0]), Pc=xp.index_put(bank.Pc, index, state[1]),
        score=xp.index_put(bank.score, index, conf),
        hits=xp.index_put(bank.hits, index, hits + 1),  # hits += 1
        since_update=xp.index_put(bank.since_update, index, 0),  # since_update = 0
        cavs=xp.index_put(bank.cavs, index, bank.cavs[env_x, slot_x] | (1 << cav)))


def _confidence(old, det_score, hits, config: TrackerConfig):
    """A matched track's new confidence ``(M,)`` from its old one, the detection's score and
    its hits before this update (``score_mode``; the compiled form is in the update loop)."""
    xp = backend_for(old)
    if config.score_mode == "max":
        return xp.where(det_score > old, det_score, old)
    if config.score_mode == "mean":
        n = xp.asarray(xp.numpy(hits) + 1, old.dtype)
        return old + (det_score - old) / n  # running mean over the n matched detections
    if config.score_mode == "refine":
        return confidence.refine(old, det_score)  # c <- 1 - (1 - c)(1 - s)
    return det_score


def _birth_compiled(bank, births, dets: CavDetections, consts):
    """:meth:`TrackBank.birth` in one compiled loop (:func:`~trackenv.tracker.bank_kernels.
    birth_kernel`); ``births = (env, det, slot, new_id)``."""
    bank = bank._writable(_BORN)
    ints = tuple(getattr(bank, k) for k in INT_KEYS)
    kernels.birth_kernel(bank.x, bank.Pc, bank.score, ints, bank.alive, *births, dets.boxes,
                         dets.score, dets.p0, consts.config.first_id, 1 << dets.cav)
    return bank


def _birth_arrays(bank, births, dets: CavDetections, consts):
    """:meth:`TrackBank.birth` out of place: ``x0 = (z, 0)``, ``P0 = diag(p0)``, one hit."""
    xp = bank.xp
    env_x, det_x = xp.asarray(births[0]), xp.asarray(births[1])
    m, fdt = len(births[0]), bank.x.dtype
    rows = {"x": xp.cat([dets.boxes[env_x, det_x],
                         xp.zeros((m, kalman.DIM_X - kalman.DIM_Z), fdt)]),
            "Pc": xp.cat([dets.p0[env_x, det_x],
                          xp.zeros((m, kalman.N_PACKED - kalman.DIM_X), fdt)])}  # diag(p0)
    return _born_rows(bank, births, dets, consts, rows)


def _born_rows(bank, births, dets: CavDetections, consts, rows: dict):
    """The bank with the new tracks ``births = (env, det, slot, new_id)``: their ``rows`` (``x``
    and ``Pc``), the detections' scores, the new ids and creation indices, one hit, age 0, the
    CAV."""
    xp = bank.xp
    env, det, slot, new_id = births
    rows = {**rows, "score": dets.score[xp.asarray(env), xp.asarray(det)], "track_id": new_id,
            "order": new_id - consts.config.first_id, "hits": 1, "age": 0, "since_update": 0,
            "cavs": 1 << dets.cav, "alive": True}
    index = (env, slot)
    return bank._replace(**{k: xp.index_put(getattr(bank, k), index, v)
                            for k, v in rows.items()})


# ----------------------------------------------------------------------------- dense models


def _predict_dense_compiled(bank, consts):
    """:func:`_predict_compiled` of a dense model (:func:`~trackenv.tracker.bank_kernels.
    predict_dense_kernel`)."""
    x, pc = kernels.predict_dense_kernel(bank.x, bank.Pc, consts.q, consts.model.code,
                                         consts.mc, consts.angles)
    return x, pc, _written_copies(bank)


def _predict_dense_arrays(bank, consts):
    """:func:`_predict_dense_compiled` with :func:`~trackenv.tracker.dense_kalman.predict_dense`."""
    x, pc = dense_kalman.predict_dense(bank.x, bank.Pc, consts.q, consts.model, consts.mc)
    return _with_yaw(bank.xp, x, geometry.wrap_angle(x[..., _YAW])), pc, {}


def _update_dense_compiled(bank, t2d, matched, dets: CavDetections, consts):
    """:meth:`~trackenv.tracker.bank.TrackBank.update` of a dense model in one compiled loop
    (:func:`~trackenv.tracker.bank_kernels.update_dense_kernel`)."""
    bank = bank._writable(_UPDATED)
    config = consts.config
    kernels.update_dense_kernel(
        bank.x, bank.Pc, bank.score, bank.hits, bank.since_update, bank.cavs, t2d, dets.boxes,
        dets.score, dets.r, config.joseph, kernels.SCORE_MODE_CODE[config.score_mode],
        1 << dets.cav, consts.angles, consts.mc, consts.model.yaw_follows_detection)
    return bank


def _update_dense_arrays(bank, t2d, matched, dets: CavDetections, consts):
    """The dense update out of place: innovation ``z - x[:7]`` with the yaw's ``obs - pre``
    (the state's yaw turned to ``pre`` where the model's yaw follows the detection)."""
    xp, config = bank.xp, consts.config
    env, slot, det = matched
    env_x, slot_x, det_x = xp.asarray(env), xp.asarray(slot), xp.asarray(det)
    x, pc = bank.x[env_x, slot_x], bank.Pc[env_x, slot_x]  # (M, n), (M, n, n)
    z, r = dets.boxes[env_x, det_x], dets.r[env_x, det_x]  # (M, 7)
    pre, obs = geometry.orientation_correction(x[:, _YAW], z[:, _YAW])
    if consts.model.yaw_follows_detection:
        x = _with_yaw(xp, x, pre)
    y = _with_yaw(xp, z - x[:, :kalman.DIM_Z], obs - pre)  # z - H x
    x, pc = dense_kalman.update_dense(x, pc, y, r, joseph=config.joseph, mc=consts.mc)
    x = _with_yaw(xp, x, geometry.wrap_angle(x[:, _YAW]))
    return _matched_rows(bank, (env, slot), (x, pc), dets.score[env_x, det_x], dets.cav, config)


def _birth_dense_compiled(bank, births, dets: CavDetections, consts):
    """:meth:`~trackenv.tracker.bank.TrackBank.birth` of a dense model in one compiled loop
    (:func:`~trackenv.tracker.bank_kernels.birth_dense_kernel`)."""
    bank = bank._writable(_BORN)
    ints = tuple(getattr(bank, k) for k in INT_KEYS)
    kernels.birth_dense_kernel(bank.x, bank.Pc, bank.score, ints, bank.alive, births,
                               dets.boxes, dets.score, dets.p0[..., :bank.x.shape[-1]
                                                               - len(consts.p0_extra)],
                               consts.p0_extra, consts.config.first_id, 1 << dets.cav)
    return bank


def _birth_dense_arrays(bank, births, dets: CavDetections, consts):
    """The dense birth out of place: ``x0 = (z, 0)``, ``P0 = diag(p0[:7 + s], p0_extra)``."""
    xp, model = bank.xp, consts.model
    env, det = births[0], births[1]
    env_x, det_x = xp.asarray(env), xp.asarray(det)
    m, n = len(env), model.dim
    p0 = model.state_diagonal(dets.p0[env_x, det_x], consts.p0_extra)  # (M, n)
    rows = {"x": xp.cat([dets.boxes[env_x, det_x], xp.zeros((m, n - kalman.DIM_Z),
                                                              bank.x.dtype)]),
            "Pc": dense_kalman.diagonal_matrix(p0, n)}  # diag(P0)
    return _born_rows(bank, births, dets, consts, rows)


def _put_extra_compiled(bank, index, det, dets: CavDetections):
    """The slots ``index = (env, slot)`` take the carried values of the detections ``det``:
    written into the bank's ``extra`` arrays where it is fresh (predict copied them), else into
    copies."""
    extra = bank.extra if bank.fresh else {k: v.copy() for k, v in bank.extra.items()}
    for k, v in extra.items():
        v[index] = dets.extra[k][index[0], det]
    return bank if bank.fresh else bank._replace(extra=extra)


def _put_extra_arrays(bank, index, det, dets: CavDetections):
    """:func:`_put_extra_compiled` out of place."""
    xp = bank.xp
    env_x, det_x = xp.asarray(index[0]), xp.asarray(det)
    return bank._replace(extra={k: xp.index_put(v, index, dets.extra[k][env_x, det_x])
                                for k, v in bank.extra.items()})


FORMS = {  # dense covariance? -> {operation: (compiled form, array form)}
    False: {"predict": (_predict_compiled, _predict_arrays),
            "update": (_update_compiled, _update_arrays),
            "birth": (_birth_compiled, _birth_arrays)},
    True: {"predict": (_predict_dense_compiled, _predict_dense_arrays),
           "update": (_update_dense_compiled, _update_dense_arrays),
           "birth": (_birth_dense_compiled, _birth_dense_arrays)},
    "put_extra": (_put_extra_compiled, _put_extra_arrays),  # either covariance
}
