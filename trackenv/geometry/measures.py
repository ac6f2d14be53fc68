"""Box measures (IoU, GIoU, centre distances): elementwise, pairwise and gathered."""

from __future__ import annotations

import numpy as np
import torch

from trackenv.geometry.box_kernels import _KERNEL, _overlap_numpy, _run_kernel
from trackenv.geometry.boxes import _NEAR_FLOOR, _NEAR_SLACK, _SPLIT_HULL_PAIRS, _ops, _shape
from trackenv.geometry.polygons import (
    _hull_area_disjoint_t,
    _hull_area_t,
    _intersection_area_t,
    footprint_complex,
)

# ----------------------------------------------------------------------------- box measures
#
# Every measure below is elementwise over broadcastable boxes ``a (..., 7)``, ``b (..., 7)``
# -> ``(...)``; for all pairs pass ``a[..., :, None, :]`` and ``b[..., None, :, :]`` (or use
# :func:`pairwise`). Numpy inputs of the overlap measures run in the compiled loop
# (:func:`_overlap_kernel`); torch inputs in the vectorized, differentiable code.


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


def gathered(measure, a, b, ia, ib):
    """``measure(a[ia], b[ib]) (P,)`` for boxes ``a (Na, 7)``, ``b (Nb, 7)`` and pair indices
    ``ia, ib (P,)`` (``measure`` as in :func:`pairwise`). On numpy the overlap measures run in
    one compiled loop that computes each box's corners once; the rest gathers and calls."""
    fn = _measure(measure)
    if isinstance(a, torch.Tensor) or fn.__name__ not in _KERNEL:
        return fn(a[ia], b[ib])
    return _run_kernel(_KERNEL[fn.__name__], a, b, ia, ib)
