"""Box conventions (file and internal order), angles and the numpy / torch operation tables."""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

FILE_TO_INTERNAL = (3, 4, 5, 6, 2, 1, 0)  # (h, w, l, x, y, z, ry) -> (x, y, z, ry, l, w, h)
INTERNAL_TO_FILE = (6, 5, 4, 0, 1, 2, 3)  # (x, y, z, ry, l, w, h) -> (h, w, l, x, y, z, ry)

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = math.pi / 2.0
THREE_HALF_PI = math.pi * 3.0 / 2.0
_SPLIT_HULL_PAIRS = 1024  # from this many pairs the two-bridge hull of far pairs pays off
_SORT_LAST = 10.0  # an angle above pi: masked-out points sort after every real one
_HULL_TOL = 1e-12  # relative cross-product tolerance of the hull's inside-a-triangle test
_NEAR_SLACK = 1e-9  # bounding circles "meet" up to this relative ...
_NEAR_FLOOR = 1e-12  # ... and absolute slack (squared distances): clipping never misses overlap


class _TorchOps:
    """The few numpy-named functions the geometry needs, on torch tensors."""

    arctan2 = staticmethod(torch.atan2)
    cos = staticmethod(torch.cos)
    sin = staticmethod(torch.sin)
    sqrt = staticmethod(torch.sqrt)
    abs = staticmethod(torch.abs)
    where = staticmethod(torch.where)
    maximum = staticmethod(torch.maximum)
    minimum = staticmethod(torch.minimum)
    broadcast_to = staticmethod(torch.broadcast_to)

    @staticmethod
    def stack(arrays, axis):
        return torch.stack(arrays, dim=axis)

    @staticmethod
    def concatenate(arrays, axis):
        return torch.cat(arrays, dim=axis)

    @staticmethod
    def argsort(x, axis, stable=False):
        return torch.argsort(x, dim=axis, stable=stable)

    @staticmethod
    def roll(x, shift, axis):
        return torch.roll(x, shift, axis)

    @staticmethod
    def clamp_min(x, low):
        return torch.clamp_min(x, low)

    @staticmethod
    def amax(x, axis):
        return torch.amax(x, dim=axis)

    @staticmethod
    def amin(x, axis):
        return torch.amin(x, dim=axis)

    @staticmethod
    def scatter_mask(like, mask, values):
        """``zeros_like(like)`` with ``values`` at ``mask`` (out of place, differentiable)."""
        return torch.zeros_like(like).masked_scatter(mask, values)

    @staticmethod
    def cumsum(x, axis):
        return torch.cumsum(x, dim=axis)


class _NumpyOps:
    """Array methods rather than ``np.`` functions where these go through Python wrappers (the
    public polygon functions on numpy; the box measures take the compiled loop instead)."""

    arctan2 = staticmethod(np.arctan2)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    roll = staticmethod(np.roll)

    @staticmethod
    def broadcast_to(x, shape):
        return x if x.shape == tuple(shape) else np.broadcast_to(x, shape)

    @staticmethod
    def stack(arrays, axis):
        return np.stack(arrays, axis=axis)

    @staticmethod
    def concatenate(arrays, axis):
        return np.concatenate(arrays, axis=axis)

    @staticmethod
    def argsort(x, axis, stable=False):
        return x.argsort(axis=axis, kind="stable" if stable else None)

    @staticmethod
    def clamp_min(x, low):
        return np.maximum(x, low)

    @staticmethod
    def amax(x, axis):
        return x.max(axis=axis)


def _ops(x):
    return _TorchOps if isinstance(x, torch.Tensor) else _NumpyOps


# ----------------------------------------------------------------------------- conventions


def file_to_internal(boxes):
    """``(..., 7)`` file order ``(h, w, l, x, y, z, ry)`` -> internal ``(x, y, z, ry, l, w, h)``."""
    return boxes[..., list(FILE_TO_INTERNAL)]


def internal_to_file(boxes):
    """``(..., 7)`` internal ``(x, y, z, ry, l, w, h)`` -> file order ``(h, w, l, x, y, z, ry)``."""
    return boxes[..., list(INTERNAL_TO_FILE)]


def wrap_angle(a):
    """One wrapping step each way: ``a >= pi -> a - 2pi``, ``a < -pi -> a + 2pi``."""
    xp = _ops(a)
    return xp.where(a >= PI, a - TWO_PI, xp.where(a < -PI, a + TWO_PI, a))


def orientation_correction(pre, obs):
    """AB3DMOT's yaw correction before an update; returns ``(pre, obs)``, both ``(...)``.

    Wrap both; if ``pi/2 < |obs - pre| < 3pi/2`` then ``pre = wrap(pre + pi)``; then if
    ``|obs - pre| >= 3pi/2``, ``pre += 2pi`` when ``obs > 0`` else ``pre -= 2pi``. (After the
    first wrap ``pre + pi`` lies in ``[0, 2pi)``, so only the upper branch of that wrap applies.)
    """
    xp = _ops(pre)
    pre = wrap_angle(pre)
    obs = wrap_angle(obs)
    gap = xp.abs(obs - pre)
    turned = pre + PI
    turned = xp.where(turned >= PI, turned - TWO_PI, turned)
    pre = xp.where((gap > HALF_PI) & (gap < THREE_HALF_PI), turned, pre)
    big = xp.abs(obs - pre) >= THREE_HALF_PI
    pre = xp.where(big, xp.where(obs > 0, pre + TWO_PI, pre - TWO_PI), pre)
    return pre, obs


# compiled copies of the two angle formulas above, for one value in the caller's dtype (``angles
# = (pi, 2 pi, pi / 2, 3 pi / 2, ...)`` in that dtype: a Python float would promote float32)


@numba.njit(cache=True, nogil=True, inline="always")
def wrap_angle_scalar(a, pi, two_pi):
    """:func:`wrap_angle` of one value, compiled."""
    if a >= pi:
        return a - two_pi
    if a < -pi:
        return a + two_pi
    return a


@numba.njit(cache=True, nogil=True, inline="always")
def orientation_correction_scalar(pre, obs, angles):
    """:func:`orientation_correction` of one pair, compiled; returns ``(pre, obs)``."""
    pi, two_pi, half_pi, three_half_pi = angles[0], angles[1], angles[2], angles[3]
    pre, obs = wrap_angle_scalar(pre, pi, two_pi), wrap_angle_scalar(obs, pi, two_pi)
    gap = abs(obs - pre)
    turned = pre + pi
    if turned >= pi:
        turned = turned - two_pi
    if gap > half_pi and gap < three_half_pi:
        pre = turned
    if abs(obs - pre) >= three_half_pi:
        pre = pre + two_pi if obs > 0 else pre - two_pi
    return pre, obs


def yaw_difference_correction(diff):
    """AB3DMOT's ``diff_orientation_correction``: ``diff > pi/2 -> diff - pi``,
    ``diff < -pi/2 -> diff + pi``."""
    xp = _ops(diff)
    diff = xp.where(diff > HALF_PI, diff - PI, diff)
    return xp.where(diff < -HALF_PI, diff + PI, diff)


def _shape(a, b):
    return np.broadcast_shapes(tuple(a.shape[:-1]), tuple(b.shape[:-1]))
