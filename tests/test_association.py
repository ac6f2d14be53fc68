"""Association: affinities, threshold semantics, Hungarian / greedy matching, birth order."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from trackenv import association as A
from trackenv import geometry as G


def _boxes(rng, n):
    b = np.zeros((n, 7))
    b[:, [0, 2]] = rng.uniform(-6, 6, (n, 2))
    b[:, 1] = rng.uniform(-1, 1, n)
    b[:, 3] = rng.uniform(-math.pi, math.pi, n)
    b[:, 4:] = rng.uniform(1, 4, (n, 3))
    return b


def _best_assignment(aff):
    """Brute force: the assignment of min(D, K) pairs with the largest total affinity."""
    n_det, n_trk = aff.shape
    best, best_pairs = -np.inf, None
    if n_det <= n_trk:
        for cols in itertools.permutations(range(n_trk), n_det):
            total = aff[np.arange(n_det), cols].sum()
            if total > best:
                best, best_pairs = total, list(zip(range(n_det), cols, strict=True))
    else:
        for rows in itertools.permutations(range(n_det), n_trk):
            total = aff[rows, np.arange(n_trk)].sum()
            if total > best:
                best, best_pairs = total, list(zip(rows, range(n_trk), strict=True))
    return best, best_pairs


def test_metrics_and_threshold_semantics():
    rng = np.random.default_rng(0)
    det, trk = _boxes(rng, 4), _boxes(rng, 5)
    for metric in ("giou_3d", "iou_3d", "giou_bev", "iou_bev"):
        np.testing.assert_allclose(A.pairwise_affinity(det, trk, metric),
                                   G.pairwise(metric, det, trk))
    np.testing.assert_allclose(A.pairwise_affinity(det, trk, "dist_3d"),
                               -G.pairwise("dist_3d", det, trk))
    np.testing.assert_allclose(A.pairwise_affinity(det, trk, "dist_bev"),
                               -G.pairwise("dist_bev", det, trk))
    assert A.min_affinity("giou_3d", -0.2) == -0.2
    assert A.min_affinity("dist_3d", 2.0) == -2.0  # a distance threshold is a distance
    with pytest.raises(ValueError, match="unknown affinity metric"):
        A.min_affinity("cosine", 0.1)


def test_mahalanobis_matches_ab3dmot_formula():
    rng = np.random.default_rng(1)
    det, trk = _boxes(rng, 3), _boxes(rng, 4)
    S = rng.uniform(0.5, 3, (3, 4, 7))
    got = A.pairwise_affinity(det, trk, "mahalanobis", innovation=S)
    for d in range(3):
        for t in range(4):
            diff = det[d] - trk[t]
            diff[3] = float(G.yaw_difference_correction(np.float64(diff[3])))
            want = math.sqrt(diff @ np.linalg.inv(np.diag(S[d, t])) @ diff)
            assert got[d, t] == pytest.approx(-want)
    with pytest.raises(ValueError, match="innovation"):
        A.pairwise_affinity(det, trk, "mahalanobis")


def _along_x(xs):
    """Boxes ``(1, N, 7)`` at ground-plane positions ``(x, 0)``: their ``dist_bev`` is ``|x_i -
    x_j|``, so an affinity matrix can be laid out as positions on a line."""
    b = np.zeros((1, len(xs), 7))
    b[0, :, 0] = xs
    b[0, :, 4:] = 1.0
    return b


def _one_env(det, trk, metric, threshold, algorithm):
    """:func:`A.associate` of one environment, every detection and track valid."""
    return A.associate(det, np.ones(det.shape[:2], bool), trk, np.ones(trk.shape[:2], bool),
                       metric=metric, threshold=threshold, algorithm=algorithm)


def _pairs_of(result):
    """``[(det, trk), ...]`` of the matched pairs of environment 0, sorted."""
    trk = np.flatnonzero(result.trk_to_det[0] >= 0)
    return sorted(zip(result.trk_to_det[0][trk].tolist(), trk.tolist(), strict=True))


def _births_of(result):
    return result.births[0, :result.num_births[0]].tolist()


def test_hungarian_is_optimal_and_rejects_below_threshold():
    rng = np.random.default_rng(2)
    for shape in [(3, 5), (5, 3), (4, 4)]:
        det, trk = _boxes(rng, shape[0])[None], _boxes(rng, shape[1])[None]
        trk[0, :2, [0, 2]] = det[0, :2, [0, 2]] + 0.3  # two near copies: accepted matches
        trk[0, :2, 3:] = det[0, :2, 3:]
        aff = A.pairwise_affinity(det[0], trk[0], "giou_3d").astype(np.float32)
        result = _one_env(det, trk, "giou_3d", -0.2, "hungarian")
        _, pairs = _best_assignment(aff.astype(np.float64))
        accepted = sorted((d, t) for d, t in pairs if aff[d, t] >= -0.2)
        assert _pairs_of(result) == accepted and accepted  # some accepted, some rejected
        rejected = [d for d, t in pairs if aff[d, t] < -0.2]
        never = sorted(set(range(shape[0])) - {d for d, _ in pairs})
        assert _births_of(result) == never + sorted(rejected)


def test_unmatched_order_never_assigned_then_rejected():
    # three detections, one track: det 0 wins the assignment but is rejected (0.5 m > 0.2 m)
    result = _one_env(_along_x([0.5, 0.9, 0.95]), _along_x([0.0]), "dist_bev", 0.2, "hungarian")
    assert _pairs_of(result) == []
    assert _births_of(result) == [1, 2, 0]
    assert result.trk_to_det.tolist() == [[-1]]
    # accepted matches leave the others in index order
    result = _one_env(_along_x([0.05, 10.05, 30.0]), _along_x([0.0, 10.0]), "dist_bev", 1.0,
                      "hungarian")
    assert _pairs_of(result) == [(0, 0), (1, 1)]
    assert _births_of(result) == [2]
    empty = A.associate(_along_x([0.0, 1.0]), np.ones((1, 2), bool), _along_x([0.0]),
                        np.zeros((1, 1), bool), metric="dist_bev", threshold=1.0,
                        algorithm="hungarian")
    assert _births_of(empty) == [0, 1] and _pairs_of(empty) == []


def test_greedy_first_come_first_served_in_stable_cost_order():
    # distances d00 = 1 < d01 = d10 = 1.5 < d11 = 3.5: greedy takes d00 first, Hungarian the
    # smaller total d01 + d10 = 3 < 4.5 (tracks T0 = (0, 0), T1 = (1, 0) + 1.5 (cos 60, sin 60))
    trk = np.zeros((1, 2, 7))
    trk[0, :, 4:] = 1.0
    trk[0, 1, [0, 2]] = 1.0 + 1.5 * 0.5, 1.5 * math.sqrt(3) / 2
    det = _along_x([1.0, -1.5])
    assert _pairs_of(_one_env(det, trk, "dist_bev", 5.0, "greedy")) == [(0, 0), (1, 1)]
    assert _pairs_of(_one_env(det, trk, "dist_bev", 5.0, "hungarian")) == [(0, 1), (1, 0)]
    tie = _one_env(_along_x([0.0, 0.0]), _along_x([0.0, 0.0]), "dist_bev", 1.0, "greedy")
    assert tie.trk_to_det.tolist() == [[0, 1]]  # stable: ties in row-major order
    rejected = _one_env(_along_x([1.5, 0.6, 1.3]), _along_x([0.0]), "dist_bev", 1.2, "greedy")
    assert _pairs_of(rejected) == [(1, 0)]
    assert _births_of(rejected) == [0, 2]
    with pytest.raises(ValueError, match="unknown matching algorithm"):
        _one_env(det, trk, "dist_bev", 5.0, "auction")


def _greedy_reference(cost, valid):
    """Plain-Python greedy matching of one ``(R, C)`` matrix over its ``valid`` entries."""
    cand = sorted((cost[r, c], r * cost.shape[1] + c) for r, c in np.argwhere(valid))
    rows, cols, pairs = set(), set(), []
    for _, flat in cand:  # ties by flat index, as a stable sort of the row-major entries
        r, c = divmod(flat, cost.shape[1])
        if r not in rows and c not in cols:
            rows.add(r)
            cols.add(c)
            pairs.append((r, c))
    return pairs


def test_greedy_assign_equals_a_python_reference_per_environment():
    rng = np.random.default_rng(11)
    cost = rng.integers(0, 6, (5, 7, 9)).astype(np.float64)  # many exact ties
    valid = rng.random((5, 7, 9)) < 0.6
    valid[2] = False  # an environment with nothing to match
    env, row, col = A.greedy_assign(cost, valid)
    assert (np.diff(env) >= 0).all()
    for b in range(5):
        got = list(zip(row[env == b].tolist(), col[env == b].tolist(), strict=True))
        assert got == _greedy_reference(cost[b], valid[b])
    assert (env == 2).sum() == 0 and len(env) > 10


def test_associate_batch_equals_per_environment_matching():
    rng = np.random.default_rng(3)
    det = _boxes(rng, 2 * 6).reshape(2, 6, 7)
    trk = det[:, [1, 0, 3, 2, 5, 4]] + rng.normal(0, 0.3, (2, 6, 7)) * [1, 0, 1, 0, 0, 0, 0]
    det_valid = np.array([[1, 1, 1, 1, 0, 1], [1, 0, 1, 1, 1, 1]], dtype=bool)
    trk_valid = np.array([[1, 1, 0, 1, 1, 1], [1, 1, 1, 1, 1, 0]], dtype=bool)
    for algorithm in A.ALGORITHMS:
        batch = A.associate(torch.tensor(det), torch.tensor(det_valid), trk, trk_valid,
                            metric="giou_3d", threshold=-0.2, algorithm=algorithm)
        for b in range(2):
            d, t = np.flatnonzero(det_valid[b]), np.flatnonzero(trk_valid[b])
            ref = _one_env(det[b:b + 1, d], trk[b:b + 1, t], "giou_3d", -0.2, algorithm)
            assert sorted(zip(batch.trk_to_det[b][batch.trk_to_det[b] >= 0].tolist(),
                              np.flatnonzero(batch.trk_to_det[b] >= 0).tolist(), strict=True)) \
                == sorted((d[i], t[j]) for i, j in _pairs_of(ref))
            n = batch.num_births[b]
            assert batch.births[b, :n].tolist() == d[_births_of(ref)].tolist()
            assert (batch.births[b, n:] == -1).all()
            assert (batch.det_to_trk[b][~det_valid[b]] == -1).all()
    assert (batch.trk_to_det >= 0).sum() > 4  # the perturbed copies do match
    for b in range(2):  # one environment alone (its own code path) gives the same
        alone = A.associate(det[b:b + 1], det_valid[b:b + 1], trk[b:b + 1], trk_valid[b:b + 1],
                            metric="giou_3d", threshold=-0.2, algorithm="hungarian")
        batch = A.associate(det, det_valid, trk, trk_valid, metric="giou_3d", threshold=-0.2,
                            algorithm="hungarian")
        for field in ("trk_to_det", "det_to_trk", "births", "num_births"):
            np.testing.assert_array_equal(getattr(alone, field)[0], getattr(batch, field)[b])


def _scipy_pairs(aff):
    return linear_sum_assignment(-aff)  # the published tracker's call (AB3DMOT)


def _random_affinities(rng):
    """A float32 block as the tracker assigns them: GIoU-like values, often tied (a few
    levels, constant blocks), wide, tall and square, one row or column."""
    shape = tuple(rng.integers(1, 13, 2))
    kind = rng.integers(4)
    if kind == 0:
        aff = rng.uniform(-1, 1, shape)
    elif kind == 1:  # few levels: ties everywhere
        aff = rng.integers(-3, 3, shape) / 4.0
    elif kind == 2:  # constant
        aff = np.full(shape, rng.uniform(-1, 1))
    else:  # far pairs near -1 and a few near ones
        aff = -1.0 + rng.uniform(0, 1e-3, shape) + (rng.random(shape) < 0.2) * rng.uniform(0, 2)
    return aff.astype(np.float32)


def test_compiled_hungarian_picks_scipys_pairs_ties_included():
    rng = np.random.default_rng(7)
    for _ in range(3000):
        aff = _random_affinities(rng)
        rows, cols = A._hungarian_block(aff)
        want_rows, want_cols = _scipy_pairs(aff)
        assert rows.tolist() == want_rows.tolist(), aff
        assert cols.tolist() == want_cols.tolist(), aff


def test_compiled_hungarian_refuses_what_scipy_refuses():
    for bad in (np.nan, np.inf):
        aff = np.array([[0.5, bad], [0.1, 0.2]], np.float32)
        with pytest.raises(ValueError):
            _scipy_pairs(aff)
        with pytest.raises(ValueError, match="must not be nan"):
            A._hungarian_block(aff)


def test_blocks_of_a_batch_are_assigned_as_each_alone():
    rng = np.random.default_rng(8)
    blocks = [_random_affinities(rng) for _ in range(6)] + [np.zeros((0, 3), np.float32)]
    values = np.concatenate([b.ravel() for b in blocks])
    n_d = np.array([b.shape[0] for b in blocks])
    n_k = np.array([b.shape[1] for b in blocks])
    for code, one in ((0, _scipy_pairs), (1, lambda a: A.greedy_assign(-a[None], True)[1:])):
        want, start = [], 0
        for b in blocks:
            if b.size:
                rows, cols = one(b)
                want += (start + rows * b.shape[1] + cols).tolist()
            start += b.size
        assert A._assigned_pairs(values, n_d, n_k, code).tolist() == want
