"""The frame step of the track bank: predict, per CAV associate / update / birth, output, deaths.

:func:`step_frame` is the tracker's one frame, as plain control flow over the bank's methods
(:class:`~trackenv.tracker.bank.TrackBank`): on numpy arrays (inference: compiled loops, low
per-operation overhead) or torch tensors (gradients); both do the same IEEE operations in the
same order, so they give identical numbers. Its keyword form on a TensorDict state,
:func:`trackenv.tracker.step`, is in :mod:`trackenv.tracker.api`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from trackenv import association, kalman
from trackenv.backend import backend_for
from trackenv.tracker import confidence, detection_nms, two_stage
from trackenv.tracker import track_decisions as decisions
from trackenv.tracker.bank import TrackBank
from trackenv.tracker.motion_models import ground_velocity
from trackenv.tracker.step_inputs import CavDetections, FilterConstants, FrameInputs
from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["step_frame"]

_CARRY = "_track_action_"  # prefix of the decisions carried through compaction in ``extra``


@dataclass(frozen=True)
class _Record:
    """What the step records per detection (written CAV by CAV)."""

    det_track: np.ndarray
    """``(B, C, D)`` the slot each detection updated or created, -1 none"""
    det_born: np.ndarray
    """``(B, C, D)`` whether it created a track"""
    may_birth: np.ndarray | None = None
    """``(B, C, D)`` the detections the detection NMS lets start a track (None: all)"""


def step_frame(bank: TrackBank, frame: FrameInputs, config: TrackerConfig,
               track_action=None) -> tuple[TrackBank, dict]:
    """One frame (:func:`trackenv.tracker.step` describes the rule and ``out``): the life-cycle
    decisions ``track_action`` (None, or :mod:`trackenv.tracker.track_decisions`' mapping over
    the bank's slots) first; ``frame_count += 1``, predict every track (and decay their
    confidence, :mod:`trackenv.tracker.confidence`), move them by the ego motion; for CAV
    ``0 .. C-1`` in order, one age at a time (the oldest first), one association stage at a
    time (:mod:`trackenv.tracker.two_stage`): associate, update; then birth; then the output
    rule and the deaths (:mod:`trackenv.tracker.immortal`). The detection NMS
    (:mod:`trackenv.tracker.detection_nms`) first thins the frame. Returns ``(bank, out)``."""
    xp = bank.xp
    consts = FilterConstants.of(config, xp)
    may_birth = None
    if config.detection_nms > 0:  # NMS of the frame's detections, within / across CAVs
        mask, may_birth = detection_nms.apply(xp.numpy(frame.boxes), xp.numpy(frame.score),
                                              frame.mask, config)
        frame = dataclasses.replace(frame, mask=mask)
    bank = bank.with_extra(frame.extra)
    action = decisions.bank_action(track_action, xp.numpy(bank.alive))
    if action is not None and action["terminate"].any():  # before association: never matched
        bank = bank.terminated(action["terminate"])
    need = frame.mask.sum((1, 2))
    if (xp.numpy(bank.slot_end) + need > bank.capacity).any():
        bank, action = _room_for(bank, need, config, action)
    covariances = _covariance_diagonals(frame, config)
    bank = bank.predict(consts)
    if confidence.decays(config.score_decay, config.score_decay_step):  # c <- f c - d
        bank = bank.decayed(config.score_decay, config.score_decay_step)
    if frame.ego is not None:  # ego-motion compensation: the tracks into the receiver's frame
        bank = bank.moved(frame.ego, consts)
    record = _Record(np.full(frame.mask.shape, -1, dtype=np.int64),
                     np.zeros(frame.mask.shape, dtype=bool), may_birth)
    for c in range(frame.mask.shape[1]):
        if not frame.mask[:, c].any():
            continue
        dets = _cav_detections(frame, covariances, c, consts)
        ages = None if frame.age is None else frame.age[:, c]
        for lag, mask_c in _lag_groups(frame.mask[:, c], ages):
            bank = _cav_pass(bank, dets, lag, mask_c, consts, record)
    out = bank.output(config, action)
    out["det_track"], out["det_born"] = record.det_track, record.det_born
    return bank.deaths(config), out


def _room_for(bank: TrackBank, need: np.ndarray, config: TrackerConfig, action: dict | None):
    """:meth:`~trackenv.tracker.bank.TrackBank.compact` with the decisions ``action`` moved
    along with their tracks (compacted and grown as the slots) and cleared at the dead slots,
    where this frame's births go (a terminated track's decisions do not pass to the track born
    in its slot); returns ``(bank, action)``."""
    if action is None:
        return bank.compact(need, config), None
    xp = bank.xp
    carried = {_CARRY + k: xp.asarray(v) for k, v in action.items()}
    bank = bank.replace(extra={**bank.extra, **carried}).compact(need, config)
    extra = dict(bank.extra)
    alive = xp.numpy(bank.alive)  # the dead (the terminated too) sit behind: births go there
    action = {k: np.where(alive, xp.numpy(extra.pop(_CARRY + k)), np.zeros((), v.dtype))
              for k, v in action.items()}
    return bank.replace(extra=extra), action


def _covariance_diagonals(frame: FrameInputs, config: TrackerConfig):
    """``(p0_det (B, C, D, 10), r_det (B, C, D, 7))`` from the residuals (None: constants)."""
    residuals = frame.residuals
    if residuals is None:
        return None, None
    xp = backend_for(residuals)
    bad = ~np.isfinite(xp.numpy(residuals)) & frame.mask[..., None]
    if bad.any():
        b, c, d, k = np.argwhere(bad)[0]
        raise ValueError(
            f"covariance residuals must be finite: environment {b}, CAV {c}, detection {d},"
            f" component {k} is {xp.numpy(residuals)[b, c, d, k]}"
        )
    return kalman.diagonals_from_residuals(residuals, config.p0_diag, config.r_diag,
                                           min_variance=config.min_variance,
                                           residual_map=frame.residual_map)


def _cav_detections(frame: FrameInputs, covariances, c: int, consts: FilterConstants):
    """CAV ``c``'s detections of ``frame`` (``covariances``: :func:`_covariance_diagonals`;
    None: the config's diagonals, broadcast to ``(B, D, n)``)."""
    shape = (frame.mask.shape[0], frame.mask.shape[2])
    p0_det, r_det = covariances
    return CavDetections(
        boxes=frame.boxes[:, c], score=frame.score[:, c],
        r=consts.broadcast("r", shape) if r_det is None else r_det[:, c],
        p0=consts.broadcast("p0", shape) if p0_det is None else p0_det[:, c],
        extra={k: v[:, c] for k, v in frame.extra.items()}, cav=c)


