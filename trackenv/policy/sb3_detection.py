"""stable-baselines3 pieces that see detections, not padded slots (``pip install
stable-baselines3``; the ``dev`` extra has it): a feature extractor and an actor-critic policy
for the gymnasium envs' ``Dict`` observation (:mod:`trackenv.envs.gym_env`).

:class:`DetectionFeaturesExtractor` (any SB3 algorithm, ``policy_kwargs=dict(
features_extractor_class=DetectionFeaturesExtractor)``): the shared per-detection MLP of
:class:`trackenv.policy.detection_sets.DetectionEncoder` over ``(C, D, F)``, then the masked mean
and max over the real detections (``det_mask``): ``(B, 2 H)``, the same for any padding.

:class:`DetectionActorCriticPolicy` (PPO, A2C: ``PPO(DetectionActorCriticPolicy, env)``): the
actor gives each detection its own action from its embedding and the frame's pooled context,
``mean (B, C, D, 10)`` (0 at padding; the last layer starts at zero, so a fresh policy's
deterministic action is 0, the constant covariance), with one state-independent ``log_std (10,)``
shared by all detections; its Gaussian (:class:`MaskedDiagGaussianDistribution`) samples 0 at
padded slots and sums log-probabilities and entropies over real detections only, so padding
changes neither the PPO ratio nor the entropy bonus. The critic is an MLP on the masked pooling;
for per-detection credit (the env's ``detection_reward``) the policy also has one baseline per
detection (:meth:`~DetectionActorCriticPolicy.detection_values`) and the distribution each
detection's log-probability (:meth:`~MaskedDiagGaussianDistribution.log_prob_per_detection`).
``net_arch=dict(pi=[...], vf=[...])`` (a list: both): the per-detection actor's and the critic's
hidden widths (SB3's default ``[64, 64]`` each); ``features_extractor_kwargs``: the encoder's
(``hidden``, ``use_bev``).

Spaces are read, never built: nothing here imports gymnasium (the spaces come as arguments).
"""

from __future__ import annotations

import math

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.distributions import Normal

from trackenv.policy.covariance_network import ACTION_DIM
from trackenv.policy.detection_sets import (
    DetectionEncoder,
    DetectionSetConfig,
    masked_pool,
)

__all__ = ["DetectionFeaturesExtractor", "MaskedDiagGaussianDistribution",
           "DetectionActorCriticPolicy", "encoder_config"]


def encoder_config(observation_space, hidden=(64, 64), use_bev: bool = True
                   ) -> DetectionSetConfig:
    """The encoder's inputs as the observation space offers them (``C`` from ``det_mask``,
    ``age`` where present, the flattened ``bev`` crop where present and ``use_bev``)."""
    keys = set(observation_space.spaces)
    missing = {"pos", "pos_valid", "score", "cav", "det_mask"} - keys
    if missing:
        raise ValueError(f"observation space lacks {sorted(missing)} (a trackenv Dict "
                         f"observation is needed, got keys {sorted(keys)})")
    bev = observation_space["bev"].shape[2:] if use_bev and "bev" in keys else ()
    return DetectionSetConfig(num_cavs=observation_space["det_mask"].shape[0],
                              hidden=tuple(hidden), use_age="age" in keys,
                              bev_dim=math.prod(bev) if bev else 0)


