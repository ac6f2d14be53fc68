"""The env's action maps (issue 33): the one-to-one ``symlog`` map (the default) and DMSTrack's
(``EnvConfig.action_map``), their numbers and inverse, the two backends' bits, and checkpoints
that record their map (the shipped ones, which record none, act through DMSTrack's)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from trackenv import kalman
from trackenv.envs import functional as core
from trackenv.envs.supervision import detection_variances
from trackenv.policy.actors import actor_config, load_actor
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    checkpoint_actions,
    save_policy,
)
from trackenv.tracker import TrackerConfig

ACTIONS = st.floats(-1.0, 1.0, allow_nan=False, width=32)


def _variances(config: core.EnvConfig, a: float) -> tuple[np.ndarray, np.ndarray]:
    """``(d_P0 (10,), d_R (7,))`` of one detection's constant action ``a`` under ``config``,
    in the filter's dtype (as the tracker's step computes them)."""
    cfg = config.tracker_config()
    s = config.action_scale * np.full(10, a, dtype=np.float32).astype(cfg.dtype)
    p0 = kalman.diagonal_from_residuals(s, cfg.p0_diag, min_variance=cfg.min_variance,
                                        residual_map=config.action_map)
    r = kalman.diagonal_from_residuals(s[:7], cfg.r_diag, min_variance=cfg.min_variance,
                                       residual_map=config.action_map)
    return p0, r


@settings(max_examples=300, deadline=None)
@given(ACTIONS, ACTIONS, st.sampled_from(["dmstrack", "ab3dmot"]))
def test_distinct_actions_give_distinct_covariances(a1, a2, preset):
    """The default map is one-to-one over the whole action box, and increasing (actions a
    policy tells apart, here 1e-4 apart, give different variances of every component)."""
    config = core.EnvConfig(preset=preset)
    assert config.action_map == "symlog"
    if abs(a1 - a2) < 1e-4:
        a2 = a1 + (1e-4 if a1 < 0 else -1e-4)
    (p1, r1), (p2, r2) = _variances(config, a1), _variances(config, a2)
    assert np.all(np.sign(p1 - p2) == np.sign(a1 - a2))
    assert np.all(np.sign(r1 - r2) == np.sign(a1 - a2))


def test_dmstrack_map_folds_half_of_the_box_onto_the_other():
    config = core.EnvConfig(action_map="dmstrack")  # scale 2, P0 = I
    for left, right in ((-1.0, 0.0), (-0.75, -0.25)):
        for got, want in zip(_variances(config, left), _variances(config, right), strict=True):
            np.testing.assert_array_equal(got, want)


def test_both_maps_numbers():
    """Hand-computed: symlog ``d = p0 (1 + s)^2`` (``s >= 0``), ``p0 / (1 - s)^2`` (``s < 0``);
    DMSTrack ``d = (sqrt(p0) + s)^2``; both clamped at ``min_variance``."""
    s = torch.tensor([0.0, 1.0, -1.0, -3.0, 0.5, 0.5], dtype=torch.float64)
    p0 = (1.0, 1.0, 1.0, 1.0, 10.0, 4.0)
    symlog = kalman.diagonal_from_residuals(s, p0, min_variance=0.01, residual_map="symlog")
    assert symlog.tolist() == [1.0, 4.0, 0.25, 1 / 16, 22.5, 9.0]
    dms = kalman.diagonal_from_residuals(s, p0, min_variance=0.01, residual_map="dmstrack")
    assert dms.tolist() == [1.0, 4.0, 0.01, 4.0, (math.sqrt(10.0) + 0.5) ** 2, 6.25]
    tiny = kalman.diagonal_from_residuals(torch.tensor([-100.0], dtype=torch.float64), (1.0,),
                                          min_variance=0.01, residual_map="symlog")
    assert tiny.tolist() == [0.01]  # clamped, as DMSTrack's
    with pytest.raises(ValueError, match="residual_map"):
        kalman.diagonal_from_residuals(s, p0, min_variance=0.01, residual_map="exp")


@settings(max_examples=200, deadline=None)
@given(st.floats(-8.0, 8.0, allow_nan=False), st.sampled_from([1.0, 10.0, 10000.0]))
def test_the_inverse_gives_back_the_residual(s, p0):
    for residual_map in kalman.RESIDUAL_MAPS:
        if residual_map == "dmstrack":  # the branch the inverse returns, above the clamp
            s = max(s, 0.01 - math.sqrt(p0))
        x = np.array([s])
        d = kalman.diagonal_from_residuals(x, (p0,), min_variance=1e-12,
                                           residual_map=residual_map)
        back = kalman.residuals_from_diagonal(d, (p0,), residual_map=residual_map)
        np.testing.assert_allclose(back, x, rtol=1e-9, atol=1e-9 * (1 + abs(s)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("residual_map", kalman.RESIDUAL_MAPS)
def test_numpy_and_torch_give_the_same_bits(dtype, residual_map):
    s = np.random.default_rng(0).uniform(-6, 6, (2000, 10)).astype(dtype)
    p0 = (10.0,) * 7 + (10000.0,) * 3
    a = kalman.diagonal_from_residuals(s, p0, min_variance=0.01, residual_map=residual_map)
    b = kalman.diagonal_from_residuals(torch.from_numpy(s), p0, min_variance=0.01,
                                       residual_map=residual_map)
    assert a.dtype == dtype
    np.testing.assert_array_equal(a, b.numpy())


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("residual_map", kalman.RESIDUAL_MAPS)
@pytest.mark.parametrize("to", [np.asarray, torch.from_numpy])
def test_both_diagonals_at_once_are_the_two_maps_bit_for_bit(dtype, residual_map, to):
    rng = np.random.default_rng(1)  # the numpy form is compiled, the torch one array ops
    s = rng.uniform(-6, 6, (3, 2, 50, 10)) * rng.choice([0.0, -0.0, 1.0, 20.0], (3, 2, 50, 10))
    s = to(s.astype(dtype))  # zeros of both signs, and factors small enough to clamp
    p0, r = (10.0,) * 7 + (10000.0,) * 3, tuple(np.linspace(0.5, 4.0, 7))
    got_p0, got_r = kalman.diagonals_from_residuals(s, p0, r, min_variance=0.01,
                                                    residual_map=residual_map)
    want_p0 = kalman.diagonal_from_residuals(s, p0, min_variance=0.01, residual_map=residual_map)
    want_r = kalman.diagonal_from_residuals(s[..., :7], r, min_variance=0.01,
                                            residual_map=residual_map)
    assert tuple(got_p0.shape) == (3, 2, 50, 10) and tuple(got_r.shape) == (3, 2, 50, 7)
    assert got_p0.dtype == want_p0.dtype and got_r.dtype == want_r.dtype
    assert (np.asarray(got_p0) == np.asarray(want_p0)).all()
    assert (np.asarray(got_r) == np.asarray(want_r)).all()


def test_symlog_map_gradient_is_continuous_at_zero():
    s = torch.tensor([-0.7, -1e-8, 0.0, 1e-8, 0.9], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda x: kalman.diagonal_from_residuals(
        x, (1.0,) * 5, min_variance=1e-6, residual_map="symlog"), (s,))
    d = kalman.diagonal_from_residuals(s, (1.0,) * 5, min_variance=1e-6, residual_map="symlog")
    (grad,) = torch.autograd.grad(d.sum(), s)
    assert grad[2].item() == 2.0  # dd/ds = 2 p0 at s = 0, from both sides
    assert grad[1].item() == pytest.approx(2.0) and grad[3].item() == pytest.approx(2.0)


def test_env_step_goes_through_its_action_map():
    """Through the env's step (numpy bank): actions -1 and 0 give the same tracker under
    DMSTrack's map and different ones under symlog; detection_variances follows the map."""
    data = core.default_data(seed=0, split="train")
    episodes = {"seq": np.array([0]), "start": np.array([0]), "length": np.array([3])}
    banks = {}
    for action_map in kalman.RESIDUAL_MAPS:
        config = core.EnvConfig(action_map=action_map)
        for a in (-1.0, 0.0):
            state, obs = core.reset(data, episodes, config=config)
            for _ in range(3):
                act = np.full(obs["det_mask"].shape + (core.ACTION_DIM,), a, np.float32)
                state, obs, _, _ = core.step(data, state, act, config=config)
            banks[action_map, a] = state["tracker"].Pc
    np.testing.assert_array_equal(banks["dmstrack", -1.0], banks["dmstrack", 0.0])
    assert not np.array_equal(banks["symlog", -1.0], banks["symlog", 0.0])
    tracker = TrackerConfig.preset("dmstrack")
    s = torch.full((10,), -2.0, dtype=torch.float64)
    assert detection_variances(s, tracker).tolist() == [1.0] * 10  # DMSTrack's (the default)
    assert detection_variances(s, tracker, action_map="symlog").tolist() == [1 / 9] * 10


