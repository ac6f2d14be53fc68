"""The two array backends of trackenv, and the one place that chooses between them.

- :data:`NUMPY`: the inference path. NumPy arrays, low per-operation overhead; a formula that is
  hot has a compiled (numba) form beside its array form, and this backend runs the compiled one
  (:meth:`Backend.form`).
- :data:`TORCH`: the gradient path. Torch tensors (CPU), differentiable, every operation out of
  place (``torch.where``, ``index_put``, gathers); the array forms of the formulas.

Both backends do the same IEEE operations in the same order, so they give the same bits
(tests/test_tracker.py, tests/test_core.py).

:func:`backend_for` says which backend some arrays belong to (torch if any is a tensor);
:func:`backend_for_gradients` which one a step needs (torch only when a gradient is wanted).
No other module asks "numpy or torch?" itself: it asks the backend of its arrays and calls its
operations (``xp = backend_for(x); xp.where(...)``).

Contract of both backends: an operation never changes an array it is given; it returns a new
array (or a view). The one exception is a compiled form chosen by :meth:`Backend.form`: it may
write in place into arrays allocated in the same frame by its caller (the track bank's fresh
arrays, :mod:`trackenv.tracker.bank`), never into arrays a caller handed in.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["Backend", "NUMPY", "TORCH", "backend_for", "backend_for_gradients", "to_numpy",
           "to_torch"]


class Backend:
    """The operations trackenv needs, on one kind of array (see the module docstring)."""

    name = ""

    def form(self, compiled, arrays):
        """The form of one operation that runs on this backend's arrays: ``compiled`` (numpy: a
        numba loop over rows, or numpy code) or ``arrays`` (torch: array operations,
        differentiable). The two take and return the same values."""
        raise NotImplementedError


class _NumpyBackend(Backend):
    """NumPy arrays: the inference path (compiled forms)."""

    name = "numpy"
    int64, bool_ = np.int64, np.bool_
    _FLOATS = {"float32": np.float32, "float64": np.float64}
    where = staticmethod(np.where)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)

    def form(self, compiled, arrays):
        return compiled

    def float_dtype(self, dtype):
        """The float dtype named ``dtype`` (``"float32"`` / ``"float64"``, or an object with
        that name as its ``dtype``, e.g. a :class:`~trackenv.tracker.TrackerConfig`)."""
        return self._FLOATS[getattr(dtype, "dtype", dtype)]

    @staticmethod
    def asarray(x, dtype=None):
        """``x`` (an array-like or a tensor, detached) as an array of ``dtype`` (no copy where
        it already is one)."""
        if type(x) is np.ndarray and (dtype is None or x.dtype == dtype):
            return x  # the common case, without torch's slower isinstance check
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        return np.asarray(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        return x

    @staticmethod
    def torch(x):
        """A tensor sharing the array's memory (a contiguous copy first where it is not)."""
        return torch.from_numpy(np.ascontiguousarray(x))

    @staticmethod
    def zeros(shape, dtype):
        return np.zeros(shape, dtype=dtype)

    @staticmethod
    def cat(parts):
        """Concatenation on the last axis."""
        return np.concatenate(parts, -1)

    @staticmethod
    def stack(parts, axis):
        return np.stack(parts, axis=axis)

    @staticmethod
    def broadcast_to(x, shape):
        return x if x.shape == tuple(shape) else np.broadcast_to(x, shape)

    @staticmethod
    def clamp_min(x, low):
        """``max(x, low)`` elementwise, ``low`` in ``x``'s dtype."""
        return np.maximum(x, np.asarray(low, dtype=x.dtype))

    @staticmethod
    def index_put(a, index, values):
        """A copy of ``a`` with ``a[index] = values`` (``index`` a tuple of index arrays)."""
        out = a.copy()
        out[index] = values
        return out

    @staticmethod
    def scatter(shape, dtype, index, values):
        """Zeros of ``shape`` with ``values`` at ``index`` (a tuple of index arrays)."""
        out = np.zeros(shape, dtype=dtype)
        out[index] = values
        return out

    @staticmethod
    def scatter_columns(values, columns, width: int):
        """Zeros ``(..., width)`` with ``values (..., n)`` at the last-axis ``columns (n,)``."""
        out = np.zeros(values.shape[:-1] + (width,), dtype=values.dtype)
        out[..., columns] = values
        return out

    @staticmethod
    def gather_slots(x, perm):
        """``x (B, K, ...)`` reordered per environment by ``perm (B, K)``."""
        return x[np.arange(x.shape[0])[:, None], perm]

    @staticmethod
    def cat_slots(a, b):
        """Concatenation on the slot axis (1)."""
        return np.concatenate([a, b], 1)

    @staticmethod
    def segment_sum(values, index, n: int):
        """``(n,)`` sums of ``values (P,)`` by ``index (P,)``, added in pair order."""
        total = np.zeros(n, dtype=values.dtype)
        np.add.at(total, index, values)
        return total

    @staticmethod
    def vector_norm(x):
        """``|| x ||_2`` over the last axis, through torch's kernel on a view (no copy): the
        same bits as the torch backend (numpy's float32 sum rounds otherwise)."""
        return torch.linalg.vector_norm(torch.from_numpy(x), dim=-1).numpy()

    @staticmethod
    def take_rows(x, index):
        """``x (N, ...)`` at the rows ``index (B,)`` -> ``(B, ...)`` (a copy)."""
        return x[index]

    @staticmethod
    def tile_to(x, shape):
        """``x`` broadcast to ``shape`` as a new (writable) array."""
        return np.array(np.broadcast_to(x, shape))

    @staticmethod
    def arange(n: int):
        return np.arange(n)

    @staticmethod
    def batched(tree: dict, batch: int):
        """A dict of fields as this backend's batched container: the dict itself (numpy)."""
        return tree


