"""Life cycle by confidence (trackenv/tracker/immortal.py): the output and death rules on
hand-made arrays, the coasting gate, deaths by confidence and the immortal life cycle (a track
kept by prediction continues under its id), numpy and torch alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scenes import emitted_scores, moving_cars, run_frames

from trackenv.data.v2v4real import SeqMapEntry
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.functional import num_output_slots
from trackenv.envs.track_data import pad_detections
from trackenv.tracker import TrackerConfig
from trackenv.tracker.immortal import recent, survives

SINCE = np.array([[0, 1, 2, 5, 0]])
CONF = np.array([[0.1, 0.6, 0.2, 0.9, 0.7]])


def test_rules_table():
    def rules(**kw):
        opts = {"max_age": 2, "immortal": False, **kw}
        gate = opts.pop("coast_min_score", None)
        death = opts.pop("death_score", None)
        return (recent(SINCE, CONF, coast_min_score=gate, **opts).tolist()[0],
                survives(SINCE, CONF, death_score=death, **opts).tolist()[0])

    young = [True, True, False, False, True]
    assert rules() == (young, young)  # AB3DMOT: since < max_age both ways
    assert rules(coast_min_score=0.5) == ([True, True, False, False, True], young)
    assert rules(coast_min_score=0.7) == ([True, False, False, False, True], young)
    assert rules(death_score=0.5) == (young, [False, True, False, False, True])
    assert rules(immortal=True) == ([True, False, False, False, True], [True] * 5)
    assert rules(immortal=True, coast_min_score=0.5) == ([True, True, False, True, True],
                                                         [True] * 5)
    assert rules(immortal=True, death_score=0.5)[1] == [False, True, False, True, True]
    # torch: the same comparisons
    t = recent(torch.from_numpy(SINCE), torch.from_numpy(CONF), max_age=2, immortal=True,
               coast_min_score=0.5)
    assert t.tolist()[0] == rules(immortal=True, coast_min_score=0.5)[0]


def test_coasting_gate_outputs_confident_coasting_tracks_only():
    config = TrackerConfig.preset("ab3dmot", min_hits=0, max_age=3, coast_min_score=0.5)
    frames = [[[(10.0, 5.0, 0.8), (30.0, 5.0, 0.4)]], [[]], [[]]]
    state, outs = run_frames(config, frames)
    assert set(emitted_scores(outs[0])) == {1, 2}
    assert set(emitted_scores(outs[1])) == {1} and set(emitted_scores(outs[2])) == {1}
    assert int(state["alive"][0].sum()) == 2  # the gate is an output rule: both still live


def test_death_score_ends_tracks_whose_confidence_decays():
    config = TrackerConfig.preset("ab3dmot", min_hits=0, max_age=10, score_decay=0.5,
                                  death_score=0.15)
    state, outs = run_frames(config, [[[(10.0, 5.0, 0.8)]], [[]], [[]], [[]]])
    # 0.8 -> 0.4 -> 0.2 -> 0.1: dead after the fourth frame's output
    assert [emitted_scores(o).get(1) for o in outs] == pytest.approx([0.8, 0.4, 0.2, 0.1])
    assert not bool(state["alive"][0].any())


def test_immortal_track_continues_under_its_id():
    # five frames without a detection, then the car again: AB3DMOT (max_age 2) starts track 2,
    # the immortal tracker continues track 1 (kept by prediction, not output while coasting)
    frames = [[[(10.0, 5.0, 0.8)]]] * 2 + [[[]]] * 5 + [[[(10.0, 5.0, 0.8)]]]
    base = TrackerConfig.preset("ab3dmot", min_hits=0)
    _, outs = run_frames(base, frames)
    assert set(emitted_scores(outs[-1])) == {2}
    _, outs = run_frames(base.replace(immortal=True), frames)
    assert set(emitted_scores(outs[-1])) == {1}
    assert all(not emitted_scores(o) for o in outs[2:7])
    assert int(outs[-1]["det_born"].sum()) == 0
    # with a gate and a decaying confidence the coasting track is output while it is confident
    cfg = base.replace(immortal=True, score_decay=0.8, coast_min_score=0.5)
    _, outs = run_frames(cfg, frames)
    assert [1 in emitted_scores(o) for o in outs] == [True, True, True, True, False, False,
                                                     False, True]


def test_env_needs_max_tracks_with_an_immortal_gated_tracker():
    data = pad_detections([(SeqMapEntry("0000", 0, 4), [moving_cars(np.random.default_rng(0),
                                                                    5)])])
    gated = TrackerConfig.preset("dmstrack", immortal=True, coast_min_score=0.3)
    with pytest.raises(ValueError, match="max_tracks"):  # the observation's slots: no bound
        num_output_slots(data, EnvConfig(tracker=gated))
    assert num_output_slots(data, EnvConfig(tracker=gated, max_tracks=7)) == 7
    fresh_only = TrackerConfig.preset("dmstrack", immortal=True)  # outputs updated tracks only
    assert num_output_slots(data, EnvConfig(tracker=fresh_only)) == 2 * 1 * data.max_detections


def test_validation_names_the_field():
    for bad, word in (({"immortal": 1}, "immortal"),
                      ({"coast_min_score": float("nan")}, "coast_min_score"),
                      ({"death_score": "0.1"}, "death_score")):
        with pytest.raises(ValueError, match=word):
            TrackerConfig(**bad)
