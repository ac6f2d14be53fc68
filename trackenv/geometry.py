"""Box geometry of the AB3DMOT / KITTI camera-style convention, batched, numpy or torch.

Boxes (see the evaluation spec): ``(x, y, z)`` is the bottom centre, ``y`` the vertical axis
pointing down, ``(x, z)`` the ground plane, ``ry`` the yaw about ``y`` with rotation
``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``. Files store ``(h, w, l, x, y, z, ry)``; the
tracker works in the internal order ``(x, y, z, ry, l, w, h)`` (:func:`file_to_internal`).

Every function accepts numpy arrays or torch tensors (the same code runs on both: numpy is the
fast path for association without gradients, torch the differentiable one) and broadcasts over
leading dimensions. The measures (IoU, GIoU, distances) are elementwise over broadcastable boxes
in internal order; :func:`pairwise` evaluates ``a (..., D, 7)`` against ``b (..., K, 7)`` ->
``(..., D, K)``. No Python loop runs over pairs:

- footprint intersection of two convex polygons: the vertices of each inside the other plus the
  proper edge crossings (fixed 24 candidates with a mask), sorted by angle about their centroid,
  shoelace area;
- convex hull of the 8 footprint corners (GIoU): fan about the leftmost point sorted by angle;
  a point strictly inside a fan triangle is not a hull vertex (one vectorized test over the
  35 triangles of 8 points).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "FILE_TO_INTERNAL",
    "INTERNAL_TO_FILE",
    "file_to_internal",
    "internal_to_file",
    "wrap_angle",
    "orientation_correction",
    "yaw_difference_correction",
    "footprint",
    "polygon_area",
    "convex_intersection_area",
    "convex_hull_area",
    "footprint_intersection",
    "footprint_hull_area",
    "vertical_extents",
    "iou_bev",
    "giou_bev",
    "iou_3d",
    "giou_3d",
    "center_distance_3d",
    "center_distance_bev",
    "MEASURES",
    "pairwise",
]

FILE_TO_INTERNAL = (3, 4, 5, 6, 2, 1, 0)  # (h, w, l, x, y, z, ry) -> (x, y, z, ry, l, w, h)
INTERNAL_TO_FILE = (6, 5, 4, 0, 1, 2, 3)  # (x, y, z, ry, l, w, h) -> (h, w, l, x, y, z, ry)

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = math.pi / 2.0
THREE_HALF_PI = math.pi * 3.0 / 2.0
_SORT_LAST = 10.0  # an angle above pi: masked-out points sort after every real one
_SORT_FIRST = -10.0  # below -pi: duplicates of the hull pivot sort first


class _TorchOps:
    """The few numpy-named functions the geometry needs, on torch tensors."""

    arctan2 = staticmethod(torch.atan2)
    cos = staticmethod(torch.cos)
    sin = staticmethod(torch.sin)
    sqrt = staticmethod(torch.sqrt)
    abs = staticmethod(torch.abs)
    where = staticmethod(torch.where)
    maximum = staticmethod(torch.maximum)
    minimum = staticmethod(torch.minimum)
    broadcast_to = staticmethod(torch.broadcast_to)

    @staticmethod
    def stack(arrays, axis):
        return torch.stack(arrays, dim=axis)

    @staticmethod
    def concatenate(arrays, axis):
        return torch.cat(arrays, dim=axis)

    @staticmethod
    def argsort(x, axis, stable=False):
        return torch.argsort(x, dim=axis, stable=stable)

    @staticmethod
    def take_along_axis(x, idx, axis):
        return torch.take_along_dim(x, idx, dim=axis)

    @staticmethod
    def roll(x, shift, axis):
        return torch.roll(x, shift, axis)

    @staticmethod
    def clamp_min(x, low):
        return torch.clamp_min(x, low)

    @staticmethod
    def amax(x, axis):
        return torch.amax(x, dim=axis)

    @staticmethod
    def amin(x, axis):
        return torch.amin(x, dim=axis)

    @staticmethod
    def scatter_mask(like, mask, values):
        """``zeros_like(like)`` with ``values`` at ``mask`` (out of place, differentiable)."""
        return torch.zeros_like(like).masked_scatter(mask, values)


class _NumpyOps:
    arctan2 = staticmethod(np.arctan2)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    broadcast_to = staticmethod(np.broadcast_to)
    take_along_axis = staticmethod(np.take_along_axis)
    roll = staticmethod(np.roll)

    @staticmethod
    def stack(arrays, axis):
        return np.stack(arrays, axis=axis)

    @staticmethod
    def concatenate(arrays, axis):
        return np.concatenate(arrays, axis=axis)

    @staticmethod
    def argsort(x, axis, stable=False):
        return np.argsort(x, axis=axis, kind="stable" if stable else None)

    @staticmethod
    def clamp_min(x, low):
        return np.maximum(x, low)

    @staticmethod
    def amax(x, axis):
        return np.amax(x, axis=axis)

    @staticmethod
    def amin(x, axis):
        return np.amin(x, axis=axis)

    @staticmethod
    def scatter_mask(like, mask, values):
        out = np.zeros_like(like)
        out[mask] = values
        return out


def _ops(x):
    return _TorchOps if isinstance(x, torch.Tensor) else _NumpyOps


# ----------------------------------------------------------------------------- conventions


def file_to_internal(boxes):
    """``(..., 7)`` file order ``(h, w, l, x, y, z, ry)`` -> internal ``(x, y, z, ry, l, w, h)``."""
    return boxes[..., list(FILE_TO_INTERNAL)]


def internal_to_file(boxes):
    """``(..., 7)`` internal ``(x, y, z, ry, l, w, h)`` -> file order ``(h, w, l, x, y, z, ry)``."""
    return boxes[..., list(INTERNAL_TO_FILE)]


def wrap_angle(a):
    """One wrapping step each way: ``a >= pi -> a - 2pi``, ``a < -pi -> a + 2pi``."""
    xp = _ops(a)
    return xp.where(a >= PI, a - TWO_PI, xp.where(a < -PI, a + TWO_PI, a))


def orientation_correction(pre, obs):
    """AB3DMOT's yaw correction before an update; returns ``(pre, obs)``, both ``(...)``.

    Wrap both; if ``pi/2 < |obs - pre| < 3pi/2`` then ``pre = wrap(pre + pi)``; then if
    ``|obs - pre| >= 3pi/2``, ``pre += 2pi`` when ``obs > 0`` else ``pre -= 2pi``.
    """
    xp = _ops(pre)
    pre = wrap_angle(pre)
    obs = wrap_angle(obs)
    gap = xp.abs(obs - pre)
    pre = xp.where((gap > HALF_PI) & (gap < THREE_HALF_PI), wrap_angle(pre + PI), pre)
    gap = xp.abs(obs - pre)
    pre = xp.where(gap >= THREE_HALF_PI, xp.where(obs > 0, pre + TWO_PI, pre - TWO_PI), pre)
    return pre, obs


def yaw_difference_correction(diff):
    """AB3DMOT's ``diff_orientation_correction``: ``diff > pi/2 -> diff - pi``,
    ``diff < -pi/2 -> diff + pi``."""
    xp = _ops(diff)
    diff = xp.where(diff > HALF_PI, diff - PI, diff)
    return xp.where(diff < -HALF_PI, diff + PI, diff)


# ----------------------------------------------------------------------------- polygons


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def footprint(boxes):
    """Ground-plane corners ``(..., 4, 2)`` in ``(x, z)``, counter-clockwise, of ``(..., 7)`` boxes.

    Local corners ``(x, z) = (-l/2, w/2), (-l/2, -w/2), (l/2, -w/2), (l/2, w/2)`` rotated by
    ``R(ry)``: ``X = c x + s z + x0``, ``Z = -s x + c z + z0``.
    """
    xp = _ops(boxes)
    x0, z0, ry = boxes[..., 0:1], boxes[..., 2:3], boxes[..., 3:4]
    hl, hw = boxes[..., 4:5] / 2.0, boxes[..., 5:6] / 2.0
    c, s = xp.cos(ry), xp.sin(ry)
    lx = xp.concatenate([-hl, -hl, hl, hl], -1)
    lz = xp.concatenate([hw, -hw, -hw, hw], -1)
    return xp.stack([c * lx + s * lz + x0, -s * lx + c * lz + z0], -1)


def polygon_area(points):
    """Area of the polygon through ``points (..., N, 2)`` in order (shoelace, signed: CCW > 0).

    Repeated points add nothing, so padded polygons repeat one of their vertices.
    """
    xp = _ops(points)
    nxt = xp.roll(points, -1, -2)
    twice = _cross(points[..., 0], points[..., 1], nxt[..., 0], nxt[..., 1]).sum(-1)
    return twice / 2.0


def convex_intersection_area(pa, pb):
    """Area of the intersection of convex CCW polygons ``pa (..., N, 2)`` and ``pb (..., M, 2)``.

    Candidates: vertices of ``pa`` inside ``pb`` (closed test), vertices of ``pb`` inside ``pa``,
    and proper crossings of an edge of each (``N * M``); they are sorted by angle about their
    centroid and the shoelace formula gives the area (0 with fewer than 3 candidates).
    """
    xp = _ops(pa)
    shape = np.broadcast_shapes(tuple(pa.shape[:-2]), tuple(pb.shape[:-2]))
    pa = xp.broadcast_to(pa, shape + tuple(pa.shape[-2:]))
    pb = xp.broadcast_to(pb, shape + tuple(pb.shape[-2:]))
    ea = xp.roll(pa, -1, -2) - pa  # edge i: pa_i -> pa_{i+1}
    eb = xp.roll(pb, -1, -2) - pb
    # f[i, j] = cross(eb_j, pa_i - pb_j): > 0 where pa_i is left of (inside) edge j of pb
    f = _cross(
        eb[..., None, :, 0], eb[..., None, :, 1],
        pa[..., :, None, 0] - pb[..., None, :, 0], pa[..., :, None, 1] - pb[..., None, :, 1],
    )
    # g[j, i] = cross(ea_i, pb_j - pa_i)
    g = _cross(
        ea[..., None, :, 0], ea[..., None, :, 1],
        pb[..., :, None, 0] - pa[..., None, :, 0], pb[..., :, None, 1] - pa[..., None, :, 1],
    )
    a_in = (f >= 0).all(-1)  # (..., N)
    b_in = (g >= 0).all(-1)  # (..., M)
    f0, f1 = f, xp.roll(f, -1, -2)  # ends of edge i of pa against edge j of pb: (..., N, M)
    g0, g1 = g.swapaxes(-1, -2), xp.roll(g, -1, -2).swapaxes(-1, -2)
    crossing = (f0 * f1 < 0) & (g0 * g1 < 0)
    denom = xp.where(crossing, f0 - f1, 1.0)
    t = f0 / denom  # point = pa_i + t * ea_i
    px = pa[..., :, None, 0] + t * ea[..., :, None, 0]
    pz = pa[..., :, None, 1] + t * ea[..., :, None, 1]
    n, m = pa.shape[-2], pb.shape[-2]
    cx = xp.concatenate([pa[..., 0], pb[..., 0], px.reshape(shape + (n * m,))], -1)
    cz = xp.concatenate([pa[..., 1], pb[..., 1], pz.reshape(shape + (n * m,))], -1)
    valid = xp.concatenate([a_in, b_in, crossing.reshape(shape + (n * m,))], -1)
    count = valid.sum(-1)
    w = valid * 1.0
    denom_c = xp.clamp_min(count * 1.0, 1.0)
    mx = (cx * w).sum(-1) / denom_c
    mz = (cz * w).sum(-1) / denom_c
    rx, rz = cx - mx[..., None], cz - mz[..., None]
    ang = xp.where(valid, xp.arctan2(rz, rx), _SORT_LAST)
    order = xp.argsort(ang, -1)
    rx = xp.take_along_axis(rx, order, -1)
    rz = xp.take_along_axis(rz, order, -1)
    valid = xp.take_along_axis(valid, order, -1)
    rx = xp.where(valid, rx, rx[..., :1])  # padding repeats the first point: adds no area
    rz = xp.where(valid, rz, rz[..., :1])
    area = polygon_area(xp.stack([rx, rz], -1))
    return xp.where(count >= 3, xp.clamp_min(area, 0.0), 0.0)


def _fan_triples(n: int):
    """Index arrays ``(i, k, j)``, ``1 <= i < k < j < n``, of the fan triangles about point 0."""
    triples = np.array(
        [(i, k, j) for i in range(1, n) for k in range(i + 1, n) for j in range(k + 1, n)],
        dtype=np.int64,
    ).reshape(-1, 3)
    middle = np.zeros((len(triples), n))
    middle[np.arange(len(triples)), triples[:, 1]] = 1.0
    return triples, middle


_FAN_TRIPLES = {8: _fan_triples(8)}


def convex_hull_area(points):
    """Area of the convex hull of ``points (..., N, 2)``.

    The leftmost point (a hull vertex) is the pivot; the others are sorted by angle about it
    (a monotone pseudo-angle ``dz / (dx + |dz|)``, ``dx >= 0``), which makes a fan. Point ``k``
    of the fan is inside the hull of the others iff it lies strictly inside a fan triangle
    ``(pivot, v_i, v_j)`` with ``i < k < j``: ``cross(v_j - v_i, v_k - v_i) > 0``, written with
    ``C[a, b] = cross(v_a, v_b)`` as ``C[j, k] - C[j, i] - C[i, k]``. Each non-hull point is
    replaced by the last hull point before it (repeats add no area) and the shoelace formula
    gives the area. Collinear and duplicate points may be kept as vertices: they add 0.
    """
    xp = _ops(points)
    n = points.shape[-2]
    if n not in _FAN_TRIPLES:
        _FAN_TRIPLES[n] = _fan_triples(n)
    triples, middle = _FAN_TRIPLES[n]
    px, pz = points[..., 0], points[..., 1]
    first = px.argmin(-1)[..., None]
    rx = px - xp.take_along_axis(px, first, -1)
    rz = pz - xp.take_along_axis(pz, first, -1)
    span = rx + xp.abs(rz)
    key = xp.where(span > 0, rz / xp.where(span > 0, span, 1.0), _SORT_FIRST)
    order = xp.argsort(key, -1, stable=True)
    rx = xp.take_along_axis(rx, order, -1)
    rz = xp.take_along_axis(rz, order, -1)
    cm = rx[..., :, None] * rz[..., None, :] - rz[..., :, None] * rx[..., None, :]
    cm = cm.reshape(cm.shape[:-2] + (n * n,))
    i, k, j = triples[:, 0], triples[:, 1], triples[:, 2]
    if xp is _TorchOps:
        i, k, j = (torch.as_tensor(v, device=points.device) for v in (i, k, j))
        middle = torch.as_tensor(middle, dtype=points.dtype, device=points.device)
    inside = (cm[..., j * n + k] - cm[..., j * n + i] - cm[..., i * n + k]) > 0
    inside = inside.astype(middle.dtype) if xp is _NumpyOps else inside.to(middle.dtype)
    hull = inside @ middle == 0  # (..., N): not strictly inside any fan triangle
    index = np.arange(n) if xp is _NumpyOps else torch.arange(n, device=points.device)
    last = xp.where(hull, index, 0)
    last = np.maximum.accumulate(last, -1) if xp is _NumpyOps else torch.cummax(last, -1)[0]
    rx = xp.take_along_axis(rx, last, -1)
    rz = xp.take_along_axis(rz, last, -1)
    return polygon_area(xp.stack([rx, rz], -1))


# ----------------------------------------------------------------------------- box measures
#
# Every measure below is elementwise over broadcastable boxes ``a (..., 7)``, ``b (..., 7)``
# -> ``(...)``; for all pairs pass ``a[..., :, None, :]`` and ``b[..., None, :, :]`` (or use
# :func:`pairwise`). Footprints are computed per box before broadcasting.


def _shape(a, b):
    return np.broadcast_shapes(tuple(a.shape[:-1]), tuple(b.shape[:-1]))


def footprint_intersection(a, b):
    """Ground-plane intersection area ``(...)`` of the footprints of boxes ``a`` and ``b``.

    Only pairs whose bounding circles meet are clipped; the others are exactly 0.
    """
    xp = _ops(a)
    shape = _shape(a, b)
    dx, dz = a[..., 0] - b[..., 0], a[..., 2] - b[..., 2]
    ra = xp.sqrt(a[..., 4] ** 2 + a[..., 5] ** 2) / 2.0  # circumradius of the footprint
    rb = xp.sqrt(b[..., 4] ** 2 + b[..., 5] ** 2) / 2.0
    reach = ra + rb
    near = xp.broadcast_to(dx * dx + dz * dz <= reach * reach * (1.0 + 1e-9) + 1e-12, shape)
    ca = xp.broadcast_to(footprint(a), shape + (4, 2))[near]
    cb = xp.broadcast_to(footprint(b), shape + (4, 2))[near]
    zeros = xp.broadcast_to(dx * 0.0, shape)
    return xp.scatter_mask(zeros, near, convex_intersection_area(ca, cb))


def footprint_hull_area(a, b):
    """Area ``(...)`` of the convex hull of both footprints (8 corners)."""
    xp = _ops(a)
    shape = _shape(a, b)
    ca = xp.broadcast_to(footprint(a), shape + (4, 2))
    cb = xp.broadcast_to(footprint(b), shape + (4, 2))
    return convex_hull_area(xp.concatenate([ca, cb], -2))


def vertical_extents(a, b):
    """Height overlap and union extent ``(...)``; a box spans ``y - h`` (top) to ``y`` (bottom)."""
    xp = _ops(a)
    ya, yb = a[..., 1], b[..., 1]
    ta, tb = ya - a[..., 6], yb - b[..., 6]
    overlap = xp.clamp_min(xp.minimum(ya, yb) - xp.maximum(ta, tb), 0.0)
    union = xp.clamp_min(xp.maximum(ya, yb) - xp.minimum(ta, tb), 0.0)
    return overlap, union


def iou_bev(a, b):
    """Bird's-eye-view IoU of the footprints: ``I / (la wa + lb wb - I)``."""
    inter = footprint_intersection(a, b)
    return inter / (a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter)


