"""Padding never changes an output: the per-detection encoder, the masked pooling, the critics,
and the masked distributions' log-probabilities and entropies (trackenv.policy.detection_sets,
trackenv.policy.covariance_network)."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    MaskedNormal,
    MaskedTanhNormal,
    gaussian_policy,
)
from trackenv.policy.detection_sets import (
    DetectionCritic,
    DetectionEncoder,
    DetectionSetConfig,
    PooledCritic,
    masked_average,
    masked_max,
    masked_mean,
    masked_pool,
)

C, D = 2, 6


def _obs(gen: torch.Generator, batch=(3,), d: int = D, age: bool = False) -> dict:
    """A random observation ``(batch, C, d, ...)`` whose last slots are padding (filled with
    garbage, as no env fills them: the outputs must not see it)."""
    shape = tuple(batch) + (C, d)
    mask = torch.rand(shape, generator=gen) < 0.6
    mask[..., 0, 0] = True
    obs = {"pos": torch.rand(shape + (18,), generator=gen) * 6 - 3,
           "pos_valid": torch.rand(shape + (18,), generator=gen) < 0.8,
           "score": torch.rand(shape, generator=gen),
           "cav": torch.arange(C).view(C, 1).expand(shape).clone(),
           "det_mask": mask,
           "boxes_norm": torch.randn(shape + (7,), generator=gen)}
    if age:
        obs["age"] = torch.randint(0, 4, shape, generator=gen)
    return obs


def _scramble_padding(obs: dict, gen: torch.Generator, extra: int) -> tuple[dict, torch.Tensor]:
    """The same real detections with the slots permuted, ``extra`` padded slots appended and
    every padded entry refilled with noise; returns the new observation and the permutation of
    the old slots (new slot of each old one)."""
    d, dim = obs["det_mask"].shape[-1], obs["det_mask"].dim() - 1  # the slot dimension
    perm = torch.randperm(d + extra, generator=gen)
    out = {}
    for key, value in obs.items():
        pad = torch.zeros(value.shape[:dim] + (extra,) + value.shape[dim + 1:], dtype=value.dtype)
        wide = torch.cat([value, pad], dim)
        new = torch.empty_like(wide)
        new.index_copy_(dim, perm, wide)
        out[key] = new
    real = out["det_mask"]
    for key, value in out.items():
        if key in ("det_mask", "cav"):
            continue
        m = real.reshape(real.shape + (1,) * (value.dim() - real.dim())).expand_as(value)
        noise = (torch.rand(value.shape, generator=gen) * 50).to(value.dtype)
        out[key] = torch.where(m, value, noise)
    return out, perm[:d]


def _inputs(module, obs):
    return [obs[k] for k in module.in_keys]


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16), extra=st.integers(0, 5))
def test_pooling_and_critics_ignore_padding(seed, extra):
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    config = DetectionSetConfig(num_cavs=C, hidden=(16, 8), use_age=True, extra_dim=7)
    enc, pooled, per_det = DetectionEncoder(config), PooledCritic(config), DetectionCritic(config)
    obs = _obs(gen, age=True)
    wide, perm = _scramble_padding(obs, gen, extra)
    h, h_wide = enc(*_inputs(enc, obs)), enc(*_inputs(enc, wide))
    torch.testing.assert_close(h_wide.index_select(-2, perm), h)  # each detection's own
    assert (h_wide[~wide["det_mask"]] == 0).all()
    torch.testing.assert_close(masked_pool(h_wide, wide["det_mask"]),
                               masked_pool(h, obs["det_mask"]))
    torch.testing.assert_close(pooled(*_inputs(pooled, wide)), pooled(*_inputs(pooled, obs)))
    v, v_wide = per_det(*_inputs(per_det, obs)), per_det(*_inputs(per_det, wide))
    torch.testing.assert_close(v_wide.index_select(-2, perm), v)
    assert (v_wide[~wide["det_mask"]] == 0).all()


def test_masked_pool_is_mean_and_max_over_real_detections_and_zero_without_any():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4, C, D, 5, generator=gen)
    mask = torch.rand(4, C, D, generator=gen) < 0.5
    mask[3] = False
    for b in range(3):
        real = x[b][mask[b]]
        torch.testing.assert_close(masked_mean(x, mask)[b], real.mean(0))
        torch.testing.assert_close(masked_max(x, mask)[b], real.amax(0))
    assert (masked_pool(x, mask)[3] == 0).all()
    torch.testing.assert_close(masked_average(x[..., 0], mask), x[..., 0][mask].mean())


def _dist_inputs(gen, d):
    loc = torch.randn(3, C, d, 10, generator=gen)
    scale = torch.rand(3, C, d, 10, generator=gen) + 0.1
    mask = torch.zeros(3, C, d, dtype=torch.bool)
    mask[..., :4] = torch.rand(3, C, 4, generator=gen) < 0.7
    return loc, scale, mask


def test_masked_log_prob_and_entropy_ignore_padded_slots():
    gen = torch.Generator().manual_seed(1)
    loc, scale, mask = _dist_inputs(gen, D)
    action = torch.rand(3, C, D, 10, generator=gen) * 1.8 - 0.9
    for cls in (MaskedNormal, MaskedTanhNormal):
        dist = cls(loc, scale, mask)
        noisy = cls(torch.where(mask[..., None], loc, 9.0), torch.where(mask[..., None], scale,
                                                                         5.0), mask)
        junk = torch.where(mask[..., None], action, 0.7)
        torch.testing.assert_close(noisy.log_prob(junk), dist.log_prob(action))
        per_det = cls(loc, scale, mask, event_dims=1).log_prob(action)
        assert (per_det[~mask] == 0).all()
        torch.testing.assert_close(per_det.sum((-2, -1)), dist.log_prob(action))
        assert (dist.rsample()[~mask] == 0).all()
    # the entropy (closed form for the normal): the sum over real values only
    ent = MaskedNormal(loc, scale, mask).entropy()
    expected = (0.5 * math.log(2 * math.pi * math.e) + scale.log())[mask].sum()
    torch.testing.assert_close(ent.sum(), expected)


def test_covariance_policy_log_prob_is_unchanged_by_more_padding():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(2)
    net = CovarianceNet(CovarianceNetConfig(num_cavs=C, hidden=(8,)))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)
    policy = gaussian_policy(net)
    obs = _obs(gen)
    wide, perm = _scramble_padding(obs, gen, 4)
    td = policy(TensorDict(dict(obs), batch_size=[3]))
    td_wide = TensorDict(dict(wide), batch_size=[3])
    action = torch.zeros(td_wide["det_mask"].shape + (10,))
    action.index_copy_(-2, perm, td["action"])
    dist = policy.get_dist(td_wide)
    torch.testing.assert_close(dist.log_prob(action), td["action_log_prob"])
