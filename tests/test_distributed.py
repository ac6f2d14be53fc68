"""``trackenv track --ray-workers``: the result files of the local run; a caller's Ray instance
is used and left running."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackenv import cli
from trackenv.commands.ray_runs import ray_instance
from trackenv.commands.run_manifest import MANIFEST

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A 5-sequence synthetic test split (``trackenv synth``)."""
    root = tmp_path_factory.mktemp("synth")
    assert cli.main(["synth", "--out", str(root), "--sequences", "5", "--frames", "30",
                     "--splits", "test"]) == 0
    return root


@pytest.mark.ray
@pytest.mark.parametrize("num_envs", [None, "2"])
def test_ray_workers_write_the_local_result_files(tmp_path, data, ray_local, num_envs):
    envs = [] if num_envs is None else ["--num-envs", num_envs]
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "local"), *envs]) == 0
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "ray"), *envs,
                     "--ray-workers", "2"]) == 0
    names = sorted(p.name for p in (tmp_path / "local").iterdir() if p.name != MANIFEST)
    assert len(names) == 5 and names == sorted(p.name for p in (tmp_path / "ray").iterdir()
                                               if p.name != MANIFEST)
    for name in [*names, MANIFEST]:  # the manifests too: the same files
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "local" / name).read_text()
    ids = [[int(line.split()[1]) for line in (tmp_path / "ray" / n).read_text().splitlines()
            if line] for n in (names[0], names[-1])]
    assert min(ids[0]) == min(ids[1]) == 0  # dmstrack: every sequence from 0, on any worker


@pytest.mark.ray
def test_ray_workers_load_a_trusted_torchscript_policy(tmp_path, data, ray_local):
    """``--trust-code`` reaches every worker (each loads the archive itself): the files of the
    local run."""
    import actor_factories

    script = tmp_path / "actor.pt"
    actor_factories.save_script(actor_factories.DictActor(), script)
    policy = ["--policy", str(script), "--trust-code"]
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "local"), *policy]) == 0
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "ray"), *policy,
                     "--ray-workers", "2"]) == 0
    names = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "ray").iterdir())
    for name in names:
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


@pytest.mark.ray
def test_ray_instance_keeps_the_callers_instance(ray_local):
    with ray_instance() as ray:
        assert ray is ray_local
    assert ray_local.is_initialized()


def test_ray_workers_exclude_one_batch(data, tmp_path, capsys):
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "o"), "--batch",
                     "--ray-workers", "2"]) == 2
    assert "--ray-workers excludes --batch" in capsys.readouterr().err


def test_importing_trackenv_and_its_cli_does_not_import_ray():
    code = ("import sys, trackenv, trackenv.cli, trackenv.commands.ray_runs, "
            "trackenv.commands.sweep, trackenv.commands.track; print('ray' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True)
    assert out.stdout.strip() == "False"
