"""MaskedObservationNorm: its statistics are those of the real entries only (det_mask, or a
key's own mask such as pos_valid), padded slots come out 0, and padding cannot change them."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from trackenv.envs.env_config import EnvConfig
from trackenv.envs.torchrl_env import TrackEnv
from trackenv.envs.torchrl_env_transforms import MaskedObservationNorm, masked_stats


def _env(seed=0, **fields):
    return TrackEnv(batch_size=[2], seed=seed, config=EnvConfig(window=4, **fields))


def test_init_stats_are_the_real_detections_mean_and_std():
    norm = MaskedObservationNorm(["boxes", "score"], ["boxes_norm", "score_norm"])
    env = TransformedEnv(_env(max_detections=96), norm)
    torch.manual_seed(0)
    norm.init_stats(6)
    # the same episodes again (their observations do not depend on the actions)
    td = TransformedEnv(_env(max_detections=96)).rollout(6, break_when_any_done=False)
    mask = td["det_mask"]
    boxes, score = td["boxes"][mask].double(), td["score"][mask].double()
    torch.testing.assert_close(norm.loc["boxes"], boxes.mean(0))
    torch.testing.assert_close(norm.scale["boxes"], boxes.std(0, unbiased=False))
    torch.testing.assert_close(norm.loc["score"], score.mean())
    torch.testing.assert_close(norm.scale["score"], score.std(unbiased=False))
    check_env_specs(env)
    env.set_seed(0)
    out = env.rollout(6, break_when_any_done=False)
    real = out["det_mask"]
    assert (out["boxes_norm"][~real] == 0).all() and (out["score_norm"][~real] == 0).all()
    assert out["boxes_norm"][real].abs().max() < 20  # no 1e5 from padded slots
    torch.testing.assert_close(out["boxes"], td["boxes"])  # in_keys kept


def test_stats_do_not_depend_on_the_padding():
    td = _env().rollout(4, break_when_any_done=False)
    wide = _env(max_detections=int(td["det_mask"].shape[-1]) + 40).rollout(
        4, break_when_any_done=False)
    for key in ("boxes", "score", "pos"):
        for narrow_stat, wide_stat in zip(masked_stats(td[key], td["det_mask"], 2),
                                          masked_stats(wide[key], wide["det_mask"], 2),
                                          strict=True):
            torch.testing.assert_close(wide_stat, narrow_stat)


def test_a_mask_of_the_keys_own_shape_and_use_outside_the_env():
    td = _env().rollout(3, break_when_any_done=False)
    norm = MaskedObservationNorm(["pos"], mask_key="pos_valid")
    norm.set_stats(td, batch_dims=2)
    valid = td["pos_valid"]
    for f in (0, 9, 15):  # f_global known everywhere real; f_local / f_l2g where poses are
        values = td["pos"][..., f][valid[..., f]].double()
        torch.testing.assert_close(norm.loc["pos"][f], values.mean())
    out = norm(TensorDict({"pos": td["pos"].clone(), "pos_valid": valid}, batch_size=[2, 3]))
    assert (out["pos"][~valid] == 0).all()
    with pytest.raises(RuntimeError, match="init_stats"):
        MaskedObservationNorm(["score"])(td.clone())
    empty = td.clone()
    empty["det_mask"] = torch.zeros_like(empty["det_mask"])
    with pytest.raises(ValueError, match="no real entry"):
        masked_stats(empty["score"], empty["det_mask"], 2)
