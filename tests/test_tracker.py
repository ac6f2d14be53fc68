"""Tracker: configuration, exact life cycle, multi-sensor updates, capacity, batching, gradients,
training loss, and the reference runs on V2V4Real (box-by-box agreement and AMOTA)."""

from __future__ import annotations

import json
import math
from collections import defaultdict

import numpy as np
import pytest
import torch

from trackenv import tracker
from trackenv.data.v2v4real import DetectionTable, SeqMapEntry, read_seqmap, read_tracking
from trackenv.envs import rollout as sequence
from trackenv.envs import track_data as padded
from trackenv.envs import tracking_runs
from trackenv.tracker import TrackerConfig

BOX = (4.0, 2.0, 1.5)  # l, w, h


def _box(x, z, ry=0.0):
    return [x, -1.0, z, ry, *BOX]


def _frame(dets_per_cav, n_det=4):
    """``[[box, ...] per CAV]`` -> boxes (1, C, D, 7), score (1, C, D), mask (1, C, D)."""
    n_cav = len(dets_per_cav)
    boxes = torch.zeros(1, n_cav, n_det, 7, dtype=torch.float64)
    boxes[..., 4:] = 1.0
    score = torch.zeros(1, n_cav, n_det, dtype=torch.float64)
    mask = torch.zeros(1, n_cav, n_det, dtype=torch.bool)
    for c, dets in enumerate(dets_per_cav):
        for d, b in enumerate(dets):
            boxes[0, c, d] = torch.tensor(b, dtype=torch.float64)
            score[0, c, d] = 0.5 + 0.01 * d
            mask[0, c, d] = True
    return boxes, score, mask


def _emitted(out):
    emit = out["emit"][0]
    ids = out["track_id"][0][emit]
    order = out["order"][0][emit]
    return ids[torch.argsort(order, descending=True)].tolist()


def test_presets_and_validation():
    ab = TrackerConfig.preset("ab3dmot")
    assert ab.p0_diag == (10.0,) * 7 + (10000.0,) * 3 and ab.joseph and ab.dtype == "float64"
    dm = TrackerConfig.preset("dmstrack")
    assert dm.p0_diag == (1.0,) * 10 and not dm.joseph and dm.dtype == "float32"
    for cfg in (ab, dm):
        assert cfg.q_diag == (1.0,) * 7 + (0.01,) * 3 and cfg.r_diag == (1.0,) * 7
        assert (cfg.metric, cfg.algorithm, cfg.threshold) == ("giou_3d", "hungarian", -0.2)
        assert (cfg.min_hits, cfg.max_age) == (3, 2)
    assert TrackerConfig.from_dict(dm.to_dict()) == dm
    bad = [
        ({"capacity": 0}, "capacity"), ({"dtype": "float16"}, "dtype"),
        ({"metric": "cosine"}, "metric"), ({"algorithm": "auction"}, "algorithm"),
        ({"metric": "dist_3d", "threshold": -2.0}, "threshold"), ({"threshold": 1.5}, "threshold"),
        ({"q_diag": (1.0,) * 9}, "q_diag"), ({"r_diag": (1.0,) * 6 + (-1.0,)}, "r_diag"),
        ({"max_age": 0}, "max_age"), ({"on_full": "drop"}, "on_full"),
        ({"min_variance": 0.0}, "min_variance"),
    ]
    for change, name in bad:
        with pytest.raises(ValueError, match=name):
            TrackerConfig(**change)
    with pytest.raises(ValueError, match="unknown tracker preset"):
        TrackerConfig.preset("sort")
    with pytest.raises(ValueError, match="unknown TrackerConfig fields"):
        TrackerConfig.from_dict({"speed": 1})


