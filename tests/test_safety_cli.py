"""Issue 16, errors as one line: every failure a user can cause is ``trackenv CMD: error: ...``
naming the file or key, exit 2, no traceback (``trackenv.cli``); the package imports without a
writable HOME or numba cache folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scenes import one_car_folder

from trackenv import cli
from trackenv.commands import eval as eval_command
from trackenv.envs.features import PositionalConfig
from trackenv.policy.covariance_network import CovarianceNet, CovarianceNetConfig, save_policy

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def det(tmp_path):
    return one_car_folder(tmp_path / "det", [0.5 + 0.05 * f for f in range(6)])


def _one_line_error(capsys, argv, *needles) -> str:
    code = cli.main([str(a) for a in argv])
    # the error is one line; warnings about the results (e.g. tied scores) may precede it
    warning = f"trackenv {argv[0]}: warning: "
    err = "\n".join(line for line in capsys.readouterr().err.strip().splitlines()
                     if not line.startswith(warning))
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith(f"trackenv {argv[0]}: error: "), err
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


def _eval_argv(tmp_path, det):
    """``trackenv eval`` of the detection folder's sequence against itself as labels."""
    tracks, labels = tmp_path / "tracks", tmp_path / "labels"
    assert cli.main(["track", "--detections", str(det), "--out", str(tracks)]) == 0
    labels.mkdir()
    shutil.copy(det / "seqmap.txt", labels / "seqmap.txt")
    lines = [" ".join(t.split()[:17]) for t in (tracks / "0000.txt").read_text().splitlines()]
    (labels / "0000.txt").write_text("\n".join(lines) + "\n")
    return ["eval", "--tracks", tracks, "--labels", labels]


def test_json_targets_that_cannot_be_written(tmp_path, det, capsys, monkeypatch):
    argv = _eval_argv(tmp_path, det)
    capsys.readouterr()
    folder = tmp_path / "adir"
    folder.mkdir()
    _one_line_error(capsys, argv + ["--json", folder], folder)  # IsADirectoryError
    a_file = tmp_path / "afile"
    a_file.write_text("")
    _one_line_error(capsys, argv + ["--json", a_file / "m.json"], a_file)  # FileExistsError
    _one_line_error(capsys, argv + ["--json", a_file / "sub" / "m.json"], a_file)  # NotADir

    def denied(path, result):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(eval_command, "write_json", denied)
    _one_line_error(capsys, argv + ["--json", tmp_path / "m.json"], "Permission denied",
                    tmp_path / "m.json")


def _policy(tmp_path) -> Path:
    net = CovarianceNet(CovarianceNetConfig(use_bev=False, hidden=(8,),
                                            positional=PositionalConfig(num_frequencies=2)))
    save_policy(tmp_path / "policy.pt", net)
    return tmp_path / "policy.pt"


@pytest.mark.parametrize("damage", ["empty", "truncated", "random", "architecture", "pickle"])
def test_broken_policy_files_are_one_line(tmp_path, det, capsys, damage):
    path = _policy(tmp_path)
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:300])
    elif damage == "random":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif damage == "architecture":
        payload = torch.load(path, weights_only=True)
        payload["state_dict"] = {k: torch.zeros(3) for k in payload["state_dict"]}
        torch.save(payload, path)
    else:
        torch.save({"net": subprocess.Popen}, path)  # a pickled global: refused, not imported
    _one_line_error(capsys, ["track", "--detections", det, "--out", tmp_path / "o", "--preset",
                             "dmstrack", "--policy", path], path)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("override, key", [
    ("first_id: 100000000000000000000000", "first_id"), ("first_id: -3", "first_id"),
    ("capacity: 100000000000", "capacity"),
    ("r_diag: [1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300]", "r_diag"),
])
def test_config_values_past_their_limits_are_one_line(tmp_path, det, capsys, override, key):
    config = tmp_path / "c.yaml"
    config.write_text(f"preset: dmstrack\noverrides:\n  {override}\n")
    _one_line_error(capsys, ["track", "--detections", det, "--out", tmp_path / "o", "--config",
                             config], config, key)
    assert not (tmp_path / "o").exists()


def test_a_huge_seqmap_range_is_refused_up_front(tmp_path, det, capsys):
    seqmap = tmp_path / "big.txt"
    seqmap.write_text("0000 empty 000000 99999999999\n")
    _one_line_error(capsys, ["track", "--detections", det, "--seqmap", seqmap, "--out",
                             tmp_path / "o"], f"{seqmap}:1", "limit")


def test_plot_refuses_a_folder_as_out(tmp_path, capsys):
    data, figures = tmp_path / "data", tmp_path / "figures"
    assert cli.main(["synth", "--out", str(data), "--sequences", "1", "--frames", "8",
                     "--splits", "test"]) == 0
    figures.mkdir()
    _one_line_error(capsys, ["plot", "--data", data, "--out", figures], "not a folder",
                    figures)
    assert list(figures.iterdir()) == []


def test_import_without_a_writable_home_or_numba_cache(tmp_path):
    package = tmp_path / "pkg"
    shutil.copytree(REPO / "trackenv", package / "trackenv",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for folder in [package / "trackenv", *(package / "trackenv").rglob("*/")]:
        if folder.is_dir():
            (folder / "__pycache__").write_text("")  # no in-tree cache folder can be made
    env = {**os.environ, "HOME": "/dev/null", "NUMBA_CACHE_DIR": "/dev/null/numba",
           "XDG_CACHE_HOME": "/dev/null/cache", "PYTHONPATH": str(package)}
    proc = subprocess.run([sys.executable, "-c", "import trackenv.geometry, "
                           "trackenv.association; print('imported')"], env=env,
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "imported"
