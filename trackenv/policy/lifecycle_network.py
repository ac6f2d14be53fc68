"""The track life-cycle policy: per live track, an output-score residual and terminate / confirm.

With ``EnvConfig(track_actions=True)`` the observation carries, over ``M`` padded track slots,
``track_features (..., M, F)`` (:data:`trackenv.tracker.existence_model.EXISTENCE_FEATURES`, ``F =
14``), ``track_score (..., M)`` (the output rule's current score) and ``track_mask (..., M)`` bool;
the action is ``("action", "residuals") (..., C, D, 10)`` (the covariance residuals, 0 here:
the constant covariance) and ``("action", "track") (..., M, 3)`` in ``[-1, 1]``:
``[score residual, terminate if > 0, confirm if > 0]``; zero is the default tracker.

:class:`LifecycleNet` is one MLP shared by every slot, on the standardised features
``u = (phi - mu) / sd`` and ``logit(track_score)``; it gives per slot the pre-tanh mean ``loc`` of
the score residual (scale ``exp(log_std)``, state-independent) and the logits of the two
decisions. :class:`TrackActionDistribution` is the factorised law of a slot's action:

    a_score = tanh(x), x ~ Normal(loc, scale);  a_term ~ Bernoulli(sigmoid(l_term)) in {0, 1};
    a_conf ~ Bernoulli(sigmoid(l_conf)) in {0, 1};
    log pi(a) = log N(atanh a_score) - log(1 - a_score^2) + log Bern(a_term) + log Bern(a_conf)

summed per slot (``(..., M)``; 0 at padded slots, so padding never changes a ratio). Its mode
``[tanh(loc), l_term > 0, l_conf > 0]`` is the deterministic action. The network starts as the
pass-through policy: the last layer's weights at zero, its bias ``(0, init_logit, init_logit)``
with ``init_logit < 0``, so the mode is exactly 0 (the default tracker) and a sampled
terminate / confirm has probability ``sigmoid(init_logit)``.

:class:`LifecycleActor` (a ``TensorDictModuleBase``) writes both action keys and the track
action's ``track_log_prob (..., M)``: a sample under ``InteractionType.RANDOM`` (what TorchRL
collectors set), the mode otherwise. :func:`save_lifecycle_policy` /
:func:`load_lifecycle_policy`: the policy file (``format`` :data:`CHECKPOINT_FORMAT`), read with
``torch.load(weights_only=True)``; ``trackenv track --policy FILE`` runs it
(:func:`trackenv.policy.actors.load_actor`, :func:`trackenv.policy.actors.actor_config`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, interaction_type
from torch import nn

from trackenv.config_io import from_dict, to_dict
from trackenv.envs.track_actions import TRACK_ACTION_DIM
from trackenv.policy.covariance_network import ACTION_DIM
from trackenv.policy.policy_files import build_network, load_payload
from trackenv.tracker.existence_model import EXISTENCE_FEATURES

__all__ = [
    "CHECKPOINT_FORMAT",
    "MAX_TRACK_SCORE_SCALE",
    "TRACK_ACTION_DIM",
    "OBS_KEYS",
    "LifecycleNetConfig",
    "LifecycleNet",
    "TrackActionDistribution",
    "LifecycleActor",
    "save_lifecycle_policy",
    "load_lifecycle_policy",
]

CHECKPOINT_FORMAT = "trackenv.lifecycle_policy/1"
OBS_KEYS = ("track_features", "track_score", "track_mask")
_NUM_FEATURES = len(EXISTENCE_FEATURES)
_SCORE_EPS = 1e-4  # logit(track_score) of a score clamped to [eps, 1 - eps]
# pre-tanh mean clamp when sampling (as trackenv.policy.covariance_network.MaskedTanhNormal)
_LOC_MAX = 4.0
_TANH_EPS = 1e-6
_LOG2 = math.log(2.0)
# a policy file's track_score_scale: |r| up to it moves any output score from one end to the
# other (a confidence in [0, 1], a logit of +-10); 1e300 wrote -inf scores
MAX_TRACK_SCORE_SCALE = 100.0


@dataclass(frozen=True)
class LifecycleNetConfig:
    """Sizes and the initial law of the life-cycle network."""

    hidden: tuple[int, ...] = (64, 64)
    """Widths of the shared per-slot MLP's hidden layers (tanh)."""
    init_std: float = 0.2
    """Initial ``exp(log_std)`` of the pre-tanh score residual."""
    init_logit: float = -4.0
    """Initial terminate / confirm logit (< 0: the mode passes through)."""
    score_only: bool = False
    """Only the score residual is learnt: the terminate / confirm logits stay ``init_logit``
    (the mode never terminates or confirms) and their draws are not part of ``log pi``."""

    def __post_init__(self):
        if any(isinstance(h, bool) or h < 1 for h in self.hidden):
            raise ValueError(f"LifecycleNetConfig.hidden widths must be >= 1 ({self.hidden})")
        if not (math.isfinite(self.init_std) and self.init_std > 0):
            raise ValueError(f"LifecycleNetConfig.init_std must be > 0 ({self.init_std})")
        if not (math.isfinite(self.init_logit) and self.init_logit < 0):
            raise ValueError(f"LifecycleNetConfig.init_logit must be < 0 (pass-through mode)"
                             f" ({self.init_logit})")


