"""The same seed gives the same episodes in the gymnasium and the TorchRL envs: environment ``i``
of ``TrackEnv(batch_size=[B], seed=s)`` is ``gym.make(id).reset(seed=s + i)`` and env ``i`` of
the vector env's ``reset(seed=s)``, reset after reset, partial resets included; ``seeding="batch"``
keeps the learners' one-generator draws."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import trackenv.envs  # noqa: F401
from trackenv.envs import functional as core
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.torchrl_env import TrackEnv

COOP = "trackenv/CoopTrack-v0"
WINDOW = 4


def _episode(state, i: int) -> tuple[int, int]:
    return int(state["seq"][i]), int(state["start"][i])


def test_unbatched_torchrl_env_draws_the_gym_envs_episodes():
    gym_env = gym.make(COOP, window=WINDOW).unwrapped
    trl = TrackEnv(batch_size=[], seed=7, config=gym_env.config)
    obs, _ = gym_env.reset(seed=7)
    td = trl.reset()
    for _ in range(6):  # reset after reset: the generators advance alike
        assert _episode(gym_env._state, 0) == _episode(trl._state, 0)
        np.testing.assert_array_equal(obs["boxes"], td["boxes"].numpy().astype(np.float32))
        obs, _ = gym_env.reset()
        td = trl.reset()


def test_batched_torchrl_env_is_the_vector_env_and_single_envs_seed_plus_i():
    config = EnvConfig(window=WINDOW)
    venv = gym.make_vec(COOP, num_envs=3, vectorization_mode="vector_entry_point",
                        config=config).unwrapped
    trl = TrackEnv(batch_size=[3], seed=11, config=config)
    venv.reset(seed=11)
    td = trl.reset()
    singles = [gym.make(COOP, config=config).unwrapped for _ in range(3)]
    for i, env in enumerate(singles):
        env.reset(seed=11 + i)
    for step in range(5):
        for i in range(3):
            assert _episode(venv._state, i) == _episode(trl._state, i) \
                == _episode(singles[i]._state, 0), (step, i)
        mask = np.array([step % 2 == 0, True, False])  # a partial reset, then another
        venv.reset(options={"reset_mask": mask})
        td["_reset"] = torch.as_tensor(mask).reshape(3, 1)
        td = trl.reset(td)
        for i in np.flatnonzero(mask):
            singles[i].reset()


def test_torchrl_rollout_over_episode_ends_matches_the_gym_vector_env():
    """Stepping through truncations: TorchRL's automatic partial reset and the vector env's
    same-step autoreset start the same next episodes (zero actions, same rewards)."""
    config = EnvConfig(window=3)
    venv = gym.make_vec(COOP, num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="SameStep", config=config)
    trl = TrackEnv(batch_size=[2], seed=5, config=venv.unwrapped.config)  # the id's D
    obs, _ = venv.reset(seed=5)
    td = trl.reset()
    zero = np.zeros(venv.action_space.shape, np.float32)
    for _ in range(8):
        np.testing.assert_array_equal(obs["boxes"], td["boxes"].numpy().astype(np.float32))
        obs, reward, _, _, _ = venv.step(zero)
        td["action"] = torch.zeros(trl.action_spec.shape, dtype=trl.config.torch_dtype)
        out, td = trl.step_and_maybe_reset(td)
        np.testing.assert_array_equal(reward, out["next", "reward"][:, 0].numpy()
                                      .astype(reward.dtype))


def test_batch_seeding_draws_the_batch_from_one_torch_generator():
    """``seeding="batch"`` (the learners'): every reset draws ``B`` episodes with one torch
    generator seeded ``seed`` (:func:`trackenv.envs.functional.sample_episodes`)."""
    config = EnvConfig(window=WINDOW)
    env = TrackEnv(batch_size=[3], seed=4, config=config, seeding="batch")
    gen = torch.Generator().manual_seed(4)
    for _ in range(3):
        env.reset()
        expected = core.sample_episodes(env.data, 3, window=WINDOW, generator=gen)
        for key in ("seq", "start", "length"):
            np.testing.assert_array_equal(env._state[key], expected[key].numpy())
    with pytest.raises(ValueError, match="seeding must be one of"):
        TrackEnv(batch_size=[1], seeding="numpy")