class DetectionFeaturesExtractor(BaseFeaturesExtractor):
    """Per-detection MLP and masked pooling (module docstring): ``(B, 2 H)``; with
    ``per_detection`` (:class:`DetectionActorCriticPolicy`'s) ``(B, C * D * (H + 1))``, each
    detection's ``h`` and its mask flag, for heads that act per detection."""

    def __init__(self, observation_space, hidden=(64, 64), use_bev: bool = True,
                 per_detection: bool = False):
        config = encoder_config(observation_space, hidden, use_bev)
        c, d = observation_space["det_mask"].shape
        width = config.hidden[-1]
        super().__init__(observation_space, c * d * (width + 1) if per_detection else 2 * width)
        self.encoder = DetectionEncoder(config)
        self.per_detection = per_detection

    def encode(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h (B, C, D, H), mask (B, C, D) bool)`` of a (preprocessed: float) observation."""
        mask = obs["det_mask"] > 0.5
        return self.encoder(*(mask if k == "det_mask" else obs[k]
                              for k in self.encoder.in_keys)), mask

    def forward(self, obs: dict) -> torch.Tensor:
        h, mask = self.encode(obs)
        if self.per_detection:
            return torch.cat([h, mask.unsqueeze(-1).to(h.dtype)], -1).flatten(1)
        return masked_pool(h, mask)


class MaskedDiagGaussianDistribution(DiagGaussianDistribution):
    """SB3's diagonal Gaussian over the flat action ``(B, C * D * 10)`` with a mask: samples and
    the mode are 0 at padded slots, ``log_prob`` and ``entropy`` sum over real ones only."""

    def proba_distribution(self, mean_actions: torch.Tensor, log_std: torch.Tensor,
                           mask: torch.Tensor) -> MaskedDiagGaussianDistribution:
        """``mean_actions (B, A)``, ``log_std (10,)`` (shared by every detection), ``mask (B,
        A)`` bool."""
        std = log_std.exp().repeat(mean_actions.shape[-1] // log_std.numel())
        self.distribution = Normal(mean_actions, std.expand_as(mean_actions))
        self.mask = mask
        return self

    def _sum(self, value: torch.Tensor) -> torch.Tensor:
        return torch.where(self.mask, value, 0.0).sum(-1)

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        return self._sum(self.distribution.log_prob(actions))

    def log_prob_per_detection(self, actions: torch.Tensor) -> torch.Tensor:
        """``(B, C * D)``: each detection's log-probability (its 10 values), 0 at padding (for
        per-detection credit)."""
        lp = torch.where(self.mask, self.distribution.log_prob(actions), 0.0)
        return lp.reshape(lp.shape[0], -1, ACTION_DIM).sum(-1)

    def entropy(self) -> torch.Tensor:
        return self._sum(self.distribution.entropy())

    def sample(self) -> torch.Tensor:
        return torch.where(self.mask, self.distribution.rsample(), 0.0)

    def mode(self) -> torch.Tensor:
        return torch.where(self.mask, self.distribution.mean, 0.0)


def _mlp(width: int, hidden) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    return nn.Sequential(*layers), width


def _unpack(flat: torch.Tensor, slots: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, slots * (H + 1))`` -> ``(h (B, slots, H), mask (B, slots) bool)``."""
    x = flat.reshape(flat.shape[0], slots, -1)
    return x[..., :-1], x[..., -1] > 0.5


class _DetectionHeads(nn.Module):
    """The policy's ``mlp_extractor``: per-detection features ``(B, C * D * (H + 1))`` ->
    ``latent_pi (B, C * D * (P + 1))`` (each detection's ``MLP([h, pool(h)])`` and its mask) and
    ``latent_vf (B, V)`` (``MLP(pool(h))``); :meth:`detection_values` ``(B, C * D)`` (one
    baseline per detection, ``MLP([h, pool(h)])``, 0 at padding)."""

    def __init__(self, slots: int, width: int, pi, vf):
        super().__init__()
        self.slots = slots
        self.actor, pi_width = _mlp(3 * width, pi)
        self.critic, self.latent_dim_vf = _mlp(2 * width, vf)
        per_detection, per_width = _mlp(3 * width, vf)
        self.detection_critic = nn.Sequential(per_detection, nn.Linear(per_width, 1))
        self.latent_dim_pi = slots * (pi_width + 1)

    def _with_context(self, features: torch.Tensor):
        """``([h, pool(h)] (B, slots, 3 H), mask (B, slots))``."""
        h, mask = _unpack(features, self.slots)
        context = masked_pool(h.unsqueeze(1), mask.unsqueeze(1))  # (B, 2 H)
        return torch.cat([h, context.unsqueeze(1).expand(-1, self.slots, -1)], -1), mask

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        x, mask = self._with_context(features)
        z = torch.where(mask.unsqueeze(-1), self.actor(x), 0.0)
        return torch.cat([z, mask.unsqueeze(-1).to(z.dtype)], -1).flatten(1)

    def detection_values(self, features: torch.Tensor) -> torch.Tensor:
        x, mask = self._with_context(features)
        return torch.where(mask, self.detection_critic(x).squeeze(-1), 0.0)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        h, mask = _unpack(features, self.slots)
        return self.critic(masked_pool(h.unsqueeze(1), mask.unsqueeze(1)))

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)


