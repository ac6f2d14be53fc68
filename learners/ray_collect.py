"""The collector of the policy-gradient learners: one local collector, ``W`` local workers, or
``W`` remote env workers through TorchRL's ``RayCollector`` (:func:`make_collector`).

``PGConfig.collector`` / ``collector_workers``:

- ``local``, ``W = 1``: one ``torchrl.collectors.Collector`` on ``TrackEnv(B)`` in-process;
- ``local``, ``W > 1``: ``W`` collectors on ``TrackEnv(B / W)`` each, one after another,
  in-process;
- ``ray``, ``W >= 1``: ``torchrl.collectors.distributed.RayCollector`` running the same ``W``
  collectors as Ray actors (remote env workers).

Workers (both ``local`` with ``W > 1`` and ``ray``): worker ``w`` of a (re)start after iteration
``first - 1`` runs ``B / W`` environments seeded ``s_w = (seed * 100003 + first) * 1009 + w`` and
draws its actions from its own torch generator seeded ``s_w`` (a remote actor's process generator;
locally the worker's saved generator state, swapped in around its collection). The batch is the
``W`` worker batches stacked, ``(W, B / W, T)``, reshaped to ``(B, T)``. So one seed gives the same
batches, hence the same trained policy, whether the workers run locally or on Ray; the learner
(GAE, updates) stays in the calling process and sends the policy weights to the remote workers
before every batch. ``ray`` joins the running Ray instance, else ``ray.init()`` (``RAY_ADDRESS``
names a cluster; without it a local instance). ``local`` with one worker is the historical single
collector, whose actions share the learner's generator. Every ``TrackEnv`` here draws its
episodes with ``seeding="batch"`` (one generator for the batch; the runs' logs and shipped
checkpoints were made so; the learner reseeds it with consecutive seeds per iteration, which
gymnasium's ``seed + i`` would make overlap).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from trackenv.envs import functional as core
from trackenv.envs.torchrl_env import TrackEnv

__all__ = ["COLLECTORS", "EnvMaker", "worker_seed", "make_collector"]

COLLECTORS = ("local", "ray")
RAY_WORKER_CPUS = 1  # Ray CPUs reserved by each remote env worker


def worker_seed(seed: int, first: int, worker: int) -> int:
    """``s_w = (seed * 100003 + first) * 1009 + w``: env and action seed of worker ``w``."""
    return (seed * 100_003 + first) * 1_009 + worker


@dataclass(frozen=True)
class EnvMaker:
    """Builds one worker's ``TrackEnv`` and seeds the generator its actions are drawn from
    (picklable: Ray ships it to the remote actor, which calls it there)."""

    data: core.TrackData
    """The training sequences the episodes are drawn from."""
    config: core.EnvConfig
    """The env's configuration."""
    num_envs: int
    """Environments of this worker, ``B / W``."""
    seed: int
    """``s_w`` (:func:`worker_seed`): the episode draws and the worker's action generator."""
    threads: int = 1
    """Torch threads of the worker's process."""

    def __post_init__(self):
        if self.num_envs < 1 or self.threads < 1:
            raise ValueError(f"EnvMaker needs num_envs >= 1 and threads >= 1 "
                             f"({self.num_envs}, {self.threads})")

    def __call__(self) -> TrackEnv:
        torch.set_num_threads(self.threads)
        torch.manual_seed(self.seed)
        return TrackEnv(batch_size=[self.num_envs], data=self.data, config=self.config,
                        seed=self.seed, seeding="batch")


def _worker_kwargs(frames: int, worker: int) -> dict:
    """The keyword arguments ``RayCollector`` gives each remote ``Collector`` (the local
    workers get the same)."""
    return {"frames_per_batch": frames, "total_frames": -1, "max_frames_per_traj": -1,
            "init_random_frames": 0, "reset_at_each_iter": False, "split_trajs": False,
            "worker_idx": worker, "auto_register_policy_transforms": False}


class _LocalWorkers:
    """``W`` in-process collectors, each with its own saved torch generator state."""

    def __init__(self, makers: list[EnvMaker], actor, frames: int, iterations: int):
        self.collectors, self.states = [], []
        for w, maker in enumerate(makers):
            with torch.random.fork_rng(devices=[]):
                self.collectors.append(Collector(maker, actor, **_worker_kwargs(frames, w)))
                self.states.append(torch.get_rng_state())
        self.iterations = iterations

    def __iter__(self) -> Iterator[TensorDictBase]:
        iters = [iter(c) for c in self.collectors]
        for _ in range(self.iterations):
            parts = []
            for w, it in enumerate(iters):
                with torch.random.fork_rng(devices=[]):
                    torch.set_rng_state(self.states[w])
                    parts.append(next(it))
                    self.states[w] = torch.get_rng_state()
            yield _flatten(torch.stack(parts))

    def shutdown(self) -> None:
        for c in self.collectors:
            c.shutdown()


class _RayWorkers:
    """``RayCollector`` over the same ``W`` workers; the policy weights go out before each
    batch."""

    def __init__(self, makers: list[EnvMaker], actor, frames: int, iterations: int):
        from torchrl.collectors.distributed import RayCollector

        w = len(makers)
        self.actor = actor
        self.collector = RayCollector(
            makers, actor, collector_class=Collector, sync=True, num_collectors=w,
            frames_per_batch=frames * w, total_frames=frames * w * iterations,
            collector_kwargs=[{"auto_register_policy_transforms": False} for _ in makers],
            remote_configs={"num_cpus": RAY_WORKER_CPUS})

    def __iter__(self) -> Iterator[TensorDictBase]:
        it = iter(self.collector)
        while True:
            self.collector.update_policy_weights_(self.actor)
            try:
                batch = next(it)
            except StopIteration:
                return
            yield _flatten(batch)

    def shutdown(self) -> None:
        self.collector.shutdown()


def _flatten(batch: TensorDictBase) -> TensorDictBase:
    """``(W, B / W, T)`` -> ``(B, T)``."""
    return batch.reshape(-1, batch.shape[-1])


def make_collector(config, actor, data: core.TrackData, env_config: core.EnvConfig, *,
                   first: int, iterations: int):
    """The batches of iterations ``first .. first + iterations - 1`` of ``config`` (a
    :class:`learners.pg_config.PGConfig`): ``(collector, env)``, an iterable of ``(B,
    frames_per_env)`` batches with ``shutdown()`` (module docstring) and, for the local single
    collector, its env (the learner reseeds it before each iteration; None for the workers,
    which are seeded per (re)start)."""
    b, w = config.num_envs, config.collector_workers
    if config.collector == "local" and w == 1:
        # every iteration starts fresh episodes, the env reseeded from (seed, iteration) by the
        # learner (learners.common.reseed_iteration): a resumed run draws the same numbers
        env = TrackEnv(batch_size=[b], data=data, config=env_config, seed=config.seed,
                       seeding="batch")
        fpb = b * config.frames_per_env
        return Collector(env, actor, frames_per_batch=fpb, total_frames=fpb * max(iterations, 1),
                         auto_register_policy_transforms=False, reset_at_each_iter=True), env
    makers = [EnvMaker(data, env_config, b // w, worker_seed(config.seed, first, i),
                       threads=config.threads) for i in range(w)]
    workers = _RayWorkers if config.collector == "ray" else _LocalWorkers
    return workers(makers, actor, (b // w) * config.frames_per_env, max(iterations, 1)), None
