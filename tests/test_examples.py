"""The examples run: TorchRL's own PPO recipe on TrackEnv for two iterations."""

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


def test_ppo_torchrl_example_trains_two_iterations_and_evaluates():
    out = _load("ppo_torchrl").main(["--iterations", "2", "--num-envs", "2",
                                     "--frames-per-env", "5"])
    assert len(out["rewards"]) == 2 and all(math.isfinite(r) for r in out["rewards"])
    assert 0.0 <= out["metrics"]["AMOTA"] <= 1.0 and out["metrics"]["MOTA"] <= 1.0
