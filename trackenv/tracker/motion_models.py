"""Motion models beside constant velocity: state layouts, transitions and their Jacobians.

``TrackerConfig.motion_model`` names one of :data:`MOTION_MODELS`. Every state starts with the
box ``(x, y, z, ry, l, w, h)`` (what association, output, loss and features read as
``x[..., :7]``); ``dt = 1`` frame; ``(x, z)`` is the ground plane, ``y`` vertical, and a box of
yaw ``ry`` heads along ``(cos ry, h sin ry)`` in ``(x, z)`` with ``h`` the heading sign of
``TrackerConfig.motion_axes`` (:data:`trackenv.geometry.ego_motion.HEADING`: ``+1`` for the
V2V4Real files and ``trackenv synth``, ``-1`` for KITTI camera boxes).

| model | state after the box | transition (beside ``y += vy``) |
|---|---|---|
| ``cv`` | ``vx, vy, vz`` (10) | ``p += v`` (packed covariance, :mod:`trackenv.kalman`) |
| ``ca`` | ``vx, vy, vz, ax, ay, az`` (13) | ``p += v + a / 2``, ``v += a`` |
| ``ctrv`` | ``v, vy, w`` (10) | the arc of speed ``v`` and yaw rate ``w``, ``ry += w`` |
| ``ctra`` | ``v, vy, w, a`` (11) | the arc with ``v`` growing by ``a``, ``ry += w``, ``v += a`` |
| ``bicycle`` | ``v, vy, a, beta`` (11) | kinematic bicycle, slip angle ``beta``, ``l_r = 0.4 l`` |

**CTRA** (CTRV: ``a = 0``), exactly integrated over the frame with ``m = ry + w / 2`` (the
mid-frame yaw), ``u = w / 2``, ``s = v + a / 2`` (the distance driven):

    dx = s cos m S(u) - (a / 2) sin m G(u)            S(u) = sin u / u
    dz = h [s sin m S(u) + (a / 2) cos m G(u)]        G(u) = (sin u - u cos u) / u^2 = u H(u)

(``S' = -G``, ``G' = S - 2 H``); near ``w = 0`` (``|u| < 0.1``) ``S`` and ``H = G / u`` are their
Taylor series to ``u^8`` (exact to rounding), so the straight line is the limit without a
``0 / 0``. **Bicycle**: the path has constant curvature ``k = sin(beta) / l_r`` (``l_r = 0.4
max(l, 1 m)``), so over the frame ``dpsi = k s``, ``u = dpsi / 2``, ``m = ry + beta + u``:
``dx = s cos m S(u)``, ``dz = h s sin m S(u)``, ``ry += dpsi``, ``v += a``. **CA**: per axis
``p += v + a / 2``, ``v += a``.

Each formula is written twice: an array form (:func:`transition`, numpy or torch,
differentiable, out of place) and a compiled copy for one track (:func:`transition_row`,
numba), the same IEEE operations in the same order (tested bitwise). ``sin`` and ``cos`` come
from one compiled routine on both paths (:func:`sincos`; torch's gradient ``d sin = cos``,
``d cos = -sin``), since numpy's, torch's and libm's differ in the last bit. Constants come in
the filter's dtype (:func:`model_constants`: a Python float would promote float32 in numba).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from trackenv.backend import backend_for

__all__ = ["MOTION_MODELS", "MotionModel", "motion_model", "model_constants", "sincos",
           "arc_terms", "arc_terms_scalar", "ground_velocity", "ground_speed"]

MOTION_MODELS = ("cv", "ca", "ctrv", "ctra", "bicycle")
BICYCLE_REAR = 0.4  # l_r / l: rear axle to centre, a wheelbase of 0.8 l with the centre halfway
BICYCLE_MIN_LENGTH = 1.0  # m: l_r uses max(l, this)
SERIES_BELOW = 0.1  # |u| below which S and H are their series
_jit = numba.njit(cache=True, nogil=True)
_inline = numba.njit(cache=True, nogil=True, inline="always")

# model_constants' entries
HALF, ONE, HEAD, THRESH, TWO, REAR, LMIN = range(7)
_S_SERIES = (-1 / 6, 1 / 120, -1 / 5040, 1 / 362880)  # S = 1 + w (c1 + w (c2 + ...)), w = u^2
_H_SERIES = (1 / 3, -1 / 30, 1 / 840, -1 / 45360, 1 / 3991680)  # H = c0 + w (c1 + ...)
S0 = 7  # first S coefficient in model_constants
H0 = S0 + len(_S_SERIES)
CODES = {"ca": 1, "ctrv": 2, "ctra": 3, "bicycle": 4}


@dataclass(frozen=True)
class MotionModel:
    """A motion model's state layout and what the tracker needs to know of it."""

    name: str
    """one of :data:`MOTION_MODELS`"""
    motion: tuple[str, ...]
    """the state entries after the box, in order"""
    shared: int
    """how many of them take constant velocity's ``P0``, ``Q`` and residual entries (7, 8, 9
    in order: ``vx, vy, vz`` for ``ca``; ``v <- vx``, ``vy <- vy`` for the turning models)"""
    default_p0: tuple[float, ...]
    """``P0`` diagonal of the other entries (``TrackerConfig.motion_p0`` empty)"""
    default_q: tuple[float, ...]
    """``Q`` diagonal of the other entries (``TrackerConfig.motion_q`` empty)"""
    ground_pairs: tuple[tuple[int, int], ...]
    """columns ``(x-like, z-like)`` that turn with the ground plane (ego motion)"""
    yaw_follows_detection: bool
    """the orientation correction turns the state's yaw (``cv``, ``ca``) or only the
    innovation (turning models: their motion is expressed in the state's yaw)"""

    @property
    def dim(self) -> int:
        """The state's length."""
        return 7 + len(self.motion)

    @property
    def extra(self) -> int:
        """Entries beyond the shared ones (``motion_p0`` / ``motion_q`` lengths)."""
        return len(self.motion) - self.shared

    @property
    def dense(self) -> bool:
        """A dense covariance ``(n, n)`` (all but ``cv``, which keeps the packed 16 entries)."""
        return self.name != "cv"

    @property
    def code(self) -> int:
        """The compiled kernels' number of the model."""
        return CODES.get(self.name, 0)

    def state_diagonal(self, base, extra):
        """A state diagonal ``(..., n)`` of constant velocity's ``base (..., 10)`` (its box and
        shared entries) and the other entries ``extra (e,)`` (broadcast)."""
        xp = backend_for(base)
        tail = xp.broadcast_to(xp.asarray(extra, base.dtype), tuple(base.shape[:-1])
                               + (self.extra,))
        return xp.cat([base[..., :7 + self.shared], tail])


