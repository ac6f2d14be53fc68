"""3D IoU of KITTI camera-style boxes (``trackenv.metrics.iou``): exact cases and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackenv import geometry
from trackenv.metrics.iou import (
    _clipped_areas,
    clip_convex,
    footprint_xz,
    iou_3d,
    iou_3d_matrix,
    polygon_area,
)

H, W, L = 1.5, 2.0, 4.0  # a 4 x 2 footprint, 1.5 high: volume 12


def box(x=0.0, y=0.0, z=0.0, ry=0.0, h=H, w=W, length=L):
    """A box in the files' order (h, w, l, x, y, z, ry)."""
    return np.array([h, w, length, x, y, z, ry])


def iou(a, b) -> float:
    return float(iou_3d(a[None], b[None])[0])


def test_identical_box_is_one():
    assert iou(box(), box()) == pytest.approx(1.0, abs=1e-12)


def test_shift_along_length():
    # overlap 3 x 2 x 1.5 = 9, union 24 - 9 = 15
    assert iou(box(), box(x=1.0)) == pytest.approx(9 / 15, abs=1e-12)


def test_shift_along_width():
    # ry = 0: the width runs along z; overlap 4 x 1 x 1.5 = 6, union 18
    assert iou(box(), box(z=1.0)) == pytest.approx(6 / 18, abs=1e-12)


def test_shift_along_height():
    # y is the bottom, pointing down: [-1.5, 0] and [-1.0, 0.5] overlap by 1; 8 / (24 - 8)
    assert iou(box(), box(y=0.5)) == pytest.approx(8 / 16, abs=1e-12)


def test_quarter_turn_crosses():
    # 4 x 2 and 2 x 4 about the same centre: a 2 x 2 overlap, 6 / (24 - 6)
    assert iou(box(), box(ry=math.pi / 2)) == pytest.approx(6 / 18, abs=1e-12)


def test_half_turn_is_the_same_box():
    assert iou(box(x=3.0, z=-2.0, ry=0.3), box(x=3.0, z=-2.0, ry=0.3 + math.pi)) == pytest.approx(
        1.0, abs=1e-12
    )


def test_square_and_diamond():
    # a 2 x 2 square and the same square turned 45 degrees: a regular octagon of area 8 (sqrt2 - 1)
    a, b = box(w=2.0, length=2.0, h=1.0), box(w=2.0, length=2.0, h=1.0, ry=math.pi / 4)
    area = 8 * (math.sqrt(2) - 1)
    assert iou(a, b) == pytest.approx(area / (8 - area), abs=1e-12)


def test_disjoint_and_touching_are_zero():
    assert iou(box(), box(x=10.0)) == 0.0
    assert iou(box(), box(x=4.0)) == 0.0  # sharing an edge only (strict inside test)
    assert iou(box(), box(y=-1.5)) == 0.0  # stacked: no height overlap


def test_footprint_is_counter_clockwise_and_rotated():
    corners = footprint_xz(box(x=1.0, z=2.0, ry=math.pi / 2))
    # R(pi/2) maps local (x, z) to (z, -x): the length now runs along z
    np.testing.assert_allclose(corners.max(axis=0) - corners.min(axis=0), [W, L], atol=1e-12)
    x, z = corners[:, 0], corners[:, 1]
    signed = 0.5 * np.sum(x * np.roll(z, -1) - z * np.roll(x, -1))
    assert signed == pytest.approx(L * W)  # positive: counter-clockwise


def test_clip_counts_and_area():
    a = footprint_xz(box(w=2.0, length=2.0))[None]
    b = footprint_xz(box(w=2.0, length=2.0, ry=math.pi / 4))[None]
    poly, count = clip_convex(a, b)
    assert count[0] == 8
    assert polygon_area(poly, count)[0] == pytest.approx(8 * (math.sqrt(2) - 1))
    far = footprint_xz(box(x=9.0))[None]
    poly, count = clip_convex(a, far)
    assert count[0] == 0 and polygon_area(poly, count)[0] == 0.0


def test_matrix_matches_pairs():
    rng = np.random.default_rng(3)
    a = np.column_stack([rng.uniform(1, 2, 6), rng.uniform(1.5, 2.5, 6), rng.uniform(3, 5, 6),
                         rng.uniform(-3, 3, 6), rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6),
                         rng.uniform(-3, 3, 6)])
    b = a[::-1] + 0.3
    m = iou_3d_matrix(a, b)
    assert m.shape == (6, 6)
    for i in range(6):
        for j in range(6):
            assert m[i, j] == iou(a[i], b[j])


