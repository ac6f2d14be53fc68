"""The frame step of the track bank: predict, per CAV associate / update / birth, output, deaths.

:func:`step_bank` runs on a bank of numpy arrays (inference: compiled loops, low per-operation
overhead) or of torch tensors (gradients); both do the same IEEE operations in the same order,
so they give identical numbers. :func:`step` is its TensorDict form (the same memory in and out).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from trackenv import association, geometry, kalman
from trackenv.geometry import ego_motion
from trackenv.tracker import bank_kernels as kernels
from trackenv.tracker import confidence, detection_nms, immortal, two_stage
from trackenv.tracker import track_decisions as lifecycle
from trackenv.tracker.bank import NUMPY, TORCH, from_state, to_state
from trackenv.tracker.tracker_config import TrackerConfig

if TYPE_CHECKING:
    from tensordict import TensorDict

__all__ = ["step", "step_bank"]

_YAW = 3
_CONSTANTS: dict = {}


def _constants(config: TrackerConfig, xp) -> dict:
    """``q``, ``p0``, ``r`` in the filter's dtype and backend, and the compiled path's
    ``angles = (pi, 2 pi, pi / 2, 3 pi / 2, 1)`` in that dtype (cached per configuration)."""
    key = (config.dtype, config.q_diag, config.p0_diag, config.r_diag, xp.is_torch)
    if key not in _CONSTANTS:
        fdt = xp.float_dtype(config)
        _CONSTANTS[key] = {
            "q": xp.asarray(config.q_diag, fdt), "p0": xp.asarray(config.p0_diag, fdt),
            "r": xp.asarray(config.r_diag, fdt),
            "angles": np.array([geometry.PI, geometry.TWO_PI, geometry.HALF_PI,
                                geometry.THREE_HALF_PI, 1.0], dtype=NUMPY.float_dtype(config)),
        }
    return _CONSTANTS[key]


def _with_yaw(xp, v, yaw):
    """``v (..., n)`` with column 3 replaced by ``yaw (...)`` (out of place)."""
    return xp.cat([v[..., :_YAW], yaw[..., None], v[..., _YAW + 1:]])


def _cav_diagonal(const, per_det, c: int, shape):
    """CAV ``c``'s covariance diagonals per detection ``(B, D, n)``: ``per_det[:, c]`` of the
    per-detection values ``(B, C, D, n)``, or the config's ``const (n,)`` broadcast to ``shape
    = (B, D)`` when there are none."""
    if per_det is not None:
        return per_det[:, c]
    if isinstance(const, torch.Tensor):
        return const.expand(tuple(shape) + tuple(const.shape))
    return np.broadcast_to(const, tuple(shape) + const.shape)


def _confidence(old, det_score, hits, config: TrackerConfig, xp):
    """A matched track's new confidence ``(M,)`` from its old one, the detection's score and
    its hits before this update (``score_mode``)."""
    if config.score_mode == "max":
        return xp.where(det_score > old, det_score, old)
    if config.score_mode == "mean":
        n = xp.asarray(xp.numpy(hits) + 1, old.dtype)
        return old + (det_score - old) / n  # running mean over the n matched detections
    if config.score_mode == "refine":
        return confidence.refine(old, det_score)
    return det_score


def _put_extra(bank, index, c, det, extra, xp):
    """Slots ``index = (env, slot)`` take the ``extra`` values of CAV ``c``'s detections ``det``
    (out of place)."""
    if extra:
        env_x, det_x = xp.asarray(index[0]), xp.asarray(det)
        bank["extra"] = {k: xp.index_put(v, index, extra[k][env_x, c, det_x])
                         for k, v in bank["extra"].items()}
    return bank


def _cav_update(bank, c, t2d, z_c, score, r_c, consts, extra, config, xp):
    """Update the tracks matched to CAV ``c``'s detections ``z_c (B, D, 7)`` with ``R =
    diag(r_c) (B, D, 7)`` (``t2d (B, K)``: detection of each slot, -1 none). The torch path
    gathers the matched rows, updates them and writes them back out of place; the numpy path
    runs one compiled loop in place."""
    env, slot = np.nonzero(t2d >= 0)
    if not len(env):
        return bank
    det = t2d[env, slot]
    bank = dict(bank)
    if not xp.is_torch:
        kernels.update_kernel(bank["x"], bank["Pc"], bank["score"], bank["hits"],
                              bank["since_update"], bank["cavs"], t2d, z_c, score[:, c], r_c,
                              config.joseph, kernels.SCORE_MODE_CODE[config.score_mode],
                              1 << c, consts["angles"])
        return _put_extra(bank, (env, slot), c, det, extra, xp)
    env_x, slot_x, det_x = xp.asarray(env), xp.asarray(slot), xp.asarray(det)
    x, pc = bank["x"][env_x, slot_x], bank["Pc"][env_x, slot_x]  # (M, 10), (M, 16)
    z, r = z_c[env_x, det_x], r_c[env_x, det_x]  # (M, 7)
    pre, obs = geometry.orientation_correction(x[:, _YAW], z[:, _YAW])
    x, pc = kalman.update_cv(_with_yaw(xp, x, pre), pc, _with_yaw(xp, z, obs), r,
                             joseph=config.joseph)
    x = _with_yaw(xp, x, geometry.wrap_angle(x[:, _YAW]))
    hits = bank["hits"][env_x, slot_x]
    conf = _confidence(bank["score"][env_x, slot_x], score[env_x, c, det_x], hits, config, xp)
    index = (env, slot)
    bank["x"] = xp.index_put(bank["x"], index, x)
    bank["Pc"] = xp.index_put(bank["Pc"], index, pc)
    bank["score"] = xp.index_put(bank["score"], index, conf)
    bank["hits"] = xp.index_put(bank["hits"], index, hits + 1)  # hits += 1
    bank["since_update"] = xp.index_put(bank["since_update"], index, 0)  # since_update = 0
    bank["cavs"] = xp.index_put(bank["cavs"], index, bank["cavs"][env_x, slot_x] | (1 << c))
    return _put_extra(bank, index, c, det, extra, xp)


def _delayed(bank, d2t, z_c, r_c, lag: int, consts, xp):
    """Detections ``z_c (B, D, 7)`` captured ``lag`` frames ago, predicted to this frame with
    the velocity of the track each is matched to (``d2t (B, D)``, -1: none, left as they are):
    ``z + lag v`` (positions), and their noise ``R + lag Q + lag^2 P_vv`` (positions; ``lag Q``
    on all seven): the process noise of the ``lag`` frames and the error of the velocity."""
    matched = xp.asarray((d2t >= 0)[..., None])
    env = xp.asarray(np.arange(d2t.shape[0])[:, None])
    trk = xp.asarray(np.maximum(d2t, 0))
    vel = bank["x"][env, trk, kalman.DIM_Z:]  # (B, D, 3)
    var_v = bank["Pc"][env, trk, kalman.DIM_Z:kalman.DIM_X]  # P_vv diagonal (B, D, 3)
    pos = z_c[..., :kalman.N_VEL] + lag * vel  # z + lag v
    z_new = xp.where(matched, xp.cat([pos, z_c[..., kalman.N_VEL:]]), z_c)
    extra_var = xp.cat([(lag * lag) * var_v, xp.zeros(var_v.shape[:-1] + (kalman.DIM_Z
                                                                          - kalman.N_VEL,),
                                                        var_v.dtype)])
    r_new = xp.where(matched, (r_c + lag * consts["q"][:kalman.DIM_Z]) + extra_var, r_c)
    return z_new, r_new


def _far_from_tracks(bank, env, det_xz, gap: float, xp) -> np.ndarray:
    """``(M,)`` whether each candidate's ground-plane centre ``det_xz (M, 2)`` is at least
    ``gap`` from every live track of its environment ``env (M,)``."""
    x, alive = xp.numpy(bank["x"]), xp.numpy(bank["alive"])
    d2 = ((x[env][..., [0, 2]] - det_xz[:, None]) ** 2).sum(-1)  # (M, K)
    return ~(alive[env] & (d2 < gap * gap)).any(1)


def _rank_within(counts: np.ndarray) -> np.ndarray:
    """``0 .. n - 1`` for each ``n`` of ``counts``, concatenated."""
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


def _birth_candidates(bank, c, matching, boxes, score, config, xp, may_birth):
    """``(env, det)`` of CAV ``c``'s unmatched detections that may create a track, in birth
    order: score at least ``birth_score`` (0: no threshold; a negative one applies to signed
    scores), ``birth_gap`` away from every live track, not suppressed by the detection NMS
    (``may_birth (B, C, D)``, None: all may)."""
    n_new = matching.num_births
    env = np.repeat(np.arange(len(n_new)), n_new)
    det = matching.births[env, _rank_within(n_new)]
    if config.birth_score != 0 or config.birth_gap > 0:
        keep = xp.numpy(score)[env, c, det] >= config.birth_score
        if config.birth_gap > 0:
            det_xz = xp.numpy(boxes)[env, c, det][:, [0, 2]]
            keep &= _far_from_tracks(bank, env, det_xz, config.birth_gap, xp)
        env, det = env[keep], det[keep]
    if may_birth is not None:
        keep = may_birth[env, c, det]
        env, det = env[keep], det[keep]
    return env, det


def _write_births(bank, c, env, det, slot, new_id, boxes, score, p0_det, consts, config, xp):
    """The torch path's births: ``x0 = (z, 0)``, ``P0 = diag(p0)``, one hit, out of place."""
    env_x, det_x = xp.asarray(env), xp.asarray(det)
    m, fdt = len(env), bank["x"].dtype
    p0 = consts["p0"].expand(m, kalman.DIM_X) if p0_det is None else p0_det[env_x, c, det_x]
    index = (env, slot)
    rows = {
        "x": xp.cat([boxes[env_x, c, det_x], xp.zeros((m, kalman.DIM_X - kalman.DIM_Z), fdt)]),
        "Pc": xp.cat([p0, xp.zeros((m, kalman.N_PACKED - kalman.DIM_X), fdt)]),  # diag(p0)
        "score": score[env_x, c, det_x], "track_id": new_id, "order": new_id - config.first_id,
        "hits": 1, "age": 0, "since_update": 0, "cavs": 1 << c, "alive": True,
    }
    for key, value in rows.items():
        bank[key] = xp.index_put(bank[key], index, value)
    return bank


