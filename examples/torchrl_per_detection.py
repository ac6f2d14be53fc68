"""PPO with TorchRL's own pieces and trackenv's padding-aware modules on the synthetic env,
against the constant covariance on held-out seeds.

    .venv/bin/python examples/torchrl_per_detection.py [--iterations 40] [--num-envs 16]

- the env: ``TrackEnv`` with the registered id's fixed spaces (``max_detections`` of
  :data:`trackenv.envs.SPACE_DEFAULTS`), and
  :class:`trackenv.envs.torchrl_env_transforms.MaskedObservationNorm` writing ``boxes_norm``
  (statistics over real detections only; padding stays 0);
- the actor: :func:`trackenv.policy.covariance_network.gaussian_policy` around a small
  :class:`~trackenv.policy.covariance_network.CovarianceNet` (one MLP per detection; its masked
  tanh-normal gives each real detection its log-probability, 0 at padding; the last layer
  starts at zero: the untrained mode is the constant covariance);
- the credit: each detection's own reward (``EnvConfig(detection_reward="error")``: minus the
  error of the track it updated) against a per-detection baseline,
  :class:`trackenv.policy.detection_sets.DetectionCritic` (each detection's MLP features and the
  frame's masked pooling, reading ``boxes_norm`` too): ``A_d = r_d - V_d`` standardised over the
  scored detections, ``ClipPPOLoss(reduction="none")`` on the per-detection log-probabilities
  (``gaussian_policy(per_detection=True)``), averaged over the scored detections only
  (:func:`trackenv.policy.detection_sets.masked_average`). With one reward per frame (GAE) the
  held-out AMOTA never rose above the constant's in 60 iterations (the frame-credit row of
  ``docs/ablations.md``): the gradient of each of the ``C x D x 10`` action values drowns in the
  noise of the others;
- ``Collector`` and ``ClipPPOLoss`` as in TorchRL's tutorials;
- the iteration kept: the best AMOTA on a held-out *train-split* seed (``--val-seed``; iteration 0,
  the constant covariance, is a candidate), never on the reported seeds;
- reported: AMOTA (reference protocol, :func:`trackenv.envs.torchrl_env.evaluate_policy`) of the
  kept policy's mode and of the constant covariance on the test split of each ``--test-seeds``.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from trackenv.envs import SPACE_DEFAULTS
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.features import PositionalConfig
from trackenv.envs.torchrl_env import TrackEnv, evaluate_policy
from trackenv.envs.torchrl_env_transforms import MaskedObservationNorm
from trackenv.policy.covariance_network import CovarianceNet, CovarianceNetConfig, gaussian_policy
from trackenv.policy.detection_sets import DetectionCritic, DetectionSetConfig, masked_average

MAX_DETECTIONS = SPACE_DEFAULTS["trackenv/CoopTrack-v0"]["max_detections"]


def make_agent(hidden: int = 64):
    """``(net, actor, critic)``: the covariance network, its per-detection stochastic policy and
    the per-detection baseline (reading ``boxes_norm`` too)."""
    net = CovarianceNet(CovarianceNetConfig(num_cavs=2, hidden=(hidden, hidden), init_std=0.3,
                                            positional=PositionalConfig(num_frequencies=4)))
    actor = gaussian_policy(net, per_detection=True)  # "action_log_prob" (..., C, D)
    critic_net = DetectionCritic(DetectionSetConfig(num_cavs=2, hidden=(hidden, hidden),
                                                    extra_dim=7, extra_key="boxes_norm"))
    critic = TensorDictModule(critic_net, in_keys=critic_net.in_keys,
                              out_keys=["detection_value"])
    return net, actor, critic


def zero_actor(td):
    """The constant covariance: every residual 0."""
    td["action"] = torch.zeros(td["det_mask"].shape + (10,), dtype=td["score"].dtype)
    return td


def amota(actor, transform, config, seed: int, split: str) -> float:
    """AMOTA (%) of ``actor`` (its mode) on the synthetic ``split`` of data seed ``seed``."""
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        metrics = evaluate_policy(actor, transform, split=split, data_seed=seed, config=config)
    return 100 * metrics["AMOTA"]


def detection_advantage(batch, critic) -> None:
    """``advantage = (r_d - V_d)`` standardised over the scored detections (0 elsewhere),
    ``scored``, and the critic's target ``r_d`` (a one-step return per detection)."""
    r, scored = batch["next", "detection_reward"], batch["next", "detection_scored"]
    with torch.no_grad():
        v = critic(batch.select(*critic.in_keys).clone(False))["detection_value"].squeeze(-1)
    a = r - v
    mean = masked_average(a, scored)
    std = masked_average((a - mean) ** 2, scored).sqrt()
    batch["advantage"] = torch.where(scored, (a - mean) / (std + 1e-8), 0.0).unsqueeze(-1)
    batch["target"], batch["scored"] = r, scored


