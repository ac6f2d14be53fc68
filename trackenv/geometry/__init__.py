"""Box geometry of the AB3DMOT / KITTI camera-style convention, batched.

Boxes (``docs/evaluation-spec.md``, box geometry): ``(x, y, z)`` is the bottom centre, ``y``
the vertical axis pointing down, ``(x, z)`` the ground plane, ``ry`` the yaw about ``y`` with
rotation ``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``. Files store ``(h, w, l, x, y, z, ry)``; the
tracker works in the internal order ``(x, y, z, ry, l, w, h)`` (:func:`file_to_internal`).

Modules: :mod:`~trackenv.geometry.boxes` (conventions, the yaw formulas on numpy or torch and
their compiled copies for one value), :mod:`~trackenv.geometry.measures` (IoU, GIoU, centre
distances; elementwise, :func:`pairwise` ``a (..., D, 7)`` against ``b (..., K, 7)`` ->
``(..., D, K)``, :func:`gathered` the pairs ``(a[ia], b[ib])`` of index arrays),
:mod:`~trackenv.geometry.box_kernels` (the compiled overlap loop),
:mod:`~trackenv.geometry.ego_motion` (the tracks moved into the receiver's new frame).

The overlap measures run on numpy in one compiled loop over pairs (numba), each box's corners
computed once; pairs whose bounding circles meet are clipped (Sutherland-Hodgman) and their
hull found by Andrew's monotone chain, the others (most) have no intersection and a two-bridge
hull. They carry no gradient: association computes its indices without one. The evaluation's
3D IoU (:func:`trackenv.metrics.iou_3d`, written as the reference evaluation computes it) is
tested equal to :func:`iou_3d` within rounding (tests/test_metrics_iou.py).
"""

from trackenv.geometry.boxes import (
    HALF_PI,
    PI,
    THREE_HALF_PI,
    TWO_PI,
    file_to_internal,
    internal_to_file,
    orientation_correction,
    orientation_correction_scalar,
    wrap_angle,
    wrap_angle_scalar,
    yaw_difference_correction,
)
from trackenv.geometry.measures import (
    MEASURES,
    center_distance_3d,
    center_distance_bev,
    footprint_hull_area,
    footprint_intersection,
    gathered,
    giou_3d,
    giou_bev,
    iou_3d,
    iou_bev,
    pairwise,
)

__all__ = [
    "PI",
    "TWO_PI",
    "HALF_PI",
    "THREE_HALF_PI",
    "file_to_internal",
    "internal_to_file",
    "wrap_angle",
    "orientation_correction",
    "wrap_angle_scalar",
    "orientation_correction_scalar",
    "yaw_difference_correction",
    "footprint_intersection",
    "footprint_hull_area",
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