def _lag_groups(mask_c: np.ndarray, age_c):
    """``(lag, mask)`` passes over one CAV's detections ``mask_c (B, D)``: one per distinct age
    ``age_c (B, D)`` (None: all fresh), the oldest first."""
    if age_c is None:
        return [(0, mask_c)]
    lags = np.unique(age_c[mask_c])[::-1]
    return [(int(k), mask_c & (age_c == k)) for k in lags]


def _cav_pass(bank: TrackBank, dets: CavDetections, lag: int, mask_c: np.ndarray,
              consts: FilterConstants, record: _Record) -> TrackBank:
    """Associate and update for the detections ``mask_c (B, D)`` of one CAV and one age
    ``lag``, stage by stage (:func:`trackenv.tracker.two_stage.stages`; one stage by default),
    then birth from the birth stage's unmatched detections (delayed detections: associated
    against the tracks retrodicted to their capture, updating with
    :meth:`~trackenv.tracker.bank.CavDetections.delayed`, born where seen)."""
    c, config, xp = dets.cav, consts.config, bank.xp
    tracks = xp.numpy(bank.alive)
    stages = two_stage.stages(xp.numpy(dets.score), mask_c, config.two_stage_score,
                              config.threshold, config.two_stage_threshold)
    for i, stage in enumerate(stages):
        matching = _associate(bank, dets, lag, stage, tracks, consts)
        record.det_track[:, c] = np.where(stage.mask, matching.det_to_trk,
                                          record.det_track[:, c])
        fused = dets.delayed(bank, matching.det_to_trk, lag, consts) if lag else dets
        bank = bank.update(matching.trk_to_det, fused, consts)
        if i + 1 < len(stages):  # the next stage: the tracks this one left unmatched
            tracks = two_stage.unmatched_tracks(tracks, matching.trk_to_det)
        if stage.births:
            born_of, born_mask = matching, stage.mask
    may_birth = None if record.may_birth is None else record.may_birth[:, c]
    env, det = _birth_candidates(bank, dets, born_of, config, may_birth)
    if len(env):
        bank, slot = bank.birth(env, det, dets, consts)
        record.det_track[env, c, det] = slot
    record.det_born[:, c] |= born_mask & (record.det_track[:, c] >= 0) & \
        (born_of.det_to_trk < 0)
    return bank


