"""Vectorized 3D IoU of KITTI camera-style boxes, as the AB3DMOT evaluation computes it (numpy).

Box layout: the files' order ``(h, w, l, x, y, z, ry)``. ``(x, y, z)`` is the bottom centre, ``y``
points down, ``(x, z)`` is the ground plane and ``ry`` the yaw about ``y``:
``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``, local corners ``x = +-l/2``, ``z = +-w/2``.

The ground-plane footprints are intersected by Sutherland-Hodgman clipping (strict inside test,
both polygons counter-clockwise), the reference ``polygon_clip``'s algorithm and inside test,
batched over box pairs: no Python loop over pairs. A convex quadrilateral clipped by four
half-planes has at most ``4 + 4 = 8`` vertices, so every polygon lives in a padded
``(P, 8, 2)`` array with a vertex count ``(P,)``.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "footprint_xz",
    "clip_convex",
    "polygon_area",
    "iou_3d",
    "iou_3d_matrix",
]

MAX_VERTICES = 8  # 4 subject vertices + at most one new vertex per clip edge (4 edges)
CHUNK_PAIRS = 1 << 16  # pairs processed at once (bounds the temporary arrays to a few MB)

# Footprint corners in the reference's order (its corners 3, 2, 1, 0, counter-clockwise in (x, z)),
# as multiples of (l, w): x_local = sign_l * l / 2, z_local = sign_w * w / 2.
_SIGN_L = np.array([-1.0, -1.0, 1.0, 1.0])
_SIGN_W = np.array([1.0, -1.0, -1.0, 1.0])


def footprint_xz(boxes: np.ndarray) -> np.ndarray:
    """Ground-plane corners ``(..., 4, 2)`` in ``(x, z)`` of boxes ``(..., 7)``, counter-clockwise.

    ``x = c x_l + s z_l + x0``, ``z = -s x_l + c z_l + z0`` (the first and third rows of ``R(ry)``).
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    w, length = boxes[..., 1:2], boxes[..., 2:3]
    x0, z0, ry = boxes[..., 3:4], boxes[..., 5:6], boxes[..., 6:7]
    x_l = _SIGN_L * (length / 2)
    z_l = _SIGN_W * (w / 2)
    c, s = np.cos(ry), np.sin(ry)
    x = c * x_l + s * z_l + x0
    z = -s * x_l + c * z_l + z0
    return np.stack([x, z], axis=-1)


