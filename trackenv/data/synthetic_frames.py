"""Frames and poses of the synthetic sensors: CAV origins, true poses, ego-frame boxes, sending.

A CAV's local frame has ``x`` forward, ``z`` to the left and ``y`` up, origin at its LiDAR
(``sensor_height`` above the ground); a box is the 7-vector ``(x, y, z, ry, l, w, h)`` (the
tracker's internal order) with ``(x, y, z)`` the geometric centre and heading
``(cos ry, sin ry)`` in the ``(x, z)`` plane: the V2V4Real files' convention (LiDAR axes with
``y`` and ``z`` swapped). A CAV pose in the receiver's frame is ``(tx, ty, tz, yaw)``: a local
point ``(x, y, z)`` is ``(c x - s z + tx, y + ty, s x + c z + tz)`` and a local yaw ``a`` is
``a + yaw`` there (``c, s = cos yaw, sin yaw``).

Localisation: CAV ``c >= 1`` brings its boxes into the ego frame with its estimated pose, the
true pose plus an AR(1) error ``(e_x, e_y, e_z, e_yaw, e_pitch)``; ego-frame centres move by
``e_t + e_yaw * perp(p - t)`` and ``e_pitch * x_local`` vertically, yaws by ``e_yaw``.
"""

from __future__ import annotations

import numpy as np

from trackenv.data.synthetic_scene import SceneConfig
from trackenv.data.synthetic_world import World, ground_height, wrap_angle

__all__ = ["relative_poses", "sensor_origin", "ego_frame_boxes", "ego_frame_velocity"]


def _to_frame(xy: np.ndarray, origin: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``xy (..., 2)`` world points in the frame at ``origin (..., 2)`` heading ``yaw (...)``:
    ``(forward, left) = R(-yaw) (xy - origin)``."""
    d = xy - origin
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def _rotate(xz: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``R(yaw) xz`` for ``xz (..., 2)``: ``(c x - s z, s x + c z)``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xz[..., 0] - s * xz[..., 1], s * xz[..., 0] + c * xz[..., 1]], axis=-1)


def sensor_origin(world: World, scene: SceneConfig, vehicle: int) -> tuple[np.ndarray, np.ndarray,
                                                                            np.ndarray]:
    """LiDAR ground position ``(T, 2)``, height ``(T,)`` and yaw ``(T,)`` of ``vehicle``."""
    xy = world.xy[:, vehicle]
    return xy, ground_height(world.grade, xy) + scene.sensor_height, world.yaw[:, vehicle]


def relative_poses(world: World, scene: SceneConfig) -> np.ndarray:
    """True pose ``(C, T, 4)`` ``(tx, ty, tz, yaw)`` of every CAV in the ego's frame."""
    e_xy, e_h, e_yaw = sensor_origin(world, scene, int(world.cav[0]))
    out = np.zeros((len(world.cav), world.num_frames, 4))
    for c, v in enumerate(world.cav):
        xy, h, yaw = sensor_origin(world, scene, int(v))
        fl = _to_frame(xy, e_xy, e_yaw)
        out[c] = np.stack([fl[:, 0], h - e_h, fl[:, 1], wrap_angle(yaw - e_yaw)], axis=-1)
    return out


def ego_frame_boxes(world: World, scene: SceneConfig) -> np.ndarray:
    """True boxes ``(T, V, 7)`` of every vehicle in the ego's frame, internal order."""
    e_xy, e_h, e_yaw = sensor_origin(world, scene, int(world.cav[0]))
    fl = _to_frame(world.xy, e_xy[:, None, :], e_yaw[:, None])
    dims = np.broadcast_to(world.dims, world.xy.shape[:2] + (3,))
    centre_h = ground_height(world.grade, world.xy) + 0.5 * dims[..., 2] - e_h[:, None]
    ry = wrap_angle(world.yaw - e_yaw[:, None])
    return np.concatenate([fl[..., :1], centre_h[..., None], fl[..., 1:], ry[..., None], dims],
                          axis=-1)


def ego_frame_velocity(boxes: np.ndarray) -> np.ndarray:
    """Per-frame displacement ``(T, V, 3)`` of ``boxes (T, V, 7)`` centres (backward difference,
    forward at frame 0): the tracker's velocity state."""
    if boxes.shape[0] < 2:
        return np.zeros(boxes.shape[:2] + (3,))
    d = np.diff(boxes[..., :3], axis=0)
    return np.concatenate([d[:1], d], axis=0)


def _send(local: np.ndarray, pose: np.ndarray, error: np.ndarray, error_std: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Local boxes ``(N, 7)`` into the ego frame with the estimated pose (true ``pose (N, 4)``
    plus ``error (N, 5)``); returns the boxes and the localisation std ``(N, 7)``."""
    yaw = pose[:, 3] + error[:, 3]
    xz = _rotate(local[:, [0, 2]], yaw) + pose[:, [0, 2]] + error[:, [0, 2]]
    y = local[:, 1] + pose[:, 1] + error[:, 1] + error[:, 4] * local[:, 0]
    box = np.column_stack([xz[:, 0], y, xz[:, 1], wrap_angle(local[:, 3] + yaw), local[:, 4:]])
    arm = _rotate(local[:, [0, 2]], pose[:, 3])  # CAV -> object in ego axes
    x_std, h_std, z_std, yaw_std, pitch_std = error_std
    std = np.zeros((len(local), 7))
    # p_est - p = e_t + e_yaw perp(arm): var_x = s_x^2 + (s_yaw arm_z)^2, var_z likewise
    std[:, 0] = np.sqrt(x_std ** 2 + (yaw_std * arm[:, 1]) ** 2)
    std[:, 1] = np.sqrt(h_std ** 2 + (pitch_std * local[:, 0]) ** 2)
    std[:, 2] = np.sqrt(z_std ** 2 + (yaw_std * arm[:, 0]) ** 2)
    std[:, 3] = yaw_std
    return box, std