_MODELS = {
    "cv": MotionModel("cv", ("vx", "vy", "vz"), 3, (), (), ((7, 9),), True),
    "ca": MotionModel("ca", ("vx", "vy", "vz", "ax", "ay", "az"), 3, (0.01,) * 3, (1e-4,) * 3,
                      ((7, 9), (10, 12)), True),
    "ctrv": MotionModel("ctrv", ("v", "vy", "w"), 2, (0.01,), (1e-4,), (), False),
    "ctra": MotionModel("ctra", ("v", "vy", "w", "a"), 2, (0.01, 0.01), (1e-4, 1e-4), (), False),
    "bicycle": MotionModel("bicycle", ("v", "vy", "a", "beta"), 2, (0.01, 0.01), (1e-4, 1e-4),
                           (), False),
}


def motion_model(name: str) -> MotionModel:
    """The model named ``name`` (:data:`MOTION_MODELS`)."""
    if name not in _MODELS:
        raise ValueError(f"motion_model must be one of {MOTION_MODELS} ({name!r})")
    return _MODELS[name]


def model_constants(dtype, heading: float) -> np.ndarray:
    """The transitions' constants in ``dtype``: 1/2, 1, the heading sign, the series threshold,
    2, ``l_r / l``, the bicycle's minimum length, then the series coefficients of S and H."""
    return np.array([0.5, 1.0, heading, SERIES_BELOW, 2.0, BICYCLE_REAR, BICYCLE_MIN_LENGTH,
                     *_S_SERIES, *_H_SERIES], dtype=dtype)


# ----------------------------------------------------------------------------- sin and cos


@_inline
def _sincos_scalar(a):
    return math.sin(a), math.cos(a)


@_jit
def _sincos_loop(a, s, c):
    for i in range(a.size):
        s[i], c[i] = _sincos_scalar(a[i])


def _sincos_numpy(a: np.ndarray):
    flat = np.ascontiguousarray(a).reshape(-1)
    s, c = np.empty_like(flat), np.empty_like(flat)
    _sincos_loop(flat, s, c)
    return s.reshape(a.shape), c.reshape(a.shape)


class _SinCos(torch.autograd.Function):
    """``(sin a, cos a)`` from the compiled routine; ``d sin = cos da``, ``d cos = -sin da``."""

    @staticmethod
    def forward(ctx, a):
        s, c = (torch.from_numpy(v) for v in _sincos_numpy(a.detach().cpu().numpy()))
        ctx.save_for_backward(s, c)
        return s, c

    @staticmethod
    def backward(ctx, grad_s, grad_c):
        s, c = ctx.saved_tensors
        return grad_s * c - grad_c * s


