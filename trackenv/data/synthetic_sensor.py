"""LiDAR-like sensors of the synthetic scenarios: detections, misses, box noise, scores.

Per CAV and frame (all vectorised over frames and objects; frames and poses as in
:mod:`trackenv.data.synthetic_frames`):

- **Visibility** ``vis in [0, 1]`` of every vehicle (:mod:`trackenv.data.synthetic_visibility`).
- **Detection**: ``p = p_max / (1 + exp((r - range_half) / range_width)) * f(vis)``,
  ``f(vis) = clip((vis - vis_min) / (1 - vis_min), 0, 1)^gamma``; misses are correlated in time
  through an AR(1) latent Gaussian ``u`` per object (detected iff ``Phi(u) < p``).
- **Box noise** (in the sending CAV's frame), with ``g = (1 + r / range_scale)
  (1 + occlusion_gain (1 - vis))``: radial / tangential position std
  ``radial_ratio pos_std g`` / ``pos_std g``, ``height_std g``, ``yaw_std g``,
  ``length_std g (1 + view_gain |cos alpha|)``, ``width_std g (1 + view_gain |sin alpha|)``,
  ``dim_height_std g`` (``alpha`` the angle between the line of sight and the heading); AR(1)
  in time per object with correlation ``noise_corr``; a yaw flip by ``pi`` with probability
  ``flip_prob + flip_occlusion_gain (1 - vis)``.
- **Localisation**: CAV ``c >= 1`` sends its boxes with its estimated pose
  (:mod:`trackenv.data.synthetic_frames`).
- **False positives**: ``Poisson(fp_rate)`` random car-sized boxes per frame, and static roadside
  clutter detected with probability ``clutter_prob`` (times the range factor, AR(1) in time).
- **Scores**: ``sigmoid(score_bias + score_visibility_gain (vis - 0.5) - score_quality_gain
  log g + N(0, score_noise))`` for true objects, ``sigmoid(fp_score_bias + N(0, score_noise))``
  for false positives: box quality and confidence are correlated.
- **BEV maps** ``(2, bev_size, bev_size)`` per detection (:mod:`trackenv.data.synthetic_bev`).

The configuration (:mod:`trackenv.data.synthetic_sensor_config`), :func:`visibility` and the
frame functions are importable from here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit, ndtr

from trackenv.data.synthetic_bev import _blob_points, _face_points, _range_points, _rasterise
from trackenv.data.synthetic_frames import (
    _rotate,
    _send,
    _to_frame,
    ego_frame_boxes,
    ego_frame_velocity,
    relative_poses,
    sensor_origin,
)
from trackenv.data.synthetic_scene import SceneConfig
from trackenv.data.synthetic_sensor_config import NOISE_DIM, LocalisationConfig, SensorConfig
from trackenv.data.synthetic_traffic import _draw_sizes
from trackenv.data.synthetic_visibility import visibility
from trackenv.data.synthetic_world import World, ground_height, wrap_angle

__all__ = [
    "SensorConfig",
    "LocalisationConfig",
    "CavDetections",
    "visibility",
    "detection_probability",
    "sensor_noise_std",
    "observe",
    "ego_frame_boxes",
    "relative_poses",
    "sensor_origin",
    "ego_frame_velocity",
]


@dataclass(frozen=True)
class CavDetections:
    """Detections of one CAV over one sequence, ``N`` rows sorted by frame, then score (desc).

    ``frame (N,)``, ``box (N, 7)`` internal order in the ego frame (as sent), ``box_local (N, 7)``
    in the sending CAV's frame, ``score (N,)``, ``noise_std (N, 10)`` true noise std in the
    tracker's state order (7 box dims, then the initial velocity error), ``target (N,)`` detected
    vehicle (-1: false positive), ``visibility (N,)``, ``bev (N, 2, S, S)`` float32.
    """

    frame: np.ndarray
    box: np.ndarray
    box_local: np.ndarray
    score: np.ndarray
    noise_std: np.ndarray
    target: np.ndarray
    visibility: np.ndarray
    bev: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])


def detection_probability(sensor: SensorConfig, rng_m: np.ndarray, vis: np.ndarray) -> np.ndarray:
    """``p = p_max / (1 + exp((r - range_half) / range_width)) * f(vis)``, 0 beyond range_max."""
    f_range = expit(-(rng_m - sensor.range_half) / sensor.range_width)
    f_vis = np.clip((vis - sensor.vis_min) / (1.0 - sensor.vis_min), 0.0, 1.0) ** sensor.vis_gamma
    return np.where(rng_m <= sensor.range_max, sensor.p_max * f_range * f_vis, 0.0)


def _noise_gain(sensor: SensorConfig, rng_m: np.ndarray, vis: np.ndarray) -> np.ndarray:
    """``g = (1 + (r / range_scale)^range_power) (1 + occlusion_gain (1 - vis))``."""
    return ((1.0 + (rng_m / sensor.range_scale) ** sensor.range_power)
            * (1.0 + sensor.occlusion_gain * (1.0 - vis)))


def sensor_noise_std(sensor: SensorConfig, rng_m: np.ndarray, vis: np.ndarray,
                     cos_view: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor noise of true detections in the sending CAV's frame.

    ``rng_m, vis, cos_view (...)`` (``cos_view = cos alpha``, the line of sight against the
    heading). Returns ``sigma_radial (...)``, ``sigma_tangential (...)`` and
    ``sigma_rest (..., 5)`` for ``(y, ry, l, w, h)``; ``g = (1 + r / range_scale)
    (1 + occlusion_gain (1 - vis))``.
    """
    g = _noise_gain(sensor, rng_m, vis)
    sin_view = np.sqrt(np.maximum(0.0, 1.0 - cos_view ** 2))
    tangential = sensor.pos_std * g
    rest = np.stack([
        sensor.height_std * g,
        sensor.yaw_std * g,
        sensor.length_std * g * (1.0 + sensor.view_gain * np.abs(cos_view)),
        sensor.width_std * g * (1.0 + sensor.view_gain * sin_view),
        sensor.dim_height_std * g,
    ], axis=-1)
    return sensor.radial_ratio * tangential, tangential, rest


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], rho: float) -> np.ndarray:
    """Stationary AR(1) standard normals along axis 0: ``u_t = rho u_{t-1} + sqrt(1-rho^2) e``."""
    out = rng.standard_normal(shape)
    k = math.sqrt(1.0 - rho ** 2)
    for t in range(1, shape[0]):
        out[t] = rho * out[t - 1] + k * out[t]
    return out


