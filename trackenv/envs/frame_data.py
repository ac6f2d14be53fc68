"""Each environment's current frame in the data: what the observation, the transition and the
reward read of a :class:`~trackenv.envs.track_data.TrackData` goes through here.

A state (:mod:`trackenv.envs.transition`) holds ``seq``, ``start``, ``length``, ``t`` ``(B,)``;
its current frame is the flat index ``seq * T + start + t`` (the last frame once done) into the
data's fields viewed as ``(N * T, ...)``. The backend is the state's
(:func:`trackenv.backend.backend_for`): numpy arrays (the inference path; the flat views made
once per data and field) or torch tensors (one ``index_select``). The backend's
:meth:`~trackenv.backend.Backend.batched` wraps a dict of fields as its batched container (a
dict, or a TensorDict of batch ``[B]``); tensordict is imported only on the torch path, so that
the numpy path (``trackenv track``) never loads it.
"""

from __future__ import annotations

import weakref

from trackenv.backend import Backend, backend_for
from trackenv.envs.track_data import TrackData

__all__ = ["backend", "frame_index", "at"]

_FLAT: dict[tuple[int, str], object] = {}


def backend(state) -> Backend:
    """The backend of a state (or episodes, or observation): numpy for dicts of numpy arrays
    (the inference path), torch for TensorDicts (gradients)."""
    return backend_for(state["seq"])


def _numpy_view(data: TrackData, name: str):
    """``data.<name> (N, T, ...)`` as a numpy view ``(N * T, ...)``, made once per data and
    field."""
    key = (id(data), name)
    flat = _FLAT.get(key)
    if flat is None:
        if not any(k[0] == key[0] for k in _FLAT):
            weakref.finalize(data, _forget, key[0])
        flat = _FLAT[key] = getattr(data, name).flatten(0, 1).numpy()
    return flat


def _tensor_view(data: TrackData, name: str):
    """``data.<name> (N, T, ...)`` viewed as ``(N * T, ...)`` (a view, made per call: it keeps
    the data's autograd state)."""
    return getattr(data, name).flatten(0, 1)


def _forget(data_id: int) -> None:
    for key in [k for k in _FLAT if k[0] == data_id]:
        del _FLAT[key]


def frame_index(data: TrackData, state):
    """``(B,)`` index ``seq * T + start + t`` of each environment's current frame (the last one
    once done) into the data's ``(N * T, ...)`` views."""
    xp = backend(state)
    t = xp.where(state["t"] < state["length"], state["t"], state["length"] - 1)
    return state["seq"] * data.det_mask.shape[1] + state["start"] + t


def at(data: TrackData, name: str, index):
    """``data.<name> (N, T, ...)`` at the flat frame indices ``index (B,)`` -> ``(B, ...)``, in
    the backend of ``index`` (:meth:`~trackenv.backend.Backend.take_rows`: numpy indexing of the
    cached flat view, a copy; one torch ``index_select``)."""
    xp = backend_for(index)
    return xp.take_rows(xp.form(_numpy_view, _tensor_view)(data, name), index)
