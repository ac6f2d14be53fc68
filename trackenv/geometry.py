"""Box geometry of the AB3DMOT / KITTI camera-style convention, batched, numpy or torch.

Boxes (see the evaluation spec): ``(x, y, z)`` is the bottom centre, ``y`` the vertical axis
pointing down, ``(x, z)`` the ground plane, ``ry`` the yaw about ``y`` with rotation
``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``. Files store ``(h, w, l, x, y, z, ry)``; the
tracker works in the internal order ``(x, y, z, ry, l, w, h)`` (:func:`file_to_internal`).

Every function accepts numpy arrays or torch tensors and broadcasts over leading dimensions.
The measures (IoU, GIoU, distances) are elementwise over broadcastable boxes in internal order;
:func:`pairwise` evaluates ``a (..., D, 7)`` against ``b (..., K, 7)`` -> ``(..., D, K)`` and
:func:`gathered` the pairs ``(a[ia], b[ib])`` of index arrays.

Two implementations of the overlap measures, tested against each other:

- numpy (association, no gradients): one compiled loop over pairs (numba,
  :func:`_overlap_kernel`), each box's corners computed once; pairs whose bounding circles meet
  are clipped (Sutherland-Hodgman) and their hull found by Andrew's monotone chain, the others
  (most) have no intersection and a two-bridge hull;
- torch (differentiable), vectorized with no Python loop over pairs: footprint intersection as
  the vertices of each polygon inside the other plus the proper edge crossings (fixed 24
  candidates with a mask), sorted by angle about their centroid, shoelace area; hull of the 8
  corners: a point strictly inside a triangle of the others is no hull vertex (one test over
  280 triangles), the rest sorted by angle about their centroid.
"""

from __future__ import annotations

import itertools
import math

import numba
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
    "gathered",
]

FILE_TO_INTERNAL = (3, 4, 5, 6, 2, 1, 0)  # (h, w, l, x, y, z, ry) -> (x, y, z, ry, l, w, h)
INTERNAL_TO_FILE = (6, 5, 4, 0, 1, 2, 3)  # (x, y, z, ry, l, w, h) -> (h, w, l, x, y, z, ry)

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = math.pi / 2.0
THREE_HALF_PI = math.pi * 3.0 / 2.0
_SPLIT_HULL_PAIRS = 1024  # from this many pairs the two-bridge hull of far pairs pays off
_SORT_LAST = 10.0  # an angle above pi: masked-out points sort after every real one
_HULL_TOL = 1e-12  # relative cross-product tolerance of the hull's inside-a-triangle test
_NEAR_SLACK = 1e-9  # bounding circles "meet" up to this relative ...
_NEAR_FLOOR = 1e-12  # ... and absolute slack (squared distances): clipping never misses overlap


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
    """Array methods rather than ``np.`` functions where these go through Python wrappers (the
    public polygon functions on numpy; the box measures take the compiled loop instead)."""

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


def _other_triangles(n: int):
    """For each point ``k`` of ``n``, every triangle ``(a, b, c)`` of the other points:
    index arrays ``k, a, b, c`` flat ``(n * T,)``, point-major, ``T = C(n - 1, 3)``."""
    rows = [(k, *t) for k in range(n)
            for t in itertools.combinations([m for m in range(n) if m != k], 3)]
    return tuple(np.array(col, dtype=np.int64) for col in zip(*rows, strict=True))


_TRIANGLES: dict[int, tuple] = {}


def convex_hull_area(points):
    """Area of the convex hull of ``points (..., N, 2)`` (real; see :func:`_hull_area_t`)."""
    lead, n = tuple(points.shape[:-2]), points.shape[-2]
    return _hull_area_t(_complex(points).reshape(-1, n).T).reshape(lead)


