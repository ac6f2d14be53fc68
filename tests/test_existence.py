"""Duplicate suppression at birth (``birth_gap``), the learned existence score (features,
probability, checkpoint, learner) and its use through ``trackenv track --config``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_tracker_strict import _emitted_scores, _frame, _run, _write_layout

from learners.existence import ExistenceConfig, fit_existence, tp_labels
from trackenv import cli, tracker
from trackenv.commands.track import load_run_config
from trackenv.tracker import (
    EXISTENCE_FEATURES,
    TrackerConfig,
    existence_features,
    existence_param_count,
    existence_probability,
)
from trackenv.tracker.existence_model import FORMAT, load_existence

F = len(EXISTENCE_FEATURES)
REPO = Path(__file__).resolve().parents[1]


def test_birth_gap_suppresses_a_second_cavs_duplicate():
    # CAV 1's box of the ego's object, 3.5 m sideways: GIoU 3D -0.27 fails the -0.2 gate
    frames = [[[(10.0, 5.0, 0.9)], [(10.0, 8.5, 0.8), (40.0, 5.0, 0.7)]]]
    state, outs = _run(TrackerConfig.preset("dmstrack"), frames)
    assert int(state["alive"][0].sum()) == 3  # default: every unmatched detection is born
    state, outs = _run(TrackerConfig.preset("dmstrack", birth_gap=4.0), frames)
    assert int(state["alive"][0].sum()) == 2  # not the one 3.5 m from the ego's track
    assert outs[0]["det_track"][0, 1].tolist() == [-1, 1, -1]
    assert outs[0]["det_born"][0, 1].tolist() == [False, True, False]
    state, _ = _run(TrackerConfig.preset("dmstrack", birth_gap=3.0), frames)
    assert int(state["alive"][0].sum()) == 3  # 3.5 m is outside a 3 m gap


def test_existence_features_of_a_known_track():
    config = TrackerConfig.preset("dmstrack", min_hits=0)
    frames = [[[(10.0, 5.0, 0.6)], [(10.1, 5.0, 0.8)]],  # born by ego, matched by CAV 1
              [[(10.0, 5.0, 0.7)], []],
              [[], []]]  # coasting
    state = tracker.init_state(1, config)
    for dets in frames:
        state, _ = tracker.step(state, *_frame(dets), config)
    phi = _features_of(state)
    names = dict(zip(EXISTENCE_FEATURES, phi[0, 0], strict=True))
    assert names["log_hits"] == pytest.approx(np.log1p(3))  # three updates
    assert names["log_age"] == pytest.approx(np.log1p(2))  # two predictions since birth
    assert names["match_rate"] == pytest.approx(3 / 3)
    assert names["coasting"] == 1.0 and names["multi_cav"] == 1.0 and names["receiver"] == 1.0
    assert names["confidence"] == pytest.approx(0.7)  # last matched score
    assert names["near_older"] == 0.0  # no other track
    assert names["length"] == pytest.approx(4.0) and names["height"] == pytest.approx(1.5)


def _features_of(state):
    """Features of a TensorDict state through the named arrays of its bank."""
    return existence_features({k: v.numpy() for k, v in state.items() if k != "extra"},
                              state["alive"].numpy())


def test_near_older_marks_the_younger_of_two_close_tracks():
    config = TrackerConfig.preset("ab3dmot", min_hits=0)
    state, _ = _run(config, [[[(10.0, 5.0, 0.9), (25.0, 5.0, 0.9)]],
                             [[(10.0, 5.0, 0.9), (25.0, 5.0, 0.9), (11.0, 5.0, 0.5)]]])
    phi = _features_of(state)
    near = phi[0, :3, EXISTENCE_FEATURES.index("near_older")]
    assert near[0] == 0.0 and near[1] == pytest.approx(np.exp(-15.0 ** 2 / 2))
    assert near[2] == pytest.approx(np.exp(-0.5))  # 1 m from the older track 1


def _pairwise_features(bank, alive):
    """The features by their definition over every pair of slots, ``(B, K, K)``: the
    reference for the pair list of live slots that trackenv computes."""
    x = bank["x"]
    xz = x[..., [0, 2]].astype(np.float64)
    d2 = ((xz[:, :, None] - xz[:, None]) ** 2).sum(-1)
    older = alive[:, None, :] & (bank["order"][:, None, :] < bank["order"][:, :, None])
    near = np.zeros(d2.shape)
    near[older] = np.exp(-d2[older] / 2.0)
    hits, age, cavs = bank["hits"], bank["age"], bank["cavs"]
    phi = [bank["score"], np.log1p(hits), np.log1p(age), hits / (age + 1.0),
           bank["since_update"] > 0, (cavs & (cavs - 1)) != 0, (cavs & 1) != 0,
           np.hypot(xz[..., 0], xz[..., 1]) / 100.0, near.max(-1), x[..., 1], x[..., 4],
           x[..., 5], x[..., 6], np.hypot(x[..., 7], x[..., 9])]
    return np.stack([np.asarray(f, dtype=np.float64) for f in phi], -1)


def _random_bank(seed, batch, slots):
    rng = np.random.default_rng(seed)
    order = np.stack([rng.permutation(slots) for _ in range(batch)])
    return {"x": (rng.normal(size=(batch, slots, 10)) * 3).astype(np.float32),
            "score": rng.uniform(size=(batch, slots)).astype(np.float32),
            "hits": rng.integers(0, 9, (batch, slots)), "age": rng.integers(0, 9, (batch, slots)),
            "since_update": rng.integers(0, 3, (batch, slots)),
            "cavs": rng.integers(0, 4, (batch, slots)), "order": order}


@pytest.mark.parametrize("seed, batch, slots, live", [(0, 1, 1, 1.0), (1, 1, 7, 0.5),
                                                      (2, 3, 16, 0.3), (3, 4, 33, 0.0),
                                                      (4, 2, 40, 1.0)])
def test_existence_rows_are_the_pairwise_features_bit_for_bit(seed, batch, slots, live):
    from trackenv.tracker.existence_model import existence_rows

    bank = _random_bank(seed, batch, slots)
    alive = np.random.default_rng(seed + 100).uniform(size=(batch, slots)) < live
    reference = _pairwise_features(bank, alive)
    full = existence_features(bank, alive)
    assert full.shape == (batch, slots, F) and full.tobytes() == reference.tobytes()
    shuffled = np.random.default_rng(seed).permutation(batch * slots)  # any row order
    for rows in (np.nonzero(alive), np.nonzero(~alive), (np.zeros(0, int), np.zeros(0, int)),
                 np.unravel_index(shuffled, alive.shape)):
        got = existence_rows(bank, alive, rows)
        assert got.shape == (len(rows[0]), F) and got.tobytes() == reference[rows].tobytes()
    if alive.any() and not alive.all():  # the dead slots take no part in near_older
        moved = {**bank, "x": np.where(alive[..., None], bank["x"], np.float32(1e3))}
        live_rows = np.nonzero(alive)
        near = EXISTENCE_FEATURES.index("near_older")
        assert np.array_equal(existence_rows(moved, alive, live_rows)[:, near],
                              reference[live_rows][:, near])


def _random_params(hidden, seed=0):
    rng = np.random.default_rng(seed)
    params = rng.normal(size=existence_param_count(hidden))
    params[F:2 * F] = np.abs(params[F:2 * F]) + 0.5  # standard deviations
    return params


@pytest.mark.parametrize("hidden", [(), (5,), (4, 3)])
def test_existence_probability_is_the_torch_mlp(hidden):
    params = _random_params(hidden)
    phi = np.random.default_rng(1).normal(size=(7, F))
    mu, sd = params[:F], params[F:2 * F]
    u, at = torch.as_tensor((phi - mu) / sd), 2 * F
    widths = (F, *hidden, 1)
    for k, (i, o) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        w = torch.as_tensor(params[at:at + i * o].reshape(i, o))
        b = torch.as_tensor(params[at + i * o:at + i * o + o])
        at += i * o + o
        u = u @ w + b
        u = torch.tanh(u) if k < len(hidden) else torch.sigmoid(u)
    np.testing.assert_allclose(existence_probability(phi, params, hidden), u[:, 0].numpy(),
                               rtol=1e-12)


def test_existence_score_replaces_the_output_score():
    hidden = (3,)
    params = _random_params(hidden)
    config = TrackerConfig.preset("dmstrack", existence=tuple(params), existence_hidden=hidden)
    frames = [[[(10.0, 5.0, 0.6), (30.0, 5.0, 0.2)], [(10.1, 5.0, 0.8)]]] * 4
    state = tracker.init_state(1, config)
    for dets in frames:
        state, out = tracker.step(state, *_frame(dets), config)
    phi = existence_features({k: v.numpy() for k, v in state.items() if k != "extra"},
                             np.asarray(out["alive"]))
    expected = existence_probability(phi, params, hidden)[0]
    emitted = _emitted_scores(out)
    assert len(emitted) == 2
    for slot, tid in enumerate(out["track_id"][0][:2].tolist()):
        assert emitted[tid] == pytest.approx(float(expected[slot]), rel=1e-6)
    # the default (no existence model) outputs the last matched detection score
    assert sorted(_emitted_scores(_run(TrackerConfig.preset("dmstrack"), frames)[1][-1])
                  .values()) == pytest.approx([0.2, 0.8])


def test_existence_config_validation():
    with pytest.raises(ValueError, match="existence needs"):
        TrackerConfig(existence=(1.0, 2.0))
    with pytest.raises(ValueError, match="existence_hidden"):
        TrackerConfig(existence_hidden=(0,))
    with pytest.raises(ValueError, match="birth_gap"):
        TrackerConfig(birth_gap=-1.0)
    bad = list(_random_params(()))
    bad[0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        TrackerConfig(existence=tuple(bad))


def test_tp_labels_one_to_one_at_the_iou_threshold():
    box = np.array([1.5, 2.0, 4.0, 10.0, -1.0, 5.0, 0.0])
    shifted = box + np.array([0, 0, 0, 3.5, 0, 0, 0])  # IoU 0.07 with box
    frame = np.array([0, 0, 1, 2])
    boxes = np.stack([box, box, shifted, box])
    gt_frame, gt = np.array([0, 1]), np.stack([box, box])
    assert tp_labels(frame, boxes, gt_frame, gt, iou_threshold=0.25).tolist() == [
        True, False, False, False]


def test_fit_existence_separates_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(4000, F))
    label = (phi[:, 0] - 0.5 * phi[:, 4] + 0.2 * rng.normal(size=4000)) > 0
    config = ExistenceConfig(detections=("unused",), labels="unused", hidden=(8,), steps=150,
                             batch_size=1024, seed=0)
    params = fit_existence(phi, label, config)
    assert params == fit_existence(phi, label, config)  # the seed fixes the fit
    p = existence_probability(phi, params, (8,))
    accuracy = np.mean((p > 0.5) == label)
    assert accuracy > 0.9
    path = tmp_path / "existence.json"
    path.write_text(json.dumps({"format": FORMAT, "features": list(EXISTENCE_FEATURES),
                                "hidden": [8], "params": params}))
    assert load_existence(path) == (tuple(params), (8,))
    path.write_text(json.dumps({"format": FORMAT, "features": ["confidence"], "hidden": [],
                                "params": []}))
    with pytest.raises(ValueError, match="features"):
        load_existence(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="existence.json"):
        load_existence(path)


def test_track_config_with_existence_checkpoint(tmp_path):
    folders = _write_layout(tmp_path)
    params = list(_random_params(()))
    ckpt = tmp_path / "existence.json"
    ckpt.write_text(json.dumps({"format": FORMAT, "features": list(EXISTENCE_FEATURES),
                                "hidden": [], "params": params}))
    cfg = tmp_path / "strict.yaml"
    cfg.write_text(f"preset: dmstrack\noverrides:\n  min_hits: 0\nexistence: {ckpt}\n")
    config = load_run_config(cfg).tracker_config()
    assert config.existence == tuple(params) and config.min_hits == 0
    out = tmp_path / "out"
    assert cli.main(["track", "--config", str(cfg), "--detections", *folders, "--out", str(out),
                     "--seqmap", str(tmp_path / "seqmap.txt")]) == 0
    scores = [float(line.split()[-1]) for line in (out / "0000.txt").read_text().splitlines()]
    assert scores and all(0.0 < s < 1.0 for s in scores)
    assert not set(scores) <= {0.9, 0.2}  # the existence probabilities, not detection scores


def test_shipped_strict_config_on_the_v2v4real_test_split(v2v4real, tmp_path, monkeypatch):
    """Issue 8's bar: ``strict`` AMOTA >= 0.38 and ``reference`` >= 0.439 on the test split."""
    from trackenv.metrics import evaluate_folders

    monkeypatch.chdir(REPO)
    out = tmp_path / "out"
    det = v2v4real / "detections" / "pointpillars" / "test"
    assert cli.main(["track", "--config", "configs/strict_v2v4real.yaml", "--detections",
                     str(det / "ego"), str(det / "1"), "--out", str(out)]) == 0
    labels = v2v4real / "labels" / "test"
    strict = evaluate_folders(out, labels, protocol="strict")
    reference = evaluate_folders(out, labels, protocol="reference")
    assert strict["AMOTA"] >= 0.38 and reference["AMOTA"] >= 0.439


