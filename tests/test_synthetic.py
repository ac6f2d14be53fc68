"""Synthetic scenario generator: determinism, files, the configured noise and detection model."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest

from trackenv.data.synthetic import (
    SynthConfig,
    generate,
    load_scenario,
    oracle_residuals,
    to_internal,
    write_scenario,
)
from trackenv.data.synthetic_sensor import (
    LocalisationConfig,
    SensorConfig,
    detection_probability,
    observe,
    visibility,
)
from trackenv.data.synthetic_world import SceneConfig, simulate_world
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap


def _small(**scene) -> SynthConfig:
    return SynthConfig.default(sequences=2, frames=40, **scene)


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def clean_noise() -> SynthConfig:
    """Box noise only: no flips / confusion / correlations, so residuals are plain Gaussians."""
    base = SynthConfig.default(sequences=2, frames=150)
    sensor = dataclasses.replace(base.sensor, noise_corr=0.0, flip_prob=0.0,
                                 flip_occlusion_gain=0.0, confusion_prob=0.0,
                                 confusion_occlusion_gain=0.0)
    loc = dataclasses.replace(base.localisation, corr=0.0)
    return dataclasses.replace(base, sensor=sensor, localisation=loc)


@pytest.fixture(scope="module")
def clean_scenario(clean_noise):
    return generate(clean_noise, seed=11)


def _errors(seq, cav: int):
    """Residuals ``(M, 7)`` of the true detections of ``cav`` that are labelled, their std and
    the sender's range."""
    labels = seq.labels
    truth = {(int(f), int(t)): b for f, t, b in zip(labels.frame, labels.track_id,
                                                    to_internal(labels.box3d), strict=True)}
    det = seq.cav[cav]
    rows = [i for i in range(len(det)) if (int(det.frame[i]), int(det.target[i])) in truth]
    true = np.stack([truth[(int(det.frame[i]), int(det.target[i]))] for i in rows])
    err = det.box[rows] - true
    local_range = np.hypot(det.box_local[rows, 0], det.box_local[rows, 2])
    return err, det.noise_std[rows, :7], local_range


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    config = _small()
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        write_scenario(generate(config, seed=seed), tmp_path / name)
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "c")


