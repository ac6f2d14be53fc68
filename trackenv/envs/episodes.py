"""The envs' episodes: ``seq``, ``start``, ``length`` ``(B,)`` int64 as a TensorDict of batch
``[B]`` (:func:`trackenv.envs.functional.reset` takes it, or its numpy form), drawn over the windows
of a :class:`trackenv.envs.track_data.TrackData` or given as whole sequences. Re-exported by
:mod:`trackenv.envs.functional`."""

from __future__ import annotations

from collections.abc import Sequence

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
    seq, start, length = draw_windows(data.length, batch_size, window, generator)
    return TensorDict(seq=seq, start=start, length=length, batch_size=[batch_size])


def draw_windows(lengths: torch.Tensor, batch_size: int, window: int | None,
                 generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """:func:`sample_episodes`' draw as tensors ``(seq, start, length)`` ``(B,)`` over sequences
    of ``lengths (N,)`` (no TensorDict: an env's reset draws one at a time)."""
    if window is None:
        seq = torch.randint(len(lengths), (batch_size,), generator=generator)
        return seq, torch.zeros_like(seq), lengths[seq]
    count = (lengths - window + 1).clamp_min(0)  # windows per sequence
    total = int(count.sum())
    if total == 0:
        raise ValueError(f"no sequence has {window} frames (window); longest has "
                         f"{int(lengths.max())}")
    k = torch.randint(total, (batch_size,), generator=generator)
    ends = torch.cumsum(count, 0)
    seq = torch.searchsorted(ends, k, right=True)
    return seq, k - (ends[seq] - count[seq]), torch.full_like(seq, window)


def whole_sequences(data: TrackData, sequences: Sequence[int]) -> TensorDict:
    """Episodes running the given sequences (indices into ``data``) from start to end."""
    seq = torch.as_tensor(list(sequences), dtype=torch.int64)
    if seq.numel() == 0 or (seq < 0).any() or (seq >= data.num_sequences).any():
        raise ValueError(f"sequence indices must lie in 0..{data.num_sequences - 1}, got "
                         f"{list(sequences)}")
    return TensorDict(seq=seq, start=torch.zeros_like(seq), length=data.length[seq],
                      batch_size=[len(seq)])
