"""PPO on the TorchRL ``TrackEnv``: the covariance network as a Gaussian policy.

``B = num_envs`` environments run side by side (``torchrl.collectors.Collector``); each batch of
``B x frames_per_env`` frames gets ``torchrl.objectives.value.GAE`` advantages from the value
network (:class:`learners.value_nets.ValueNet`), then ``epochs`` passes of shuffled minibatches of
``torchrl.objectives.ClipPPOLoss`` (log-probabilities under ``"action_log_prob"``, advantages
normalised per minibatch, squared-error critic). With ``credit: detection`` the ratio, the
advantage and the clipped surrogate are per detection (``reduction="none"``, then averaged over
the scored detections; the critic is the per-detection baseline, trained here). Held-out AMOTA
every ``eval_every`` iterations picks the shipped policy (see :mod:`learners.pg_common`).

Usage::

    python -m learners.ppo --config configs/ppo_synthetic.yaml [--resume]
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss

from learners.pg_common import PGConfig, critic_loss, main, masked_mean

__all__ = ["PPOUpdate", "ppo_loss"]


def ppo_loss(actor, value, config: PGConfig) -> ClipPPOLoss:
    """The clipped surrogate ``min(r A, clip(r, 1 - eps, 1 + eps) A)``, ``r = exp(log pi -
    log pi_old)``, plus ``critic_coef (V - V_target)^2`` (and the entropy bonus when
    ``entropy_coef > 0``). ``detection`` credit: the unreduced per-detection surrogate, no
    critic (:class:`PPOUpdate` reduces and adds it)."""
    entropy = config.entropy_coef > 0
    common = {"clip_epsilon": config.clip_epsilon, "entropy_bonus": entropy,
              "entropy_coeff": config.entropy_coef if entropy else None}
    if config.credit == "detection":
        loss = ClipPPOLoss(actor, None, critic_coeff=None, normalize_advantage=False,
                           reduction="none", **common)
        loss.set_keys(sample_log_prob="action_log_prob")
    else:
        loss = ClipPPOLoss(actor, value, critic_coeff=config.critic_coef, loss_critic_type="l2",
                           normalize_advantage=True, **common)
        loss.set_keys(sample_log_prob="action_log_prob", value="state_value")
    return loss


class PPOUpdate:
    """``epochs`` passes of minibatch ClipPPOLoss steps over one collected batch."""

    def __init__(self):
        self.loss: ClipPPOLoss | None = None

    def __call__(self, batch: TensorDictBase, *, actor, value, net, optimizer,
                 config: PGConfig) -> dict:
        if self.loss is None:
            self.loss = ppo_loss(actor, value, config)
        flat = batch.reshape(-1)
        n = flat.shape[0]
        gen = torch.Generator().manual_seed(int(config.seed))
        objective, critic, kl, clipped = [], [], [], []
        params = list(net.parameters()) + list(value.parameters())
        for _ in range(config.epochs):
            perm = torch.randperm(n, generator=gen)
            for lo in range(0, n, config.minibatch):
                mb = flat[perm[lo:lo + config.minibatch]]
                out = self.loss(mb)
                if config.credit == "detection":
                    scored = mb["scored"]
                    out["loss_objective"] = masked_mean(out["loss_objective"], scored)
                    out["loss_critic"] = config.critic_coef * critic_loss(value, mb)
                    if "loss_entropy" in out.keys():
                        out["loss_entropy"] = masked_mean(out["loss_entropy"], mb["det_mask"])
                total = out["loss_objective"] + out["loss_critic"]
                if "loss_entropy" in out.keys():
                    total = total + out["loss_entropy"]
                optimizer.zero_grad(set_to_none=True)
                total.backward()
                torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
                optimizer.step()
                objective.append(float(out["loss_objective"].detach()))
                critic.append(float(out["loss_critic"].detach()))
                kl.append(float(out.get("kl_approx", torch.tensor(float("nan")))))
                clipped.append(float(out.get("clip_fraction", torch.tensor(float("nan")))))
        return {"loss_objective": float(np.mean(objective)), "loss_critic": float(np.mean(critic)),
                "kl_approx": float(np.mean(kl)), "clip_fraction": float(np.mean(clipped))}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], PPOUpdate(), "ppo"))
