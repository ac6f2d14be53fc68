"""Issue 28, data loss: a command replaces only what it wrote itself, recognised by the manifest
it writes (``OUT/trackenv-run.json``, ``trackenv.commands.run_manifest``) or, for ``eval
--json``, by its ``"format": "trackenv.eval/1"`` marker, never by file suffixes. Everything else
is refused before any work: exit 2, one line naming the folder and the first foreign file, every
user file unchanged (md5 before and after)."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from scenes import one_car_folder

from trackenv import cli
from trackenv.commands.run_manifest import MANIFEST, foreign_entry
from trackenv.data import synthetic


def _md5s(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def _one_line(capsys, argv, *needles) -> str:
    """Run the CLI: exit 2 and exactly one stderr line ``trackenv CMD: error: ...``."""
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    # eval's warnings about the results (tied scores) may precede the error
    lines = [x for x in err.strip().splitlines() if not x.startswith("trackenv eval: warning:")]
    assert len(lines) == 1 and lines[0].startswith(f"trackenv {argv[0]}: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


@pytest.fixture()
def data(tmp_path) -> Path:
    """Real-looking data with no manifest (``labels/train``, ``detections/train/<cav>``), written
    by the library, not by ``trackenv synth``."""
    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=12), seed=1,
                                  split="train")
    return synthetic.write_scenario(scenario, tmp_path / "data")


def _ego(data: Path) -> Path:
    return data / "detections" / "train" / "ego"


def _det(tmp_path) -> Path:
    """A detection folder of one sequence (8 frames) with its ``seqmap.txt``."""
    return one_car_folder(tmp_path / "det", [0.6] * 8)


def test_track_refuses_v2v4real_labels_as_out(v2v4real, tmp_path, capsys):
    """The issue's probe on a copy: ``--out <data>/labels/train`` replaced 32 train labels."""
    copy = tmp_path / "v2v4real"
    shutil.copytree(v2v4real / "labels" / "train", copy / "labels" / "train")
    shutil.copytree(v2v4real / "detections" / "pointpillars" / "train" / "ego",
                    copy / "detections" / "pointpillars" / "train" / "ego")
    before = _md5s(copy)
    labels = copy / "labels" / "train"
    ego = copy / "detections" / "pointpillars" / "train" / "ego"
    # the default sequence map is the labels' own: --out holds an input file
    _one_line(capsys, ["track", "--detections", ego, "--out", labels], labels, "seqmap.txt")
    seqmap = tmp_path / "seqmap.txt"
    shutil.copy(labels / "seqmap.txt", seqmap)
    _one_line(capsys, ["track", "--detections", ego, "--seqmap", seqmap, "--out", labels],
              f"--out {labels}", "0000.txt", "no trackenv-run.json", "choose a new or empty")
    assert _md5s(copy) == before


@pytest.mark.parametrize("victim", ["labels", "detections"])
def test_track_refuses_a_folder_of_data_as_out(data, tmp_path, capsys, victim):
    out = {"labels": data / "labels" / "train",
           "detections": data / "detections" / "train" / "1"}[victim]
    seqmap = tmp_path / "seqmap.txt"
    shutil.copy(data / "labels" / "train" / "seqmap.txt", seqmap)
    before = _md5s(data)
    _one_line(capsys, ["track", "--detections", _ego(data), "--seqmap", seqmap, "--out", out],
              out, "0000.txt")
    assert _md5s(data) == before


@pytest.mark.parametrize("folder, user_file", [
    ("notes", "chapter1.txt"), ("mine", "car/mine.txt"), ("mine", "0000.txt"),
    ("mine", "results.npz"), ("mine", "pedestrian/"), ("mine", "notes/chapter1.txt")])
def test_track_refuses_a_folder_of_user_files(tmp_path, capsys, folder, user_file):
    """The suffix rule took ``*.txt``, ``*.npz`` and class folders whatever they held."""
    det = _det(tmp_path)
    out = tmp_path / folder
    (out / user_file).parent.mkdir(parents=True, exist_ok=True)
    if user_file.endswith("/"):
        (out / user_file).mkdir()
    else:
        (out / user_file).write_text("the user's own\n")
    before = _md5s(out)
    for category in ([], ["--category", "car", "pedestrian"]):
        _one_line(capsys, ["track", "--detections", det, "--out", out, *category],
                  out, user_file.rstrip("/"))
        assert _md5s(out) == before and (out / user_file).exists()
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["det", folder])


def test_track_replaces_its_own_folder_only_while_it_is_its_own(tmp_path, capsys):
    det = _det(tmp_path)
    out = tmp_path / "out"
    for category in ([], ["--category", "car", "pedestrian"], []):  # its own: replaced
        assert cli.main(["track", "--detections", str(det), "--out", str(out), *category]) == 0
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["command"] == "track" and manifest["format"] == "trackenv.run/1"
    assert manifest["files"] == {
        name: {"size": (out / name).stat().st_size,
               "sha256": hashlib.sha256((out / name).read_bytes()).hexdigest()}
        for name in ["0000.txt"]}
    capsys.readouterr()
    (out / "0000.txt").write_text((out / "0000.txt").read_text() + "\n")  # the user edits it
    before = _md5s(out)
    _one_line(capsys, ["track", "--detections", det, "--out", out], out, "0000.txt",
              "changed since trackenv track wrote it")
    assert _md5s(out) == before
    assert cli.main(["track", "--detections", str(det), "--out", str(tmp_path / "b")]) == 0
    (tmp_path / "b" / "my-notes.txt").write_text("mine\n")  # the user adds a file
    before = _md5s(tmp_path / "b")
    capsys.readouterr()
    _one_line(capsys, ["track", "--detections", det, "--out", tmp_path / "b"], "my-notes.txt",
              "not in trackenv-run.json")
    assert _md5s(tmp_path / "b") == before


