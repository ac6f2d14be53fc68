"""Misbehaving outside actors for the safety probes (``trackenv track --policy-module
safety_actors:NAME``): each breaks the actor contract of :mod:`trackenv.policy.actors` one way."""

from __future__ import annotations

import os
import time

import torch
from tensordict import TensorDictBase

ACTION_DIM = 10


def _action(obs: TensorDictBase, value: float) -> torch.Tensor:
    return torch.full(obs["det_mask"].shape + (ACTION_DIM,), value, dtype=obs["score"].dtype)


def nan_actor():
    """Writes NaN actions: the filter's boxes and scores become NaN."""

    def act(obs):
        obs["action"] = _action(obs, float("nan"))
        return obs

    return act


def raising_actor():
    """Raises on its first call."""

    def act(obs):
        raise RuntimeError("the policy's own bug\nsecond line of its message")

    return act


def out_of_memory_actor():
    """Asks for far more memory than any machine has (torch raises at once)."""

    def act(obs):
        torch.empty(2**62, dtype=torch.uint8)
        return obs

    return act


def wrong_shape_actor():
    """Writes an action of 3 values per detection instead of 10."""

    def act(obs):
        obs["action"] = _action(obs, 0.0)[..., :3]
        return obs

    return act


def overwriting_actor():
    """Writes a valid action but replaces the observation's ``det_mask``."""

    def act(obs):
        obs["action"] = _action(obs, 0.0)
        obs["det_mask"] = torch.zeros_like(obs["det_mask"])
        return obs

    return act


def in_place_actor():
    """Writes a valid action but zeroes the observation's scores in place."""

    def act(obs):
        obs["action"] = _action(obs, 0.0)
        obs["score"].zero_()
        return obs

    return act


def sleeping_actor():
    """Writes a marker file, then sleeps in Python (a stuck Python policy)."""

    def act(obs):
        open(os.environ["TRACKENV_TEST_MARKER"], "w").close()
        time.sleep(600)
        return obs

    return act


class Loop(torch.nn.Module):
    """A TorchScript-able ``forward`` that never returns (a stuck scripted policy)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.sum()
        while bool(s > -1.0):
            s = s + 1.0
        return x


class ScriptRaises(torch.nn.Module):
    """A scripted policy that raises."""

    def forward(self, score: torch.Tensor) -> torch.Tensor:
        if bool(score.sum() >= 0):
            raise RuntimeError("scripted bug")
        return score


class ScriptWrongShape(torch.nn.Module):
    """A scripted policy returning 3 values per detection."""

    def forward(self, score: torch.Tensor) -> torch.Tensor:
        return score.unsqueeze(-1).expand(score.shape + (3,))


class ScriptOverwrites(torch.nn.Module):
    """A scripted policy returning an action and a replaced ``det_mask``."""

    def forward(self, score: torch.Tensor, det_mask: torch.Tensor) -> dict[str, torch.Tensor]:
        action = torch.zeros(score.shape + (10,))
        return {"action": action, "det_mask": torch.zeros_like(det_mask)}


class ScriptOutOfMemory(torch.nn.Module):
    """A scripted policy asking for far more memory than any machine has."""

    def forward(self, score: torch.Tensor) -> torch.Tensor:
        return torch.empty([4611686018427387904], dtype=torch.uint8)  # 2^62 bytes
