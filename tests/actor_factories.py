"""Outside actors for the ``trackenv track --policy`` / ``--policy-module`` tests (test_actors,
test_safety_code): a TorchScript module of each calling convention, one that writes a file while
it loads, and a TorchRL ``ProbabilisticActor`` factory."""

from __future__ import annotations

import warnings

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal

ACTION_DIM = 10


class DictActor(nn.Module):
    """``forward(obs: Dict[str, Tensor]) -> Tensor``: the action from the positional feature."""

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        pos = obs["pos"]
        return torch.tanh(pos[..., :10] - 0.3 * obs["score"].unsqueeze(-1))


class NamedActor(nn.Module):
    """``forward(score, det_mask) -> Dict[str, Tensor]``: observation keys by name."""

    def forward(self, score: torch.Tensor, det_mask: torch.Tensor) -> dict[str, torch.Tensor]:
        a = (score.unsqueeze(-1) - 0.5).expand(score.shape + (10,))
        return {"action": torch.where(det_mask.unsqueeze(-1), a, 0.0)}


class FileWriter(nn.Module):
    """Issue 28's probe: a TorchScript module whose ``__setstate__``, run by ``torch.jit.load``
    before anything can check the archive, creates ``path`` and writes five bytes ``b"AAAAA"``
    into it (``torch.from_file(path, shared=True)`` maps the file for writing)."""

    def __init__(self, path: str):
        super().__init__()
        self.path = path
        self.written = 0

    @torch.jit.export
    def __getstate__(self) -> tuple[str, bool]:
        return (self.path, self.training)

    @torch.jit.export
    def __setstate__(self, state: tuple[str, bool]) -> None:
        self.path = state[0]
        self.training = state[1]
        mapped = torch.from_file(self.path, shared=True, size=5, dtype=torch.uint8)
        self.written = int(mapped.fill_(65).sum())  # used, so that TorchScript keeps it

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return 0.0 * obs["score"].unsqueeze(-1).expand(-1, -1, -1, 10)


def save_script(module: nn.Module, path) -> None:
    """``torch.jit.save(torch.jit.script(module), path)`` (deprecated in torch 2.13, still
    the format a TorchScript user ships)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(module), str(path))


def tanh_normal_actor() -> ProbabilisticActor:
    """A ProbabilisticActor as examples/ppo_torchrl.py builds it: an MLP on (box, score) per
    detection, a TanhNormal with ``event_dims=3``; fresh random weights on every call."""
    head = nn.Sequential(nn.Linear(8, 16), nn.Tanh(), nn.Linear(16, 2 * ACTION_DIM),
                         NormalParamExtractor())
    features = TensorDictModule(lambda boxes, score: torch.cat([boxes, score.unsqueeze(-1)], -1),
                                in_keys=["boxes", "score"], out_keys=["feat"])
    return ProbabilisticActor(
        module=TensorDictSequential(features, TensorDictModule(head, in_keys=["feat"],
                                                              out_keys=["loc", "scale"])),
        in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "event_dims": 3})


def not_an_actor() -> int:
    """A factory returning something that cannot act."""
    return 3
