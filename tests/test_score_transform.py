"""Issue 29, real detector scores: any finite score is tracked and written as the detector gave it
(KITTI-format files with logit scores), and the components that read a score as a probability
take it through a named transform (``trackenv.tracker.score_transform``: the env's ``score``
observation, the existence features), never silently."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from trackenv import cli
from trackenv.data.poses import write_oxts
from trackenv.data.synthetic import SynthConfig, generate
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    read_detections,
    read_tracking,
    write_detections,
    write_tracking,
)
from trackenv.envs import functional as core
from trackenv.envs.rollout import run_batch
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.envs.track_data import pad_detections
from trackenv.metrics import evaluate_folders
from trackenv.tracker import TrackerConfig, existence_features
from trackenv.tracker.score_transform import ScoreTransform

LOW, HIGH = -8, 23  # integer logit scores: negative and above 1, exact in the files' 6 decimals


def _affine(s):
    """``[LOW, HIGH] -> [0, 1)``, ``p = (s + 8) / 32``: exact in binary and in 6 decimals."""
    return (np.asarray(s, dtype=np.float64) - LOW) / 32.0


@pytest.fixture(scope="module")
def kitti_logits(tmp_path_factory):
    """A generated KITTI-format set (2 sequences, frame-count map, labels) with integer logit
    detection scores ``s = round(4 logit(p) + 2)``, and the same set with ``_affine(s)``."""
    root = tmp_path_factory.mktemp("kitti")
    scenario = generate(SynthConfig.default(sequences=2, frames=40), seed=5, split="test")
    seqmap = "".join(f"{s.name} empty 000000 {s.num_frames:06d}\n" for s in scenario.sequences)
    for seq in scenario.sequences:
        write_tracking(root / "labels" / f"{seq.name}.txt", seq.labels, with_score=False)
        det: DetectionTable = seq.detections[0]
        p = np.clip(det.score, 1e-6, 1 - 1e-6)
        s = np.clip(np.round(4.0 * np.log(p / (1 - p)) + 2.0), LOW, HIGH)
        write_detections(root / "logits" / f"{seq.name}.txt", dataclasses.replace(det, score=s))
        write_detections(root / "affine" / f"{seq.name}.txt",
                         dataclasses.replace(det, score=_affine(s)))
    for name in ("labels", "logits", "affine"):
        (root / name / "seqmap.txt").write_text(seqmap)
    return root


def _track(root, folder, out):
    assert cli.main(["track", "--preset", "ab3dmot", "--detections", str(root / folder),
                     "--out", str(out)]) == 0


def test_logit_scores_are_tracked_and_written_unchanged(kitti_logits, tmp_path):
    root = kitti_logits
    _track(root, "logits", tmp_path / "logits")
    _track(root, "affine", tmp_path / "affine")
    given, written = set(), set()
    for name in ("0000", "0001"):
        given |= set(np.loadtxt(root / "logits" / f"{name}.txt", delimiter=",")[:, 6].tolist())
        logit_lines = (tmp_path / "logits" / f"{name}.txt").read_text().splitlines()
        affine_lines = (tmp_path / "affine" / f"{name}.txt").read_text().splitlines()
        assert len(logit_lines) == len(affine_lines) > 50
        for a, b in zip(logit_lines, affine_lines, strict=True):
            *fields_a, score_a = a.split(" ")
            *fields_b, score_b = b.split(" ")
            assert fields_a == fields_b  # byte for byte but the score column
            assert float(score_b) == _affine(float(score_a))
        written |= set(read_tracking(tmp_path / "logits" / f"{name}.txt").score.tolist())
    assert written <= given  # the score of a detection (AB3DMOT: the last matched one)
    assert min(written) < 0 and max(written) > 1
    for protocol in ("reference", "strict"):
        a = evaluate_folders(tmp_path / "logits", root / "labels", protocol=protocol)
        b = evaluate_folders(tmp_path / "affine", root / "labels", protocol=protocol)
        # an affine map keeps every number; the score thresholds (track means) are mapped with
        # the scores (to the rounding of a mean)
        assert a["AMOTA"] > 0 and a["best_threshold"] != b["best_threshold"]
        assert b["best_threshold"] == pytest.approx(_affine(a["best_threshold"]), rel=1e-12)
        for row_a, row_b in zip(a.pop("per_threshold"), b.pop("per_threshold"), strict=True):
            assert row_b.pop("threshold") == pytest.approx(_affine(row_a.pop("threshold")),
                                                           rel=1e-12)
            assert row_a == row_b
        a.pop("best_threshold"), b.pop("best_threshold")
        assert a == b


def test_kitti_example_runs_on_logit_scores(kitti_logits, tmp_path):
    # the README's / docs/kitti.md's KITTI commands as written, on files with logit scores:
    # AB3DMOT's per-class folders, KITTI's frame-count map, oxts poses, three classes
    root = kitti_logits
    scenario = generate(SynthConfig.default(sequences=2, frames=40), seed=5, split="test")
    det = tmp_path / "AB3DMOT/data/KITTI/detection"
    seqmap = tmp_path / "AB3DMOT/scripts/KITTI/evaluate_tracking.seqmap.val"
    oxts = tmp_path / "KITTI/tracking/training/oxts"
    seqmap.parent.mkdir(parents=True)
    seqmap.write_bytes((root / "logits" / "seqmap.txt").read_bytes())
    for seq in scenario.sequences:
        table = read_detections(root / "logits" / f"{seq.name}.txt")
        for name, kind in (("Car", 2), ("Pedestrian", 1), ("Cyclist", 3)):
            write_detections(det / f"pointrcnn_{name}_val" / f"{seq.name}.txt",
                             dataclasses.replace(table, type=np.full(len(table), kind)))
        write_oxts(oxts / f"{seq.name}.txt", seq.receiver_pose, "v2v4real")
    out = tmp_path / "results/pointrcnn_val"
    assert cli.main(["track", "--detections", str(det / "pointrcnn_{category}_val"),
                     "--seqmap", str(seqmap), "--category", "car", "pedestrian", "cyclist",
                     "--poses", str(oxts), "--axes", "kitti", "--out", str(out)]) == 0
    assert cli.main(["eval", "--tracks", str(out / "car"), "--labels", str(root / "labels"),
                     "--seqmap", str(seqmap), "--category", "car"]) == 0
    for category in ("car", "pedestrian", "cyclist"):
        scores = read_tracking(out / category / "0000.txt").score
        assert scores.min() < 0 and scores.max() > 1


def test_non_finite_scores_are_refused_at_their_line(tmp_path, capsys):
    det = tmp_path / "det"
    det.mkdir()
    (det / "seqmap.txt").write_text("0000 empty 000000 000001\n")
    good = "0,2,0,0,0,0,{s},1.5,1.6,3.9,2.0,1.6,10.0,0.1,0.0\n"
    (det / "0000.txt").write_text(good.format(s=16.3) + good.format(s="inf"))
    assert cli.main(["track", "--detections", str(det), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{det / '0000.txt'}:2: field 7 is not finite ('inf')")
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("name, scale, shift, want", [
    ("identity", 1.0, 0.0, [-2.0, 0.5, 16.3]),
    ("affine", 0.04, 0.2, [0.04 * -2.0 + 0.2, 0.04 * 0.5 + 0.2, 0.04 * 16.3 + 0.2]),
    ("sigmoid", 0.5, -1.0, [1 / (1 + math.exp(-(0.5 * v - 1.0))) for v in (-2.0, 0.5, 16.3)]),
])
def test_score_transforms(name, scale, shift, want):
    np.testing.assert_allclose(ScoreTransform(name, scale, shift)(np.array([-2.0, 0.5, 16.3])),
                               want, rtol=0, atol=1e-15)
    assert ScoreTransform("sigmoid")(np.array([-1e4]))[0] == 0.0  # no overflow warning, p = 0


@pytest.mark.parametrize("fields, problem", [
    ({"name": "softmax"}, "score_transform must be one of"),
    ({"name": "identity", "scale": 2.0}, "score_transform affine or sigmoid"),
    ({"name": "affine", "scale": -1.0}, "score_scale must be > 0"),
    ({"name": "affine", "shift": float("nan")}, "score_shift must be a finite number"),
])
def test_score_transforms_are_validated(fields, problem):
    with pytest.raises(ValueError, match=problem):
        ScoreTransform(**fields)
    with pytest.raises(ValueError, match=problem.replace("score_", "existence_score_")):
        TrackerConfig(**{f"existence_score_{'transform' if k == 'name' else k}": v
                         for k, v in fields.items()})


def test_existence_confidence_goes_through_the_configs_map():
    config = TrackerConfig(existence_score_transform="sigmoid", existence_score_scale=0.5)
    bank = {"x": np.zeros((1, 2, 10)), "score": np.array([[-3.0, 12.0]]),
            "hits": np.ones((1, 2)), "age": np.ones((1, 2)), "since_update": np.zeros((1, 2)),
            "cavs": np.ones((1, 2), dtype=np.int64), "order": np.array([[0, 1]])}
    alive = np.ones((1, 2), dtype=bool)
    raw = existence_features(bank, alive)
    mapped = existence_features(bank, alive, config.existence_score_map())
    np.testing.assert_array_equal(raw[..., 0], bank["score"])
    np.testing.assert_allclose(mapped[..., 0], 1 / (1 + np.exp(-0.5 * bank["score"])))
    np.testing.assert_array_equal(raw[..., 1:], mapped[..., 1:])


def test_a_negative_birth_score_applies_to_logit_scores():
    frames = [[(0.0, 10.0, 2.0), (20.0, 10.0, -1.0)]] * 4  # (x, z, score) per detection
    rows = [[f, 2, 0, 0, 0, 0, s, 1.5, 1.6, 3.9, x, 1.6, z, 0.0, 0.0]
            for f, dets in enumerate(frames) for x, z, s in dets]
    v = np.asarray(rows, dtype=np.float64)
    table = DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                           v[:, 6], v[:, 7:14], v[:, 14])
    data = pad_detections([(SeqMapEntry("0000", 0, 3), [table])])
    for birth_score, tracks in ((0.0, 2), (-0.5, 1)):  # 0: no threshold, as AB3DMOT
        (tab,), used = run_batch(data, TrackerConfig.preset("ab3dmot", min_hits=1,
                                                            birth_score=birth_score))
        assert used == tracks and set(tab.score.tolist()) <= {2.0, -1.0}


def _logit_data():
    table = DetectionTable(np.array([0, 0, 1]), np.array([2, 2, 2]), np.zeros((3, 4)),
                           np.array([-0.85, 16.3, 3.0]),
                           np.array([[1.5, 1.6, 3.9, 2.0, 1.6, 10.0, 0.1],
                                     [1.5, 1.6, 3.9, 20.0, 1.6, 10.0, 0.1],
                                     [1.5, 1.6, 3.9, 2.1, 1.6, 10.0, 0.1]]), np.zeros(3))
    return pad_detections([(SeqMapEntry("0000", 0, 1), [table])])


def test_the_env_refuses_logits_without_a_transform():
    with pytest.raises(ValueError, match=r"scores range -0\.85\.\.16\.3, mapped by score_transform"
                                         r" identity"):
        core.env_data(_logit_data(), core.EnvConfig())
    with pytest.raises(ValueError, match=r"affine 0\.1 s \+ 0 to -0\.085\.\.1\.63"):
        core.env_data(_logit_data(), core.EnvConfig(score_transform="affine", score_scale=0.1))


@pytest.mark.parametrize("fields", [
    {"score_transform": "sigmoid"},
    {"score_transform": "affine", "score_scale": 1 / 17.15, "score_shift": 0.85 / 17.15},
])
def test_the_env_observes_mapped_scores_inside_its_spec(fields):
    config = core.EnvConfig(preset="ab3dmot", window=None, **fields)
    data = core.env_data(_logit_data(), config)
    raw = torch.tensor([-0.85, 16.3, 3.0], dtype=torch.float64)
    got = data.score[data.det_mask].to(torch.float64)
    torch.testing.assert_close(got, torch.from_numpy(config.score_map()(raw.numpy())).to(
        got.dtype))
    env = TrackEnv(batch_size=[1], data=_logit_data(), config=config, seed=0)
    td = env.reset()
    assert env.observation_spec["score"].is_in(td["score"])
    assert float(td["score"].max()) <= 1.0 and float(td["score"][td["det_mask"]].min()) >= 0.0


def test_identity_env_data_is_the_data_itself():
    scenario = generate(SynthConfig.default(sequences=1, frames=10), seed=1, split="test")
    data = core.from_scenario(scenario)
    assert core.env_data(data, core.EnvConfig()).score.equal(
        data.score.to(core.EnvConfig().torch_dtype))
