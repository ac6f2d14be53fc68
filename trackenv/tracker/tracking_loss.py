"""The tracking loss and its per-track terms: the env's reward and the supervised loss.

One pairing of ground truth with the live tracks of a state or a step output (greedy by BEV
centre distance, :func:`trackenv.association.greedy_assign`, within ``gate`` metres) gives
DMSTrack's regression loss (:func:`tracking_loss`) and each track's term (:func:`track_terms`).

Both run on torch (a TensorDict or dict of tensors: differentiable) or on numpy (a dict of
arrays, :func:`trackenv.tracker.step_bank`'s output: the env's inference path), with the same
formulas and the same bits in float64 (the pairing and the errors in a compiled form beside
their array form, :meth:`trackenv.backend.Backend.form`; the norm through torch's kernel on
both; in float32 see :func:`_candidates_arrays`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

from trackenv import association, geometry, kalman
from trackenv.backend import backend_for, to_numpy
from trackenv.geometry import orientation_correction_scalar, wrap_angle_scalar

if TYPE_CHECKING:
    from tensordict import TensorDict

__all__ = ["tracking_loss", "track_terms", "TRACK_TERMS"]

TRACK_TERMS = ("error", "iou")
_YAW = 3
# (pi, 2 pi, pi / 2, 3 pi / 2) in each float dtype: the compiled path's angle constants
_ANGLES = {dt: np.array([geometry.PI, geometry.TWO_PI, geometry.HALF_PI, geometry.THREE_HALF_PI],
                        dtype=dt) for dt in (np.float32, np.float64)}


def live_boxes(state_or_out: TensorDict):
    """``(box (B, K, 7), live (B, K))`` of a state (its live tracks) or a step output (the
    tracks alive before that frame's deaths)."""
    if "box" in state_or_out.keys():
        return state_or_out["box"], state_or_out["alive"]
    return state_or_out["x"][..., :kalman.DIM_Z], state_or_out["alive"]


def _pairs(state_or_out: TensorDict, gt_boxes, gt_mask, gate: float):
    """The pairs of :func:`tracking_loss`: ``(ground truth (P, 7), track box (P, 7), env (P,),
    track slot (P,))``, the boxes in the backend of the tracks (torch or numpy), the indices
    numpy."""
    if not (math.isfinite(gate) and gate > 0):
        raise ValueError(f"gate must be a positive distance ({gate})")
    box, live = live_boxes(state_or_out)
    xp = backend_for(box)
    gt_boxes = xp.asarray(gt_boxes, box.dtype)
    dist, valid, gt_index, trk_index = xp.form(_candidates_compiled, _candidates_arrays)(
        gt_boxes, np.asarray(to_numpy(gt_mask), dtype=bool), box, xp.numpy(live), gate)
    env, i, j = association.greedy_assign(dist, valid)
    gi, ti = gt_index[env, i], trk_index[env, j]
    env_x = xp.asarray(env)
    return gt_boxes[env_x, xp.asarray(gi)], box[env_x, xp.asarray(ti)], env, ti


def _candidates_compiled(gt, gt_mask, box, live, gate: float):
    """The candidate pairs of :func:`_pairs` (compiled form, :func:`_gated_distances`)."""
    return _gated_distances(gt, gt_mask, box, live, box.dtype.type(gate))


def _candidates_arrays(gt, gt_mask, box, live, gate: float):
    """The candidate pairs of :func:`_pairs` (array form, without gradients): ``dist, valid
    (B, G, K)`` over all ground truth ``gt_index (B, G)`` and slots ``trk_index (B, K)``, the
    distance :func:`trackenv.geometry.center_distance_bev` in the boxes' dtype. (The compiled
    form rounds the float32 distances differently: at a tie of two float32 distances the two
    forms may pair, or add the pairs, in another order.)"""
    dist = to_numpy(geometry.pairwise(geometry.center_distance_bev, gt.detach(), box.detach()))
    valid = gt_mask[:, :, None] & live[:, None, :] & (dist < gate)
    batch, n_gt, n_trk = dist.shape
    return (dist, valid, np.broadcast_to(np.arange(n_gt), (batch, n_gt)),
            np.broadcast_to(np.arange(n_trk), (batch, n_trk)))


@numba.njit(cache=True, nogil=True)
def _gated_distances(gt, gt_mask, box, live, gate):
    """The candidate pairs of :func:`_pairs` in a compact dense form: ``dist, valid (B, G', K')``
    over each environment's real ground truth ``gt_index (B, G')`` and live tracks
    ``trk_index (B, K')`` (in their order; ``G'``, ``K'`` the most of any environment): the
    BEV centre distance (:func:`trackenv.geometry.center_distance_bev` compiled) and whether it
    is below ``gate`` (in the boxes' dtype)."""
    batch = gt.shape[0]
    n_gt, n_trk = gt_mask.sum(1), live.sum(1)
    gt_index = np.zeros((batch, max(n_gt.max(), 1)), np.int64)
    trk_index = np.zeros((batch, max(n_trk.max(), 1)), np.int64)
    for b in range(batch):
        gt_index[b, :n_gt[b]] = np.flatnonzero(gt_mask[b])
        trk_index[b, :n_trk[b]] = np.flatnonzero(live[b])
    dist = np.zeros(gt_index.shape + trk_index.shape[1:], np.float64)
    valid = np.zeros(dist.shape, np.bool_)
    for b in range(batch):
        for i in range(n_gt[b]):
            g = gt_index[b, i]
            for j in range(n_trk[b]):
                k = trk_index[b, j]
                dx, dz = gt[b, g, 0] - box[b, k, 0], gt[b, g, 2] - box[b, k, 2]
                d = np.sqrt(dx * dx + dz * dz)
                dist[b, i, j], valid[b, i, j] = d, d < gate
    return dist, valid, gt_index, trk_index


def _errors(gt, trk):
    """``|| gt - track ||_2 (P,)`` of paired boxes, the ground truth's yaw orientation-corrected
    against the track's wrapped yaw (the norm through torch's kernel on both backends)."""
    xp = backend_for(trk)
    return xp.vector_norm(xp.form(_diff_compiled, _diff_arrays)(gt, trk))


def _diff_arrays(gt, trk):
    """The differences ``(P, 7)`` of :func:`_errors` (array form)."""
    xp = backend_for(trk)
    obs = geometry.wrap_angle(trk[..., _YAW])
    pre, _ = geometry.orientation_correction(gt[..., _YAW], obs)
    return (xp.cat([gt[..., :_YAW], pre[..., None], gt[..., _YAW + 1:]])
            - xp.cat([trk[..., :_YAW], obs[..., None], trk[..., _YAW + 1:]]))


def _diff_compiled(gt, trk):
    """The differences ``(P, 7)`` of :func:`_errors` (compiled form, :func:`_diff_kernel`)."""
    return _diff_kernel(gt, trk, _ANGLES[trk.dtype.type])


@numba.njit(cache=True, nogil=True)
def _diff_kernel(gt, trk, angles):
    """The differences ``(P, 7)`` of :func:`_errors`, pair by pair: its formulas compiled
    (:func:`trackenv.geometry.orientation_correction_scalar`; ``angles`` in the boxes' dtype)."""
    diff = np.empty_like(trk)
    for p in range(trk.shape[0]):
        obs = wrap_angle_scalar(trk[p, _YAW], angles[0], angles[1])
        pre, _ = orientation_correction_scalar(gt[p, _YAW], obs, angles)
        for j in range(trk.shape[1]):
            diff[p, j] = gt[p, j] - trk[p, j]
        diff[p, _YAW] = pre - obs
    return diff


def _sums(env: np.ndarray, per_pair, batch: int):
    """``(sum (B,), pairs (B,) int64)`` of per-pair values over each environment (added in
    pair order on both backends)."""
    xp = backend_for(per_pair)
    count = xp.asarray(np.bincount(env, minlength=batch).astype(np.int64))
    return xp.segment_sum(per_pair, env, batch), count


def tracking_loss(state_or_out: TensorDict, gt_boxes, gt_mask, *, gate: float = 4.0):
    """DMSTrack's regression loss of one frame; returns ``(sum (B,), pairs (B,) int64)``.

    Ground-truth boxes ``gt_boxes (B, G, 7)`` (internal order, ``gt_mask (B, G)``) are matched
    greedily to the live tracks by BEV centre distance (without gradients); each pair closer
    than ``gate`` metres adds ``|| gt - track ||_2`` over the 7-vector, the ground truth's yaw
    orientation-corrected against the track's wrapped yaw (as DMSTrack does). The default gate
    is 4 m, the value of the released DMSTrack code that produced its published numbers and
    checkpoint (the paper's text says 2 m). Divide the sum over a sub-sequence by its pairs.
    """
    gt, trk, env, _ = _pairs(state_or_out, gt_boxes, gt_mask, gate)
    return _sums(env, _errors(gt, trk), state_or_out["alive"].shape[0])


def track_terms(state_or_out: TensorDict, gt_boxes, gt_mask, *, gate: float = 4.0,
                measure: str = "error"):
    """:func:`tracking_loss` and each live track's term, from one pairing.

    Returns ``(sum (B,), pairs (B,), term (B, K), paired (B, K) bool)``: the loss's two values,
    and for each track paired with ground truth its ``|| gt - track ||_2`` (``measure
    "error"``; ``term.sum(1)`` is the sum) or its 3D IoU with that ground truth (``"iou"``, no
    gradient); 0 where not ``paired`` (no ground truth within ``gate``, or not live).
    """
    if measure not in TRACK_TERMS:
        raise ValueError(f"measure must be one of {TRACK_TERMS}, got {measure!r}")
    gt, trk, env, ti = _pairs(state_or_out, gt_boxes, gt_mask, gate)
    error = _errors(gt, trk)
    total, count = _sums(env, error, state_or_out["alive"].shape[0])
    xp, shape = backend_for(error), tuple(state_or_out["alive"].shape)
    if measure == "iou":  # no gradient
        trk_np = xp.numpy(trk)
        term = xp.asarray(geometry.iou_3d(xp.numpy(gt), trk_np).astype(trk_np.dtype))
    else:
        term = error
    per_track = xp.scatter(shape, term.dtype, (env, ti), term)
    paired = xp.scatter(shape, xp.bool_, (env, ti), True)
    return total, count, per_track, paired