def ppo_update(loss, critic, optim, batch, epochs: int, minibatches: int) -> None:
    """``epochs`` passes of shuffled minibatches: the clipped surrogate and the critic's squared
    error, each averaged over the scored detections only."""
    flat = batch.reshape(-1)
    params = list(loss.parameters()) + list(critic.parameters())
    for _ in range(epochs):
        for part in flat[torch.randperm(len(flat))].split(max(1, len(flat) // minibatches)):
            objective = masked_average(loss(part)["loss_objective"], part["scored"])
            v = critic(part.select(*critic.in_keys).clone(False))["detection_value"]
            value = masked_average((v.squeeze(-1) - part["target"]) ** 2, part["scored"])
            optim.zero_grad()
            (objective + value).backward()
            nn.utils.clip_grad_norm_(params, 1.0)
            optim.step()


def train(args, config, env, actor, critic, net):
    """PPO iterations with a held-out train-split check every ``eval_every``; returns the kept
    network weights (None: the constant covariance stayed best) and the validation curve."""
    frames = args.num_envs * args.frames_per_env
    collector = Collector(env, actor, frames_per_batch=frames,
                          total_frames=frames * args.iterations,
                          auto_register_policy_transforms=False)
    loss = ClipPPOLoss(actor, None, clip_epsilon=0.2, entropy_coeff=0.0, critic_coeff=None,
                       normalize_advantage=False, reduction="none")
    loss.set_keys(sample_log_prob="action_log_prob")
    optim = torch.optim.Adam([*net.parameters(), *critic.parameters()], lr=args.lr)
    best = amota(zero_actor, env.transform, config, args.val_seed, "train")
    curve, kept = [(0, best)], None
    print(f"iteration 0 (constant covariance): held-out train AMOTA {best:.2f}", flush=True)
    for i, batch in enumerate(collector, start=1):
        detection_advantage(batch, critic)
        ppo_update(loss, critic, optim, batch, args.epochs, args.minibatches)
        if i % args.eval_every == 0 or i == args.iterations:
            value = amota(actor, env.transform, config, args.val_seed, "train")
            curve.append((i, value))
            reward = float(batch["next", "reward"].mean())
            print(f"iteration {i}: mean reward {reward:.4f}, held-out train AMOTA {value:.2f}",
                  flush=True)
            if value > best:
                best, kept = value, copy.deepcopy(net.state_dict())
    collector.shutdown()
    return kept, curve


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--frames-per-env", type=int, default=10)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--minibatches", type=int, default=4)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val-seed", type=int, default=1, help="held-out train-split seed")
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[1000, 1001])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    config = EnvConfig(max_detections=MAX_DETECTIONS, use_bev=False, detection_reward="error")
    env = TransformedEnv(TrackEnv(batch_size=[args.num_envs], config=config, seed=args.seed),
                         MaskedObservationNorm(["boxes"], ["boxes_norm"]))
    env.transform.init_stats(20)  # over real detections only
    net, actor, critic = make_agent()
    kept, curve = train(args, config, env, actor, critic, net)
    if kept is not None:
        net.load_state_dict(kept)
    learned = actor if kept is not None else zero_actor
    rows = {s: (amota(zero_actor, env.transform, config, s, "test"),
                amota(learned, env.transform, config, s, "test")) for s in args.test_seeds}
    print(f"kept: iteration {max(curve, key=lambda c: c[1])[0]} (best held-out train AMOTA)")
    print("test seed | constant AMOTA | PPO per-detection AMOTA")
    for s, (const, ppo) in rows.items():
        print(f"{s:9d} | {const:14.2f} | {ppo:.2f}")
    mean = np.mean([r for r in rows.values()], axis=0)
    print(f"     mean | {mean[0]:14.2f} | {mean[1]:.2f}")
    return {"curve": curve, "test": rows, "constant": float(mean[0]), "learned": float(mean[1])}


if __name__ == "__main__":
    main()