def test_single_sensor_life_cycle_exact():
    cfg = TrackerConfig.preset("ab3dmot")
    a, b, c = _box(0, 0), _box(30, 0), _box(60, 0)
    frames = {1: [a], 2: [a, c], 3: [a], 4: [a], 5: [a, b], 6: [a, b], 7: [b], 8: [], 9: []}
    expected = {1: [1], 2: [2, 1], 3: [2, 1], 4: [1], 5: [1], 6: [1], 7: [3, 1], 8: [3], 9: []}
    state = tracker.init_state(1, cfg)
    for f in range(1, 10):
        state, out = tracker.step(state, *_frame([frames[f]]), cfg)
        assert int(state["frame_count"][0]) == f
        assert _emitted(out) == expected[f], f
        if f == 6:
            alive = state["alive"][0]
            by_id = dict(zip(state["track_id"][0][alive].tolist(),
                             state["hits"][0][alive].tolist(), strict=True))
            assert by_id == {1: 6, 3: 2}  # A updated 5 times after its birth, B once
        if f == 7:  # A coasts: its prior, the stationary box, is emitted
            k = int(torch.nonzero(out["track_id"][0] == 1)[0, 0])
            np.testing.assert_allclose(out["box"][0, k].numpy(), a, atol=1e-12)
            assert int(out["score"][0, k] * 100) == 50
    assert int(state["alive"].sum()) == 0
    assert int(state["next_id"][0]) == 4


def test_multi_sensor_two_hits_in_one_frame_and_births_per_cav():
    cfg = TrackerConfig.preset("dmstrack", first_id=1)  # the ids below count from 1
    a, a1, d = _box(0, 0), _box(0.3, 0.2), _box(40, 0)
    state = tracker.init_state(1, cfg)
    state, out = tracker.step(state, *_frame([[a], [a1, d]]), cfg)
    alive = state["alive"][0]
    assert alive.sum() == 2
    assert state["track_id"][0][alive].tolist() == [1, 2]  # ego's birth first, then CAV 1's
    assert state["hits"][0][alive].tolist() == [2, 1]  # A: born from ego, updated by CAV 1
    assert out["det_track"][0].tolist() == [[0, -1, -1, -1], [0, 1, -1, -1]]
    assert out["det_born"][0].tolist() == [[True, False, False, False],
                                           [False, True, False, False]]
    assert _emitted(out) == [2, 1]
    # the track moved towards CAV 1's detection after its second update of the frame
    k = 0
    assert 0 < float(out["box"][0, k, 0]) < 0.3
    state, out = tracker.step(state, *_frame([[a], [a1]]), cfg)
    assert state["hits"][0][:2].tolist() == [4, 1]
    assert state["since_update"][0][:2].tolist() == [0, 1]
    state, out = tracker.step(state, *_frame([[], []]), cfg)
    assert _emitted(out) == [1]  # D: since_update = 2, not emitted and removed
    assert state["x"].dtype == state["Pc"].dtype == out["box"].dtype == torch.float32
    assert state["alive"][0].tolist()[:2] == [True, False]


def test_a_step_leaves_the_input_state_and_earlier_outputs_untouched():
    # the NumPy path updates and creates tracks in place, in arrays the step made itself
    cfg = TrackerConfig.preset("dmstrack")
    a, a1, d = _box(0, 0), _box(0.3, 0.2), _box(40, 0)
    state, out = tracker.step(tracker.init_state(1, cfg), *_frame([[a], [a1, d]]), cfg)
    kept_state, kept_out = state.clone(), out.clone()
    second = _frame([[_box(0.5, 0.1), _box(80, 0)], [_box(40.5, 0.2)]])  # updates and a birth
    new_state, _ = tracker.step(state, *second, cfg)
    assert not torch.equal(new_state["x"], state["x"])  # the step did change the tracks
    assert (state == kept_state).all() and (out == kept_out).all()


def test_capacity_grows_or_raises_and_never_drops():
    cfg = TrackerConfig.preset("ab3dmot", capacity=2)
    dets = [_box(20.0 * i, 0) for i in range(5)]
    state = tracker.init_state(1, cfg)
    state, out = tracker.step(state, *_frame([dets], n_det=5), cfg)
    assert state["x"].shape[1] >= 5 and int(state["alive"].sum()) == 5
    assert sorted(out["track_id"][0][out["emit"][0]].tolist()) == [1, 2, 3, 4, 5]
    strict = cfg.replace(on_full="raise")
    with pytest.raises(RuntimeError, match="capacity 2"):
        tracker.step(tracker.init_state(1, strict), *_frame([dets], n_det=5), strict)


