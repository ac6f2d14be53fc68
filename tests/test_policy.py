"""The covariance network, its masked Gaussian policies and checkpoints."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from trackenv.envs.features import POS_DIM, BevConfig, positional_feature
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    MaskedNormal,
    MaskedTanhNormal,
    covariance_module,
    gaussian_policy,
    load_policy,
    save_policy,
)

B, C, D = 3, 2, 5
MAX_CHECKPOINT_BYTES = 20_000_000


def _obs(seed: int = 0, *, bev: BevConfig | None = None) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    boxes = torch.randn(B, C, D, 7, generator=gen) * 10
    boxes[..., 4:] = boxes[..., 4:].abs() + 1
    pos, valid = positional_feature(boxes, torch.zeros(B, C, 1, 4),
                                    torch.tensor([True, False]).view(1, C, 1))
    mask = torch.rand(B, C, D, generator=gen) > 0.3
    mask[0, 0, 0] = True
    td = TensorDict(pos=pos, pos_valid=valid, score=torch.rand(B, C, D, generator=gen),
                    cav=torch.arange(C).view(1, C, 1).expand(B, C, D).clone(), det_mask=mask,
                    batch_size=[B])
    if bev is not None:
        td["bev"] = torch.randn(B, C, D, bev.channels, bev.size, bev.size, generator=gen)
    return td


def _randomise_head(net: CovarianceNet, seed: int = 0) -> None:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.05)


def test_untrained_network_gives_zero_action():
    net = CovarianceNet()
    obs = _obs()
    out = covariance_module(net)(obs.clone())
    assert out["action"].shape == (B, C, D, 10)
    assert (out["action"] == 0).all()
    out = gaussian_policy(net)(obs.clone())
    assert (out["action"] == 0).all()


def test_padded_detections_give_zero_and_do_not_leak():
    net = CovarianceNet()
    _randomise_head(net)
    obs = _obs()
    action = covariance_module(net)(obs.clone())["action"]
    mask = obs["det_mask"]
    assert (action[~mask] == 0).all() and (action[mask] != 0).any()
    assert (action.abs() <= 1).all()
    other = obs.clone()
    other["pos"] = torch.where(mask.unsqueeze(-1), other["pos"], 3.0)
    other["score"] = torch.where(mask, other["score"], 0.7)
    torch.testing.assert_close(covariance_module(net)(other)["action"], action)


def test_per_cav_networks_are_separate():
    cfg = CovarianceNetConfig(shared=False, hidden=(32,))
    net = CovarianceNet(cfg)
    assert len(net.heads) == C
    _randomise_head(net)
    obs = _obs()
    same = obs.clone()
    for key in ("pos", "pos_valid", "score", "det_mask"):
        same[key] = obs[key][:, :1].expand_as(obs[key]).clone()
    action = covariance_module(net)(same)["action"]
    m = same["det_mask"][:, 0]
    # identical inputs, different weights -> different outputs (the cav one-hot aside)
    assert not torch.allclose(action[:, 0][m], action[:, 1][m])
    with torch.no_grad():
        net.heads[1].load_state_dict(net.heads[0].state_dict())
    cfg_no_cav = dataclasses.replace(cfg, use_extra=False)
    net2 = CovarianceNet(cfg_no_cav)
    _randomise_head(net2)
    with torch.no_grad():
        net2.heads[1].load_state_dict(net2.heads[0].state_dict())
    action = covariance_module(net2)(same)["action"]
    torch.testing.assert_close(action[:, 0], action[:, 1])


def test_cav_blind_network_ignores_what_names_the_sender():
    net = CovarianceNet(CovarianceNetConfig(cav_blind=True, hidden=(32,)))
    _randomise_head(net)
    obs = _obs()
    action = covariance_module(net)(obs.clone())["action"]
    other = obs.clone()  # another sender: CAV label, sender-frame values and their validity
    other["cav"] = 1 - obs["cav"]
    other["pos"][..., 8:] = torch.randn(other["pos"][..., 8:].shape)
    other["pos_valid"][..., 8:] = ~obs["pos_valid"][..., 8:]
    torch.testing.assert_close(covariance_module(net)(other)["action"], action)
    moved = obs.clone()  # the receiver-frame box still counts
    moved["pos"][..., 0] = obs["pos"][..., 0] + 0.5
    assert not torch.allclose(covariance_module(net)(moved)["action"], action)


def test_bev_branch_runs_and_changes_output():
    bev = BevConfig(channels=4, size=6)
    net = CovarianceNet(CovarianceNetConfig(use_bev=True, bev=bev, hidden=(16,), bev_channels=8))
    _randomise_head(net)
    obs = _obs(bev=bev)
    a = covariance_module(net)(obs.clone())["action"]
    obs2 = obs.clone()
    obs2["bev"] = obs["bev"] * 2
    b = covariance_module(net)(obs2)["action"]
    assert a.shape == (B, C, D, 10) and not torch.allclose(a, b)
    with pytest.raises(ValueError, match="bev"):
        net(*(obs[k] for k in ("pos", "pos_valid", "score", "cav", "det_mask")))


def test_tanh_normal_log_prob_matches_change_of_variables():
    gen = torch.Generator().manual_seed(3)
    loc = torch.randn(B, C, D, 10, generator=gen, dtype=torch.float64)
    scale = torch.rand(B, C, D, 10, generator=gen, dtype=torch.float64) + 0.2
    mask = torch.rand(B, C, D, generator=gen) > 0.4
    dist = MaskedTanhNormal(loc, scale, mask)
    a, lp = dist.rsample_and_log_prob()
    assert a.shape == (B, C, D, 10) and lp.shape == (B,)
    assert (a[~mask] == 0).all()
    ref = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(loc, scale), [torch.distributions.TanhTransform()])
    per_value = ref.log_prob(a.clamp(-1 + 1e-12, 1 - 1e-12))
    expected = torch.where(mask.unsqueeze(-1), per_value, 0.0).sum((-3, -2, -1))
    torch.testing.assert_close(lp, expected)
    torch.testing.assert_close(dist.log_prob(a), expected)
    # padded entries do not count
    a2 = torch.where(mask.unsqueeze(-1), a, 0.5)
    torch.testing.assert_close(dist.log_prob(a2), expected)
    torch.testing.assert_close(dist.deterministic_sample,
                               torch.where(mask.unsqueeze(-1), torch.tanh(loc), 0.0))


@pytest.mark.parametrize("cls", [MaskedTanhNormal, MaskedNormal])
def test_per_detection_log_prob_sums_to_the_frame_log_prob(cls):
    gen = torch.Generator().manual_seed(6)
    loc = torch.randn(B, C, D, 10, generator=gen, dtype=torch.float64)
    scale = torch.rand(B, C, D, 10, generator=gen, dtype=torch.float64) + 0.2
    mask = torch.rand(B, C, D, generator=gen) > 0.4
    frame, per_det = cls(loc, scale, mask), cls(loc, scale, mask, event_dims=1)
    assert per_det.batch_shape == (B, C, D) and per_det.event_shape == (10,)
    a = frame.rsample()
    lp = per_det.log_prob(a)
    assert lp.shape == (B, C, D) and (lp[~mask] == 0).all()
    torch.testing.assert_close(lp.sum((-2, -1)), frame.log_prob(a))
    with pytest.raises(ValueError, match="event_dims"):
        cls(loc, scale, mask, event_dims=2)


def test_tanh_normal_stored_log_prob_is_recomputable_when_saturated():
    """A saturated mean (float32 tanh(12) is exactly 1): samples stay inside (-1, 1), the
    log-probability written at sampling is the one ``log_prob`` recomputes (PPO's ratio is 1 at
    unchanged parameters), and the mode is still the network's ``tanh(loc)``."""
    gen = torch.Generator().manual_seed(5)
    loc = 12.0 * torch.sign(torch.randn(B, C, D, 10, generator=gen))
    mask = torch.ones(B, C, D, dtype=torch.bool)
    dist = MaskedTanhNormal(loc, torch.full_like(loc, 0.05), mask)
    a, lp = dist.rsample_and_log_prob()
    assert (a.abs() < 1).all() and torch.isfinite(lp).all()
    torch.testing.assert_close(torch.exp(dist.log_prob(a) - lp), torch.ones(B))
    assert (dist.mode.abs() == 1).all()