def _hull_area_t(z):
    """Convex hull areas ``(P,)`` of point sets given points-major, ``z (N, P)`` complex.

    A point is no hull vertex iff it lies strictly inside a triangle of the others
    (Caratheodory; one vectorized test over the ``N * C(N - 1, 3)`` triangles, 280 for 8
    points); "strictly" means every edge cross product beyond ``_HULL_TOL`` times the squared
    size of the set, so rounding never removes a vertex through a degenerate triangle of
    collinear points (a kept near-boundary point adds an area of that order). The hull
    vertices, sorted by angle about their centroid (interior), give the area by the shoelace
    formula; the others are replaced by the first vertex (repeats add no area).
    Collinear and duplicate points stay as vertices: they add 0.
    """
    xp = _ops(z)
    n = z.shape[0]
    if n < 4:
        return xp.abs(_cross_c(z, z[_next(n)]).sum(0)) / 2.0
    if n not in _TRIANGLES:
        _TRIANGLES[n] = _other_triangles(n)
    k, a, b, c = _TRIANGLES[n]
    pk, pa, pb, pc = z[k], z[a], z[b], z[c]  # (n * T, P)
    c1, c2, c3 = _cross_c(pb - pa, pk - pa), _cross_c(pc - pb, pk - pb), _cross_c(pa - pc, pk - pc)
    rel = z - z.mean(0)
    tol = _HULL_TOL * xp.amax(rel.real * rel.real + rel.imag * rel.imag, 0)  # (P,)
    inside = (((c1 > tol) & (c2 > tol) & (c3 > tol))
              | ((c1 < -tol) & (c2 < -tol) & (c3 < -tol)))
    hull = ~inside.reshape(n, len(k) // n, -1).any(1)  # (N, P)
    rel = z - (z * hull).sum(0) / hull.sum(0)
    order = xp.argsort(xp.where(hull, xp.arctan2(rel.imag, rel.real), _SORT_LAST), 0)
    cols = _columns(z)
    rel, hull = rel[order, cols], hull[order, cols]
    rel = xp.where(hull, rel, rel[:1])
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


# ----------------------------------------------------------------------------- compiled numpy path
#
# Scalar loops over pairs, compiled by numba (``error_model="numpy"``: x / 0 gives inf or nan as
# numpy does). Corners are real ``(N, 4)`` arrays ``X``, ``Z``, counter-clockwise.

_INTERSECTION, _HULL, _IOU_BEV, _GIOU_BEV, _IOU_3D, _GIOU_3D = range(6)
_KERNEL = {"footprint_intersection": _INTERSECTION, "footprint_hull_area": _HULL,
           "iou_bev": _IOU_BEV, "giou_bev": _GIOU_BEV, "iou_3d": _IOU_3D, "giou_3d": _GIOU_3D}
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# per-pair helpers inlined at numba IR level: half the cost of a call per pair (measured)
_jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def _corners_kernel(boxes, used, cx, cz):
    """Footprint corners of the ``used (N,)`` rows of ``boxes (N, 7)`` into ``cx, cz (N, 4)``
    (as :func:`footprint`)."""
    for n in range(boxes.shape[0]):
        if not used[n]:
            continue
        x0, z0, ry = boxes[n, 0], boxes[n, 2], boxes[n, 3]
        c, s = np.cos(ry), np.sin(ry)
        hl, hw = boxes[n, 4] / 2.0, boxes[n, 5] / 2.0
        for k in range(4):
            lx = hl if k >= 2 else -hl  # local corners (-l, w), (-l, -w), (l, -w), (l, w) / 2
            lz = hw if (k == 0 or k == 3) else -hw
            cx[n, k] = x0 + (c * lx + s * lz)  # (x0 + i z0) + (c - i s)(lx + i lz)
            cz[n, k] = z0 + (c * lz - s * lx)


@_jit_inline
def _clip_area(ax, az, bx, bz, sx, sz, tx, tz):
    """Area of the CCW quadrilateral ``(ax, az) (4,)`` clipped by each edge of the CCW
    quadrilateral ``(bx, bz)`` (Sutherland-Hodgman). ``sx, sz, tx, tz (>= 8,)``: scratch."""
    n = 4
    for k in range(4):
        sx[k], sz[k] = ax[k], az[k]
    for j in range(4):
        j1 = (j + 1) % 4
        ex, ez = bx[j1] - bx[j], bz[j1] - bz[j]
        m = 0
        px, pz = sx[n - 1], sz[n - 1]
        fp = ex * (pz - bz[j]) - ez * (px - bx[j])  # >= 0: p left of (inside) edge j
        for k in range(n):
            qx, qz = sx[k], sz[k]
            fq = ex * (qz - bz[j]) - ez * (qx - bx[j])
            if (fq >= 0.0) != (fp >= 0.0):  # p -> q crosses the edge's line: keep the crossing
                t = fp / (fp - fq)
                tx[m], tz[m] = px + t * (qx - px), pz + t * (qz - pz)
                m += 1
            if fq >= 0.0:
                tx[m], tz[m] = qx, qz
                m += 1
            px, pz, fp = qx, qz, fq
        n = m
        if n < 3:
            return 0.0
        for k in range(n):
            sx[k], sz[k] = tx[k], tz[k]
    twice = 0.0  # shoelace
    for k in range(n):
        k1 = k + 1 if k + 1 < n else 0
        twice += sx[k] * sz[k1] - sz[k] * sx[k1]
    return max(twice / 2.0, 0.0)


@_jit_inline
def _hull_area_chain(ax, az, bx, bz, px, pz, hx, hz):
    """Area of the convex hull of the 8 corners of two quadrilaterals: Andrew's monotone chain
    over the points sorted by ``(x, z)``; collinear points are dropped (``cross <= 0`` pops).
    ``px, pz, hx, hz (>= 9,)``: scratch."""
    for k in range(4):
        px[k], pz[k] = ax[k], az[k]
        px[k + 4], pz[k + 4] = bx[k], bz[k]
    for k in range(1, 8):  # insertion sort by (x, z)
        x, z = px[k], pz[k]
        m = k - 1
        while m >= 0 and (px[m] > x or (px[m] == x and pz[m] > z)):
            px[m + 1], pz[m + 1] = px[m], pz[m]
            m -= 1
        px[m + 1], pz[m + 1] = x, z
    h, low = 0, 0
    for k in range(15):  # the lower chain over points 0..7, then the upper one back over 6..0
        i = k if k < 8 else 14 - k
        floor = 2 if k < 8 else low
        # pop while the last turn is not strictly counter-clockwise: cross(h1 - h0, p - h0) <= 0
        while h >= floor and ((hx[h - 1] - hx[h - 2]) * (pz[i] - hz[h - 2])
                              - (hz[h - 1] - hz[h - 2]) * (px[i] - hx[h - 2])) <= 0.0:
            h -= 1
        hx[h], hz[h] = px[i], pz[i]
        h += 1
        if k == 7:
            low = h + 1
    twice = 0.0  # the chain ends where it started: shoelace over consecutive points
    for k in range(h - 1):
        twice += hx[k] * hz[k + 1] - hz[k] * hx[k + 1]
    return twice / 2.0


@_jit_inline
def _argmax4(v, offset):
    """Index ``k`` in ``0..3`` of the largest ``v[offset + k]`` (the first one on ties)."""
    best = 0
    for k in range(1, 4):
        if v[offset + k] > v[offset + best]:
            best = k
    return best


@_jit_inline
def _hull_area_apart(ax, az, bx, bz, ux, uz, slope, top, bottom):
    """Area of the convex hull of two CCW quadrilaterals that a line perpendicular to
    ``u = (ux, uz)`` separates, ``u`` pointing from ``a`` to ``b``: the two bridges of
    :func:`_hull_area_disjoint_t` (in the frame of ``u`` every ``w_ij = b_j - a_i`` points
    right; the upper bridge has the slope ``min_i max_j s_ij`` of ``s_ij = w_z / w_x``, the
    lower one ``max_i min_j s_ij``) and the chains between them. ``slope (16,)``,
    ``top, bottom (4,)``: scratch."""
    for i in range(4):
        for j in range(4):
            dx, dz = bx[j] - ax[i], bz[j] - az[i]
            slope[4 * i + j] = (dz * ux - dx * uz) / (dx * ux + dz * uz)  # (b_j - a_i) conj(u)
    for i in range(4):
        t, b = slope[4 * i], slope[4 * i]
        for j in range(1, 4):
            t, b = max(t, slope[4 * i + j]), min(b, slope[4 * i + j])
        top[i], bottom[i] = -t, b
    i_up, i_lo = _argmax4(top, 0), _argmax4(bottom, 0)
    j_up = _argmax4(slope, 4 * i_up)
    for j in range(4):
        top[j] = -slope[4 * i_lo + j]
    j_lo = _argmax4(top, 0)
    twice = (ax[i_lo] * bz[j_lo] - az[i_lo] * bx[j_lo]
             + bx[j_up] * az[i_up] - bz[j_up] * ax[i_up])
    k = j_lo
    while k != j_up:  # b's chain j_lo -> j_up, then a's chain i_up -> i_lo (CCW)
        k1 = (k + 1) % 4
        twice += bx[k] * bz[k1] - bz[k] * bx[k1]
        k = k1
    k = i_up
    while k != i_lo:
        k1 = (k + 1) % 4
        twice += ax[k] * az[k1] - az[k] * ax[k1]
        k = k1
    return twice / 2.0


@_jit
def _overlap_kernel(a, b, ia, ib, kind, out):
    """``out[p]`` = measure ``kind`` of boxes ``a[ia[p]]`` and ``b[ib[p]]`` (internal order).

    Pairs whose bounding circles are apart have no intersection and a two-bridge hull; the
    others are clipped and their hull found by the monotone chain.
    """
    used_a, used_b = np.zeros(a.shape[0], np.bool_), np.zeros(b.shape[0], np.bool_)
    for p in range(ia.shape[0]):  # corners of the boxes that take part only (padding may be nan)
        used_a[ia[p]] = True
        used_b[ib[p]] = True
    ax, az = np.empty((a.shape[0], 4)), np.empty((a.shape[0], 4))
    bx, bz = np.empty((b.shape[0], 4)), np.empty((b.shape[0], 4))
    _corners_kernel(a, used_a, ax, az)
    _corners_kernel(b, used_b, bx, bz)
    sx, sz, tx, tz = np.empty(16), np.empty(16), np.empty(16), np.empty(16)
    top, bottom = np.empty(4), np.empty(4)
    for p in range(ia.shape[0]):
        i, j = ia[p], ib[p]
        dx, dz = b[j, 0] - a[i, 0], b[j, 2] - a[i, 2]
        reach = (np.sqrt(a[i, 4] ** 2 + a[i, 5] ** 2) + np.sqrt(b[j, 4] ** 2 + b[j, 5] ** 2)) / 2.0
        near = dx * dx + dz * dz <= reach * reach * (1.0 + _NEAR_SLACK) + _NEAR_FLOOR
        inter = _clip_area(ax[i], az[i], bx[j], bz[j], sx, sz, tx, tz) if near else 0.0
        if kind == _INTERSECTION:
            out[p] = inter
            continue
        hull = 0.0
        if kind == _HULL or kind == _GIOU_BEV or kind == _GIOU_3D:
            if near:
                hull = _hull_area_chain(ax[i], az[i], bx[j], bz[j], sx, sz, tx, tz)
            else:
                hull = _hull_area_apart(ax[i], az[i], bx[j], bz[j], dx, dz, sx, top, bottom)
        if kind == _HULL:
            out[p] = hull
            continue
        if kind == _IOU_BEV or kind == _GIOU_BEV:
            union = a[i, 4] * a[i, 5] + b[j, 4] * b[j, 5] - inter
            out[p] = inter / union - ((hull - union) / hull if kind == _GIOU_BEV else 0.0)
            continue
        # 3D: a box spans y - h (top) to y (bottom)
        ya, yb, ta, tb = a[i, 1], b[j, 1], a[i, 1] - a[i, 6], b[j, 1] - b[j, 6]
        inter = inter * max(min(ya, yb) - max(ta, tb), 0.0)
        union = a[i, 4] * a[i, 5] * a[i, 6] + b[j, 4] * b[j, 5] * b[j, 6] - inter
        if kind == _IOU_3D:
            out[p] = inter / union
        else:
            hull = hull * max(max(ya, yb) - min(ta, tb), 0.0)
            out[p] = inter / union - (hull - union) / hull


def _box_index(boxes, shape):
    """Indices ``(P,)`` of the boxes ``(..., 7)`` broadcast to ``shape`` (flattened)."""
    index = np.arange(math.prod(boxes.shape[:-1])).reshape(boxes.shape[:-1])
    return np.broadcast_to(index, shape).reshape(-1)


def _run_kernel(kind: int, a, b, ia, ib):
    out = np.empty(len(ia))
    _overlap_kernel(np.ascontiguousarray(a, dtype=np.float64),
                    np.ascontiguousarray(b, dtype=np.float64),
                    np.ascontiguousarray(ia, dtype=np.int64),
                    np.ascontiguousarray(ib, dtype=np.int64), kind, out)
    return out


def gathered(measure, a, b, ia, ib):
    """``measure(a[ia], b[ib]) (P,)`` for boxes ``a (Na, 7)``, ``b (Nb, 7)`` and pair indices
    ``ia, ib (P,)`` (``measure`` as in :func:`pairwise`). On numpy the overlap measures run in
    one compiled loop that computes each box's corners once; the rest gathers and calls."""
    fn = _measure(measure)
    if isinstance(a, torch.Tensor) or fn.__name__ not in _KERNEL:
        return fn(a[ia], b[ib])
    return _run_kernel(_KERNEL[fn.__name__], a, b, ia, ib)


def _overlap_numpy(name: str, a, b):
    """Elementwise overlap measure ``name`` (a key of ``_KERNEL``) of broadcastable numpy
    boxes -> ``(...)``, in the boxes' floating dtype (float64 otherwise)."""
    shape = _shape(a, b)
    out = _run_kernel(_KERNEL[name], a.reshape(-1, 7), b.reshape(-1, 7),
                      _box_index(a, shape), _box_index(b, shape)).reshape(shape)
    real = np.result_type(a.dtype, b.dtype)
    return out.astype(real, copy=False) if np.issubdtype(real, np.floating) else out


# ----------------------------------------------------------------------------- box measures
#
# Every measure below is elementwise over broadcastable boxes ``a (..., 7)``, ``b (..., 7)``
# -> ``(...)``; for all pairs pass ``a[..., :, None, :]`` and ``b[..., None, :, :]`` (or use
# :func:`pairwise`). Numpy inputs of the overlap measures run in the compiled loop
# (:func:`_overlap_kernel`); torch inputs in the vectorized, differentiable code.


def _shape(a, b):
    return np.broadcast_shapes(tuple(a.shape[:-1]), tuple(b.shape[:-1]))


def _footprint_terms(a, b, *, hull: bool):
    """Footprint intersection area and (if ``hull``) hull area ``(...)`` of torch boxes.

    Pairs whose bounding circles are disjoint (almost all) have no intersection and, in large
    calls, a two-bridge hull (:func:`_hull_area_disjoint_t`); the others are clipped
    (:func:`_intersection_area_t`) and their hull found by the triangle test (:func:`_hull_area_t`).
    """
    xp = _ops(a)
    shape = _shape(a, b)
    fa = _points_major(xp.broadcast_to(footprint_complex(a), shape + (4,)))  # (4, P) contiguous
    fb = _points_major(xp.broadcast_to(footprint_complex(b), shape + (4,)))
    dx, dz = a[..., 0] - b[..., 0], a[..., 2] - b[..., 2]
    ra = xp.sqrt(a[..., 4] ** 2 + a[..., 5] ** 2) / 2.0  # circumradius of the footprint
    rb = xp.sqrt(b[..., 4] ** 2 + b[..., 5] ** 2) / 2.0
    reach = ra + rb
    near = xp.broadcast_to(dx * dx + dz * dz <= reach * reach * (1.0 + _NEAR_SLACK) + _NEAR_FLOOR,
                           shape)
    near = near.reshape(-1)
    zeros = xp.broadcast_to(dx * 0.0, shape).reshape(-1)
    na, nb = _contiguous(fa[:, near]), _contiguous(fb[:, near])
    inter = xp.scatter_mask(zeros, near, _intersection_area_t(na, nb)).reshape(shape)
    if not hull:
        return inter, None
    if near.shape[0] < _SPLIT_HULL_PAIRS:  # small calls: one triangle-test call costs less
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


def footprint_intersection(a, b):
    """Ground-plane intersection area ``(...)`` of the footprints of boxes ``a`` and ``b``.

    Only pairs whose bounding circles meet are clipped; the others are exactly 0.
    """
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("footprint_intersection", a, b)
    return _footprint_terms(a, b, hull=False)[0]


def footprint_hull_area(a, b):
    """Area ``(...)`` of the convex hull of both footprints (8 corners)."""
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("footprint_hull_area", a, b)
    return _footprint_terms(a, b, hull=True)[1]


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
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("iou_bev", a, b)
    inter = footprint_intersection(a, b)
    return inter / (a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter)


def giou_bev(a, b):
    """BEV GIoU: ``I / U - (C - U) / C`` with ``C`` the hull area of both footprints."""
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("giou_bev", a, b)
    inter, hull = _footprint_terms(a, b, hull=True)
    union = a[..., 4] * a[..., 5] + b[..., 4] * b[..., 5] - inter
    return inter / union - (hull - union) / hull


def iou_3d(a, b):
    """3D IoU: ``I = area * height_overlap``, ``IoU = I / (Va + Vb - I)``."""
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("iou_3d", a, b)
    overlap, _ = vertical_extents(a, b)
    inter = footprint_intersection(a, b) * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    return inter / (va + vb - inter)


def giou_3d(a, b):
    """3D GIoU: ``IoU3D - (C - U) / C``, ``U = Va + Vb - I``,
    ``C = hull area of both footprints * (max bottom - min top)``."""
    if not isinstance(a, torch.Tensor):
        return _overlap_numpy("giou_3d", a, b)
    overlap, union_h = vertical_extents(a, b)
    area, hull = _footprint_terms(a, b, hull=True)
    inter = area * overlap
    va = a[..., 4] * a[..., 5] * a[..., 6]
    vb = b[..., 4] * b[..., 5] * b[..., 6]
    union = va + vb - inter
    hull = hull * union_h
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


def _measure(measure):
    """A measure function, given as itself or as a key of :data:`MEASURES`."""
    if isinstance(measure, str):
        if measure not in MEASURES:
            raise ValueError(f"unknown box measure {measure!r}; expected one of {sorted(MEASURES)}")
        return MEASURES[measure]
    return measure


def pairwise(measure, a, b):
    """``measure`` (a function above or a key of :data:`MEASURES`) for all pairs of
    ``a (..., D, 7)`` and ``b (..., K, 7)`` -> ``(..., D, K)``."""
    return _measure(measure)(a[..., :, None, :], b[..., None, :, :])
