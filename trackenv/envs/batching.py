"""Element-wise selection between two batched states or observations (the shells' partial
resets): TensorDicts, or dicts of numpy arrays with a numpy
:class:`~trackenv.tracker.TrackBank` under ``"tracker"`` (the inference path); conversion
between the two (:func:`to_tensordict`, :func:`to_numpy`)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from trackenv.backend import backend_for
from trackenv.tracker import TrackBank


def _items(tree) -> dict:
    """The children of a node: a TrackBank's fields (:meth:`TrackBank.to_dict`), else the
    mapping's items."""
    return tree.to_dict() if isinstance(tree, TrackBank) else dict(tree.items())


def _leaves(tree, prefix=()) -> set:
    if isinstance(tree, TensorDict):
        return {(k,) if isinstance(k, str) else k
                for k in tree.keys(include_nested=True, leaves_only=True)}
    out = set()
    for k, v in _items(tree).items():
        nested = isinstance(v, (dict, TrackBank))
        out |= _leaves(v, prefix + (k,)) if nested else {prefix + (k,)}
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
    """:func:`where_reset` recursively; nested TensorDicts come back with batch ``[B]``, a
    TrackBank as a TrackBank."""
    xp = backend_for(mask)
    out = {}
    olds = _items(old)
    for key, a in _items(fresh).items():
        b = olds[key]
        if isinstance(a, (TensorDict, dict, TrackBank)):
            out[key] = _merge(mask, a, b)
            continue
        if a.ndim > 1 and a.shape[1] != b.shape[1]:
            a, b = _pad_slots(a, b)
        out[key] = xp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
    if isinstance(fresh, TrackBank):
        return TrackBank.from_dict(out)
    return out if isinstance(fresh, dict) else TensorDict(out, batch_size=fresh.batch_size[:1])


def _pad_slots(a, b):
    """Pad the smaller of two slot-major arrays along dim 1 with copies of ``a``'s last slot
    (an empty slot of a fresh tracker)."""
    xp = backend_for(a)
    k = max(a.shape[1], b.shape[1])

    def pad(x):
        fill = xp.broadcast_to(a[:, -1:], (x.shape[0], k - x.shape[1]) + tuple(x.shape[2:]))
        return xp.cat_slots(x, fill)

    return (pad(a) if a.shape[1] < k else a), (pad(b) if b.shape[1] < k else b)


def to_tensordict(tree: dict) -> TensorDict:
    """A numpy state or observation (:func:`trackenv.envs.functional.reset`) as a TensorDict of
    batch ``[B]`` sharing its memory (the tracker's bank as
    :meth:`~trackenv.tracker.TrackBank.to_tensordict` gives it)."""
    source = {k: v.to_tensordict() if k == "tracker" else torch.from_numpy(v)
              for k, v in tree.items()}
    return TensorDict(source, batch_size=[len(tree["t"])])


def to_numpy(td: TensorDict) -> dict:
    """A TensorDict state or observation as numpy (detached views; :func:`to_tensordict`)."""
    return {k: TrackBank.from_tensordict(v) if k == "tracker" else v.detach().numpy()
            for k, v in td.items()}
