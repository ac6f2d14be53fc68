"""Two-stage association (trackenv/tracker/two_stage.py): the stages, ByteTrack's order on
hand-made frames (high first, low only extends unmatched tracks, never births), the second
threshold, and one stage when the split puts every detection high."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import run_frames

from trackenv.tracker import TrackerConfig
from trackenv.tracker.two_stage import stages, unmatched_tracks

BASE = TrackerConfig.preset("ab3dmot", min_hits=0)


def test_stages_split_by_score():
    score = np.array([[0.9, 0.2, 0.5, 0.7]])
    mask = np.array([[True, True, True, False]])
    (one,) = stages(score, mask, None, -0.2, None)
    assert one.mask.tolist() == mask.tolist() and one.threshold == -0.2 and one.births
    high, low = stages(score, mask, 0.5, -0.2, -0.6)
    assert high.mask.tolist() == [[True, False, True, False]] and high.births
    assert low.mask.tolist() == [[False, True, False, False]] and not low.births
    assert (high.threshold, low.threshold) == (-0.2, -0.6)
    assert stages(score, mask, 0.5, -0.2, None)[1].threshold == -0.2
    tracks = np.array([[True, True, False]])
    assert unmatched_tracks(tracks, np.array([[2, -1, -1]])).tolist() == [[False, True, False]]


def test_low_detections_extend_tracks_and_never_start_one():
    cfg = BASE.replace(two_stage_score=0.5)
    frames = [
        [[(10.0, 5.0, 0.8), (30.0, 5.0, 0.9)]],
        # track 1 extended by a low detection; a low one elsewhere is dropped, a high one births
        [[(10.1, 5.0, 0.3), (50.0, 5.0, 0.2), (70.0, 5.0, 0.6)]],
    ]
    state, outs = run_frames(cfg, frames)
    assert outs[1]["det_track"][0, 0].tolist() == [0, -1, 2]
    assert outs[1]["det_born"][0, 0].tolist() == [False, False, True]
    assert state["hits"][0, :3].tolist() == [2, 1, 1]
    assert state["score"][0, 0].item() == pytest.approx(0.3)  # score_mode last
    assert int(state["alive"][0].sum()) == 3
    # one stage: the low one far away starts a track
    state, _ = run_frames(BASE, frames)
    assert int(state["alive"][0].sum()) == 4


def test_high_detections_are_matched_first():
    # one track; a low detection right on it and a high one 1.5 m off: one stage gives the
    # track to the closer (low) one and a birth to the high one; two stages give it to the high
    # one, and the low one, with no unmatched track left, is dropped
    frames = [[[(10.0, 5.0, 0.8)]], [[(10.0, 5.0, 0.3), (11.5, 5.0, 0.9)]]]
    _, outs = run_frames(BASE, frames)
    assert outs[1]["det_track"][0, 0, :2].tolist() == [0, 1]
    state, outs = run_frames(BASE.replace(two_stage_score=0.5), frames)
    assert outs[1]["det_track"][0, 0, :2].tolist() == [-1, 0]
    assert int(state["alive"][0].sum()) == 1 and state["score"][0, 0].item() == pytest.approx(0.9)


def test_second_threshold():
    # a low detection 7 m off the track along its length: I = 0, U = 24, hull 11 x 2 x 1.5,
    # GIoU 3D = -(33 - 24) / 33 = -0.27: beyond the first threshold (-0.2), within -0.5
    frames = [[[(10.0, 5.0, 0.8)]], [[(17.0, 5.0, 0.3)]]]
    _, outs = run_frames(BASE.replace(two_stage_score=0.5), frames)
    assert outs[1]["det_track"][0, 0, 0] == -1
    _, outs = run_frames(BASE.replace(two_stage_score=0.5, two_stage_threshold=-0.5), frames)
    assert outs[1]["det_track"][0, 0, 0] == 0


def test_per_cav_stages_in_the_multi_sensor_tracker():
    # CAV 1's low detection extends the ego's newborn track of the same frame; its far low one
    # is dropped; the ego's low one far away is dropped too
    cfg = TrackerConfig.preset("dmstrack", min_hits=0, two_stage_score=0.5)
    frames = [[[(10.0, 5.0, 0.8), (40.0, 5.0, 0.3)], [(10.2, 5.0, 0.3), (60.0, 5.0, 0.4)]]]
    state, outs = run_frames(cfg, frames)
    assert outs[0]["det_track"][0, :, :2].tolist() == [[0, -1], [0, -1]]
    assert int(state["alive"][0].sum()) == 1 and int(state["cavs"][0, 0]) == 0b11


def test_validation_names_the_field():
    for bad, word in (({"two_stage_score": float("inf")}, "two_stage_score"),
                      ({"two_stage_threshold": 1.5}, "two_stage_threshold"),
                      ({"two_stage_threshold": -1.0, "metric": "dist_3d", "threshold": 2.0},
                       "two_stage_threshold"),
                      ({"two_stage_score": True}, "two_stage_score")):
        with pytest.raises(ValueError, match=word):
            TrackerConfig(**bad)
