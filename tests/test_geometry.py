"""Box geometry: conventions, angles, footprints, intersection / hull areas, IoU and GIoU."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from trackenv import geometry as G


def _boxes(rng, n, *, spread=4.0):
    """Random internal-order boxes ``(x, y, z, ry, l, w, h)``."""
    b = np.zeros((n, 7))
    b[:, 0] = rng.uniform(-spread, spread, n)
    b[:, 1] = rng.uniform(-1, 1, n)
    b[:, 2] = rng.uniform(-spread, spread, n)
    b[:, 3] = rng.uniform(-math.pi, math.pi, n)
    b[:, 4] = rng.uniform(0.5, 5, n)
    b[:, 5] = rng.uniform(0.5, 3, n)
    b[:, 6] = rng.uniform(0.5, 2, n)
    return b


def _clip_reference(subject, clip):
    """Sutherland-Hodgman clipping of CCW polygons (lists of points), loop by loop."""
    def inside(p, c1, c2):
        return (c2[0] - c1[0]) * (p[1] - c1[1]) > (c2[1] - c1[1]) * (p[0] - c1[0])

    def crossing(c1, c2, s, e):
        dc = (c1[0] - c2[0], c1[1] - c2[1])
        dp = (s[0] - e[0], s[1] - e[1])
        n1 = c1[0] * c2[1] - c1[1] * c2[0]
        n2 = s[0] * e[1] - s[1] * e[0]
        n3 = 1.0 / (dc[0] * dp[1] - dc[1] * dp[0])
        return ((n1 * dp[0] - n2 * dc[0]) * n3, (n1 * dp[1] - n2 * dc[1]) * n3)

    out = list(subject)
    c1 = clip[-1]
    for c2 in clip:
        if not out:
            return []
        inp, out, s = out, [], out[-1]
        for e in inp:
            if inside(e, c1, c2):
                if not inside(s, c1, c2):
                    out.append(crossing(c1, c2, s, e))
                out.append(e)
            elif inside(s, c1, c2):
                out.append(crossing(c1, c2, s, e))
            s = e
        c1 = c2
    return out


def _shoelace(poly):
    if len(poly) < 3:
        return 0.0
    p = np.asarray(poly)
    q = np.roll(p, -1, 0)
    return abs(float((p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]).sum())) / 2


def _corners(boxes):
    """Ground-plane corners ``(N, 4, 2)`` in ``(x, z)``, counter-clockwise: the local corners
    ``(-l, w), (-l, -w), (l, -w), (l, w) / 2`` through ``R(ry) = [[c, 0, s], [0, 1, 0], [-s, 0,
    c]]`` (KITTI's rotation, written out here as the references' input)."""
    out = []
    for x, y, z, ry, length, w, _ in boxes:
        cs, sn = math.cos(ry), math.sin(ry)
        rot = np.array([[cs, 0, sn], [0, 1, 0], [-sn, 0, cs]])
        hl = length / 2
        local = np.array([[-hl, 0, w / 2], [-hl, 0, -w / 2], [hl, 0, -w / 2], [hl, 0, w / 2]])
        out.append((local @ rot.T + [x, y, z])[:, [0, 2]])
    return np.array(out)


def _clip_closed(subject, clip):
    """Sutherland-Hodgman clipping of CCW polygons with a closed inside test and the crossing
    ``s + t (e - s)``, ``t = f_s / (f_s - f_e)`` (well defined where exactly one end is inside,
    so also for collinear edges): a plain-Python reference for awkward pairs."""
    out = list(subject)
    for j in range(len(clip)):
        c1, c2 = clip[j], clip[(j + 1) % len(clip)]

        def side(p, c1=c1, c2=c2):
            return (c2[0] - c1[0]) * (p[1] - c1[1]) - (c2[1] - c1[1]) * (p[0] - c1[0])

        inp, out = out, []
        if not inp:
            return []
        s = inp[-1]
        for e in inp:
            fs, fe = side(s), side(e)
            if (fe >= 0) != (fs >= 0):
                t = fs / (fs - fe)
                out.append((s[0] + t * (e[0] - s[0]), s[1] + t * (e[1] - s[1])))
            if fe >= 0:
                out.append(e)
            s = e
    return out


def _reference_measures(a, b):
    """Every overlap measure of paired boxes ``a, b (P, 7)`` from the plain-Python clipping
    (:func:`_clip_closed`) and scipy's convex hull: ``{name: (P,)}``."""
    ca, cb = _corners(a), _corners(b)
    inter = np.array([_shoelace(_clip_closed([tuple(p) for p in pa], [tuple(p) for p in pb]))
                      for pa, pb in zip(ca, cb, strict=True)])
    hull = np.array([ConvexHull(np.vstack([pa, pb])).volume for pa, pb in zip(ca, cb,
                                                                                strict=True)])
    union_bev = a[:, 4] * a[:, 5] + b[:, 4] * b[:, 5] - inter
    top = np.maximum(a[:, 1] - a[:, 6], b[:, 1] - b[:, 6])  # y down: a box spans y - h .. y
    overlap = np.maximum(np.minimum(a[:, 1], b[:, 1]) - top, 0.0)
    extent = np.maximum(a[:, 1], b[:, 1]) - np.minimum(a[:, 1] - a[:, 6], b[:, 1] - b[:, 6])
    inter_3d = inter * overlap
    union_3d = a[:, 4] * a[:, 5] * a[:, 6] + b[:, 4] * b[:, 5] * b[:, 6] - inter_3d
    return {"footprint_intersection": inter, "footprint_hull_area": hull,
            "iou_bev": inter / union_bev, "giou_bev": inter / union_bev - (hull - union_bev) / hull,
            "iou_3d": inter_3d / union_3d,
            "giou_3d": inter_3d / union_3d - (hull * extent - union_3d) / (hull * extent)}