def _feed(h, value) -> None:
    """Hash every field of (nested) dataclasses, tuples and arrays (object arrays by their
    strings: their bytes are pointers)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            h.update(f.name.encode())
            _feed(h, getattr(value, f.name))
    elif isinstance(value, (tuple, list)):
        h.update(b"[%d" % len(value))
        for v in value:
            _feed(h, v)
    elif isinstance(value, np.ndarray):
        h.update(f"{value.dtype.str}{value.shape}".encode())
        if value.dtype == object:
            h.update("\x00".join(map(str, value.ravel().tolist())).encode())
        else:
            h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


# sha256 of the generated data, computed on commit 7f5a9fa (before observe / simulate_world
# were split into functions of one job): the generator's output must stay byte for byte the
# same. (Computed with this repository's numpy on x86-64 Linux; another libm may move last bits.)
SCENARIO_SHA256 = "725f18c5bac2e2a972c96b0470be99f9271e28ec1d04249bcbcfedc04b975700"


def test_generated_scenario_is_byte_for_byte_the_pinned_one():
    # 4 sequences, 3 CAVs: the layouts intersection, straight, curve, curve
    scenario = generate(SynthConfig.default(sequences=4, frames=50, cavs=3), seed=3,
                        split="train")
    h = hashlib.sha256()
    _feed(h, scenario.sequences)
    assert h.hexdigest() == SCENARIO_SHA256


def test_files_are_the_v2v4real_layout_and_load_back_equal(tmp_path):
    config = _small(cavs=3)
    scenario = generate(config, seed=2)
    write_scenario(scenario, tmp_path)
    seqmap = read_seqmap(tmp_path / "labels" / "test" / "seqmap.txt")
    assert [(e.name, e.first, e.last) for e in seqmap] == [("0000", 0, 39), ("0001", 0, 39)]
    folders = [tmp_path / "detections" / "test" / c for c in ("ego", "1", "2")]
    dets = load_detection_folders(folders, seqmap)
    labels = load_label_folder(tmp_path / "labels" / "test", seqmap)
    loaded = load_scenario(tmp_path, split="test")
    assert loaded.config == config and loaded.seed == 2
    for seq, back in zip(scenario.sequences, loaded.sequences, strict=True):
        np.testing.assert_array_equal(labels[seq.name].box3d, seq.labels.box3d)
        np.testing.assert_array_equal(labels[seq.name].track_id, seq.labels.track_id)
        for c in range(3):
            np.testing.assert_array_equal(dets[seq.name][c].box3d, seq.detections[c].box3d)
            np.testing.assert_array_equal(dets[seq.name][c].score, seq.detections[c].score)
            for field in ("noise_std", "bev", "target", "visibility", "box_local"):
                np.testing.assert_array_equal(getattr(back.cav[c], field),
                                              getattr(seq.cav[c], field))
        np.testing.assert_array_equal(back.cav_pose, seq.cav_pose)
        assert seq.cav[0].bev.shape[1:] == (2, 8, 8) and seq.cav[0].bev.dtype == np.float32


def test_splits_differ_and_sequences_are_independent_of_their_count():
    config = _small()
    test, train = generate(config, seed=1, split="test"), generate(config, seed=1, split="train")
    assert not np.array_equal(test.sequences[0].labels.box3d, train.sequences[0].labels.box3d)
    one = generate(dataclasses.replace(config, sequences=1), seed=1, split="test")
    np.testing.assert_array_equal(one.sequences[0].detections[1].box3d,
                                  test.sequences[0].detections[1].box3d)


def test_labels_lie_in_the_area_and_exclude_the_ego():
    scenario = generate(_small(), seed=3)
    x_max, z_max = scenario.config.scene.area
    for seq in scenario.sequences:
        box = seq.labels.box3d
        assert len(box) > 0
        assert np.all(np.abs(box[:, 3]) <= x_max) and np.all(np.abs(box[:, 5]) <= z_max)
        assert not np.any((np.abs(box[:, 3]) < 1.0) & (np.abs(box[:, 5]) < 1.0))  # ego at 0
        assert np.all(np.diff(seq.labels.frame) >= 0)
        # the ego's pose is the identity, the other CAV's is its offset in the ego frame
        np.testing.assert_allclose(seq.cav_pose[0], 0.0, atol=1e-6)
        assert np.all(np.hypot(seq.cav_pose_true[1, :, 0], seq.cav_pose_true[1, :, 2]) > 4.0)


def test_measured_box_noise_matches_the_configured_std_per_range(clean_scenario):
    """Ego detections: the residuals divided by the stored std have unit RMS in every range bin
    (10%), for the centre and the size; and the configured std grows with range."""
    errs, stds, ranges = zip(*(_errors(s, 0) for s in clean_scenario.sequences), strict=True)
    err, std, rng = np.concatenate(errs), np.concatenate(stds), np.concatenate(ranges)
    dims = [0, 1, 2, 4, 5, 6]  # x y z l w h (the yaw has flips/confusion modes)
    mean_std = []
    for lo, hi in ((0.0, 20.0), (20.0, 40.0), (40.0, 70.0)):
        m = (rng >= lo) & (rng < hi)
        assert m.sum() > 300
        rms = np.sqrt(np.mean((err[m][:, dims] / std[m][:, dims]) ** 2, axis=0))
        assert np.all(np.abs(rms - 1.0) < 0.1), (lo, hi, rms)
        mean_std.append(std[m][:, [0, 2]].mean())
    assert mean_std[0] < mean_std[1] < mean_std[2]


def test_localisation_error_is_part_of_the_stored_std(clean_scenario):
    """CAV 1's boxes carry its pose error: larger than the ego's, and the stored std (sensor and
    localisation) still predicts the residuals (15%: one pose error moves all boxes of a frame)."""
    err0, std0, _ = _errors(clean_scenario.sequences[0], 0)
    err1, std1, _ = _errors(clean_scenario.sequences[0], 1)
    assert np.median(std1[:, 1]) > 3 * np.median(std0[:, 1])  # vertical pose error dominates
    rms = np.sqrt(np.mean((err1[:, [0, 1, 2]] / std1[:, [0, 1, 2]]) ** 2, axis=0))
    assert np.all(np.abs(rms - 1.0) < 0.15), rms


def test_detection_rate_falls_with_occlusion_and_range():
    config = SynthConfig.default(frames=150)
    world = simulate_world(np.random.default_rng(4), config.scene, sensor_range=100.0)
    t_count, v_count = world.num_frames, world.num_vehicles
    zeros = np.zeros((t_count, 5))
    det, vis = observe(np.random.default_rng(5), world, 0, config.scene, config.sensor,
                       pose_error=zeros, pose_error_std=np.zeros(5),
                       true_pose=np.zeros((t_count, 4)), velocity=np.zeros((t_count, v_count, 3)))
    hit = np.zeros((t_count, v_count), dtype=bool)
    true = det.target >= 0
    hit[det.frame[true], det.target[true]] = True
    dist = np.hypot(*(world.xy - world.xy[:, world.cav[0]][:, None, :]).transpose(2, 0, 1))
    near = (dist < 40.0) & world.active
    near[:, world.cav[0]] = False
    rates = [hit[near & (vis > lo) & (vis <= hi)].mean()
             for lo, hi in ((0.75, 1.0), (0.25, 0.75), (0.1, 0.25))]
    assert rates[0] > rates[1] > rates[2]
    assert hit[near & (vis <= 0.05)].sum() == 0  # not seen, never detected
    p = detection_probability(config.sensor, np.array([10.0, 60.0, 90.0, 120.0]), np.ones(4))
    assert p[0] > p[1] > p[2] > 0 and p[3] == 0


def _visibility_by_sampling(origin, origin_h, centre, yaw, dims, bottom, valid, lateral,
                            heights):
    """The definition: sample each ray densely and test every other box."""
    out = np.zeros(valid.shape)
    ts = np.linspace(0.0, 1.0, 2001)
    lam = np.linspace(-0.8, 0.8, lateral)
    for f, i in zip(*np.nonzero(valid), strict=True):
        u = (centre[f, i] - origin[f]) / np.linalg.norm(centre[f, i] - origin[f])
        perp = np.array([-u[1], u[0]])
        c, s = np.cos(yaw[f, i]), np.sin(yaw[f, i])
        half = (0.5 * dims[f, i, 0] * abs(perp @ [c, s])
                + 0.5 * dims[f, i, 1] * abs(perp @ [-s, c]))
        seen = []
        for la in lam:
            for hf in heights:
                q = centre[f, i] + perp * half * la
                qz = bottom[f, i] + dims[f, i, 2] * hf
                pts = origin[f] + ts[:, None] * (q - origin[f])
                z = origin_h[f] + ts * (qz - origin_h[f])
                blocked = False
                for j in np.flatnonzero(valid[f]):
                    if j == i:
                        continue
                    cj, sj = np.cos(yaw[f, j]), np.sin(yaw[f, j])
                    rel = pts - centre[f, j]
                    lx, ly = cj * rel[:, 0] + sj * rel[:, 1], -sj * rel[:, 0] + cj * rel[:, 1]
                    inside = ((np.abs(lx) <= dims[f, j, 0] / 2) & (np.abs(ly) <= dims[f, j, 1] / 2)
                              & (z < bottom[f, j] + dims[f, j, 2]))
                    blocked |= bool(inside.any())
                seen.append(not blocked)
        out[f, i] = np.mean(seen)
    return out


def test_vectorised_visibility_equals_the_sampled_definition():
    rng = np.random.default_rng(1)
    f, n = 3, 10
    origin = rng.uniform(-2, 2, (f, 2))
    origin_h = np.full(f, 1.9)
    centre = rng.uniform(-20, 20, (f, n, 2))
    yaw = rng.uniform(-3, 3, (f, n))
    dims = np.stack([rng.uniform(3.5, 6, (f, n)), rng.uniform(1.7, 2.2, (f, n)),
                     rng.uniform(1.3, 3.0, (f, n))], axis=-1)
    bottom = rng.uniform(-0.2, 0.2, (f, n))
    valid = rng.random((f, n)) < 0.9
    fast = visibility(origin, origin_h, centre, yaw, dims, bottom, valid, lateral_samples=5,
                      height_fractions=(0.5, 0.9))
    slow = _visibility_by_sampling(origin, origin_h, centre, yaw, dims, bottom, valid, 5,
                                   (0.5, 0.9))
    np.testing.assert_allclose(fast, slow)
    assert 0.0 < fast[valid].mean() < 1.0


def test_bev_maps_carry_range_and_position_error(clean_scenario):
    """Fewer returns where the box is noisier; the returns sit on the true box, so for a car
    seen from behind their centroid (plus half its length) is minus the box's x error."""
    occupancy, log_std, centroid, err_x = [], [], [], []
    grid = (np.arange(8) + 0.5) - 4.0  # cell centres in metres (1 m cells)
    for seq in clean_scenario.sequences:
        det = seq.cav[0]
        truth = {(int(f), int(t)): b for f, t, b in zip(seq.labels.frame, seq.labels.track_id,
                                                        to_internal(seq.labels.box3d),
                                                        strict=True)}
        rows = np.array([i for i in range(len(det))
                         if (int(det.frame[i]), int(det.target[i])) in truth])
        true = np.stack([truth[(int(det.frame[i]), int(det.target[i]))] for i in rows])
        occupancy.append(det.bev[rows, 0].reshape(len(rows), -1).sum(axis=1))
        log_std.append(np.log(det.noise_std[rows, 0]))
        ahead = ((true[:, 0] > 5.0) & (true[:, 0] < 40.0) & (np.abs(true[:, 2]) < 3.0)
                 & (np.abs(np.sin(true[:, 3])) < 0.2))  # aligned: the near face is its rear
        mass = det.bev[rows[ahead], 0]
        cx = (mass.sum(axis=2) * grid).sum(axis=1) / np.maximum(mass.sum(axis=(1, 2)), 1e-9)
        centroid.append(cx + 0.5 * true[ahead, 4])
        err_x.append(det.box[rows[ahead], 0] - true[ahead, 0])
    occupancy, log_std = np.concatenate(occupancy), np.concatenate(log_std)
    assert np.corrcoef(np.log(occupancy + 1e-3), log_std)[0, 1] < -0.3
    centroid, err_x = np.concatenate(centroid), np.concatenate(err_x)
    assert len(err_x) > 50
    assert np.corrcoef(centroid, -err_x)[0, 1] > 0.4


