"""Box measures (IoU, GIoU, centre distances): elementwise, pairwise and gathered.

Every measure is elementwise over broadcastable boxes ``a (..., 7)``, ``b (..., 7)`` (internal
order) -> ``(...)``; for all pairs pass ``a[..., :, None, :]`` and ``b[..., None, :, :]`` (or
use :func:`pairwise`). The overlap measures run in one compiled loop over the pairs
(:mod:`trackenv.geometry.box_kernels`) on numpy arrays, without gradients (the tracker
associates without them); the centre distances are array formulas on numpy or torch.
"""

from __future__ import annotations

import numpy as np

from trackenv.backend import backend_for
from trackenv.geometry.box_kernels import _KERNEL, _overlap_numpy, _run_kernel


def footprint_intersection(a, b):
    """Ground-plane intersection area ``(...)`` of the footprints of boxes ``a`` and ``b``.

    Only pairs whose bounding circles meet are clipped; the others are exactly 0.
    """
    return _overlap_numpy("footprint_intersection", np.asarray(a), np.asarray(b))


def footprint_hull_area(a, b):
    """Area ``(...)`` of the convex hull of both footprints (8 corners)."""
    return _overlap_numpy("footprint_hull_area", np.asarray(a), np.asarray(b))


def iou_bev(a, b):
    """Bird's-eye-view IoU of the footprints: ``I / (la wa + lb wb - I)``."""
    return _overlap_numpy("iou_bev", np.asarray(a), np.asarray(b))


def giou_bev(a, b):
    """BEV GIoU: ``I / U - (C - U) / C`` with ``C`` the hull area of both footprints."""
    return _overlap_numpy("giou_bev", np.asarray(a), np.asarray(b))


def iou_3d(a, b):
    """3D IoU: ``I = area * height_overlap``, ``IoU = I / (Va + Vb - I)``; a box spans ``y - h``
    (top) to ``y`` (bottom)."""
    return _overlap_numpy("iou_3d", np.asarray(a), np.asarray(b))


def giou_3d(a, b):
    """3D GIoU: ``IoU3D - (C - U) / C``, ``U = Va + Vb - I``,
    ``C = hull area of both footprints * (max bottom - min top)``."""
    return _overlap_numpy("giou_3d", np.asarray(a), np.asarray(b))


def center_distance_3d(a, b):
    """Distance of the geometric centres ``(x, y - h/2, z)`` (numpy or torch)."""
    xp = backend_for(a)
    dx = a[..., 0] - b[..., 0]
    dy = (a[..., 1] - a[..., 6] / 2.0) - (b[..., 1] - b[..., 6] / 2.0)
    dz = a[..., 2] - b[..., 2]
    return xp.sqrt(dx * dx + dy * dy + dz * dz)


def center_distance_bev(a, b):
    """Ground-plane distance of the centres ``(x, z)`` (numpy or torch)."""
    xp = backend_for(a)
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
    ``ia, ib (P,)`` (``measure`` as in :func:`pairwise`). The overlap measures run in one
    compiled loop that computes each box's corners once; the rest gathers and calls."""
    fn = _measure(measure)
    if fn.__name__ not in _KERNEL:
        return fn(a[ia], b[ib])
    return _run_kernel(_KERNEL[fn.__name__], a, b, ia, ib)