class _PerDetectionMean(nn.Module):
    """The actor's last layer, one ``Linear(P, 10)`` for every detection, starting at zero:
    ``latent_pi`` -> ``mean (B, C * D * 10)``, 0 at padding."""

    def __init__(self, slots: int, width: int):
        super().__init__()
        self.slots = slots
        self.linear = nn.Linear(width, ACTION_DIM)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, latent_pi: torch.Tensor) -> torch.Tensor:
        z, mask = _unpack(latent_pi, self.slots)
        return torch.where(mask.unsqueeze(-1), self.linear(z), 0.0).flatten(1)


class DetectionActorCriticPolicy(ActorCriticPolicy):
    """An SB3 actor-critic acting per detection (module docstring). The action space must be
    the env's ``Box(-1, 1, (C, D, 10))`` (not ``track_actions``'s ``Dict``); gSDE is not
    supported. ``log_std_init`` (default ``log 0.3``): the initial log standard deviation."""

    def __init__(self, observation_space, action_space, lr_schedule, net_arch=None,
                 log_std_init: float = math.log(0.3), features_extractor_kwargs=None, **kwargs):
        shape = tuple(getattr(action_space, "shape", None) or ())
        cavs_slots = tuple(observation_space["det_mask"].shape)
        if shape != cavs_slots + (ACTION_DIM,):
            raise ValueError(f"action space must be Box(-1, 1, {cavs_slots + (ACTION_DIM,)}) "
                             f"(one action per detection slot), got {action_space}")
        if kwargs.get("use_sde"):
            raise ValueError("DetectionActorCriticPolicy does not support gSDE (use_sde=True)")
        fixed = {"features_extractor_class": DetectionFeaturesExtractor,
                 "share_features_extractor": True, "ortho_init": False}
        for name, value in fixed.items():  # SB3's own save / load passes them back
            if name in kwargs and kwargs.pop(name) != value:
                raise ValueError(f"DetectionActorCriticPolicy fixes {name} = {value!r}")
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch,
                         log_std_init=log_std_init, ortho_init=False,
                         features_extractor_class=DetectionFeaturesExtractor,
                         features_extractor_kwargs={**(features_extractor_kwargs or {}),
                                                    "per_detection": True},
                         share_features_extractor=True, **kwargs)

    def _build(self, lr_schedule) -> None:
        arch = self.net_arch
        pi, vf = (arch.get("pi", []), arch.get("vf", [])) if isinstance(arch, dict) else (arch,
                                                                                         arch)
        slots = math.prod(self.observation_space["det_mask"].shape)
        width = self.features_extractor.encoder.out_dim
        self.mlp_extractor = _DetectionHeads(slots, width, pi, vf)
        self.action_dist = MaskedDiagGaussianDistribution(slots * ACTION_DIM)
        self.action_net = _PerDetectionMean(slots, pi[-1] if pi else 3 * width)
        self.log_std = nn.Parameter(torch.full((ACTION_DIM,), float(self.log_std_init)))
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor
                                     ) -> MaskedDiagGaussianDistribution:
        _, mask = _unpack(latent_pi, self.mlp_extractor.slots)
        mask = mask.unsqueeze(-1).expand(-1, -1, ACTION_DIM).flatten(1)
        return self.action_dist.proba_distribution(self.action_net(latent_pi), self.log_std,
                                                   mask)

    def detection_values(self, obs) -> torch.Tensor:
        """``(B, C * D)``: the per-detection baseline of a (preprocessed) observation, 0 at
        padding (for per-detection credit: the env's ``detection_reward``; the PPO of
        ``examples/sb3_per_detection.py``)."""
        return self.mlp_extractor.detection_values(self.extract_features(obs))