def test_file_internal_round_trip():
    file_box = np.array([[1.5, 1.8, 4.2, 10.0, -1.0, 20.0, 0.3]])  # h w l x y z ry
    internal = G.file_to_internal(file_box)
    np.testing.assert_array_equal(internal, [[10.0, -1.0, 20.0, 0.3, 4.2, 1.8, 1.5]])
    np.testing.assert_array_equal(G.internal_to_file(internal), file_box)
    t = torch.tensor(file_box)
    assert torch.equal(G.internal_to_file(G.file_to_internal(t)), t)


@given(st.floats(-3 * math.pi + 1e-9, 3 * math.pi - 1e-9))
def test_wrap_angle_one_step(a):
    w = float(G.wrap_angle(np.float64(a)))
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(st.floats(-3 * math.pi + 1e-6, 3 * math.pi - 1e-6),
       st.floats(-3 * math.pi + 1e-6, 3 * math.pi - 1e-6))
def test_orientation_correction_makes_angles_acute(pre, obs):
    new_pre, new_obs = G.orientation_correction(np.float64(pre), np.float64(obs))
    assert float(new_obs) == float(G.wrap_angle(np.float64(obs)))
    assert abs(float(new_obs) - float(new_pre)) <= math.pi / 2 + 1e-9
    turns = (float(new_pre) - float(G.wrap_angle(np.float64(pre)))) / math.pi
    assert abs(turns - round(turns)) < 1e-9  # only flips by multiples of pi


@settings(max_examples=200, deadline=None)
@given(st.floats(-3 * math.pi + 1e-6, 3 * math.pi - 1e-6),
       st.floats(-3 * math.pi + 1e-6, 3 * math.pi - 1e-6),
       st.sampled_from([np.float32, np.float64]))
