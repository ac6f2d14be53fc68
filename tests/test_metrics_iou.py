"""3D IoU of KITTI camera-style boxes (``trackenv.metrics.iou``): exact cases and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackenv.metrics.iou import clip_convex, footprint_xz, iou_3d, iou_3d_matrix, polygon_area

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
