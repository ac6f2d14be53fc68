"""The multi-agent sending env (issue 32): PettingZoo's API and seed tests, TorchRL's specs,
seeded determinism, the budget, the decision travelling with the message, the identities
(send all == the single-agent tracker's files, send none == the receiver alone)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import torch

from trackenv.data import synthetic
from trackenv.data.v2v_link import LinkConfig, deliver_sequences
from trackenv.envs import functional as core
from trackenv.envs.rollout import run_batch
from trackenv.envs.send_env import send_data
from trackenv.envs.send_runs import run_sending
from trackenv.envs.sending import BOX_BYTES, SendConfig, enforce_budget, send_policy
from trackenv.envs.track_data import pad_detections
from trackenv.multiagent import SendEnv, parallel_env

LINK = LinkConfig(latency_ms=150.0, jitter_ms=40.0, packet_loss=0.2)


@pytest.fixture(scope="module")
def data():
    """A small synthetic scenario with 3 CAVs (2 agents)."""
    scen = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=24, cavs=3),
                              seed=5, split="train")
    return core.from_scenario(scen)


def test_parallel_api(data):
    from pettingzoo.test import parallel_api_test

    env = parallel_env(data=data, window=6)
    assert env.possible_agents == ["cav_1", "cav_2"]
    parallel_api_test(env, num_cycles=20)
    obs, infos = env.reset(seed=1)
    for _ in range(3):
        for agent in env.possible_agents:
            assert env.observation_space(agent).contains(obs[agent])
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})


def test_parallel_seed_test(data):
    from pettingzoo.test import parallel_seed_test

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning either
        parallel_seed_test(lambda: parallel_env(data=data, window=5, byte_budget=3 * BOX_BYTES),
                           num_cycles=10)


def _episode(env, seed: int, actions) -> list:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, rewards, _, truncated, infos = env.step(a)
        out.append((obs, rewards, truncated, infos))
    return out


def test_same_seed_same_episodes_and_rewards(data):
    env = parallel_env(data=data, window=5, byte_price=1e-3, reward="count")
    rng = np.random.default_rng(0)
    d = data.max_detections
    actions = [{a: rng.integers(0, 2, d) for a in env.possible_agents} for _ in range(5)]
    first, again = _episode(env, 3, actions), _episode(parallel_env(data=data, window=5,
                                                                    byte_price=1e-3,
                                                                    reward="count"), 3, actions)
    np.testing.assert_equal(first, again)
    other = _episode(env, 4, actions)
    assert any(a[3]["cav_1"]["frame"] != b[3]["cav_1"]["frame"]
               for a, b in zip(first[1:], other[1:], strict=True))
    # the shared reward: the tracking reward minus the price of every agent's bytes
    for _, rewards, _, infos in first[1:]:
        info = infos["cav_1"]
        spent = sum(infos[a]["bytes"] for a in env.possible_agents)
        assert rewards["cav_1"] == rewards["cav_2"] == pytest.approx(
            info["tracking_reward"] - 1e-3 * spent)
        assert info["agent_reward"] == pytest.approx(info["tracking_reward"]
                                                     - 1e-3 * info["bytes"])


def test_budget_keeps_the_highest_scored_asked_for():
    rng = np.random.default_rng(1)
    score = rng.random((4, 3, 9))
    request = rng.random((4, 3, 9)) < 0.6
    for k in range(0, 10):
        sent = enforce_budget(request, score, k)
        assert not (sent & ~request).any()
        np.testing.assert_array_equal(sent.sum(-1), np.minimum(request.sum(-1), k))
        lowest_sent = np.where(sent, score, np.inf).min(-1)
        highest_cut = np.where(request & ~sent, score, -np.inf).max(-1)
        assert (lowest_sent > highest_cut).all()


def test_env_enforces_the_budget_and_reports_the_cut(data):
    env = parallel_env(data=data, window=4, byte_budget=2 * BOX_BYTES + 5)
    env.reset(seed=0)
    d = data.max_detections
    while env.agents:
        *_, infos = env.step({a: np.ones(d, dtype=np.int8) for a in env.agents})
        for info in infos.values():
            assert info["sent"] == min(info["requested"], 2)
            assert info["dropped"] == info["requested"] - info["sent"]
            assert info["bytes"] == info["sent"] * BOX_BYTES


def _tables_equal(a: dict, b) -> None:
    for name, tab in zip(sorted(a), b, strict=True):
        for field in dataclasses.fields(tab):
            np.testing.assert_array_equal(getattr(a[name], field.name), getattr(tab, field.name))


@pytest.mark.parametrize("link", [LinkConfig(), LINK], ids=["perfect", "lossy-late"])
def test_send_all_and_none(data, link):
    cfg = core.EnvConfig(latency_ms=link.latency_ms, jitter_ms=link.jitter_ms,
                         packet_loss=link.packet_loss, link_seed=7)
    sd = send_data(data, cfg)
    sequences, ages = list(zip(data.entries, data.tables, strict=True)), None
    if not link.perfect:
        sequences, ages = deliver_sequences(sequences, (link, link), 7)
    tracked, _ = run_batch(pad_detections(sequences, ages=ages).to(cfg.torch_dtype),
                           cfg.tracker_config())
    _tables_equal(run_sending(sd, send_policy("all"), config=cfg).tables, tracked)
    alone = pad_detections([(e, [t[0]]) for e, t in zip(data.entries, data.tables, strict=True)])
    tracked, _ = run_batch(alone.to(cfg.torch_dtype), cfg.tracker_config())
    nothing = run_sending(sd, send_policy("none"), config=cfg)
    assert nothing.sent == 0 and nothing.bytes_per_frame == 0
    _tables_equal(nothing.tables, tracked)


def test_decision_travels_with_the_message(data):
    """Sending CAV 1's detections on even capture frames only tracks what the link delivers
    of the tables without its odd frames (the link's draws do not depend on the content)."""
    cfg = core.EnvConfig(latency_ms=LINK.latency_ms, jitter_ms=LINK.jitter_ms,
                         packet_loss=LINK.packet_loss, link_seed=3)
    sd = send_data(data, cfg)

    def even_frames(obs):
        send = obs["det_mask"].copy()
        send[:, 0] &= (obs["t"][:, 0] % 2 == 0)[:, None]
        return send

    result = run_sending(sd, even_frames, config=cfg)
    kept = [(e, [t[0], t[1].select(np.flatnonzero((t[1].frame - e.first) % 2 == 0)), t[2]])
            for e, t in zip(data.entries, data.tables, strict=True)]
    sequences, ages = deliver_sequences(kept, (LINK, LINK), 3)
    tracked, _ = run_batch(pad_detections(sequences, ages=ages).to(cfg.torch_dtype),
                           cfg.tracker_config())
    for name, tab in zip(sorted(result.tables), tracked, strict=True):
        got = result.tables[name]
        for field in ("frame", "track_id", "box3d", "score"):
            np.testing.assert_array_equal(getattr(got, field), getattr(tab, field))


def test_torchrl_specs_and_determinism(data):
    from torchrl.envs.utils import check_env_specs

    env = SendEnv(batch_size=[3], data=data, window=4, seed=0, byte_budget=4 * BOX_BYTES)
    check_env_specs(env)
    check_env_specs(SendEnv(batch_size=[], data=data, window=3, seed=0))
    assert env.action_spec["agents", "action"].shape == (3, 2, data.max_detections)

    def rollout(seed):
        e = SendEnv(batch_size=[3], data=data, window=4, seed=seed, byte_budget=4 * BOX_BYTES)
        torch.manual_seed(0)
        return e.rollout(8, break_when_any_done=False)  # random actions: torch's generator

    a, b = rollout(2), rollout(2)
    assert (a == b).all()
    assert a["next", "agents", "reward"].shape == (3, 8, 2, 1)
    assert bool(a["next", "done"][:, 3].all()) and not bool(a["next", "done"][:, 2].any())


def test_pettingzoo_wrapper_groups_the_agents(data):
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType

    env = PettingZooWrapper(parallel_env(data=data, window=3),
                            group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, use_mask=False)
    td = env.rollout(3)
    native = SendEnv(batch_size=[], data=data, window=3, seed=0)
    assert set(td["agents", "observation"].keys()) == set(
        native.observation_spec["agents", "observation"].keys())
    assert td["next", "agents", "reward"].shape == (3, 2, 1)


def test_bad_arguments(data):
    with pytest.raises(TypeError, match="byte_prize"):
        parallel_env(data=data, byte_prize=1.0)
    with pytest.raises(ValueError, match="byte_budget"):
        SendConfig(byte_budget=-1)
    with pytest.raises(ValueError, match="topk:K"):
        send_policy("top:3")
    env = parallel_env(data=data, window=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step({"cav_1": np.ones(3)})
