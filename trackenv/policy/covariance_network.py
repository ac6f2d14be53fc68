"""The covariance network: per-detection observation -> 10 covariance residuals.

The network reads the env's observation entries (shapes with any leading batch ``(...)``, then
``C`` CAVs and ``D`` padded detections):

| key | shape | dtype | used when |
|---|---|---|---|
| ``"pos"`` | ``(..., C, D, 18)`` | float | ``use_positional`` (as ``18 x 256``), ``use_extra`` |
| ``"pos_valid"`` | ``(..., C, D, 18)`` | bool | always (invalid values encode to zeros) |
| ``"score"`` | ``(..., C, D)`` | float | ``use_extra`` |
| ``"cav"`` | ``(..., C, D)`` | int64 | ``use_extra`` (one-hot) |
| ``"det_mask"`` | ``(..., C, D)`` | bool | always (padded entries give 0) |
| ``"bev"`` | ``(..., C, D, ch, h, w)`` | float | ``use_bev`` |
| ``"age"`` | ``(..., C, D)`` | int64 | ``use_age`` (frames since capture over a V2V link) |

and writes ``"action" (..., C, D, 10)`` in ``[-1, 1]``: ``action = tanh(z)`` with ``z`` the
network's head output, 0 at padded detections. The env turns it into the residual ``s = action_scale
* action`` and the variances ``d`` by its ``action_map``
(:class:`trackenv.envs.env_config.EnvConfig`, :func:`trackenv.kalman.diagonal_from_residuals`). The
head's last layer starts at zero, so an untrained network gives ``action = 0``: the constant
covariance of the ``dmstrack`` preset. A checkpoint records the action map its network acts through
(:func:`checkpoint_actions`; one without it, as every shipped checkpoint, acts through DMSTrack's).

For reinforcement learning :func:`gaussian_policy` wraps the same network into a
:class:`tensordict.nn.ProbabilisticTensorDictSequential` (what ``torchrl``'s ``ProbabilisticActor``
is, and what its losses take): ``loc = z``, a state-independent ``scale = exp(log_std)``, and a
masked tanh-normal (or normal) over the valid detections that writes ``"action"`` and
``"action_log_prob" (...)`` (summed over CAVs, detections and the 10 values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.distributions as D
import torch.nn.functional as F
from tensordict.nn import (
    InteractionType,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
)
from torch import nn

from trackenv import kalman
from trackenv.config_io import from_dict, to_dict
from trackenv.envs.env_config import MAX_ACTION_SCALE, EnvConfig
from trackenv.envs.features import (
    POS_DIM,
    POS_GLOBAL,
    BevConfig,
    PositionalConfig,
    extra_dim,
    extra_features,
    sinusoidal_encoding,
)
from trackenv.policy.frame_batches import covariance_actions
from trackenv.policy.policy_files import build_network, check_scale, load_payload

__all__ = [
    "ACTION_DIM",
    "CovarianceNetConfig",
    "CovarianceNet",
    "MaskedNormal",
    "MaskedTanhNormal",
    "covariance_module",
    "gaussian_policy",
    "save_policy",
    "load_policy",
    "checkpoint_actions",
    "LEGACY_ACTION_MAP",
    "stored_actions",
]

ACTION_DIM = 10
_GLOBAL_ONLY = torch.zeros(POS_DIM, dtype=torch.bool)
_GLOBAL_ONLY[POS_GLOBAL] = True
CHECKPOINT_FORMAT = "trackenv.covariance_net/1"
# the action map of a checkpoint that records none: written before the map was recorded (the
# shipped checkpoints), trained behind DMSTrack's map
LEGACY_ACTION_MAP = "dmstrack"
_LOG2 = math.log(2.0)
_SCALAR = torch.Size()
_AGE_DIM, _AGE_SCALE = 2, 10.0  # age features (age / 10, age > 0)


@dataclass(frozen=True)
class CovarianceNetConfig:
    """Sizes and inputs of the covariance network.

    ``hidden``: widths of the MLP's hidden layers (ReLU). ``shared``: one network for all CAVs (the
    released DMSTrack code) or one per CAV (the paper). ``bev_channels``: width of the BEV branch
    (Conv3x3 + ReLU twice, global average pool); ``bev`` gives the crops' channels and size.
    ``init_std``: initial ``scale`` of :func:`gaussian_policy`. ``cav_blind``: the network sees
    nothing that names the sending CAV (the positional feature's receiver-frame part ``f_global``
    only, and of the extra features only the score; BEV maps are not allowed), so every CAV's
    detection at the same place and score gets the same covariance. ``use_age``: the network also
    sees each detection's age over a V2V link (``age / 10`` and ``age > 0``; the env's ``age``
    observation, :mod:`trackenv.data.v2v_link`)."""

    num_cavs: int = 2
    use_positional: bool = True
    use_extra: bool = True
    use_bev: bool = False
    hidden: tuple[int, ...] = (256, 128)
    shared: bool = True
    bev_channels: int = 32
    init_std: float = 0.3
    positional: PositionalConfig = field(default_factory=PositionalConfig)
    bev: BevConfig = field(default_factory=BevConfig)
    cav_blind: bool = False
    use_age: bool = False

    def __post_init__(self):
        if self.num_cavs < 1:
            raise ValueError(f"num_cavs must be >= 1, got {self.num_cavs}")
        if not (self.use_positional or self.use_extra or self.use_bev):
            raise ValueError("at least one of use_positional, use_extra, use_bev must be True")
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden widths must be >= 1, got {self.hidden}")
        if self.bev_channels < 1:
            raise ValueError(f"bev_channels must be >= 1, got {self.bev_channels}")
        if not self.init_std > 0:
            raise ValueError(f"init_std must be > 0, got {self.init_std}")
        if self.cav_blind and self.use_bev:
            raise ValueError("cav_blind excludes use_bev (a CAV's BEV crop shows its own view)")

    @property
    def in_keys(self) -> list[str]:
        """Observation keys the network reads, in its ``forward`` order."""
        keys = ["pos", "pos_valid", "score", "cav", "det_mask"]
        return keys + ["bev"] * self.use_bev + ["age"] * self.use_age

    @property
    def vector_dim(self) -> int:
        """Width of the per-detection vector before the BEV branch."""
        n = 0
        if self.use_positional:
            n += POS_DIM * self.positional.encoding_dim
        if self.use_extra:
            n += 1 if self.cav_blind else extra_dim(self.num_cavs)
        return n + _AGE_DIM * self.use_age


class _Head(nn.Module):
    """One network: optional BEV branch, then the MLP; the last layer starts at zero."""

    def __init__(self, config: CovarianceNetConfig):
        super().__init__()
        width = config.vector_dim
        if config.use_bev:
            c = config.bev_channels
            self.bev = nn.Sequential(
                nn.Conv2d(config.bev.channels, c, 3, padding=1), nn.ReLU(),
                nn.Conv2d(c, c, 3, padding=1), nn.ReLU(),
                nn.AdaptiveAvgPool2d(1), nn.Flatten(),
            )
            width += c
        else:
            self.bev = None
        layers: list[nn.Module] = []
        for h in config.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        out = nn.Linear(width, ACTION_DIM)
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
        self.mlp = nn.Sequential(*layers, out)

    def forward(self, vec: torch.Tensor, bev: torch.Tensor | None) -> torch.Tensor:
        """``vec (N, F)``, ``bev (N, ch, h, w)`` or None -> ``z (N, 10)``."""
        if self.bev is not None:
            vec = torch.cat([vec, self.bev(bev)], dim=-1) if vec.shape[-1] else self.bev(bev)
        return self.mlp(vec)


class CovarianceNet(nn.Module):
    """The covariance network; ``forward`` returns the head output ``z (..., C, D, 10)``.

    ``log_std (10,)`` is the state-independent log scale used by :func:`gaussian_policy`.
    """

    def __init__(self, config: CovarianceNetConfig = CovarianceNetConfig()):
        super().__init__()
        self.config = config
        n_heads = 1 if config.shared else config.num_cavs
        self.heads = nn.ModuleList(_Head(config) for _ in range(n_heads))
        self.log_std = nn.Parameter(torch.full((ACTION_DIM,), math.log(config.init_std)))

    def detection_features(self, pos, pos_valid, score, cav, age=None) -> torch.Tensor:
        """The head's input ``(..., F)`` of each detection, from its own entries only
        (``pos``, ``pos_valid`` ``(..., 18)``, ``score``, ``cav``, ``age`` ``(...)``; ``age``
        None: 0, data without a link)."""
        cfg = self.config
        parts = []
        if cfg.use_age:  # (age / 10, age > 0); no age (no link): every detection fresh
            a = pos.new_zeros(pos.shape[:-1]) if age is None else age.to(pos.dtype)
            parts.append(torch.stack([a / _AGE_SCALE, (a > 0).to(pos.dtype)], -1))
        if cfg.use_positional:
            if cfg.cav_blind:  # f_local and f_l2g read as unknown, for every CAV
                pos_valid = pos_valid & _GLOBAL_ONLY.to(pos_valid.device)
            enc = sinusoidal_encoding(pos, pos_valid, config=cfg.positional)
            parts.append(enc.flatten(-2))
        if cfg.use_extra and cfg.cav_blind:
            parts.append(score.unsqueeze(-1).to(pos.dtype))
        elif cfg.use_extra:
            parts.append(extra_features(score, cav, pos, pos_valid, num_cavs=cfg.num_cavs))
        if not parts:
            return pos.new_zeros(pos.shape[:-1] + (0,))
        return torch.cat(parts, dim=-1)

    def forward(self, pos, pos_valid, score, cav, det_mask, *rest) -> torch.Tensor:
        """Inputs in :attr:`CovarianceNetConfig.in_keys` order (``bev`` if ``use_bev``, then
        ``age`` if ``use_age``; absent or None: 0, data without a link), shapes in the module
        docstring; ``z (..., C, D, 10)``, 0 where not ``det_mask``."""
        cfg = self.config
        bev = rest[0] if cfg.use_bev and rest else None
        age = rest[int(cfg.use_bev)] if cfg.use_age and len(rest) > int(cfg.use_bev) else None
        c, d = det_mask.shape[-2:]
        if c != cfg.num_cavs and not cfg.shared:
            raise ValueError(f"observation has {c} CAVs, the per-CAV network {cfg.num_cavs}")
        if cfg.use_bev and bev is None:
            raise ValueError("use_bev is True but no 'bev' observation was given")
        vec = self.detection_features(pos, pos_valid, score, cav, age)
        lead = det_mask.shape[:-2]
        if cfg.shared:
            flat_bev = bev.reshape((-1,) + bev.shape[-3:]) if cfg.use_bev else None
            z = self.heads[0](vec.reshape(-1, vec.shape[-1]), flat_bev).reshape(lead + (c, d, -1))
        else:
            outs = []
            for k, head in enumerate(self.heads):
                v_k = vec[..., k, :, :]
                b_k = bev[..., k, :, :, :, :].flatten(0, -4) if cfg.use_bev else None
                outs.append(head(v_k.reshape(-1, v_k.shape[-1]), b_k).reshape(lead + (d, -1)))
            z = torch.stack(outs, dim=-3)
        return torch.where(det_mask.unsqueeze(-1), z, 0.0)


class _Action(nn.Module):
    """``action = tanh(z)`` (0 at padded detections)."""

    def __init__(self, net: CovarianceNet):
        super().__init__()
        self.net = net

    def forward(self, *inputs) -> torch.Tensor:
        return torch.tanh(self.net(*inputs))


class _LocScale(nn.Module):
    """``loc = z``, ``scale = exp(log_std)`` broadcast to ``loc``."""

    def __init__(self, net: CovarianceNet):
        super().__init__()
        self.net = net

    def forward(self, *inputs) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(*inputs)
        return loc, torch.exp(self.net.log_std).expand_as(loc)


class CovarianceModule(TensorDictModule):
    """:func:`covariance_module`'s policy; the sequence runner
    (:func:`trackenv.envs.rollout.run_batch`) asks it for every frame's action at once."""

    def planned_actions(self, data, sequences, widths):
        """:func:`trackenv.policy.frame_batches.covariance_actions` of its network; None for a
        network that reads BEV maps (frame by frame, from each frame's observation)."""
        if self.module.net.config.use_bev:
            return None
        return covariance_actions(self.module.net, data, sequences, widths)