def test_masked_normal_log_prob_and_entropy():
    gen = torch.Generator().manual_seed(4)
    loc = torch.randn(B, C, D, 10, generator=gen, dtype=torch.float64)
    scale = torch.rand(B, C, D, 10, generator=gen, dtype=torch.float64) + 0.2
    mask = torch.rand(B, C, D, generator=gen) > 0.4
    dist = MaskedNormal(loc, scale, mask)
    x = dist.rsample()
    base = torch.distributions.Normal(loc, scale)
    m = mask.unsqueeze(-1)
    torch.testing.assert_close(dist.log_prob(x),
                               torch.where(m, base.log_prob(x), 0.0).sum((-3, -2, -1)))
    torch.testing.assert_close(dist.entropy(),
                               torch.where(m, base.entropy(), 0.0).sum((-3, -2, -1)))


def test_gaussian_policy_samples_and_writes_log_prob():
    net = CovarianceNet(CovarianceNetConfig(hidden=(16,)))
    policy = gaussian_policy(net)
    obs = _obs()
    with set_interaction_type(InteractionType.RANDOM):
        out = policy(obs.clone())
    assert out["action_log_prob"].shape == (B,)
    assert (out["action"][~obs["det_mask"]] == 0).all()
    assert out["action"][obs["det_mask"]].abs().max() > 0
    torch.testing.assert_close(policy.get_dist(obs).log_prob(out["action"]),
                               out["action_log_prob"])
    out["action_log_prob"].sum().backward()
    assert net.log_std.grad is not None and net.log_std.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="distribution"):
        gaussian_policy(net, distribution="beta")


