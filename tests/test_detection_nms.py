"""Detection NMS (trackenv/tracker/detection_nms.py): hand-computed overlaps, a textbook greedy
NMS on random frames, the scopes and ties, and what the tracker does with a suppressed box."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import CAR, run_frames

from trackenv import geometry
from trackenv.tracker import TrackerConfig
from trackenv.tracker.detection_nms import apply, suppressed


def _boxes(rows):
    """``[[(x, y, z, score), ...] per CAV]`` -> numpy boxes (1, C, D, 7), score, mask."""
    n_cav, n_det = len(rows), max(len(r) for r in rows)
    boxes = np.zeros((1, n_cav, n_det, 7))
    boxes[..., 4:] = 1.0
    score = np.zeros((1, n_cav, n_det))
    mask = np.zeros((1, n_cav, n_det), dtype=bool)
    for c, dets in enumerate(rows):
        for d, (x, y, z, s) in enumerate(dets):
            boxes[0, c, d] = [x, y, z, 0.0, *CAR]
            score[0, c, d], mask[0, c, d] = s, True
    return boxes, score, mask


def test_greedy_nms_on_hand_computed_overlaps():
    # 4 x 2 m footprints 1 m apart along x: I = 3 x 2, U = 16 - 6, IoU 0.6; 2 m apart: 1/3
    boxes, score, mask = _boxes([[(0, -1, 0, 0.9), (1, -1, 0, 0.8), (2, -1, 0, 0.7)]])
    assert geometry.iou_bev(boxes[0, 0, 0], boxes[0, 0, 1]) == pytest.approx(0.6)
    assert geometry.iou_bev(boxes[0, 0, 0], boxes[0, 0, 2]) == pytest.approx(1 / 3)
    # 0.5: the middle box goes; being suppressed, it suppresses nothing, so the third stays
    out = suppressed(boxes, score, mask, threshold=0.5, scope="within")
    assert out[0, 0].tolist() == [False, True, False]
    out = suppressed(boxes, score, mask, threshold=0.3, scope="within")
    assert out[0, 0].tolist() == [False, True, True]
    assert not suppressed(boxes, score, mask, threshold=0.5, scope="across").any()
    # scores decide, not the order in the frame
    score[0, 0] = [0.7, 0.9, 0.8]
    out = suppressed(boxes, score, mask, threshold=0.3, scope="both")
    assert out[0, 0].tolist() == [True, False, True]


def test_across_cavs_the_higher_score_survives_and_a_tie_keeps_the_receiver():
    boxes, score, mask = _boxes([[(0, -1, 0, 0.6)], [(1, -1, 0, 0.9)]])
    for scope in ("across", "both"):
        out = suppressed(boxes, score, mask, threshold=0.5, scope=scope)
        assert out[0, :, 0].tolist() == [True, False]
    assert not suppressed(boxes, score, mask, threshold=0.5, scope="within").any()
    score[0, 1, 0] = 0.6
    out = suppressed(boxes, score, mask, threshold=0.5, scope="across")
    assert out[0, :, 0].tolist() == [False, True]


def test_3d_iou_sees_the_vertical_offset():
    # the same footprint 0.75 m apart vertically (h = 1.5): BEV IoU 1, 3D IoU 0.75 / 2.25
    boxes, score, mask = _boxes([[(0, -1, 0, 0.9)], [(0, -1.75, 0, 0.8)]])
    assert geometry.iou_3d(boxes[0, 0, 0], boxes[0, 1, 0]) == pytest.approx(1 / 3)
    assert suppressed(boxes, score, mask, threshold=0.5, metric="iou_bev")[0, 1, 0]
    assert not suppressed(boxes, score, mask, threshold=0.5, metric="iou_3d").any()


def _textbook_nms(boxes, score, mask, threshold, scope, metric):
    """Greedy NMS as written in the papers: sort by score, keep the best, drop its overlaps."""
    out = np.zeros(mask.shape, dtype=bool)
    fn = geometry.MEASURES[metric]
    for b in range(mask.shape[0]):
        cand = [(c, d) for c in range(mask.shape[1]) for d in range(mask.shape[2])
                if mask[b, c, d]]
        cand.sort(key=lambda cd: (-score[b, cd[0], cd[1]], cd[0], cd[1]))
        kept = []
        for c, d in cand:
            hit = any(fn(boxes[b, c, d], boxes[b, kc, kd]) >= threshold for kc, kd in kept
                      if scope == "both" or (scope == "within") == (kc == c))
            if hit:
                out[b, c, d] = True
            else:
                kept.append((c, d))
    return out


@pytest.mark.parametrize("scope", ["within", "across", "both"])
@pytest.mark.parametrize("metric", ["iou_bev", "iou_3d"])
def test_equals_the_textbook_greedy_nms_on_random_frames(scope, metric):
    rng = np.random.default_rng(5)
    for _ in range(4):
        n_env, n_cav, n_det = 3, 2, 6
        boxes = np.zeros((n_env, n_cav, n_det, 7))
        boxes[..., [0, 2]] = rng.uniform(-4, 4, (n_env, n_cav, n_det, 2))
        boxes[..., 1] = rng.uniform(-1.5, -0.5, (n_env, n_cav, n_det))
        boxes[..., 3] = rng.uniform(-np.pi, np.pi, (n_env, n_cav, n_det))
        boxes[..., 4:] = rng.uniform(1.5, 4.5, (n_env, n_cav, n_det, 3))
        score = np.round(rng.uniform(0.2, 1.0, (n_env, n_cav, n_det)), 1)  # ties too
        mask = rng.random((n_env, n_cav, n_det)) > 0.2
        for threshold in (0.1, 0.3):
            got = suppressed(boxes, score, mask, threshold=threshold, scope=scope, metric=metric)
            want = _textbook_nms(boxes, score, mask, threshold, scope, metric)
            np.testing.assert_array_equal(got, want)
            assert not (got & ~mask).any()


def test_apply_drop_or_update():
    boxes, score, mask = _boxes([[(0, -1, 0, 0.6)], [(1, -1, 0, 0.9)]])
    config = TrackerConfig(detection_nms=0.5)
    new_mask, may_birth = apply(boxes, score, mask, config)
    assert new_mask[0, :, 0].tolist() == [False, True] and may_birth is None
    update = config.replace(detection_nms_suppressed="update")
    new_mask, may_birth = apply(boxes, score, mask, update)
    assert new_mask[0, :, 0].tolist() == [True, True]
    assert may_birth[0, :, 0].tolist() == [False, True]


def test_tracker_with_a_cross_cav_duplicate_that_misses_the_association():
    # CAV 1 sees the ego's car 3 m higher (no vertical overlap: GIoU 3D -1/3 < -0.2): without
    # NMS it starts a second track; NMS (BEV) drops it (drop) or bars its birth (update)
    frames = [[[(10.0, -1.0, 5.0, 0.8)], [(10.2, -4.0, 5.0, 0.7)]]] * 2
    base = TrackerConfig.preset("dmstrack", min_hits=0, first_id=1)
    state, outs = run_frames(base, frames)
    assert int(state["alive"][0].sum()) == 2
    for mode in ("drop", "update"):
        cfg = base.replace(detection_nms=0.5, detection_nms_scope="across",
                           detection_nms_suppressed=mode)
        state, outs = run_frames(cfg, frames)
        assert int(state["alive"][0].sum()) == 1
        assert outs[-1]["det_track"][0, :, 0].tolist() == [0, -1]
        assert int(state["cavs"][0, 0]) == 0b01


def test_update_mode_keeps_the_second_cavs_measurement():
    # a duplicate that associates: kept for the update (fused, both CAVs' bits), or dropped
    frames = [[[(10.0, 5.0, 0.8)], [(10.3, 5.0, 0.7)]]] * 2
    base = TrackerConfig.preset("dmstrack", min_hits=0, first_id=1, detection_nms=0.5)
    fused, _ = run_frames(base.replace(detection_nms_suppressed="update"), frames)
    dropped, _ = run_frames(base, frames)
    plain, _ = run_frames(base.replace(detection_nms=0.0), frames)
    assert int(fused["cavs"][0, 0]) == 0b11 and int(dropped["cavs"][0, 0]) == 0b01
    assert fused["x"][0, 0].tolist() == plain["x"][0, 0].tolist()
    assert fused["x"][0, 0, 0] != dropped["x"][0, 0, 0]


def test_validation_names_the_field():
    for bad, word in (({"detection_nms": 1.5}, "detection_nms "),
                      ({"detection_nms": float("nan")}, "detection_nms "),
                      ({"detection_nms_scope": "all"}, "detection_nms_scope"),
                      ({"detection_nms_metric": "giou_3d"}, "detection_nms_metric"),
                      ({"detection_nms_suppressed": "keep"}, "detection_nms_suppressed")):
        with pytest.raises(ValueError, match=word):
            TrackerConfig(**bad)
