"""The life cycle as actions on the tracker (``step(track_action=)``): the rule at zero, the
contracts of terminate, confirm and the score residual, decisions following their tracks
through compaction, validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_tracker_strict import _frame

from trackenv import tracker
from trackenv.tracker import TrackerConfig
from trackenv.tracker.existence_model import existence_param_count


def _ids(out) -> set[int]:
    emit = out["emit"][0]
    return set(out["track_id"][0][emit].tolist())


def _slot(state, track_id: int) -> int:
    return int(torch.nonzero(state["track_id"][0] == track_id)[0, 0])


def _action(state, **flags) -> dict:
    """A track action over ``state``'s slots: ``{key: {track_id: value}}``."""
    k = state["alive"].shape[1]
    action = {"score": torch.zeros(1, k, dtype=torch.float64),
              "terminate": torch.zeros(1, k, dtype=torch.bool),
              "confirm": torch.zeros(1, k, dtype=torch.bool)}
    for key, values in flags.items():
        for track_id, value in values.items():
            action[key][0, _slot(state, track_id)] = value
    return action


def _existence_config(**overrides) -> TrackerConfig:
    """A random existence MLP (one hidden layer of 4) behind the dmstrack preset."""
    rng = np.random.default_rng(3)
    params = rng.normal(0, 0.5, existence_param_count((4,)))
    f = len(tracker.EXISTENCE_FEATURES)
    params[f:2 * f] = 1.0 + rng.random(f)  # the features' standard deviations
    return TrackerConfig.preset("dmstrack", existence=tuple(params), existence_hidden=(4,),
                                **overrides)


def _random_frames(rng, n_frames: int, n_cav: int = 2):
    """Frames of five objects seen with probability 0.7 by each CAV, plus clutter."""
    frames = []
    for t in range(n_frames):
        per_cav = []
        for _ in range(n_cav):
            dets = [(8.0 * o + 0.4 * t + rng.normal(0, 0.2), 5.0 + rng.normal(0, 0.2),
                     float(rng.uniform(0.2, 0.9))) for o in range(5) if rng.random() < 0.7]
            if rng.random() < 0.5:
                dets.append((float(rng.uniform(-20, 60)), float(rng.uniform(-20, 20)), 0.3))
            per_cav.append(dets)
        frames.append(per_cav)
    return frames


@pytest.mark.parametrize("existence", [False, True])
@pytest.mark.parametrize("grad", [False, True])
def test_zero_track_action_is_the_rule_exactly(existence, grad):
    config = (_existence_config(capacity=3) if existence
              else TrackerConfig.preset("dmstrack", capacity=3))  # small: compaction, growth
    rng = np.random.default_rng(0)
    plain = acted = tracker.init_state(1, config)
    for dets in _random_frames(rng, 12):
        boxes, score, mask = _frame(dets, n_det=7)
        residuals = torch.zeros(1, 2, 7, 10, requires_grad=grad)
        plain, out_plain = tracker.step(plain, boxes, score, mask, config, residuals=residuals)
        k = acted["alive"].shape[1]
        zero = {"score": np.zeros((1, k)), "terminate": np.zeros((1, k), dtype=bool),
                "confirm": torch.zeros(1, k, dtype=torch.bool)}
        acted, out = tracker.step(acted, boxes, score, mask, config, residuals=residuals,
                                  track_action=zero)
        assert (plain.detach() == acted.detach()).all()
        assert (out_plain.detach() == out.detach()).all()


@pytest.mark.parametrize("existence", [False, True])
def test_random_decisions_give_the_same_tracks_on_the_gradient_and_numpy_paths(existence):
    config = (_existence_config(capacity=3) if existence
              else TrackerConfig.preset("dmstrack", capacity=3))
    rng = np.random.default_rng(1)
    grad = fast = tracker.init_state(1, config)
    terminated = 0
    for dets in _random_frames(rng, 15):
        boxes, score, mask = _frame(dets, n_det=7)
        k = grad["alive"].shape[1]
        action = {"score": torch.from_numpy(rng.normal(0, 1, (1, k))),
                  "terminate": torch.from_numpy(rng.random((1, k)) < 0.2),
                  "confirm": torch.from_numpy(rng.random((1, k)) < 0.5)}
        terminated += int((action["terminate"] & grad["alive"]).sum())
        residuals = torch.zeros(1, 2, 7, 10, requires_grad=True)
        grad, out_grad = tracker.step(grad, boxes, score, mask, config, residuals=residuals,
                                      track_action=action)
        fast, out = tracker.step(fast, boxes, score, mask, config,
                                 residuals=residuals.detach(), track_action=action)
        assert (grad.detach() == fast).all() and (out_grad.detach() == out).all()
    assert terminated > 0


