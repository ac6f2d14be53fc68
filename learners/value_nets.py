"""The critics of the policy-gradient learners and their loss.

Value summary (:class:`ValueNet`, ``frame`` credit): per detection ``f = (pos * pos_valid (18),
score, 1)``, masked mean over the ``C x D`` valid detections ``(B, 20)``, plus the fraction of
valid slots and ``t / time_scale`` (frames since the episode's reset); MLP -> ``state_value (B,
1)``. :class:`DetectionValueNet` (``detection`` credit): the baseline of one detection's reward
(:mod:`learners.advantages`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn

from learners.advantages import masked_mean
from trackenv.envs.features import POS_DIM, extra_dim, extra_features

__all__ = ["ValueNet", "value_module", "DetectionValueNet", "detection_value_module",
           "critic_loss"]


class ValueNet(nn.Module):
    """``V(obs)``: an MLP on the masked mean of per-detection features (module docstring).

    Inputs ``pos, pos_valid (B, C, D, 18)``, ``score, det_mask (B, C, D)``, ``t (B,)``; output
    ``(B, 1)``.
    """

    FEATURES = 18 + 2 + 2

    def __init__(self, hidden=(64, 64), *, time_scale: float = 10.0):
        super().__init__()
        self.time_scale = float(time_scale)
        layers: list[nn.Module] = []
        width = self.FEATURES
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def summary(self, pos, pos_valid, score, det_mask, t) -> torch.Tensor:
        """``(B, 22)``: masked mean of ``(pos, score, 1)``, valid fraction, ``t / time_scale``."""
        m = det_mask.unsqueeze(-1).to(pos.dtype)
        f = torch.cat([torch.where(pos_valid, pos, 0.0), score.unsqueeze(-1),
                       torch.ones_like(score).unsqueeze(-1)], -1)
        n = m.sum((-3, -2))
        mean = (f * m).sum((-3, -2)) / n.clamp_min(1.0)
        frac = n / (det_mask.shape[-1] * det_mask.shape[-2])
        tt = t.to(pos.dtype).unsqueeze(-1) / self.time_scale
        return torch.cat([mean, frac, tt], -1)

    def forward(self, pos, pos_valid, score, det_mask, t) -> torch.Tensor:
        return self.mlp(self.summary(pos, pos_valid, score, det_mask, t))


def value_module(value: ValueNet) -> TensorDictModule:
    return TensorDictModule(value, in_keys=["pos", "pos_valid", "score", "det_mask", "t"],
                            out_keys=["state_value"])


class DetectionValueNet(nn.Module):
    """``V(det)``: the baseline of one detection's reward, an MLP on its positional feature
    (``pos * pos_valid``, 18) and :func:`trackenv.envs.features.extra_features` (score, sending
    CAV, range). Inputs ``(B, C, D, ...)``; output ``detection_value (B, C, D, 1)``."""

    def __init__(self, hidden=(64, 64), *, num_cavs: int = 2):
        super().__init__()
        self.num_cavs = int(num_cavs)
        layers: list[nn.Module] = []
        width = POS_DIM + extra_dim(self.num_cavs)
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, pos, pos_valid, score, cav) -> torch.Tensor:
        f = torch.cat([torch.where(pos_valid, pos, 0.0),
                       extra_features(score, cav, pos, pos_valid, num_cavs=self.num_cavs)], -1)
        return self.mlp(f)


def detection_value_module(value: DetectionValueNet) -> TensorDictModule:
    return TensorDictModule(value, in_keys=["pos", "pos_valid", "score", "cav"],
                            out_keys=["detection_value"])


def critic_loss(value: TensorDictModule, td: TensorDictBase) -> torch.Tensor:
    """``mean (V - target)^2``: over the scored detections for ``detection`` credit (``td``
    has ``scored``), over all frames otherwise."""
    v = value(td.select(*value.in_keys).clone(False))[value.out_keys[0]]
    err = (v - td["value_target"]) ** 2
    if "scored" in td.keys():
        return masked_mean(err.squeeze(-1), td["scored"])
    return err.mean()