def _random_tables(rng, n_frames, n_cav, *, n_objects=6):
    """Detection tables of noisy objects moving on straight lines, some frames missing."""
    tables = []
    start = rng.uniform(-30, 30, (n_objects, 2))
    vel = rng.uniform(-1, 1, (n_objects, 2))
    for _ in range(n_cav):
        rows = []
        for f in range(n_frames):
            for o in range(n_objects):
                if rng.random() < 0.25:
                    continue
                x, z = start[o] + f * vel[o] + rng.normal(0, 0.2, 2)
                rows.append([f, 2, 0, 0, 0, 0, rng.uniform(0.2, 1), 1.6, 1.9, 4.3, x, -1.0, z,
                             rng.uniform(-0.1, 0.1), 0.0])
            if rng.random() < 0.3:  # a false positive
                x, z = rng.uniform(-50, 50, 2)
                rows.append([f, 2, 0, 0, 0, 0, 0.1, 1.6, 1.9, 4.3, x, -1.0, z, 0.0, 0.0])
        v = np.asarray(rows, dtype=np.float64).reshape(-1, 15)
        tables.append(DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64),
                                     v[:, 2:6], v[:, 6], v[:, 7:14], v[:, 14]))
    return tables


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_batched_equals_one_at_a_time_and_small_capacity_equals_large(preset):
    rng = np.random.default_rng(7)
    n_cav = 1 if preset == "ab3dmot" else 2
    seqs = [(SeqMapEntry(f"{i:04d}", 0, n - 1), _random_tables(rng, n, n_cav))
            for i, n in enumerate([30, 12, 21])]
    cfg = TrackerConfig.preset(preset)
    batched, used = sequence.run_batch(padded.pad_detections(seqs), cfg)
    offset = 0
    for (entry, tables), together in zip(seqs, batched, strict=True):
        alone, n_ids = sequence.run_batch(padded.pad_detections([(entry, tables)]), cfg,
                                          id_offset=offset)
        offset += n_ids
        for field in ("frame", "track_id", "box3d", "score", "alpha", "box2d"):
            np.testing.assert_array_equal(getattr(alone[0], field), getattr(together, field))
        assert alone[0].type.tolist() == together.type.tolist()
        assert len(together) > 20
        assert set(together.frame.tolist()) <= set(range(entry.first, entry.last + 1))
    assert used == offset
    tiny, _ = sequence.run_batch(padded.pad_detections(seqs), cfg.replace(capacity=1))
    for a, b in zip(tiny, batched, strict=True):
        np.testing.assert_array_equal(a.track_id, b.track_id)
        np.testing.assert_array_equal(a.box3d, b.box3d)


def test_gradients_flow_to_residuals():
    cfg = TrackerConfig.preset("dmstrack", dtype="float64")
    rng = np.random.default_rng(3)
    frames = [[[_box(0.1 * t + rng.normal(0, 0.1), 2.0), _box(20 - 0.2 * t, 5)],
               [_box(0.1 * t + rng.normal(0, 0.1), 2.1)]] for t in range(5)]
    inputs = [_frame(f, n_det=2) for f in frames]
    gt = torch.tensor([[_box(0.1 * t, 2.0), _box(20 - 0.2 * t, 5)] for t in range(5)],
                      dtype=torch.float64)

    def final_state(res):
        state = tracker.init_state(1, cfg)
        total = res.new_zeros(())
        count = 0
        for t, (boxes, score, mask) in enumerate(inputs):
            state, out = tracker.step(state, boxes, score, mask, cfg, residuals=res[t])
            loss, pairs = tracker.tracking_loss(out, gt[t][None], torch.ones(1, 2, dtype=bool))
            total = total + loss.sum()
            count += int(pairs.sum())
        return state["x"][state["alive"]], total / count

    res = (0.1 * torch.randn(5, 1, 2, 2, 10, dtype=torch.float64)).requires_grad_()
    _, loss = final_state(res)
    loss.backward()
    assert torch.isfinite(res.grad).all() and res.grad.abs().sum() > 0
    res = res.detach().requires_grad_()
    assert torch.autograd.gradcheck(lambda r: final_state(r)[0].sum(0), (res,), fast_mode=True)


def test_non_finite_residuals_are_an_error_naming_the_detection():
    cfg = TrackerConfig.preset("dmstrack")
    boxes, score, mask = _frame([[_box(0.0, 2.0), _box(9.0, 2.0)], [_box(0.1, 2.0)]], n_det=2)
    res = torch.zeros(1, 2, 2, 10)
    res[0, 1, 1, 4] = float("nan")  # padding: ignored
    tracker.step(tracker.init_state(1, cfg), boxes, score, mask, cfg, residuals=res)
    res[0, 0, 1, 2] = float("inf")
    for grad in (False, True):
        with pytest.raises(ValueError, match="CAV 0, detection 1, component 2 is inf"):
            tracker.step(tracker.init_state(1, cfg), boxes, score, mask, cfg,
                         residuals=res.clone().requires_grad_(grad))


