"""The learned sending policy of the multi-agent env (:mod:`trackenv.envs.send_env`): one MLP
shared by every agent and every detection (the shared policy of TorchRL's multi-agent PPO
recipe, applied per detection) giving the logit of sending it.

Per detection the inputs are :data:`SEND_FEATURES`:

    u = [score, g(receiver_gap), g(track_gap), range / RANGE_SCALE]
    g(x) = log(1 + x) / log(1 + GAP_SCALE)    (metres near 0 resolved)

(``range``: the detection's BEV distance from the receiver), ``logit = MLP(u)``, and the
agent's action is ``a_d ~ Bernoulli(sigmoid(logit_d))`` per detection,
``log pi(a) = sum_d log Bern(a_d)`` (:class:`IndependentBernoulli`; padded detections get the
logit :data:`PAD_LOGIT`, so they are never sent and add nothing to a ratio). The deterministic
policy sends where ``logit > 0``, or under a budget of ``K`` boxes its ``K`` highest logits
(:func:`numpy_policy`, ``trackenv track --send FILE [--byte-budget B]``).
:func:`save_send_policy` / :func:`load_send_policy`: the policy file (``format``
:data:`CHECKPOINT_FORMAT`), read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import distributions as D
from torch import nn
from torchrl.modules import ProbabilisticActor

from trackenv.config_io import from_dict, to_dict
from trackenv.envs.sending import enforce_budget
from trackenv.policy.policy_files import build_network, load_payload

__all__ = ["CHECKPOINT_FORMAT", "SEND_FEATURES", "OBS_KEYS", "SendNetConfig", "SendNet",
           "IndependentBernoulli", "send_actor", "numpy_policy", "save_send_policy",
           "load_send_policy"]

CHECKPOINT_FORMAT = "trackenv-send-policy-v1"
SEND_FEATURES = ("score", "receiver_gap", "track_gap", "range")
OBS_KEYS = ("score", "receiver_gap", "track_gap", "boxes", "det_mask")  # what the net reads
GAP_SCALE = 50.0  # m
RANGE_SCALE = 100.0  # m
PAD_LOGIT = -30.0


@dataclass(frozen=True)
class SendNetConfig:
    """The sending network."""

    hidden: tuple[int, ...] = (32, 32)
    """widths of the MLP's hidden layers (tanh)"""
    init_logit: float = 0.0
    """the last layer's bias at the start (0: send with probability 1/2)"""

    def __post_init__(self):
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"SendNetConfig.hidden must be widths >= 1 ({self.hidden!r})")


class SendNet(nn.Module):
    """``(score, receiver_gap, track_gap, boxes, det_mask) (..., D[, 7])`` -> the send logits
    ``(..., D)`` (:data:`PAD_LOGIT` at padding)."""

    def __init__(self, config: SendNetConfig | None = None):
        super().__init__()
        self.config = SendNetConfig() if config is None else config
        layers: list[nn.Module] = []
        width = len(SEND_FEATURES)
        for h in self.config.hidden:
            layers += [nn.Linear(width, int(h)), nn.Tanh()]
            width = int(h)
        last = nn.Linear(width, 1)
        nn.init.constant_(last.bias, self.config.init_logit)
        self.mlp = nn.Sequential(*layers, last)

    @staticmethod
    def features(score, receiver_gap, track_gap, boxes) -> torch.Tensor:
        """:data:`SEND_FEATURES` ``(..., D, 4)`` float32."""
        rng = torch.sqrt(boxes[..., 0] ** 2 + boxes[..., 2] ** 2)  # BEV (x, z) from the receiver
        scale = math.log1p(GAP_SCALE)  # g(x) = log(1 + x) / log(1 + GAP_SCALE): metres near 0
        return torch.stack([score, torch.log1p(receiver_gap) / scale,
                            torch.log1p(track_gap) / scale, rng / RANGE_SCALE], -1).float()

    def forward(self, score, receiver_gap, track_gap, boxes, det_mask) -> torch.Tensor:
        logit = self.mlp(self.features(score, receiver_gap, track_gap, boxes))[..., 0]
        return torch.where(det_mask, logit, torch.full_like(logit, PAD_LOGIT))


class IndependentBernoulli(D.Independent):
    """``prod_d Bernoulli(sigmoid(logits_d))`` over the last dimension (the detections);
    its ``mode`` (``logits > 0``) is the deterministic action."""

    def __init__(self, logits: torch.Tensor):
        super().__init__(D.Bernoulli(logits=logits), 1)

    @property
    def mode(self) -> torch.Tensor:
        return (self.base_dist.logits > 0).to(self.base_dist.logits.dtype)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode


def send_actor(net: SendNet, *, group: str = "agents") -> ProbabilisticActor:
    """The TorchRL actor of ``net`` on the multi-agent env's keys
    (:class:`trackenv.envs.multiagent_torchrl.SendEnv`): reads ``(group, "observation", k)``
    for :data:`OBS_KEYS`, writes ``(group, "logits")``, ``(group, "action")`` and ``(group,
    "action_log_prob")``."""
    module = TensorDictModule(net, in_keys=[(group, "observation", k) for k in OBS_KEYS],
                              out_keys=[(group, "logits")])
    return ProbabilisticActor(module, in_keys={"logits": (group, "logits")},
                              out_keys=[(group, "action")],
                              distribution_class=IndependentBernoulli, return_log_prob=True,
                              log_prob_key=(group, "action_log_prob"))


def numpy_policy(net: SendNet, max_boxes: int | None = None):
    """The deterministic sending policy of ``net`` on the agents' numpy observation
    (:func:`trackenv.envs.send_env.observe_agents`): send where ``logit > 0``; with a budget of
    ``max_boxes`` per agent and frame, the ``max_boxes`` detections of highest logit (the
    agent fills the budget in its own order, not the env's score order)."""
    def policy(obs: dict) -> np.ndarray:
        with torch.no_grad():
            logit = net(*(torch.as_tensor(obs[k]) for k in OBS_KEYS)).numpy()
        if max_boxes is None:
            return logit > 0
        return enforce_budget(obs["det_mask"], logit, max_boxes)
    return policy


def save_send_policy(path, net: SendNet, *, extra: dict | None = None) -> dict:
    """The policy file's payload (``format``, ``config``, ``state_dict`` and ``extra``, e.g. the
    run that chose it); written with ``torch.save`` to ``path`` unless None."""
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(net.config),
               "state_dict": net.state_dict(), **(extra or {})}
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        torch.save(payload, path)
    return payload


def load_send_policy(path) -> SendNet:
    """The :class:`SendNet` of a policy file (eval mode); anything else is a one-line
    ``ValueError`` naming the file."""
    what = f"{path}: not a trackenv sending-policy checkpoint"
    payload = load_payload(path, CHECKPOINT_FORMAT, what)
    config = from_dict(SendNetConfig, payload["config"], where=str(path))
    return build_network(SendNet, config, payload, what).eval()
