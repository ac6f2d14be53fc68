"""The issue-31 options together: settings that change nothing give the default tracker bit for
bit, the gradient and numpy paths stay bitwise identical with every option on, and a run
config with the options tracks through ``trackenv track --config`` as ``run_batch`` does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackenv import cli, tracker
from trackenv.commands.track import load_run_config
from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    load_detection_folders,
    read_tracking,
    write_detections,
    write_seqmap,
)
from trackenv.envs import rollout
from trackenv.envs.track_data import pad_detections
from trackenv.tracker import TrackerConfig

OPTIONS = [
    {"detection_nms": 0.1},
    {"detection_nms": 0.1, "detection_nms_scope": "across", "detection_nms_suppressed": "update",
     "detection_nms_metric": "iou_3d"},
    {"two_stage_score": 0.5},
    {"two_stage_score": 0.5, "two_stage_threshold": -0.6},
    {"score_mode": "refine"},
    {"score_decay": 0.7},
    {"score_mode": "refine", "score_decay_step": 0.1},
    {"max_age": 3, "coast_min_score": 0.4, "death_score": 0.2, "score_decay": 0.8},
    {"immortal": True, "score_decay": 0.7, "coast_min_score": 0.3, "death_score": 0.05},
    {"immortal": True},
]


def _tables(rng, n_frames, n_cav, n_objects=6):
    """Noisy straight-line objects seen by every CAV (some misses, a few false positives)."""
    start, vel = rng.uniform(-30, 30, (n_objects, 2)), rng.uniform(-1, 1, (n_objects, 2))
    tables = []
    for c in range(n_cav):
        rows = []
        for f in range(n_frames):
            for o in range(n_objects):
                if rng.random() < 0.3:
                    continue
                x, z = start[o] + f * vel[o] + rng.normal(0, 0.3, 2) + 0.2 * c
                rows.append([f, 2, 0, 0, 0, 0, rng.uniform(0.2, 1), 1.6, 1.9, 4.3, x,
                             -1.0 - 0.3 * c, z, rng.uniform(-0.1, 0.1), 0.0])
            if rng.random() < 0.4:
                x, z = rng.uniform(-50, 50, 2)
                rows.append([f, 2, 0, 0, 0, 0, 0.25, 1.6, 1.9, 4.3, x, -1.0, z, 0.0, 0.0])
        v = np.asarray(rows, dtype=np.float64).reshape(-1, 15)
        tables.append(DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64),
                                     v[:, 2:6], v[:, 6], v[:, 7:14], v[:, 14]))
    return tables


def _data(seed=3):
    rng = np.random.default_rng(seed)
    return pad_detections([(SeqMapEntry(f"{i:04d}", 0, n - 1), _tables(rng, n, 2))
                           for i, n in enumerate([25, 18])])


def _same_tables(a, b):
    for x, y in zip(a, b, strict=True):
        for field in ("frame", "track_id", "box3d", "score"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_settings_that_change_nothing_give_the_default_tracker_bit_for_bit(preset):
    data = _data()
    base = TrackerConfig.preset(preset, min_hits=0)
    plain, _ = rollout.run_batch(data, base)
    # every score is >= 0.2: a split at 0 leaves the low stage empty; no two boxes coincide;
    # every confidence is >= 0 > -1
    for noop in ({"two_stage_score": 0.0}, {"detection_nms": 1.0}, {"score_decay": 1.0},
                 {"coast_min_score": -1.0, "death_score": -1.0}):
        tables, _ = rollout.run_batch(data, base.replace(**noop))
        _same_tables(tables, plain)


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: "-".join(map(str, o.values())))
def test_gradient_path_and_numpy_path_are_bitwise_identical_with_the_options(options):
    cfg = TrackerConfig.preset("dmstrack", capacity=2, min_hits=0, **options)
    gen = torch.Generator().manual_seed(2)
    n_env, n_cav, n_det, n_frames = 2, 2, 5, 9
    residuals = (0.1 * torch.randn(n_frames, n_env, n_cav, n_det, 10, generator=gen)
                 ).requires_grad_()
    base = torch.zeros(n_env, n_cav, n_det, 7, dtype=torch.float64)
    base[..., [0, 2]] = 12 * torch.randn(n_env, 1, n_det, 2, generator=gen, dtype=torch.float64)
    base[..., 4:] = torch.tensor((4.0, 2.0, 1.5), dtype=torch.float64)
    with_grad, without = tracker.init_state(n_env, cfg), tracker.init_state(n_env, cfg)
    for t in range(n_frames):
        noise = 0.3 * torch.randn(n_env, n_cav, n_det, 7, generator=gen, dtype=torch.float64)
        noise[..., 4:] = 0.0
        boxes = base + 0.4 * t + noise
        score = 0.2 + 0.8 * torch.rand(n_env, n_cav, n_det, generator=gen)
        mask = torch.rand(n_env, n_cav, n_det, generator=gen) > 0.3
        with_grad, out = tracker.step(with_grad, boxes, score, mask, cfg, residuals=residuals[t])
        with torch.no_grad():
            without, out_np = tracker.step(without, boxes, score, mask, cfg,
                                           residuals=residuals[t])
        assert torch.equal(out["emit"], out_np["emit"])
        assert torch.equal(out["score"].detach(), out_np["score"])
        assert torch.equal(out["det_track"], out_np["det_track"])
    assert with_grad["x"].requires_grad
    for key in ("x", "Pc", "score", "alive", "track_id", "hits", "since_update", "cavs"):
        assert torch.equal(with_grad[key].detach(), without[key]), key


def test_run_config_with_the_options_tracks_as_run_batch(tmp_path):
    rng = np.random.default_rng(1)
    entry = SeqMapEntry("0000", 0, 19)
    folders = []
    for cav, table in zip(("ego", "1"), _tables(rng, 20, 2), strict=True):
        (tmp_path / cav).mkdir()
        write_detections(tmp_path / cav / "0000.txt", table)
        folders.append(tmp_path / cav)
    write_seqmap(tmp_path / "seqmap.txt", [entry])
    cfg = tmp_path / "options.yaml"
    cfg.write_text("preset: dmstrack\noverrides:\n  min_hits: 0\n  detection_nms: 0.1\n"
                   "  two_stage_score: 0.4\n  score_mode: refine\n  score_decay: 0.8\n"
                   "  max_age: 3\n  coast_min_score: 0.5\n")
    config = load_run_config(cfg).tracker_config()
    assert config == TrackerConfig.preset(
        "dmstrack", min_hits=0, detection_nms=0.1, two_stage_score=0.4, score_mode="refine",
        score_decay=0.8, max_age=3, coast_min_score=0.5)
    out = tmp_path / "out"
    assert cli.main(["track", "--config", str(cfg), "--detections", *map(str, folders),
                     "--out", str(out), "--seqmap", str(tmp_path / "seqmap.txt")]) == 0
    written = read_tracking(out / "0000.txt")
    loaded = load_detection_folders(folders, [entry])
    (table,), _ = rollout.run_batch(pad_detections([(entry, loaded["0000"])]), config)
    np.testing.assert_array_equal(written.track_id, table.track_id)
    np.testing.assert_allclose(written.box3d, table.box3d, atol=1e-6)
    np.testing.assert_allclose(written.score, table.score, atol=1e-6)


def test_each_option_changes_the_tracks_of_the_test_data():
    # so that the bitwise and env tests above and below compare something
    data = _data()
    base = TrackerConfig.preset("dmstrack", min_hits=0)
    plain, _ = rollout.run_batch(data, base)
    for options in OPTIONS:
        tables, _ = rollout.run_batch(data, base.replace(**options))
        assert any(len(a) != len(b) or not np.array_equal(a.score, b.score)
                   or not np.array_equal(a.box3d, b.box3d)
                   for a, b in zip(tables, plain, strict=True)), options


@pytest.mark.parametrize("options", [OPTIONS[1], OPTIONS[3], OPTIONS[7], OPTIONS[8]],
                         ids=["nms", "two_stage", "gate", "immortal"])
def test_env_rollout_with_zero_actions_is_the_tracker(options):
    from tensordict import TensorDict

    from trackenv.envs import functional as core
    from trackenv.envs.track_actions import TRACK_ACTION_DIM

    config = TrackerConfig.preset("dmstrack", min_hits=0, **options)
    env_cfg = core.EnvConfig(tracker=config, track_actions=True, window=None, max_tracks=64)
    data = core.env_data(_data(), env_cfg)

    def zero(obs):
        action = {"residuals": torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                  "track": torch.zeros(obs["track_mask"].shape + (TRACK_ACTION_DIM,))}
        return TensorDict(action=TensorDict(action, batch_size=obs.batch_size),
                          batch_size=obs.batch_size)

    tables = core.rollout_tracks(data, config=env_cfg, policy=zero)
    plain, _ = rollout.run_batch(data, config)
    _same_tables([tables[e.name] for e in data.entries], plain)