@pytest.mark.parametrize("shared", [True, False])
def test_checkpoint_round_trip_and_size(tmp_path, shared):
    cfg = CovarianceNetConfig(shared=shared)
    net = CovarianceNet(cfg)
    _randomise_head(net, seed=5)
    path = tmp_path / "net.pt"
    save_policy(path, net)
    assert path.stat().st_size < MAX_CHECKPOINT_BYTES
    back = load_policy(path)
    assert back.config == cfg
    obs = _obs()
    torch.testing.assert_close(covariance_module(back)(obs.clone())["action"],
                               covariance_module(net)(obs.clone())["action"], rtol=0, atol=0)


def test_load_rejects_foreign_file(tmp_path):
    path = tmp_path / "x.pt"
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(ValueError, match="checkpoint"):
        load_policy(path)


@pytest.mark.parametrize("kwargs", [
    {"num_cavs": 0}, {"hidden": (0,)}, {"init_std": 0.0},
    {"use_positional": False, "use_extra": False, "use_bev": False},
    {"cav_blind": True, "use_bev": True},
])
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        CovarianceNetConfig(**kwargs)


def test_input_width_matches_encoding():
    cfg = CovarianceNetConfig(num_cavs=3)
    assert cfg.vector_dim == POS_DIM * 256 + 3 + 3


@pytest.mark.parametrize("use_bev", [False, True])
def test_an_age_aware_network_reads_the_age_after_the_bev_maps(use_bev):
    cfg = CovarianceNetConfig(num_cavs=C, use_age=True, use_bev=use_bev, hidden=(16,),
                              bev_channels=4)
    assert cfg.in_keys[-1] == "age" and ("bev" in cfg.in_keys) == use_bev
    net = CovarianceNet(cfg)
    obs = _obs(bev=cfg.bev if use_bev else None)
    obs["age"] = torch.zeros(B, C, D, dtype=torch.int64)
    module = covariance_module(net)
    assert torch.equal(module(obs.clone())["action"], torch.zeros(B, C, D, 10))  # zero head
    _randomise_head(net)
    fresh = module(obs.clone())["action"]
    obs["age"][:, 1] = 3  # CAV 1's detections three frames old
    old = module(obs.clone())["action"]
    mask = obs["det_mask"]
    assert torch.equal(fresh[:, 0][mask[:, 0]], old[:, 0][mask[:, 0]])
    assert not torch.equal(fresh[:, 1][mask[:, 1]], old[:, 1][mask[:, 1]])
    obs["age"].zero_()  # without a link there is no age: every detection fresh
    assert torch.equal(net(*(obs[k] for k in cfg.in_keys[:-1])),
                       net(*(obs[k] for k in cfg.in_keys)))
