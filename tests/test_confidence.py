"""Track confidence as a state (trackenv/tracker/confidence.py): the refinement and the decay
against their closed forms (CBMOT, Poly-MOT), the compiled copy bitwise, and in the tracker."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scenes import emitted_scores, run_frames

from trackenv.tracker import TrackerConfig
from trackenv.tracker.confidence import decay, refine, refine_scalar

SCORES = (0.6, 0.3, 0.9, 0.45)


def test_refine_is_the_probability_that_one_of_two_detections_is_right():
    assert refine(0.6, 0.5) == pytest.approx(0.8)  # 1 - 0.4 * 0.5
    assert refine(0.0, 0.3) == pytest.approx(0.3) and refine(1.0, 0.3) == 1.0
    c = SCORES[0]
    for s in SCORES[1:]:
        c = refine(c, s)
    assert c == pytest.approx(1.0 - np.prod([1.0 - s for s in SCORES]))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_numpy_and_torch_refine_and_decay_are_bitwise_equal(dtype):
    rng = np.random.default_rng(0)
    c, s = rng.random(1000).astype(dtype), rng.random(1000).astype(dtype)
    one = dtype(1.0)
    compiled = np.array([refine_scalar(a, b, one) for a, b in zip(c, s, strict=True)], dtype)
    array = refine(c, s)
    tensor = refine(torch.from_numpy(c), torch.from_numpy(s)).numpy()
    assert array.dtype == dtype and tensor.dtype == dtype
    np.testing.assert_array_equal(compiled, array)
    np.testing.assert_array_equal(array, tensor)
    for factor, step in ((0.7, 0.0), (1.0, 0.1), (0.9, 0.05)):
        a = decay(c, factor, step)
        t = decay(torch.from_numpy(c), factor, step).numpy()
        assert a.dtype == dtype
        np.testing.assert_array_equal(a, t)
        assert (a >= 0).all()
    assert decay(np.array([0.05]), 1.0, 0.1).tolist() == [0.0]  # clipped at 0


def test_refine_in_the_tracker_is_one_minus_the_product_of_misses():
    config = TrackerConfig.preset("ab3dmot", score_mode="refine")
    state, outs = run_frames(config, [[[(10.0 + 0.1 * t, 5.0, s)]] for t, s in enumerate(SCORES)])
    got = [emitted_scores(out)[1] for out in outs]
    want = [1.0 - np.prod([1.0 - s for s in SCORES[:t + 1]]) for t in range(len(SCORES))]
    assert got == pytest.approx(want, abs=1e-12)


def test_poly_mot_decay_while_coasting():
    # score_mode last: a matched track takes its detection's score; coasting k frames: s f^k
    config = TrackerConfig.preset("ab3dmot", score_decay=0.7, max_age=4, min_hits=1)
    frames = [[[(10.0, 5.0, 0.8)]], [[(10.0, 5.0, 0.6)]], [[]], [[]], [[]], [[(10.0, 5.0, 0.5)]]]
    _, outs = run_frames(config, frames)
    got = [emitted_scores(out).get(1) for out in outs]
    assert got == pytest.approx([0.8, 0.6, 0.6 * 0.7, 0.6 * 0.7 ** 2, 0.6 * 0.7 ** 3, 0.5])


def test_cbmot_subtractive_decay_then_refine():
    # c <- c - d at every prediction (matched or not), then 1 - (1 - c)(1 - s) on a match
    d = 0.1
    config = TrackerConfig.preset("ab3dmot", score_mode="refine", score_decay_step=d, max_age=3,
                                   min_hits=1)
    frames = [[[(10.0, 5.0, 0.5)]], [[(10.0, 5.0, 0.4)]], [[]], [[(10.0, 5.0, 0.3)]]]
    _, outs = run_frames(config, frames)
    c1 = 0.5
    c2 = 1 - (1 - (c1 - d)) * (1 - 0.4)
    c3 = c2 - d
    c4 = 1 - (1 - (c3 - d)) * (1 - 0.3)
    assert [emitted_scores(out)[1] for out in outs] == pytest.approx([c1, c2, c3, c4])


def test_the_existence_feature_sees_the_confidence_state():
    from trackenv.tracker import existence_features

    config = TrackerConfig.preset("ab3dmot", score_decay=0.5, max_age=3)
    state, _ = run_frames(config, [[[(10.0, 5.0, 0.8)]], [[]]])
    bank = {k: state[k].numpy() for k in ("x", "score", "hits", "age", "since_update", "cavs",
                                          "order")}
    phi = existence_features(bank, state["alive"].numpy())
    assert phi[0, 0, 0] == pytest.approx(0.4)  # confidence: 0.8 decayed once


def test_validation_names_the_field():
    for bad, word in (({"score_decay": 1.5}, "score_decay "),
                      ({"score_decay": float("nan")}, "score_decay "),
                      ({"score_decay_step": -0.1}, "score_decay_step"),
                      ({"score_mode": "product"}, "score_mode")):
        with pytest.raises(ValueError, match=word):
            TrackerConfig(**bad)
