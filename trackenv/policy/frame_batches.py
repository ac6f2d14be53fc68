"""The covariance network over many frames at once: the sequence runner's inference path for
trackenv's covariance checkpoints (``trackenv track --policy``, its Ray workers,
``rollout_tracks`` and ``evaluate_policy`` of a :func:`covariance_module`).

A covariance network's action at a detection depends on that detection's own observation only
(positional features, score, CAV, age; never the tracks), so the actions of every frame of a
batch of sequences are known before the frame loop. :func:`covariance_actions` runs
``tanh(net(obs))`` once per group of frames of one width ``w`` (the runner's per-frame width,
:func:`trackenv.envs.rollout.frame_widths`), the group's observations ``(G, B, C, w, ...)``
stacked as ``G * B`` environments of one call (at most :data:`CHUNK_ROWS` detection slots), and
keeps each frame's action ``(B, C, w, 10)``.

The same bits as the network on each frame alone, by construction: the call is the network's
own forward on a longer leading batch, so frame ``g`` of a group is rows ``g * B * C * w ..`` of
every matrix product and element ``g * B * C * w * n ..`` of every elementwise op. With ``w`` a
multiple of :data:`ROW_STEP` (16) those offsets are whole 16-row (and 16-element) blocks, and
a row of a linear layer's output is then the same bits wherever such a block puts it (MKL's
small kernels round by the row's 64-byte alignment: an odd offset changes bits) and elementwise
ops stay in whole SIMD blocks; a frame of another width (the data's ``D``) runs alone.
tests/test_frame_batches.py checks the actions against the frame-by-frame TensorDict path bit
for bit, shipped checkpoints and small layers alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from trackenv.envs.env_config import ACTION_DIM
from trackenv.envs.track_data import TrackData

__all__ = ["CHUNK_ROWS", "ROW_STEP", "FrameActions", "covariance_actions"]

ROW_STEP = 16  # widths that are a multiple of this batch across frames (whole 16-row blocks)
CHUNK_ROWS = 8192  # detection slots per call at most (one frame at least)


@dataclass(frozen=True)
class FrameActions:
    """The actions of every frame of a batch of sequences, computed before the frame loop."""

    actions: tuple[np.ndarray, ...]
    """``(B, C, w_t, 10)`` of each frame ``t``"""

    def frame(self, t: int) -> np.ndarray:
        """``action (B, C, w_t, 10)`` of frame ``t``."""
        return self.actions[t]


def _groups(widths: np.ndarray, slots: int) -> list[np.ndarray]:
    """The frames of each call: frames of one width ``w`` that is a multiple of
    :data:`ROW_STEP`, at most ``CHUNK_ROWS // (slots * w)`` of them (``slots``: ``B * C``); a
    frame of another width alone."""
    groups = []
    for w in np.unique(widths):
        frames = np.flatnonzero(widths == w)
        size = max(1, CHUNK_ROWS // (slots * int(w))) if w % ROW_STEP == 0 else 1
        groups += [frames[lo:lo + size] for lo in range(0, len(frames), size)]
    return groups


def _observation(data: TrackData, seqs: torch.Tensor, frames: np.ndarray, width: int,
                 use_age: bool) -> tuple:
    """The network's inputs of ``frames`` at ``width`` as ``G * B`` environments (frame-major):
    ``pos``, ``pos_valid``, ``score``, ``cav``, ``det_mask`` and (``use_age``) ``age``, as
    :func:`trackenv.envs.observation.observe` shows each frame."""
    t = torch.from_numpy(frames)

    def stacked(x):  # (N, T, C, D, ...) -> (G * B, C, w, ...)
        x = x[:, :, :, :width][seqs[:, None], t[None, :]].transpose(0, 1)
        return x.reshape((-1,) + x.shape[2:])

    live = (t[:, None] < data.length[seqs][None, :]).reshape(-1)  # (G * B,): t < length
    mask = stacked(data.det_mask) & live[:, None, None]
    cav = torch.arange(mask.shape[1])[:, None].expand(mask.shape)
    inputs = (stacked(data.pos), stacked(data.pos_valid), stacked(data.score), cav, mask)
    if use_age:
        inputs += (stacked(data.age) if data.age is not None else None,)
    return inputs


def _tiles(mask: torch.Tensor) -> torch.Tensor:
    """The rows of the 16-row tiles of ``mask (R,)`` (``R`` a multiple of :data:`ROW_STEP`)
    that hold a valid detection, in order."""
    tiles = torch.nonzero(mask.reshape(-1, ROW_STEP).any(-1)).squeeze(-1)
    return (tiles[:, None] * ROW_STEP + torch.arange(ROW_STEP)).reshape(-1)


def _rows(x: torch.Tensor, c, take: torch.Tensor, lead: int) -> torch.Tensor:
    """The rows ``take`` of ``x[:, c]`` flattened over its first ``lead`` dimensions."""
    x = x[:, c]
    return x.reshape((-1,) + x.shape[lead:])[take]


def _tiled(net: torch.nn.Module, inputs: tuple) -> torch.Tensor:
    """``tanh(net(*inputs)) (G * B, C, w, 10)`` (``w`` a multiple of :data:`ROW_STEP`) from the
    16-row tiles of each head's matrix that hold a valid detection (the others are 0)."""
    pos, pos_valid, score, cav, mask = inputs[:5]
    age = inputs[5] if len(inputs) > 5 else None  # None: no link, every detection fresh
    out = torch.zeros(mask.shape + (ACTION_DIM,), dtype=next(net.parameters()).dtype)
    heads = [(0, slice(None))] if net.config.shared else list(enumerate(range(mask.shape[1])))
    for head, c in heads:  # head k's matrix: the rows of CAV k (all CAVs for a shared head)
        m = mask[:, c].reshape(-1)
        take = _tiles(m)
        if not len(take):
            continue
        lead = mask[:, c].dim()
        vec = net.detection_features(*(None if x is None else _rows(x, c, take, lead)
                                       for x in (pos, pos_valid, score, cav, age)))
        z = torch.where(m[take, None], net.heads[head](vec, None), 0.0)
        flat = torch.zeros((len(m), ACTION_DIM), dtype=out.dtype)
        flat[take] = torch.tanh(z)
        out[:, c] = flat.reshape(out[:, c].shape)
    return out