def sincos(a):
    """``(sin a, cos a)`` of an array or tensor (differentiable), the compiled kernels' bits."""
    if isinstance(a, torch.Tensor):
        return _SinCos.apply(a)
    return _sincos_numpy(np.asarray(a))


# ----------------------------------------------------------------------------- S and H


def _series(w, coefficients):
    """``c0 + w (c1 + w (c2 + ...))`` (Horner, innermost first)."""
    acc = coefficients[-1]
    for c in coefficients[-2::-1]:
        acc = c + w * acc
    return acc


def arc_terms(u, su, cu, mc):
    """``(S, H)`` of ``u`` with ``(su, cu) = (sin u, cos u)``: ``S = sin u / u``, ``H = (sin u -
    u cos u) / u^3``, their series where ``|u| < 0.1`` (array form; no 0 / 0 in either branch
    nor in its gradient)."""
    xp = backend_for(u)
    one, small = float(mc[ONE]), xp.abs(u) < float(mc[THRESH])
    w = u * u
    s_series = one + w * _series(w, [float(c) for c in mc[S0:H0]])
    h_series = _series(w, [float(c) for c in mc[H0:]])
    safe = xp.where(small, one + 0 * u, u)
    return (xp.where(small, s_series, su / safe),
            xp.where(small, h_series, (su - safe * cu) / ((safe * safe) * safe)))


@_inline
def arc_terms_scalar(u, su, cu, mc):
    """:func:`arc_terms` of one value, compiled."""
    if abs(u) < mc[THRESH]:
        w = u * u
        s_acc = mc[S0 + 3]
        for i in range(2, -1, -1):
            s_acc = mc[S0 + i] + w * s_acc
        h_acc = mc[H0 + 4]
        for i in range(3, -1, -1):
            h_acc = mc[H0 + i] + w * h_acc
        return mc[ONE] + w * s_acc, h_acc
    return su / u, (su - u * cu) / ((u * u) * u)


# ----------------------------------------------------------------------------- ground velocity


def _course(x, P, model: MotionModel):
    """The direction of motion of a turning model: ``(angle, var(angle), cov(v, angle))``, the
    yaw (``ctrv``, ``ctra``) or yaw plus slip angle (``bicycle``)."""
    if model.name != "bicycle":
        return x[..., 3], P[..., 3, 3], P[..., 7, 3]
    var = (P[..., 3, 3] + P[..., 10, 10]) + (P[..., 3, 10] + P[..., 10, 3])
    return x[..., 3] + x[..., 10], var, P[..., 7, 3] + P[..., 7, 10]


def ground_velocity(x, P, model: MotionModel, mc):
    """``(v (..., 3), var (..., 3))``: a state's velocity ``(vx, vy, vz)`` per frame and the
    variances of its components (``J P J^T``'s diagonal, ``J = dv/dx``) for states ``x (...,
    n)`` and their covariances ``P`` (``cv``: packed ``(..., 16)``, else ``(..., n, n)``). The
    turning models move at speed ``v`` along their course ``c`` (:func:`_course`): ``(v cos c,
    vy, h v sin c)``, ``var_x = cos^2 P_vv + (v sin)^2 P_cc - 2 cos v sin P_vc``, ``var_z =
    sin^2 P_vv + (v cos)^2 P_cc + 2 sin v cos P_vc``."""
    xp = backend_for(x)
    if model.name == "cv":
        return x[..., 7:10], P[..., 7:10]
    if model.name == "ca":
        return x[..., 7:10], xp.stack([P[..., i, i] for i in (7, 8, 9)], -1)
    h, two = float(mc[HEAD]), float(mc[TWO])
    angle, p_cc, p_vc = _course(x, P, model)
    v, p_vv = x[..., 7], P[..., 7, 7]
    s, c = sincos(angle)
    vs, vc = v * s, v * c
    var_x = ((c * c) * p_vv + (vs * vs) * p_cc) - two * ((c * vs) * p_vc)
    var_z = ((s * s) * p_vv + (vc * vc) * p_cc) + two * ((s * vc) * p_vc)
    return (xp.stack([vc, x[..., 8], h * vs], -1),
            xp.stack([var_x, P[..., 8, 8], var_z], -1))


def ground_speed(x, model_name: str = "cv"):
    """``(...)`` ground-plane speed (m per frame) of states ``x (..., n)`` (numpy): ``hypot(vx,
    vz)`` (``cv``, ``ca``) or ``|v|`` (the turning models)."""
    if model_name in ("cv", "ca"):
        return np.hypot(x[..., 7], x[..., 9])
    return np.abs(x[..., 7])
