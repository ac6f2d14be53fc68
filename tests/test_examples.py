"""The examples run: TorchRL's own PPO recipe on TrackEnv for two iterations, and its saved
actor from ``trackenv track --policy-module``."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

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
