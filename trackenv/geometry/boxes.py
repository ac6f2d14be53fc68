"""Box conventions (file and internal order) and the yaw formulas (array forms, numpy or
torch, and their compiled copies for one value)."""

from __future__ import annotations

import math

import numba

from trackenv.backend import backend_for

FILE_TO_INTERNAL = (3, 4, 5, 6, 2, 1, 0)  # (h, w, l, x, y, z, ry) -> (x, y, z, ry, l, w, h)
INTERNAL_TO_FILE = (6, 5, 4, 0, 1, 2, 3)  # (x, y, z, ry, l, w, h) -> (h, w, l, x, y, z, ry)

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = math.pi / 2.0
THREE_HALF_PI = math.pi * 3.0 / 2.0


# ----------------------------------------------------------------------------- conventions


def file_to_internal(boxes):
    """``(..., 7)`` file order ``(h, w, l, x, y, z, ry)`` -> internal ``(x, y, z, ry, l, w, h)``."""
    return boxes[..., list(FILE_TO_INTERNAL)]


def internal_to_file(boxes):
    """``(..., 7)`` internal ``(x, y, z, ry, l, w, h)`` -> file order ``(h, w, l, x, y, z, ry)``."""
    return boxes[..., list(INTERNAL_TO_FILE)]


def wrap_angle(a):
    """One wrapping step each way: ``a >= pi -> a - 2pi``, ``a < -pi -> a + 2pi``."""
    xp = backend_for(a)
    return xp.where(a >= PI, a - TWO_PI, xp.where(a < -PI, a + TWO_PI, a))


def orientation_correction(pre, obs):
    """AB3DMOT's yaw correction before an update; returns ``(pre, obs)``, both ``(...)``.

    Wrap both; if ``pi/2 < |obs - pre| < 3pi/2`` then ``pre = wrap(pre + pi)``; then if
    ``|obs - pre| >= 3pi/2``, ``pre += 2pi`` when ``obs > 0`` else ``pre -= 2pi``. (After the
    first wrap ``pre + pi`` lies in ``[0, 2pi)``, so only the upper branch of that wrap applies.)
    """
    xp = backend_for(pre)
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
    xp = backend_for(diff)
    diff = xp.where(diff > HALF_PI, diff - PI, diff)
    return xp.where(diff < -HALF_PI, diff + PI, diff)