def test_compiled_angle_formulas_equal_the_array_ones_bitwise(pre, obs, dtype):
    angles = np.array([G.PI, G.TWO_PI, G.HALF_PI, G.THREE_HALF_PI], dtype=dtype)
    pre, obs = dtype(pre), dtype(obs)
    want_pre, want_obs = G.orientation_correction(np.array([pre]), np.array([obs]))
    got_pre, got_obs = G.orientation_correction_scalar(pre, obs, angles)
    assert (got_pre, got_obs) == (want_pre[0], want_obs[0])
    assert G.wrap_angle_scalar(pre, angles[0], angles[1]) == G.wrap_angle(np.array([pre]))[0]


def test_orientation_correction_cases():
    pre, obs = G.orientation_correction(np.array([0.1, 3.0, -3.0]), np.array([0.2, 0.1, 3.0]))
    np.testing.assert_allclose(pre, [0.1, 3.0 - math.pi, -3.0 + 2 * math.pi])
    np.testing.assert_allclose(obs, [0.2, 0.1, 3.0])


def test_angle_functions_keep_float32():
    for fn in (G.wrap_angle, lambda a: G.orientation_correction(a, a * 0.5 + 3.0)[0]):
        a = np.array([-4.0, -1.0, 0.5, 3.5], dtype=np.float32)
        assert fn(a).dtype == np.float32
        assert fn(torch.tensor(a)).dtype == torch.float32


def test_yaw_difference_correction():
    d = G.yaw_difference_correction(np.array([0.3, 2.0, -2.0]))
    np.testing.assert_allclose(d, [0.3, 2.0 - math.pi, -2.0 + math.pi])


def test_corners_of_the_compiled_loop_follow_the_kitti_rotation():
    """A box's footprint is the KITTI-rotated rectangle: its IoU with the reference corners'
    boxes is 1 for every yaw, and a quarter turn of a 4 x 2 box about its centre leaves a 2 x 2
    overlap."""
    rng = np.random.default_rng(0)
    boxes = _boxes(rng, 20)
    corners = _corners(boxes)
    np.testing.assert_allclose([_shoelace(c) for c in corners], boxes[:, 4] * boxes[:, 5],
                               rtol=1e-12)
    inter = G.footprint_intersection(boxes, boxes)
    np.testing.assert_allclose(inter, boxes[:, 4] * boxes[:, 5], rtol=1e-12)
    box = np.array([[1.0, 0.0, 2.0, 0.3, 4.0, 2.0, 1.0]])
    turned = box + [0, 0, 0, math.pi / 2, 0, 0, 0]
    assert float(G.footprint_intersection(box, turned)[0]) == pytest.approx(4.0, abs=1e-12)


def test_intersection_and_hull_against_references():
    rng = np.random.default_rng(1)
    a, b = _boxes(rng, 20), _boxes(rng, 25)
    inter = G.pairwise(G.footprint_intersection, a, b)
    hull = G.pairwise(G.footprint_hull_area, a, b)
    ca, cb = _corners(a), _corners(b)
    for i in range(len(a)):
        for j in range(len(b)):
            ref = _shoelace(_clip_reference([tuple(p) for p in ca[i]], [tuple(p) for p in cb[j]]))
            assert inter[i, j] == pytest.approx(ref, abs=1e-10)
            ref_hull = ConvexHull(np.vstack([ca[i], cb[j]])).volume
            assert hull[i, j] == pytest.approx(ref_hull, abs=1e-10)
    assert (inter > 0).sum() > 50  # the sample really exercises overlaps


def test_two_bridge_hull_of_separated_boxes():
    """Pairs with disjoint bounding circles take the two-bridge hull in the compiled loop: it
    equals scipy's hull, parallel lane-aligned pairs (collinear edges) included."""
    rng = np.random.default_rng(4)
    a, b = _boxes(rng, 40, spread=30.0), _boxes(rng, 40, spread=30.0)
    b[:10, 3] = a[:10, 3]  # some parallel, lane-aligned pairs: collinear edges
    b[:10, 2], b[:10, 5] = a[:10, 2], a[:10, 5]
    hull = G.pairwise(G.footprint_hull_area, a, b)
    ca, cb = _corners(a), _corners(b)
    pairs = [(i, i) for i in range(10)] + [tuple(p) for p in rng.integers(0, 40, (300, 2))]
    for i, j in pairs:
        ref = ConvexHull(np.vstack([ca[i], cb[j]])).volume
        assert hull[i, j] == pytest.approx(ref, rel=1e-12, abs=1e-9)
    apart = G.pairwise(G.footprint_intersection, a, b) == 0
    assert apart[tuple(np.array(pairs).T)].sum() > 200  # most pairs are far apart


