"""TorchRL transforms for :class:`trackenv.envs.torchrl_env.TrackEnv` that know the padding.

:class:`MaskedObservationNorm`: ``(x - loc) / scale`` per feature with the statistics of the real
detections only (``det_mask``, or another mask such as ``pos_valid``), padded slots 0. TorchRL's
``ObservationNorm.init_stats`` averages over every slot, padding included (55-70% of them on the
trackenv data), and its normalised padding lands around 1e5.

:class:`CompactDetectionsTransform`: the compact observation and action of
:mod:`trackenv.envs.compact` (the formulas are there): writes ``"compact" (..., K * 11)`` and
``"compact_index" (..., K)`` (the slot of each row, -1 empty) and takes ``"action" (..., K * 10)``,
mapped back to the env's ``(..., C, D, 10)`` by the inverse (detections beyond ``K`` get 0). The
inverse goes through numpy: no gradient flows through it (the env then takes its numpy path).
For a small replay buffer drop the padded keys after it (``ExcludeTransform("boxes", "pos",
"pos_valid", "bev", ...)``), keeping ``"compact_index"`` (the inverse reads it at the step).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Transform

from trackenv.envs.compact import (
    COMPACT_FEATURES,
    DEFAULT_MAX_DETECTIONS,
    compact_index,
    compact_observation,
    expand_action,
)
from trackenv.envs.env_config import ACTION_DIM

__all__ = ["MaskedObservationNorm", "masked_stats", "CompactDetectionsTransform"]

_SET_DIMS = 2  # (C, D) after the batch dimensions


def _broadcast_mask(mask: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``mask (lead..., C, D[, ...])`` expanded to ``x``'s shape (trailing dimensions added)."""
    return mask.reshape(mask.shape + (1,) * (x.dim() - mask.dim())).expand_as(x)