class LifecycleNet(nn.Module):
    """Per-slot MLP: ``(track_features (..., M, F), track_score (..., M))`` -> ``loc (..., M)``,
    ``scale (..., M)``, ``logits (..., M, 2)``. Buffers ``feature_mean``, ``feature_std``
    ``(F,)`` standardise the features (:meth:`set_standardisation`)."""

    def __init__(self, config: LifecycleNetConfig = LifecycleNetConfig()):
        super().__init__()
        self.config = config
        self.register_buffer("feature_mean", torch.zeros(_NUM_FEATURES))
        self.register_buffer("feature_std", torch.ones(_NUM_FEATURES))
        layers: list[nn.Module] = []
        width = _NUM_FEATURES + 1
        for h in config.hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        out = nn.Linear(width, TRACK_ACTION_DIM)
        nn.init.zeros_(out.weight)
        with torch.no_grad():
            out.bias.copy_(torch.tensor([0.0, config.init_logit, config.init_logit]))
        self.mlp = nn.Sequential(*layers, out)
        self.log_std = nn.Parameter(torch.tensor(math.log(config.init_std)))

    def set_standardisation(self, mean, std) -> None:
        """``u = (phi - mean) / std`` (``(F,)`` each; a zero std reads as 1)."""
        mean = torch.as_tensor(mean, dtype=torch.float32).reshape(_NUM_FEATURES)
        std = torch.as_tensor(std, dtype=torch.float32).reshape(_NUM_FEATURES)
        self.feature_mean.copy_(mean)
        self.feature_std.copy_(torch.where(std > 0, std, 1.0))

    def inputs(self, track_features: torch.Tensor, track_score: torch.Tensor) -> torch.Tensor:
        """``(..., M, F + 1)``: ``(phi - mu) / sd`` and ``logit(clamp(score, eps, 1 - eps))``
        (the score a probability: the env's, ``EnvConfig.score_transform``)."""
        phi = track_features.to(self.feature_mean.dtype)
        u = (phi - self.feature_mean) / self.feature_std
        s = track_score.to(u.dtype).clamp(_SCORE_EPS, 1.0 - _SCORE_EPS)
        return torch.cat([u, torch.logit(s).unsqueeze(-1)], -1)

    def forward(self, track_features, track_score, track_mask):
        """``(loc, scale, logits)`` per slot (padded slots read zero inputs)."""
        x = self.inputs(track_features, track_score)
        y = self.mlp(torch.where(track_mask.unsqueeze(-1), x, 0.0))
        loc, logits = y[..., 0], y[..., 1:]
        if self.config.score_only:
            logits = torch.full_like(logits, self.config.init_logit)
        return loc, torch.exp(self.log_std).expand_as(loc), logits


