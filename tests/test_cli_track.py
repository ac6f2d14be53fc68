"""``trackenv track``: result files, printed summary, sequence-map discovery, one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scenes import moving_cars

from trackenv import cli
from trackenv.commands import track
from trackenv.data.v2v4real import (
    SeqMapEntry,
    read_detections,
    read_seqmap,
    read_tracking,
    write_detections,
    write_seqmap,
)
from trackenv.envs import tracking_runs as sequence
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
PPO = REPO / "checkpoints" / "v2v4real_ppo.pt"


@pytest.fixture()
def layout(tmp_path):
    """``ROOT/detections/det/test/{ego,1}/NNNN.txt`` and ``ROOT/labels/test/seqmap.txt``."""
    rng = np.random.default_rng(0)
    entries = [SeqMapEntry("0000", 0, 19), SeqMapEntry("0001", 0, 11)]
    cavs = {}
    for cav in ("ego", "1"):
        folder = tmp_path / "detections" / "det" / "test" / cav
        for e in entries:
            write_detections(folder / f"{e.name}.txt", moving_cars(rng, e.num_frames,
                                                               offset=0.2 * (cav == "1")))
        cavs[cav] = folder
    write_seqmap(tmp_path / "labels" / "test" / "seqmap.txt", entries)
    return tmp_path, cavs, entries


def test_track_writes_results_and_summary(layout, capsys):
    root, cavs, entries = layout
    out = root / "out"
    code = cli.main(["track", "--detections", str(cavs["ego"]), str(cavs["1"]), "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "frames: 32" in printed and "frames/s" in printed and "MB/frame" in printed
    run = sequence.track_sequences([cavs["ego"], cavs["1"]], entries,
                                   TrackerConfig.preset("dmstrack"))
    for e in entries:
        written = read_tracking(out / f"{e.name}.txt")
        assert len(written) == len(run.tables[e.name]) > 10
        np.testing.assert_array_equal(written.track_id, run.tables[e.name].track_id)
        np.testing.assert_allclose(written.box3d, run.tables[e.name].box3d, atol=1e-6)
        assert set(written.type.tolist()) == {"Car"}
    # communication: CAV 1's boxes, 7 float32 each (17 with covariance), per frame, in MB
    sent = sum(len(read_detections(cavs["1"] / f"{e.name}.txt")) for e in entries)
    assert run.comm_mb == pytest.approx(sent * 7 * 4 / 32 / 1e6)
    assert run.comm_mb_covariance == pytest.approx(sent * 17 * 4 / 32 / 1e6)



def test_a_run_without_policy_never_imports_tensordict(layout):
    """The policy-free frame loop stays on numpy arrays: tensordict (it imports torch._dynamo,
    seconds) is not imported by a plain ``trackenv track``, nor torch by ``import trackenv``."""
    root, cavs, _ = layout
    argv = ["track", "--detections", str(cavs["ego"]), str(cavs["1"]), "--out", str(root / "o")]
    code = ("import sys, trackenv\n"
            "print('torch' in sys.modules)\n"
            "from trackenv import cli\n"
            f"assert cli.main({argv!r}) == 0\n"
            "print('tensordict' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True, timeout=600).stdout.split()
    assert (out[0], out[-1]) == ("False", "False")

def test_batch_option_gives_the_same_files(layout):
    root, cavs, _ = layout
    assert cli.main(["track", "--detections", str(cavs["ego"]), "--out", str(root / "a")]) == 0
    assert cli.main(["track", "--detections", str(cavs["ego"]), "--out", str(root / "b"),
                     "--batch"]) == 0
    for name in ("0000.txt", "0001.txt"):
        assert (root / "a" / name).read_text() == (root / "b" / name).read_text()


@pytest.mark.parametrize("num_envs", ["1", "2", "5"])
def test_num_envs_gives_the_same_files(layout, num_envs):
    root, cavs, _ = layout
    dets = ["--detections", str(cavs["ego"]), str(cavs["1"])]
    assert cli.main(["track", *dets, "--out", str(root / "a")]) == 0
    assert cli.main(["track", *dets, "--out", str(root / "b"), "--num-envs", num_envs]) == 0
    for name in ("0000.txt", "0001.txt"):
        assert (root / "a" / name).read_text() == (root / "b" / name).read_text()


def test_num_envs_must_be_positive(layout, capsys):
    root, cavs, _ = layout
    assert cli.main(["track", "--detections", str(cavs["ego"]), "--out", str(root / "a"),
                     "--num-envs", "0"]) == 2
    assert "num_envs must be an integer >= 1 (0)" in capsys.readouterr().err


def test_seqmap_discovery_and_override(layout, tmp_path):
    root, cavs, entries = layout
    assert track.find_seqmap(cavs["ego"]) == root / "labels" / "test" / "seqmap.txt"
    own = cavs["ego"] / "seqmap.txt"
    write_seqmap(own, entries[:1])
    assert track.find_seqmap(cavs["ego"]) == own  # the folder's own map comes first
    out = root / "one"
    seqmap = root / "labels" / "test" / "seqmap.txt"
    assert cli.main(["track", "--detections", str(cavs["ego"]), "--out", str(out),
                     "--seqmap", str(seqmap)]) == 0
    assert sorted(p.name for p in out.glob("*.txt")) == ["0000.txt", "0001.txt"]
    assert read_seqmap(seqmap) == entries


def test_errors_are_one_line(layout, tmp_path, capsys):
    _, cavs, _ = layout
    lonely = tmp_path / "elsewhere"
    lonely.mkdir()
    assert cli.main(["track", "--detections", str(lonely), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trackenv track: error:") and "seqmap" in err and "\n" not in err
    assert cli.main(["track", "--detections", str(cavs["ego"])]) == 2
    assert "--out" in capsys.readouterr().err


def test_default_presets():
    assert track.tracker_config(None, 1) == TrackerConfig.preset("ab3dmot")
    assert track.tracker_config(None, 2) == TrackerConfig.preset("dmstrack")
    assert track.tracker_config("ab3dmot", 2) == TrackerConfig.preset("ab3dmot")


def test_ids_start_per_preset(layout):
    # dmstrack (DMSTrack's files): every sequence from 0; ab3dmot: one count over the run from 1
    root, cavs, entries = layout
    for preset, dets in (("dmstrack", [cavs["ego"], cavs["1"]]), ("ab3dmot", [cavs["ego"]])):
        out = root / preset
        assert cli.main(["track", "--preset", preset, "--detections", *map(str, dets),
                         "--out", str(out)]) == 0
        ids = [read_tracking(out / f"{e.name}.txt").track_id for e in entries]
        if preset == "dmstrack":
            assert ids[0].min() == ids[1].min() == 0
        else:
            assert ids[0].min() == 1 and ids[1].min() > ids[0].max()


REFERENCE_RUNS = {  # reference/tracks/NAME: preset, detection folders under detections/
    "multisensor_constant_cov": ("dmstrack", ("pointpillars/test/ego", "pointpillars/test/1")),
    "cobevt_ab3dmot": ("ab3dmot", ("cobevt/test",)),
}


@pytest.mark.parametrize("name", sorted(REFERENCE_RUNS))
def test_reference_files_equal_line_for_line(v2v4real, tmp_path, name):
    preset, folders = REFERENCE_RUNS[name]
    dets = [str(v2v4real / "detections" / f) for f in folders]
    assert cli.main(["track", "--preset", preset, "--detections", *dets,
                     "--out", str(tmp_path)]) == 0
    reference = sorted((v2v4real / "reference" / "tracks" / name).glob("*.txt"))
    assert len(reference) == 9
    for path in reference:
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


@pytest.mark.parametrize("preset", ["ab3dmot", "dmstrack"])
def test_save_covariance_row_for_row_with_the_result_files(layout, preset):
    root, cavs, entries = layout
    dets = [cavs["ego"]] if preset == "ab3dmot" else [cavs["ego"], cavs["1"]]
    out = root / preset
    assert cli.main(["track", "--preset", preset, "--detections", *map(str, dets),
                     "--out", str(out), "--save-covariance"]) == 0
    p0 = TrackerConfig.preset(preset).p0_diag
    p0_xz = np.diag([p0[0], p0[2]])
    for e in entries:
        table = read_tracking(out / f"{e.name}.txt")
        with np.load(out / f"{e.name}.npz") as z:
            np.testing.assert_array_equal(z["frame"], table.frame)
            np.testing.assert_array_equal(z["track_id"], table.track_id)
            cov = z["P_xz"]
        assert cov.shape == (len(table), 2, 2)
        np.testing.assert_allclose(cov, cov.transpose(0, 2, 1), atol=1e-12)
        assert (np.linalg.eigvalsh(cov) > 0).all()
        first = cov[table.frame == e.first]  # the first frame's boxes are births
        assert len(first) > 0
        if preset == "ab3dmot":  # one CAV: a birth's P is P0
            np.testing.assert_allclose(first, np.broadcast_to(p0_xz, first.shape), rtol=1e-6)
        else:  # CAV 1 may update a track the receiver created: P <= P0
            assert (np.linalg.eigvalsh(p0_xz - first) >= -1e-6).all()


def test_save_covariance_needs_the_constant_covariance(layout, capsys):
    root, cavs, _ = layout
    assert cli.main(["track", "--detections", str(cavs["ego"]), str(cavs["1"]), "--out",
                     str(root / "o"), "--save-covariance", "--policy", str(PPO)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--save-covariance needs the constant covariance" in err
