"""Box geometry of the AB3DMOT / KITTI camera-style convention, batched, numpy or torch.

Boxes (``docs/evaluation-spec.md``, box geometry): ``(x, y, z)`` is the bottom centre, ``y``
the vertical axis pointing down, ``(x, z)`` the ground plane, ``ry`` the yaw about ``y`` with
rotation ``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``. Files store ``(h, w, l, x, y, z, ry)``; the
tracker works in the internal order ``(x, y, z, ry, l, w, h)`` (:func:`file_to_internal`).

Every function accepts numpy arrays or torch tensors and broadcasts over leading dimensions.
The measures (IoU, GIoU, distances) are elementwise over broadcastable boxes in internal order;
:func:`pairwise` evaluates ``a (..., D, 7)`` against ``b (..., K, 7)`` -> ``(..., D, K)`` and
:func:`gathered` the pairs ``(a[ia], b[ib])`` of index arrays.

Modules: :mod:`~trackenv.geometry.boxes` (conventions, angles and their compiled copies),
:mod:`~trackenv.geometry.polygons` (footprints, convex areas), :mod:`~trackenv.geometry.box_kernels`
(the compiled overlap loop), :mod:`~trackenv.geometry.measures` (IoU, GIoU, distances).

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

from trackenv.geometry.boxes import (
    FILE_TO_INTERNAL,
    HALF_PI,
    INTERNAL_TO_FILE,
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
    vertical_extents,
)
from trackenv.geometry.polygons import (
    convex_hull_area,
    convex_intersection_area,
    footprint,
    footprint_complex,
    polygon_area,
)

__all__ = [
    "FILE_TO_INTERNAL",
    "INTERNAL_TO_FILE",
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
