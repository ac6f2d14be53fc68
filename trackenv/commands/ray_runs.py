"""Runs spread over Ray (``trackenv sweep``, ``trackenv track --ray-workers``); ``ray`` is
imported inside these functions only, never at ``import trackenv``.

:func:`ray_instance`: the Ray instance of one command. Already initialised in this process (a
caller's own instance, e.g. a test's): used and left running. ``address`` None: a local instance
sized to the machine (``os.cpu_count()`` CPUs, no dashboard), shut down afterwards. ``address``
``auto`` / ``ray://HOST:PORT`` / ``HOST:PORT``: join that cluster, shipping the ``trackenv``
package (and ``learners`` for a sweep) to its workers (``runtime_env`` ``py_modules``);
disconnected afterwards.

:func:`track_on_ray`: the sequences of a sequence map in groups of ``num_envs`` (one
:func:`trackenv.envs.rollout.run_batch` call each, as ``track_sequences`` groups them; a policy
file is loaded on each worker, :func:`trackenv.policy.actors.load_actor`), the groups
cut into ``W`` contiguous parts, one Ray task per part. Part ``k`` numbers its tracks from
``first_id``; the driver adds the track ids used by parts ``0 .. k-1`` (a batch's sequence ``b``
starts at the ids used by sequences ``0 .. b-1``, so shifting is exactly the local numbering):
the result tables equal the local run's. ``seconds``: the tasks' wall time (Ray started
beforehand) less the longest part's loading.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import SeqMapEntry, load_detection_folders
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import pad_detections
from trackenv.envs.tracking_runs import TrackingRun, communication_cost, runner_data

__all__ = ["CONNECT_TIMEOUT_S", "check_ray_address", "ray_instance", "track_part",
           "track_on_ray"]

CONNECT_TIMEOUT_S = 10.0  # a cluster address must take a TCP connection within this


def check_ray_address(address: str | None, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse a ``HOST:PORT`` / ``ray://HOST:PORT`` cluster address that does not accept a TCP
    connection within ``timeout_s`` seconds: a one-line ``ValueError`` saying what to do (Ray
    itself retries such an address for minutes). None and ``auto`` (Ray's own lookup, which
    fails at once) pass."""
    if address is None or address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"Ray address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ValueError(f"Ray address {address}: no connection to {host}:{port} within"
                         f" {timeout_s:g} s ({why}); start the cluster there (ray start --head)"
                         " or leave the address out for a local instance") from None


@contextmanager
def ray_instance(address: str | None = None, *, packages=("trackenv",),
                 connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator:
    """The ``ray`` module with an initialised instance (module docstring); ``packages``: the
    top-level packages (importable names) shipped to a joined cluster's workers; an address
    that takes no connection within ``connect_timeout_s`` is refused first
    (:func:`check_ray_address`)."""
    import importlib

    import ray

    check_ray_address(address, connect_timeout_s)
    if ray.is_initialized():
        yield ray
        return
    if address is None:
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False,
                 logging_level="warning")
    else:
        modules = [str(Path(importlib.import_module(p).__file__).parent) for p in packages]
        try:
            ray.init(address=address, logging_level="warning",
                     runtime_env={"py_modules": modules})
        except ConnectionError as exc:  # a bad address is bad input: one line, exit 2
            raise ValueError(f"--address {address}: {str(exc).splitlines()[0]}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def track_part(folders, entries, config, *, group: int, policy: str | None = None,
               trust_code: bool = False) -> dict:
    """Track ``entries`` (consecutive sequences) in groups of ``group``, ids from
    ``config.first_id``, with the outside ``policy`` file (a TorchScript archive only with
    ``trust_code``): ``tables``, ``ids_used``, ``load_seconds``, ``seconds`` and the
    boxes-only / with-covariance MB sent (``comm_mb`` times frames)."""
    actor = None
    if policy is not None:  # an outside policy file
        from trackenv.policy.actors import actor_config, load_actor  # torch, tensordict

        actor = load_actor(policy, factory=False, trust_code=trust_code)
        config = actor_config(actor, config)
    start = time.perf_counter()
    loaded = load_detection_folders([Path(f) for f in folders], list(entries))
    sequences = [(e, loaded[e.name]) for e in entries]
    padded = [runner_data(pad_detections(sequences[i:i + group]), config,
                          observed=actor is not None)
              for i in range(0, len(sequences), group)]
    load_seconds, start = time.perf_counter() - start, time.perf_counter()
    tables, used = {}, 0
    for batch in padded:
        results, n = run_batch(batch, config, id_offset=used, policy=actor)
        used += n
        tables.update({e.name: t for e, t in zip(batch.entries, results, strict=True)})
    frames = sum(e.num_frames for e in entries)
    per_seq = [t for _, t in sequences]
    return {"tables": tables, "ids_used": used, "load_seconds": load_seconds,
            "seconds": time.perf_counter() - start, "frames": frames,
            "mb": communication_cost(per_seq, frames) * frames,
            "mb_covariance": communication_cost(per_seq, frames, with_covariance=True) * frames}


def track_on_ray(folders, seqmap: list[SeqMapEntry], config, *, workers: int,
                 num_envs: int | None = None, policy: str | None = None,
                 address: str | None = None, trust_code: bool = False,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S) -> TrackingRun:
    """:func:`trackenv.envs.tracking_runs.track_sequences` (groups of ``num_envs``, one
    sequence when None) with the groups spread over ``workers`` Ray tasks (module docstring);
    every task loads the ``policy`` file itself, a TorchScript archive only with
    ``trust_code``; ``address``, ``connect_timeout_s``: :func:`ray_instance`."""
    if workers < 1:
        raise ValueError(f"--ray-workers must be >= 1 ({workers})")
    group = num_envs or 1
    n_groups = -(-len(seqmap) // group)
    cuts = [int(c) * group for c in np.linspace(0, n_groups, min(workers, n_groups) + 1)]
    parts = [seqmap[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    folders = [str(Path(f).resolve()) for f in folders]
    policy = None if policy is None else str(Path(policy).resolve())
    with ray_instance(address, connect_timeout_s=connect_timeout_s) as ray:
        start = time.perf_counter()
        task = ray.remote(track_part).options(num_cpus=1, name="trackenv-track-part")
        done = ray.get([task.remote(folders, part, config, group=group, policy=policy,
                                    trust_code=trust_code) for part in parts])
        wall = time.perf_counter() - start
    tables, offset = {}, 0
    for out in done:  # part k's ids come after those of parts 0 .. k-1 (unless per sequence)
        tables.update({n: dataclasses.replace(t, track_id=t.track_id + offset)
                       for n, t in out["tables"].items()})
        offset += 0 if config.sequence_ids else out["ids_used"]
    frames = sum(out["frames"] for out in done)
    return TrackingRun(
        tables={e.name: tables[e.name] for e in seqmap}, frames=frames,
        seconds=wall - max(out["load_seconds"] for out in done),
        load_seconds=max(out["load_seconds"] for out in done),
        comm_mb=sum(out["mb"] for out in done) / max(frames, 1),
        comm_mb_covariance=sum(out["mb_covariance"] for out in done) / max(frames, 1))
