"""Footprints and convex polygons: corners, areas, intersection and hull (numpy and
differentiable torch)."""

from __future__ import annotations

import itertools

import numpy as np
import torch

from trackenv.geometry.boxes import _HULL_TOL, _SORT_LAST, _ops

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