def covariance_actions(net: torch.nn.Module, data: TrackData, sequences: Sequence[int],
                       widths: np.ndarray) -> FrameActions:
    """``tanh(net(obs))`` of the covariance network ``net``
    (:class:`~trackenv.policy.covariance_network.CovarianceNet`) at every frame ``t`` of
    ``sequences`` (indices into ``data``, which carries its positional features,
    :meth:`TrackData.with_features`) at width ``widths[t]`` (module docstring); a network that
    needs BEV maps is a ValueError (the runner's data have none)."""
    if net.config.use_bev or data.pos is None:
        raise ValueError("covariance_actions needs data with positional features and a "
                         "network without BEV maps")
    if not net.config.shared and data.num_cavs != net.config.num_cavs:
        raise ValueError(f"observation has {data.num_cavs} CAVs, the per-CAV network "
                         f"{net.config.num_cavs}")
    seqs = torch.as_tensor(np.asarray(sequences, dtype=np.int64))
    b = len(seqs)
    actions: list = [None] * len(widths)
    with torch.inference_mode():
        for frames in _groups(np.asarray(widths), b * data.num_cavs):
            w = int(widths[frames[0]])
            inputs = _observation(data, seqs, frames, w, net.config.use_age)
            if w % ROW_STEP:  # alone, as the frame-by-frame path runs it
                out = torch.tanh(net(*inputs))
            else:
                out = _tiled(net, inputs)
            out = out.numpy()  # (G * B, C, w, 10)
            for g, t in enumerate(frames):
                actions[t] = out[g * b:(g + 1) * b]
    return FrameActions(tuple(actions))
