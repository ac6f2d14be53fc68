"""TorchRL shell: specs, seeding, partial resets, gradients, policies, ParallelEnv."""

from __future__ import annotations

import functools
import re

import gymnasium as gym
import pytest
import torch
from gymnasium.vector import AutoresetMode
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torch import nn
from torchrl.envs import (
    ExcludeTransform,
    GymEnv,
    GymWrapper,
    ParallelEnv,
    RenameTransform,
    SerialEnv,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs

import trackenv.envs  # noqa: F401  (registers the gymnasium ids)
from trackenv.data import synthetic
from trackenv.envs import functional as core
from trackenv.envs.torchrl_env import TrackEnv, evaluate_policy
from trackenv.metrics import evaluate, to_json
from trackenv.policy.covariance_network import CovarianceNet, CovarianceNetConfig, gaussian_policy


def _rollout(env: TrackEnv, seed: int, steps: int = 12):
    torch.manual_seed(seed)
    env.set_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


@pytest.mark.parametrize("batch", [1, 4])
def test_specs_on_default_synthetic_data(batch):
    env = TrackEnv(batch_size=[batch])
    check_env_specs(env)
    assert env.action_spec.shape == (batch, 2, env.data.max_detections, 10)
    assert "bev" in env.observation_spec.keys()


def test_seeded_rollouts_are_identical_and_episodes_restart():
    env = TrackEnv(batch_size=[3])
    first, second, other = _rollout(env, 7), _rollout(env, 7), _rollout(env, 8)
    assert (first == second).all()
    assert not (first["action"] == other["action"]).all()
    done = first["next", "done"][..., 0]
    assert done[:, 9].all() and not done[:, :9].any()  # window of 10 frames
    # after the truncation each environment starts a new episode with a fresh tracker
    assert (first["t"][:, 10] == 0).all() and not first["tracks_valid"][:, 10].any()
    assert (first["next", "reward"] <= 0).all()


def test_partial_reset_keeps_the_other_environments():
    env = TrackEnv(batch_size=[2], config=core.EnvConfig(window=5))
    td = env.reset()
    for _ in range(2):
        td["action"] = torch.zeros(env.action_spec.shape)
        td = env.step(td)["next"]
    t_before = td["t"].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    td = env.reset(td)
    assert td["t"].tolist() == [0, int(t_before[1])]
    assert not td["tracks_valid"][0].any()


def test_detection_reward_keys_pass_the_spec_check_and_survive_partial_resets():
    env = TrackEnv(batch_size=[2], config=core.EnvConfig(window=5, detection_reward="error"))
    check_env_specs(env)
    td = env.reset()
    for _ in range(3):
        td["action"] = torch.zeros(env.action_spec.shape)
        td = env.step(td)["next"]
    assert td["detection_scored"].any()
    kept = td["detection_reward"][1].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    td = env.reset(td)
    assert not td["detection_scored"][0].any() and (td["detection_reward"][0] == 0).all()
    assert torch.equal(td["detection_reward"][1], kept)


def test_step_is_differentiable_in_the_actions():
    env = TrackEnv(batch_size=[2], config=core.EnvConfig(window=4))
    td = env.reset()
    action = torch.zeros(env.action_spec.shape, requires_grad=True)
    total = 0.0
    for _ in range(4):
        td["action"] = action * 1.0
        out = env.step(td)
        total = total + out["next", "reward"].sum()
        td = out["next"]
    (grad,) = torch.autograd.grad(total, action)
    assert grad.abs().sum() > 0


def test_gaussian_policy_drives_the_env():
    env = TrackEnv(batch_size=[2])
    net = CovarianceNet(CovarianceNetConfig(hidden=(16,), use_bev=True))
    policy = gaussian_policy(net)
    with set_interaction_type(InteractionType.RANDOM):
        td = env.rollout(3, policy)
    assert td["action_log_prob"].shape == (2, 3)
    assert (td["action"].abs() <= 1).all()
    padded = ~td["det_mask"]
    assert (td["action"][padded] == 0).all()


def test_parallel_env_with_fork():
    env = ParallelEnv(2, functools.partial(TrackEnv, batch_size=[2]), mp_start_method="fork")
    try:
        td = env.rollout(2)
        assert td["next", "reward"].shape == (2, 2, 2, 1)
    finally:
        env.close()


def test_v2v4real_env(v2v4real):
    env = TrackEnv(batch_size=[2], data_root=v2v4real, split="test")
    check_env_specs(env)
    assert "bev" not in env.observation_spec.keys()
    td = env.reset()
    assert not td["pos_valid"][:, 1, :, 8:].any() and td["pos_valid"][:, 0].all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="batch_size"):
        TrackEnv(batch_size=[2, 2])
    with pytest.raises(ValueError, match="batch_size"):
        TrackEnv(batch_size=[0])
    with pytest.raises(ValueError, match="device"):
        TrackEnv(batch_size=[1], device="meta")


