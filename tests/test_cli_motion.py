"""``trackenv track`` with the motion models: ``--config`` overrides, per-class ``classes``
entries under ``--category``, one-line errors; ``trackenv synth --scenario manoeuvres``."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scenes import moving_cars

from trackenv import cli
from trackenv.data.class_presets import category_config
from trackenv.data.v2v4real import SeqMapEntry, read_tracking, write_detections, write_seqmap
from trackenv.envs import tracking_runs as sequence
from trackenv.tracker import TrackerConfig
from trackenv.tracker.motion_models import MOTION_MODELS

ENTRIES = [SeqMapEntry("0000", 0, 19), SeqMapEntry("0001", 0, 11)]


@pytest.fixture()
def folders(tmp_path):
    """Two CAVs' detections of three moving cars, ``seqmap.txt`` beside them."""
    rng = np.random.default_rng(0)
    out = []
    for cav in ("ego", "1"):
        folder = tmp_path / "detections" / cav
        for e in ENTRIES:
            write_detections(folder / f"{e.name}.txt",
                             moving_cars(rng, e.num_frames, offset=0.2 * (cav == "1")))
        out.append(folder)
    write_seqmap(tmp_path / "detections" / "seqmap.txt", ENTRIES)
    return out


def _config(path, **content):
    path.write_text(yaml.safe_dump(content), encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_track_with_each_motion_model_writes_the_runners_tracks(folders, tmp_path, name):
    config = _config(tmp_path / "run.yaml", preset="dmstrack",
                     overrides={"motion_model": name})
    out = tmp_path / "out"
    assert cli.main(["track", "--detections", *map(str, folders), "--config", config,
                     "--out", str(out), "--seqmap", str(folders[0].parent / "seqmap.txt")]) == 0
    run = sequence.track_sequences(folders, ENTRIES,
                                   TrackerConfig.preset("dmstrack", motion_model=name))
    for e in ENTRIES:
        written = read_tracking(out / f"{e.name}.txt")
        assert len(written) == len(run.tables[e.name]) > 10
        np.testing.assert_array_equal(written.track_id, run.tables[e.name].track_id)
        np.testing.assert_allclose(written.box3d, run.tables[e.name].box3d, atol=1e-6)


def test_per_class_motion_model_under_category(folders, tmp_path, capsys):
    config = _config(tmp_path / "run.yaml", preset="ab3dmot",
                     classes={"car": {"motion_model": "ctra", "motion_q": [1e-3, 1e-3]}})
    out = tmp_path / "out"
    assert cli.main(["track", "--detections", str(folders[0]), "--config", config,
                     "--out", str(out), "--seqmap", str(folders[0].parent / "seqmap.txt"),
                     "--category", "car"]) == 0
    assert "max_age 2, motion ctra" in capsys.readouterr().out
    want = category_config("car").replace(motion_model="ctra", motion_q=(1e-3, 1e-3))
    run = sequence.track_sequences(folders[:1], ENTRIES, want, types=[2])
    for e in ENTRIES:
        np.testing.assert_allclose(read_tracking(out / f"{e.name}.txt").box3d,
                                   run.tables[e.name].box3d, atol=1e-6)


@pytest.mark.parametrize(("content", "extra", "message"), [
    ({"overrides": {"motion_model": "spline"}}, [], "overrides: TrackerConfig.motion_model"),
    ({"overrides": {"motion_model": "ctrv", "motion_q": [1, 2]}}, [], "motion_q needs 1"),
    ({"classes": {"car": {"motion_model": "ca"}}}, [], "need --category"),
    ({"classes": {"bus": {"motion_model": "ca"}}}, ["--category", "car"], "'bus' is not a class"),
    ({"classes": {"car": {"motion_axes": "up"}}}, ["--category", "car"], "classes: car:"),
])
def test_bad_motion_settings_are_one_line_errors(folders, tmp_path, capsys, content, extra,
                                                 message):
    config = _config(tmp_path / "bad.yaml", preset="ab3dmot", **content)
    assert cli.main(["track", "--detections", str(folders[0]), "--config", config,
                     "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trackenv track: error:") and message in err and "\n" not in err
    assert not (tmp_path / "o").exists()


def test_synth_scenario_option(tmp_path, capsys):
    args = ["--seed", "3", "--sequences", "1", "--frames", "20", "--splits", "train"]
    for name, scenario in (("a", "manoeuvres"), ("b", "manoeuvres"), ("c", "default")):
        assert cli.main(["synth", "--out", str(tmp_path / name), "--scenario", scenario,
                         *args]) == 0
    label = "labels/train/0000.txt"
    assert (tmp_path / "a" / label).read_bytes() == (tmp_path / "b" / label).read_bytes()
    assert (tmp_path / "a" / label).read_bytes() != (tmp_path / "c" / label).read_bytes()
    meta = yaml.safe_load((tmp_path / "a" / "detections" / "train" / "synth.yaml").read_text())
    assert meta["config"]["scene"]["traffic"]["hard_brake_fraction"] == 0.25