def covariance_module(net: CovarianceNet, *, out_key: str = "action") -> CovarianceModule:
    """The deterministic policy: observation keys -> ``out_key`` ``(..., C, D, 10)`` in [-1, 1]."""
    return CovarianceModule(_Action(net), in_keys=net.config.in_keys, out_keys=[out_key])


class _MaskedBase(D.Distribution):
    """A factorised distribution over ``(..., C, D, 10)`` whose padded detections do not count.

    ``event_dims = 3`` (default): ``batch_shape`` is ``loc.shape[:-3]``, ``event_shape``
    ``(C, D, 10)``, one log-probability per frame. ``event_dims = 1``: ``event_shape`` ``(10,)``,
    one log-probability per detection ``(..., C, D)`` (0 at padding), for learners that credit
    each detection with its own reward. ``log_prob`` sums over the valid detections only, so
    padding never changes log-probability ratios.
    """

    arg_constraints: dict = {}
    has_rsample = True
    EVENT_DIMS = (1, 3)

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, mask: torch.Tensor, *,
                 event_dims: int = 3):
        if event_dims not in self.EVENT_DIMS:
            raise ValueError(f"event_dims must be one of {self.EVENT_DIMS}, got {event_dims!r}")
        self.base = D.Normal(loc, scale, validate_args=False)
        self.mask = torch.broadcast_to(mask.unsqueeze(-1), loc.shape)
        self.event_dims = event_dims
        super().__init__(loc.shape[:-event_dims], loc.shape[-event_dims:], validate_args=False)

    def _sum(self, value: torch.Tensor) -> torch.Tensor:
        return torch.where(self.mask, value, 0.0).sum(tuple(range(-self.event_dims, 0)))