def _cav_births(bank, c, matching, inputs, consts, config, xp, det_track):
    """One new track per birth candidate of CAV ``c``, appended at ``slot_end`` in birth order;
    ``det_track[:, c]`` records each one's slot."""
    if not matching.num_births.any():
        return bank
    boxes, score, p0_det, _, extra, may_birth = inputs
    env, det = _birth_candidates(bank, c, matching, boxes, score, config, xp, may_birth)
    n_new = np.bincount(env, minlength=len(matching.num_births))
    if not n_new.any():
        return bank
    rank = _rank_within(n_new)
    slot = xp.numpy(bank["slot_end"])[env] + rank
    det_track[env, c, det] = slot
    new_id = xp.numpy(bank["next_id"])[env] + rank
    bank = dict(bank)
    if xp.is_torch:
        bank = _write_births(bank, c, env, det, slot, new_id, boxes, score, p0_det, consts,
                             config, xp)
    else:
        p0_c = _cav_diagonal(consts["p0"], p0_det, c, matching.det_to_trk.shape)
        ints = tuple(bank[k] for k in ("track_id", "order", "hits", "age", "since_update",
                                       "cavs"))
        kernels.birth_kernel(bank["x"], bank["Pc"], bank["score"], ints, bank["alive"], env,
                             det, slot, new_id, boxes[:, c], score[:, c], p0_c,
                             config.first_id, 1 << c)
    bank = _put_extra(bank, (env, slot), c, det, extra, xp)
    added = xp.asarray(n_new.astype(np.int64))
    bank["next_id"] = bank["next_id"] + added
    bank["slot_end"] = bank["slot_end"] + added
    return bank


