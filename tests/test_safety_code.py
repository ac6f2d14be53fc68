"""Issue 28, code in policy files: a TorchScript archive is code (``torch.jit.load`` runs its
scripted ``__setstate__``, which can read and write files), so ``trackenv track`` loads one only
behind ``--trust-code`` (or a run config's ``trust_code: true``), on the driver and on every
``--ray-workers`` worker; without it the archive is refused in one line, exit 2, before anything
in it runs (``trackenv.policy.actors``). The probe: :class:`actor_factories.FileWriter`."""

from __future__ import annotations

from pathlib import Path

import actor_factories
import pytest
import torch
from scenes import one_car_folder

from trackenv import cli
from trackenv.commands import ray_runs
from trackenv.data.v2v4real import SeqMapEntry
from trackenv.policy.actors import is_torchscript, load_actor
from trackenv.tracker import TrackerConfig


@pytest.fixture()
def det(tmp_path):
    """A detection folder of one sequence (8 frames) with its ``seqmap.txt``."""
    return one_car_folder(tmp_path / "det", [0.6] * 8)


@pytest.fixture()
def probe(tmp_path) -> tuple[Path, Path]:
    """``(archive, victim)``: the probe archive and the file its loading would create."""
    victim = tmp_path / "victim" / "site.pth"
    victim.parent.mkdir()
    archive = tmp_path / "policy.pt"
    actor_factories.save_script(actor_factories.FileWriter(str(victim)), archive)
    assert not victim.exists() and is_torchscript(archive)
    return archive, victim


def _one_line(capsys, code: int, *needles) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trackenv track: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


def _track(det, out, *args) -> int:
    return cli.main(["track", "--detections", str(det), "--preset", "dmstrack", "--out",
                     str(out), *map(str, args)])


def test_a_torchscript_policy_is_refused_before_it_runs(det, tmp_path, probe, capsys):
    archive, victim = probe
    _one_line(capsys, _track(det, tmp_path / "o", "--policy", archive), archive,
              "TorchScript archive, which runs code when loaded", "--trust-code",
              "export a trackenv checkpoint")
    assert not victim.exists() and not (tmp_path / "o").exists()


def test_a_run_config_policy_is_refused_too(det, tmp_path, probe, capsys):
    archive, victim = probe
    config = tmp_path / "run.yaml"
    config.write_text(f"preset: dmstrack\npolicy: {archive}\n")
    code = cli.main(["track", "--detections", str(det), "--config", str(config), "--out",
                     str(tmp_path / "o")])
    _one_line(capsys, code, archive, "--trust-code")
    assert not victim.exists()


def test_ray_workers_refuse_it_on_the_driver_and_on_each_worker(det, tmp_path, probe, capsys):
    archive, victim = probe
    _one_line(capsys, _track(det, tmp_path / "o", "--policy", archive, "--ray-workers", 1),
              archive, "--trust-code")
    entries = [SeqMapEntry("0000", 0, 7)]
    config = TrackerConfig.preset("dmstrack")
    with pytest.raises(ValueError, match="TorchScript archive"):  # what a worker runs
        ray_runs.track_part([str(det)], entries, config, group=1, policy=str(archive))
    assert not victim.exists()


def test_the_probe_runs_with_the_opt_in(det, tmp_path, probe, capsys):
    """Guard: the probe is real (the opt-in runs it), by flag and by run config key."""
    archive, victim = probe
    assert _track(det, tmp_path / "o", "--policy", archive, "--trust-code") == 0
    assert victim.read_bytes() == b"AAAAA"
    victim.unlink()
    config = tmp_path / "run.yaml"
    config.write_text(f"preset: dmstrack\npolicy: {archive}\ntrust_code: true\n")
    assert cli.main(["track", "--detections", str(det), "--config", str(config), "--out",
                     str(tmp_path / "o")]) == 0
    assert victim.read_bytes() == b"AAAAA"


def test_every_weights_only_loader_refuses_the_archive_without_running_it(probe):
    from learners.common import load_checkpoint
    from trackenv.policy.covariance_network import load_policy
    from trackenv.policy.lifecycle_network import load_lifecycle_policy

    archive, victim = probe
    with pytest.raises(RuntimeError, match="TorchScript"):
        torch.load(archive, weights_only=True)
    with pytest.raises(ValueError, match="TorchScript"):
        load_actor(archive)
    for load in (load_policy, load_lifecycle_policy,
                 lambda p: load_actor("actor_factories:tanh_normal_actor", p),
                 lambda p: load_checkpoint(p, modules={"m": torch.nn.Linear(1, 1)})):
        with pytest.raises(ValueError):
            load(archive)
    assert not victim.exists()
