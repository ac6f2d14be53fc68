"""One epoch of the supervised learner: episodes cut from the training sequences, windows of
the env's differentiable step, one optimiser step per window (the loss and its windows:
:mod:`learners.supervised`)."""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from tensordict import TensorDict

from learners.common import progress
from learners.supervised_config import SupervisedConfig
from trackenv.envs import functional as core
from trackenv.policy.covariance_network import CovarianceNet

__all__ = ["segments", "epoch_episodes", "packed_policy", "train_epoch"]


# ----------------------------------------------------------------------------------- episodes


def segments(lengths, length: int, rng: np.random.Generator) -> list[tuple[int, int, int]]:
    """Every sequence ``i`` (``lengths[i]`` frames) cut into pieces ``(i, start, frames)`` of
    ``length`` frames from a random offset (a shorter first piece), shuffled."""
    pieces = []
    for i, n in enumerate(int(v) for v in lengths):
        offset = int(rng.integers(0, length))
        starts = [0] + list(range(offset, n, length))[int(offset == 0):]
        ends = starts[1:] + [n]
        pieces += [(i, a, b - a) for a, b in zip(starts, ends, strict=True) if b - a > 0]
    return [pieces[i] for i in rng.permutation(len(pieces))]


def epoch_episodes(data: core.TrackData, config: SupervisedConfig, *, epoch: int
                   ) -> list[TensorDict]:
    """The episode batches of one epoch (``seq``, ``start``, ``length`` ``(B,)`` int64, ``B <=
    batch_segments``), deterministic given ``(config.seed, epoch)``."""
    rng = np.random.default_rng([config.seed, epoch])
    pieces = segments(data.length.tolist(), config.segment_frames, rng)
    out = []
    for i in range(0, len(pieces), config.batch_segments):
        seq, start, length = (torch.tensor(v, dtype=torch.int64)
                              for v in zip(*pieces[i:i + config.batch_segments], strict=True))
        out.append(TensorDict(seq=seq, start=start, length=length, batch_size=[len(seq)]))
    return out


# ----------------------------------------------------------------------------------- training


def _zero_action(obs: TensorDict) -> TensorDict:
    """The constant covariance (the policy of no network)."""
    return TensorDict(action=obs["boxes"].new_zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                      batch_size=obs.batch_size)


def packed_policy(net: CovarianceNet, blank=()):
    """The deterministic policy ``action = tanh(net(obs))`` of
    :func:`trackenv.policy.covariance_network.covariance_module` (0 at padded detections), with the
    network run on the valid detections only: per CAV ``c`` its ``N_c`` valid entries of all
    environments are packed into row ``c`` of a ``(1, C, max N_c)`` observation and the output is
    scattered back (padding is most of a ``(B, C, D)`` observation). Entries named in ``blank`` are
    zeroed."""

    def policy(obs: TensorDict) -> TensorDict:
        mask = obs["det_mask"]
        b, c, d = mask.shape
        flat = mask.transpose(0, 1).reshape(c, b * d)  # (C, B D)
        cav, col = torch.nonzero(flat, as_tuple=True)
        rank = (torch.cumsum(flat, 1) - 1)[cav, col]
        width = max(int(flat.sum(1).max()), 1)
        packed = {"det_mask": torch.zeros((1, c, width), dtype=torch.bool).index_put(
            (cav * 0, cav, rank), torch.tensor(True))}
        for key in net.config.in_keys:
            if key == "det_mask":
                continue
            v = torch.zeros_like(obs[key]) if key in blank else obs[key]
            v = v.transpose(0, 1).reshape((c, b * d) + v.shape[3:])
            packed[key] = v.new_zeros((1, c, width) + v.shape[2:]).index_put(
                (cav * 0, cav, rank), v[cav, col])
        z = net(*(packed[k] for k in net.config.in_keys))[0, cav, rank]  # (N, 10)
        out = z.new_zeros((c, b * d, core.ACTION_DIM)).index_put((cav, col), torch.tanh(z))
        action = out.reshape(c, b, d, core.ACTION_DIM).transpose(0, 1)
        return TensorDict(action=action, batch_size=obs.batch_size)

    return policy


def _descend(loss: torch.Tensor, net: CovarianceNet, optimizer: torch.optim.Optimizer,
             grad_clip: float) -> None:
    """One optimiser step on ``loss``: gradients clipped to norm ``grad_clip``."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    optimizer.step()


def _windows(policy, data: core.TrackData, episodes: TensorDict, env: core.EnvConfig,
             window: int):
    """Yield ``(loss, steps, paired)`` per window of one episode batch: the window's loss
    ``-sum r / N`` (a graph to the actions when they need gradients), its ``N`` env steps and
    whether any reward came from a pair. The state is detached after each yield."""
    state, obs = core.reset(data, episodes, config=env)
    for _ in range(math.ceil(int(episodes["length"].max()) / window)):
        total, steps, paired = None, 0, False
        for _ in range(window):
            active = state["t"] < state["length"]
            if not bool(active.any()):
                break
            state, obs, reward, _ = core.step(data, state, policy(obs)["action"], config=env)
            total = reward.sum() if total is None else total + reward.sum()
            steps += int(active.sum())
            paired = paired or bool((reward != 0).any())
        yield -total / steps, steps, paired
        state, obs = state.detach(), obs.detach()


def train_epoch(net: CovarianceNet | None, optimizer: torch.optim.Optimizer | None,
                data: core.TrackData, config: SupervisedConfig, *, epoch: int,
                env: core.EnvConfig | None = None) -> dict:
    """One pass over the training sequences ``data`` (in the env's dtype); returns
    ``{"train_loss", "updates", "env_steps", "seconds"}``: the window losses averaged over the
    windows with a pair, their number (optimiser steps when training), and their env steps.
    Deterministic given ``(config.seed, epoch)``. Without ``optimizer`` nothing is updated
    (the loss of ``net``, or of the constant covariance when ``net`` is None, same windows)."""
    env = config.env_config() if env is None else env
    batches = epoch_episodes(data, config, epoch=epoch)
    n_windows = sum(math.ceil(int(b["length"].max()) / config.window) for b in batches)
    bar = progress(range(n_windows), desc=f"epoch {epoch}", enabled=config.progress)
    it = iter(bar)
    losses, n_steps, start = [], 0, time.perf_counter()
    if net is not None:
        net.train(optimizer is not None)
    policy = _zero_action if net is None else packed_policy(net, config.blank_inputs)
    with torch.set_grad_enabled(optimizer is not None):
        for episodes in batches:
            for loss, steps, paired in _windows(policy, data, episodes, env, config.window):
                if paired:
                    if optimizer is not None and loss.requires_grad:  # else no action acted
                        _descend(loss, net, optimizer, config.grad_clip)
                    losses.append(float(loss.detach()))
                    n_steps += steps
                next(it, None)
    if hasattr(bar, "close"):
        bar.close()
    return {"train_loss": float(np.mean(losses)) if losses else float("nan"),
            "updates": len(losses), "env_steps": n_steps, "seconds": time.perf_counter() - start}