def _covariance_diagonals(residuals, mask_np, config: TrackerConfig, xp):
    """``(p0_det (B, C, D, 10), r_det (B, C, D, 7))`` from the residuals (None: constants)."""
    if residuals is None:
        return None, None
    bad = ~np.isfinite(xp.numpy(residuals)) & mask_np[..., None]
    if bad.any():
        b, c, d, k = np.argwhere(bad)[0]
        raise ValueError(
            f"covariance residuals must be finite: environment {b}, CAV {c}, detection {d},"
            f" component {k} is {xp.numpy(residuals)[b, c, d, k]}"
        )
    p0_det = kalman.diagonal_from_residuals(residuals, config.p0_diag,
                                            min_variance=config.min_variance)
    r_det = kalman.diagonal_from_residuals(residuals[..., :kalman.DIM_Z], config.r_diag,
                                           min_variance=config.min_variance)
    return p0_det, r_det


def _predict(bank, consts, xp):
    """New frame: ``frame_count += 1``; ``x = F x`` (yaw wrapped), ``P = F P F^T + Q``;
    ``age += 1``, ``since_update += 1`` for live tracks. New arrays throughout (the compiled
    updates and births write into them)."""
    bank = dict(bank)
    bank["frame_count"] = bank["frame_count"] + 1
    if xp.is_torch:
        x, pc = kalman.predict_cv(bank["x"], bank["Pc"], consts["q"])
        bank["x"], bank["Pc"] = _with_yaw(xp, x, geometry.wrap_angle(x[..., _YAW])), pc
    else:
        bank["x"], bank["Pc"] = kernels.predict_kernel(bank["x"], bank["Pc"], consts["q"],
                                                       consts["angles"])
        for key in ("score", "alive", "hits", "track_id", "order", "cavs"):
            bank[key] = bank[key].copy()
    for key in ("age", "since_update"):
        bank[key] = bank[key] + bank["alive"]
    return bank