def test_paired_shapes_must_agree():
    with pytest.raises(ValueError, match="equal shapes"):
        iou_3d(np.zeros((2, 7)), np.zeros((3, 7)))


coord = st.floats(-50, 50, allow_nan=False)
size = st.floats(0.3, 6.0, allow_nan=False)
yaw = st.floats(-math.pi, math.pi, allow_nan=False)
boxes = st.builds(lambda h, w, l_, x, y, z, r: box(x, y, z, r, h, w, l_),
                  size, size, size, coord, st.floats(-3, 3), coord, yaw)
near_pairs = st.tuples(boxes, st.floats(-3, 3), st.floats(-1, 1), st.floats(-3, 3), yaw, size,
                       size, size)


def _partner(pair):
    a, dx, dy, dz, r, h, w, l_ = pair
    return a, box(a[3] + dx, a[4] + dy, a[5] + dz, r, h, w, l_)


@settings(max_examples=200, deadline=None)
@given(near_pairs)
def test_iou_symmetric_and_bounded(pair):
    a, b = _partner(pair)
    ab, ba = iou(a, b), iou(b, a)
    assert 0.0 <= ab <= 1.0 + 1e-12
    assert ab == pytest.approx(ba, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(boxes)
def test_iou_of_a_box_with_itself_is_one(b):
    assert iou(b, b) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(near_pairs, st.floats(-100, 100), st.floats(-5, 5), st.floats(-100, 100))
def test_iou_invariant_to_common_translation(pair, tx, ty, tz):
    a, b = _partner(pair)
    shift = np.array([0, 0, 0, tx, ty, tz, 0])
    assert iou(a + shift, b + shift) == pytest.approx(iou(a, b), abs=1e-9)


# ----------------------------------------------------------------------------- the tracker's IoU
#
# The evaluation's 3D IoU (this module, written as the reference evaluation computes it: strict
# inside test) and the tracker's (trackenv.geometry.iou_3d: the compiled loop, closed inside
# test, another clipping order) are two implementations of one number; both run in float64.
# They agree to IOU_TOLERANCE: a clipped vertex is off by a few ulps of the coordinates
# (|x|, |z| <= 250 m here: ulp 5.7e-14), so an intersection area is off by about the
# footprint's perimeter (< 30 m) times that (~1e-11 m^2), over volumes of at least 0.2^3 m^3
# and areas of at least 0.04 m^2: below 1e-9 with a margin. Where the two inside tests differ
# (boxes that touch along an edge or at a corner) the area they disagree on is of that same
# rounding size. The evaluation keeps its own so that its numbers stay those of the reference.

IOU_TOLERANCE = 1e-9
far_coord = st.floats(-200, 200, allow_nan=False)
small_or_large = st.floats(0.2, 8.0, allow_nan=False)
any_yaw = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
anywhere = st.builds(lambda h, w, l_, x, y, z, r: box(x, y, z, r, h, w, l_), small_or_large,
                     small_or_large, small_or_large, far_coord, st.floats(-3, 3), far_coord,
                     any_yaw)


def _degenerate(a, kind: int, shift: float):
    """A partner of ``a`` (file order): 0 the same box, 1 a quarter turn, 2 a half turn, 3 the
    next box along its length (sharing an edge), 4 stacked on it (sharing a face), 5 touching
    at a corner, 6 moved by ``shift`` m (tiny or not)."""
    h, w, length, x, y, z, ry = a
    c, s = math.cos(ry), math.sin(ry)  # the length runs along (c, -s) in (x, z)
    if kind == 1:
        return box(x, y, z, ry + math.pi / 2, h, w, length)
    if kind == 2:
        return box(x, y, z, ry + math.pi, h, w, length)
    if kind == 3:
        return box(x + length * c, y, z - length * s, ry, h, w, length)
    if kind == 4:
        return box(x, y - h, z, ry, h, w, length)
    if kind == 5:  # the corner (l/2, -w/2) of a on the corner (-l/2, w/2) of b
        dx, dz = length * c - w * s, -length * s - w * c
        return box(x + dx, y, z + dz, ry, h, w, length)
    if kind == 6:
        return box(x + shift, y, z - shift, ry, h, w, length)
    return a.copy()


def _tracker_iou(a, b) -> float:
    return float(geometry.iou_3d(geometry.file_to_internal(a), geometry.file_to_internal(b)))


@settings(max_examples=300, deadline=None)
@given(anywhere, anywhere)
def test_the_tracker_iou_agrees_with_the_evaluation_on_random_pairs(a, b):
    assert abs(iou(a, b) - _tracker_iou(a, b)) <= IOU_TOLERANCE


@settings(max_examples=300, deadline=None)
@given(near_pairs)
def test_the_tracker_iou_agrees_with_the_evaluation_on_overlapping_pairs(pair):
    a, b = _partner(pair)
    assert abs(iou(a, b) - _tracker_iou(a, b)) <= IOU_TOLERANCE


@settings(max_examples=400, deadline=None)
@given(anywhere, st.integers(0, 6), st.sampled_from([1e-9, 1e-3, 0.5, 3.0]))
def test_the_tracker_iou_agrees_with_the_evaluation_on_degenerate_pairs(a, kind, shift):
    b = _degenerate(a, kind, shift)
    assert abs(iou(a, b) - _tracker_iou(a, b)) <= IOU_TOLERANCE


def test_a_box_and_its_half_turn_is_one_where_rounding_keeps_extra_vertices():
    """A car and its half turn (the same footprint, corners in another order): rounding on the
    shared edges keeps more than one new vertex in a clip step, which overflowed the padded
    polygon (IndexError) before the clip's width followed the vertex count."""
    a = np.array([[1.5, 1.8, 4.2, 1.45, 0.0, -5.64, 0.59]])
    b = a.copy()
    b[0, 6] += math.pi
    assert iou_3d(a, b)[0] == pytest.approx(1.0, abs=1e-9)
    assert abs(iou_3d(a, b)[0] - _tracker_iou(a[0], b[0])) <= IOU_TOLERANCE


def _random_boxes(rng, n: int, reach: float) -> np.ndarray:
    """``(n, 7)`` boxes (file order) of car-like sizes, centres within ``reach`` m, any yaw."""
    return np.column_stack([rng.uniform(0.2, 3, n), rng.uniform(0.5, 3, n),
                            rng.uniform(0.5, 6, n), rng.uniform(-reach, reach, n),
                            rng.uniform(-1, 1, n), rng.uniform(-reach, reach, n),
                            rng.uniform(-math.pi, math.pi, n)])


def test_the_two_ious_agree_on_a_batch_elementwise():
    n = 20000
    a = _random_boxes(np.random.default_rng(11), n, reach=4)
    b = np.array([_degenerate(row, k % 8, 0.25) for k, row in enumerate(a[:2000])] + list(
        a[2000:][::-1]))
    got = geometry.iou_3d(geometry.file_to_internal(a), geometry.file_to_internal(b))
    want = iou_3d(a, b)
    assert (want > 0).sum() > 1500  # overlaps exercised
    np.testing.assert_allclose(got, want, rtol=0, atol=IOU_TOLERANCE)


def _areas_both_ways(a, b):
    fa, fb = footprint_xz(a), footprint_xz(b)
    poly, count = clip_convex(fa, fb)
    return polygon_area(poly, count), _clipped_areas(fa, fb), count


def test_the_compiled_clip_gives_the_array_forms_bits():
    """The evaluation runs the compiled copy (``iou_3d``); the array form stays beside it."""
    rng, n = np.random.default_rng(12), 6000
    a = _random_boxes(rng, n, reach=40)
    near = a[rng.permutation(n)].copy()
    near[:, [3, 5]] = a[:, [3, 5]] + rng.normal(0, 1.5, (n, 2))
    kinds = [_degenerate(row, k % 7, 10.0 ** -(k % 10)) for k, row in enumerate(a[:2000])]
    for b in (near, np.array(kinds + list(near[2000:]))):
        for size in (1, 7, 100, n):  # the padded width depends on each chunk's pairs
            for lo in range(0, n, max(size, n // 5)):
                want, got, count = _areas_both_ways(a[lo:lo + size], b[lo:lo + size])
                assert (want == got).all()
    half = a.copy()
    half[:, 6] += math.pi  # rounding on the shared edges keeps more than 8 vertices
    want, got, count = _areas_both_ways(a, half)
    assert (count > 8).any() and (want == got).all()
