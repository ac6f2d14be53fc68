"""The motion models in the tracker: the defaults untouched, both paths bit for bit (ego motion,
link ages, growth, residuals), gradients, the envs, validation, and that each model predicts
the motion it is made for better than constant velocity."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from scenes import random_frames

from trackenv import tracker
from trackenv.data import synthetic
from trackenv.envs import functional as core
from trackenv.tracker import TrackBank, TrackerConfig
from trackenv.tracker import motion_models as mm
from trackenv.tracker.step_inputs import FilterConstants

MODELS = mm.MOTION_MODELS


def _frames(n_frames=8, **kwargs):
    """Random frames ``(boxes, score, mask)`` (float64 tensors) of objects moving and turning
    (``kwargs``: :func:`scenes.random_frames`' sizes and seed)."""
    return [tuple(map(torch.tensor, f)) for f in
            random_frames(n_frames, drift=(0.4, 0, 0.1, 0.05, 0, 0, 0), **kwargs)]


def test_defaults_are_constant_velocity_with_the_packed_covariance():
    config = TrackerConfig()
    assert config.motion_model == "cv" and config.motion_q == () and config.motion_p0 == ()
    assert config == TrackerConfig(motion_model="cv", motion_axes="v2v4real")
    assert config.state_q() == config.q_diag and config.state_p0() == config.p0_diag
    bank = TrackBank.empty(2, config)
    assert bank.x.shape == (2, 64, 10) and bank.Pc.shape == (2, 64, 16)
    consts = FilterConstants.of(config, tracker.bank.NUMPY)
    assert not consts.model.dense and consts.q.shape == (10,)
    for name in MODELS[1:]:
        model = mm.motion_model(name)
        bank = TrackBank.empty(1, TrackerConfig(motion_model=name), capacity=3)
        assert bank.x.shape == (1, 3, model.dim) and bank.Pc.shape == (1, 3, model.dim,
                                                                          model.dim)
        np.testing.assert_array_equal(np.diagonal(bank.Pc[0, 0]),
                                      TrackerConfig(motion_model=name).state_p0())


def test_validation_names_the_field_and_the_value():
    with pytest.raises(ValueError, match="motion_model must be one of .*'cvx'"):
        TrackerConfig(motion_model="cvx")
    with pytest.raises(ValueError, match=r"motion_q needs 2 values for motion_model 'ctra'"):
        TrackerConfig(motion_model="ctra", motion_q=(0.1,))
    with pytest.raises(ValueError, match=r"motion_p0 needs 0 values for motion_model 'cv'"):
        TrackerConfig(motion_p0=(0.1,))
    with pytest.raises(ValueError, match=r"motion_q must lie in \[1e-9, 1e9\]"):
        TrackerConfig(motion_model="ctrv", motion_q=(0.0,))
    with pytest.raises(ValueError, match="motion_axes must be one of .*'lidar'"):
        TrackerConfig(motion_axes="lidar")
    config = TrackerConfig.from_dict({"motion_model": "ca", "motion_q": [0.5, 0.5, 0.5]})
    assert config.motion_q == (0.5,) * 3
    assert config.state_q() == config.q_diag + (0.5,) * 3


@pytest.mark.parametrize("name", MODELS[1:])
@pytest.mark.parametrize(("preset", "metric", "lagged"), [("ab3dmot", "giou_3d", False),
                                                          ("dmstrack", "mahalanobis", True)])
def test_numpy_and_torch_steps_are_bitwise_identical(name, preset, metric, lagged):
    # growth and compaction (capacity 2), learned residuals, a turning receiver, link ages
    threshold = 3.0 if metric == "mahalanobis" else -0.2
    cfg = TrackerConfig.preset(preset, motion_model=name, capacity=2, metric=metric,
                               threshold=threshold, motion_axes="kitti" if lagged else "v2v4real")
    gen = torch.Generator().manual_seed(0)
    residuals = (0.1 * torch.randn(8, 2, 2, 4, 10, generator=gen, dtype=torch.float64))
    residuals.requires_grad_()
    ego = torch.tensor([[0.3, 0.0, 0.1, 0.04, 0.04]] * 2, dtype=torch.float64)
    with_grad, without = tracker.init_state(2, cfg), tracker.init_state(2, cfg)
    for t, (boxes, score, mask) in enumerate(_frames()):
        age = torch.randint(0, 3, mask.shape, generator=gen) if lagged else None
        with_grad, out = tracker.step(with_grad, boxes, score, mask, cfg, residuals=residuals[t],
                                      ego=ego, age=age)
        with torch.no_grad():
            without, out_np = tracker.step(without, boxes, score, mask, cfg,
                                           residuals=residuals[t], ego=ego, age=age)
        assert torch.equal(out["emit"], out_np["emit"])
    assert with_grad["x"].requires_grad and not without["x"].requires_grad
    assert with_grad["x"].shape[-1] == mm.motion_model(name).dim
    for key in ("x", "Pc", "score", "alive", "track_id", "hits", "since_update"):
        assert torch.equal(with_grad[key].detach(), without[key]), key
    torch.autograd.grad(out["box"][out["alive"]].sum(), residuals)  # the graph reaches them


@pytest.mark.parametrize("name", ["ca", "ctrv", "ctra", "bicycle"])
def test_gradcheck_of_a_tracked_sequence_wrt_the_residuals(name):
    cfg = TrackerConfig.preset("ab3dmot", motion_model=name, min_hits=1)
    frames = _frames(n_frames=3, n_env=1, n_cav=1, n_det=2, seed=1)
    for f in frames:
        f[2][:] = True

    def run(residuals):
        state = tracker.init_state(1, cfg)
        for t, (boxes, score, mask) in enumerate(frames):
            state, out = tracker.step(state, boxes, score, mask, cfg, residuals=residuals[t])
        return out["box"][out["alive"]]

    residuals = (0.1 * torch.randn(3, 1, 1, 2, 10, dtype=torch.float64,
                                   generator=torch.Generator().manual_seed(2)))
    assert torch.autograd.gradcheck(run, (residuals.requires_grad_(),), fast_mode=True)


def _one_step_errors(name, truth, *, axes="v2v4real", noise=0.02, seed=0):
    """Mean ground-plane error of the one-frame predictions of a single track following the
    boxes ``truth (T, 7)`` (noisy detections) after 15 frames of convergence."""
    cfg = TrackerConfig.preset("ab3dmot", motion_model=name, motion_axes=axes,
                               q_diag=(0.01,) * 7 + (0.01,) * 3, p0_diag=(1.0,) * 10,
                               r_diag=(noise ** 2,) * 7)
    rng = np.random.default_rng(seed)
    state, errors = tracker.init_state(1, cfg), []
    mask = torch.ones(1, 1, 1, dtype=torch.bool)
    for t, box in enumerate(truth):
        if t >= 15:
            predicted = tracker.step(state, torch.zeros(1, 1, 1, 7, dtype=torch.float64),
                                     torch.ones(1, 1, 1), torch.zeros_like(mask), cfg)[1]
            errors.append(np.hypot(*(predicted["box"][0, 0, [0, 2]].numpy() - box[[0, 2]])))
        det = torch.tensor(box + np.r_[rng.normal(0, noise, 3), 0, 0, 0, 0])[None, None, None]
        state, _ = tracker.step(state, det, torch.ones(1, 1, 1), mask, cfg)
    return float(np.mean(errors))


def _circle(n=60, radius=12.0, speed=0.9, heading=1.0, accel=0.0):
    """Boxes along a circle (turning left) in axes of heading sign ``heading``."""
    s = speed * np.arange(n) + 0.5 * accel * np.arange(n) ** 2
    yaw = s / radius
    x, z = radius * np.sin(yaw), heading * radius * (1 - np.cos(yaw))
    return np.stack([x, -np.ones(n), z, yaw, np.full(n, 4.5), np.full(n, 1.8),
                     np.full(n, 1.5)], -1)


def test_each_model_predicts_its_motion_better_than_constant_velocity():
    turning = {name: _one_step_errors(name, _circle()) for name in MODELS}
    for name in ("ctrv", "ctra", "bicycle"):
        assert turning[name] < 0.5 * turning["cv"], turning
    kitti = _circle(heading=-1.0)  # KITTI camera boxes head along (cos ry, -sin ry)
    assert _one_step_errors("ctrv", kitti, axes="kitti") < 0.5 * _one_step_errors(
        "ctrv", kitti, axes="v2v4real")
    braking = _circle(n=38, radius=1e9, speed=2.0, accel=-0.05)  # 20 -> 1 m/s at 5 m/s^2
    assert _one_step_errors("ca", braking) < 0.75 * _one_step_errors("cv", braking)
    assert _one_step_errors("ctra", braking) < 0.75 * _one_step_errors("ctrv", braking)


def test_existence_speed_feature_reads_the_models_speed():
    from trackenv.tracker.existence_model import EXISTENCE_FEATURES, existence_features

    cfg = TrackerConfig.preset("ab3dmot", motion_model="ctrv")
    bank = TrackBank.empty(1, cfg, capacity=2).to_dict()
    bank["x"][0, 0, [3, 7, 9]] = (math.pi / 2, -2.0, 0.1)  # heading +z at 2 m per frame back
    bank["alive"][0, 0] = True
    phi = existence_features(bank, bank["alive"], motion_model="ctrv")
    assert phi[0, 0, EXISTENCE_FEATURES.index("speed")] == 2.0


@functools.lru_cache(maxsize=1)
def _data():
    return core.from_scenario(synthetic.generate(
        synthetic.SynthConfig.default(sequences=2, frames=12), seed=1)).to(torch.float64)


@pytest.mark.parametrize("name", ["ctra", "bicycle"])
def test_env_observations_and_actions_keep_their_shapes_and_both_paths_agree(name):
    shapes = {}
    for model in ("cv", name):
        cfg = core.EnvConfig(window=4, dtype="float64", ego_motion=True, track_actions=True,
                             tracker=TrackerConfig.preset("dmstrack", dtype="float64",
                                                          motion_model=model))
        data = core.env_data(_data(), cfg)
        episodes = core.sample_episodes(data, 2, window=4,
                                        generator=torch.Generator().manual_seed(0))
        state_t, obs_t = core.reset(data, episodes, config=cfg)
        state_n, obs_n = core.reset(data, core.to_numpy(episodes), config=cfg)
        gen = torch.Generator().manual_seed(1)
        for _ in range(4):
            action = 0.2 * torch.randn(obs_t["score"].shape + (core.ACTION_DIM,), generator=gen,
                                       dtype=torch.float64)
            track = torch.zeros(obs_t["track_mask"].shape + (3,), dtype=torch.float64)
            state_t, obs_t, reward_t, _ = core.step(
                data, state_t, {"residuals": action.requires_grad_(), "track": track},
                config=cfg)
            state_n, obs_n, reward_n, _ = core.step(
                data, state_n, {"residuals": action.detach().numpy(), "track": track.numpy()},
                config=cfg)
            np.testing.assert_array_equal(reward_n, reward_t.detach().numpy())
            np.testing.assert_array_equal(state_n["tracker"].Pc,
                                          state_t["tracker"]["Pc"].detach().numpy())
        shapes[model] = {k: tuple(v.shape) for k, v in obs_n.items()}
    assert shapes["cv"] == shapes[name]