def _associate(bank, c, boxes, stage, tracks, lag: int, r_det, consts, config, xp):
    """CAV ``c``'s detections ``stage.mask (B, D)`` against the tracks ``tracks (B, K)`` as they
    stand, retrodicted by ``lag`` frames (positions ``x - lag v``) for detections that old, at
    the stage's threshold (:func:`trackenv.association.associate`)."""
    mask_c = stage.mask
    x_np = xp.numpy(bank["x"])
    trk = x_np[..., :kalman.DIM_Z]
    if lag:
        trk = np.concatenate([trk[..., :kalman.N_VEL] - lag * x_np[..., kalman.DIM_Z:],
                              trk[..., kalman.N_VEL:]], -1)
    trk_var = det_var = None
    if config.metric == "mahalanobis":
        trk_var = xp.numpy(bank["Pc"])[..., :kalman.DIM_Z]
        det_var = _cav_diagonal(xp.numpy(consts["r"]), None if r_det is None else
                                xp.numpy(r_det), c, mask_c.shape)
    return association.associate(
        xp.numpy(boxes[:, c]), mask_c, trk, tracks,
        metric=config.metric, threshold=stage.threshold, algorithm=config.algorithm,
        det_var=det_var, trk_var=trk_var,
        affinity_dtype=np.float32 if config.affinity_dtype == "float32" else np.float64,
    )


