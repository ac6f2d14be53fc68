"""The envs' episodes: ``seq``, ``start``, ``length`` ``(B,)`` int64 as a TensorDict of batch
``[B]`` (:func:`trackenv.envs.functional.reset` takes it, or its numpy form), drawn over the windows
of a :class:`trackenv.envs.track_data.TrackData` or given as whole sequences. Re-exported by
:mod:`trackenv.envs.functional`."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from trackenv.envs.track_data import TrackData

__all__ = ["sample_episodes", "draw_windows", "whole_sequences"]


def sample_episodes(data: TrackData, batch_size: int, *, window: int | None,
                    generator: torch.Generator) -> TensorDict:
    """Draw ``batch_size`` episodes: ``seq``, ``start``, ``length`` ``(B,)`` int64.

    With a ``window`` every window of every sequence at least that long is equally likely; without
    one each sequence is equally likely and runs from its first frame to its last.
    """
    drawn = draw_windows(data.length, batch_size, window, generator)
    seq, start, length = (torch.from_numpy(v) for v in drawn)
    return TensorDict(seq=seq, start=start, length=length, batch_size=[batch_size])


def draw_windows(lengths: torch.Tensor, batch_size: int, window: int | None,
                 generator: torch.Generator) -> tuple[np.ndarray, ...]:
    """:func:`sample_episodes`' draw as numpy int64 arrays ``(seq, start, length)`` ``(B,)``
    over sequences of ``lengths (N,)``: the one ``torch.randint`` from ``generator``, the
    window arithmetic in numpy (exact integers: the same episodes; an env's reset draws one at a
    time, where torch's per-op cost would dominate)."""
    lengths = lengths.numpy()
    if window is None:
        seq = torch.randint(len(lengths), (batch_size,), generator=generator).numpy()
        return seq, np.zeros_like(seq), lengths[seq]
    count, ends = _windows(lengths.astype(np.int64).tobytes(), window)
    if not len(ends) or ends[-1] == 0:
        raise ValueError(f"no sequence has {window} frames (window); longest has "
                         f"{int(lengths.max())}")
    k = torch.randint(int(ends[-1]), (batch_size,), generator=generator).numpy()
    seq = np.searchsorted(ends, k, side="right")
    return seq, k - (ends[seq] - count[seq]), np.full_like(seq, window)


@functools.lru_cache(maxsize=64)
def _windows(lengths: bytes, window: int) -> tuple[np.ndarray, np.ndarray]:
    """``(count, ends)`` ``(N,)``: the windows of each sequence of the int64 ``lengths`` (as
    bytes: the cache's key) and their running total (read-only; made once per lengths and
    window)."""
    count = np.maximum(np.frombuffer(lengths, dtype=np.int64) - window + 1, 0)
    ends = np.cumsum(count)
    count.flags.writeable = ends.flags.writeable = False
    return count, ends


def whole_sequences(data: TrackData, sequences: Sequence[int]) -> TensorDict:
    """Episodes running the given sequences (indices into ``data``) from start to end."""
    seq = torch.as_tensor(list(sequences), dtype=torch.int64)
    if seq.numel() == 0 or (seq < 0).any() or (seq >= data.num_sequences).any():
        raise ValueError(f"sequence indices must lie in 0..{data.num_sequences - 1}, got "
                         f"{list(sequences)}")
    return TensorDict(seq=seq, start=torch.zeros_like(seq), length=data.length[seq],
                      batch_size=[len(seq)])
