"""REINFORCE with a value baseline on the TorchRL ``TrackEnv``.

The collector and value network are those of :mod:`learners.ppo` (:mod:`learners.pg_common`);
the advantage is the Monte-Carlo return minus the baseline, ``A_t = G_t - V(s_t)`` with
``G_t = sum_k gamma^k r_{t+k}`` (``GAE`` with ``lambda = 1``, bootstrapped at the batch's end),
normalised over the batch. One gradient step per batch:
``L = -mean(log pi(a_t | s_t) A_t) + critic_coef mean((V(s_t) - G_t)^2)``. With
``credit: detection`` both means run over the scored detections, ``a_t`` one detection's action
and ``A_t`` its one-step advantage (:func:`learners.advantages.detection_advantage`).

Usage::

    python -m learners.reinforce --config configs/reinforce_synthetic.yaml [--resume]
"""

from __future__ import annotations

import sys

import torch
from tensordict import TensorDictBase

from learners.pg_common import PGConfig, critic_loss, main, masked_mean

__all__ = ["reinforce_update"]

_EPS = 1e-8


def reinforce_update(batch: TensorDictBase, *, actor, value, net, optimizer,
                     config: PGConfig) -> dict:
    """One policy-gradient step on ``batch`` (``(B, T)``, with ``advantage`` and
    ``value_target`` from GAE)."""
    flat = batch.reshape(-1)
    log_p = actor.get_dist(flat.clone(False)).log_prob(flat["action"])
    if config.credit == "detection":  # advantages already normalised over the scored ones
        loss_pi = -masked_mean(log_p * flat["advantage"].squeeze(-1), flat["scored"])
    else:
        adv = flat["advantage"].reshape(-1)
        adv = (adv - adv.mean()) / (adv.std() + _EPS)
        loss_pi = -(log_p.reshape(-1) * adv).mean()
    loss_v = critic_loss(value, flat)  # (V - G)^2
    total = loss_pi + config.critic_coef * loss_v
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(list(net.parameters()) + list(value.parameters()),
                                   config.grad_clip)
    optimizer.step()
    return {"loss_objective": float(loss_pi.detach()), "loss_critic": float(loss_v.detach())}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], reinforce_update, "reinforce"))