def track_mode(loc: torch.Tensor, logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The deterministic track action ``(..., M, 3)``: ``[tanh(loc), l_term > 0, l_conf > 0]``
    of the network's ``loc (..., M)`` and ``logits (..., M, 2)``, 0 where not ``mask``."""
    b = (logits > 0).to(loc.dtype)
    return torch.where(mask.unsqueeze(-1), torch.cat([torch.tanh(loc).unsqueeze(-1), b], -1),
                       0.0)


class TrackActionDistribution:
    """The factorised law of ``("action", "track") (..., M, 3)`` (module docstring); padded
    slots (``mask`` False) draw 0 and contribute 0 to :meth:`log_prob` and :meth:`entropy`.
    ``decisions``: whether the terminate / confirm draws are part of the law (False: they are
    always 0, see ``LifecycleNetConfig.score_only``)."""

    def __init__(self, loc, scale, logits, mask, *, decisions: bool = True):
        self.loc, self.scale, self.logits, self.mask = loc, scale, logits, mask
        self.decisions = decisions
        self.normal = torch.distributions.Normal(loc.clamp(-_LOC_MAX, _LOC_MAX), scale,
                                                 validate_args=False)

    def sample(self) -> torch.Tensor:
        """``(..., M, 3)``: ``[tanh(x), b_term, b_conf]`` (no gradient)."""
        with torch.no_grad():
            a = torch.tanh(self.normal.sample())
            b = torch.bernoulli(torch.sigmoid(self.logits))
            if not self.decisions:
                b = torch.zeros_like(b)
            return self._masked(torch.cat([a.unsqueeze(-1), b], -1))

    @property
    def mode(self) -> torch.Tensor:
        """``(..., M, 3)``: ``[tanh(loc), l_term > 0, l_conf > 0]``, 0 at padded slots."""
        return track_mode(self.loc, self.logits, self.mask)

    def log_prob_parts(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(now, terminate)`` ``(..., M)``: the log-probability of what acts on this frame's
        output only (the score residual and confirm) and of the terminate decision (which acts
        on the track's future); 0 at padded slots. Their sum is :meth:`log_prob`."""
        a = action[..., 0].to(self.loc.dtype).clamp(-1.0 + _TANH_EPS, 1.0 - _TANH_EPS)
        x = torch.atanh(a)
        # log(1 - tanh(x)^2) = 2 (log 2 - x - softplus(-2 x))
        now = self.normal.log_prob(x) - 2.0 * (_LOG2 - x - F.softplus(-2.0 * x))
        term = torch.zeros_like(now)
        if self.decisions:
            b = (action[..., 1:] > 0).to(self.logits.dtype)
            nll = F.binary_cross_entropy_with_logits(self.logits, b, reduction="none")
            term, now = -nll[..., 0], now - nll[..., 1]
        return torch.where(self.mask, now, 0.0), torch.where(self.mask, term, 0.0)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        """``(..., M)`` log-probability of each slot's action (0 at padded slots)."""
        now, term = self.log_prob_parts(action)
        return now + term

    def entropy(self) -> torch.Tensor:
        """``(..., M)``: the pre-tanh Normal's entropy plus the Bernoullis' (0 at padding)."""
        h = self.normal.entropy()
        if self.decisions:
            p = torch.sigmoid(self.logits)
            h = h + F.binary_cross_entropy_with_logits(self.logits, p, reduction="none").sum(-1)
        return torch.where(self.mask, h, 0.0)

    def _masked(self, a: torch.Tensor) -> torch.Tensor:
        return torch.where(self.mask.unsqueeze(-1), a, 0.0)


class LifecycleActor(TensorDictModuleBase):
    """The policy as a TensorDict module: observation -> ``("action", "residuals")`` (zeros of
    ``det_mask``'s shape ``+ (10,)``), ``("action", "track")`` and its
    ``track_log_prob (..., M)``. Samples under ``InteractionType.RANDOM``; the mode otherwise
    (``default_interaction_type``, used outside any ``set_interaction_type``)."""

    def __init__(self, net: LifecycleNet, *,
                 default_interaction_type: InteractionType = InteractionType.DETERMINISTIC):
        super().__init__()
        self.net = net
        self.default_interaction_type = default_interaction_type
        self.in_keys = [*OBS_KEYS, "det_mask"]
        self.out_keys = [("action", "residuals"), ("action", "track"), "track_log_prob"]

    def distribution(self, td: TensorDictBase) -> TrackActionDistribution:
        mask = td["track_mask"]
        loc, scale, logits = self.net(td["track_features"], td["track_score"], mask)
        return TrackActionDistribution(loc, scale, logits, mask,
                                       decisions=not self.net.config.score_only)

    def deterministic_action(self, obs: Mapping) -> dict[str, np.ndarray]:
        """The deterministic action of one frame's numpy observation ``obs`` (:data:`OBS_KEYS`,
        ``det_mask``), without a TensorDict or a log-probability: ``residuals`` (zeros) and
        ``track`` (:func:`track_mode`), as :meth:`forward` gives them under
        ``InteractionType.DETERMINISTIC`` (a loaded checkpoint's ``Actor.frame_action``: the
        sequence runner's inference path)."""
        score = torch.from_numpy(obs["track_score"])
        mask = torch.from_numpy(obs["track_mask"])
        with torch.inference_mode():
            loc, _, logits = self.net(torch.from_numpy(obs["track_features"]), score, mask)
            track = track_mode(loc, logits, mask).to(score.dtype).numpy()
        return {"residuals": np.zeros(obs["det_mask"].shape + (ACTION_DIM,), track.dtype),
                "track": track}

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        kind = interaction_type() or self.default_interaction_type
        dist = self.distribution(td)
        dtype = td["track_score"].dtype
        det = td["det_mask"]
        td[("action", "residuals")] = torch.zeros(det.shape + (ACTION_DIM,), dtype=dtype)
        a = dist.sample() if kind == InteractionType.RANDOM else dist.mode.detach()
        td[("action", "track")] = a.to(dtype)
        td["track_log_prob"] = dist.log_prob(a).detach()
        return td


def save_lifecycle_policy(path, net: LifecycleNet, *, extra=None) -> dict:
    """The policy file's payload (``format``, ``config``, ``state_dict`` and ``extra``, e.g.
    the tracker it was trained behind); written with ``torch.save`` to ``path`` unless None."""
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), **(extra or {})}
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        torch.save(payload, path)
    return payload


def load_lifecycle_policy(path, *, map_location: str | torch.device = "cpu") -> LifecycleActor:
    """The deterministic :class:`LifecycleActor` of a policy file; anything else (a truncated,
    empty or foreign file, a pickled object, other weights) is a one-line ``ValueError``
    naming the file."""
    what = f"{path}: not a trackenv life-cycle policy checkpoint"
    payload = load_payload(path, CHECKPOINT_FORMAT, what, map_location=map_location)
    config = from_dict(LifecycleNetConfig, payload["config"], where=f"{path}: config")
    return LifecycleActor(build_network(LifecycleNet, config, payload, what).eval())