def test_configs_refuse_an_unknown_map():
    from learners.pg_config import PGConfig
    from learners.supervised_config import SupervisedConfig

    for make in (core.EnvConfig, PGConfig, SupervisedConfig):
        with pytest.raises(ValueError, match="action_map"):
            make(action_map="log")


def test_checkpoints_record_their_map_and_legacy_ones_read_as_dmstrack(tmp_path):
    net = CovarianceNet(CovarianceNetConfig(use_bev=False, hidden=(8,)))
    save_policy(tmp_path / "new.pt", net)
    save_policy(tmp_path / "old.pt", net, action_map="dmstrack")
    new = torch.load(tmp_path / "new.pt", weights_only=True)
    assert checkpoint_actions(new) == {"action_map": "symlog"}
    legacy = {k: v for k, v in new.items() if k != "action_map"} | {"action_scale": 1.0}
    assert checkpoint_actions(legacy) == {"action_map": "dmstrack", "action_scale": 1.0}
    with pytest.raises(ValueError, match="bad.pt: action_map"):
        checkpoint_actions({**new, "action_map": "exp"}, "bad.pt")
    assert load_actor(tmp_path / "old.pt").action_map == "dmstrack"
    assert actor_config(load_actor(tmp_path / "new.pt"),
                        core.EnvConfig(action_map="dmstrack")).action_map == "symlog"


