"""Positional feature, its encoding and the extra inputs."""

from __future__ import annotations

import math

import pytest
import torch

from trackenv.envs.features import (
    POS_DIM,
    BevConfig,
    PositionalConfig,
    extra_features,
    positional_feature,
    sinusoidal_encoding,
    to_local,
    wrap_angle,
)


def _boxes(gen: torch.Generator, shape) -> torch.Tensor:
    b = torch.rand(*shape, 7, generator=gen, dtype=torch.float64)
    centre = (b[..., :3] - 0.5) * torch.tensor([120.0, 4.0, 80.0], dtype=torch.float64)
    yaw = (b[..., 3:4] - 0.5) * 2 * math.pi
    size = 1.0 + 3.0 * b[..., 4:]
    return torch.cat([centre, yaw, size], dim=-1)


def _rot(a: torch.Tensor) -> torch.Tensor:
    """The data's pose rotation (x, y, z) -> (c x - s z, y, s x + c z), (..., 3, 3)."""
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, z, -s, z, o, z, s, z, c], -1).reshape(a.shape + (3, 3))


def test_wrap_angle_range_and_identity():
    a = torch.linspace(-20, 20, 401, dtype=torch.float64)
    w = wrap_angle(a)
    assert (w >= -math.pi).all() and (w < math.pi).all()
    torch.testing.assert_close(torch.sin(w), torch.sin(a))
    torch.testing.assert_close(torch.cos(w), torch.cos(a))


def test_to_local_inverts_the_pose_transform():
    gen = torch.Generator().manual_seed(0)
    local = _boxes(gen, (50,))
    pose = torch.cat([(torch.rand(50, 3, generator=gen, dtype=torch.float64) - 0.5) * 40,
                      (torch.rand(50, 1, generator=gen, dtype=torch.float64) - 0.5) * 6], -1)
    # p_receiver = Rot(yaw) p_local + t, a_receiver = a_local + yaw
    p = (_rot(pose[:, 3]) @ local[:, :3, None])[..., 0] + pose[:, :3]
    glob = torch.cat([p, (local[:, 3] + pose[:, 3])[:, None], local[:, 4:]], -1)
    back = to_local(glob, pose)
    torch.testing.assert_close(back[:, :3], local[:, :3])
    torch.testing.assert_close(torch.cos(back[:, 3]), torch.cos(local[:, 3]))
    torch.testing.assert_close(torch.sin(back[:, 3]), torch.sin(local[:, 3]))


def test_identity_pose_local_equals_global_and_normalisation():
    gen = torch.Generator().manual_seed(1)
    boxes = _boxes(gen, (4, 2, 6))
    pose = torch.zeros(4, 2, 1, 4, dtype=torch.float64)
    pos, valid = positional_feature(boxes, pose, torch.ones(4, 2, 1, dtype=torch.bool))
    assert pos.shape == (4, 2, 6, POS_DIM) and valid.all()
    assert (pos.abs() <= math.pi + 1e-12).all()
    torch.testing.assert_close(pos[..., 8:11], pos[..., 0:3])  # x, y, z
    torch.testing.assert_close(pos[..., 11], pos[..., 3])  # yaw (same range)
    torch.testing.assert_close(pos[..., 12], pos[..., 7])  # ground range
    # identity transform: tx, ty, tz, yaw at mid-range (0); r_t = 0 -> -pi
    torch.testing.assert_close(pos[..., 13:17], torch.zeros_like(pos[..., 13:17]))
    torch.testing.assert_close(pos[..., 17], torch.full_like(pos[..., 17], -math.pi))
    cfg = PositionalConfig()
    lo, hi = cfg.ranges[0]
    expected_x = -math.pi + 2 * math.pi * (boxes[..., 0] - lo) / (hi - lo)
    torch.testing.assert_close(pos[..., 0], expected_x)
    r = torch.sqrt(boxes[..., 0] ** 2 + boxes[..., 2] ** 2)
    lo, hi = cfg.ranges[7]
    torch.testing.assert_close(pos[..., 7], -math.pi + 2 * math.pi * (r - lo) / (hi - lo))


def test_values_outside_range_are_clamped():
    boxes = torch.tensor([[500.0, 0.0, -500.0, 0.0, 50.0, 1.0, 1.0]])
    pos, _ = positional_feature(boxes, torch.zeros(1, 4), torch.ones(1, dtype=torch.bool))
    assert pos[0, 0] == pytest.approx(math.pi) and pos[0, 2] == pytest.approx(-math.pi)
    assert pos[0, 4] == pytest.approx(math.pi)


def test_unknown_pose_marks_local_and_l2g_invalid():
    gen = torch.Generator().manual_seed(2)
    boxes = _boxes(gen, (3, 2, 5))
    pose = torch.randn(3, 2, 1, 4, generator=gen, dtype=torch.float64)
    known = torch.tensor([True, False]).view(1, 2, 1)
    pos, valid = positional_feature(boxes, pose, known)
    assert valid[:, 0].all()
    assert valid[:, 1, :, :8].all() and not valid[:, 1, :, 8:].any()
    assert (pos[:, 1, :, 8:] == 0).all()
    enc = sinusoidal_encoding(pos, valid)
    assert (enc[:, 1, :, 8:] == 0).all()


def test_sinusoidal_encoding_formula():
    v = torch.tensor([[0.3, -2.0, math.pi]], dtype=torch.float64)
    enc = sinusoidal_encoding(v)
    assert enc.shape == (1, 3, 256)
    for k in range(3):
        for i in (0, 1, 64, 127):
            f = float(v[0, k]) / 2 ** (i / 128)
            assert enc[0, k, i].item() == pytest.approx(math.sin(f), abs=1e-12)
            assert enc[0, k, 128 + i].item() == pytest.approx(math.cos(f), abs=1e-12)
    torch.testing.assert_close(enc[..., :128] ** 2 + enc[..., 128:] ** 2,
                               torch.ones(1, 3, 128, dtype=torch.float64))


def test_extra_features_columns():
    score = torch.tensor([[0.5, 0.9]])
    cav = torch.tensor([[0, 1]])
    pos = torch.zeros(1, 2, POS_DIM)
    pos[..., 12] = torch.tensor([math.pi / 2, 1.0])
    valid = torch.ones(1, 2, POS_DIM, dtype=torch.bool)
    valid[0, 1, 8:] = False
    x = extra_features(score, cav, pos, valid, num_cavs=2)
    torch.testing.assert_close(x[0, 0], torch.tensor([0.5, 1.0, 0.0, 0.5, 1.0]))
    torch.testing.assert_close(x[0, 1], torch.tensor([0.9, 0.0, 1.0, 0.0, 0.0]))


@pytest.mark.parametrize("kwargs", [
    {"ranges": ((0.0, 1.0),) * 17},
    {"ranges": ((1.0, 1.0),) * 18},
    {"num_frequencies": 0},
    {"base": 0.0},
])
def test_positional_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        PositionalConfig(**kwargs)


@pytest.mark.parametrize("kwargs", [{"channels": 0}, {"size": 0}])
def test_bev_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        BevConfig(**kwargs)
