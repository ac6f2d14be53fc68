"""The compiled numpy path of the overlap measures (numba loops over box pairs)."""

from __future__ import annotations

import math

import numba
import numpy as np

# ----------------------------------------------------------------------------- compiled numpy path
#
# Scalar loops over pairs, compiled by numba (``error_model="numpy"``: x / 0 gives inf or nan as
# numpy does). Corners are real ``(N, 4)`` arrays ``X``, ``Z``, counter-clockwise.

_NEAR_SLACK = 1e-9  # bounding circles "meet" up to this relative ...
_NEAR_FLOOR = 1e-12  # ... and absolute slack (squared distances): clipping never misses overlap
_INTERSECTION, _HULL, _IOU_BEV, _GIOU_BEV, _IOU_3D, _GIOU_3D = range(6)
_KERNEL = {"footprint_intersection": _INTERSECTION, "footprint_hull_area": _HULL,
           "iou_bev": _IOU_BEV, "giou_bev": _GIOU_BEV, "iou_3d": _IOU_3D, "giou_3d": _GIOU_3D}
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# per-pair helpers inlined at numba IR level: half the cost of a call per pair (measured)
_jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def _corners_kernel(boxes, used, cx, cz):
    """Footprint corners of the ``used (N,)`` rows of ``boxes (N, 7)`` into ``cx, cz (N, 4)``
    (the local corners ``(-l, w), (-l, -w), (l, -w), (l, w) / 2`` rotated by ``R(ry)``,
    counter-clockwise)."""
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
    ``u = (ux, uz)`` separates, ``u`` pointing from ``a`` to ``b`` (e.g. the centre difference of
    disjoint bounding circles). ``slope (16,)``, ``top, bottom (4,)``: scratch.

    In the frame where ``u`` is the x axis, every ``w_ij = b_j - a_i`` points right and has slope
    ``s_ij = w_z / w_x``. The upper bridge has slope ``min_i max_j s_ij`` (``a_up`` the
    minimising ``i``, ``b_up`` its maximising ``j``: every ``a_i`` lies below it, so its tangent
    to ``b`` is at least as steep), the lower bridge ``max_i min_j s_ij``. The hull is
    ``a_lo -> b_lo``, ``b``'s chain to ``b_up``, ``b_up -> a_up``, ``a``'s chain back to
    ``a_lo``. Ties mean collinear points: every choice then gives the same area.
    """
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


def _shape(a, b):
    """The broadcast shape of the boxes ``a (..., 7)`` and ``b (..., 7)`` without the last axis."""
    return np.broadcast_shapes(tuple(a.shape[:-1]), tuple(b.shape[:-1]))


def _run_kernel(kind: int, a, b, ia, ib):
    out = np.empty(len(ia))
    _overlap_kernel(np.ascontiguousarray(a, dtype=np.float64),
                    np.ascontiguousarray(b, dtype=np.float64),
                    np.ascontiguousarray(ia, dtype=np.int64),
                    np.ascontiguousarray(ib, dtype=np.int64), kind, out)
    return out


def _overlap_numpy(name: str, a, b):
    """Elementwise overlap measure ``name`` (a key of ``_KERNEL``) of broadcastable numpy
    boxes -> ``(...)``, in the boxes' floating dtype (float64 otherwise)."""
    shape = _shape(a, b)
    out = _run_kernel(_KERNEL[name], a.reshape(-1, 7), b.reshape(-1, 7),
                      _box_index(a, shape), _box_index(b, shape)).reshape(shape)
    real = np.result_type(a.dtype, b.dtype)
    return out.astype(real, copy=False) if np.issubdtype(real, np.floating) else out
