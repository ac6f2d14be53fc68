"""MAPPO of the sending decision (``learners.mappo_send``): a short run writes its files, keeps
an iteration within the byte fraction, resumes; the policy's law and its checkpoint."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from learners import mappo_send
from learners.sets import DataConfig
from trackenv.envs.sending import SendConfig
from trackenv.policy.send_network import (
    PAD_LOGIT,
    IndependentBernoulli,
    SendNet,
    SendNetConfig,
    load_send_policy,
    numpy_policy,
)


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    data = DataConfig(synth_sequences=1, synth_val_sequences=1, synth_frames=12)
    return mappo_send.SendPPOConfig(
        data=data, num_cavs=3, send=SendConfig(byte_price=1e-3, reward="count"),
        net=SendNetConfig(hidden=(8,)), window=4, frames_per_env=4, num_envs=2, iterations=2,
        value_hidden=(8,), epochs=1, minibatch=4, eval_every=1, max_byte_fraction=1.0,
        progress=False, out_dir=str(tmp_path_factory.mktemp("mappo") / "run"))


def test_short_run_writes_and_resumes(config):
    sets = mappo_send.send_sets(config)[:2]
    summary = mappo_send.run(config, sets=sets, log=lambda *_: None)
    out = summary["out_dir"]
    assert len(summary["history"]) == 2 and summary["best"]["iteration"] in (1, 2)
    for name in ("last.pt", "best_policy.pt", "last_policy.pt", "log.json", "curve.png"):
        assert (mappo_send.Path(out) / name).is_file(), name
    net = load_send_policy(mappo_send.Path(out) / "best_policy.pt")
    assert isinstance(net, SendNet)
    again = mappo_send.run(dataclasses.replace(config, iterations=3), sets=sets, resume=True,
                           log=lambda *_: None)
    assert [r["iteration"] for r in again["history"]] == [1, 2, 3]


def test_iteration_outside_the_byte_fraction_is_not_kept(config, tmp_path):
    cfg = dataclasses.replace(config, max_byte_fraction=0.0, iterations=1,
                              net=SendNetConfig(hidden=(8,), init_logit=5.0),
                              out_dir=str(tmp_path / "run"))
    summary = mappo_send.run(cfg, log=lambda *_: None)
    assert summary["best"]["iteration"] == -1  # it sends: more than 0 % of the bytes
    assert not (tmp_path / "run" / "best_policy.pt").exists()


def test_the_law_and_the_deterministic_policy():
    torch.manual_seed(0)
    net = SendNet(SendNetConfig(hidden=(4,)))
    obs = {"score": torch.rand(2, 3, 5), "receiver_gap": torch.rand(2, 3, 5) * 50,
           "track_gap": torch.rand(2, 3, 5) * 50, "boxes": torch.randn(2, 3, 5, 7),
           "det_mask": torch.rand(2, 3, 5) > 0.3}
    logits = net(*obs.values())
    assert (logits[~obs["det_mask"]] == PAD_LOGIT).all()
    dist = IndependentBernoulli(logits)
    a = dist.sample()
    expected = torch.distributions.Bernoulli(logits=logits).log_prob(a).sum(-1)
    torch.testing.assert_close(dist.log_prob(a), expected)
    np.testing.assert_array_equal(numpy_policy(net)({k: v.numpy() for k, v in obs.items()}),
                                  (logits > 0).numpy())