def _candidates(world: World, origin: np.ndarray, exclude: int, radius: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vehicles within ``radius`` of ``origin (T, 2)`` per frame, padded, nearest first.

    Returns ``idx (T, N)``, ``valid (T, N)`` and ground ``dist (T, N)``.
    """
    dist = np.hypot(*(world.xy - origin[:, None, :]).transpose(2, 0, 1))
    ok = world.active & (dist <= radius)
    ok[:, exclude] = False
    key = np.where(ok, dist, np.inf)
    n = int(ok.sum(axis=1).max()) if ok.size else 0
    idx = np.argsort(key, axis=1, kind="stable")[:, :n]
    d = np.take_along_axis(key, idx, axis=1)
    return idx, np.isfinite(d), np.where(np.isfinite(d), d, 0.0)


@dataclass(frozen=True)
class _Sight:
    """The vehicles a CAV may see: ``N`` candidates per frame, nearest first, ``(T, N)`` each."""

    idx: np.ndarray  # vehicle index
    valid: np.ndarray  # a real candidate (within range_max, not the CAV itself)
    dist: np.ndarray  # ground distance to the sensor (m)
    frames: np.ndarray  # frame index
    bottom: np.ndarray  # ground height under the vehicle
    vis: np.ndarray  # visibility in [0, 1]


@dataclass(frozen=True)
class _TrueRows:
    """The detections of true objects, ``M`` rows (local boxes in the sending CAV's frame)."""

    frame: np.ndarray  # (M,)
    vehicle: np.ndarray  # (M,) the detected vehicle
    vis: np.ndarray  # (M,) its visibility
    local: np.ndarray  # (M, 7) the detected box
    std: np.ndarray  # (M, 7) the sensor noise std in the ego frame's axes
    vel: np.ndarray  # (M, 3) the RMS error of a zero initial velocity
    logit: np.ndarray  # (M,) the score logit before its noise
    points: tuple  # (rows (P,), ground positions (P, 2), heights (P,)) of the returns


def _sight(world: World, vehicle: int, view: tuple, sensor: SensorConfig) -> _Sight:
    """Candidates within ``range_max`` of the sensor ``view = (origin (T, 2), height (T,),
    yaw (T,))`` of ``vehicle`` and their visibility."""
    origin, origin_h, _ = view
    idx, valid, dist = _candidates(world, origin, vehicle, sensor.range_max)
    frames = np.broadcast_to(np.arange(world.num_frames)[:, None], idx.shape)
    centre = world.xy[frames, idx]
    dims = world.dims[idx]
    yaw = world.yaw[frames, idx]
    bottom = ground_height(world.grade, centre)
    vis = visibility(origin, origin_h, centre, yaw, dims, bottom, valid,
                     lateral_samples=sensor.lateral_samples,
                     height_fractions=sensor.height_fractions)
    return _Sight(idx=idx, valid=valid, dist=dist, frames=frames, bottom=bottom, vis=vis)


def _visibility_map(world: World, sight: _Sight) -> np.ndarray:
    """``vis (T, V)`` of every vehicle (0 outside ``range_max``)."""
    vis_full = np.zeros((world.num_frames, world.num_vehicles))
    vis_full[sight.frames[sight.valid], sight.idx[sight.valid]] = sight.vis[sight.valid]
    return vis_full


def _misses(rng: np.random.Generator, world: World, cav: int, sensor: SensorConfig,
            sight: _Sight) -> tuple[np.ndarray, np.ndarray, int]:
    """Which candidates CAV ``cav`` detects: ``Phi(u) < p`` with ``u`` an AR(1) latent per seen
    vehicle. Returns ``hit (T, N)``, each candidate's latent column ``col (T, N)`` and the
    number of seen vehicles."""
    idx, valid = sight.idx, sight.valid
    target_ok = valid.copy()
    ego = int(world.cav[0])
    if cav == 0 or not sensor.detect_receiver:
        target_ok &= idx != ego
    p = detection_probability(sensor, sight.dist, sight.vis)
    seen, column = np.unique(idx[valid], return_inverse=True)  # latents only for seen vehicles
    col = np.zeros(idx.shape, dtype=np.int64)
    col[valid] = column
    latent = _ar1(rng, (world.num_frames, len(seen)), sensor.miss_corr)
    hit = target_ok & (ndtr(latent[sight.frames, col]) < p)
    return hit, col, len(seen)


def _box_noise(rng: np.random.Generator, sensor: SensorConfig, true_local: np.ndarray,
               sight_line: tuple, t_vis: np.ndarray, t_dist: np.ndarray, latent_at: tuple):
    """The sensor's errors on the true local boxes ``true_local (M, 7)`` (``sight_line = (u,
    perp)``, the unit line of sight ``(M, 2)`` and its normal; ``latent_at = (frame (M,),
    column (M,), T, seen)`` indexes the AR(1) series of each seen vehicle): per-detection
    quality, AR(1) box noise, yaw flips and confusions. Returns the detected boxes, ``(sig_r,
    sig_t, sig_rest)`` and ``log kappa``."""
    tf, col_hit, t_count, n_seen = latent_at
    u, perp = sight_line
    t_yaw = true_local[:, 3]
    cos_view = u[:, 0] * np.cos(t_yaw) + u[:, 1] * np.sin(t_yaw)
    sig_r, sig_t, sig_rest = sensor_noise_std(sensor, t_dist, t_vis, cos_view)
    # per-detection box quality: std x kappa, log kappa ~ N(0, quality_spread^2), AR(1) in time
    log_kappa = sensor.quality_spread * _ar1(rng, (t_count, n_seen),
                                             sensor.quality_corr)[tf, col_hit]
    kappa = np.exp(log_kappa)
    sig_r, sig_t, sig_rest = sig_r * kappa, sig_t * kappa, sig_rest * kappa[:, None]
    noise = _ar1(rng, (t_count, n_seen, 7), sensor.noise_corr)[tf, col_hit]
    d_xz = sig_r[:, None] * noise[:, :1] * u + sig_t[:, None] * noise[:, 1:2] * perp
    det_local = true_local.copy()
    det_local[:, [0, 2]] += d_xz
    det_local[:, [1, 3, 4, 5, 6]] += sig_rest * noise[:, 2:]
    flip = rng.random(len(tf)) < sensor.flip_prob + sensor.flip_occlusion_gain * (1 - t_vis)
    # yaw confusion: a box turned by +-U(confusion_angle); its std is the mode's RMS angle
    confused = rng.random(len(tf)) < (sensor.confusion_prob
                                      + sensor.confusion_occlusion_gain * (1 - t_vis))
    lo, hi = sensor.confusion_angle
    turn = rng.uniform(lo, hi, len(tf)) * rng.choice([-1.0, 1.0], len(tf))
    det_local[:, 3] = wrap_angle(det_local[:, 3] + np.pi * flip + np.where(confused, turn, 0.0))
    confusion_rms = math.sqrt((lo * lo + lo * hi + hi * hi) / 3.0)  # E[U(lo, hi)^2]
    sig_rest[:, 1] = np.where(confused, np.hypot(sig_rest[:, 1], confusion_rms), sig_rest[:, 1])
    det_local[:, 4:] = np.maximum(det_local[:, 4:], sensor.min_dim)
    return det_local, (sig_r, sig_t, sig_rest), log_kappa


def _ego_axes_std(sig: tuple, sight_line: tuple, cav_yaw: np.ndarray) -> np.ndarray:
    """The sensor noise std ``(M, 7)`` in the ego frame's axes: the line of sight and its
    normal ``sight_line = (u, perp)`` rotated by the CAV's yaw ``cav_yaw (M,)``."""
    sig_r, sig_t, sig_rest = sig
    u, perp = sight_line
    u_e = _rotate(u, cav_yaw)
    p_e = _rotate(perp, cav_yaw)
    std_x = np.sqrt((sig_r * u_e[:, 0]) ** 2 + (sig_t * p_e[:, 0]) ** 2)
    std_z = np.sqrt((sig_r * u_e[:, 1]) ** 2 + (sig_t * p_e[:, 1]) ** 2)
    return np.column_stack([std_x, sig_rest[:, 0], std_z, sig_rest[:, 1:]])


def _true_rows(rng: np.random.Generator, world: World, sensor: SensorConfig, view: tuple,
               sight: _Sight, miss: tuple, true_pose: np.ndarray,
               velocity: np.ndarray) -> _TrueRows:
    """The detected true objects (``miss = (hit, col, seen)`` of :func:`_misses`): their true
    local boxes, the sensor's errors, scores' logits and LiDAR returns."""
    origin, origin_h, origin_yaw = view
    hit, col, n_seen = miss
    tf, tv = sight.frames[hit], sight.idx[hit]
    t_vis, t_dist = sight.vis[hit], sight.dist[hit]
    rel = _to_frame(world.xy[tf, tv], origin[tf], origin_yaw[tf])
    t_height = sight.bottom[hit] + 0.5 * world.dims[tv, 2] - origin_h[tf]
    t_yaw = wrap_angle(world.yaw[tf, tv] - origin_yaw[tf])
    true_local = np.column_stack([rel[:, 0], t_height, rel[:, 1], t_yaw, world.dims[tv]])
    u = rel / np.maximum(t_dist, 1e-6)[:, None]
    sight_line = (u, np.stack([-u[:, 1], u[:, 0]], axis=1))
    det_local, sig, log_kappa = _box_noise(rng, sensor, true_local, sight_line, t_vis, t_dist,
                                           (tf, col[hit], world.num_frames, n_seen))
    quality = np.log(_noise_gain(sensor, t_dist, t_vis)) + log_kappa
    t_logit = (sensor.score_bias + sensor.score_visibility_gain * (t_vis - 0.5)
               - sensor.score_quality_gain * quality)
    t_counts = _range_points(sensor, rng, sensor.points_at_10m * t_vis, t_dist)
    return _TrueRows(
        frame=tf, vehicle=tv, vis=t_vis, local=det_local,
        std=_ego_axes_std(sig, sight_line, true_pose[tf, 3]),
        vel=np.sqrt(velocity[tf, tv] ** 2 + sensor.velocity_floor ** 2), logit=t_logit,
        points=_face_points(rng, true_local, t_counts, sensor.point_noise),
    )


def _random_boxes(rng: np.random.Generator, world: World, scene: SceneConfig,
                  sensor: SensorConfig, view: tuple) -> tuple[np.ndarray, ...]:
    """``Poisson(fp_rate)`` car-sized false positives per frame around the sensor ``view``:
    their frames ``(F,)``, local boxes ``(F, 7)`` and ground heights ``(F,)``."""
    origin, origin_h, origin_yaw = view
    n_fp = rng.poisson(sensor.fp_rate, world.num_frames)
    ff = np.repeat(np.arange(world.num_frames), n_fp)
    r_fp = rng.uniform(*sensor.fp_range, len(ff))
    bearing = rng.uniform(-np.pi, np.pi, len(ff))
    xz_fp = np.stack([r_fp * np.cos(bearing), r_fp * np.sin(bearing)], axis=1)
    dims_fp = _draw_sizes(rng, scene.traffic.sizes[:2], len(ff))
    world_fp = origin[ff] + _rotate(xz_fp, origin_yaw[ff])
    bottom_fp = ground_height(world.grade, world_fp) - origin_h[ff]
    yaw_fp = wrap_angle(np.pi * rng.integers(0, 2, len(ff)) + rng.normal(0.0, 0.2, len(ff)))
    fp_local = np.column_stack([xz_fp[:, 0], bottom_fp + 0.5 * dims_fp[:, 2], xz_fp[:, 1],
                                yaw_fp, dims_fp])
    return ff, fp_local, bottom_fp


def _clutter(rng: np.random.Generator, world: World, sensor: SensorConfig,
             view: tuple) -> tuple[np.ndarray, ...]:
    """The static roadside clutter the sensor ``view`` detects (``clutter_prob`` times the range
    factor, AR(1) in time): frames ``(F,)``, local boxes ``(F, 7)``, ground heights ``(F,)``."""
    origin, origin_h, origin_yaw = view
    c_dist = np.hypot(*(world.clutter_xy[None, :, :] - origin[:, None, :]).transpose(2, 0, 1))
    c_latent = _ar1(rng, c_dist.shape, sensor.clutter_corr)
    c_p = sensor.clutter_prob * expit(-(c_dist - sensor.range_half) / sensor.range_width)
    c_hit = (c_dist <= sensor.range_max) & (ndtr(c_latent) < c_p)
    cf, ck = np.nonzero(c_hit)
    c_rel = _to_frame(world.clutter_xy[ck], origin[cf], origin_yaw[cf])
    c_rel = c_rel + sensor.clutter_noise * rng.standard_normal(c_rel.shape)
    c_bottom = ground_height(world.grade, world.clutter_xy[ck]) - origin_h[cf]
    c_dims = world.clutter_dims[ck]
    c_local = np.column_stack([c_rel[:, 0], c_bottom + 0.5 * c_dims[:, 2], c_rel[:, 1],
                               wrap_angle(world.clutter_yaw[ck] - origin_yaw[cf]), c_dims])
    return cf, c_local, c_bottom


def _ghosts(rng: np.random.Generator, sensor: SensorConfig, true: _TrueRows):
    """Displaced duplicates of true detections (``ghost_prob``), drawn on the same returns:
    their parent rows, local boxes, and the parents' return rows and ghost indices."""
    n_true = len(true.frame)
    parent = np.flatnonzero(rng.random(n_true) < sensor.ghost_prob)
    angle = rng.uniform(-np.pi, np.pi, len(parent))
    shift = rng.uniform(*sensor.ghost_offset, len(parent))
    g_local = true.local[parent].copy()
    g_local[:, 0] += shift * np.cos(angle)
    g_local[:, 2] += shift * np.sin(angle)
    g_local[:, 3] = wrap_angle(g_local[:, 3] + rng.normal(0.0, sensor.ghost_yaw_std, len(parent)))
    g_local[:, 4:] *= rng.uniform(0.8, 1.2, (len(parent), 3))
    g_rows = np.flatnonzero(np.isin(true.points[0], parent))
    g_index = np.searchsorted(parent, true.points[0][g_rows])
    return parent, g_local, g_rows, g_index


def _rows(rng: np.random.Generator, sensor: SensorConfig, true: _TrueRows, blobs: tuple,
          ghosts: tuple, poses: tuple) -> CavDetections:
    """All rows (true, blobs ``(frame, local, points)``, ghosts of :func:`_ghosts`): scores, BEV
    maps, boxes sent into the ego frame with the estimated pose (``poses = (true_pose,
    pose_error, pose_error_std)``), sorted by frame, then score (descending)."""
    blob_frame, blob_local, b_points = blobs
    parent, g_local, g_rows, g_index = ghosts
    true_pose, pose_error, pose_error_std = poses
    t_points = true.points
    n_true = len(true.frame)
    false_frame = np.concatenate([blob_frame, true.frame[parent]])
    false_local = np.concatenate([blob_local, g_local])
    frame = np.concatenate([true.frame, false_frame])
    local = np.concatenate([true.local, false_local])
    logit = np.concatenate([true.logit, np.full(len(blob_local), sensor.fp_score_bias),
                            true.logit[parent] + sensor.ghost_score_shift])
    score = expit(logit + sensor.score_noise * rng.standard_normal(len(frame)))
    rows = np.concatenate([t_points[0], b_points[0] + n_true,
                           g_index + n_true + len(blob_local)])
    bev = _rasterise(sensor, len(frame), rows,
                     np.concatenate([t_points[1], b_points[1], t_points[1][g_rows]]),
                     np.concatenate([t_points[2], b_points[2], t_points[2][g_rows]]), local)
    box, loc_std = _send(local, true_pose[frame], pose_error[frame], pose_error_std)
    sensor_std = np.concatenate([np.column_stack([true.std, true.vel]),
                                 np.broadcast_to(np.asarray(sensor.fp_std),
                                                 (len(false_frame), NOISE_DIM))])
    noise_std = sensor_std.copy()
    noise_std[:n_true, :7] = np.sqrt(sensor_std[:n_true, :7] ** 2 + loc_std[:n_true] ** 2)
    target = np.concatenate([true.vehicle, np.full(len(false_frame), -1)])
    vis_rows = np.concatenate([true.vis, np.zeros(len(false_frame))])

    order = np.lexsort((-score, frame))
    score = np.round(score[order], 6)
    return CavDetections(
        frame=frame[order].astype(np.int64), box=np.round(box[order], 6),
        box_local=np.round(local[order], 6), score=score, noise_std=noise_std[order],
        target=target[order].astype(np.int64), visibility=vis_rows[order], bev=bev[order],
    )


def observe(
    rng: np.random.Generator,
    world: World,
    cav: int,
    scene: SceneConfig,
    sensor: SensorConfig,
    *,
    pose_error: np.ndarray,
    pose_error_std: np.ndarray,
    true_pose: np.ndarray,
    velocity: np.ndarray,
) -> tuple[CavDetections, np.ndarray]:
    """All detections of CAV ``cav`` over the sequence.

    Args:
        rng: the random stream of this CAV.
        world: the simulated world; ``cav`` indexes ``world.cav``.
        pose_error: ``(T, 5)`` realised ``(e_x, e_y, e_z, e_yaw, e_pitch)`` of this CAV's pose in
            the ego frame (zeros for the ego); ``pose_error_std (5,)`` their stationary stds.
        true_pose: ``(T, 4)`` true pose of this CAV in the ego frame.
        velocity: ``(T, V, 3)`` ego-frame velocity of every vehicle (m / frame).

    Returns:
        The detections and ``vis (T, V)``: the visibility of every vehicle from this CAV
        (0 outside ``range_max``).
    """
    vehicle = int(world.cav[cav])
    view = sensor_origin(world, scene, vehicle)
    sight = _sight(world, vehicle, view, sensor)
    true = _true_rows(rng, world, sensor, view, sight, _misses(rng, world, cav, sensor, sight),
                      true_pose, velocity)
    ff, fp_local, bottom_fp = _random_boxes(rng, world, scene, sensor, view)
    cf, c_local, c_bottom = _clutter(rng, world, sensor, view)
    blob_local = np.concatenate([fp_local, c_local])
    blob_dist = np.hypot(blob_local[:, 0], blob_local[:, 2])
    b_counts = _range_points(sensor, rng, np.full(len(blob_local), sensor.fp_points_at_10m),
                             blob_dist)
    b_points = _blob_points(rng, blob_local, b_counts, np.concatenate([bottom_fp, c_bottom]))
    parent, g_local, g_rows, g_index = _ghosts(rng, sensor, true)
    detections = _rows(
        rng, sensor, true, (np.concatenate([ff, cf]), blob_local, b_points),
        (parent, g_local, g_rows, g_index), (true_pose, pose_error, pose_error_std))
    return detections, _visibility_map(world, sight)
