"""Each environment's current frame in the data: what the observation, the transition and the
reward read of a :class:`~trackenv.envs.track_data.TrackData` goes through here.

A state (:mod:`trackenv.envs.transition`) holds ``seq``, ``start``, ``length``, ``t`` ``(B,)``;
its current frame is the flat index ``seq * T + start + t`` (the last frame once done) into the
data's fields viewed as ``(N * T, ...)``. Two backends, chosen by the state: numpy arrays (the
inference path; the flat views are made once per data) or torch tensors (one ``index_select``).
:func:`batched` wraps a dict of fields as the backend's batched container (a dict, or a
TensorDict of batch ``[B]``); tensordict is imported only on the torch path, so that the numpy
path (``trackenv track``) never loads it.
"""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np
import torch

from trackenv.envs.track_data import TrackData
from trackenv.tracker.bank import NUMPY, TORCH

__all__ = ["backend", "frame_index", "at", "batched"]

_NUMPY_FIELDS: dict[int, dict[str, np.ndarray]] = {}


def backend(state):
    """The backend of a state (or episodes, or observation): numpy for dicts of numpy arrays
    (the inference path), torch for TensorDicts (gradients)."""
    return NUMPY if isinstance(state["seq"], np.ndarray) else TORCH


def _numpy_fields(data: TrackData) -> dict[str, np.ndarray]:
    """The data's per-frame fields as numpy views ``(N * T, ...)``, made once per data."""
    key = id(data)
    if key not in _NUMPY_FIELDS:
        fields = {f.name: getattr(data, f.name) for f in dataclasses.fields(data)}
        _NUMPY_FIELDS[key] = {k: v.flatten(0, 1).numpy() for k, v in fields.items()
                              if isinstance(v, torch.Tensor) and v.dim() > 1}
        weakref.finalize(data, _NUMPY_FIELDS.pop, key, None)
    return _NUMPY_FIELDS[key]


def frame_index(data: TrackData, state):
    """``(B,)`` index ``seq * T + start + t`` of each environment's current frame (the last one
    once done) into the data's ``(N * T, ...)`` views."""
    xp = backend(state)
    t = xp.where(state["t"] < state["length"], state["t"], state["length"] - 1)
    return state["seq"] * data.det_mask.shape[1] + state["start"] + t


def at(data: TrackData, name: str, index):
    """``data.<name> (N, T, ...)`` at the flat frame indices ``index (B,)`` -> ``(B, ...)``: one
    ``index_select`` of rows (torch; cheaper than advanced indexing of two dimensions), or
    numpy indexing of the cached flat view (numpy ``index``; a copy)."""
    if isinstance(index, np.ndarray):
        return _numpy_fields(data)[name][index]
    return getattr(data, name).flatten(0, 1).index_select(0, index)


def batched(tree: dict, batch: int, xp):
    """``tree`` as the backend's batched container: itself (numpy) or a TensorDict of batch
    ``[batch]`` (torch)."""
    if not xp.is_torch:
        return tree
    from tensordict import TensorDict  # here: it imports torch._dynamo, which numpy runs skip

    return TensorDict(tree, batch_size=[batch])
