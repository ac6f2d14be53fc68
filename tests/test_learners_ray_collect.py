"""The PG collector factory: local workers give ``(B, T)`` batches from per-worker seeds; Ray's
remote env workers train the same policy as the local workers with the same seed."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from learners.common import load_checkpoint
from learners.pg_common import PGConfig, PGDataConfig, build_agent, load_sets, run
from learners.ppo import PPOUpdate
from learners.ray_collect import EnvMaker, make_collector, worker_seed
from trackenv.envs.features import PositionalConfig
from trackenv.policy.covariance_network import CovarianceNetConfig


def tiny_config(out, **changes) -> PGConfig:
    base = PGConfig(
        data=PGDataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                          synth_frames=24),
        net=CovarianceNetConfig(use_bev=False, hidden=(16,),
                                positional=PositionalConfig(num_frequencies=2)),
        num_envs=4, frames_per_env=5, window=5, iterations=2, init_std=1.0, lr=3e-2, epochs=1,
        minibatch=20, eval_every=100, credit="detection", out_dir=str(out), progress=False)
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def sets():
    return load_sets(tiny_config("unused").data)[:2]


def test_workers_must_divide_the_environments():
    with pytest.raises(ValueError, match="collector_workers"):
        tiny_config("x", collector_workers=3)
    with pytest.raises(ValueError, match="'gpu'"):
        tiny_config("x", collector="gpu")
    with pytest.raises(ValueError, match="num_envs >= 1"):
        EnvMaker(None, None, 0, 0)


def test_local_workers_give_full_batches_from_their_own_seeds(sets):
    config = tiny_config("x", collector_workers=2)
    _, actor, _, scale = build_agent(config)
    collector, env = make_collector(config, actor, sets[0], config.env_config(scale), first=1,
                                    iterations=1)
    assert env is None  # workers seed themselves
    (batch,) = list(collector)
    collector.shutdown()
    assert batch.shape == (config.num_envs, config.frames_per_env)
    half = config.num_envs // 2  # worker 0's environments, then worker 1's
    assert not torch.equal(batch["action"][:half], batch["action"][half:])
    assert worker_seed(0, 1, 0) != worker_seed(0, 1, 1) != worker_seed(0, 2, 0)


@pytest.mark.ray
def test_ray_workers_train_the_same_policy_as_local_workers(tmp_path, sets, ray_local):
    local = tiny_config(tmp_path / "local", collector_workers=2)
    remote = dataclasses.replace(local, collector="ray", out_dir=str(tmp_path / "ray"))
    runs = [run(c, PPOUpdate(), data=sets, log=lambda *_: None) for c in (local, remote)]
    assert [r["env_steps"] for r in runs] == [local.num_envs * local.frames_per_env * 2] * 2
    rewards = [[h["mean_reward"] for h in r["history"] if "mean_reward" in h] for r in runs]
    assert rewards[0] == rewards[1] and len(rewards[0]) == local.iterations
    states = []
    for folder in ("local", "ray"):
        net, _, value, _ = build_agent(local)
        load_checkpoint(tmp_path / folder / "last.pt", modules={"net": net, "value": value},
                        restore_rng=False)
        states.append({"net": net.state_dict(), "value": value.state_dict()})
    torch.manual_seed(local.seed)
    init, *_ = build_agent(local)
    for name in ("net", "value"):
        for key, value in states[0][name].items():
            assert torch.equal(value, states[1][name][key]), (name, key)
    assert any(not torch.equal(v, states[0]["net"][k]) for k, v in init.state_dict().items())
