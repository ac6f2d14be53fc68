"""Whole sequences through the multi-agent env's frame step (:mod:`trackenv.envs.send_env`)
with a sending policy: the receiver's result tables and what was sent (:class:`SendRun`;
``trackenv track --send``, the sending benchmarks, the MAPPO learner's evaluation).

The loop is :func:`trackenv.envs.rollout.run_batch`'s with the agents' decision before each
frame's transition: the policy sees :func:`~trackenv.envs.send_env.observe_agents` of the
state, :func:`~trackenv.envs.send_env.send_transition` tracks the frame. No reward is computed.
Ids run on across the sequences as in :func:`trackenv.envs.rollout.rollout_tracks`; the results
do not depend on the batching.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from trackenv.data.v2v4real import TrackTable
from trackenv.envs.env_config import EnvConfig, single_threaded
from trackenv.envs.send_env import (
    SendData,
    initial_send_state,
    observe_agents,
    push_feedback,
    send_transition,
)
from trackenv.envs.sending import BOX_BYTES, SendConfig, SendPolicy
from trackenv.envs.track_tables import emitted_rows, id_offsets, sequence_tables

__all__ = ["SendRun", "run_sending"]


@dataclass(frozen=True)
class SendRun:
    """Result of :func:`run_sending`."""

    tables: dict[str, TrackTable]
    """the receiver's output tracks per sequence name"""
    frames: int
    """sequence frames tracked"""
    requested: int
    """boxes the agents asked to send"""
    sent: int
    """boxes sent (within the budget)"""
    dropped: int
    """boxes asked for but cut by the budget"""
    ids_used: int = 0
    """track ids created"""

    @property
    def bytes_per_frame(self) -> float:
        """Mean bytes sent per frame by all agents together (7 float32 per box)."""
        return self.sent * BOX_BYTES / max(self.frames, 1)


def _run_group(sd: SendData, policy: SendPolicy, seqs: np.ndarray, config: EnvConfig,
               send_config: SendConfig, id_offset: int, progress) -> tuple[list, int, dict]:
    """One batch of whole sequences: ``(tables, ids created, counts)``."""
    lengths = sd.captured.length.numpy()[seqs]
    state = initial_send_state(sd, {"seq": seqs, "start": np.zeros_like(seqs),
                                    "length": lengths}, config=config)
    running = (np.arange(int(lengths.max()))[:, None] < lengths).sum(1)
    chunks, totals = [], {"requested": 0, "sent": 0, "dropped": 0}
    for t in range(int(lengths.max())):
        send = policy(observe_agents(sd, state, send_config=send_config))
        state, out, counts = send_transition(sd, state, send, config=config,
                                             send_config=send_config)
        state = push_feedback(sd, state, out, config)
        totals = {k: v + int(counts[k].sum()) for k, v in totals.items()}
        rows = emitted_rows(t, out, state["env"]["tracker"])
        if rows is not None:
            chunks.append(rows)
        if progress is not None:
            progress(int(running[t]))
    offsets, created = id_offsets(state["env"]["tracker"], config.tracker_config(), id_offset)
    tables, _ = sequence_tables(sd.delivered, seqs, chunks, offsets)
    return tables, created, totals


@single_threaded
def run_sending(sd: SendData, policy: SendPolicy, *, config: EnvConfig,
                send_config: SendConfig | None = None, sequences: Sequence[int] | None = None,
                batch_size: int | None = None, progress: Callable[[int], None] | None = None
                ) -> SendRun:
    """Track ``sequences`` of ``sd`` (indices, default all; ``batch_size`` at a time, default
    all as one batch) with the agents sending what ``policy`` asks (within the budget of
    ``send_config``, default :class:`SendConfig`); ``progress(n)`` after each frame with the
    sequence frames it processed. Runs without gradients (``config.window`` unused)."""
    send_config = SendConfig() if send_config is None else send_config
    order = list(range(sd.captured.num_sequences)) if sequences is None else list(sequences)
    size = len(order) if batch_size is None else batch_size
    if size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    tables: dict[str, TrackTable] = {}
    ids_used, totals = 0, {"requested": 0, "sent": 0, "dropped": 0}
    with torch.no_grad():
        for lo in range(0, len(order), size):
            group = np.asarray(order[lo:lo + size], dtype=np.int64)
            results, used, counts = _run_group(sd, policy, group, config, send_config,
                                               ids_used, progress)
            ids_used += used
            totals = {k: v + counts[k] for k, v in totals.items()}
            names = [sd.captured.entries[i].name for i in group]
            tables.update(dict(zip(names, results, strict=True)))
    frames = int(sd.captured.length.numpy()[order].sum())
    return SendRun(tables=tables, frames=frames, ids_used=ids_used, **totals)