def _lag_groups(mask_c: np.ndarray, age_c):
    """``(lag, mask)`` passes over one CAV's detections ``mask_c (B, D)``: one per distinct age
    ``age_c (B, D)`` (None: all fresh), the oldest first."""
    if age_c is None:
        return [(0, mask_c)]
    lags = np.unique(age_c[mask_c])[::-1]
    return [(int(k), mask_c & (age_c == k)) for k in lags]


def _cav_pass(bank, c, lag, mask_c, inputs, consts, config, xp, det_track, det_born):
    """Associate and update for CAV ``c``'s detections of one age ``lag``, stage by stage
    (:func:`trackenv.tracker.two_stage.stages`; one stage by default), then birth from the
    birth stage's unmatched detections."""
    boxes, score, _, r_det, extra, _ = inputs
    tracks = xp.numpy(bank["alive"])
    for stage in two_stage.stages(xp.numpy(score)[:, c], mask_c, config.two_stage_score,
                                  config.threshold, config.two_stage_threshold):
        matching = _associate(bank, c, boxes, stage, tracks, lag, r_det, consts, config, xp)
        det_track[:, c] = np.where(stage.mask, matching.det_to_trk, det_track[:, c])
        z_c = boxes[:, c]
        r_c = _cav_diagonal(consts["r"], r_det, c, mask_c.shape)
        if lag:
            z_c, r_c = _delayed(bank, matching.det_to_trk, z_c, r_c, lag, consts, xp)
        bank = _cav_update(bank, c, matching.trk_to_det, z_c, score, r_c, consts, extra, config,
                           xp)
        tracks = two_stage.unmatched_tracks(tracks, matching.trk_to_det)
        if stage.births:
            born_of, born_mask = matching, stage.mask
    bank = _cav_births(bank, c, born_of, inputs, consts, config, xp, det_track)
    det_born[:, c] |= born_mask & (det_track[:, c] >= 0) & (born_of.det_to_trk < 0)
    return bank


def _output(bank, config: TrackerConfig, xp, action=None) -> dict:
    """The output rule: which tracks this frame emits and with what score (``action``: the
    life-cycle decisions, :mod:`trackenv.tracker.track_decisions`; ``confirm`` counts as enough
    hits, ``score`` moves the score)."""
    since, alive, hits = bank["since_update"], bank["alive"], bank["hits"]
    young = (bank["frame_count"] <= config.min_hits)[:, None]
    recent = immortal.recent(since, bank["score"], max_age=config.max_age,
                             immortal=config.immortal, coast_min_score=config.coast_min_score)
    confirmed = hits >= config.min_hits
    if action is not None:
        confirmed = confirmed | xp.asarray(action["confirm"])
    emit = alive & recent & (confirmed | young)
    if not config.emit_coasting:
        emit = emit & (since == 0)
    out_score = lifecycle.output_score(bank, config, xp,
                                       None if action is None else action["score"])
    return {"emit": emit, "box": bank["x"][..., :kalman.DIM_Z], "track_id": bank["track_id"],
            "score": out_score, "order": bank["order"], "alive": alive,
            "extra": dict(bank["extra"])}


def _ensure_extra(bank: dict, extra, batch: int, xp) -> dict:
    """Slots for every ``extra`` key (zeros until a detection carries a value)."""
    missing = [k for k in extra if k not in bank["extra"]]
    if not missing:
        return bank
    bank = dict(bank)
    bank["extra"] = dict(bank["extra"])
    slots = bank["x"].shape[1]
    for k in missing:
        bank["extra"][k] = xp.zeros((batch, slots) + tuple(extra[k].shape[3:]), extra[k].dtype)
    return bank


