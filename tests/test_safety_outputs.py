"""Issue 16, outputs: nothing written into an input folder or outside ``--out``, and a result
folder is always one whole run (``trackenv.commands.output_folders``, ``trackenv track``, ``trackenv
synth``)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from trackenv import cli
from trackenv.commands import track
from trackenv.data import v2v4real
from trackenv.data.v2v4real import DetectionTable, SeqMapEntry, write_detections, write_seqmap

REPO = Path(__file__).resolve().parents[1]


def _detections(n_frames: int, offset: float) -> DetectionTable:
    rows = [[f, 2, 0, 0, 0, 0, 0.6, 1.6, 1.9, 4.3, 15.0 * o + 0.5 * f + offset, -1.0, 10.0, 0.05,
             0.0] for f in range(n_frames) for o in range(2)]
    v = np.asarray(rows, dtype=np.float64)
    return DetectionTable(v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6],
                          v[:, 6], v[:, 7:14], v[:, 14])


@pytest.fixture()
def det(tmp_path):
    """A detection folder with its own ``seqmap.txt`` (sequences 0000, 0001)."""
    folder = tmp_path / "det"
    entries = [SeqMapEntry("0000", 0, 9), SeqMapEntry("0001", 0, 7)]
    for k, e in enumerate(entries):
        write_detections(folder / f"{e.name}.txt", _detections(e.num_frames, 3.0 * k))
    write_seqmap(folder / "seqmap.txt", entries)
    return folder


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _track(capsys, *args) -> tuple[int, str]:
    code = cli.main(["track", *map(str, args)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("where", ["same", "inside", "holding", "empty"])
def test_track_refuses_an_out_overlapping_the_inputs(det, capsys, where):
    before = _snapshot(det.parent)
    out = {"same": det, "inside": det / "sub", "holding": det.parent, "empty": ""}[where]
    code, err = _track(capsys, "--detections", det, "--out", out)
    assert code == 2 and err.startswith("trackenv track: error: --out")
    assert len(err.strip().splitlines()) == 1
    assert _snapshot(det.parent) == before


def test_track_refuses_an_out_holding_other_files(det, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.md").write_text("keep me")
    code, err = _track(capsys, "--detections", det, "--out", out)
    assert code == 2 and "notes.md" in err and (out / "notes.md").read_text() == "keep me"


@pytest.mark.parametrize("name", ["/abs/seqB", "../../x/seqA", "a/b", "a\\b", ".."])
def test_seqmap_names_are_plain_stems(tmp_path, name):
    path = tmp_path / "seqmap.txt"
    path.write_text(f"0000 empty 000000 000009\n{name} empty 000000 000039\n")
    with pytest.raises(v2v4real.DataFormatError, match=rf"^{path}:2: sequence name"):
        v2v4real.read_seqmap(path)


def test_track_with_an_escaping_sequence_name_writes_nothing(det, tmp_path, capsys):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "seqB.txt").write_text("precious\n")
    seqmap = tmp_path / "evil.txt"
    seqmap.write_text(f"{victim / 'seqB'} empty 000000 000009\n")
    code, err = _track(capsys, "--detections", det, "--seqmap", seqmap, "--out", tmp_path / "o")
    assert code == 2 and f"{seqmap}:1" in err
    assert (victim / "seqB.txt").read_text() == "precious\n" and not (tmp_path / "o").exists()


def test_an_interrupted_track_run_leaves_the_previous_run(det, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert _track(capsys, "--detections", det, "--out", out)[0] == 0
    before = _snapshot(out)
    calls = []

    def dies_on_the_second_file(path, table, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C while writing
        return v2v4real.write_tracking(path, table, **kw)

    monkeypatch.setattr(track, "write_tracking", dies_on_the_second_file)
    with pytest.raises(KeyboardInterrupt):
        cli.main(["track", "--detections", str(det), "--out", str(out), "--preset", "dmstrack"])
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["det", "out"]  # no temporary left


def test_concurrent_swaps_leave_one_whole_run(tmp_path):
    from trackenv.commands import output_folders as outputs

    out = tmp_path / "out"
    barrier = threading.Barrier(4)

    def one_run(k: int):
        with outputs.atomic_folder(out) as tmp:
            barrier.wait()
            for i in range(20):
                (tmp / f"{i:04d}.txt").write_text(f"run {k}\n")

    threads = [threading.Thread(target=one_run, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    texts = {p.read_text() for p in out.iterdir()}
    assert len(list(out.iterdir())) == 20 and len(texts) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_two_concurrent_track_processes_leave_one_of_their_runs(det, tmp_path, capsys):
    runs = {}
    for preset in ("ab3dmot", "dmstrack"):
        assert _track(capsys, "--detections", det, "--out", tmp_path / preset, "--preset",
                      preset)[0] == 0
        runs[preset] = _snapshot(tmp_path / preset)
    assert runs["ab3dmot"] != runs["dmstrack"]
    shared = tmp_path / "shared"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen([sys.executable, "-m", "trackenv", "track", "--detections",
                               str(det), "--out", str(shared), "--preset", preset], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for preset in runs]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    assert _snapshot(shared) in list(runs.values())


def _synth(capsys, out, *args) -> tuple[int, str]:
    code = cli.main(["synth", "--out", str(out), "--sequences", "1", "--frames", "12", *args])
    return code, capsys.readouterr().err


def test_an_interrupted_synth_leaves_the_previous_data_set(tmp_path, capsys, monkeypatch):
    from trackenv.commands import synth

    out = tmp_path / "data"
    assert _synth(capsys, out, "--seed", "0")[0] == 0
    before = _snapshot(out)
    real = synth.write_scenario
    calls = []

    def dies_on_the_second_split(scenario, folder):
        calls.append(scenario.split)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(scenario, folder)

    monkeypatch.setattr(synth, "write_scenario", dies_on_the_second_split)
    with pytest.raises(KeyboardInterrupt):
        _synth(capsys, out, "--seed", "1")
    assert _snapshot(out) == before
    meta = yaml.safe_load((out / "detections" / "test" / "synth.yaml").read_text())
    assert meta["seed"] == 0


def test_synth_of_one_split_keeps_the_others(tmp_path, capsys):
    out = tmp_path / "data"
    assert _synth(capsys, out, "--seed", "0")[0] == 0
    test_split = {k: v for k, v in _snapshot(out).items() if "test" in k.parts}
    assert _synth(capsys, out, "--seed", "5", "--splits", "train")[0] == 0
    assert {k: v for k, v in _snapshot(out).items() if "test" in k.parts} == test_split
    meta = yaml.safe_load((out / "detections" / "train" / "synth.yaml").read_text())
    assert meta["seed"] == 5


def test_synth_refuses_empty_out_and_foreign_folders(tmp_path, capsys):
    assert _synth(capsys, "")[0] == 2
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "thesis.tex").write_text("mine")
    code, err = _synth(capsys, tmp_path / "x")
    assert code == 2 and "thesis.tex" in err and (tmp_path / "x" / "thesis.tex").is_file()