@pytest.mark.parametrize(("preset", "score_mode"),
                         [("ab3dmot", "last"), ("dmstrack", "last"), ("ab3dmot", "max"),
                          ("dmstrack", "mean")])
def test_gradient_path_and_numpy_path_are_bitwise_identical(preset, score_mode):
    # growth and compaction on both paths; float64 + Joseph (ab3dmot), float32 + simple form
    cfg = TrackerConfig.preset(preset, capacity=2, score_mode=score_mode)
    gen = torch.Generator().manual_seed(1)
    n_env, n_cav, n_det = 2, 2, 4
    residuals = (0.1 * torch.randn(6, n_env, n_cav, n_det, 10, generator=gen)).requires_grad_()
    base = torch.zeros(n_env, n_cav, n_det, 7, dtype=torch.float64)
    base[..., [0, 2]] = 15 * torch.randn(n_env, n_cav, n_det, 2, generator=gen,
                                         dtype=torch.float64)
    base[..., 3] = torch.randn(n_env, n_cav, n_det, generator=gen, dtype=torch.float64)
    base[..., 4:] = torch.tensor(BOX, dtype=torch.float64)
    with_grad, without = tracker.init_state(n_env, cfg), tracker.init_state(n_env, cfg)
    for t in range(6):
        noise = 0.05 * torch.randn(n_env, n_cav, n_det, 7, generator=gen, dtype=torch.float64)
        boxes = base + 0.3 * t + noise
        score = torch.rand(n_env, n_cav, n_det, generator=gen)
        mask = torch.rand(n_env, n_cav, n_det, generator=gen) > 0.2
        with_grad, out = tracker.step(with_grad, boxes, score, mask, cfg, residuals=residuals[t])
        with torch.no_grad():
            without, out_np = tracker.step(without, boxes, score, mask, cfg,
                                           residuals=residuals[t])
    assert with_grad["x"].requires_grad and not without["x"].requires_grad
    for key in ("x", "Pc", "score", "alive", "track_id", "hits", "since_update"):
        assert torch.equal(with_grad[key].detach(), without[key]), key
    assert torch.equal(out["emit"], out_np["emit"])


def test_tracking_loss_pairs_and_orientation():
    cfg = TrackerConfig.preset("ab3dmot")
    state = tracker.init_state(1, cfg)
    track = _box(0, 0, 0.3)
    state, _ = tracker.step(state, *_frame([[track, _box(50, 0)]]), cfg)
    gts = torch.tensor([[_box(0, 0, 0.3), _box(3, 4, 0.3), _box(10, 0, 0.3),
                         _box(0, 0, 0.3 + math.pi)]], dtype=torch.float64)
    cases = [([0], 0.0, 1), ([1], 0.0, 0), ([2], 0.0, 0), ([3], 0.0, 1), ([1, 0], 0.0, 1)]
    for idx, want, pairs in cases:
        gt = gts[:, idx]
        total, count = tracker.tracking_loss(state, gt, torch.ones(1, len(idx), dtype=bool))
        assert int(count[0]) == pairs and float(total[0]) == pytest.approx(want, abs=1e-9)
    total, count = tracker.tracking_loss(state, gts[:, [1]], torch.ones(1, 1, dtype=bool), gate=6)
    assert int(count[0]) == 1 and float(total[0]) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="gate"):
        tracker.tracking_loss(state, gts, torch.ones(1, 4, dtype=bool), gate=-1)