class MaskedNormal(_MaskedBase):
    """Normal per value; samples are 0 at padded detections (the env clamps to [-1, 1])."""

    def rsample(self, sample_shape=_SCALAR) -> torch.Tensor:
        return torch.where(self.mask, self.base.rsample(sample_shape), 0.0)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        return self._sum(self.base.log_prob(value))

    def entropy(self) -> torch.Tensor:
        return self._sum(self.base.entropy())

    @property
    def mode(self) -> torch.Tensor:
        return torch.where(self.mask, self.base.loc, 0.0)

    @property
    def mean(self) -> torch.Tensor:
        return self.mode

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode


class MaskedTanhNormal(_MaskedBase):
    """``action = tanh(u)``, ``u ~ Normal(loc, scale)`` per value; 0 at padded detections.

    ``log p(a) = log N(u) - log(1 - tanh(u)^2)`` with
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))``.
    """

    EPS = 1e-6
    LOC_MAX = 4.0  # tanh(4) = 0.99933: the pre-tanh mean is clamped here when sampling

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, mask: torch.Tensor, *,
                 event_dims: int = 3):
        """The Normal's mean is ``clamp(loc, -LOC_MAX, LOC_MAX)``: beyond it ``tanh`` rounds
        to +-1 within a few standard deviations, ``atanh`` of the action no longer recovers the
        draw and log-probability ratios blow up. The mode stays ``tanh(loc)`` (the network's
        deterministic action)."""
        super().__init__(loc.clamp(-self.LOC_MAX, self.LOC_MAX), scale, mask,
                         event_dims=event_dims)
        self.loc = loc

    @staticmethod
    def _log_det(u: torch.Tensor) -> torch.Tensor:
        return 2.0 * (_LOG2 - u - F.softplus(-2.0 * u))

    def rsample_and_log_prob(self, sample_shape=_SCALAR):
        """The log-probability is :meth:`log_prob` of the returned action, not of the draw
        ``u``: where ``tanh(u)`` rounds to +-1 (a saturated mean) the clamped ``atanh`` differs
        from ``u``, and a stored log-probability the loss cannot recompute would make every
        PPO ratio ``exp(log p_new(a) - log p_old(a))`` explode at unchanged parameters."""
        a = torch.where(self.mask, torch.tanh(self.base.rsample(sample_shape)), 0.0)
        return a, self.log_prob(a)

    def rsample(self, sample_shape=_SCALAR) -> torch.Tensor:
        return self.rsample_and_log_prob(sample_shape)[0]

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        u = torch.atanh(value.clamp(-1.0 + self.EPS, 1.0 - self.EPS))
        return self._sum(self.base.log_prob(u) - self._log_det(u))

    @property
    def mode(self) -> torch.Tensor:
        return torch.where(self.mask, torch.tanh(self.loc), 0.0)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode


_DISTRIBUTIONS = {"tanh_normal": MaskedTanhNormal, "normal": MaskedNormal}


def gaussian_policy(
    net: CovarianceNet,
    *,
    distribution: str = "tanh_normal",
    default_interaction_type: InteractionType = InteractionType.DETERMINISTIC,
    per_detection: bool = False,
) -> ProbabilisticTensorDictSequential:
    """A stochastic policy around ``net`` for RL (torchrl losses take it as the actor).

    Writes ``"loc"``, ``"scale"``, ``"action" (..., C, D, 10)`` and ``"action_log_prob" (...)``
    (``(..., C, D)`` with ``per_detection``: one log-probability per detection).
    ``distribution``: ``"tanh_normal"`` (actions in (-1, 1)) or ``"normal"``. The deterministic
    action (``InteractionType.DETERMINISTIC``, the default as in ``ProbabilisticActor``; collectors
    switch to ``RANDOM``) is the mode, equal to :func:`covariance_module`'s output for
    ``tanh_normal``.
    """
    if distribution not in _DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {sorted(_DISTRIBUTIONS)}, got "
                         f"{distribution!r}")
    params = TensorDictModule(_LocScale(net), in_keys=net.config.in_keys,
                              out_keys=["loc", "scale"])
    prob = ProbabilisticTensorDictModule(
        in_keys={"loc": "loc", "scale": "scale", "mask": "det_mask"},
        out_keys=["action"],
        distribution_class=_DISTRIBUTIONS[distribution],
        distribution_kwargs={"event_dims": 1 if per_detection else 3},
        return_log_prob=True,
        log_prob_key="action_log_prob",
        default_interaction_type=default_interaction_type,
    )
    return ProbabilisticTensorDictSequential(params, prob)