def step_bank(bank: dict, boxes, score, mask_np: np.ndarray, config: TrackerConfig, *,
              residuals=None, extra=None, ego=None, age=None, track_action=None):
    """One frame on a bank of numpy arrays or torch tensors (:mod:`trackenv.tracker.bank`; the
    inputs in the same backend and the filter's dtype; ``mask_np`` numpy); returns
    ``(bank, out)`` as :func:`step` describes, ``out`` a dict of the same backend's arrays.
    ``age (B, C, D)`` numpy int or None: frames since each detection was captured.
    ``track_action``: None, or the life-cycle decisions over the bank's slots ``(B, K)``
    (``score``, ``terminate``, ``confirm``; :mod:`trackenv.tracker.track_decisions`)."""
    xp = TORCH if isinstance(bank["x"], torch.Tensor) else NUMPY
    batch, n_cav, n_det = mask_np.shape
    consts = _constants(config, xp)
    extra = extra or {}
    bank = _ensure_extra(bank, extra, batch, xp)
    may_birth = None
    if config.detection_nms > 0:  # NMS of the frame's detections, within / across CAVs
        mask_np, may_birth = detection_nms.apply(xp.numpy(boxes), xp.numpy(score), mask_np,
                                                 config)
    action = lifecycle.bank_action(track_action, xp.numpy(bank["alive"]))
    bank = lifecycle.terminate(bank, action, xp)  # before association: never matched again
    need = mask_np.sum((1, 2))
    if (xp.numpy(bank["slot_end"]) + need > bank["x"].shape[1]).any():
        bank, action = lifecycle.room_for(bank, need, config, xp, action)
    p0_det, r_det = _covariance_diagonals(residuals, mask_np, config, xp)
    bank = _predict(bank, consts, xp)
    if confidence.decays(config.score_decay, config.score_decay_step):  # c <- f c - d
        bank["score"] = confidence.decay(bank["score"], config.score_decay,
                                         config.score_decay_step)
    if ego is not None:  # ego-motion compensation: the tracks into the receiver's new frame
        bank["x"] = ego_motion.move_states(bank["x"], bank["alive"], ego)
    det_track = np.full((batch, n_cav, n_det), -1, dtype=np.int64)
    det_born = np.zeros((batch, n_cav, n_det), dtype=bool)
    inputs = (boxes, score, p0_det, r_det, extra, may_birth)
    for c in range(n_cav):
        if not mask_np[:, c].any():
            continue
        for lag, mask_c in _lag_groups(mask_np[:, c], None if age is None else age[:, c]):
            bank = _cav_pass(bank, c, lag, mask_c, inputs, consts, config, xp, det_track,
                             det_born)
    out = _output(bank, config, xp, action)
    out["det_track"], out["det_born"] = det_track, det_born
    bank = dict(bank)
    bank["alive"] = bank["alive"] & immortal.survives(  # deaths
        bank["since_update"], bank["score"], max_age=config.max_age, immortal=config.immortal,
        death_score=config.death_score)
    return bank, out


def _out_tensordict(out: dict, batch: int) -> TensorDict:
    from tensordict import TensorDict  # see bank.to_state

    def tensor(v):
        return v if isinstance(v, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(v))

    source = {k: tensor(v) for k, v in out.items() if k != "extra"}
    if out["extra"]:
        source["extra"] = TensorDict({k: tensor(v) for k, v in out["extra"].items()},
                                     batch_size=[batch, out["emit"].shape[1]])
    return TensorDict(source, batch_size=[batch])


def _needs_torch(state: TensorDict, *tensors) -> bool:
    """Gradients are wanted when grad mode is on and an input requires grad."""
    if not torch.is_grad_enabled():
        return False
    candidates = [state["x"], state["Pc"], state["score"], *tensors]
    if "extra" in state.keys():
        candidates += list(state["extra"].values())
    return any(isinstance(t, torch.Tensor) and t.requires_grad for t in candidates)


