"""Occlusion of the synthetic sensors: the visible fraction of each box seen from a LiDAR.

``vis in [0, 1]``: the fraction of ``lateral_samples x len(height_fractions)`` points spread
across the target's silhouette that a ray from the LiDAR reaches without passing through another
vehicle's box (bird's-eye slab test, with the ray's height at the occluder compared to the
occluder's roof). World frame as in :mod:`trackenv.data.synthetic_world`.
"""

from __future__ import annotations

import numpy as np

from trackenv.data.synthetic_world import wrap_angle

__all__ = ["visibility"]

_CHUNK_ELEMENTS = 2_000_000  # frames x targets x occluders per visibility chunk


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
