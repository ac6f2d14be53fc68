"""The compact observation and action (trackenv.envs.compact): the top-K real detections by
score, whatever the padding; the compact action lands on those detections and nothing else; the
gymnasium wrapper steps the env with exactly that full action; the TorchRL transform gives the same
numbers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

import trackenv.envs  # noqa: F401
from trackenv.envs.compact import (
    COMPACT_FEATURES,
    CompactDetections,
    compact_index,
    compact_observation,
    expand_action,
)
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.envs.torchrl_env_transforms import CompactDetectionsTransform

COOP = "trackenv/CoopTrack-v0"
F = len(COMPACT_FEATURES)


def _frame(gen, c=2, d=7, batch=(3,)):
    shape = tuple(batch) + (c, d)
    mask = gen.random(shape) < 0.5
    return {"boxes": gen.normal(size=shape + (7,)).astype(np.float32),
            "score": gen.random(shape).astype(np.float32), "det_mask": mask,
            "cav": np.broadcast_to(np.arange(c)[:, None], shape).copy(),
            "age": gen.integers(0, 3, shape)}


def test_compact_rows_are_the_top_k_real_detections_by_score():
    gen = np.random.default_rng(0)
    obs, k = _frame(gen), 4
    index = compact_index(obs["score"], obs["det_mask"], k)
    rows = compact_observation(obs, index).reshape(3, k, F)
    for b in range(3):
        real = np.flatnonzero(obs["det_mask"][b].reshape(-1))
        top = real[np.argsort(-obs["score"][b].reshape(-1)[real], kind="stable")][:k]
        np.testing.assert_array_equal(index[b][:len(top)], top)
        assert (index[b][len(top):] == -1).all() and (rows[b][len(top):] == 0).all()
        for j, slot in enumerate(top):
            c, d = divmod(int(slot), obs["score"].shape[-1])
            expected = [*obs["boxes"][b, c, d], obs["score"][b, c, d], c, obs["age"][b, c, d], 1]
            np.testing.assert_allclose(rows[b, j], expected)


def test_padding_never_changes_the_compact_observation():
    gen = np.random.default_rng(1)
    obs, k = _frame(gen), 5
    base = compact_observation(obs, compact_index(obs["score"], obs["det_mask"], k))
    wide = {}
    for key, value in obs.items():  # (B, C, D[, 7]): three more slots, noise in every padding
        extra = np.zeros(value.shape[:2] + (3,) + value.shape[3:], value.dtype)
        wide[key] = np.concatenate([value, extra], 2)
    padding = ~wide["det_mask"]
    for key in ("boxes", "score", "age"):
        value = wide[key]
        noise = (gen.random(value.shape) * 9 + 2).astype(value.dtype)  # scores above any real
        pad = padding.reshape(padding.shape + (1,) * (value.ndim - padding.ndim))
        wide[key] = np.where(pad, noise, value)
    index = compact_index(wide["score"], wide["det_mask"], k)
    np.testing.assert_array_equal(compact_observation(wide, index), base)


def test_expand_action_puts_each_row_on_its_detection_and_zero_elsewhere():
    gen = np.random.default_rng(2)
    obs, k = _frame(gen), 3
    index = compact_index(obs["score"], obs["det_mask"], k)
    action = gen.uniform(-1, 1, (3, k * 10)).astype(np.float32)
    full = expand_action(action, index, 2, 7)
    assert full.shape == (3, 2, 7, 10)
    rows = action.reshape(3, k, 10)
    for b in range(3):
        hit = np.zeros(14, bool)
        for j, slot in enumerate(index[b]):
            if slot >= 0:
                np.testing.assert_array_equal(full[b].reshape(14, 10)[slot], rows[b, j])
                hit[slot] = True
        assert (full[b].reshape(14, 10)[~hit] == 0).all()


def test_gym_wrapper_steps_the_env_with_the_expanded_action():
    plain = gym.make(COOP, window=4)
    wrapped = CompactDetections(gym.make(COOP, window=4), max_detections=8)
    assert wrapped.observation_space.shape == (8 * F,)
    assert wrapped.action_space.shape == (80,)
    obs_full, _ = plain.reset(seed=3)
    obs, info = wrapped.reset(seed=3)
    wrapped.action_space.seed(3)
    for _ in range(3):
        index = compact_index(obs_full["score"], obs_full["det_mask"], 8)
        np.testing.assert_array_equal(obs, compact_observation(obs_full, index))
        assert info["compact_left_out"] == max(0, int(obs_full["det_mask"].sum()) - 8)
        action = wrapped.action_space.sample()
        full = expand_action(action, index, *plain.observation_space["det_mask"].shape)
        obs_full, r_full, *_ = plain.step(full)
        obs, r, _, _, info = wrapped.step(action)
        assert r == r_full
    with pytest.raises(ValueError, match="shape"):
        wrapped.step(np.zeros(10, np.float32))
    with pytest.raises(ValueError, match="track_actions"):
        CompactDetections(gym.make(COOP, track_actions=True))


def test_torchrl_transform_gives_the_gym_wrappers_numbers():
    config = EnvConfig(window=4, max_detections=96)
    env = TransformedEnv(TrackEnv(batch_size=[2], seed=5, config=config),
                         CompactDetectionsTransform(8))
    check_env_specs(env)
    assert env.action_spec.shape == (2, 80)
    env.set_seed(5)  # the episodes of the gym envs seeded 5 and 6 (check_env_specs drew some)
    td = env.reset()
    wrapped = [CompactDetections(gym.make(COOP, window=4), max_detections=8) for _ in range(2)]
    firsts = [w.reset(seed=5 + i)[0] for i, w in enumerate(wrapped)]  # TrackEnv's seeding
    for _ in range(3):
        for i in range(2):
            np.testing.assert_array_equal(td["compact"][i].numpy(), firsts[i])
        action = (torch.rand(2, 80) * 2 - 1).to(torch.float64)  # float32 values, as gym's
        td["action"] = action
        out, td = env.step_and_maybe_reset(td)
        rewards = []
        for i, w in enumerate(wrapped):
            firsts[i], reward, *_ = w.step(action[i].numpy().astype(np.float32))
            rewards.append(reward)
        np.testing.assert_array_equal(out["next", "reward"][:, 0].numpy(), rewards)
