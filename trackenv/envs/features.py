"""Per-detection input features of the covariance network.

Everything is batched over any leading shape ``(...)`` (in the env: ``(B, C, D)``, with ``C`` CAVs
and ``D`` padded detections per CAV). Boxes are in the tracker's internal order
``(x, y, z, ry, l, w, h)``, KITTI camera style as in the data files: ``(x, z)`` is the ground
plane, ``y`` is vertical (pointing down), ``ry`` the yaw about ``y``.

Positional feature (DMSTrack paper, 18 values, index table):

| index | name | frame |
|---|---|---|
| 0..7 | ``f_global = (x, y, z, a, l, w, h, r)`` | receiver (ego) frame |
| 8..12 | ``f_local = (x, y, z, a, r)`` | sending CAV's frame |
| 13..17 | ``f_l2g = (tx, ty, tz, yaw, r_t)`` | the CAV-to-receiver transform |

``r = sqrt(x^2 + z^2)`` is the ground-plane range (the paper's ``sqrt(x^2 + y^2)`` in LiDAR axes,
where ``y`` is not vertical). A CAV pose is ``(tx, ty, tz, yaw)`` as in the data
(``trackenv.data.synthetic``; heading ``(cos ry, sin ry)`` in the ``(x, z)`` plane): a point
``(x, y, z)`` of the CAV's frame is ``(c x - s z + tx, y + ty, s x + c z + tz)`` in the
receiver's frame and a yaw ``a`` is ``a + yaw``.

Each value is clamped to its configured range ``[lo, hi]`` and mapped linearly to
``[-pi, pi]``; angles are wrapped to ``[-pi, pi)`` first. Values that cannot be known are marked
invalid by a boolean mask of the same shape and set to 0: on the V2V4Real files there are no CAV
poses, so for every CAV other than the ego ``f_local`` and ``f_l2g`` (indices 8..17) are invalid;
the ego's pose is the identity and is always known. The sinusoidal encoding of an invalid value is
all zeros (a valid value never encodes to all zeros, since ``sin^2 + cos^2 = 1``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "POS_DIM",
    "POS_GLOBAL",
    "POS_LOCAL",
    "POS_L2G",
    "PositionalConfig",
    "BevConfig",
    "wrap_angle",
    "to_local",
    "positional_feature",
    "pose_validity",
    "sinusoidal_encoding",
    "extra_features",
    "extra_dim",
]

POS_DIM = 18
POS_GLOBAL = slice(0, 8)
POS_LOCAL = slice(8, 13)
POS_L2G = slice(13, 18)
SENDER_RANGE_INDEX = 12  # r of f_local: ground range from the sending CAV

_XYZ = ((-100.0, 100.0), (-10.0, 10.0), (-100.0, 100.0))
_ANGLE = ((-math.pi, math.pi),)
_LWH = ((0.0, 10.0), (0.0, 5.0), (0.0, 5.0))
_RANGE = ((0.0, 150.0),)
_DEFAULT_RANGES = _XYZ + _ANGLE + _LWH + _RANGE + _XYZ + _ANGLE + _RANGE + _XYZ + _ANGLE + _RANGE


@dataclass(frozen=True)
class PositionalConfig:
    """Ranges of the 18 positional values and the encoding's frequencies.

    ``ranges[k] = (lo, hi)`` maps value ``k`` (index table in the module docstring) to
    ``-pi + 2 pi (clamp(v, lo, hi) - lo) / (hi - lo)``. The encoding of a normalised value ``v``
    is ``sin(v / base^(i / num_frequencies))`` for ``i = 0..num_frequencies-1``, then the cosines,
    ``2 num_frequencies`` numbers (256 by default).
    """

    ranges: tuple[tuple[float, ...], ...] = _DEFAULT_RANGES
    num_frequencies: int = 128
    base: float = 2.0

    def __post_init__(self):
        if len(self.ranges) != POS_DIM:
            raise ValueError(f"ranges must have {POS_DIM} (lo, hi) pairs, got {len(self.ranges)}")
        for k, pair in enumerate(self.ranges):
            if not (len(pair) == 2 and all(map(math.isfinite, pair)) and pair[1] > pair[0]):
                raise ValueError(f"ranges[{k}] must be finite (lo, hi) with hi > lo, got {pair}")
        if self.num_frequencies < 1:
            raise ValueError(f"num_frequencies must be >= 1, got {self.num_frequencies}")
        if not self.base > 0:
            raise ValueError(f"base must be > 0, got {self.base}")

    @property
    def encoding_dim(self) -> int:
        """Numbers per encoded value (``2 num_frequencies``)."""
        return 2 * self.num_frequencies


@dataclass(frozen=True)
class BevConfig:
    """Shape of the per-detection BEV maps ``(channels, size, size)``.

    The synthetic data carries one map per detection (``trackenv.data.synthetic``: 2 channels,
    ``8 x 8`` cells over ``bev_extent`` metres centred on the detection, rows along ``x``); the
    V2V4Real files carry none.
    """

    channels: int = 2
    size: int = 8

    def __post_init__(self):
        if self.channels < 1:
            raise ValueError(f"channels must be >= 1, got {self.channels}")
        if self.size < 1:
            raise ValueError(f"size must be >= 1, got {self.size}")


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to ``[-pi, pi)``: ``a - 2 pi floor((a + pi) / 2 pi)``."""
    return a - 2.0 * math.pi * torch.floor((a + math.pi) / (2.0 * math.pi))


