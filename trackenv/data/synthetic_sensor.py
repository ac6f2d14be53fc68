"""LiDAR-like sensors of the synthetic scenarios: visibility, detections, box noise, BEV maps.

Frames and conventions. A CAV's local frame has ``x`` forward, ``z`` to the left and ``y`` up,
origin at its LiDAR (``sensor_height`` above the ground); a box is the 7-vector
``(x, y, z, ry, l, w, h)`` (the tracker's internal order) with ``(x, y, z)`` the geometric centre
and heading ``(cos ry, sin ry)`` in the ``(x, z)`` plane: the V2V4Real files' convention (LiDAR
axes with ``y`` and ``z`` swapped). A CAV pose in the receiver's frame is ``(tx, ty, tz, yaw)``:
a local point ``(x, y, z)`` is ``(c x - s z + tx, y + ty, s x + c z + tz)`` and a local yaw
``a`` is ``a + yaw`` there (``c, s = cos yaw, sin yaw``).

Per CAV and frame (all vectorised over frames and objects):

- **Visibility** ``vis in [0, 1]``: the fraction of ``lateral_samples x len(height_fractions)``
  points spread across the target's silhouette that a ray from the LiDAR reaches without
  passing through another vehicle's box (bird's-eye slab test, with the ray's height at the
  occluder compared to the occluder's roof).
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
- **Localisation**: CAV ``c >= 1`` brings its boxes into the ego frame with its estimated pose,
  the true pose plus an AR(1) error ``(e_x, e_y, e_z, e_yaw, e_pitch)``; ego-frame centres move
  by ``e_t + e_yaw * perp(p - t)`` and ``e_pitch * x_local`` vertically, yaws by ``e_yaw``.
- **False positives**: ``Poisson(fp_rate)`` random car-sized boxes per frame, and static roadside
  clutter detected with probability ``clutter_prob`` (times the range factor, AR(1) in time).
- **Scores**: ``sigmoid(score_bias + score_visibility_gain (vis - 0.5) - score_quality_gain
  log g + N(0, score_noise))`` for true objects, ``sigmoid(fp_score_bias + N(0, score_noise))``
  for false positives: box quality and confidence are correlated.
- **BEV maps** ``(2, bev_size, bev_size)`` per detection: simulated returns on the visible faces
  of the true box (``Poisson(points_at_10m vis (10 / r)^2 ...)`` points; false positives get a
  blob of clutter points), binned in the sending CAV's frame on the axis-aligned square of
  ``bev_extent`` metres centred on the *detected* centre (rows along ``x``, columns along ``z``).
  Channel 0: ``log1p(count) / log1p(points_max)``; channel 1: the highest return above the
  detected box's bottom divided by ``bev_height_scale``. The offset between the returns and the
  grid centre is the box's position error, their number tells range and occlusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit, ndtr

from trackenv.data.synthetic_world import (
    SceneConfig,
    World,
    _check_positive,
    _check_range,
    _check_unit,
    _draw_sizes,
    ground_height,
    wrap_angle,
)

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

NOISE_DIM = 10  # x, y, z, ry, l, w, h, vx, vy, vz (the tracker's state order)
_CHUNK_ELEMENTS = 2_000_000  # frames x targets x occluders per visibility chunk


@dataclass(frozen=True)
class SensorConfig:
    """One LiDAR + detector per CAV (the same model for every CAV)."""

    range_max: float = 100.0
    range_half: float = 85.0  # detection probability halves here
    range_width: float = 5.0  # logistic width of the range fall-off (m)
    p_max: float = 0.995
    vis_min: float = 0.1
    vis_gamma: float = 0.3
    miss_corr: float = 0.3  # AR(1) correlation of the latent miss variable per frame
    lateral_samples: int = 5
    height_fractions: tuple[float, ...] = (0.5, 0.9)
    pos_std: float = 0.06  # tangential centre std at range 0, fully visible (m)
    radial_ratio: float = 1.5
    height_std: float = 0.06
    yaw_std: float = 0.04  # rad
    length_std: float = 0.15
    width_std: float = 0.06
    dim_height_std: float = 0.05
    range_scale: float = 60.0  # g = (1 + (r / range_scale)^range_power) (1 + occlusion_gain
    range_power: float = 1.0  # (1 - vis))
    occlusion_gain: float = 1.0
    view_gain: float = 1.0
    noise_corr: float = 0.3  # AR(1) correlation of each object's box noise per frame
    quality_spread: float = 0.3  # std of log kappa, the per-detection std multiplier
    quality_corr: float = 0.5  # AR(1) correlation of log kappa per frame
    flip_prob: float = 0.03
    flip_occlusion_gain: float = 0.1
    min_dim: float = 0.3  # noisy dimensions are clipped here (m)
    confusion_prob: float = 0.03  # a box turned by +-U(confusion_angle), e.g. 90 degrees off
    confusion_occlusion_gain: float = 0.1
    confusion_angle: tuple[float, ...] = (0.6, 1.3)
    detect_receiver: bool = True  # CAV c >= 1 may detect the ego, which is never labelled
    fp_rate: float = 2.0  # random false positives per frame and CAV
    fp_range: tuple[float, ...] = (5.0, 80.0)
    clutter_prob: float = 0.3
    clutter_corr: float = 0.9
    clutter_noise: float = 0.15  # position std of clutter boxes (m)
    ghost_prob: float = 0.05  # a true detection has a displaced low-score duplicate
    ghost_offset: tuple[float, ...] = (1.0, 3.5)  # its displacement (m)
    ghost_yaw_std: float = 0.3
    ghost_score_shift: float = -1.5  # logit of the duplicate relative to its parent's
    fp_std: tuple[float, ...] = (2.0, 0.5, 2.0, 1.0, 1.0, 0.5, 0.5, 1.0, 0.1, 1.0)
    velocity_floor: float = 0.1  # velocity std floor of true objects (m / frame)
    score_bias: float = 0.9
    score_visibility_gain: float = 1.5
    score_quality_gain: float = 1.0
    score_noise: float = 0.6
    fp_score_bias: float = -1.1
    points_at_10m: float = 60.0  # returns of a fully visible car at 10 m
    points_max: int = 400
    fp_points_at_10m: float = 15.0
    point_noise: float = 0.03
    bev_size: int = 8
    bev_extent: float = 8.0
    bev_height_scale: float = 3.0

    def __post_init__(self):
        for name in ("range_max", "range_half", "range_width", "pos_std", "radial_ratio",
                     "height_std", "yaw_std", "length_std", "width_std", "dim_height_std",
                     "range_scale", "range_power", "min_dim", "score_noise", "points_at_10m",
                     "bev_extent", "bev_height_scale", "clutter_noise", "velocity_floor"):
            _check_positive(name, getattr(self, name))
        for name in ("occlusion_gain", "view_gain", "fp_rate", "fp_points_at_10m",
                     "point_noise", "vis_gamma", "quality_spread"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name in ("p_max", "vis_min", "flip_prob", "clutter_prob", "ghost_prob",
                     "confusion_prob"):
            _check_unit(name, getattr(self, name))
        for name in ("miss_corr", "noise_corr", "clutter_corr", "quality_corr"):
            _check_unit(name, getattr(self, name), open_right=True)
        if self.vis_min >= 1.0:
            raise ValueError(f"vis_min must be < 1, got {self.vis_min}")
        if not (0.0 <= self.flip_prob + self.flip_occlusion_gain <= 1.0
                and self.flip_occlusion_gain >= 0):
            raise ValueError("flip_prob + flip_occlusion_gain must be in [0, 1], got "
                             f"{self.flip_prob} + {self.flip_occlusion_gain}")
        if self.lateral_samples < 1:
            raise ValueError(f"lateral_samples must be >= 1, got {self.lateral_samples}")
        if not self.height_fractions or not all(0 < f <= 1 for f in self.height_fractions):
            raise ValueError(f"height_fractions must be in (0, 1], got {self.height_fractions}")
        _check_range("fp_range", self.fp_range, strict=True)
        _check_range("ghost_offset", self.ghost_offset)
        _check_range("confusion_angle", self.confusion_angle)
        if not (0.0 <= self.confusion_prob + self.confusion_occlusion_gain <= 1.0
                and self.confusion_occlusion_gain >= 0):
            raise ValueError("confusion_prob + confusion_occlusion_gain must be in [0, 1], got "
                             f"{self.confusion_prob} + {self.confusion_occlusion_gain}")
        if not (math.isfinite(self.ghost_yaw_std) and self.ghost_yaw_std >= 0):
            raise ValueError(f"ghost_yaw_std must be >= 0, got {self.ghost_yaw_std}")
        if not math.isfinite(self.ghost_score_shift):
            raise ValueError(f"ghost_score_shift must be finite, got {self.ghost_score_shift}")
        if len(self.fp_std) != NOISE_DIM or min(self.fp_std) <= 0:
            raise ValueError(f"fp_std must be {NOISE_DIM} values > 0, got {self.fp_std}")
        if self.points_max < 1:
            raise ValueError(f"points_max must be >= 1, got {self.points_max}")
        if self.bev_size < 1:
            raise ValueError(f"bev_size must be >= 1, got {self.bev_size}")


@dataclass(frozen=True)
class LocalisationConfig:
    """Pose error of every CAV but the ego; stds drawn once per sequence and CAV."""

    translation_std: tuple[float, ...] = (0.3, 0.8)  # m, each ground axis
    yaw_std_deg: tuple[float, ...] = (0.5, 1.5)
    height_std: tuple[float, ...] = (0.8, 1.5)  # m
    pitch_std_deg: tuple[float, ...] = (1.0, 2.0)
    corr: float = 0.5  # AR(1) correlation per frame

    def __post_init__(self):
        for name in ("translation_std", "yaw_std_deg", "height_std", "pitch_std_deg"):
            _check_range(name, getattr(self, name))
        _check_unit("corr", self.corr, open_right=True)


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


# ----------------------------------------------------------------------------------------------
# Geometry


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


def visibility(
    origin: np.ndarray,
    origin_height: np.ndarray,
    centre: np.ndarray,
    yaw: np.ndarray,
    dims: np.ndarray,
    bottom: np.ndarray,
    valid: np.ndarray,
    *,
    lateral_samples: int,
    height_fractions: tuple[float, ...],
) -> np.ndarray:
    """Visible fraction of each box seen from ``origin``; every other valid box occludes.

    Args:
        origin: ``(F, 2)`` sensor ground position per frame; ``origin_height (F,)`` its height.
        centre: ``(F, N, 2)``; ``yaw (F, N)``; ``dims (F, N, 3)`` ``(l, w, h)``;
            ``bottom (F, N)`` ground height under each box; ``valid (F, N)`` bool.
        lateral_samples, height_fractions: the sample points: ``lateral_samples`` across the
            silhouette (perpendicular to the line of sight) at each height fraction of ``h``.

    Returns:
        ``(F, N)`` in ``[0, 1]`` (0 where not valid).
    """
    f, n = valid.shape
    heights = np.asarray(height_fractions, dtype=np.float64)
    out = np.zeros((f, n))
    if n == 0:
        return out
    chunk = max(1, _CHUNK_ELEMENTS // max(1, n * n))
    lam = np.linspace(-0.8, 0.8, lateral_samples) if lateral_samples > 1 else np.zeros(1)
    for a in range(0, f, chunk):
        b = min(f, a + chunk)
        out[a:b] = _visibility_chunk(origin[a:b], origin_height[a:b], centre[a:b], yaw[a:b],
                                     dims[a:b], bottom[a:b], valid[a:b], lam, heights)
    return out


def _visibility_chunk(origin, origin_height, centre, yaw, dims, bottom, valid, lam, heights):
    f, n = valid.shape
    los = centre - origin[:, None, :]
    dist = np.maximum(np.hypot(los[..., 0], los[..., 1]), 1e-6)
    u = los / dist[..., None]
    perp = np.stack([-u[..., 1], u[..., 0]], axis=-1)
    c, s = np.cos(yaw), np.sin(yaw)
    # half width of the footprint across the line of sight: |l/2 perp.h| + |w/2 perp.n|
    half = (0.5 * dims[..., 0] * np.abs(perp[..., 0] * c + perp[..., 1] * s)
            + 0.5 * dims[..., 1] * np.abs(-perp[..., 0] * s + perp[..., 1] * c))
    # candidate pairs (target i, occluder j): j can be nearer and their bearings overlap
    bearing = np.arctan2(u[..., 1], u[..., 0])
    radius = 0.5 * np.hypot(dims[..., 0], dims[..., 1])
    spread_target = np.arctan2(half, dist)  # the sample points lie within this angle
    spread_occluder = np.arcsin(np.minimum(radius / dist, 1.0))  # the bounding circle's angle
    gap = np.abs(wrap_angle(bearing[:, :, None] - bearing[:, None, :]))
    pair = gap <= spread_target[:, :, None] + spread_occluder[:, None, :] + 1e-9
    pair &= (dist[:, None, :] - radius[:, None, :]) < dist[:, :, None]
    pair &= valid[:, :, None] & valid[:, None, :] & ~np.eye(n, dtype=bool)[None]
    pf, pi, pj = np.nonzero(pair)
    # sample points of each pair's target (K, P): lateral x height, and the rays to them
    offsets = (half[pf, pi][:, None] * np.repeat(lam, len(heights))[None, :])
    q = centre[pf, pi][:, None, :] + perp[pf, pi][:, None, :] * offsets[..., None]
    qz = bottom[pf, pi][:, None] + dims[pf, pi, 2][:, None] * np.tile(heights, len(lam))[None]
    d = q - origin[pf][:, None, :]  # ray directions, t in [0, 1]
    # the rays in the occluder's box frame: slab test against |x| <= l/2, |z| <= w/2
    cj, sj = c[pf, pj][:, None], s[pf, pj][:, None]
    o_rel = origin[pf] - centre[pf, pj]
    ox = (cj[:, 0] * o_rel[:, 0] + sj[:, 0] * o_rel[:, 1])[:, None]
    oy = (-sj[:, 0] * o_rel[:, 0] + cj[:, 0] * o_rel[:, 1])[:, None]
    dx = cj * d[..., 0] + sj * d[..., 1]
    dy = -sj * d[..., 0] + cj * d[..., 1]
    hl = 0.5 * dims[pf, pj, 0][:, None]
    hw = 0.5 * dims[pf, pj, 1][:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        tx1, tx2 = (-hl - ox) / dx, (hl - ox) / dx
        ty1, ty2 = (-hw - oy) / dy, (hw - oy) / dy
    t_in = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    t_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    crosses = (t_in < t_out) & (t_out > 0.0) & (t_in < 1.0)
    # the ray's height is linear in t: its lowest point over the crossing is at an end
    z0 = origin_height[pf][:, None]
    dz = qz - z0
    z_low = z0 + dz * np.where(dz < 0, np.clip(t_out, 0.0, 1.0), np.clip(t_in, 0.0, 1.0))
    roof = (bottom[pf, pj] + dims[pf, pj, 2])[:, None]
    blocked = crosses & (z_low < roof)
    p = blocked.shape[1]
    flat = ((pf * n + pi)[:, None] * p + np.arange(p)[None, :])[blocked]
    hidden = np.zeros(f * n * p, dtype=bool)
    hidden[flat] = True
    seen = ~hidden.reshape(f, n, p)
    return np.where(valid, seen.mean(axis=-1), 0.0)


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


# ----------------------------------------------------------------------------------------------
# Frames of the world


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


# ----------------------------------------------------------------------------------------------
# One CAV's detections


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


def _face_points(rng: np.random.Generator, box: np.ndarray, counts: np.ndarray,
                 point_noise: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns on the sensor-facing faces of local boxes ``box (N, 7)`` (sensor at the origin).

    ``counts (N,)`` points per box, each moved by ``N(0, point_noise^2)`` on the ground. Returns
    the row index ``(P,)``, ground positions ``(P, 2)`` and heights ``(P,)`` of all points.
    """
    rows = np.repeat(np.arange(len(box)), counts)
    if not len(rows):
        return rows, np.zeros((0, 2)), np.zeros(0)
    b = box[rows]
    c, s = np.cos(b[:, 3]), np.sin(b[:, 3])
    heading = np.stack([c, s], axis=1)
    normal = np.stack([-s, c], axis=1)
    centre = b[:, [0, 2]]
    half = np.stack([0.5 * b[:, 4], 0.5 * b[:, 5]], axis=1)
    # faces: front, back (normal +-heading, length w), left, right (normal +-normal, length l)
    face_n = np.stack([heading, -heading, normal, -normal], axis=1)  # (P, 4, 2)
    face_off = np.stack([half[:, 0], half[:, 0], half[:, 1], half[:, 1]], axis=1)
    face_len = np.stack([b[:, 5], b[:, 5], b[:, 4], b[:, 4]], axis=1)
    face_c = centre[:, None, :] + face_n * face_off[..., None]
    facing = -(face_n * face_c).sum(-1)  # n_f . (origin - c_f)
    u = centre / np.maximum(np.hypot(centre[:, 0], centre[:, 1]), 1e-6)[:, None]
    weight = np.where(facing > 0, face_len * np.abs((face_n * u[:, None, :]).sum(-1)), 0.0)
    weight = weight + 1e-9
    cum = np.cumsum(weight, axis=1)
    pick = (rng.random(len(rows))[:, None] * cum[:, -1:] > cum).sum(axis=1)
    pick = np.minimum(pick, 3)
    n_f = face_n[np.arange(len(rows)), pick]
    tangent = np.stack([-n_f[:, 1], n_f[:, 0]], axis=1)
    along = (rng.random(len(rows)) - 0.5) * face_len[np.arange(len(rows)), pick]
    xy = face_c[np.arange(len(rows)), pick] + tangent * along[:, None]
    xy = xy + point_noise * rng.standard_normal(xy.shape)
    height = b[:, 1] + b[:, 6] * rng.uniform(-0.35, 0.5, len(rows))  # 0.15 h .. h above bottom
    return rows, xy, height


