"""Advantages of the policy-gradient learners: masked means over the scored entries and the
one-step advantage of ``detection`` credit.

Credit (``PGConfig.credit``, :mod:`learners.pg_config`; the critics: :mod:`learners.value_nets`):

| credit | reward | log-probability per | advantage | critic |
|---|---|---|---|---|
| ``frame`` | ``reward (B, T, 1)`` | frame (``C x D x 10``) | ``GAE`` | ``ValueNet`` |
| ``detection`` | ``detection_reward (B, T, C, D)`` | detection (10) | ``r - V`` | per detection |

With one scalar per frame the policy gradient of each of the ``C x D x 10`` action values is
buried under the noise of all others. ``detection`` credits each detection's action with the
error of the track it updated, right after the update (the env's ``detection_reward``, where
``detection_scored``): a one-step return (``gamma = 0``), so the advantage is the reward minus
a per-detection baseline, normalised over the scored detections of the batch; unscored
detections (births, tracks without ground truth) get advantage 0. The update's effect on later
frames is not credited.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

__all__ = ["masked_mean", "masked_standardise", "detection_advantage"]

_EPS = 1e-8


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over the entries where ``mask`` (same shape; 0 when none)."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def masked_standardise(a: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(a - mean) / std`` over the entries where ``mask`` (:func:`masked_mean`, population
    std), 0 elsewhere."""
    mean = masked_mean(a, mask)
    std = masked_mean((a - mean) ** 2, mask).sqrt()
    return torch.where(mask, (a - mean) / (std + _EPS), 0.0)


def detection_advantage(batch: TensorDictBase, value: TensorDictModule) -> None:
    """Write ``advantage`` and ``value_target`` ``(B, T, C, D, 1)`` and ``scored (B, T, C, D)``
    into ``batch`` for ``detection`` credit: ``A = (r - V(det) - mean) / std`` over the scored
    detections, 0 elsewhere; the target of ``V`` is ``r``."""
    r = batch["next", "detection_reward"]
    scored = batch["next", "detection_scored"]
    with torch.no_grad():
        v = value(batch.select(*value.in_keys).clone(False))["detection_value"].squeeze(-1)
    batch["advantage"] = masked_standardise(r - v, scored).unsqueeze(-1)
    batch["value_target"] = r.unsqueeze(-1)
    batch["scored"] = scored
