"""Gymnasium shells: checker, registration, seeding, options, the batched vector env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import trackenv.envs
from trackenv import core
from trackenv.envs.gym_env import CoopTrackEnv, CoopTrackVectorEnv

COOP, V2V = trackenv.envs.ENV_IDS


def test_ids_are_registered():
    assert COOP == "trackenv/CoopTrack-v0" and V2V == "trackenv/V2V4Real-v0"
    assert gym.spec(COOP).vector_entry_point.endswith("CoopTrackVectorEnv")
    trackenv.envs.register_envs()  # a second registration is a no-op


@pytest.mark.filterwarnings("ignore:.*infinity.*")
def test_env_checker_passes():
    env = gym.make(COOP)
    check_env(env.unwrapped)
    assert isinstance(env.unwrapped, CoopTrackEnv)
    assert env.observation_space["pos"].dtype == np.float32


def test_seeded_resets_and_chosen_episodes():
    env = gym.make(COOP).unwrapped
    a, info_a = env.reset(seed=3)
    b, info_b = env.reset(seed=3)
    assert info_a["frame"] == info_b["frame"] and info_a["sequence"] == info_b["sequence"]
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    obs, info = env.reset(options={"sequence": 2, "start": 5})
    assert (info["sequence"], info["frame"]) == (2, 5)
    expected = env.data.boxes[2, 5].numpy().astype(np.float32)
    np.testing.assert_array_equal(obs["boxes"], expected)
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape,
                                                                     np.float32))
        assert reward <= 0 and not terminated
    assert truncated and info["tracks"]["valid"].any()
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"sequence": 0, "start": 145})
    with pytest.raises(ValueError, match="sequence"):
        env.reset(options={"sequence": 99})


def test_vector_entry_point_matches_single_envs_and_autoresets_next_step():
    venv = gym.make_vec(COOP, num_envs=3, vectorization_mode="vector_entry_point",
                        config=core.EnvConfig(window=4))
    assert isinstance(venv.unwrapped, CoopTrackVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, infos = venv.reset(seed=0)
    assert obs["boxes"].shape == (3,) + venv.single_observation_space["boxes"].shape
    episodes = list(zip(infos["sequence"], infos["frame"], strict=True))
    zero = np.zeros(venv.action_space.shape, np.float32)
    rewards, truncs = [], []
    for _ in range(5):
        obs, r, term, trunc, infos = venv.step(zero)
        rewards.append(r)
        truncs.append(trunc)
        assert not term.any()
    rewards, truncs = np.array(rewards), np.array(truncs)
    assert truncs[3].all() and not truncs[[0, 1, 2, 4]].any()
    assert (rewards[4] == 0).all() and (infos["frame"] != [f for _, f in episodes]).any()
    assert not infos["tracks"]["valid"].any()  # the autoreset step tracks nothing
    single = CoopTrackEnv(config=core.EnvConfig(window=4))
    for i, (seq, start) in enumerate(episodes):
        single.reset(options={"sequence": int(seq), "start": int(start)})
        own = [single.step(zero[i])[1] for _ in range(4)]
        np.testing.assert_array_equal(np.array(own, dtype=np.float64), rewards[:4, i])


def test_detection_reward_in_info_of_single_and_vector_envs():
    cfg = core.EnvConfig(window=4, detection_reward="error")
    single = CoopTrackEnv(config=cfg)
    venv = CoopTrackVectorEnv(2, config=cfg)
    _, info = single.reset(options={"sequence": 1, "start": 0})
    assert not info["detection_scored"].any()
    venv.reset(seed=0)
    zero = np.zeros(single.action_space.shape, np.float32)
    scored = 0
    for _ in range(5):  # the fifth vector step is the autoreset step: nothing tracked
        _, reward, _, _, info = single.step(zero)
        _, _, _, _, infos = venv.step(np.stack([zero, zero]))
        r, m = info["detection_reward"], info["detection_scored"]
        assert r.shape == m.shape == zero.shape[:-1] and r.dtype == np.float32
        assert (r[~m] == 0).all() and (r[m] < 0).all()
        scored += int(m.sum())
        assert infos["detection_reward"].shape == (2,) + zero.shape[:-1]
    assert scored > 0 and not infos["detection_scored"].any()
    assert "detection_reward" not in CoopTrackEnv().reset(seed=0)[1]


@pytest.mark.parametrize("mode, vector_kwargs", [("sync", {}), ("async", {"context": "fork"})])
def test_sync_and_async_vector_envs(mode, vector_kwargs):
    # fork explicitly: once torchrl's ParallelEnv ran, the default start method is spawn
    venv = gym.make_vec(COOP, num_envs=2, vectorization_mode=mode, vector_kwargs=vector_kwargs)
    try:
        obs, _ = venv.reset(seed=1)
        obs, rewards, term, trunc, _ = venv.step(venv.action_space.sample())
        assert rewards.shape == (2,) and obs["pos"].shape[0] == 2
    finally:
        venv.close()


def test_v2v4real_id(v2v4real):
    with pytest.raises(ValueError, match="data_root"):
        gym.make(V2V)
    env = gym.make(V2V, data_root=v2v4real, split="test").unwrapped
    obs, _ = env.reset(seed=0)
    assert "bev" not in obs
    assert (obs["pos_valid"][1, :, 8:] == 0).all() and (obs["pos_valid"][0] == 1).all()
    venv = gym.make_vec(V2V, num_envs=2, vectorization_mode="vector_entry_point",
                        data_root=v2v4real)
    obs, _ = venv.reset(seed=0)
    _, rewards, *_ = venv.step(np.zeros(venv.action_space.shape, np.float32))
    assert rewards.shape == (2,) and (rewards <= 0).all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        CoopTrackVectorEnv(0)
    with pytest.raises(ValueError, match="render_mode"):
        CoopTrackEnv(render_mode="human")
    venv = CoopTrackVectorEnv(2)
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2])