def save_policy(path, net: CovarianceNet, *, action_map: str = EnvConfig.action_map) -> None:
    """Write ``net``'s config and ``state_dict`` to one file (``torch.save``) with the
    ``action_map`` it acts through (default: the env's)."""
    if action_map not in kalman.RESIDUAL_MAPS:
        raise ValueError(f"action_map must be one of {kalman.RESIDUAL_MAPS}, got {action_map!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), "action_map": action_map}
    torch.save(payload, path)


def checkpoint_actions(payload: dict, where: str = "checkpoint") -> dict:
    """The env settings a network checkpoint's actions go through, as
    :class:`~trackenv.envs.env_config.EnvConfig` fields: ``action_map`` (recorded; a payload
    without it is :data:`LEGACY_ACTION_MAP`) and ``action_scale`` where it records one
    (:func:`~trackenv.policy.policy_files.check_scale`). A map outside
    :data:`trackenv.kalman.RESIDUAL_MAPS` or a bad scale is a ``ValueError`` naming ``where``."""
    action_map = payload.get("action_map", LEGACY_ACTION_MAP)
    if action_map not in kalman.RESIDUAL_MAPS:
        raise ValueError(f"{where}: action_map must be one of {kalman.RESIDUAL_MAPS}, got "
                         f"{action_map!r}")
    out = {"action_map": action_map}
    if payload.get("action_scale") is not None:
        out["action_scale"] = check_scale(where, "action_scale", payload["action_scale"],
                                          MAX_ACTION_SCALE)
    return out


def load_policy(path, *, map_location: str | torch.device = "cpu") -> CovarianceNet:
    """Rebuild the network written by :func:`save_policy`; anything else (a truncated, empty or
    foreign file, a pickled object, weights of another architecture) is a one-line
    ``ValueError`` naming the file."""
    what = f"{path}: not a trackenv covariance-network checkpoint"
    payload = load_payload(path, CHECKPOINT_FORMAT, what, map_location=map_location)
    config = from_dict(CovarianceNetConfig, payload["config"], where=f"{path}: config")
    return build_network(CovarianceNet, config, payload, what)


def stored_actions(path) -> dict:
    """:func:`checkpoint_actions` of the covariance-network file ``path`` (a broken or foreign
    file: the one-line ``ValueError`` of :func:`load_policy`)."""
    what = f"{path}: not a trackenv covariance-network checkpoint"
    return checkpoint_actions(load_payload(path, CHECKPOINT_FORMAT, what), str(path))
