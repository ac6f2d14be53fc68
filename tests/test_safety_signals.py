"""Issue 28, interrupted runs: SIGTERM (a scheduler, ``timeout``) is handled as Ctrl-C is, so a
terminated ``track`` / ``synth`` leaves the previous ``--out`` as it was and no ``.OUT.tmp-*``
beside it (exit 143, one line); a swap is never cut in half by a signal; after ``kill -9`` the
next run removes the temporary folder it can prove is a dead run's (its marker unlocked), and
nothing else (``trackenv.commands.output_folders``).

The runs are stopped at a point the test controls, not by timing: a driver script replaces the
command's file writer by one that writes, says ``written`` on stdout and waits for a signal."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from scenes import one_car_folder

from trackenv import cli
from trackenv.commands import output_folders
from trackenv.commands.numba_notice import NOTICE

REPO = Path(__file__).resolve().parents[1]
DRIVER = '''
import signal, sys
from trackenv import cli
from trackenv.commands import {module} as command

command.PROGRESS_DELAY_S = 1e9  # no progress bar on stderr (track)
real = command.{writer}

def write_then_wait(*args, **kwargs):
    real(*args, **kwargs)
    print("written", flush=True)
    signal.pause()  # until the test's signal

command.{writer} = write_then_wait
sys.exit(cli.main(sys.argv[1:]))
'''
WRITERS = {"track": "write_tracking", "synth": "write_scenario"}


def _md5s(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture()
def det(tmp_path) -> Path:
    return one_car_folder(tmp_path / "det", [0.6] * 8)


def _argv(command: str, det: Path, out: Path, seed: int) -> list[str]:
    if command == "track":
        return ["track", "--detections", str(det), "--out", str(out),
                "--preset", ["ab3dmot", "dmstrack"][seed]]
    return ["synth", "--out", str(out), "--sequences", "1", "--frames", "8", "--splits",
            "test", "--seed", str(seed)]


def _stopped_run(tmp_path, command: str, argv: list[str]) -> subprocess.Popen:
    """The CLI run of ``argv`` in a subprocess, returned once it has written its first file
    into its temporary folder and waits."""
    driver = tmp_path / "driver.py"
    module = "track" if command == "track" else "synth"
    driver.write_text(DRIVER.format(module=module, writer=WRITERS[command]))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, str(driver), *argv], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline() == "written\n", proc.communicate(timeout=300)
    return proc


def _temporaries(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.glob(f".{out.name}.*"))


@pytest.mark.parametrize("command", ["track", "synth"])
def test_sigterm_leaves_the_previous_run_and_no_temporary(tmp_path, det, command):
    out = tmp_path / "out"
    assert cli.main(_argv(command, det, out, 0)) == 0
    before = _md5s(out)
    proc = _stopped_run(tmp_path, command, _argv(command, det, out, 1))
    (partial,) = _temporaries(out)  # the run is inside its temporary folder
    assert partial.startswith(".out.tmp-") and any((out.parent / partial).iterdir())
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    lines = [line for line in stderr.splitlines()  # a cold numba cache is announced first
             if line != NOTICE.format(prog=f"trackenv {command}")]
    assert lines == [f"trackenv {command}: terminated by SIGTERM"]
    assert _temporaries(out) == [] and _md5s(out) == before


def test_after_kill_9_the_next_run_removes_the_dead_runs_folder_only(tmp_path, det, capsys):
    out = tmp_path / "out"
    proc = _stopped_run(tmp_path, "track", _argv("track", det, out, 1))
    proc.kill()  # SIGKILL: nothing runs on the way out
    proc.communicate(timeout=300)
    (dead,) = _temporaries(out)  # what kill -9 leaves (docs/safety.md)
    mine = out.parent / f".{out.name}.tmp-mine"  # the user's, no marker: kept
    mine.mkdir()
    (mine / "keep.txt").write_text("mine\n")
    with output_folders.atomic_folder(out, command="track") as live:  # a live run's: kept
        assert cli.main(_argv("track", det, out, 0)) == 0
        assert sorted(_temporaries(out)) == sorted([live.name, mine.name])
        assert (mine / "keep.txt").read_text() == "mine\n" and dead not in _temporaries(out)
    assert _temporaries(out) == [mine.name]  # the live run ended and swapped


def test_a_signal_during_the_swap_waits_for_its_end(tmp_path, det, monkeypatch):
    """SIGTERM arriving between moving the previous run aside and renaming the new one into
    place takes effect after the swap: ``out`` is the whole new run, no folder is left over."""
    out = tmp_path / "out"
    assert cli.main(_argv("track", det, out, 0)) == 0
    previous = _md5s(out)
    real = os.replace
    calls = []

    def replace_then_signal(src, dst):
        calls.append(dst)
        real(src, dst)
        if len(calls) == 1:  # the previous run has just been moved aside
            signal.raise_signal(signal.SIGTERM)

    monkeypatch.setattr(output_folders.os, "replace", replace_then_signal)
    with pytest.raises(output_folders.Terminated), output_folders.sigterm_raises():
        with output_folders.atomic_folder(out, command="track") as tmp:
            (tmp / "0000.txt").write_text("the new run\n")
    assert len(calls) == 2 and (out / "0000.txt").read_text() == "the new run\n"
    assert _md5s(out) != previous and _temporaries(out) == []


def test_a_previous_run_left_aside_by_a_killed_swap_is_put_back(tmp_path, det):
    """``kill -9`` between the swap's two renames leaves the previous run in ``.OUT.old-*``
    and no ``OUT``: the next run into ``OUT`` puts it back first (here that run then fails)."""
    out = tmp_path / "out"
    assert cli.main(_argv("track", det, out, 0)) == 0
    before = _md5s(out)
    aside = tmp_path / ".out.old-killed"
    aside.mkdir()
    os.replace(out, aside / "out")
    with pytest.raises(RuntimeError), output_folders.atomic_folder(out, command="track"):
        raise RuntimeError("the next run fails")
    assert _md5s(out) == before and _temporaries(out) == []