def test_track_and_synth_refuse_each_others_folders(tmp_path, capsys):
    det = _det(tmp_path)
    assert cli.main(["track", "--detections", str(det), "--out", str(tmp_path / "t")]) == 0
    assert cli.main(["synth", "--out", str(tmp_path / "s"), "--sequences", "1", "--frames", "8",
                     "--splits", "test"]) == 0
    capsys.readouterr()
    before = _md5s(tmp_path)
    _one_line(capsys, ["synth", "--out", tmp_path / "t", "--sequences", 1, "--frames", 8],
              "says trackenv 'track' wrote it, not trackenv synth")
    _one_line(capsys, ["track", "--detections", det, "--out", tmp_path / "s"],
              "says trackenv 'synth' wrote it, not trackenv track")
    assert _md5s(tmp_path) == before


def test_track_refuses_an_out_holding_its_policy_or_config(tmp_path, capsys):
    det = _det(tmp_path)
    out = tmp_path / "runs"
    out.mkdir()
    config = out / "run.yaml"
    config.write_text("preset: dmstrack\n")
    _one_line(capsys, ["track", "--detections", det, "--config", config, "--out", out],
              "is or holds the input file", config)
    assert config.read_text() == "preset: dmstrack\n"


def test_synth_refuses_a_folder_of_real_data(data, capsys):
    before = _md5s(data)
    _one_line(capsys, ["synth", "--out", data, "--sequences", 1, "--frames", 8],
              f"--out {data}", "detections/", "choose a new or empty folder")
    assert _md5s(data) == before


def test_synth_replaces_its_own_data_set(tmp_path, capsys):
    """Guard: a data set synth wrote is replaced (and foreign_entry finds it its own)."""
    out = tmp_path / "s"
    for seed in ("0", "1"):
        assert cli.main(["synth", "--out", str(out), "--sequences", "1", "--frames", "8",
                         "--seed", seed]) == 0
    assert foreign_entry(out, "synth") is None and foreign_entry(out, "track") is not None


def _eval_inputs(tmp_path) -> tuple[Path, Path]:
    det = _det(tmp_path)
    tracks, labels = tmp_path / "tracks", tmp_path / "labels"
    assert cli.main(["track", "--detections", str(det), "--out", str(tracks)]) == 0
    labels.mkdir()
    shutil.copy(det / "seqmap.txt", labels / "seqmap.txt")
    lines = [" ".join(t.split()[:17]) for t in (tracks / "0000.txt").read_text().splitlines()]
    (labels / "0000.txt").write_text("\n".join(lines) + "\n")
    return tracks, labels


@pytest.mark.parametrize("target", ["label file", "seqmap", "outside seqmap", "inside tracks",
                                    "unrelated file", "other json"])
def test_eval_json_refuses_inputs_and_files_it_did_not_write(tmp_path, capsys, target):
    tracks, labels = _eval_inputs(tmp_path)
    seqmap = tmp_path / "maps" / "seqmap.txt"
    seqmap.parent.mkdir()
    shutil.copy(labels / "seqmap.txt", seqmap)
    (tmp_path / "thesis.txt").write_text("chapter one\n")
    (tmp_path / "other.json").write_text('{"AMOTA": 0.5}\n')
    path, why = {"label file": (labels / "0000.txt", "overlaps the input folder"),
                 "seqmap": (labels / "seqmap.txt", "overlaps the input folder"),
                 "outside seqmap": (seqmap, "is or holds the input file"),
                 "inside tracks": (tracks / "m.json", "overlaps the input folder"),
                 "unrelated file": (tmp_path / "thesis.txt", "trackenv.eval/1"),
                 "other json": (tmp_path / "other.json", "trackenv.eval/1")}[target]
    argv = ["eval", "--tracks", tracks, "--labels", labels, "--json", path]
    if target == "outside seqmap":
        argv += ["--seqmap", seqmap]
    capsys.readouterr()
    before = _md5s(tmp_path)
    _one_line(capsys, argv, f"--json {path}", why)
    assert _md5s(tmp_path) == before


def test_eval_json_replaces_its_own_json(tmp_path, capsys):
    tracks, labels = _eval_inputs(tmp_path)
    path = tmp_path / "m.json"
    for protocol in ("reference", "strict"):
        assert cli.main(["eval", "--tracks", str(tracks), "--labels", str(labels), "--json",
                         str(path), "--protocol", protocol]) == 0
        assert json.loads(path.read_text())["protocol"] == protocol


@pytest.mark.parametrize("previous", [True, False])
def test_a_failed_json_write_leaves_the_previous_file(tmp_path, capsys, monkeypatch, previous):
    """A full disk (ENOSPC at fsync, after the bytes went to the temporary file): the previous
    JSON stays as it was (no 0-byte file), no temporary file is left, one line."""
    tracks, labels = _eval_inputs(tmp_path)
    path = tmp_path / "out" / "m.json"
    argv = ["eval", "--tracks", tracks, "--labels", labels, "--json", path]
    if previous:
        assert cli.main([str(a) for a in argv]) == 0
    before = _md5s(tmp_path)

    def disk_full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", disk_full)
    capsys.readouterr()
    _one_line(capsys, argv, path, "No space left on device")
    assert _md5s(tmp_path) == before
    assert sorted(p.name for p in path.parent.iterdir()) == (["m.json"] if previous else [])