def test_oracle_residuals_give_the_true_variance():
    std = np.array([[0.2, 0.1, 0.3, 0.05, 0.4, 0.1, 0.1, 1.5, 0.1, 0.3]])
    s = oracle_residuals(std)
    np.testing.assert_allclose((1.0 + s) ** 2, std ** 2)  # d = (sqrt(P0_def) + s)^2
    s_box = oracle_residuals(std, velocity=False)
    np.testing.assert_array_equal(s_box[:, 7:], 0.0)
    with pytest.raises(ValueError, match="10"):
        oracle_residuals(np.zeros((3, 7)))


@pytest.mark.parametrize(("factory", "message"), [
    (lambda: SceneConfig(frames=0), "frames"),
    (lambda: SceneConfig(num_cavs=0), "num_cavs"),
    (lambda: SensorConfig(p_max=1.5), "p_max"),
    (lambda: SensorConfig(fp_std=(1.0,) * 7), "fp_std"),
    (lambda: LocalisationConfig(translation_std=(1.0, 0.5)), "translation_std"),
    (lambda: SynthConfig(sequences=0), "sequences"),
    (lambda: SynthConfig(label_range=500.0), "label_range"),
])
def test_invalid_configs_name_the_bad_value(factory, message):
    with pytest.raises(ValueError, match=message):
        factory()


def test_bad_seed_and_split_are_rejected():
    with pytest.raises(ValueError, match="seed"):
        generate(_small(), seed=-1)
    with pytest.raises(ValueError, match="split"):
        generate(_small(), seed=0, split="no such/split")


def test_oracle_residual_fn_gives_each_padded_detection_its_row():
    torch = pytest.importorskip("torch")
    from trackenv.data.synthetic import oracle_residual_fn, oracle_rows
    from trackenv.envs.track_data import pad_detections

    scenario = generate(_small(), seed=4)
    batch = pad_detections([(e, list(s.detections)) for e, s in
                            zip(scenario.seqmap, scenario.sequences, strict=True)])
    fn = oracle_residual_fn(scenario)
    t = 7
    got = fn({"row": batch.row[:, t]})
    for b, seq in enumerate(scenario.sequences):
        rows = oracle_rows(seq)
        for c in range(seq.num_cavs):
            valid = batch.det_mask[b, t, c]
            expect = rows[batch.row[b, t, c][valid].numpy()]
            np.testing.assert_array_equal(got[b, c][valid].numpy(), expect)
            assert torch.all(got[b, c][~valid] == 0)
    with pytest.raises(ValueError, match="one batch"):
        fn({"row": batch.row[:1, t]})
