"""stable-baselines3 on trackenv (skipped without SB3): the per-detection extractor and policy
ignore padding; PPO trains on the train env and ``evaluate_policy`` runs on the test env unchanged
(the ids' fixed spaces); SAC runs with its default 10^6-transition buffer on the compact
observation, a few GB."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402

import trackenv.envs  # noqa: E402,F401
from trackenv.envs.compact import COMPACT_FEATURES, CompactDetections  # noqa: E402
from trackenv.policy.sb3_detection import (  # noqa: E402
    DetectionActorCriticPolicy,
    DetectionFeaturesExtractor,
)

COOP, V2V = "trackenv/CoopTrack-v0", "trackenv/V2V4Real-v0"
DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "v2v4real"
C = 2


def _space(d: int) -> spaces.Dict:
    f = np.float32
    return spaces.Dict({
        "boxes": spaces.Box(-np.inf, np.inf, (C, d, 7), f),
        "score": spaces.Box(0, 1, (C, d), f), "det_mask": spaces.Box(0, 1, (C, d), np.bool_),
        "cav": spaces.Box(0, C - 1, (C, d), np.int64),
        "pos": spaces.Box(-np.pi, np.pi, (C, d, 18), f),
        "pos_valid": spaces.Box(0, 1, (C, d, 18), np.bool_),
        "bev": spaces.Box(-np.inf, np.inf, (C, d, 2, 4, 4), f)})


def _obs(gen: np.random.Generator, d: int, n_real: int = 4, batch: int = 3) -> dict:
    """Float observations as SB3 hands them to a policy: the first ``n_real`` slots real, the
    padding filled with noise."""
    space = _space(d)
    obs = {k: torch.as_tensor(gen.uniform(-2, 2, (batch,) + s.shape), dtype=torch.float32)
           for k, s in space.spaces.items()}
    mask = np.zeros((batch, C, d), bool)
    mask[:, :, :n_real] = gen.random((batch, C, n_real)) < 0.8
    obs["det_mask"] = torch.as_tensor(mask, dtype=torch.float32)
    obs["cav"] = torch.arange(C, dtype=torch.float32).view(1, C, 1).expand(batch, C, d).clone()
    obs["pos_valid"] = (obs["pos_valid"] > 0).float()
    return obs


def _wider(obs: dict, d: int, extra: int, gen: np.random.Generator) -> dict:
    """The same real detections in a space of ``d + extra`` slots, padding refilled with
    noise."""
    out = {}
    for key, value in obs.items():
        pad = torch.as_tensor(gen.uniform(-2, 2, value.shape[:2] + (extra,) + value.shape[3:]),
                              dtype=value.dtype)
        if key in ("det_mask", "cav"):  # padding: no detection (sent by CAV 0, unread)
            pad = torch.zeros_like(pad)
        out[key] = torch.cat([value, pad], 2)
    return out


def _pair(cls, d: int, extra: int, **kwargs):
    """Two copies of ``cls`` (same weights) for the spaces with ``d`` and ``d + extra`` slots."""
    torch.manual_seed(0)
    a = cls(_space(d), **kwargs)
    b = cls(_space(d + extra), **kwargs)
    b.load_state_dict(a.state_dict())
    return a, b


def test_features_extractor_ignores_padding():
    gen = np.random.default_rng(0)
    a, b = _pair(DetectionFeaturesExtractor, 6, 5, hidden=(16, 8))
    obs = _obs(gen, 6)
    assert a.features_dim == 16
    torch.testing.assert_close(b(_wider(obs, 6, 5, gen)), a(obs))
    noisy = {k: v.clone() for k, v in obs.items()}
    noisy["boxes"][:, :, 4:] += 100.0  # padding only
    noisy["pos"][:, :, 4:] -= 7.0
    torch.testing.assert_close(a(noisy), a(obs))


def _policy(d: int):
    torch.manual_seed(0)
    space = _space(d)
    action = spaces.Box(-1, 1, (C, d, 10), np.float32)
    policy = DetectionActorCriticPolicy(space, action, lambda _: 3e-4, net_arch=[16],
                                        features_extractor_kwargs={"hidden": (16,)})
    with torch.no_grad():  # away from the zero start, so that the means differ per detection
        for p in policy.action_net.parameters():
            p.normal_(0, 0.5)
    return policy


def test_policy_log_prob_entropy_and_value_ignore_padding():
    gen = np.random.default_rng(1)
    small, big = _policy(6), _policy(11)
    big.load_state_dict(small.state_dict())
    obs = _obs(gen, 6)
    wide = _wider(obs, 6, 5, gen)
    actions, values, log_prob = small(obs)
    wide_actions = torch.zeros((3, C, 11, 10))
    wide_actions[:, :, :6] = actions
    wide_actions[:, :, 6:] = 0.3  # any value at padded slots
    v_big, lp_big, ent_big = big.evaluate_actions(wide, wide_actions.flatten(1))
    v_small, lp_small, ent_small = small.evaluate_actions(obs, actions.flatten(1))
    torch.testing.assert_close(v_big, v_small)
    torch.testing.assert_close(lp_big, lp_small)
    torch.testing.assert_close(ent_big, ent_small)
    torch.testing.assert_close(log_prob, lp_small)
    mask = obs["det_mask"].bool()
    assert (actions[~mask] == 0).all() and (actions[mask] != 0).any()
    per = small.get_distribution(obs).log_prob_per_detection(actions.flatten(1))
    torch.testing.assert_close(per.sum(-1), lp_small)  # per detection: the same, split up
    assert (per.reshape(mask.shape)[~mask] == 0).all()
    base, base_wide = small.detection_values(obs), big.detection_values(wide)
    torch.testing.assert_close(base_wide.reshape(3, C, 11)[:, :, :6], base.reshape(mask.shape))
    assert (base.reshape(mask.shape)[~mask] == 0).all()
    n_real = int(mask.sum(dim=(1, 2))[0])  # the entropy: 10 values per real detection
    per_value = (0.5 * np.log(2 * np.pi * np.e) + small.log_std).sum()
    torch.testing.assert_close(ent_small[0], per_value * n_real)


def test_a_fresh_policy_is_the_constant_covariance():
    space = _space(6)
    box = spaces.Box(-1, 1, (C, 6, 10), np.float32)
    policy = DetectionActorCriticPolicy(space, box, lambda _: 3e-4)
    obs = _obs(np.random.default_rng(2), 6)
    assert (policy._predict(obs, deterministic=True) == 0).all()
    with pytest.raises(ValueError, match="one action per detection slot"):
        DetectionActorCriticPolicy(space, spaces.Box(-1, 1, (C, 5, 10), np.float32),
                                   lambda _: 3e-4)
    with pytest.raises(ValueError, match="fixes ortho_init"):
        DetectionActorCriticPolicy(space, box, lambda _: 3e-4, ortho_init=True)


def _train_then_evaluate(train_env, test_env, save_to=None):
    model = PPO(DetectionActorCriticPolicy, train_env, n_steps=8, batch_size=8, n_epochs=1,
                seed=0, policy_kwargs={"net_arch": [16],
                                       "features_extractor_kwargs": {"hidden": (16,)}})
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(16)
    assert any(not torch.equal(a, p) for a, p in zip(before, model.policy.parameters(),
                                                         strict=True))
    mean, std = evaluate_policy(model, test_env, n_eval_episodes=1, warn=False)
    assert np.isfinite(mean) and mean <= 0  # the reward is minus an error
    if save_to is not None:  # SB3's save / load rebuilds the policy
        model.save(save_to)
        obs, _ = test_env.reset(seed=0)
        np.testing.assert_array_equal(PPO.load(save_to).predict(obs, deterministic=True)[0],
                                      model.predict(obs, deterministic=True)[0])


def test_ppo_trains_on_train_and_evaluates_on_test_unchanged(tmp_path):
    _train_then_evaluate(gym.make(COOP, window=3), gym.make(COOP, window=3, split="test"),
                         save_to=tmp_path / "ppo.zip")


@pytest.mark.skipif(not (DATA / "labels").is_dir(), reason="V2V4Real files absent")
def test_ppo_on_v2v4real_train_evaluates_on_test_unchanged():
    _train_then_evaluate(gym.make(V2V, data_root=DATA, window=3),
                         gym.make(V2V, data_root=DATA, window=3, split="test"))


def test_sac_learns_on_the_compact_observation_with_its_default_buffer():
    env = CompactDetections(gym.make(COOP, window=3))
    model = SAC("MlpPolicy", env, learning_starts=4, batch_size=4, seed=0,
                policy_kwargs={"net_arch": [16]})
    buf = model.replay_buffer
    assert buf.buffer_size == 1_000_000  # SAC's default
    k = env.k
    assert buf.observations.shape[-1] == k * len(COMPACT_FEATURES)
    total = sum(a.nbytes for a in (buf.observations, buf.next_observations, buf.actions,
                                   buf.rewards, buf.dones, buf.timeouts))
    # observation, next observation, action (float32) and three float32 scalars per transition
    assert total == 1_000_000 * 4 * (2 * k * len(COMPACT_FEATURES) + k * 10 + 3)
    assert total < 4 * 2**30
    model.learn(8)
    assert model.num_timesteps == 8 and buf.pos == 8