def test_terminate_kills_the_track_before_association():
    config = TrackerConfig.preset("dmstrack", first_id=1)
    a, b = (10.0, 5.0, 0.8), (30.0, 5.0, 0.7)
    state = tracker.init_state(1, config)
    for _ in range(4):
        state, out = tracker.step(state, *_frame([[a, b]]), config)
    assert _ids(out) == {1, 2}
    state, out = tracker.step(state, *_frame([[a, b]]), config,
                              track_action=_action(state, terminate={1: True}))
    # A's detection matched no track: it gave birth to track 3 (tentative, not yet output)
    assert _ids(out) == {2}
    assert set(state["track_id"][0][state["alive"][0]].tolist()) == {2, 3}
    assert int(out["det_born"][0, 0, 0]) == 1 and int(state["next_id"][0]) == 4
    for _ in range(3):
        state, out = tracker.step(state, *_frame([[a, b]]), config)
        assert 1 not in _ids(out) and 1 not in state["track_id"][0][state["alive"][0]].tolist()
    assert _ids(out) == {2, 3}


def test_decisions_at_empty_slots_leave_the_frames_births_to_the_rule():
    config = TrackerConfig.preset("dmstrack", first_id=1)
    state = tracker.init_state(1, config)
    for _ in range(config.min_hits + 1):  # past the warm-up frames that output everything
        state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8)]]), config)
    k = state["alive"].shape[1]
    empty = ~state["alive"]
    every = {"score": torch.full((1, k), 3.0), "terminate": empty, "confirm": torch.ones(1, k,
                                                                                       dtype=bool)}
    new, out = tracker.step(state, *_frame([[(10.0, 5.0, 0.8), (40.0, 5.0, 0.6)]]), config,
                            track_action=every)
    born = _slot(new, 2)
    assert bool(new["alive"][0, born]) and not bool(out["emit"][0, born])  # tentative
    assert float(out["score"][0, born]) == pytest.approx(0.6)  # no residual
    assert _ids(out) == {1} and float(out["score"][0, _slot(new, 1)]) == pytest.approx(3.8)


def test_confirm_outputs_a_tentative_track_this_frame_only():
    config = TrackerConfig.preset("dmstrack", first_id=1)
    a, b = (10.0, 5.0, 0.8), (30.0, 5.0, 0.7)
    state = tracker.init_state(1, config)
    for _ in range(4):
        state, out = tracker.step(state, *_frame([[a]]), config)
    state, out = tracker.step(state, *_frame([[a, b]]), config)  # B born: hits 1
    assert _ids(out) == {1}
    confirmed, out = tracker.step(state, *_frame([[a, b]]), config,
                                  track_action=_action(state, confirm={2: True}))
    assert _ids(out) == {1, 2} and int(confirmed["hits"][0, _slot(confirmed, 2)]) == 2
    _, out = tracker.step(state, *_frame([[a, b]]), config)
    assert _ids(out) == {1}  # the rule: hits 2 < min_hits
    # the rest of the output rule still applies: no coasting output without emit_coasting
    strict = config.replace(emit_coasting=False)
    _, out = tracker.step(state, *_frame([[a]]), strict,
                          track_action=_action(state, confirm={2: True}))
    assert _ids(out) == {1}


def test_score_residual_adds_to_the_confidence_then_the_cav_factor():
    config = TrackerConfig.preset("dmstrack", first_id=1, single_cav_factor=0.5)
    state = tracker.init_state(1, config)
    for _ in range(3):
        state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8)], [(10.2, 5.1, 0.6)],
                                                ]), config)
        state, _ = tracker.step(state, *_frame([[(40.0, 5.0, 0.7)], []]), config)
    frame = _frame([[(10.0, 5.0, 0.8), (40.0, 5.0, 0.7)], [(10.2, 5.1, 0.6)]])
    rule_state, rule = tracker.step(state, *frame, config)
    _, out = tracker.step(state, *frame, config,
                          track_action=_action(state, score={1: 0.25, 2: -0.5}))
    s1, s2 = _slot(rule_state, 1), _slot(rule_state, 2)
    assert float(out["score"][0, s1]) == pytest.approx(float(rule["score"][0, s1]) + 0.25)
    # track 2, seen by one CAV only: (confidence + r) * single_cav_factor
    assert float(rule["score"][0, s2]) == pytest.approx(0.7 * 0.5, abs=1e-6)
    assert float(out["score"][0, s2]) == pytest.approx((0.7 - 0.5) * 0.5, abs=1e-6)