def step(state: TensorDict, boxes, score, mask, config: TrackerConfig, *, residuals=None,
         extra=None, ego=None, age=None, track_action=None):
    """Process one frame; returns ``(new_state, out)``.

    ``boxes (B, C, D, 7)`` internal order ``(x, y, z, ry, l, w, h)``, ``score (B, C, D)``,
    ``mask (B, C, D)`` bool (valid detections; padding may be anywhere), CAV 0 the receiver.
    ``residuals (B, C, D, 10)`` or None: DMSTrack's per-detection covariance residuals ``s``;
    a track born from a detection starts with ``P0 = diag(d)``, a detection updates with
    ``R = diag(d_R)`` (:func:`trackenv.kalman.diagonal_from_residuals`); None uses the config's
    ``p0_diag`` / ``r_diag``. ``extra``: mapping of per-detection tensors ``(B, C, D, ...)``
    carried into the state as the values of each track's last matched detection. ``ego (B, 5)``
    or None: the receiver's motion since the last frame (:mod:`trackenv.geometry.ego_motion`),
    applied to the tracks right after the prediction. ``age (B, C, D)`` int or None (all 0): frames
    since each detection was captured (a delayed V2V message, :mod:`trackenv.data.v2v_link`); each
    CAV's detections are fused one age at a time, the oldest first: associated against the tracks
    retrodicted to their capture (``x - age v``), then predicted to this frame with the matched
    track's velocity, ``z + age v``, with ``R + age Q + age^2 P_vv``; a delayed detection that
    matches no track is born where it was seen. ``track_action``: None, or a mapping of ``(B,
    K)`` tensors or arrays over the state's slots: the life-cycle decisions ``score`` (a
    residual on the output score), ``terminate``, ``confirm``
    (:mod:`trackenv.tracker.track_decisions`); None or zeros: the rule.

    ``out`` (batch ``[B]``): ``emit (B, K)`` the output rule (write emitted tracks in decreasing
    ``order``); ``box (B, K, 7)`` every slot's current box (posterior if updated this frame,
    prior if coasting; differentiable); ``track_id``, ``score`` (the confidence, or the
    existence probability, times ``single_cav_factor`` for tracks matched by one CAV only),
    ``order (B, K)``; ``alive (B, K)`` the live tracks before this frame's deaths (what the
    training loss sees); ``det_track (B, C, D)`` the slot each detection updated or created
    (-1: padding, a detection that matched no track and may not start one: below
    ``birth_score`` or ``two_stage_score``, suppressed by ``detection_nms``, or one it
    dropped); ``det_born (B, C, D)`` whether it created a track; ``extra`` the carried values.
    The options of issue 31 (NMS, two stages, confidence, life cycle by confidence) are
    :class:`TrackerConfig` fields, off by default.

    Without gradients (grad mode off, or no input requiring grad) the step runs on numpy views
    of the state and returns tensors sharing its arrays; with gradients it runs the same code in
    torch.
    """
    extra = dict(extra) if extra else {}
    xp = TORCH if _needs_torch(state, boxes, score, residuals, *extra.values()) else NUMPY
    fdt = xp.float_dtype(config)
    if xp.is_torch:
        boxes, score = boxes.to(fdt), score.to(fdt)
        residuals = None if residuals is None else residuals.to(fdt)
    else:
        boxes = boxes.detach().cpu().numpy().astype(fdt, copy=False)
        score = score.detach().cpu().numpy().astype(fdt, copy=False)
        if residuals is not None:
            residuals = residuals.detach().cpu().numpy().astype(fdt, copy=False)
        extra = {k: v.detach().cpu().numpy() for k, v in extra.items()}
    mask_np = mask.detach().cpu().numpy().astype(bool)
    if age is not None:
        age = age.detach().cpu().numpy() if isinstance(age, torch.Tensor) else np.asarray(age)
    bank, out = step_bank(from_state(state, xp), boxes, score, mask_np, config,
                          residuals=residuals, extra=extra, ego=ego, age=age,
                          track_action=track_action)
    return to_state(bank), _out_tensordict(out, mask_np.shape[0])