def _awkward_pairs(rng, n):
    """Boxes ``a, b (n, 7)`` pairwise: identical, rotated by 90 degrees, nested, sharing an
    edge, touching at a corner, far apart and random."""
    a = _boxes(rng, n)
    b = _boxes(rng, n)
    kind = np.arange(n) % 7
    b[kind == 0] = a[kind == 0]
    rot = kind == 1
    b[rot] = a[rot]
    b[rot, 3] += math.pi / 2
    nest = kind == 2
    b[nest] = a[nest]
    b[nest, 4:7] *= 0.5
    edge = kind == 3  # same yaw and width, shifted by exactly one length along the box axis
    b[edge] = a[edge]
    b[edge, 0] += a[edge, 4] * np.cos(a[edge, 3])
    b[edge, 2] -= a[edge, 4] * np.sin(a[edge, 3])
    corner = kind == 4  # axis-aligned unit squares meeting at one corner
    a[corner, 3] = b[corner, 3] = 0.0
    a[corner, 4:6] = b[corner, 4:6] = 1.0
    b[corner, 0], b[corner, 2] = a[corner, 0] + 1.0, a[corner, 2] + 1.0
    far = kind == 5
    b[far, 0] += 40.0
    return a, b


def test_compiled_loop_matches_the_references_on_awkward_pairs():
    """Every overlap measure equals the plain-Python clipping and scipy's hull (float64) on
    awkward pairs (identical, quarter-turned, nested, sharing an edge or a corner, far apart,
    random), elementwise and for all pairs of a crowded scene; ``gathered`` equals
    gather-then-call."""
    rng = np.random.default_rng(7)
    a, b = _awkward_pairs(rng, 350)
    crowd_a, crowd_b = _boxes(rng, 12, spread=6.0), _boxes(rng, 14, spread=6.0)
    ia, ib = np.meshgrid(np.arange(12), np.arange(14), indexing="ij")
    want = _reference_measures(a, b)
    want_crowd = _reference_measures(crowd_a[ia.ravel()], crowd_b[ib.ravel()])
    for name in want:
        fn = getattr(G, name)
        np.testing.assert_allclose(fn(a, b), want[name], rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(G.pairwise(fn, crowd_a, crowd_b).ravel(), want_crowd[name],
                                   rtol=1e-12, atol=1e-12, err_msg=name)
    ia, ib = rng.integers(0, 12, 500), rng.integers(0, 14, 500)
    np.testing.assert_allclose(G.gathered("giou_3d", crowd_a, crowd_b, ia, ib),
                               G.giou_3d(crowd_a[ia], crowd_b[ib]), rtol=0, atol=0)
    assert G.gathered("giou_3d", crowd_a, crowd_b, ia[:0], ib[:0]).shape == (0,)


def test_compiled_loop_keeps_the_float_dtype():
    rng = np.random.default_rng(8)
    a, b = _boxes(rng, 4).astype(np.float32), _boxes(rng, 5).astype(np.float32)
    assert G.pairwise("giou_3d", a, b).dtype == np.float32
    assert G.pairwise("iou_bev", a.astype(np.float64), b).dtype == np.float64


def test_hull_of_degenerate_corner_sets():
    """Duplicate corners (identical boxes), collinear ones (boxes side by side) and corners
    inside the other footprint (nested boxes) leave the hull as it is."""
    unit = np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])
    assert float(G.footprint_hull_area(unit, unit)[0]) == pytest.approx(1.0, abs=1e-12)
    beside = unit + [1.0, 0, 0, 0, 0, 0, 0]
    assert float(G.footprint_hull_area(unit, beside)[0]) == pytest.approx(2.0, abs=1e-12)
    big = unit * [1, 1, 1, 1, 4, 4, 1]
    assert float(G.footprint_hull_area(big, unit + [0.5, 0, 0.5, 0, 0, 0, 0])[0]) \
        == pytest.approx(16.0, abs=1e-12)


