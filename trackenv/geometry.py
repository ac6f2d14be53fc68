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
    "footprint_complex",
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
_SPLIT_HULL_PAIRS = 1024  # from this many pairs the two-bridge hull of far pairs pays off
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

    @staticmethod
    def cumsum(x, axis):
        return torch.cumsum(x, dim=axis)


class _NumpyOps:
    """Array methods rather than ``np.`` functions where these go through Python wrappers."""

    arctan2 = staticmethod(np.arctan2)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    roll = staticmethod(np.roll)

    @staticmethod
    def broadcast_to(x, shape):
        return x if x.shape == tuple(shape) else np.broadcast_to(x, shape)

    @staticmethod
    def stack(arrays, axis):
        return np.stack(arrays, axis=axis)

    @staticmethod
    def concatenate(arrays, axis):
        return np.concatenate(arrays, axis=axis)

    @staticmethod
    def argsort(x, axis, stable=False):
        return x.argsort(axis=axis, kind="stable" if stable else None)

    @staticmethod
    def clamp_min(x, low):
        return np.maximum(x, low)

    @staticmethod
    def amax(x, axis):
        return x.max(axis=axis)

    @staticmethod
    def amin(x, axis):
        return x.min(axis=axis)

    @staticmethod
    def scatter_mask(like, mask, values):
        out = np.zeros_like(like)
        out[mask] = values
        return out

    @staticmethod
    def cumsum(x, axis):
        return x.cumsum(axis=axis)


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
    ``|obs - pre| >= 3pi/2``, ``pre += 2pi`` when ``obs > 0`` else ``pre -= 2pi``. (After the
    first wrap ``pre + pi`` lies in ``[0, 2pi)``, so only the upper branch of that wrap applies.)
    """
    xp = _ops(pre)
    pre = wrap_angle(pre)
    obs = wrap_angle(obs)
    gap = xp.abs(obs - pre)
    turned = pre + PI
    turned = xp.where(turned >= PI, turned - TWO_PI, turned)
    pre = xp.where((gap > HALF_PI) & (gap < THREE_HALF_PI), turned, pre)
    big = xp.abs(obs - pre) >= THREE_HALF_PI
    pre = xp.where(big, xp.where(obs > 0, pre + TWO_PI, pre - TWO_PI), pre)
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


_SIGN_L = np.array([-1.0, -1.0, 1.0, 1.0])  # local corner x = sign * l / 2
_SIGN_W = np.array([1.0, -1.0, -1.0, 1.0])  # local corner z = sign * w / 2


def footprint_complex(boxes):
    """Ground-plane corners ``(..., 4)`` as complex numbers ``X + iZ``, counter-clockwise.

    Local corners ``(x, z) = (-l/2, w/2), (-l/2, -w/2), (l/2, -w/2), (l/2, w/2)`` rotated by
    ``R(ry)``: ``X = c x + s z + x0``, ``Z = -s x + c z + z0``, i.e. ``(x0 + i z0) +
    (c - i s)(x + i z)``.
    """
    if isinstance(boxes, torch.Tensor):
        sign_l = torch.as_tensor(_SIGN_L, dtype=boxes.dtype, device=boxes.device)
        sign_w = torch.as_tensor(_SIGN_W, dtype=boxes.dtype, device=boxes.device)
        ry = boxes[..., 3:4]
        rot = torch.complex(torch.cos(ry), -torch.sin(ry))
        local = torch.complex(boxes[..., 4:5] / 2.0 * sign_l, boxes[..., 5:6] / 2.0 * sign_w)
        return torch.complex(boxes[..., 0:1], boxes[..., 2:3]) + rot * local
    rot = np.exp(-1j * boxes[..., 3:4])
    local = (boxes[..., 4:5] / 2.0) * _SIGN_L + (boxes[..., 5:6] * 0.5j) * _SIGN_W
    return (boxes[..., 0:1] + 1j * boxes[..., 2:3]) + rot * local


def footprint(boxes):
    """Ground-plane corners ``(..., 4, 2)`` in ``(x, z)``, counter-clockwise, of ``(..., 7)``
    boxes (:func:`footprint_complex` as real pairs)."""
    c = footprint_complex(boxes)
    return _ops(boxes).stack([c.real, c.imag], -1)


def _complex(points):
    """``(..., N, 2)`` real points -> ``(..., N)`` complex."""
    if isinstance(points, torch.Tensor):
        return torch.complex(points[..., 0], points[..., 1])
    return points[..., 0] + 1j * points[..., 1]


_NEXT: dict[int, np.ndarray] = {}


def _next(n: int) -> np.ndarray:
    """Cyclic successor indices ``1, 2, ..., n-1, 0`` (cached: building them is not free)."""
    if n not in _NEXT:
        _NEXT[n] = np.r_[1:n, 0]
    return _NEXT[n]


def _cross_c(a, b):
    """``cross(a, b) = ax bz - az bx`` of complex points, as two separate products (the complex
    product ``Im(conj(a) b)`` may be fused and is then not exactly antisymmetric)."""
    return a.real * b.imag - a.imag * b.real


def polygon_area(points):
    """Area of the polygon through ``points (..., N, 2)`` in order (shoelace, signed: CCW > 0).

    Repeated points add nothing, so padded polygons repeat one of their vertices.
    """
    xp = _ops(points)
    nxt = xp.roll(points, -1, -2)
    twice = _cross(points[..., 0], points[..., 1], nxt[..., 0], nxt[..., 1]).sum(-1)
    return twice / 2.0


def convex_intersection_area(pa, pb):
    """Area of the intersection of convex CCW polygons ``pa (..., N, 2)`` and ``pb (..., M, 2)``
    (real points; :func:`_intersection_area_t` does the work)."""
    xp = _ops(pa)
    shape = np.broadcast_shapes(tuple(pa.shape[:-2]), tuple(pb.shape[:-2]))
    za = xp.broadcast_to(_complex(pa), shape + (pa.shape[-2],)).reshape(-1, pa.shape[-2])
    zb = xp.broadcast_to(_complex(pb), shape + (pb.shape[-2],)).reshape(-1, pb.shape[-2])
    return _intersection_area_t(za.T, zb.T).reshape(shape)


def _arange_like(z, n: int):
    if isinstance(z, torch.Tensor):
        return torch.arange(n, device=z.device)
    return np.arange(n)


def _columns(z):
    """Column indices ``(P,)`` of a points-major array ``z (N, P)``."""
    if isinstance(z, torch.Tensor):
        return torch.arange(z.shape[-1], device=z.device)
    return np.arange(z.shape[-1])


def _intersection_area_t(za, zb):
    """Intersection areas ``(P,)`` of convex CCW polygons given points-major, ``za (N, P)`` and
    ``zb (M, P)`` complex (reductions over the leading axis are fast).

    Candidates: vertices of ``za`` inside ``zb`` (closed test), vertices of ``zb`` inside
    ``za``, and proper crossings of an edge of each (``N * M``); they are sorted by angle about
    their centroid and the shoelace formula gives the area (0 with fewer than 3 candidates).
    """
    xp = _ops(za)
    n, m = za.shape[0], zb.shape[0]
    ea = za[_next(n)] - za  # edge i: a_i -> a_{i+1}
    eb = zb[_next(m)] - zb
    d = za[:, None] - zb[None]  # (N, M, P): a_i - b_j
    f = _cross_c(eb[None], d)  # > 0: a_i left of (inside) edge j of b
    g = -_cross_c(ea[:, None], d)  # > 0: b_j left of edge i of a
    f1 = f[_next(n)]  # a_{i+1} against edge j
    g1 = g[:, _next(m)]  # b_{j+1} against edge i
    crossing = (f * f1 < 0) & (g * g1 < 0)
    t = f / xp.where(crossing, f - f1, 1.0)  # crossing point a_i + t * ea_i
    points = xp.concatenate([za, zb, (za[:, None] + t * ea[:, None]).reshape(n * m, -1)], 0)
    valid = xp.concatenate([(f >= 0).all(1), (g >= 0).all(0), crossing.reshape(n * m, -1)], 0)
    rel = points - (points * valid).sum(0) / xp.clamp_min(valid.sum(0), 1)
    order = xp.argsort(xp.where(valid, xp.arctan2(rel.imag, rel.real), _SORT_LAST), 0)
    cols = _columns(rel)
    rel, valid = rel[order, cols], valid[order, cols]
    rel = xp.where(valid, rel, rel[:1])  # padding repeats the first point: adds no area
    # fewer than 3 distinct candidates (no overlap) enclose no area
    return xp.clamp_min(_cross_c(rel, rel[_next(rel.shape[0])]).sum(0) / 2.0, 0.0)


def _fan_triples(n: int):
    """Fan triangles ``(i, k, j)``, ``1 <= i < k < j < n``, laid out ``(slot, group)`` with one
    group per middle point ``k = 2 .. n-2`` (padded with the empty triangle ``(k, k, k)``);
    returns ``(i, k, j)`` flat ``(slots * groups,)`` and the number of groups."""
    groups = [[(i, k, j) for i in range(1, k) for j in range(k + 1, n)] for k in range(2, n - 1)]
    width = max(len(g) for g in groups)
    padded = [g + [(g[0][1],) * 3] * (width - len(g)) for g in groups]
    grid = np.array(padded, dtype=np.int64).transpose(1, 0, 2).reshape(-1, 3)  # slot-major
    return grid[:, 0], grid[:, 1], grid[:, 2], len(groups)


_FAN_TRIPLES: dict[int, tuple] = {}


def convex_hull_area(points):
    """Area of the convex hull of ``points (..., N, 2)`` (real; see :func:`_hull_area_t`)."""
    lead, n = tuple(points.shape[:-2]), points.shape[-2]
    return _hull_area_t(_complex(points).reshape(-1, n).T).reshape(lead)


def _hull_area_t(z):
    """Convex hull areas ``(P,)`` of point sets given points-major, ``z (N, P)`` complex.

    The leftmost point (a hull vertex) is the pivot; the others are sorted by angle about it
    (a monotone pseudo-angle ``dz / (dx + |dz|)``, ``dx >= 0``), which makes a fan. Point ``k``
    of the fan is inside the hull of the others iff it lies strictly inside a fan triangle
    ``(pivot, v_i, v_j)`` with ``i < k < j``: ``cross(v_j - v_i, v_k - v_i) > 0`` (the first and
    last points of the fan are always on the hull). Each non-hull point is replaced by the last
    hull point before it (repeats add no area) and the shoelace formula gives the area.
    Collinear and duplicate points may be kept as vertices: they add 0.
    """
    xp = _ops(z)
    n = z.shape[0]
    if n < 4:
        return xp.abs(_cross_c(z, z[_next(n)]).sum(0)) / 2.0
    if n not in _FAN_TRIPLES:
        _FAN_TRIPLES[n] = _fan_triples(n)
    i, k, j, groups = _FAN_TRIPLES[n]
    cols = _columns(z)
    rel = z - z[z.real.argmin(0), cols]
    span = rel.real + xp.abs(rel.imag)
    positive = span > 0
    key = xp.where(positive, rel.imag / xp.where(positive, span, 1.0), _SORT_FIRST)
    rel = rel[xp.argsort(key, 0), cols]
    vi = rel[i]
    t = _cross_c(rel[j] - vi, rel[k] - vi)  # (slots * groups, P)
    interior = xp.amax(t.reshape(t.shape[0] // groups, groups, t.shape[-1]), 0) > 0  # (groups, P)
    if xp is _NumpyOps:
        hull = np.ones(rel.shape, dtype=bool)
        hull[2:n - 1] = ~interior
        last = np.maximum.accumulate(np.where(hull, np.arange(n)[:, None], 0), 0)
    else:
        hull = torch.cat([torch.ones_like(interior[:2]), ~interior, torch.ones_like(interior[:1])])
        index = torch.arange(n, device=z.device)[:, None]
        last = torch.cummax(torch.where(hull, index, 0), 0)[0]
    rel = rel[last, cols]
    return _cross_c(rel, rel[_next(n)]).sum(0) / 2.0


def _hull_area_disjoint_t(za, zb, u):
    """Hull areas ``(P,)`` of two convex CCW polygons ``za (N, P)``, ``zb (M, P)`` (complex,
    points-major) that a line perpendicular to ``u (P,)`` separates, ``u`` pointing from
    ``za``'s side to ``zb``'s (e.g. the centre difference of disjoint bounding circles).

    In the frame where ``u`` is the x axis, every ``b_j - a_i`` points right and has slope
    ``s_ij = Im(w) / Re(w)``, ``w = (b_j - a_i) conj(u)``. The upper bridge has slope
    ``min_i max_j s_ij`` (``a_up`` the minimising ``i``, ``b_up`` its maximising ``j``: every
    ``a_i`` lies below it, so its tangent to ``zb`` is at least as steep), the lower bridge
    ``max_i min_j s_ij``. The hull is ``a_lo -> b_lo``, ``zb``'s chain to ``b_up``,
    ``b_up -> a_up``, ``za``'s chain back to ``a_lo``. Ties mean collinear points: every
    choice then gives the same area.
    """
    xp = _ops(za)
    cols = _columns(za)
    w = (zb[:, None] - za[None]) * u.conj()  # (M, N, P): b_j - a_i in the frame of u
    slope = w.imag / w.real
    i_up = xp.amax(slope, 0).argmin(0)
    i_lo = xp.amin(slope, 0).argmax(0)
    j_up = slope[:, i_up, cols].argmax(0)
    j_lo = slope[:, i_lo, cols].argmin(0)

    def chain(z, start, stop):
        """Sum of ``cross(z_k, z_{k+1})`` over the edges of the CCW chain ``start -> stop``."""
        prefix = xp.cumsum(_cross_c(z, z[_next(z.shape[0])]), 0)  # prefix[k] = edges 0..k
        total = prefix[-1]
        before = xp.concatenate([prefix[-1:] * 0, prefix[:-1]], 0)  # edges 0..k-1
        return before[stop, cols] - before[start, cols] + xp.where(stop < start, total, 0.0)

    twice = (_cross_c(za[i_lo, cols], zb[j_lo, cols]) + chain(zb, j_lo, j_up)
             + _cross_c(zb[j_up, cols], za[i_up, cols]) + chain(za, i_up, i_lo))
    return twice / 2.0


# ----------------------------------------------------------------------------- box measures
#
# Every measure below is elementwise over broadcastable boxes ``a (..., 7)``, ``b (..., 7)``
# -> ``(...)``; for all pairs pass ``a[..., :, None, :]`` and ``b[..., None, :, :]`` (or use
# :func:`pairwise`). Footprints are computed per box before broadcasting.


def _shape(a, b):
    return np.broadcast_shapes(tuple(a.shape[:-1]), tuple(b.shape[:-1]))


def _footprint_terms(a, b, corners, *, hull: bool):
    """Footprint intersection area and (if ``hull``) hull area ``(...)`` of boxes ``a``, ``b``.

    Pairs whose bounding circles are disjoint (almost all) have no intersection and a
    two-bridge hull (:func:`_hull_area_disjoint_t`); the others are clipped
    (:func:`_intersection_area_t`) and their hull found by the fan test (:func:`_hull_area_t`).
    """
    xp = _ops(a)
    shape = _shape(a, b)
    fa, fb = corners if corners is not None else (footprint_complex(a), footprint_complex(b))
    fa = _points_major(xp.broadcast_to(fa, shape + (4,)))  # (4, P) contiguous
    fb = _points_major(xp.broadcast_to(fb, shape + (4,)))
    dx, dz = a[..., 0] - b[..., 0], a[..., 2] - b[..., 2]
    ra = xp.sqrt(a[..., 4] ** 2 + a[..., 5] ** 2) / 2.0  # circumradius of the footprint
    rb = xp.sqrt(b[..., 4] ** 2 + b[..., 5] ** 2) / 2.0
    reach = ra + rb
    near = xp.broadcast_to(dx * dx + dz * dz <= reach * reach * (1.0 + 1e-9) + 1e-12, shape)
    near = near.reshape(-1)
    zeros = xp.broadcast_to(dx * 0.0, shape).reshape(-1)
    na, nb = _contiguous(fa[:, near]), _contiguous(fb[:, near])
    inter = xp.scatter_mask(zeros, near, _intersection_area_t(na, nb)).reshape(shape)
    if not hull:
        return inter, None
    if near.shape[0] < _SPLIT_HULL_PAIRS:  # small calls: one fan call costs less
        return inter, _hull_area_t(xp.concatenate([fa, fb], 0)).reshape(shape)
    far = ~near
    fa_far, fb_far = _contiguous(fa[:, far]), _contiguous(fb[:, far])
    u = (fb_far.sum(0) - fa_far.sum(0)) / 4.0  # centre difference, a -> b
    area = (xp.scatter_mask(zeros, near, _hull_area_t(xp.concatenate([na, nb], 0)))
            + xp.scatter_mask(zeros, far, _hull_area_disjoint_t(fa_far, fb_far, u)))
    return inter, area.reshape(shape)


def _contiguous(x):
    """C-contiguous copy if needed (column selections come out F-ordered, and reductions over
    the leading axis of F-ordered arrays are slow)."""
    return x.contiguous() if isinstance(x, torch.Tensor) else np.ascontiguousarray(x)


def _points_major(z):
    """``(..., N)`` complex points -> contiguous ``(N, P)`` (points-major, pairs flattened)."""
    return _contiguous(z.reshape(-1, z.shape[-1]).T)


def footprint_intersection(a, b, *, corners=None):
    """Ground-plane intersection area ``(...)`` of the footprints of boxes ``a`` and ``b``.

    Only pairs whose bounding circles meet are clipped; the others are exactly 0. ``corners``:
    optional precomputed ``(footprint_complex(a), footprint_complex(b))``, broadcastable like
    ``a`` and ``b``.
    """
    return _footprint_terms(a, b, corners, hull=False)[0]


def footprint_hull_area(a, b, *, corners=None):
    """Area ``(...)`` of the convex hull of both footprints (8 corners); ``corners`` as in
    :func:`footprint_intersection`."""
    return _footprint_terms(a, b, corners, hull=True)[1]


def vertical_extents(a, b):
    """Height overlap and union extent ``(...)``; a box spans ``y - h`` (top) to ``y`` (bottom)."""
    xp = _ops(a)
    ya, yb = a[..., 1], b[..., 1]
    ta, tb = ya - a[..., 6], yb - b[..., 6]
    overlap = xp.clamp_min(xp.minimum(ya, yb) - xp.maximum(ta, tb), 0.0)
    union = xp.clamp_min(xp.maximum(ya, yb) - xp.minimum(ta, tb), 0.0)
    return overlap, union


def iou_bev(a, b, *, corners=None):
    """Bird's-eye-view IoU of the footprints: ``I / (la wa + lb wb - I)``."""
    inter = footprint_intersection(a, b, corners=corners)
    return inter / (a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter)


