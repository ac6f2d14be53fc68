"""Element-wise selection between two batched TensorDicts (the shells' partial resets)."""

from __future__ import annotations

import torch
from tensordict import TensorDict


def where_reset(mask: torch.Tensor, fresh: TensorDict, old: TensorDict) -> TensorDict:
    """Element-wise ``fresh if mask else old`` over batch ``[B]`` (``mask (B,)`` bool); tensors of
    different sizes along dim 1 (tracker slots) are padded first with ``fresh``'s empty rows.
    Both must hold the same keys."""
    keys_fresh = set(fresh.keys(include_nested=True, leaves_only=True))
    keys_old = set(old.keys(include_nested=True, leaves_only=True))
    if keys_fresh != keys_old:
        raise ValueError(f"where_reset needs the same keys; differing: "
                         f"{sorted(map(str, keys_fresh ^ keys_old))}")

    return _merge(mask, fresh, old)


def _merge(mask: torch.Tensor, fresh: TensorDict, old: TensorDict) -> TensorDict:
    """:func:`where_reset` recursively; nested TensorDicts come back with batch ``[B]``."""
    out = {}
    for key in fresh.keys():
        a, b = fresh.get(key), old.get(key)
        if isinstance(a, TensorDict):
            out[key] = _merge(mask, a, b)
            continue
        if a.dim() > 1 and a.shape[1] != b.shape[1]:
            a, b = _pad_slots(a, b)
        out[key] = torch.where(mask.reshape((-1,) + (1,) * (a.dim() - 1)), a, b)
    return TensorDict(out, batch_size=fresh.batch_size[:1])


def _pad_slots(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad the smaller of two slot-major tensors along dim 1 with copies of ``a``'s last slot
    (an empty slot of a fresh tracker)."""
    k = max(a.shape[1], b.shape[1])
    if a.shape[1] < k:
        a = torch.cat([a, a[:, -1:].expand((a.shape[0], k - a.shape[1]) + a.shape[2:])], 1)
    if b.shape[1] < k:
        b = torch.cat([b, a[:, -1:].expand((b.shape[0], k - b.shape[1]) + b.shape[2:])], 1)
    return a, b