def giou_bev(a, b):
    """BEV GIoU: ``I / U - (C - U) / C`` with ``C`` the hull area of both footprints."""
    inter = footprint_intersection(a, b)
    union = a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter
    hull = footprint_hull_area(a, b)
    return inter / union - (hull - union) / hull


def iou_3d(a, b):
    """3D IoU: ``I = area * height_overlap``, ``IoU = I / (Va + Vb - I)``."""
    overlap, _ = vertical_extents(a, b)
    inter = footprint_intersection(a, b) * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    return inter / (va + vb - inter)


def giou_3d(a, b):
    """3D GIoU: ``IoU3D - (C - U) / C``, ``U = Va + Vb - I``,
    ``C = hull area of both footprints * (max bottom - min top)``."""
    overlap, union_h = vertical_extents(a, b)
    inter = footprint_intersection(a, b) * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    union = va + vb - inter
    hull = footprint_hull_area(a, b) * union_h
    return inter / union - (hull - union) / hull


def center_distance_3d(a, b):
    """Distance of the geometric centres ``(x, y - h/2, z)``."""
    xp = _ops(a)
    dx = a[..., 0] - b[..., 0]
    dy = (a[..., 1] - a[..., 6] / 2.0) - (b[..., 1] - b[..., 6] / 2.0)
    dz = a[..., 2] - b[..., 2]
    return xp.sqrt(dx * dx + dy * dy + dz * dz)


def center_distance_bev(a, b):
    """Ground-plane distance of the centres ``(x, z)``."""
    xp = _ops(a)
    dx = a[..., 0] - b[..., 0]
    dz = a[..., 2] - b[..., 2]
    return xp.sqrt(dx * dx + dz * dz)


MEASURES = {
    "iou_3d": iou_3d,
    "giou_3d": giou_3d,
    "iou_bev": iou_bev,
    "giou_bev": giou_bev,
    "dist_3d": center_distance_3d,
    "dist_bev": center_distance_bev,
}


def pairwise(measure, a, b):
    """``measure`` (a function above or a key of :data:`MEASURES`) for all pairs of
    ``a (..., D, 7)`` and ``b (..., K, 7)`` -> ``(..., D, K)``."""
    if isinstance(measure, str):
        if measure not in MEASURES:
            raise ValueError(f"unknown box measure {measure!r}; expected one of {sorted(MEASURES)}")
        measure = MEASURES[measure]
    return measure(a[..., :, None, :], b[..., None, :, :])