def test_existence_learner_shows_progress_and_logs_each_fit(tmp_path, capsys):
    """``learners.existence``: a progress bar per fit, each fold's held-out AMOTA on screen (%)
    as it comes, and ``out_dir/log.json`` + the TorchRL CSV logger's files (fractions)."""
    from learners import existence
    from trackenv.data import synthetic

    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=30), seed=1,
                                  split="train")
    root = synthetic.write_scenario(scenario, tmp_path / "data")
    config = tmp_path / "existence.yaml"
    dets = "".join(f"  - {root / 'detections' / 'train' / c}\n" for c in scenario.cav_names)
    config.write_text(f"detections:\n{dets}labels: {root / 'labels' / 'train'}\nhidden: [4]\n"
                      "steps: 30\nbatch_size: 256\nlog_every: 10\n")
    out, run = tmp_path / "e.json", tmp_path / "run"
    assert existence.main(["--config", str(config), "--out", str(out), "--out-dir", str(run),
                           "--set", "logger=csv"]) == 0
    captured = capsys.readouterr()
    assert "existence fold0" in captured.err and "loss=" in captured.err  # the progress bar
    folds = [line for line in captured.out.splitlines() if line.startswith("fold ")]
    assert len(folds) == 2 and all(line.endswith("%") for line in folds)
    records = json.loads((run / "log.json").read_text())
    assert [(r["fit"], r["step"]) for r in records if "loss" in r] == [
        (f, s) for f in ("fold0", "fold1", "all") for s in (10, 20, 30)]
    held = [r for r in records if "held_out_strict_amota" in r]
    assert len(held) == 2 and all(0.0 <= r["held_out_strict_amota"] <= 1.0 for r in held)
    loss = (run / "metrics" / "scalars" / "fold1" / "loss.csv").read_text().splitlines()
    assert loss == [f"{r['step']},{r['loss']}" for r in records
                    if r["fit"] == "fold1" and "loss" in r]
    assert json.loads(out.read_text())["format"] == FORMAT
    assert existence.main(["--config", str(config), "--set", "logger=wandb"]) == 2
    assert "logger" in capsys.readouterr().err
