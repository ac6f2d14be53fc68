"""REINFORCE learner: runs end to end on the TorchRL env and writes its outputs."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from learners.pg_common import PGConfig, PGDataConfig, load_sets, run
from learners.reinforce import reinforce_update
from trackenv.envs.features import PositionalConfig
from trackenv.policy.covariance_network import CovarianceNetConfig, load_policy


@pytest.mark.parametrize("credit", ["frame", "detection"])
def test_reinforce_end_to_end(tmp_path, credit):
    config = PGConfig(
        credit=credit,
        algorithm="reinforce",
        data=PGDataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                          synth_frames=20),
        net=CovarianceNetConfig(use_bev=False, hidden=(16,),
                                positional=PositionalConfig(num_frequencies=2)),
        num_envs=16, frames_per_env=10, iterations=2, eval_every=2, lr=1e-2,
        out_dir=str(tmp_path / "run"), checkpoint=str(tmp_path / "policy.pt"), progress=False,
    )
    sets = load_sets(config.data)[:2]
    summary = run(config, reinforce_update, data=sets, log=lambda *_: None, ship=True)
    hist = summary["history"]
    assert [r["iteration"] for r in hist] == [0, 1, 2]
    assert all(torch.isfinite(torch.tensor(r["loss_objective"])) for r in hist[1:])
    assert "val_amota" in hist[-1] and 0.0 <= hist[-1]["val_amota"] <= 1.0
    assert summary["env_steps"] == 2 * 16 * 10
    for name in ("last.pt", "best_policy.pt", "log.json", "log.csv", "curve.png"):
        assert (tmp_path / "run" / name).is_file()
    shipped = load_policy(tmp_path / "policy.pt")
    assert shipped.config == config.net
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    fresh = dataclasses.replace(config, iterations=0, out_dir=str(tmp_path / "fresh"))
    run(fresh, reinforce_update, data=sets, log=lambda *_: None)
    init = torch.load(tmp_path / "fresh" / "best_policy.pt", weights_only=True)
    assert any(not torch.equal(init["state_dict"][k], last["modules"]["net"][k])
               for k in init["state_dict"])
