"""Simulated LiDAR returns of the synthetic detections and their BEV maps.

BEV maps ``(2, bev_size, bev_size)`` per detection: simulated returns on the visible faces of
the true box (``Poisson(points_at_10m vis (10 / r)^2 ...)`` points; false positives get a blob
of clutter points), binned in the sending CAV's frame on the axis-aligned square of
``bev_extent`` metres centred on the *detected* centre (rows along ``x``, columns along ``z``).
Channel 0: ``log1p(count) / log1p(points_max)``; channel 1: the highest return above the detected
box's bottom divided by ``bev_height_scale``. The offset between the returns and the grid centre
is the box's position error, their number tells range and occlusion. Boxes in the local frame of
:mod:`trackenv.data.synthetic_frames`.
"""

from __future__ import annotations

import math

import numpy as np

from trackenv.data.synthetic_frames import _rotate
from trackenv.data.synthetic_sensor_config import SensorConfig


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
