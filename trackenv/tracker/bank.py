"""The track bank: named, padded arrays over ``K`` slots per environment, numpy or torch.

A bank is a dict of arrays (numpy on the inference path, torch on the gradient path) with
these keys (``B`` environments, ``K`` slots):

| key | shape | meaning |
|---|---|---|
| ``x`` | ``(B, K, 10)`` | state ``(x, y, z, ry, l, w, h, vx, vy, vz)`` |
| ``Pc`` | ``(B, K, 16)`` | packed covariance (:func:`trackenv.kalman.pack_covariance`) |
| ``score`` | ``(B, K)`` | confidence: the last / mean / max matched detection score |
| ``alive`` | ``(B, K)`` bool | slot holds a track |
| ``track_id`` | ``(B, K)`` int64 | id (``first_id`` + creation index); -1 in empty slots |
| ``order`` | ``(B, K)`` int64 | creation index within the environment; -1 in empty slots |
| ``hits``, ``age``, ``since_update`` | ``(B, K)`` int64 | AB3DMOT's counters |
| ``cavs`` | ``(B, K)`` int64 | bit ``c`` set once CAV ``c`` has matched the track |
| ``frame_count`` | ``(B,)`` int64 | frames seen |
| ``next_id`` | ``(B,)`` int64 | id of the next new track |
| ``slot_end`` | ``(B,)`` int64 | first never-used slot (births append here) |
| ``extra`` | dict of ``(B, K, ...)`` | the last matched detection's ``step(extra=)`` values |

The TensorDict state of :func:`trackenv.tracker.step` holds the same keys (``extra`` a nested
TensorDict), so entering and leaving the tracker shares memory (no copy); the dense covariance
is :func:`covariance` on demand.

Live tracks sit in slots ordered by creation (births append at ``slot_end``; a full bank is
compacted, order kept, and grows or raises): association sees tracks in creation order, as
AB3DMOT's list.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from trackenv import kalman

if TYPE_CHECKING:
    from tensordict import TensorDict

    from trackenv.tracker.tracker_config import TrackerConfig

__all__ = ["SLOT_KEYS", "INT_KEYS", "ENV_KEYS", "NUMPY", "TORCH", "init_bank", "make_room",
           "to_state", "from_state", "covariance"]

INT_KEYS = ("track_id", "order", "hits", "age", "since_update", "cavs")
SLOT_KEYS = ("x", "Pc", "score", "alive") + INT_KEYS  # every (B, K, ...) array but extra
ENV_KEYS = ("frame_count", "next_id", "slot_end")


class _Numpy:
    """Array operations of the inference path (numpy; out of place where the torch path is)."""

    is_torch = False
    int64, bool_ = np.int64, np.bool_
    where = staticmethod(np.where)

    @staticmethod
    def float_dtype(config):
        return np.float32 if config.dtype == "float32" else np.float64

    @staticmethod
    def cat(parts):
        return np.concatenate(parts, -1)

    @staticmethod
    def index_put(a, index, values):
        out = a.copy()
        out[index] = values
        return out

    @staticmethod
    def asarray(x, dtype=None):
        return np.asarray(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        return x

    @staticmethod
    def zeros(shape, dtype):
        return np.zeros(shape, dtype=dtype)

    @staticmethod
    def gather_slots(x, perm):
        """``x (B, K, ...)`` reordered per environment by ``perm (B, K)``."""
        return x[np.arange(x.shape[0])[:, None], perm]

    @staticmethod
    def cat_slots(a, b):
        return np.concatenate([a, b], 1)


class _Torch:
    """The same operations on torch tensors, differentiable and out of place."""

    is_torch = True
    int64, bool_ = torch.int64, torch.bool
    where = staticmethod(torch.where)

    @staticmethod
    def float_dtype(config):
        return config.torch_dtype

    @staticmethod
    def cat(parts):
        return torch.cat(parts, -1)

    @staticmethod
    def index_put(a, index, values):
        return a.index_put(tuple(torch.as_tensor(i) for i in index),
                           torch.as_tensor(values, dtype=a.dtype))

    @staticmethod
    def asarray(x, dtype=None):
        return torch.as_tensor(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        return x.detach().cpu().numpy()

    @staticmethod
    def zeros(shape, dtype):
        return torch.zeros(shape, dtype=dtype)

    @staticmethod
    def gather_slots(x, perm):
        return x[torch.arange(x.shape[0])[:, None], torch.as_tensor(perm)]

    @staticmethod
    def cat_slots(a, b):
        return torch.cat([a, b], 1)


NUMPY, TORCH = _Numpy, _Torch


def _empty_slots(config: TrackerConfig, batch: int, slots: int) -> dict[str, np.ndarray]:
    """Numpy arrays of empty slots: ``x = 0``, ``P = P0``, score 0, ids and order -1."""
    fdt = NUMPY.float_dtype(config)
    pc = np.zeros((batch, slots, kalman.N_PACKED), dtype=fdt)
    pc[..., :kalman.DIM_X] = config.p0_diag
    rows = {"x": np.zeros((batch, slots, kalman.DIM_X), dtype=fdt), "Pc": pc,
            "score": np.zeros((batch, slots), dtype=fdt),
            "alive": np.zeros((batch, slots), dtype=bool)}
    for key in INT_KEYS:
        rows[key] = np.full((batch, slots), -1 if key in ("track_id", "order") else 0,
                            dtype=np.int64)
    return rows


def _as(xp, arrays: dict) -> dict:
    return {k: torch.from_numpy(v) for k, v in arrays.items()} if xp.is_torch else arrays


def init_bank(batch: int, config: TrackerConfig, *, capacity: int | None = None,
              xp=NUMPY) -> dict:
    """An empty bank of ``batch`` environments with ``capacity`` slots (``config.capacity``)."""
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch_size must be a positive integer ({batch!r})")
    slots = config.capacity if capacity is None else capacity
    if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
        raise ValueError(f"capacity must be a positive integer ({capacity!r})")
    counters = np.zeros(batch, dtype=np.int64)
    bank = _as(xp, {**_empty_slots(config, batch, slots), "frame_count": counters,
                    "next_id": counters + config.first_id, "slot_end": counters.copy()})
    bank["extra"] = {}
    return bank


def make_room(bank: dict, need: np.ndarray, config: TrackerConfig, xp) -> dict:
    """Room for ``need (B,)`` births per environment: compact (creation order kept), then grow
    the slots (``on_full = "grow"``: at least double) or raise. Returns a new bank."""
    slots = bank["x"].shape[1]
    alive = xp.numpy(bank["alive"])
    perm = np.argsort(~alive, axis=1, kind="stable")  # live slots first, in slot order
    out = {k: xp.gather_slots(bank[k], perm) for k in SLOT_KEYS}
    out.update({k: bank[k] for k in ("frame_count", "next_id")})
    out["extra"] = {k: xp.gather_slots(v, perm) for k, v in bank["extra"].items()}
    n_alive = alive.sum(1)
    out["slot_end"] = xp.asarray(n_alive.astype(np.int64))
    required = int((n_alive + need).max())
    if required <= slots:
        return out
    if config.on_full == "raise":
        raise RuntimeError(f"track capacity {slots} exceeded: an environment needs {required}"
                           " slots (TrackerConfig.on_full='raise')")
    batch, grown = alive.shape[0], max(2 * slots, required)
    empty = _as(xp, _empty_slots(config, batch, grown - slots))
    for k in SLOT_KEYS:
        out[k] = xp.cat_slots(out[k], empty[k])
    out["extra"] = {
        k: xp.cat_slots(v, xp.zeros((batch, grown - slots) + tuple(v.shape[2:]), v.dtype))
        for k, v in out["extra"].items()
    }
    return out


def _tensor(x):
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))


def to_state(bank: dict) -> TensorDict:
    """The bank as a TensorDict with batch ``[B]`` (sharing the arrays' memory)."""
    from tensordict import TensorDict  # here: it imports torch._dynamo, ~2 s the CLI skips

    batch, slots = bank["alive"].shape
    source = {k: _tensor(bank[k]) for k in SLOT_KEYS + ENV_KEYS}
    if bank["extra"]:
        source["extra"] = TensorDict({k: _tensor(v) for k, v in bank["extra"].items()},
                                     batch_size=[batch, slots])
    return TensorDict(source, batch_size=[batch])


def from_state(state: TensorDict, xp) -> dict:
    """The bank of a TensorDict state: its tensors (torch) or numpy views of them."""
    get = (lambda v: v) if xp.is_torch else (lambda v: v.detach().numpy())
    bank = {k: get(state.get(k)) for k in SLOT_KEYS + ENV_KEYS}
    extra = state.get("extra", None)
    bank["extra"] = {} if extra is None else {k: get(v) for k, v in extra.items()}
    return bank


def covariance(state_or_bank) -> torch.Tensor | np.ndarray:
    """The dense covariance ``P (B, K, 10, 10)`` of a state's (or bank's) packed ``Pc``."""
    return kalman.unpack_covariance(state_or_bank["Pc"])