def test_score_residual_shifts_the_existence_logit():
    config = _existence_config(first_id=1, min_hits=0)
    state = tracker.init_state(1, config)
    for _ in range(3):
        state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8), (30.0, 5.0, 0.4)]]), config)
    frame = _frame([[(10.0, 5.0, 0.8), (30.0, 5.0, 0.4)]])
    _, rule = tracker.step(state, *frame, config)
    r = {1: 1.5, 2: -2.0}
    _, out = tracker.step(state, *frame, config, track_action=_action(state, score=r))
    for track_id, shift in r.items():
        k = _slot(state, track_id)
        p0, p = float(rule["score"][0, k]), float(out["score"][0, k])
        logit = np.log(p0 / (1 - p0))  # p = sigmoid(logit + r)
        assert p == pytest.approx(1 / (1 + np.exp(-(logit + shift))), rel=1e-5)
        assert 0 < p < 1


def test_decisions_follow_their_tracks_through_compaction_and_growth():
    config = TrackerConfig.preset("dmstrack", first_id=1, capacity=4)
    state = tracker.init_state(1, config)
    state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8), (30.0, 5.0, 0.7)]]), config)
    for _ in range(2):
        state, _ = tracker.step(state, *_frame([[(30.0, 5.0, 0.7)]]), config)  # 1 dies
    assert state["track_id"][0, :2].tolist() == [1, 2]
    assert state["alive"][0].tolist() == [False, True, False, False]
    # three detections need three of the two free slots: compaction moves track 2 to slot 0
    frame = _frame([[(30.0, 5.0, 0.7), (50.0, 5.0, 0.6), (70.0, 5.0, 0.6)]])
    new, out = tracker.step(state, *frame, config, track_action=_action(state, score={2: 0.125}))
    assert new["alive"].shape[1] == 4 and _slot(new, 2) == 0
    assert out["score"][0].tolist() == pytest.approx([0.7 + 0.125, 0.6, 0.6, 0.0])
    # terminated first, track 2 frees its slot: its detection makes a track
    new, _ = tracker.step(state, *frame, config, track_action=_action(state, terminate={2: True}))
    assert set(new["track_id"][0][new["alive"][0]].tolist()) == {3, 4, 5}
    # growth (no dead slot to reclaim): the residual stays on its track
    small = config.replace(capacity=2)
    state = tracker.init_state(1, small)
    state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8), (30.0, 5.0, 0.7)]]), small)
    new, out = tracker.step(state, *frame, small, track_action=_action(state, score={1: -0.5}))
    assert new["alive"].shape[1] > 2
    assert float(out["score"][0, _slot(new, 1)]) == pytest.approx(0.8 - 0.5)  # coasting
    assert float(out["score"][0, _slot(new, 2)]) == pytest.approx(0.7)


def test_a_terminated_tracks_decisions_do_not_pass_to_the_track_born_in_its_slot():
    """Track 2 (slot 1) is terminated with a score residual and confirm; the frame's three
    births need a compaction, which puts them in slots 0-2: each gets the rule."""
    config = TrackerConfig.preset("dmstrack", first_id=1, capacity=4)
    state = tracker.init_state(1, config)
    state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8), (30.0, 5.0, 0.7)]]), config)
    for _ in range(3):
        state, _ = tracker.step(state, *_frame([[(30.0, 5.0, 0.7)]]), config)  # 1 dies
    assert state["alive"][0].tolist() == [False, True, False, False]
    frame = _frame([[(50.0, 5.0, 0.6), (70.0, 5.0, 0.5), (90.0, 5.0, 0.4)]])
    kill = _action(state, terminate={2: True})
    rule_state, rule = tracker.step(state, *frame, config, track_action=kill)
    assert _slot(rule_state, 4) == 1  # born where track 2 was
    both = _action(state, terminate={2: True}, score={2: 0.25}, confirm={2: True})
    new, out = tracker.step(state, *frame, config, track_action=both)
    assert torch.equal(out["emit"], rule["emit"]) and not out["emit"][0].any()  # tentative
    assert out["score"][0].tolist() == pytest.approx([0.6, 0.5, 0.4, 0.0])
    assert torch.equal(out["score"], rule["score"])


def test_bad_track_actions_are_errors_naming_the_problem():
    config = TrackerConfig.preset("dmstrack")
    state = tracker.init_state(1, config)
    state, _ = tracker.step(state, *_frame([[(10.0, 5.0, 0.8)]]), config)
    k = state["alive"].shape[1]
    frame = _frame([[(10.0, 5.0, 0.8)]])
    with pytest.raises(ValueError, match="keys must be among"):
        tracker.step(state, *frame, config, track_action={"kill": np.zeros((1, k), bool)})
    with pytest.raises(ValueError, match=r"shape \(B, K\)"):
        tracker.step(state, *frame, config, track_action={"score": np.zeros((1, k + 1))})
    bad = np.zeros((1, k))
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="environment 0, slot 0 is nan"):
        tracker.step(state, *frame, config, track_action={"score": bad})