def _cross(cp1: np.ndarray, cp2: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both sides of the strict inside test ``(cp2 - cp1) x (p - cp1) > 0`` (left of the edge).

    ``cp1, cp2 (P, 1, 2)``, ``p (P, V, 2)`` -> ``(lhs, rhs)``, each ``(P, V)``; inside is
    ``lhs > rhs`` exactly as the reference writes it.
    """
    lhs = (cp2[..., 0] - cp1[..., 0]) * (p[..., 1] - cp1[..., 1])
    rhs = (cp2[..., 1] - cp1[..., 1]) * (p[..., 0] - cp1[..., 0])
    return lhs, rhs


def _crossing(s: np.ndarray, e: np.ndarray, cross_s: np.ndarray, cross_e: np.ndarray) -> np.ndarray:
    """Point where the segment ``s -> e`` crosses the clip line: ``s + t (e - s)``.

    ``t = cross_s / (cross_s - cross_e)`` with ``cross_p = (cp2 - cp1) x (p - cp1)``. Where it is
    used exactly one of ``cross_s, cross_e`` is positive and the other is not, so the denominator
    is non-zero and the point lies on the segment. (The reference's line-line formula divides by
    ``(cp1 - cp2) x (s - e)``, which vanishes for collinear edges: on two identical boxes it
    returns IoUs such as -2.6 or 1.39; this form agrees with it to rounding elsewhere.)
    """
    den = cross_s - cross_e
    t = cross_s / np.where(den == 0.0, 1.0, den)
    return s + t[..., None] * (e - s)


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman clipping of quadrilaterals by convex quadrilaterals, batched.

    ``subject (P, 4, 2)``, ``clip (P, 4, 2)``, both counter-clockwise. Returns the intersection
    polygons ``(P, V, 2)``, ``V >= 8`` (vertices past the count are padding) and their vertex
    counts ``(P,)``. For each clip edge, walking the subject's edges ``s -> e``: emit the
    crossing point when exactly one of ``s, e`` is inside, then ``e`` when ``e`` is inside.
    """
    n_pairs = subject.shape[0]
    poly = np.asarray(subject, dtype=np.float64)
    count = np.full(n_pairs, 4, dtype=np.int64)
    rows = np.arange(n_pairs)[:, None]
    for k in range(4):
        width = poly.shape[1]  # 4 + k: each clip adds at most one vertex
        slot = np.arange(width)
        cp1 = clip[:, k - 1][:, None, :]  # the reference starts with cp1 = clip[-1]
        cp2 = clip[:, k][:, None, :]
        in_use = slot[None, :] < count[:, None]
        prev = (slot[None, :] - 1) % np.maximum(count, 1)[:, None]
        s = poly[rows, prev]
        lhs_e, rhs_e = _cross(cp1, cp2, poly)
        lhs_s, rhs_s = _cross(cp1, cp2, s)
        in_e = (lhs_e > rhs_e) & in_use
        in_s = (lhs_s > rhs_s) & in_use
        emit_cross = in_e != in_s
        cross = _crossing(s, poly, lhs_s - rhs_s, lhs_e - rhs_e)
        candidates = np.stack([cross, poly], axis=2).reshape(n_pairs, 2 * width, 2)
        keep = np.stack([emit_cross, in_e], axis=2).reshape(n_pairs, 2 * width)
        # compact the kept candidates to the front; dropped ones go to a scratch slot. A clip
        # adds at most one vertex in exact arithmetic; rounding on a shared edge can keep more
        # (a box and its half turn), so the width follows the largest count
        count = keep.sum(axis=1)
        dest = np.where(keep, np.cumsum(keep, axis=1) - 1, 2 * width)
        out = np.zeros((n_pairs, 2 * width + 1, 2))
        out[rows, dest] = candidates
        poly = out[:, : max(width + 1, int(count.max(initial=0)))]
    return poly, count


def polygon_area(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Shoelace area of padded polygons ``(P, V, 2)`` with ``count (P,)`` vertices -> ``(P,)``.

    ``A = |sum_i (x_i y_{i+1} - y_i x_{i+1})| / 2`` over the first ``count`` vertices (0 below 3).
    """
    slot = np.arange(poly.shape[1])
    nxt = (slot[None, :] + 1) % np.maximum(count, 1)[:, None]
    q = np.take_along_axis(poly, nxt[..., None], axis=1)
    terms = poly[..., 0] * q[..., 1] - poly[..., 1] * q[..., 0]
    terms = np.where(slot[None, :] < count[:, None], terms, 0.0)
    return np.where(count >= 3, np.abs(terms.sum(axis=1)) * 0.5, 0.0)


_jit = numba.njit(cache=True, nogil=True)


@_jit
def _clip_edge(poly, count, cp1, cp2, out):
    """One step of :func:`clip_convex` for one pair: the polygon ``poly[:count]`` clipped by
    the line ``cp1 -> cp2`` into ``out``; returns the new count. The same IEEE operations as the
    array form, vertex by vertex in its order (the crossing, then ``e``)."""
    n = 0
    for i in range(count):
        e, s = poly[i], poly[(i - 1) % count]
        lhs_e = (cp2[0] - cp1[0]) * (e[1] - cp1[1])  # _cross(cp1, cp2, e)
        rhs_e = (cp2[1] - cp1[1]) * (e[0] - cp1[0])
        lhs_s = (cp2[0] - cp1[0]) * (s[1] - cp1[1])
        rhs_s = (cp2[1] - cp1[1]) * (s[0] - cp1[0])
        in_e, in_s = lhs_e > rhs_e, lhs_s > rhs_s
        if in_e != in_s:  # _crossing
            cross_s, cross_e = lhs_s - rhs_s, lhs_e - rhs_e
            den = cross_s - cross_e
            t = cross_s / (1.0 if den == 0.0 else den)
            out[n, 0] = s[0] + t * (e[0] - s[0])
            out[n, 1] = s[1] + t * (e[1] - s[1])
            n += 1
        if in_e:
            out[n, 0], out[n, 1] = e[0], e[1]
            n += 1
    return n


@_jit
def _row_sum(terms, width):
    """``terms[:width].sum()`` as numpy adds a row of a ``(P, width)`` array (pairwise: eight
    running sums from ``width >= 8``, combined as a tree, then the rest; one sum below)."""
    if width < 8:
        res = 0.0
        for i in range(width):
            res += terms[i]
        return res
    r = terms[:8].copy()
    i = 8
    while i < width - width % 8:
        for j in range(8):
            r[j] += terms[i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < width:
        res += terms[i]
        i += 1
    return res


@_jit
def _clipped(subject, clip, bufs):
    """The intersection polygon of one pair (:func:`clip_convex`): ``(polygon, count,
    most)``, ``most[k]`` the vertex count after clip edge ``k``; ``bufs (2, V, 2)``
    scratch."""
    poly, out, count = bufs[0], bufs[1], 4
    poly[:4] = subject
    most = np.empty(4, np.int64)
    for k in range(4):  # the reference starts with cp1 = clip[-1]
        count = _clip_edge(poly, count, clip[k - 1], clip[k], out)
        poly, out = out, poly
        most[k] = count
    return poly, count, most


@_jit
def _area(poly, count, width, terms):
    """The array form's shoelace area of ``poly[:count]`` summed over its padded ``width``."""
    if count < 3:
        return 0.0
    for i in range(width):
        terms[i] = 0.0
        if i < count:
            q = poly[(i + 1) % count]
            terms[i] = poly[i, 0] * q[1] - poly[i, 1] * q[0]
    return abs(_row_sum(terms, width)) * 0.5


@_jit
def _clipped_areas(subject, clip):
    """``polygon_area(*clip_convex(subject, clip))`` of one chunk in one compiled loop: the
    same clipped polygons, and the shoelace sum over the array form's padded width (at least 8;
    past 8 it depends on the chunk's largest vertex counts, so the few pairs with more than 8
    vertices are summed once that width is known): the same bits (tests/test_metrics_iou.py)."""
    n_pairs = subject.shape[0]
    bufs, terms = np.empty((2, 4 * 2 ** 4, 2)), np.empty(4 * 2 ** 4 + 1)
    area, many = np.zeros(n_pairs), np.zeros(n_pairs, np.bool_)
    most = np.zeros(4, np.int64)
    for p in range(n_pairs):
        poly, count, step_counts = _clipped(subject[p], clip[p], bufs)
        most = np.maximum(most, step_counts)
        many[p] = count > 8
        if not many[p]:  # a padded width >= 8 sums these 8 the same way
            area[p] = _area(poly, count, 8, terms)
    width = 4
    for k in range(4):
        width = max(width + 1, most[k])  # the array form's padded width after clip edge k
    terms = np.empty(width)
    for p in np.flatnonzero(many):
        poly, count, _ = _clipped(subject[p], clip[p], bufs)
        area[p] = _area(poly, count, width, terms)
    return area


def _iou_3d_chunk(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    area = _clipped_areas(footprint_xz(a), footprint_xz(b))
    # height overlap: max(0, min(ya, yb) - max(ya - ha, yb - hb))  (y down, y is the bottom)
    top = np.maximum(a[:, 4] - a[:, 0], b[:, 4] - b[:, 0])
    height = np.maximum(0.0, np.minimum(a[:, 4], b[:, 4]) - top)
    inter = area * height
    # IoU = I / (wa la ha + wb lb hb - I)
    union = a[:, 1] * a[:, 2] * a[:, 0] + b[:, 1] * b[:, 2] * b[:, 0] - inter
    return inter / union


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """3D IoU of paired boxes ``(P, 7)``, ``(P, 7)`` (file order ``h w l x y z ry``) -> ``(P,)``."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    if a.shape != b.shape:
        raise ValueError(f"paired boxes need equal shapes ({a.shape} vs {b.shape})")
    out = np.empty(a.shape[0])
    for start in range(0, a.shape[0], CHUNK_PAIRS):
        stop = start + CHUNK_PAIRS
        out[start:stop] = _iou_3d_chunk(a[start:stop], b[start:stop])
    return out


def iou_3d_matrix(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """3D IoU of every pair of ``(N, 7)`` and ``(M, 7)`` boxes -> ``(N, M)``."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    ia, ib = np.meshgrid(np.arange(a.shape[0]), np.arange(b.shape[0]), indexing="ij")
    return iou_3d(a[ia.ravel()], b[ib.ravel()]).reshape(a.shape[0], b.shape[0])
