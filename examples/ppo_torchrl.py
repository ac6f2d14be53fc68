"""PPO on trackenv with TorchRL's own recipe (as its Pendulum tutorial): a ProbabilisticActor
with a TanhNormal, a ValueOperator, GAE and ClipPPOLoss on ``TrackEnv``.

    .venv/bin/python examples/ppo_torchrl.py [--iterations 20] [--num-envs 8]

What this env needs beyond the tutorial:

- the action is one 10-vector per padded detection slot, ``(B, C, D, 10)``: the TanhNormal takes
  ``event_dims=3`` so that a step has one log-probability (``action_log_prob (B,)``), as
  ClipPPOLoss expects (padded slots are ignored by the env; their actions only add noise);
- the critic must not depend on the padding: it pools the detections' features with a masked
  mean (``det_mask``) before its MLP;
- small tensors on 2 cores: one torch thread (``torch.set_num_threads(1)``).

After training, the deterministic policy (the TanhNormal's mode) is evaluated on the test
sequences with :func:`trackenv.envs.torchrl_env.evaluate_policy` (AMOTA as the field reports it).
``--save actor.pt`` writes the actor's ``state_dict``; ``trackenv track`` then runs it on
detection folders through the factory :func:`make_actor`::

    PYTHONPATH=examples trackenv track --policy-module ppo_torchrl:make_actor \
        --policy-weights actor.pt --detections DIR/ego DIR/1 --out OUT
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trackenv.envs.torchrl_env import TrackEnv, evaluate_policy

FEATURES = 8  # per detection: the box (7) and the score


class DetectionFeatures(nn.Module):
    """``boxes (..., C, D, 7)``, ``score (..., C, D)`` -> ``(..., C, D, 8)``."""

    def forward(self, boxes, score):
        return torch.cat([boxes, score.unsqueeze(-1)], -1)


class MaskedMeanCritic(nn.Module):
    """``V``: an MLP on the masked mean of the detections' features ``(..., C, D, 8)``."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(FEATURES, hidden), nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, feat, det_mask):
        m = det_mask.unsqueeze(-1).to(feat.dtype)
        pooled = (feat * m).sum((-3, -2)) / m.sum((-3, -2)).clamp_min(1.0)
        return self.mlp(pooled)


def make_agent(hidden: int = 64):
    """``(actor, critic)``: TorchRL modules reading the env's observation keys."""
    features = TensorDictModule(DetectionFeatures(), in_keys=["boxes", "score"], out_keys=["feat"])
    head = nn.Sequential(nn.Linear(FEATURES, hidden), nn.Tanh(), nn.Linear(hidden, 20),
                         NormalParamExtractor())
    actor = ProbabilisticActor(
        module=TensorDictSequential(features, TensorDictModule(head, in_keys=["feat"],
                                                               out_keys=["loc", "scale"])),
        in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "event_dims": 3},
        return_log_prob=True,
    )
    critic = TensorDictSequential(features, ValueOperator(MaskedMeanCritic(hidden),
                                                          in_keys=["feat", "det_mask"]))
    return actor, critic


def make_actor():
    """The actor of :func:`make_agent` (fresh weights): the ``--policy-module`` factory."""
    return make_agent()[0]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--frames-per-env", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save", default=None, metavar="FILE",
                        help="write the trained actor's state_dict (trackenv track"
                             " --policy-module ppo_torchrl:make_actor --policy-weights FILE)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    env = TrackEnv(batch_size=[args.num_envs], seed=args.seed)  # synthetic train split
    actor, critic = make_agent()
    actor(env.reset())  # initialise the lazy shapes once
    frames = args.num_envs * args.frames_per_env
    collector = Collector(env, actor, frames_per_batch=frames,
                          total_frames=frames * args.iterations,
                          auto_register_policy_transforms=False)
    advantage = GAE(gamma=0.95, lmbda=0.95, value_network=critic, average_gae=True)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    history = []
    for i, batch in enumerate(collector):
        with torch.no_grad():
            advantage(batch)
        for _ in range(4):  # PPO epochs over the batch
            parts = loss(batch.reshape(-1))
            total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
            optim.zero_grad()
            total.backward()
            nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optim.step()
        history.append(float(batch["next", "reward"].mean()))
        print(f"iteration {i + 1}: mean reward {history[-1]:.4f}")
    collector.shutdown()
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # the TanhNormal's mode
        metrics = evaluate_policy(actor, None, split="test")
    print(f"test AMOTA {100 * metrics['AMOTA']:.2f} % (reference protocol)")
    if args.save is not None:
        torch.save(actor.state_dict(), args.save)
    return {"rewards": history, "metrics": metrics}


if __name__ == "__main__":
    main()
