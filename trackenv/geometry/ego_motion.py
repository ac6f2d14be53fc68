"""Ego-motion compensation: the track bank moved into the receiver's new frame before association.

AB3DMOT (``AB3DMOT.ego_motion_compensation``) moves every predicted track from the previous
frame's ego coordinates into the current frame's with the relative receiver pose between the
two frames, right after the prediction and before the association; trackenv does the same
(:func:`trackenv.tracker.step` with ``ego=``, applied once, right after predict).

Poses and motions live in the axes of the box files, ``y`` vertical, ``(x, z)`` the ground
plane. A receiver pose ``(x, y, z, yaw)`` places a point ``p`` of that frame's boxes at
``Rot(h yaw) p + (x, y, z)`` in the world, ``Rot(a)`` the rotation of the ground plane
``(x, z) -> (c x - s z, s x + c z)`` about ``y``, and turns a box's yaw ``ry`` into
``ry + yaw``. The heading sign ``h`` (:data:`HEADING`) says how ``ry`` turns a box in its file's
axes:

- ``kitti`` (``h = -1``): KITTI camera boxes, heading ``(cos ry, -sin ry)`` in ``(x, z)``,
  ``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``;
- ``v2v4real`` (``h = +1``): the V2V4Real files and ``trackenv synth`` (LiDAR axes with ``y``
  and ``z`` swapped), heading ``(cos ry, sin ry)``; this is the pose convention of
  :mod:`trackenv.data.synthetic` and :mod:`trackenv.envs.functional`.

A relative motion ``(tx, ty, tz, rot, dyaw)`` (:func:`relative_motion`) maps a track state from
the previous frame into the current one: ``(x, z) <- Rot(rot) (x, z) + (tx, tz)``,
``y <- y + ty``, ``ry <- wrap(ry + dyaw)``, the ground-plane velocity ``(vx, vz) <- Rot(rot)
(vx, vz)``; sizes, ``vy`` and the covariance are kept. AB3DMOT moves only the position
``(x, y, z)``; turning the yaw and the velocity with the receiver keeps a world-fixed or
world-straight track consistent under a turning receiver. The covariance is left as it is
(as AB3DMOT does): with the constant ``R``, ``Q`` and ``P0`` the ``x`` and ``z`` blocks are
equal, so a rotation about ``y`` leaves it unchanged.

A zero motion (frame 0, identical poses) leaves every track bit for bit as it is; a motion
without a turn (``dyaw = 0``) leaves every yaw bit for bit as it is (the sign of ``-0`` too).
"""

from __future__ import annotations

import numpy as np

from trackenv.backend import backend_for, to_numpy
from trackenv.geometry.boxes import wrap_angle

__all__ = ["HEADING", "MOTION_DIM", "relative_motion", "move_states"]

HEADING = {"kitti": -1.0, "v2v4real": 1.0}
MOTION_DIM = 5  # (tx, ty, tz, rot, dyaw)


def _heading(axes: str) -> float:
    if axes not in HEADING:
        raise ValueError(f"axes must be one of {sorted(HEADING)} ({axes!r})")
    return HEADING[axes]


def relative_motion(poses: np.ndarray, axes: str) -> np.ndarray:
    """Per-frame motion ``(T, 5)`` from receiver poses ``(T, 4)`` ``(x, y, z, yaw)``: row ``t``
    moves frame ``t - 1``'s coordinates into frame ``t``'s; row 0 is zero.

    With ``a = t - 1``, ``b = t``: ``p_b = Rot(-h yaw_b) (Rot(h yaw_a) p_a + t_a - t_b)``, so
    ``dyaw = yaw_a - yaw_b``, ``rot = h dyaw``, ``(tx, tz) = Rot(-h yaw_b) (t_a - t_b)``,
    ``ty = y_a - y_b``.
    """
    h = _heading(axes)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 4:
        raise ValueError(f"poses must be (T, 4) (x, y, z, yaw), got shape {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError("poses must be finite")
    out = np.zeros((len(poses), MOTION_DIM))
    a, b = poses[:-1], poses[1:]
    d = a[:, :3] - b[:, :3]
    c, s = np.cos(-h * b[:, 3]), np.sin(-h * b[:, 3])
    dyaw = a[:, 3] - b[:, 3]
    out[1:] = np.stack([c * d[:, 0] - s * d[:, 2], d[:, 1], s * d[:, 0] + c * d[:, 2],
                        h * dyaw, dyaw], axis=-1)
    return out


def move_states(x, alive, ego, pairs=((7, 9),)):
    """Track states ``x (B, K, n)`` ``(x, y, z, ry, l, w, h, ...)`` moved by the motions ``ego
    (B, 5)`` (see the module docstring); only live slots (``alive (B, K)``) of environments with
    a non-zero motion change. ``pairs``: the columns ``(x-like, z-like)`` that turn with the
    ground plane (default: constant velocity's ``(vx, vz)``; a motion model with acceleration
    adds ``(ax, az)``, one moving along its yaw has none). Numpy or torch (differentiable in
    ``x``); both do the same IEEE operations in ``x``'s dtype (``cos``, ``sin`` taken once in
    float64 numpy)."""
    xp = backend_for(x)
    motion = to_numpy(ego).astype(np.float64)
    if motion.shape != (x.shape[0], MOTION_DIM) or not np.isfinite(motion).all():
        raise ValueError(f"ego motion must be finite with shape ({x.shape[0]}, {MOTION_DIM}),"
                         f" got {motion.shape}")
    cols = np.stack([np.cos(motion[:, 3]), np.sin(motion[:, 3]), motion[:, 0], motion[:, 1],
                     motion[:, 2], motion[:, 4]], axis=-1)
    moving = (motion != 0).any(-1)[:, None]
    cols = xp.asarray(cols, x.dtype)
    keep = (alive & xp.asarray(moving))[..., None]
    c, s, tx, ty, tz, dyaw = (cols[:, i, None] for i in range(6))  # (B, 1) each
    out = [x[..., i] for i in range(x.shape[-1])]
    px, pz = out[0], out[2]
    out[0], out[1], out[2] = c * px - s * pz + tx, out[1] + ty, s * px + c * pz + tz  # Rot p + t
    # ry <- wrap(ry + dyaw) only where the yaw turns: -0 + 0 would drop the sign of a heading of
    # -0, which AB3DMOT (turning no yaw) writes as -0.000000
    out[3] = xp.where(dyaw == 0, x[..., 3], wrap_angle(x[..., 3] + dyaw))
    for i, j in pairs:  # v <- Rot v
        vx, vz = out[i], out[j]
        out[i], out[j] = c * vx - s * vz, s * vx + c * vz
    return xp.where(keep, xp.stack(out, -1), x)
