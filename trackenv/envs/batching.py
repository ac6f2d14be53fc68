"""Element-wise selection between two batched states or observations (the shells' partial
resets): TensorDicts, or nested dicts of numpy arrays (the inference path); conversion between
the two (:func:`to_tensordict`, :func:`to_numpy`)."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from trackenv.tracker.bank import NUMPY, from_state, to_state


def _leaves(tree, prefix=()) -> set:
    if isinstance(tree, TensorDict):
        return {(k,) if isinstance(k, str) else k
                for k in tree.keys(include_nested=True, leaves_only=True)}
    out = set()
    for k, v in tree.items():
        out |= _leaves(v, prefix + (k,)) if isinstance(v, dict) else {prefix + (k,)}
    return out


def where_reset(mask, fresh, old):
    """Element-wise ``fresh if mask else old`` over batch ``[B]`` (``mask (B,)`` bool); tensors of
    different sizes along dim 1 (tracker slots) are padded first with ``fresh``'s empty rows.
    Both must hold the same keys; TensorDicts (torch ``mask``) or dicts of numpy arrays (numpy
    ``mask``)."""
    keys_fresh, keys_old = _leaves(fresh), _leaves(old)
    if keys_fresh != keys_old:
        raise ValueError(f"where_reset needs the same keys; differing: "
                         f"{sorted(map(str, keys_fresh ^ keys_old))}")

    return _merge(mask, fresh, old)


def _merge(mask, fresh, old):
    """:func:`where_reset` recursively; nested TensorDicts come back with batch ``[B]``."""
    numpy = not isinstance(fresh, TensorDict)
    out = {}
    for key in fresh.keys():
        a, b = fresh.get(key), old.get(key)
        if isinstance(a, (TensorDict, dict)):
            out[key] = _merge(mask, a, b)
            continue
        if a.ndim > 1 and a.shape[1] != b.shape[1]:
            a, b = _pad_slots(a, b)
        where = np.where if numpy else torch.where
        out[key] = where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
    return out if numpy else TensorDict(out, batch_size=fresh.batch_size[:1])


def _pad_slots(a, b):
    """Pad the smaller of two slot-major arrays along dim 1 with copies of ``a``'s last slot
    (an empty slot of a fresh tracker)."""
    k = max(a.shape[1], b.shape[1])
    cat = np.concatenate if isinstance(a, np.ndarray) else torch.cat

    def pad(x):
        fill = a[:, -1:]
        shape = (x.shape[0], k - x.shape[1]) + tuple(x.shape[2:])
        fill = np.broadcast_to(fill, shape) if isinstance(a, np.ndarray) else fill.expand(shape)
        return cat([x, fill], 1)

    return (pad(a) if a.shape[1] < k else a), (pad(b) if b.shape[1] < k else b)


def to_tensordict(tree: dict) -> TensorDict:
    """A numpy state or observation (:func:`trackenv.envs.functional.reset`) as a TensorDict of
    batch ``[B]`` sharing its memory (the tracker's bank as :func:`trackenv.tracker.bank.to_state`
    gives it)."""
    source = {k: to_state(v) if k == "tracker" else torch.from_numpy(v) for k, v in tree.items()}
    return TensorDict(source, batch_size=[len(tree["t"])])


def to_numpy(td: TensorDict) -> dict:
    """A TensorDict state or observation as numpy (detached views; :func:`to_tensordict`)."""
    return {k: from_state(v, NUMPY) if k == "tracker" else v.detach().numpy()
            for k, v in td.items()}
