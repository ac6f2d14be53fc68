"""``trackenv sweep``: per-seed runs and the summary; a killed worker is retried and resumes from
``last.pt``; a seed that fails for good is reported, never dropped; unsafe ``--out`` refused."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import pytest
from conftest import RAY_SESSION_VAR

from trackenv import cli
from trackenv.commands.sweep import aggregate, check_out

TINY_PPO = """\
algorithm: ppo
data: {source: synthetic, synth_sequences: 1, synth_val_sequences: 1, synth_test_sequences: 1,
       synth_frames: 24}
net: {use_bev: false, hidden: [16], positional: {num_frequencies: 2}}
num_envs: 4
frames_per_env: 5
window: 5
iterations: 1
epochs: 1
minibatch: 20
eval_every: 1
init_std: 1.0
lr: 0.03
credit: detection
checkpoint: must/not/be/written.pt
"""


@pytest.fixture()
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny_ppo.yaml"
    path.write_text(TINY_PPO)
    return path


def test_out_must_be_new_or_empty(tmp_path):
    assert check_out(tmp_path / "new") == (tmp_path / "new").resolve()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(ValueError, match="not an empty folder"):
        check_out(tmp_path / "full")


def test_bad_input_is_one_line_exit_2(tmp_path, tiny, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert cli.main(["sweep", "--config", str(tiny), "--seeds", "0", "--out",
                     str(tmp_path / "full")]) == 2
    assert cli.main(["sweep", "--config", str(tiny), "--seeds", "0", "0", "--out",
                     str(tmp_path / "o")]) == 2
    assert cli.main(["sweep", "--config", str(tiny), "--seeds", "0", "--set", "out_dir=/tmp/x",
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("trackenv sweep: error: ") for e in err)
    assert not (tmp_path / "o").exists()


def test_aggregate_is_mean_and_sample_std_over_finished_seeds():
    runs = {0: {"status": "ok", "test": {"reference": {"AMOTA": 0.2}}},
            1: {"status": "ok", "test": {"reference": {"AMOTA": 0.4}}},
            2: {"status": "failed", "error": "x"}}
    mean, std = aggregate(runs)
    assert mean["reference"]["AMOTA"] == pytest.approx(0.3)
    assert std["reference"]["AMOTA"] == pytest.approx(math.sqrt(0.02))
    assert aggregate({0: runs[0]})[1]["reference"]["AMOTA"] is None


@pytest.mark.ray
def test_two_seed_sweep_writes_runs_and_summary(tmp_path, tiny, ray_local, capsys):
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "--config", str(tiny), "--seeds", "3", "5", "--out", str(out),
                     "--set", "lr=0.05"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["seed-3", "seed-5", "summary.json"]
    assert not (tmp_path / "must").exists()  # the config's checkpoint copy is not written
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learner"] == "ppo" and summary["failed"] == [] and summary["finished"] == 2
    for seed in ("3", "5"):
        run = summary["runs"][seed]
        assert run["status"] == "ok" and run["resumed"] is False
        assert {"last.pt", "best_policy.pt", "log.json"} <= {p.name for p in
                                                               (out / f"seed-{seed}").iterdir()}
        log = json.loads((out / f"seed-{seed}" / "log.json").read_text())
        assert [r["iteration"] for r in log] == [0, 1]
        for proto in ("reference", "strict"):
            assert 0 <= run["test"][proto]["AMOTA"] <= 1
    for proto, metrics in summary["mean"].items():
        for key, mean in metrics.items():
            values = [summary["runs"][s]["test"][proto][key] for s in ("3", "5")]
            assert mean == pytest.approx(sum(values) / 2)
            assert summary["std"][proto][key] == pytest.approx(abs(values[0] - values[1])
                                                               / math.sqrt(2))
    table = capsys.readouterr().out
    assert "mean" in table and "2 seeds" in table and "wall time" in table


def _worker_pids(title: str) -> list[int]:
    """This session's Ray workers (``RAY_SESSION_VAR`` in their environment) whose command line
    (Ray's process title) starts with ``title``."""
    mark = f"{RAY_SESSION_VAR}={os.getpid()}".encode()
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if ((entry / "cmdline").read_bytes().startswith(title.encode())
                        and mark in (entry / "environ").read_bytes().split(b"\0")):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _kill_workers(plan: dict[Path, tuple[str, int]], sweep: threading.Thread) -> None:
    """SIGKILL, for each ``seed_dir: (title, times)`` of ``plan``, ``times`` workers running
    ``title`` (a new one each time: the retry's), each once ``seed_dir/last.pt`` exists (written
    atomically by the learner). No clock: each seed is watched at once (none waits for
    another's kill) and each worker is stopped (SIGSTOP) while ``last.pt`` is looked at, so the
    check and the kill see one state of it however loaded the machine is; fails only if the
    sweep ends before the plan is done."""
    killed: dict[Path, list[int]] = {seed_dir: [] for seed_dir in plan}
    while any(len(killed[d]) < times for d, (_, times) in plan.items()):
        if not sweep.is_alive():
            raise AssertionError(f"the sweep ended before the planned kills ({killed})")
        for seed_dir, (title, times) in plan.items():
            pids = [p for p in _worker_pids(title) if p not in killed[seed_dir]]
            if len(killed[seed_dir]) < times and pids:
                os.kill(pids[0], signal.SIGSTOP)
                if (seed_dir / "last.pt").is_file():
                    os.kill(pids[0], signal.SIGKILL)
                    killed[seed_dir].append(pids[0])
                else:
                    os.kill(pids[0], signal.SIGCONT)
        time.sleep(0.02)


@pytest.mark.ray
def test_killed_worker_is_retried_and_a_seed_out_of_retries_is_failed(tmp_path, tiny, ray_local,
                                                                        capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--config", str(tiny), "--seeds", "0", "1", "--out", str(out), "--retries",
            "1", "--set", "iterations=8", "eval_every=100"]
    status = []
    thread = threading.Thread(target=lambda: status.append(cli.main(argv)), daemon=True)
    thread.start()
    # seed 1 killed once (retried: resumes), seed 0 twice (out of retries)
    _kill_workers({out / "seed-1": ("ray::trackenv-sweep-seed-1", 1),
                   out / "seed-0": ("ray::trackenv-sweep-seed-0", 2)}, thread)
    thread.join()  # no clock: the sweep ends by itself (Ray reports the lost workers)
    assert status == [1]  # a failed seed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == [0] and summary["finished"] == 1
    assert summary["runs"]["0"]["status"] == "failed" and summary["runs"]["0"]["error"]
    resumed = summary["runs"]["1"]
    assert resumed["status"] == "ok" and resumed["resumed"] is True
    log = json.loads((out / "seed-1" / "log.json").read_text())
    assert [r["iteration"] for r in log] == list(range(9))  # every iteration once
    assert summary["mean"]["reference"]["AMOTA"] == resumed["test"]["reference"]["AMOTA"]
    assert summary["std"]["reference"]["AMOTA"] is None
    assert "failed" in capsys.readouterr().out
