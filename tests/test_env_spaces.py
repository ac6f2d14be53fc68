"""The registered ids' fixed spaces (``trackenv.envs.SPACE_DEFAULTS``): equal on the train and
test splits (and other data seeds) of each id, with or without the life-cycle actions; an
explicit ``max_detections`` wins; a frame with more detections than the space is an error naming
it, never dropped."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from trackenv.envs import SPACE_DEFAULTS
from trackenv.envs.data_sources import default_data
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.gym_env import CoopTrackEnv
from trackenv.envs.vector_env import CoopTrackVectorEnv

COOP, V2V = "trackenv/CoopTrack-v0", "trackenv/V2V4Real-v0"
DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "v2v4real"
needs_data = pytest.mark.skipif(not (DATA / "labels").is_dir(), reason="V2V4Real files absent")


def _spaces(env):
    return env.observation_space, env.action_space


@pytest.mark.parametrize("fields", [{}, {"track_actions": True}])
def test_coop_spaces_are_equal_on_every_split_and_seed(fields):
    train = gym.make(COOP, **fields)
    d = SPACE_DEFAULTS[COOP]["max_detections"]
    assert train.unwrapped.config.max_detections == d
    assert train.unwrapped.data.det_mask.sum(-1).max() <= d  # the space holds the data
    for other in (dict(split="test"), dict(split="test", data_seed=1), dict(data_seed=1)):
        assert _spaces(gym.make(COOP, **fields, **other)) == _spaces(train), other
    residuals = train.action_space["residuals"] if fields else train.action_space
    assert residuals.shape == (2, d, 10)


@needs_data
def test_v2v4real_spaces_are_equal_on_train_and_test():
    d = SPACE_DEFAULTS[V2V]["max_detections"]
    train = gym.make(V2V, data_root=DATA)
    test = gym.make(V2V, data_root=DATA, split="test")
    assert _spaces(train) == _spaces(test)
    assert train.action_space.shape == (2, d, 10)
    for env in (train, test):  # the space holds every frame of both splits
        assert env.unwrapped.data.det_mask.sum(-1).max() <= d


def test_vector_envs_get_the_same_fixed_spaces():
    single = gym.make(COOP)
    for mode in ("vector_entry_point", "sync"):
        venv = gym.make_vec(COOP, num_envs=2, vectorization_mode=mode, split="test")
        assert venv.single_observation_space == single.observation_space, mode
        assert venv.single_action_space == single.action_space, mode


def test_a_given_max_detections_wins_over_the_ids_default():
    for env in (gym.make(COOP, max_detections=70), gym.make(COOP, config={"max_detections": 70}),
                gym.make(COOP, config=EnvConfig(max_detections=70, window=4))):
        assert env.action_space.shape == (2, 70, 10)
    # the class is the id (its default space_defaults); space_defaults=None: the data's own D
    most = int(CoopTrackEnv().data.det_mask.sum(-1).max())
    assert CoopTrackEnv().action_space == gym.make(COOP).action_space
    assert CoopTrackEnv(space_defaults=None).action_space.shape == (2, most, 10)
    assert gym.make(COOP, space_defaults=None).action_space.shape == (2, most, 10)
    assert CoopTrackVectorEnv(2).single_action_space == gym.make(COOP).action_space


def test_a_frame_with_more_detections_than_the_space_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"sequence \d+ frame \d+ CAV .*: \d+ detections, more "
                                         r"than max_detections = 20 \(pass a larger"):
        gym.make(COOP, max_detections=20)


def test_the_fixed_spaces_step_and_pad():
    env = gym.make(COOP, window=3)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert not obs["det_mask"][:, -1].any()  # the last slots are padding
    obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert env.observation_space.contains(obs)


def test_data_of_ones_own_keeps_its_own_size():
    raw = default_data(seed=0)  # the synthetic train split as loaded: D = its most (61)
    assert gym.make(COOP, data=raw).action_space.shape == (2, raw.max_detections, 10)
    assert gym.make(COOP, data=raw, max_detections=80).action_space.shape == (2, 80, 10)