def giou_bev(a, b, *, corners=None):
    """BEV GIoU: ``I / U - (C - U) / C`` with ``C`` the hull area of both footprints."""
    inter, hull = _footprint_terms(a, b, corners, hull=True)
    union = a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter
    return inter / union - (hull - union) / hull


def iou_3d(a, b, *, corners=None):
    """3D IoU: ``I = area * height_overlap``, ``IoU = I / (Va + Vb - I)``."""
    overlap, _ = vertical_extents(a, b)
    inter = footprint_intersection(a, b, corners=corners) * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    return inter / (va + vb - inter)


def giou_3d(a, b, *, corners=None):
    """3D GIoU: ``IoU3D - (C - U) / C``, ``U = Va + Vb - I``,
    ``C = hull area of both footprints * (max bottom - min top)``."""
    overlap, union_h = vertical_extents(a, b)
    area, hull = _footprint_terms(a, b, corners, hull=True)
    inter = area * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    union = va + vb - inter
    hull = hull * union_h
    return inter / union - (hull - union) / hull


def center_distance_3d(a, b, *, corners=None):
    """Distance of the geometric centres ``(x, y - h/2, z)`` (``corners`` is ignored)."""
    xp = _ops(a)
    dx = a[..., 0] - b[..., 0]
    dy = (a[..., 1] - a[..., 6] / 2.0) - (b[..., 1] - b[..., 6] / 2.0)
    dz = a[..., 2] - b[..., 2]
    return xp.sqrt(dx * dx + dy * dy + dz * dz)


def center_distance_bev(a, b, *, corners=None):
    """Ground-plane distance of the centres ``(x, z)`` (``corners`` is ignored)."""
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