def to_local(boxes: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Box centres and yaws in a CAV's frame.

    ``boxes (..., 7)`` internal order in the receiver's frame; ``pose (..., 4)`` ``(tx, ty, tz,
    yaw)`` broadcastable to ``boxes[..., :4]``. Returns ``(..., 4)``: ``(x, y, z, a)``, the
    inverse of the pose map: ``x_l = c dx + s dz``, ``z_l = -s dx + c dz`` with ``d = p - t``,
    ``a_l = wrap(a - yaw)``.
    """
    dx = boxes[..., 0] - pose[..., 0]
    dy = boxes[..., 1] - pose[..., 1]
    dz = boxes[..., 2] - pose[..., 2]
    c, s = torch.cos(pose[..., 3]), torch.sin(pose[..., 3])
    # (x_l, z_l) = Rot(-yaw) (dx, dz), Rot(a) = [[c, -s], [s, c]] in the (x, z) plane
    x_l = c * dx + s * dz
    z_l = -s * dx + c * dz
    a_l = wrap_angle(boxes[..., 3] - pose[..., 3])
    return torch.stack(torch.broadcast_tensors(x_l, dy, z_l, a_l), dim=-1)


def pose_validity(pose_valid: torch.Tensor) -> torch.Tensor:
    """The 18-value validity mask from a per-detection pose flag ``(...) -> (..., 18)``.

    ``f_global`` is always valid; ``f_local`` and ``f_l2g`` are valid where the pose is known.
    """
    known = pose_valid.to(torch.bool).unsqueeze(-1)
    glob = torch.ones(known.shape[:-1] + (8,), dtype=torch.bool, device=known.device)
    rest = known.expand(known.shape[:-1] + (POS_DIM - 8,))
    return torch.cat([glob, rest], dim=-1)


def positional_feature(
    boxes: torch.Tensor,
    pose: torch.Tensor,
    pose_valid: torch.Tensor,
    *,
    config: PositionalConfig = PositionalConfig(),
) -> tuple[torch.Tensor, torch.Tensor]:
    """The 18 normalised positional values and their validity.

    Args:
        boxes: ``(..., 7)`` detections in the receiver's frame, internal order.
        pose: ``(..., 4)`` the sending CAV's pose ``(tx, ty, tz, yaw)`` in the receiver's frame,
            broadcastable to ``boxes[..., :4]`` (e.g. ``(B, C, 1, 4)``); ignored where invalid.
        pose_valid: ``(...)`` bool, broadcastable to ``boxes[..., 0]``: whether the pose is known.
        config: value ranges.

    Returns:
        ``pos (..., 18)`` in ``[-pi, pi]`` (0 where invalid) and ``valid (..., 18)`` bool.
    """
    shape = boxes.shape[:-1]
    pose_valid = torch.broadcast_to(pose_valid.to(torch.bool), shape)
    pose = torch.where(pose_valid.unsqueeze(-1), pose.to(boxes.dtype), 0.0)  # (..., 4)
    tx, ty, tz, yaw = pose.unbind(-1)
    x, y, z, a, length, width, height = boxes.unbind(-1)
    x_l, y_l, z_l, a_l = to_local(boxes, pose).unbind(-1)
    angles = wrap_angle(torch.stack(torch.broadcast_tensors(a, yaw), dim=-1))
    # r = sqrt(x^2 + z^2) in the receiver's frame, the CAV's frame, and of the transform
    sq = torch.stack(torch.broadcast_tensors(x * x + z * z, x_l * x_l + z_l * z_l,
                                             tx * tx + tz * tz), dim=-1)
    ranges = torch.sqrt(sq)
    columns = (x, y, z, angles[..., 0], length, width, height, ranges[..., 0],
               x_l, y_l, z_l, a_l, ranges[..., 1],
               tx, ty, tz, angles[..., 1], ranges[..., 2])
    raw = torch.stack(torch.broadcast_tensors(*columns), dim=-1)
    lo, span = _bounds(config, raw.dtype, raw.device)
    # v_n = -pi + 2 pi (clamp(v, lo, hi) - lo) / (hi - lo)
    pos = -math.pi + 2.0 * math.pi * ((raw - lo) / span).clamp(0.0, 1.0)
    pos = pos.clamp(-math.pi, math.pi)  # rounding stays inside [-pi, pi] in the tensor's dtype
    valid = pose_validity(pose_valid)
    return torch.where(valid, pos, 0.0), valid


@functools.lru_cache(maxsize=16)
def _bounds(config: PositionalConfig, dtype: torch.dtype, device: torch.device):
    """``lo (18,)`` and ``hi - lo (18,)`` of the configured ranges (ordinary tensors even when
    first asked for under inference mode, e.g. by the sequence runner: they are cached)."""
    with torch.inference_mode(False):
        lo = torch.tensor([r[0] for r in config.ranges], dtype=dtype, device=device)
        hi = torch.tensor([r[1] for r in config.ranges], dtype=dtype, device=device)
        return lo, hi - lo


def sinusoidal_encoding(
    pos: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    config: PositionalConfig = PositionalConfig(),
) -> torch.Tensor:
    """Encode normalised values ``(..., n) -> (..., n, 2 F)`` (``F = config.num_frequencies``).

    ``enc[..., k, i] = sin(v_k / base^(i / F))``, ``enc[..., k, F + i] = cos(v_k / base^(i / F))``;
    rows of invalid values (``valid`` False) are zero.
    """
    i = torch.arange(config.num_frequencies, device=pos.device, dtype=pos.dtype)
    inv_freq = config.base ** (-i / config.num_frequencies)  # 1 / base^(i / F)
    angle = pos.unsqueeze(-1) * inv_freq
    enc = torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
    if valid is None:
        return enc
    return enc * valid.unsqueeze(-1).to(enc.dtype)


def extra_dim(num_cavs: int) -> int:
    """Width of :func:`extra_features`: score, CAV one-hot, sender range and its validity."""
    return 3 + num_cavs


def extra_features(
    score: torch.Tensor,
    cav: torch.Tensor,
    pos: torch.Tensor,
    valid: torch.Tensor,
    *,
    num_cavs: int,
) -> torch.Tensor:
    """Per-detection inputs the paper did not use, ``(..., 3 + num_cavs)``.

    Columns: the detection score; the one-hot of the sending CAV ``cav (...)`` (0 = ego);
    the ground range to the sending CAV in ``[-1, 1]`` (``pos[..., 12] / pi``) and whether it is
    known (1/0). On V2V4Real only the ego's range to itself is known.
    """
    one_hot = F.one_hot(cav.long(), num_cavs).to(score.dtype)
    sender = valid[..., SENDER_RANGE_INDEX].to(score.dtype)
    rng = pos[..., SENDER_RANGE_INDEX].to(score.dtype) / math.pi * sender
    return torch.cat([score.unsqueeze(-1), one_hot, rng.unsqueeze(-1), sender.unsqueeze(-1)], -1)
