"""Networks over the detection set: a shared per-detection MLP and masked pooling, so that the
padding of the env's observation (55-70% of its slots) never changes an output.

Inputs are the env's observation entries with any leading batch ``(...)``, ``C`` CAVs and ``D``
padded detection slots (``det_mask (..., C, D)`` True at real detections). Each detection's input
vector (:func:`detection_vector`, ``F`` values) is

| part | width | from |
|---|---|---|
| ``pos * pos_valid`` | 18 | DMSTrack's positional feature, normalised to ``[-pi, pi]`` |
| ``pos_valid`` | 18 | which of those values are known (1 / 0) |
| extra features | ``3 + C`` | score, one-hot CAV, sender range, its validity (``extra_features``) |
| age | 2 | ``age / 10``, ``age > 0`` (with ``use_age``: frames since capture over a V2V link) |
| BEV map | ``ch * S * S`` | the detection's BEV crop, flattened (with ``bev_dim > 0``) |
| extra input | ``extra_dim`` | one more per-detection entry (e.g. a normalised ``boxes``) |

:class:`DetectionEncoder` maps it to ``h (..., C, D, H)`` with one MLP shared by every detection,
0 at padding; :func:`masked_pool` reduces a set to ``(..., 2 H)``: the mean and the max over the
real detections only (0 for a frame without any). :class:`PooledCritic` is a value network on
that pooling (TorchRL: ``TensorDictModule(critic, in_keys=critic.in_keys,
out_keys=["state_value"])``); :class:`DetectionCritic` a per-detection baseline ``(..., C, D,
1)`` from each detection's ``h`` and the pooled context (for per-detection credit: the env's
``detection_reward``); :func:`masked_average` reduces a per-detection loss over the real (or
scored) detections. Padding invariance: permuting the padded slots or adding more leaves every
output unchanged (tests/test_policy_detection_sets.py).

The per-detection actor of TorchRL is :func:`trackenv.policy.covariance_network.gaussian_policy`
(its :class:`~trackenv.policy.covariance_network.MaskedTanhNormal` / ``MaskedNormal`` sum
log-probabilities and entropies over real detections only); stable-baselines3's feature
extractor and policy are in :mod:`trackenv.policy.sb3_detection`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from trackenv.envs.features import POS_DIM, extra_dim, extra_features

__all__ = ["DetectionSetConfig", "detection_vector", "masked_mean", "masked_max", "masked_pool",
           "masked_average", "DetectionEncoder", "PooledCritic", "DetectionCritic"]

_AGE_SCALE = 10.0  # age features (age / 10, age > 0), as the covariance network's
_SET_DIMS = (-3, -2)  # (C, D) of (..., C, D, H)


@dataclass(frozen=True)
class DetectionSetConfig:
    """Inputs and sizes of :class:`DetectionEncoder` and :class:`PooledCritic`.

    ``num_cavs``: ``C`` (the one-hot width). ``hidden``: widths of the shared per-detection MLP
    (ReLU after each; ``H = hidden[-1]``). ``use_age``: read ``age`` (frames since capture).
    ``bev_dim``: width of the flattened BEV crop read from ``bev`` (0: none). ``extra_dim``:
    width of one more per-detection input read from ``extra_key`` (0: none). ``value_hidden``:
    the critic's MLP after the pooling."""

    num_cavs: int = 2
    hidden: tuple[int, ...] = (64, 64)
    use_age: bool = False
    bev_dim: int = 0
    extra_dim: int = 0
    extra_key: str = "boxes_norm"
    value_hidden: tuple[int, ...] = (64,)

    def __post_init__(self):
        if self.num_cavs < 1:
            raise ValueError(f"num_cavs must be >= 1, got {self.num_cavs}")
        if not (self.hidden and self.value_hidden) or any(h < 1 for h in
                                                          self.hidden + self.value_hidden):
            raise ValueError(f"hidden and value_hidden must be non-empty with widths >= 1, got "
                             f"{self.hidden}, {self.value_hidden}")
        for name in ("bev_dim", "extra_dim"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def in_keys(self) -> list[str]:
        """Observation keys read, in ``forward`` order."""
        keys = ["pos", "pos_valid", "score", "cav", "det_mask"]
        return (keys + ["age"] * self.use_age + ["bev"] * (self.bev_dim > 0)
                + [self.extra_key] * (self.extra_dim > 0))

    @property
    def input_dim(self) -> int:
        """``F``, the width of :func:`detection_vector`."""
        return (2 * POS_DIM + extra_dim(self.num_cavs) + 2 * self.use_age + self.bev_dim
                + self.extra_dim)


def detection_vector(pos, pos_valid, score, cav, *, num_cavs: int, age=None, bev=None,
                     extra=None) -> torch.Tensor:
    """Each detection's input ``(..., C, D, F)`` (module docstring's table; ``age (..., C, D)``,
    ``bev (..., C, D, ch, S, S)`` and ``extra (..., C, D, k)`` where given), in ``pos``'s float
    dtype."""
    dtype = pos.dtype
    valid = pos_valid.to(dtype)
    parts = [pos * valid, valid, extra_features(score.to(dtype), cav, pos, pos_valid.bool(),
                                                num_cavs=num_cavs)]
    if age is not None:  # (age / 10, age > 0)
        a = age.to(dtype)
        parts.append(torch.stack([a / _AGE_SCALE, (a > 0).to(dtype)], -1))
    if bev is not None:
        parts.append(bev.to(dtype).flatten(-3))
    if extra is not None:
        parts.append(extra.to(dtype).reshape(score.shape + (-1,)))
    return torch.cat(parts, -1)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x (..., C, D, H)`` averaged over the real detections ``mask (..., C, D)`` ->
    ``(..., H)`` (0 where there is none)."""
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(_SET_DIMS) / m.sum(_SET_DIMS).clamp_min(1.0)


def masked_max(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The largest value over the real detections ``(..., H)`` (0 where there is none)."""
    m = mask.unsqueeze(-1)
    top = torch.where(m, x, torch.finfo(x.dtype).min).amax(_SET_DIMS)
    return torch.where(m.any(-2).any(-2), top, 0.0)


def masked_pool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``[masked_mean, masked_max]`` ``(..., 2 H)``: a set's summary that padding cannot
    change."""
    return torch.cat([masked_mean(x, mask), masked_max(x, mask)], -1)


def masked_average(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean of ``x`` over the entries where ``mask`` holds (``x (..., C, D)`` or ``(..., C,
    D, 1)``, ``mask (..., C, D)``; 0 when none): a per-detection loss reduced without the
    padding."""
    x = x.reshape(mask.shape)
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def _mlp(width: int, hidden: tuple[int, ...], *, last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, h in enumerate(hidden):
        layers.append(nn.Linear(width, h))
        if last_activation or i < len(hidden) - 1:
            layers.append(nn.ReLU())
        width = h
    return nn.Sequential(*layers)


class DetectionEncoder(nn.Module):
    """``h = MLP(detection_vector) (..., C, D, H)``, one MLP for every detection, 0 at padding.

    ``forward(pos, pos_valid, score, cav, det_mask, *rest)`` takes :attr:`in_keys` in order
    (``rest``: ``age``, ``bev``, the extra input, as configured)."""

    def __init__(self, config: DetectionSetConfig = DetectionSetConfig()):
        super().__init__()
        self.config = config
        self.mlp = _mlp(config.input_dim, config.hidden, last_activation=True)

    @property
    def in_keys(self) -> list[str]:
        return self.config.in_keys

    @property
    def out_dim(self) -> int:
        return self.config.hidden[-1]

    def forward(self, pos, pos_valid, score, cav, det_mask, *rest) -> torch.Tensor:
        cfg, rest = self.config, list(rest)
        age = rest.pop(0) if cfg.use_age else None
        bev = rest.pop(0) if cfg.bev_dim else None
        extra = rest.pop(0) if cfg.extra_dim else None
        x = detection_vector(pos, pos_valid, score, cav, num_cavs=cfg.num_cavs, age=age,
                             bev=bev, extra=extra)
        h = self.mlp(x)
        return torch.where(det_mask.bool().unsqueeze(-1), h, 0.0)


class _EncodedCritic(nn.Module):
    """A :class:`DetectionEncoder` and a value head on ``width`` of its embeddings side by side
    (``in_keys``: the encoder's)."""

    def __init__(self, config: DetectionSetConfig, width: int):
        super().__init__()
        self.encoder = DetectionEncoder(config)
        hidden = config.value_hidden
        self.head = nn.Sequential(_mlp(width * self.encoder.out_dim, hidden,
                                       last_activation=True), nn.Linear(hidden[-1], 1))

    @property
    def in_keys(self) -> list[str]:
        return self.encoder.in_keys


class PooledCritic(_EncodedCritic):
    """``V = MLP(masked_pool(DetectionEncoder(obs))) (..., 1)``: a value that padding cannot
    change (same ``forward`` arguments as :class:`DetectionEncoder`)."""

    def __init__(self, config: DetectionSetConfig = DetectionSetConfig()):
        super().__init__(config, 2)  # masked_pool: mean and max

    def forward(self, *inputs) -> torch.Tensor:
        mask = inputs[4].bool()  # det_mask
        return self.head(masked_pool(self.encoder(*inputs), mask))


class DetectionCritic(_EncodedCritic):
    """``V_d = MLP([h_d, masked_pool(h)]) (..., C, D, 1)``: one baseline per detection from its
    own embedding and the frame's pooled context, 0 at padding (same ``forward`` arguments as
    :class:`DetectionEncoder`; TorchRL: ``out_keys=["detection_value"]``)."""

    def __init__(self, config: DetectionSetConfig = DetectionSetConfig()):
        super().__init__(config, 3)  # h_d and the pooled context

    def forward(self, *inputs) -> torch.Tensor:
        mask = inputs[4].bool()  # det_mask
        h = self.encoder(*inputs)
        context = masked_pool(h, mask)[..., None, None, :].expand(h.shape[:-1] + (-1,))
        v = self.head(torch.cat([h, context], -1))
        return torch.where(mask.unsqueeze(-1), v, 0.0)
