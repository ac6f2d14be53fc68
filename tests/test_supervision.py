"""trackenv.envs.supervision: detection/ground-truth pairing, per-detection errors, variances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trackenv.data.v2v4real import TrackTable
from trackenv.envs.supervision import detection_errors, detection_variances, greedy_pairs
from trackenv.tracker import TrackerConfig


def _greedy_reference(det, det_ok, gt, gt_ok, gate):
    """Pairs by increasing BEV centre distance, first come first served (a plain loop)."""
    cand = []
    for i in range(len(det)):
        for j in range(len(gt)):
            d = math.hypot(det[i, 0] - gt[j, 0], det[i, 2] - gt[j, 2])
            if det_ok[i] and gt_ok[j] and d < gate:
                cand.append((d, i, j))
    used_d, used_g, out = set(), set(), []
    for _, i, j in sorted(cand):
        if i not in used_d and j not in used_g:
            used_d.add(i)
            used_g.add(j)
            out.append((i, j))
    return out


def test_greedy_pairs_match_a_plain_greedy_loop():
    rng = np.random.default_rng(0)
    det = rng.uniform(-5, 5, size=(6, 9, 7))
    gt = rng.uniform(-5, 5, size=(6, 7, 7))
    det_ok, gt_ok = rng.random((6, 9)) < 0.8, rng.random((6, 7)) < 0.8
    env, di, gi = greedy_pairs(det, det_ok, gt, gt_ok, gate=3.0)
    for b in range(6):
        got = [(int(i), int(j)) for e, i, j in zip(env, di, gi, strict=True) if e == b]
        assert got == _greedy_reference(det[b], det_ok[b], gt[b], gt_ok[b], 3.0)
    with pytest.raises(ValueError, match="gate"):
        greedy_pairs(det, det_ok, gt, gt_ok, gate=0.0)


def _labels(rows):
    """A label table from ``(frame, id, x, z, ry)`` rows (h, w, l = 1.5, 1.8, 4.0)."""
    r = np.asarray(rows, np.float64)
    n = len(r)
    box3d = np.stack([np.full(n, 1.5), np.full(n, 1.8), np.full(n, 4.0), r[:, 2], np.zeros(n),
                      r[:, 3], r[:, 4]], -1)  # file order (h, w, l, x, y, z, ry)
    return TrackTable(frame=r[:, 0].astype(np.int64), track_id=r[:, 1].astype(np.int64),
                      type=np.full(n, "Car", dtype=object), truncation=np.zeros(n),
                      occlusion=np.zeros(n), alpha=np.zeros(n), box2d=np.zeros((n, 4)),
                      box3d=box3d, score=np.full(n, -1.0))


def test_detection_errors_box_yaw_velocity_and_missing_next_frame():
    # object 7 at x = 0 then 1 (frames 10, 11); object 8 only in frame 10 at x = 20
    labels = _labels([(10, 7, 0.0, 0.0, 0.2), (10, 8, 20.0, 0.0, 0.0), (11, 7, 1.0, 0.5, 0.2)])
    boxes = np.zeros((2, 1, 3, 7), np.float32)
    mask = np.zeros((2, 1, 3), bool)
    # frame 0: a detection of object 7 off by (0.3, 0, -0.1), turned by pi; one of object 8
    boxes[0, 0, 0] = (0.3, 0.0, -0.1, 0.2 + math.pi, 4.2, 1.8, 1.5)
    boxes[0, 0, 1] = (20.0, 0.0, 0.0, 0.0, 4.0, 1.8, 1.5)
    boxes[0, 0, 2] = (50.0, 0.0, 0.0, 0.0, 4.0, 1.8, 1.5)  # nothing within the gate
    mask[0, 0] = True
    err, ok = detection_errors(boxes, mask, labels, gate=2.0, first=10)
    assert ok.tolist() == [[[True, False, False]], [[False, False, False]]]
    np.testing.assert_allclose(err[0, 0, 0, :7], [0.3, 0.0, -0.1, 0.0, 0.2, 0.0, 0.0],
                               atol=1e-5)
    np.testing.assert_allclose(err[0, 0, 0, 7:], [1.0, 0.0, 0.5], atol=1e-6)
    assert not err[0, 0, 1:].any() and not err[1].any()


def test_detection_variances_follow_the_tracker_config():
    config = TrackerConfig.preset("ab3dmot")  # P0 diag (10 x7, 10000 x3)
    s = torch.tensor([[-10.0] + [0.5] * 9])
    d = detection_variances(s, config)
    base = torch.sqrt(torch.tensor(config.p0_diag))
    expected = torch.clamp((base + s) ** 2, min=config.min_variance)
    assert torch.equal(d, expected)
    assert float(d[0, 0]) == pytest.approx((math.sqrt(10.0) - 10.0) ** 2)
    assert float(detection_variances(torch.tensor([-math.sqrt(10.0)] * 10), config)[0]) \
        == pytest.approx(config.min_variance)
