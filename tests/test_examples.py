"""The examples run: TorchRL's own PPO recipe on TrackEnv for two iterations, and its saved
actor from ``trackenv track --policy-module``; the per-detection examples (TorchRL, SB3) train a
few steps and report the constant covariance's and the kept policy's AMOTA on the same held-out
seeds."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ppo_torchrl_example_trains_two_iterations_and_evaluates(tmp_path, monkeypatch):
    weights = tmp_path / "actor.pt"
    out = _load("ppo_torchrl").main(["--iterations", "2", "--num-envs", "2",
                                     "--frames-per-env", "5", "--save", str(weights)])
    assert len(out["rewards"]) == 2 and all(math.isfinite(r) for r in out["rewards"])
    assert 0.0 <= out["metrics"]["AMOTA"] <= 1.0 and out["metrics"]["MOTA"] <= 1.0
    # the saved actor from the CLI, on the same (synthetic test) sequences written to files
    from trackenv import cli
    from trackenv.commands.track import write_default_scenario
    from trackenv.metrics import evaluate_folders

    monkeypatch.syspath_prepend(str(EXAMPLES))
    data = write_default_scenario(tmp_path / "data", seed=0)
    assert cli.main(["track", "--data", str(data), "--out", str(tmp_path / "tracks"),
                     "--policy-module", "ppo_torchrl:make_actor",
                     "--policy-weights", str(weights)]) == 0
    metrics = evaluate_folders(tmp_path / "tracks", data / "labels" / "test")
    assert metrics["AMOTA"] == out["metrics"]["AMOTA"]


def _check_held_out_table(out: dict) -> None:
    """Both rows on the same held-out seeds; the kept policy is the constant covariance exactly
    when no validation check beat it."""
    assert out["curve"][0][0] == 0 and len(out["curve"]) >= 2
    for const, learned in out["test"].values():
        assert 0 <= const <= 100 and 0 <= learned <= 100
    best = max(out["curve"], key=lambda c: c[1])
    if best[0] == 0:
        assert out["learned"] == out["constant"]


def test_torchrl_per_detection_example_trains_and_reports_both_rows():
    out = _load("torchrl_per_detection").main(["--iterations", "2", "--eval-every", "1",
                                               "--num-envs", "2", "--frames-per-env", "5",
                                               "--test-seeds", "1000"])
    _check_held_out_table(out)


def test_sb3_per_detection_example_trains_and_reports_both_rows():
    pytest.importorskip("stable_baselines3")
    out = _load("sb3_per_detection").main(["--timesteps", "40", "--eval-every", "20",
                                           "--num-envs", "2", "--n-steps", "10",
                                           "--test-seeds", "1000"])
    _check_held_out_table(out)