def test_default_seeds_differ_and_explicit_seeds_reproduce():
    first = [TrackEnv(batch_size=[4]).reset()["boxes"] for _ in range(2)]
    assert not torch.equal(*first)  # fresh entropy: other episodes
    serial = SerialEnv(2, functools.partial(TrackEnv, batch_size=[2]))
    td = serial.reset()
    assert not torch.equal(td["boxes"][0], td["boxes"][1])
    seeded = []
    for _ in range(2):
        env = TrackEnv(batch_size=[2], seed=3)
        torch.manual_seed(0)  # the random actions
        seeded.append(env.rollout(4, break_when_any_done=False))
    assert (seeded[0] == seeded[1]).all()


def test_unbatched_env():
    env = TrackEnv(batch_size=[], seed=0)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td.batch_size == (12,) and td["next", "reward"].shape == (12, 1)
    assert td["action"].shape == (12,) + env.action_spec.shape
    assert td["next", "done"][9].all() and td["t"][10] == 0


def test_wrong_action_shape_is_an_error_naming_the_spec():
    env = TrackEnv(batch_size=[2], seed=0)
    td = env.reset()
    td["action"] = torch.zeros(env.action_spec.shape[1:])
    with pytest.raises(ValueError, match=re.escape(str(tuple(env.action_spec.shape)))):
        env._step(td)


def test_max_detections_fixes_the_specs_across_data():
    cfg = core.EnvConfig(max_detections=80, max_tracks=120)
    a = TrackEnv(batch_size=[2], config=cfg, seed=0)
    b = TrackEnv(batch_size=[2], config=cfg, seed=0, split="test", data_seed=1)
    assert a.action_spec == b.action_spec and a.observation_spec == b.observation_spec
    assert a.observation_spec["tracks_box"].shape == (2, 120, 7)
    check_env_specs(b)


def test_gym_env_wrapper_with_two_envs_info_dict_and_exclude():
    # the "module:id" form registers the ids in TorchRL's (spawned) workers
    env = GymEnv("trackenv.envs:trackenv/CoopTrack-v0", num_envs=2, window=3)
    try:
        td = TransformedEnv(env, ExcludeTransform("tracks_box", "bev")).rollout(
            5, break_when_any_done=False)
        assert td.batch_size == (2, 5)
        assert "tracks_box" not in td["next"].keys() and "tracks_valid" in td["next"].keys()
        assert td["next", "truncated"][:, 2].all()
    finally:
        env.close()
    single = GymEnv("trackenv/CoopTrack-v0", window=3)
    single.auto_register_info_dict()
    td = single.rollout(4, break_when_any_done=False)
    assert td["next", "tracks_valid"].shape[0] == 4 and td["next", "frame"].dtype == torch.int64


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_gym_wrapper_on_the_native_vector_env(mode):
    venv = gym.make_vec("trackenv/CoopTrack-v0", num_envs=2, window=3,
                        vectorization_mode="vector_entry_point", autoreset_mode=mode)
    env = GymWrapper(venv)
    check_env_specs(env)
    td = env.rollout(7, break_when_any_done=False)
    done = td["next", "truncated"][..., 0]
    assert done[:, [2, 5]].all() and not done[:, [0, 1, 3, 4, 6]].any()