def _blob_points(rng: np.random.Generator, box: np.ndarray, counts: np.ndarray,
                 bottom: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clutter returns scattered over the footprint of ``box (N, 7)`` (false positives)."""
    rows = np.repeat(np.arange(len(box)), counts)
    b = box[rows]
    local = (rng.random((len(rows), 2)) - 0.5) * b[:, [4, 5]]
    xy = b[:, [0, 2]] + _rotate(local, b[:, 3])
    height = bottom[rows] + rng.uniform(0.1, 1.2, len(rows))
    return rows, xy, height


def _rasterise(sensor: SensorConfig, n_rows: int, rows: np.ndarray, xy: np.ndarray,
               height: np.ndarray, det: np.ndarray) -> np.ndarray:
    """BEV maps ``(N, 2, S, S)`` of points around the detected boxes ``det (N, 7)`` (local)."""
    size = sensor.bev_size
    cell = sensor.bev_extent / size
    out = np.zeros((n_rows, 2, size, size), dtype=np.float32)
    if not len(rows):
        return out
    rel = xy - det[rows][:, [0, 2]]
    ij = np.floor((rel + 0.5 * sensor.bev_extent) / cell).astype(np.int64)
    inside = ((ij >= 0) & (ij < size)).all(axis=1)
    flat = (rows * size + ij[:, 0]) * size + ij[:, 1]
    flat = flat[inside]
    counts = np.bincount(flat, minlength=n_rows * size * size).astype(np.float64)
    top = np.zeros(n_rows * size * size)
    bottom = det[rows, 1] - 0.5 * det[rows, 6]
    above = np.clip((height - bottom) / sensor.bev_height_scale, 0.0, 1.0)
    np.maximum.at(top, flat, above[inside])
    out[:, 0] = (np.log1p(counts) / math.log1p(sensor.points_max)).reshape(n_rows, size, size)
    out[:, 1] = top.reshape(n_rows, size, size)
    return out


def _range_points(sensor: SensorConfig, rng: np.random.Generator, rate_at_10m: np.ndarray,
                  dist: np.ndarray) -> np.ndarray:
    lam = rate_at_10m * (10.0 / np.maximum(dist, 1.0)) ** 2
    return np.minimum(rng.poisson(lam), sensor.points_max)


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
    t_count, v_count = world.num_frames, world.num_vehicles
    vehicle = int(world.cav[cav])
    origin, origin_h, origin_yaw = sensor_origin(world, scene, vehicle)
    idx, valid, dist = _candidates(world, origin, vehicle, sensor.range_max)
    frames = np.broadcast_to(np.arange(t_count)[:, None], idx.shape)
    centre = world.xy[frames, idx]
    dims = world.dims[idx]
    yaw = world.yaw[frames, idx]
    bottom = ground_height(world.grade, centre)
    vis = visibility(origin, origin_h, centre, yaw, dims, bottom, valid,
                     lateral_samples=sensor.lateral_samples,
                     height_fractions=sensor.height_fractions)
    vis_full = np.zeros((t_count, v_count))
    vis_full[frames[valid], idx[valid]] = vis[valid]

    # detections of true objects
    target_ok = valid.copy()
    ego = int(world.cav[0])
    if cav == 0 or not sensor.detect_receiver:
        target_ok &= idx != ego
    p = detection_probability(sensor, dist, vis)
    seen, column = np.unique(idx[valid], return_inverse=True)  # latents only for seen vehicles
    col = np.zeros(idx.shape, dtype=np.int64)
    col[valid] = column
    latent = _ar1(rng, (t_count, len(seen)), sensor.miss_corr)
    hit = target_ok & (ndtr(latent[frames, col]) < p)
    tf, tv = frames[hit], idx[hit]
    t_vis, t_dist = vis[hit], dist[hit]
    rel = _to_frame(world.xy[tf, tv], origin[tf], origin_yaw[tf])
    t_height = bottom[hit] + 0.5 * dims[hit][:, 2] - origin_h[tf]
    t_yaw = wrap_angle(world.yaw[tf, tv] - origin_yaw[tf])
    true_local = np.column_stack([rel[:, 0], t_height, rel[:, 1], t_yaw, world.dims[tv]])
    u = rel / np.maximum(t_dist, 1e-6)[:, None]
    cos_view = u[:, 0] * np.cos(t_yaw) + u[:, 1] * np.sin(t_yaw)
    sig_r, sig_t, sig_rest = sensor_noise_std(sensor, t_dist, t_vis, cos_view)
    # per-detection box quality: std x kappa, log kappa ~ N(0, quality_spread^2), AR(1) in time
    log_kappa = sensor.quality_spread * _ar1(rng, (t_count, len(seen)),
                                             sensor.quality_corr)[tf, col[hit]]
    kappa = np.exp(log_kappa)
    sig_r, sig_t, sig_rest = sig_r * kappa, sig_t * kappa, sig_rest * kappa[:, None]
    noise = _ar1(rng, (t_count, len(seen), 7), sensor.noise_corr)[tf, col[hit]]
    perp = np.stack([-u[:, 1], u[:, 0]], axis=1)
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
    quality = np.log(_noise_gain(sensor, t_dist, t_vis)) + log_kappa
    t_logit = (sensor.score_bias + sensor.score_visibility_gain * (t_vis - 0.5)
               - sensor.score_quality_gain * quality)
    # sensor std in the ego frame: the line of sight rotated by the CAV's yaw
    u_e = _rotate(u, true_pose[tf, 3])
    p_e = _rotate(perp, true_pose[tf, 3])
    std_x = np.sqrt((sig_r * u_e[:, 0]) ** 2 + (sig_t * p_e[:, 0]) ** 2)
    std_z = np.sqrt((sig_r * u_e[:, 1]) ** 2 + (sig_t * p_e[:, 1]) ** 2)
    t_std = np.column_stack([std_x, sig_rest[:, 0], std_z, sig_rest[:, 1:]])
    t_vel = np.sqrt(velocity[tf, tv] ** 2 + sensor.velocity_floor ** 2)
    t_counts = _range_points(sensor, rng, sensor.points_at_10m * t_vis, t_dist)
    t_points = _face_points(rng, true_local, t_counts, sensor.point_noise)

    # random false positives
    n_fp = rng.poisson(sensor.fp_rate, t_count)
    ff = np.repeat(np.arange(t_count), n_fp)
    r_fp = rng.uniform(*sensor.fp_range, len(ff))
    bearing = rng.uniform(-np.pi, np.pi, len(ff))
    xz_fp = np.stack([r_fp * np.cos(bearing), r_fp * np.sin(bearing)], axis=1)
    dims_fp = _draw_sizes(rng, scene.traffic.sizes[:2], len(ff))
    world_fp = origin[ff] + _rotate(xz_fp, origin_yaw[ff])
    bottom_fp = ground_height(world.grade, world_fp) - origin_h[ff]
    yaw_fp = wrap_angle(np.pi * rng.integers(0, 2, len(ff)) + rng.normal(0.0, 0.2, len(ff)))
    fp_local = np.column_stack([xz_fp[:, 0], bottom_fp + 0.5 * dims_fp[:, 2], xz_fp[:, 1],
                                yaw_fp, dims_fp])

    # static clutter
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
    blob_local = np.concatenate([fp_local, c_local])
    blob_dist = np.hypot(blob_local[:, 0], blob_local[:, 2])
    b_counts = _range_points(sensor, rng, np.full(len(blob_local), sensor.fp_points_at_10m),
                             blob_dist)
    b_points = _blob_points(rng, blob_local, b_counts, np.concatenate([bottom_fp, c_bottom]))

    # ghosts: displaced duplicates of true detections, drawn on the same returns
    parent = np.flatnonzero(rng.random(len(tf)) < sensor.ghost_prob)
    angle = rng.uniform(-np.pi, np.pi, len(parent))
    shift = rng.uniform(*sensor.ghost_offset, len(parent))
    g_local = det_local[parent].copy()
    g_local[:, 0] += shift * np.cos(angle)
    g_local[:, 2] += shift * np.sin(angle)
    g_local[:, 3] = wrap_angle(g_local[:, 3] + rng.normal(0.0, sensor.ghost_yaw_std, len(parent)))
    g_local[:, 4:] *= rng.uniform(0.8, 1.2, (len(parent), 3))
    g_rows = np.flatnonzero(np.isin(t_points[0], parent))
    g_index = np.searchsorted(parent, t_points[0][g_rows])

    # all rows (true, blobs, ghosts): scores, BEV maps, the ego frame
    n_true = len(tf)
    false_frame = np.concatenate([ff, cf, tf[parent]])
    false_local = np.concatenate([blob_local, g_local])
    frame = np.concatenate([tf, false_frame])
    local = np.concatenate([det_local, false_local])
    logit = np.concatenate([t_logit, np.full(len(blob_local), sensor.fp_score_bias),
                            t_logit[parent] + sensor.ghost_score_shift])
    score = expit(logit + sensor.score_noise * rng.standard_normal(len(frame)))
    rows = np.concatenate([t_points[0], b_points[0] + n_true,
                           g_index + n_true + len(blob_local)])
    bev = _rasterise(sensor, len(frame), rows,
                     np.concatenate([t_points[1], b_points[1], t_points[1][g_rows]]),
                     np.concatenate([t_points[2], b_points[2], t_points[2][g_rows]]), local)
    box, loc_std = _send(local, true_pose[frame], pose_error[frame], pose_error_std)
    sensor_std = np.concatenate([np.column_stack([t_std, t_vel]),
                                 np.broadcast_to(np.asarray(sensor.fp_std),
                                                 (len(false_frame), NOISE_DIM))])
    noise_std = sensor_std.copy()
    noise_std[:n_true, :7] = np.sqrt(sensor_std[:n_true, :7] ** 2 + loc_std[:n_true] ** 2)
    target = np.concatenate([tv, np.full(len(false_frame), -1)])
    vis_rows = np.concatenate([t_vis, np.zeros(len(false_frame))])

    order = np.lexsort((-score, frame))
    score = np.round(score[order], 6)
    return CavDetections(
        frame=frame[order].astype(np.int64), box=np.round(box[order], 6),
        box_local=np.round(local[order], 6), score=score, noise_std=noise_std[order],
        target=target[order].astype(np.int64), visibility=vis_rows[order], bev=bev[order],
    ), vis_full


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
