"""The supervised learner's ``nll`` loss: the covariance fitted to labelled detections directly.

Each training detection paired with ground truth
(:func:`trackenv.envs.supervision.detection_errors`: the package's one greedy matcher, BEV centre
distance below ``gate``) has an error ``e (10,)``: its box minus the ground truth's (7, yaw
orientation-corrected) and the object's true displacement to the next frame (the error of a new
track's zero velocity). The network's diagonal ``d`` of ``s = action_scale * tanh(z)`` by the run's
action map (clamped; :func:`trackenv.envs.supervision.detection_variances` of the run's tracker,
e.g. DMSTrack's ``d = (sqrt(diag(P0_def)) + s)^2``), is fitted by the Gaussian negative
log-likelihood ``0.5 sum_i (log d_i + e_i^2 / d_i)``, minimised at ``d = E[e^2 | features]``. The
features are the env's observation of the detection's frame
(:func:`trackenv.envs.functional.observe`).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from tensordict import TensorDict

from learners.sets import EvalSet
from trackenv.envs import functional as core
from trackenv.envs.supervision import BOX_DIM, detection_errors, detection_variances
from trackenv.policy.covariance_network import CovarianceNet

__all__ = ["detection_pool", "nll_epoch", "freeze_velocity"]


def _frames(data: core.TrackData, i: int, env: core.EnvConfig) -> TensorDict:
    """The env's observation of every frame of sequence ``i`` at once, batch ``[T]``."""
    n = int(data.length[i])
    one = torch.ones(n, dtype=torch.int64)
    state = TensorDict(seq=one * i, start=torch.arange(n), t=one * 0, length=one, batch_size=[n])
    return core.observe(data, state, config=env)


def detection_pool(es: EvalSet, env: core.EnvConfig, *, gate: float) -> dict:
    """All paired detections of ``es`` per CAV: ``{key: [tensor (N_c, ...)] per CAV}`` with the
    network's observation keys (``pos``, ``pos_valid``, ``score``, ``bev`` if observed) and
    ``err (N_c, 10)``."""
    data = es.data.to(env.torch_dtype)
    n_c = data.num_cavs
    parts: dict[str, list[list[torch.Tensor]]] = {}
    for i, entry in enumerate(data.entries):
        obs = _frames(data, i, env)
        err, ok = detection_errors(obs["boxes"].numpy(), obs["det_mask"].numpy(),
                                   es.labels[entry.name], gate=gate, first=entry.first)
        ok = torch.from_numpy(ok)
        fields = {k: obs[k] for k in ("pos", "pos_valid", "score", "bev") if k in obs.keys()}
        fields["err"] = torch.from_numpy(err).to(env.torch_dtype)
        for k, v in fields.items():
            per_cav = parts.setdefault(k, [[] for _ in range(n_c)])
            for c in range(n_c):
                per_cav[c].append(v[:, c][ok[:, c]])
    return {k: [torch.cat(v[c]) for c in range(n_c)] for k, v in parts.items()}


def freeze_velocity(net: CovarianceNet) -> None:
    """Keep the velocity outputs (7..9) of every head at their initial 0 (``P0``'s velocity part
    stays the default): their rows of the last layer get no gradient (Adam then never moves them,
    weight decay of 0 is 0)."""
    for head in net.heads:
        last = head.mlp[-1]
        keep = torch.ones_like(last.bias)
        keep[BOX_DIM:] = 0.0
        last.weight.register_hook(lambda g, k=keep: g * k.unsqueeze(-1))
        last.bias.register_hook(lambda g, k=keep: g * k)


def _minibatch(pool: dict, idx: list[torch.Tensor], blank) -> dict:
    """Observation ``(1, C, width)`` of the pool entries ``idx[c]`` of each CAV (``width`` the
    smallest count, so every row is full)."""
    n_c = len(idx)
    width = min(len(i) for i in idx)
    obs = {k: torch.stack([pool[k][c][idx[c][:width]] for c in range(n_c)]).unsqueeze(0)
           for k in pool}
    obs["cav"] = torch.arange(n_c).view(1, n_c, 1).expand(1, n_c, width)
    obs["det_mask"] = torch.ones((1, n_c, width), dtype=torch.bool)
    for key in blank:
        obs[key] = torch.zeros_like(obs[key])
    return obs


def nll_epoch(net: CovarianceNet, optimizer: torch.optim.Optimizer | None, pool: dict, config, *,
              epoch: int, env: core.EnvConfig) -> dict:
    """One pass of the Gaussian NLL (mean over detections) over the pool, minibatches of
    ``config.nll_batch`` detections per CAV; ``{"train_loss", "updates", "pairs", "seconds"}``.
    Deterministic given ``(config.seed, epoch)``; without ``optimizer`` nothing is updated."""
    rng = np.random.default_rng([config.seed, epoch])
    tracker = env.tracker_config()
    sizes = [len(e) for e in pool["err"]]
    perms = [torch.from_numpy(rng.permutation(n)) for n in sizes]
    n_steps = max(math.ceil(n / config.nll_batch) for n in sizes)
    losses, start = [], time.perf_counter()
    net.train(optimizer is not None)
    for step in range(n_steps):
        idx = [p[(step * config.nll_batch) % max(len(p), 1):][:config.nll_batch] for p in perms]
        if min(len(i) for i in idx) == 0:
            continue
        obs = _minibatch(pool, idx, config.blank_inputs)
        with torch.set_grad_enabled(optimizer is not None):
            z = net(*(obs[k] for k in net.config.in_keys))
            d = detection_variances(config.action_scale * torch.tanh(z), tracker,
                                    action_map=env.action_map)
            e = obs["err"]
            loss = 0.5 * (torch.log(d) + e * e / d).sum(-1).mean()  # Gaussian NLL
            if optimizer is not None:
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), config.grad_clip)
                optimizer.step()
        losses.append(float(loss.detach()))
    return {"train_loss": float(np.mean(losses)), "updates": len(losses), "pairs": int(sum(sizes)),
            "seconds": time.perf_counter() - start}