def _associate(bank: TrackBank, dets: CavDetections, lag: int, stage: two_stage.Stage,
               tracks: np.ndarray, consts: FilterConstants) -> association.BatchMatching:
    """The stage's detections ``stage.mask (B, D)`` against the tracks ``tracks (B, K)`` as they
    stand, retrodicted by ``lag`` frames (positions ``x - lag v``) for detections that old, at
    the stage's threshold (:func:`trackenv.association.associate`)."""
    xp, config = bank.xp, consts.config
    x_np, pc_np = xp.numpy(bank.x), xp.numpy(bank.Pc)
    trk = x_np[..., :kalman.DIM_Z]
    if lag:
        vel = ground_velocity(x_np, pc_np, consts.model, consts.mc)[0]  # (B, K, 3)
        trk = np.concatenate([trk[..., :kalman.N_VEL] - lag * vel, trk[..., kalman.N_VEL:]], -1)
    trk_var = det_var = None
    if config.metric == "mahalanobis":  # the box's variances: P's diagonal
        trk_var = (pc_np[..., :kalman.DIM_Z] if pc_np.ndim == 3 else
                   np.diagonal(pc_np, axis1=-2, axis2=-1)[..., :kalman.DIM_Z])
        det_var = xp.numpy(dets.r)
    return association.associate(
        xp.numpy(dets.boxes), stage.mask, trk, tracks,
        metric=config.metric, threshold=stage.threshold, algorithm=config.algorithm,
        det_var=det_var, trk_var=trk_var,
        affinity_dtype=np.float32 if config.affinity_dtype == "float32" else np.float64,
    )


def _birth_candidates(bank: TrackBank, dets: CavDetections, matching, config: TrackerConfig,
                      may_birth: np.ndarray | None = None):
    """``(env, det)`` of the unmatched detections that may create a track, in birth order:
    score at least ``birth_score`` (0: no threshold; a negative one applies to signed scores),
    ``birth_gap`` away from every live track, not suppressed by the detection NMS
    (``may_birth (B, D)``, None: all may)."""
    env, det = matching.birth_order()
    if not len(env):
        return env, det
    if config.birth_score != 0 or config.birth_gap > 0:
        xp = bank.xp
        keep = xp.numpy(dets.score)[env, det] >= config.birth_score
        if config.birth_gap > 0:
            det_xz = xp.numpy(dets.boxes)[env, det][:, [0, 2]]
            keep &= _far_from_tracks(bank, env, det_xz, config.birth_gap)
        env, det = env[keep], det[keep]
    if may_birth is not None:
        keep = may_birth[env, det]
        env, det = env[keep], det[keep]
    return env, det


def _far_from_tracks(bank: TrackBank, env, det_xz, gap: float) -> np.ndarray:
    """``(M,)`` whether each candidate's ground-plane centre ``det_xz (M, 2)`` is at least
    ``gap`` from every live track of its environment ``env (M,)``."""
    x, alive = bank.xp.numpy(bank.x), bank.xp.numpy(bank.alive)
    d2 = ((x[env][..., [0, 2]] - det_xz[:, None]) ** 2).sum(-1)  # (M, K)
    return ~(alive[env] & (d2 < gap * gap)).any(1)