def test_iou_known_values():
    unit = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    shifted = unit + [0.5, 0, 0, 0, 0, 0, 0]
    assert float(G.iou_3d(unit, shifted)) == pytest.approx(1 / 3)
    assert float(G.iou_bev(unit, shifted)) == pytest.approx(1 / 3)
    gap = unit + [2.0, 0, 0, 0, 0, 0, 0]  # 1 m gap: I = 0, U = 2, C = 3 x 1
    assert float(G.iou_3d(unit, gap)) == 0.0
    assert float(G.giou_3d(unit, gap)) == pytest.approx(-1 / 3)
    assert float(G.giou_bev(unit, gap)) == pytest.approx(-1 / 3)
    above = unit + [0, -2.0, 0, 0, 0, 0, 0]  # y down: 1 m above, same footprint
    assert float(G.iou_bev(unit, above)) == pytest.approx(1.0)
    assert float(G.giou_3d(unit, above)) == pytest.approx(-1 / 3)  # union height 3
    assert float(G.center_distance_3d(unit, above)) == pytest.approx(2.0)
    assert float(G.center_distance_bev(unit, above)) == 0.0
    tall = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 4.0])  # centroid at y - h/2
    assert float(G.center_distance_3d(unit, tall)) == pytest.approx(1.5)


@settings(deadline=None, max_examples=20)
@given(st.integers(0, 2**31 - 1))
def test_iou_giou_properties(seed):
    rng = np.random.default_rng(seed)
    a, b = _boxes(rng, 6), _boxes(rng, 7)
    for name in ("iou_3d", "iou_bev", "giou_3d", "giou_bev"):
        ab, ba = G.pairwise(name, a, b), G.pairwise(name, b, a)
        np.testing.assert_allclose(ab, ba.T, atol=1e-12)  # symmetric
        np.testing.assert_allclose(np.diag(G.pairwise(name, a, a)), 1.0, atol=1e-9)
        assert (ab <= 1 + 1e-12).all()
        low = 0.0 if name.startswith("iou") else -1.0
        assert (ab >= low - 1e-12).all()
    iou, giou = G.pairwise("iou_3d", a, b), G.pairwise("giou_3d", a, b)
    assert (giou <= iou + 1e-12).all()
    moved = a + [13.0, 0.7, -5.0, 0, 0, 0, 0]  # translation invariance
    np.testing.assert_allclose(
        G.pairwise("giou_3d", moved, b + [13.0, 0.7, -5.0, 0, 0, 0, 0]), giou, atol=1e-9)


def test_centre_distances_agree_on_numpy_and_torch():
    rng = np.random.default_rng(2)
    a, b = _boxes(rng, 8), _boxes(rng, 9)
    for name in ("dist_3d", "dist_bev"):
        got = G.pairwise(name, torch.tensor(a, requires_grad=True), torch.tensor(b))
        np.testing.assert_array_equal(got.detach().numpy(), G.pairwise(name, a, b))
        assert got.requires_grad


def test_batched_pairwise_shapes():
    rng = np.random.default_rng(3)
    a = _boxes(rng, 2 * 3).reshape(2, 3, 7)
    b = _boxes(rng, 2 * 5).reshape(2, 5, 7)
    out = G.pairwise("giou_3d", a, b)
    assert out.shape == (2, 3, 5)
    np.testing.assert_array_equal(out[1], G.pairwise("giou_3d", a[1], b[1]))
    with pytest.raises(ValueError, match="unknown box measure"):
        G.pairwise("nope", a, b)