def masked_stats(x: torch.Tensor, mask: torch.Tensor, batch_dims: int, eps: float = 1e-6
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loc, scale)`` of the feature shape ``x.shape[batch_dims + 2:]``: the mean and the
    standard deviation (population; at least ``eps``) over the entries where ``mask`` holds
    (``mask (lead..., C, D)`` or of ``x``'s shape), over the batch and the detection slots."""
    m = _broadcast_mask(mask.bool(), x).to(torch.float64)
    dims = tuple(range(batch_dims + _SET_DIMS))
    count = m.sum(dims)
    if bool((count == 0).any()):
        raise ValueError("no real entry to take statistics over (every slot is padding)")
    x64 = x.to(torch.float64)
    mean = (x64 * m).sum(dims) / count  # mu = sum_real x / n
    var = ((x64 - mean) ** 2 * m).sum(dims) / count  # sigma^2 = sum_real (x - mu)^2 / n
    return mean, var.sqrt().clamp_min(eps)


class _ObservationTransform(Transform):
    """A transform of the observation alone: :meth:`_transformed` on every step's and reset's
    observation, and as a module's forward."""

    def _transformed(self, td: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._transformed(next_tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._transformed(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
               ) -> TensorDictBase:
        return self._transformed(tensordict_reset)


class MaskedObservationNorm(_ObservationTransform):
    """``y = (x - loc) / scale`` where ``mask_key`` holds, 0 elsewhere, for each of ``in_keys``
    (written to ``out_keys``, default in place; one ``loc`` / ``scale`` of the key's feature shape
    per key: ``(7,)`` for ``boxes``, ``()`` for ``score``). ``loc`` / ``scale``: dicts by key, or
    None and :meth:`init_stats` computes them. ``mask_key``: ``det_mask`` (default) or a mask of
    the key's own shape (``pos_valid`` for ``pos``)."""

    def __init__(self, in_keys: Sequence[str], out_keys: Sequence[str] | None = None, *,
                 mask_key: str = "det_mask", loc: dict | None = None, scale: dict | None = None,
                 eps: float = 1e-6):
        in_keys = list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(out_keys or in_keys))
        self.mask_key, self.eps = mask_key, eps
        self.loc = {k: torch.as_tensor(v) for k, v in (loc or {}).items()}
        self.scale = {k: torch.as_tensor(v) for k, v in (scale or {}).items()}

    @torch.no_grad()
    def init_stats(self, num_iter: int, *, batch_dims: int | None = None) -> None:
        """``loc`` / ``scale`` from ``num_iter`` steps of the parent env (random actions,
        ``break_when_any_done=False``): :func:`masked_stats` over real entries only."""
        td = self.parent.rollout(num_iter, break_when_any_done=False)
        self.set_stats(td, batch_dims=td.batch_dims if batch_dims is None else batch_dims)

    def set_stats(self, td: TensorDictBase, *, batch_dims: int) -> None:
        """``loc`` / ``scale`` from the observations in ``td`` (leading ``batch_dims``)."""
        for key in self.in_keys:
            self.loc[key], self.scale[key] = masked_stats(td[key], td[self.mask_key],
                                                          batch_dims, self.eps)

    def _transformed(self, td: TensorDictBase) -> TensorDictBase:
        for key, out in zip(self.in_keys, self.out_keys, strict=True):
            if key not in self.loc:
                raise RuntimeError(f"MaskedObservationNorm has no statistics of {key!r}: pass "
                                   f"loc / scale or call init_stats()")
            x = td[key]
            m = _broadcast_mask(td[self.mask_key].bool(), x)
            loc, scale = (v.to(x.dtype) for v in (self.loc[key], self.scale[key]))
            td.set(out, torch.where(m, (x - loc) / scale, 0.0))
        return td

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key, out in zip(self.in_keys, self.out_keys, strict=True):
            spec = observation_spec[key]
            observation_spec[out] = Unbounded(shape=spec.shape, dtype=spec.dtype,
                                              device=spec.device)
        return observation_spec


class CompactDetectionsTransform(_ObservationTransform):
    """The compact observation and action (module docstring; :mod:`trackenv.envs.compact`):
    ``out_key`` ``(..., K * 11)`` float32 and ``index_key`` ``(..., K)`` int64 in the
    observation, ``"action"`` ``(..., K * 10)`` for the policy."""

    def __init__(self, max_detections: int = DEFAULT_MAX_DETECTIONS, *,
                 out_key: str = "compact", index_key: str = "compact_index"):
        if isinstance(max_detections, bool) or not isinstance(max_detections, int) \
                or max_detections < 1:
            raise ValueError(f"max_detections must be an integer >= 1, got {max_detections!r}")
        super().__init__(in_keys=["boxes", "score", "det_mask", "cav"],
                         out_keys=[out_key, index_key], in_keys_inv=["action"],
                         out_keys_inv=["action"])
        self.k, self.out_key, self.index_key = max_detections, out_key, index_key
        self._slots: tuple[int, int] | None = None  # (C, D), from the action spec

    def _transformed(self, td: TensorDictBase) -> TensorDictBase:
        obs = {k: td[k].detach().cpu().numpy() for k in ("boxes", "score", "det_mask", "cav")}
        if "age" in td.keys():
            obs["age"] = td["age"].cpu().numpy()
        index = compact_index(obs["score"], obs["det_mask"], self.k)
        td.set(self.out_key, torch.from_numpy(compact_observation(obs, index)))
        td.set(self.index_key, torch.from_numpy(index))
        return td

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._slots is None:
            self._slots = tuple(tensordict["det_mask"].shape[-2:])
        action = tensordict["action"]
        full = expand_action(action.detach().cpu().numpy(),
                             tensordict[self.index_key].cpu().numpy(), *self._slots)
        tensordict.set("action", torch.from_numpy(full).to(action.dtype))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        lead = observation_spec.shape
        c, d = observation_spec["det_mask"].shape[-2:]
        observation_spec[self.out_key] = Unbounded(
            shape=lead + (self.k * len(COMPACT_FEATURES),), dtype=torch.float32)
        observation_spec[self.index_key] = Bounded(low=-1, high=c * d - 1, shape=lead + (self.k,),
                                                   dtype=torch.int64)
        return observation_spec

    def transform_action_spec(self, action_spec):
        leaf = action_spec["action"] if isinstance(action_spec, Composite) else action_spec
        self._slots = tuple(leaf.shape[-3:-1])
        compact = Bounded(low=-1.0, high=1.0, shape=leaf.shape[:-3] + (self.k * ACTION_DIM,),
                          dtype=leaf.dtype, device=leaf.device)
        if not isinstance(action_spec, Composite):
            return compact
        action_spec = action_spec.clone()
        action_spec["action"] = compact
        return action_spec