def test_evaluate_policy_runs_a_transformed_env_actor():
    transform = RenameTransform(in_keys=["pos"], out_keys=["observation"])
    env = TransformedEnv(TrackEnv(batch_size=[2], seed=0), transform.clone())
    linear = nn.Linear(18, 10)
    nn.init.zeros_(linear.weight)
    nn.init.zeros_(linear.bias)
    actor = TensorDictModule(nn.Sequential(linear, nn.Tanh()), in_keys=["observation"],
                             out_keys=["action"])
    assert env.rollout(2, actor)["action"].shape == (2, 2) + env.action_spec.shape[1:]
    data = core.env_data(core.load_data(split="test"), core.EnvConfig())
    with pytest.raises(KeyError, match="observation"):
        core.rollout_tracks(data, policy=actor, sequences=[0])  # the raw observation
    metrics = evaluate_policy(actor, transform, split="test")
    labels = synthetic.generate(synthetic.SynthConfig(), seed=0, split="test").labels
    constant = evaluate(core.rollout_tracks(data), labels, list(data.entries))
    assert metrics["AMOTA"] == constant["AMOTA"] and metrics["MOTA"] == constant["MOTA"]
    assert 0 < metrics["AMOTA"] < 1


def test_evaluate_policy_adds_the_nuscenes_metrics_on_request():
    actor = TensorDictModule(lambda pos: torch.zeros(pos.shape[:-1] + (10,)), in_keys=["pos"],
                             out_keys=["action"])
    both = evaluate_policy(actor, split="test", metrics=("kitti", "nuscenes"))
    data = core.env_data(core.load_data(split="test"), core.EnvConfig())
    labels = synthetic.generate(synthetic.SynthConfig(), seed=0, split="test").labels
    tables = core.rollout_tracks(data)
    assert to_json(both) == to_json(evaluate(tables, labels, list(data.entries),
                                             metrics="kitti,nuscenes"))
    assert both["nuscenes"]["classes"]["car"]["GT"] > 0


def test_steps_without_gradients_give_the_gradient_path_numbers():
    """The numpy path of a step (no gradient wanted) and the torch path (actions that require
    grad) give the same observations, rewards and done flags, through an episode's end, the
    auto-reset, and a switch between the paths mid-episode (the state converted both ways)."""
    config = core.EnvConfig(window=3)
    fast, slow = (TrackEnv(batch_size=[2], config=config, seed=0) for _ in range(2))
    td_fast, td_slow = fast.reset(), slow.reset()
    gen = torch.Generator().manual_seed(0)
    ended = 0
    for k in range(7):
        action = 2 * torch.rand(fast.action_spec.shape, generator=gen) - 1
        td_fast["action"] = action.clone()
        td_slow["action"] = action.clone().requires_grad_()
        grad = k != 4  # one step of the slow env under no_grad: to numpy and back
        out_fast, td_fast = fast.step_and_maybe_reset(td_fast)
        with torch.set_grad_enabled(grad):
            out_slow, td_slow = slow.step_and_maybe_reset(td_slow)
        ended += int(out_slow["next", "done"].any())
        if not out_slow["next", "done"].any():  # (a full reset restarts on numpy)
            assert isinstance(slow._state, dict) != grad  # the path taken: numpy, a dict
        for key in out_fast["next"].keys():
            assert torch.equal(out_fast["next", key], out_slow["next", key].detach()), (k, key)
        for key in td_fast.keys():
            assert torch.equal(td_fast[key], td_slow[key].detach()), (k, key)
    assert ended == 2  # the episodes ended and restarted twice on the way