def test_track_terms_are_the_per_track_errors_and_ious():
    cfg = TrackerConfig.preset("ab3dmot")
    state = tracker.init_state(1, cfg)
    state, _ = tracker.step(state, *_frame([[_box(0, 0, 0.3), _box(50, 0), _box(20, 5)]]), cfg)
    # the same box; one shifted by 1 m along its length (yaw 0: along x); none for x = 50
    gts = torch.tensor([[_box(0, 0, 0.3), _box(21, 5), _box(90, 0)]], dtype=torch.float64)
    gt_mask = torch.ones(1, 3, dtype=bool)
    total_e, count_e, error, paired = tracker.track_terms(state, gts, gt_mask, gate=3.0)
    total, count = tracker.tracking_loss(state, gts, gt_mask, gate=3.0)
    assert torch.equal(total_e, total) and torch.equal(count_e, count)
    assert error.shape == paired.shape == state["alive"].shape
    assert int(paired.sum()) == int(count[0]) == 2
    assert not (paired & ~state["alive"]).any() and (error[~paired] == 0).all()
    torch.testing.assert_close(error.sum(1), total)
    assert sorted(error[paired].tolist()) == pytest.approx([0.0, 1.0])
    total_i, _, iou, paired_iou = tracker.track_terms(state, gts, gt_mask, gate=3.0,
                                                      measure="iou")
    assert torch.equal(total_i, total)  # the loss does not depend on the measure
    assert torch.equal(paired_iou, paired) and (iou[~paired] == 0).all()
    length = BOX[0]
    assert sorted(iou[paired].tolist()) == pytest.approx([(length - 1) / (length + 1), 1.0])
    with pytest.raises(ValueError, match="measure"):
        tracker.track_terms(state, gts, gt_mask, measure="giou")


# ----------------------------------------------------------------------------- real data

RUNS = {
    "cobevt_ab3dmot": ("ab3dmot", ["detections/cobevt/test"]),
    "late_fusion_ab3dmot": ("ab3dmot", ["detections/late_fusion/test"]),
    "multisensor_constant_cov": ("dmstrack", ["detections/pointpillars/test/ego",
                                              "detections/pointpillars/test/1"]),
}


@pytest.fixture(scope="module")
def reference_runs(v2v4real, tmp_path_factory):
    """Our tracks of the three reference runs, written as result files."""
    from trackenv.data.v2v4real import write_tracking

    seqmap = read_seqmap(v2v4real / "labels" / "test" / "seqmap.txt")
    out = {}
    for name, (preset, folders) in RUNS.items():
        run = tracking_runs.track_sequences([v2v4real / f for f in folders], seqmap,
                                            TrackerConfig.preset(preset), batch=True)
        folder = tmp_path_factory.mktemp(name)
        for entry in seqmap:
            write_tracking(folder / f"{entry.name}.txt", run.tables[entry.name])
        out[name] = folder
    return out


def _agreement(ours_dir, ref_dir):
    """(agreeing boxes, reference boxes): frame by frame, position by position (both write in
    reverse creation order), ids mapped one-to-one per sequence."""
    agree = total = 0
    for ref_path in sorted(ref_dir.glob("*.txt")):
        ours, ref = read_tracking(ours_dir / ref_path.name), read_tracking(ref_path)
        total += len(ref)
        rows_o, rows_r = defaultdict(list), defaultdict(list)
        for i, f in enumerate(ours.frame.tolist()):
            rows_o[f].append(i)
        for i, f in enumerate(ref.frame.tolist()):
            rows_r[f].append(i)
        mapping = {}
        for f, rr in rows_r.items():
            ro = rows_o.get(f, [])
            if len(ro) != len(rr):
                continue
            for io, ir in zip(ro, rr, strict=True):
                if mapping.setdefault(int(ours.track_id[io]), int(ref.track_id[ir])) != int(
                        ref.track_id[ir]):
                    continue
                err = np.abs(np.r_[ours.box3d[io], ours.score[io]]
                             - np.r_[ref.box3d[ir], ref.score[ir]]).max()
                agree += bool(err <= 1e-4)
        assert len(set(mapping.values())) == len(mapping)  # one-to-one
    return agree, total


@pytest.mark.parametrize("name", sorted(RUNS))
def test_reference_tracks_agree_box_by_box(reference_runs, v2v4real, name):
    agree, total = _agreement(reference_runs[name], v2v4real / "reference" / "tracks" / name)
    assert total > 30000 and agree >= 0.999 * total


@pytest.mark.parametrize("name", sorted(RUNS))
def test_reference_amota(reference_runs, v2v4real, name):
    metrics = pytest.importorskip("trackenv.metrics")
    expected = json.loads((v2v4real / "reference" / "metrics.json").read_text())[name]["py312"]
    result = metrics.evaluate_folders(reference_runs[name], v2v4real / "labels" / "test",
                                      protocol="reference")
    assert abs(result["AMOTA"] - expected["AMOTA"]) <= 5e-4
