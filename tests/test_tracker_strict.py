"""Tracker false-positive controls (score_mode, birth_score, single_cav_factor, emit_coasting)
on hand-built detections, their defaults, and ``trackenv track --config``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackenv import cli, tracker
from trackenv.commands.track import load_run_config
from trackenv.data.v2v4real import DetectionTable, SeqMapEntry, write_detections, write_seqmap
from trackenv.tracker import TrackerConfig

BOX = (4.0, 2.0, 1.5)  # l, w, h


def _frame(dets_per_cav, n_det=3):
    """``[[(x, z, score), ...] per CAV]`` -> boxes (1, C, D, 7), score (1, C, D), mask."""
    n_cav = len(dets_per_cav)
    boxes = torch.zeros(1, n_cav, n_det, 7, dtype=torch.float64)
    boxes[..., 4:] = 1.0
    score = torch.zeros(1, n_cav, n_det, dtype=torch.float64)
    mask = torch.zeros(1, n_cav, n_det, dtype=torch.bool)
    for c, dets in enumerate(dets_per_cav):
        for d, (x, z, s) in enumerate(dets):
            boxes[0, c, d] = torch.tensor([x, -1.0, z, 0.0, *BOX], dtype=torch.float64)
            score[0, c, d] = s
            mask[0, c, d] = True
    return boxes, score, mask


def _run(config, frames):
    """Step ``frames`` (lists for :func:`_frame`); returns the outputs of every frame."""
    state = tracker.init_state(1, config)
    outs = []
    for dets in frames:
        state, out = tracker.step(state, *_frame(dets), config)
        outs.append(out)
    return state, outs


def _emitted_scores(out):
    """``{track_id: output score}`` of the emitted tracks."""
    emit = out["emit"][0]
    return dict(zip(out["track_id"][0][emit].tolist(), out["score"][0][emit].tolist(),
                    strict=True))


SCORES = (0.6, 0.3, 0.9, 0.45)


@pytest.mark.parametrize("mode", ["last", "mean", "max"])
def test_score_mode_confidence_evolves_as_specified(mode):
    config = TrackerConfig.preset("ab3dmot", score_mode=mode)
    state, outs = _run(config, [[[(10.0 + 0.1 * t, 5.0, s)]] for t, s in enumerate(SCORES)])
    expected = {
        "last": list(SCORES),
        "mean": [float(np.mean(SCORES[:t + 1])) for t in range(len(SCORES))],
        "max": [max(SCORES[:t + 1]) for t in range(len(SCORES))],
    }[mode]
    got = [_emitted_scores(out)[1] for out in outs]
    assert got == pytest.approx(expected, abs=1e-12)
    assert state["score"][0, 0].item() == pytest.approx(expected[-1], abs=1e-12)


def test_default_options_are_the_published_tracker():
    for name in ("ab3dmot", "dmstrack"):
        cfg = TrackerConfig.preset(name)
        assert (cfg.score_mode, cfg.birth_score, cfg.single_cav_factor, cfg.emit_coasting) == (
            "last", 0.0, 1.0, True)
    # default: a coasting track is output with the last matched score; low scores give birth
    config = TrackerConfig.preset("dmstrack", first_id=1)  # the ids below count from 1
    _, outs = _run(config, [[[(10.0, 5.0, 0.8)], [(30.0, 5.0, 0.05)]]] * 4 + [[[], []]])
    assert _emitted_scores(outs[3]) == pytest.approx({1: 0.8, 2: 0.05})
    assert _emitted_scores(outs[4]) == pytest.approx({1: 0.8, 2: 0.05})


def test_birth_score_low_detection_only_extends_a_track():
    config = TrackerConfig.preset("ab3dmot", birth_score=0.5)
    frames = [
        [[(10.0, 5.0, 0.2), (30.0, 5.0, 0.7)]],  # the low one gives no birth
        [[(10.0, 5.0, 0.2), (30.2, 5.0, 0.3)]],  # the low one extends track 1
    ]
    state, outs = _run(config, frames)
    assert outs[0]["det_track"][0, 0].tolist() == [-1, 0, -1]
    assert outs[0]["det_born"][0, 0].tolist() == [False, True, False]
    assert outs[1]["det_track"][0, 0].tolist() == [-1, 0, -1]
    assert not outs[1]["det_born"][0, 0].any()
    assert int(state["alive"][0].sum()) == 1 and int(state["hits"][0, 0]) == 2
    assert int(state["next_id"][0]) == 2
    # births of one frame keep their order and ids with suppressed detections in between
    _, outs = _run(config, [[[(10.0, 5.0, 0.6), (30.0, 5.0, 0.1), (50.0, 5.0, 0.9)]]])
    assert outs[0]["track_id"][0][:2].tolist() == [1, 2]
    assert outs[0]["det_track"][0, 0].tolist() == [0, -1, 1]


def test_single_cav_factor_until_a_second_cav_matches():
    config = TrackerConfig.preset("dmstrack", single_cav_factor=0.5, score_mode="max", first_id=1)
    frames = [
        [[(10.0, 5.0, 0.8)], []],  # ego only
        [[(10.0, 5.0, 0.6)], [(10.1, 5.0, 0.7)]],  # CAV 1 joins: full score from now on
        [[(10.0, 5.0, 0.6)], []],
    ]
    state, outs = _run(config, frames)
    assert [_emitted_scores(o)[1] for o in outs] == pytest.approx([0.4, 0.8, 0.8])
    assert int(state["cavs"][0, 0]) == 0b11
    assert state["score"][0, 0].item() == pytest.approx(0.8)  # the confidence is unscaled
    # a track born from CAV 1 alone is scaled too; a CAV-1 duplicate of an ego birth of the same
    # frame updates that track (no second birth) and lifts the factor at once
    _, outs = _run(config, [[[], [(30.0, 5.0, 0.6)]], [[(50.0, 5.0, 0.9)], [(50.1, 5.0, 0.5)]]])
    assert _emitted_scores(outs[0]) == pytest.approx({1: 0.3})
    assert outs[1]["det_born"][0].tolist() == [[True, False, False], [False, False, False]]
    assert _emitted_scores(outs[1]) == pytest.approx({1: 0.3, 2: 0.9})


def test_emit_coasting_false_outputs_only_updated_tracks():
    frames = [[[(10.0, 5.0, 0.8), (30.0, 5.0, 0.7)]]] * 4 + [[[(10.2, 5.0, 0.8)]]]
    for coast, expected in ((True, {1, 2}), (False, {1})):
        config = TrackerConfig.preset("ab3dmot", emit_coasting=coast)
        _, outs = _run(config, frames)
        assert set(_emitted_scores(outs[-1])) == expected
        assert set(_emitted_scores(outs[-2])) == {1, 2}


def test_validation_names_the_bad_value():
    for bad, word in (({"score_mode": "median"}, "score_mode"),
                      ({"birth_score": float("nan")}, "birth_score"),
                      ({"single_cav_factor": -1.0}, "single_cav_factor"),
                      ({"emit_coasting": 1}, "emit_coasting")):
        with pytest.raises(ValueError, match=word):
            TrackerConfig(**bad)


def _write_layout(tmp_path):
    rng = np.random.default_rng(0)
    n_frames, entry = 6, SeqMapEntry("0000", 0, 5)
    folders = []
    for cav in ("ego", "1"):
        n = 2 * n_frames
        hwl = np.tile([1.5, 2.0, 4.0], (n, 1))
        xyz = np.stack([np.tile([10.0, 30.0], n_frames) + rng.normal(0, 0.1, n),
                        np.full(n, -1.0), np.full(n, 5.0)], 1)
        table = DetectionTable(
            frame=np.repeat(np.arange(n_frames), 2), type=np.full(n, 2),
            box2d=np.zeros((n, 4)), score=np.tile([0.9, 0.2], n_frames),
            box3d=np.concatenate([hwl, xyz, np.zeros((n, 1))], 1), alpha=np.zeros(n))
        folder = tmp_path / cav
        folder.mkdir()
        write_detections(folder / "0000.txt", table)
        folders.append(str(folder))
    write_seqmap(tmp_path / "seqmap.txt", [entry])
    return folders


def test_track_config_file(tmp_path, capsys):
    folders = _write_layout(tmp_path)
    cfg = tmp_path / "strict.yaml"
    cfg.write_text("preset: dmstrack\noverrides:\n  birth_score: 0.5\n  score_mode: max\n")
    assert load_run_config(cfg).tracker_config() == TrackerConfig.preset(
        "dmstrack", birth_score=0.5, score_mode="max")
    out = tmp_path / "out"
    args = ["track", "--config", str(cfg), "--detections", *folders, "--out", str(out),
            "--seqmap", str(tmp_path / "seqmap.txt")]
    assert cli.main(args) == 0
    lines = (out / "0000.txt").read_text().split("\n")
    assert len({line.split()[1] for line in lines if line}) == 1  # the 0.2 boxes gave no track
    bad = tmp_path / "bad.yaml"
    bad.write_text("preset: dmstrack\noverrides:\n  birth_scor: 0.5\n")
    capsys.readouterr()
    assert cli.main(["track", "--config", str(bad), "--detections", *folders, "--out",
                     str(out), "--seqmap", str(tmp_path / "seqmap.txt")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "birth_scor" in err and len(err.strip().splitlines()) == 1
