"""Supervision targets for learning the covariance from labelled detections (public API).

What a learner needs besides the env to fit DMSTrack's per-detection covariance directly,
without the tracker (``learners/supervised.py``'s ``nll`` loss):

- :func:`detection_variances`: the learned diagonal ``d`` of residuals ``s`` by an action map
  (DMSTrack's ``d = (sqrt(diag(P0_def)) + s)^2`` or the one-to-one ``symlog``), clamped at
  ``min_variance``, of a tracker configuration (what :func:`trackenv.tracker.step` builds
  ``P0 = diag(d)`` and ``R = diag(d[:7])`` from);
- :func:`greedy_pairs`: detections paired with ground truth by the one greedy matcher of the
  package (:func:`trackenv.association.greedy_assign`, the one that pairs tracks with ground
  truth in :func:`trackenv.tracker.tracking_loss`): BEV centre distance below ``gate``, pairs by
  increasing distance, first come first served;
- :func:`detection_errors`: each detection's error against its paired ground-truth box and the
  object's true displacement to the next frame (the error of a new track's zero velocity).

Boxes are in the internal order ``(x, y, z, ry, l, w, h)`` throughout.
"""

from __future__ import annotations

import numpy as np

from trackenv import association, geometry, kalman
from trackenv.data.v2v4real import TrackTable
from trackenv.tracker import TrackerConfig

__all__ = ["BOX_DIM", "STATE_DIM", "detection_variances", "greedy_pairs", "detection_errors"]

BOX_DIM = kalman.DIM_Z  # (x, y, z, ry, l, w, h)
STATE_DIM = kalman.DIM_X  # the box and the velocity (vx, vy, vz)
_YAW = 3


def detection_variances(s, config: TrackerConfig, *, action_map: str = "dmstrack"):
    """``d (..., 10)`` of residuals ``s (..., 10)`` (numpy or torch) around
    ``config.p0_diag`` by ``action_map`` (``EnvConfig.action_map``; ``"dmstrack"``: ``d =
    (sqrt(config.p0_diag) + s)^2``), clamped to ``>= config.min_variance``: the variances the
    env's step gives the tracker (:func:`trackenv.kalman.diagonal_from_residuals`)."""
    return kalman.diagonal_from_residuals(s, config.p0_diag, min_variance=config.min_variance,
                                          residual_map=action_map)


def greedy_pairs(det_boxes: np.ndarray, det_mask: np.ndarray, gt_boxes: np.ndarray,
                 gt_mask: np.ndarray, *, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair detections ``det_boxes (B, D, 7)`` (``det_mask (B, D)``) with ground truth
    ``gt_boxes (B, G, 7)`` (``gt_mask (B, G)``) in each of ``B`` independent sets.

    Candidates are the valid pairs whose BEV centre distance is below ``gate`` (m); they are taken
    by increasing distance (ties in ``(detection, ground truth)`` order), each detection and each
    ground-truth box at most once. Returns ``(set, det, gt)`` ``(M,)`` int64, set by set in match
    order. The distance is computed in the boxes' dtype.
    """
    if not (np.isfinite(gate) and gate > 0):
        raise ValueError(f"gate must be a positive distance, got {gate}")
    dist = geometry.pairwise(geometry.center_distance_bev, np.asarray(det_boxes),
                             np.asarray(gt_boxes))
    valid = np.asarray(det_mask, bool)[:, :, None] & np.asarray(gt_mask, bool)[:, None, :]
    return association.greedy_assign(dist, valid & (dist < gate))


def _padded_labels(labels: TrackTable, first: int, frames: int):
    """``(gt (T, G, 7) float32 internal, gt_mask (T, G), gt_id (T, G))`` of a label table whose
    frames are ``first .. first + frames - 1`` (rows in file order within a frame)."""
    t = np.asarray(labels.frame, np.int64) - first
    order = np.argsort(t, kind="stable")
    counts = np.bincount(t, minlength=frames) if len(t) else np.zeros(frames, np.int64)
    rank = np.empty(len(t), np.int64)
    rank[order] = np.arange(len(t)) - np.repeat(np.cumsum(counts) - counts, counts)
    g = max(int(counts.max()) if len(t) else 0, 1)
    gt = np.zeros((frames, g, BOX_DIM), np.float32)
    gt_mask = np.zeros((frames, g), bool)
    gt_id = np.full((frames, g), -1, np.int64)
    gt[t, rank] = geometry.file_to_internal(np.asarray(labels.box3d, np.float64))
    gt_mask[t, rank] = True
    gt_id[t, rank] = labels.track_id
    return gt, gt_mask, gt_id


def detection_errors(boxes: np.ndarray, det_mask: np.ndarray, labels: TrackTable, *,
                     gate: float, first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Each detection's error against its ground truth: ``err (T, C, D, 10)`` float32 and
    ``ok (T, C, D)`` bool, for one sequence's detections ``boxes (T, C, D, 7)`` (``det_mask``)
    and its labels (every row; frame ``first`` is index 0).

    Per frame and CAV the detections are paired with the ground truth by :func:`greedy_pairs`;
    ``err[:7] = det - gt`` with the yaw difference taken after AB3DMOT's orientation correction
    (:func:`trackenv.geometry.orientation_correction` of the detection's yaw against the
    ground truth's: a box turned by pi has yaw error 0), ``err[7:]`` the object's displacement
    ``gt_{t+1}[:3] - gt_t[:3]`` (same track id) to the next frame. ``ok`` where the detection is
    paired and the object is labelled in the next frame.
    """
    boxes = np.asarray(boxes, np.float32)
    n_t, n_c, n_d, _ = boxes.shape
    gt, gt_mask, gt_id = _padded_labels(labels, first, n_t)
    box = {(int(f) - first, int(i)): b for f, i, b in zip(
        labels.frame, labels.track_id, geometry.file_to_internal(np.asarray(labels.box3d)),
        strict=True)}
    err = np.zeros((n_t, n_c, n_d, STATE_DIM), np.float32)
    ok = np.zeros((n_t, n_c, n_d), bool)
    for c in range(n_c):
        t, di, gi = greedy_pairs(boxes[:, c], np.asarray(det_mask)[:, c], gt, gt_mask, gate=gate)
        nxt = [box.get((int(a) + 1, int(i))) for a, i in zip(t, gt_id[t, gi], strict=True)]
        keep = np.array([n is not None for n in nxt], bool)
        if not keep.any():
            continue
        t, di, gi = t[keep], di[keep], gi[keep]
        det, ref = boxes[t, c, di], gt[t, gi]
        pre, obs = geometry.orientation_correction(det[:, _YAW].astype(np.float64),
                                                   ref[:, _YAW].astype(np.float64))
        e = det - ref
        e[:, _YAW] = pre - obs
        err[t, c, di, :BOX_DIM] = e
        err[t, c, di, BOX_DIM:] = np.stack([n for n in nxt if n is not None])[:, :3] - ref[:, :3]
        ok[t, c, di] = True
    return err, ok