class _TorchBackend(Backend):
    """Torch tensors: the gradient path (array forms, out of place)."""

    name = "torch"
    int64, bool_ = torch.int64, torch.bool
    _FLOATS = {"float32": torch.float32, "float64": torch.float64}
    where = staticmethod(torch.where)
    sqrt = staticmethod(torch.sqrt)
    abs = staticmethod(torch.abs)
    broadcast_to = staticmethod(torch.broadcast_to)

    def form(self, compiled, arrays):
        return arrays

    def float_dtype(self, dtype):
        """See :meth:`_NumpyBackend.float_dtype`."""
        return self._FLOATS[getattr(dtype, "dtype", dtype)]

    @staticmethod
    def asarray(x, dtype=None):
        """``x`` as a tensor of ``dtype`` (sharing memory with a numpy array where it can; a
        tensor keeps its graph)."""
        return torch.as_tensor(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        """A detached numpy view."""
        return x.detach().cpu().numpy()

    @staticmethod
    def torch(x):
        return x

    @staticmethod
    def zeros(shape, dtype):
        return torch.zeros(shape, dtype=dtype)

    @staticmethod
    def cat(parts):
        return torch.cat(parts, -1)

    @staticmethod
    def stack(parts, axis):
        return torch.stack(parts, dim=axis)

    @staticmethod
    def clamp_min(x, low):
        return torch.clamp(x, min=low)

    @staticmethod
    def index_put(a, index, values):
        return a.index_put(tuple(torch.as_tensor(i) for i in index),
                           torch.as_tensor(values, dtype=a.dtype))

    @staticmethod
    def scatter(shape, dtype, index, values):
        return torch.zeros(shape, dtype=dtype).index_put(
            tuple(torch.as_tensor(i) for i in index), torch.as_tensor(values, dtype=dtype))

    @staticmethod
    def scatter_columns(values, columns, width: int):
        shape = tuple(values.shape[:-1])
        index = torch.as_tensor(columns).expand(shape + (len(columns),))
        return values.new_zeros(shape + (width,)).scatter(-1, index, values)

    @staticmethod
    def gather_slots(x, perm):
        return x[torch.arange(x.shape[0])[:, None], torch.as_tensor(perm)]

    @staticmethod
    def cat_slots(a, b):
        return torch.cat([a, b], 1)

    @staticmethod
    def segment_sum(values, index, n: int):
        return values.new_zeros(n).index_add(0, torch.as_tensor(index), values)

    @staticmethod
    def vector_norm(x):
        return torch.linalg.vector_norm(x, dim=-1)

    @staticmethod
    def take_rows(x, index):
        """One ``index_select`` of rows (cheaper than advanced indexing)."""
        return x.index_select(0, index)

    @staticmethod
    def tile_to(x, shape):
        """An expanded view."""
        return x.expand(shape)

    @staticmethod
    def arange(n: int):
        return torch.arange(n)

    @staticmethod
    def batched(tree: dict, batch: int):
        """A TensorDict of batch ``[batch]``; a value with a TensorDict form (a
        :class:`~trackenv.tracker.TrackBank`) enters as that form."""
        from tensordict import TensorDict  # here: it imports torch._dynamo, which numpy runs skip

        return TensorDict({k: v.to_tensordict() if hasattr(v, "to_tensordict") else v
                           for k, v in tree.items()}, batch_size=[batch])


NUMPY: Backend = _NumpyBackend()
TORCH: Backend = _TorchBackend()


def backend_for(*arrays) -> Backend:
    """:data:`TORCH` if any of ``arrays`` is a torch tensor, else :data:`NUMPY`."""
    for a in arrays:  # a loop, not any(...): this runs many times a frame
        if type(a) is not np.ndarray and isinstance(a, torch.Tensor):
            return TORCH
    return NUMPY


def backend_for_gradients(*tensors) -> Backend:
    """:data:`TORCH` when grad mode is on and one of ``tensors`` (None skipped) requires grad,
    else :data:`NUMPY` (a step without gradients runs on numpy views of the tensors)."""
    if torch.is_grad_enabled() and any(isinstance(t, torch.Tensor) and t.requires_grad
                                       for t in tensors):
        return TORCH
    return NUMPY


def to_numpy(x, dtype=None) -> np.ndarray:
    """A tensor (detached) or an array-like as a numpy array of ``dtype`` (a view where it
    can)."""
    return NUMPY.asarray(x, dtype)


def to_torch(x) -> torch.Tensor:
    """An array as a tensor sharing its memory (a tensor as it is)."""
    return backend_for(x).torch(x)
