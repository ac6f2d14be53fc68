"""The env shells with a motion model beside constant velocity: the gymnasium checker and
TorchRL's spec check pass, the spaces are constant velocity's, and a TorchRL step is
differentiable in the actions through the dense EKF."""

from __future__ import annotations

import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from trackenv.envs import functional as core
from trackenv.envs.gym_env import CoopTrackEnv
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.tracker import TrackerConfig


def _config(model: str, dtype: str = "float32") -> core.EnvConfig:
    return core.EnvConfig(window=4, ego_motion=True, dtype=dtype,
                          tracker=TrackerConfig.preset("dmstrack", motion_model=model,
                                                       dtype=dtype))


@pytest.mark.filterwarnings("ignore:.*infinity.*")
@pytest.mark.parametrize("name", ["ca", "ctrv"])
def test_gymnasium_env_accepts_a_motion_model_with_constant_velocitys_spaces(name):
    env, cv = CoopTrackEnv(config=_config(name)), CoopTrackEnv(config=_config("cv"))
    check_env(env, skip_render_check=True)
    assert env.observation_space == cv.observation_space
    assert env.action_space == cv.action_space
    assert env.unwrapped.config.tracker.motion_model == name


@pytest.mark.parametrize("name", ["ctra", "bicycle"])
def test_torchrl_env_specs_and_gradients_with_a_motion_model(name):
    env = TrackEnv(batch_size=[2], config=_config(name, "float64"))
    check_env_specs(env)
    assert env.action_spec == TrackEnv(batch_size=[2], config=_config("cv", "float64")).action_spec
    td = env.reset()
    action = torch.zeros(env.action_spec.shape, dtype=torch.float64, requires_grad=True)
    total = 0.0
    for _ in range(4):
        td["action"] = action * 1.0
        out = env.step(td)
        total = total + out["next", "reward"].sum()
        td = out["next"]
    (grad,) = torch.autograd.grad(total, action)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