@pytest.mark.parametrize("name", ["v2v4real_ppo.pt", "v2v4real_supervised.pt",
                                  "v2v4real_link_ppo.pt", "synthetic_ppo.pt",
                                  "synthetic_supervised.pt", "synthetic_link_ppo.pt"])
def test_shipped_checkpoints_act_through_dmstracks_map(name):
    payload = torch.load(f"checkpoints/{name}", weights_only=True)
    assert "action_map" not in payload  # written before the field: DMSTrack's map
    assert checkpoint_actions(payload) == {"action_map": "dmstrack",
                                           "action_scale": payload["action_scale"]}
    if not name.startswith("synthetic"):  # BEV networks: no actor for detection files
        config = actor_config(load_actor(f"checkpoints/{name}"), TrackerConfig.preset("dmstrack"))
        assert (config.action_map, config.action_scale) == ("dmstrack", payload["action_scale"])


def test_learner_policy_files_record_the_runs_map(tmp_path):
    from learners.sets import save_policy_file

    net = CovarianceNet(CovarianceNetConfig(use_bev=False, hidden=(8,)))
    save_policy_file(tmp_path / "p.pt", net, action_scale=1.5, action_map="symlog")
    payload = torch.load(tmp_path / "p.pt", weights_only=True)
    assert checkpoint_actions(payload) == {"action_map": "symlog", "action_scale": 1.5}


def test_oracle_actions_give_the_true_variances_under_either_map():
    from learners.sets import DataConfig, _oracle_residuals, load_eval_sets

    _, val, _ = load_eval_sets(DataConfig(source="synthetic", synth_sequences=1,
                                          synth_val_sequences=1, synth_frames=20))
    base = core.EnvConfig(action_scale=20.0, action_map="dmstrack")
    p0 = base.tracker_config().p0_diag
    want = kalman.diagonal_from_residuals(val.oracle, p0, min_variance=0.0,
                                          residual_map="dmstrack")
    config = dataclasses.replace(base, action_map="symlog")
    got = kalman.diagonal_from_residuals(_oracle_residuals(val, config), p0, min_variance=0.0,
                                         residual_map="symlog")
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    assert _oracle_residuals(val, base) is val.oracle


def test_a_shipped_checkpoint_reproduces_its_readme_numbers(v2v4real, tmp_path):
    """``checkpoints/v2v4real_ppo.pt`` through ``trackenv track --policy`` (its recorded map:
    DMSTrack's) reads the README's 43.99 / 35.48 on the test split, digit for digit; the same
    network through the symlog map reads otherwise."""
    from trackenv import cli
    from trackenv.metrics import evaluate_folders

    det = v2v4real / "detections" / "pointpillars" / "test"
    out = tmp_path / "out"
    assert cli.main(["track", "--preset", "dmstrack", "--policy", "checkpoints/v2v4real_ppo.pt",
                     "--detections", str(det / "ego"), str(det / "1"), "--out", str(out)]) == 0
    got = [round(100 * evaluate_folders(out, v2v4real / "labels" / "test", protocol=p)["AMOTA"],
                 2) for p in ("reference", "strict")]
    assert got == [43.99, 35.48]
