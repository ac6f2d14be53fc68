"""The transitions ``x' = f(x)`` of the motion models and their Jacobians ``F = df/dx``.

Equations and state layouts: :mod:`trackenv.tracker.motion_models`. Each model is written as an
array form (``x (..., n)`` numpy or torch, differentiable, out of place; :func:`transition`)
and a compiled copy for one track (:func:`transition_row`), the same IEEE operations in the same
order (tests/test_motion_models.py checks both bit for bit, the Jacobians against central
differences and the transitions against the textbook closed forms and a fine numerical
integration). Jacobian entries are listed as ``(row, column, value)``; ``F`` is the identity
plus them (no entry sits on the diagonal, so the sum is exact).
"""

from __future__ import annotations

import numba
import numpy as np

from trackenv.backend import backend_for
from trackenv.tracker.motion_models import (
    HALF,
    HEAD,
    LMIN,
    ONE,
    REAR,
    TWO,
    MotionModel,
    _sincos_scalar,
    arc_terms,
    arc_terms_scalar,
    sincos,
)

__all__ = ["transition", "transition_row"]

_jit = numba.njit(cache=True, nogil=True, inline="always")
_CONSTANT_ENTRIES = {  # entries of F that do not depend on x: (row, column, value)
    "ca": [(i, 7 + i, 1.0) for i in range(3)] + [(i, 10 + i, 0.5) for i in range(3)]
    + [(7 + i, 10 + i, 1.0) for i in range(3)],
    "ctrv": [(1, 8, 1.0), (3, 9, 1.0)],
    "ctra": [(1, 8, 1.0), (3, 9, 1.0), (7, 10, 1.0)],
    "bicycle": [(1, 8, 1.0), (7, 9, 1.0)],
}


def transition(x, model: MotionModel, mc):
    """``(f(x) (..., n), F (..., n, n))`` of ``model`` (not ``cv``) for states ``x (..., n)``
    with the constants ``mc`` (:func:`~trackenv.tracker.motion_models.model_constants`, numpy in
    ``x``'s dtype). The yaw is not wrapped here."""
    xp, n = backend_for(x), model.dim
    cols = [x[..., i] for i in range(n)]
    if model.name == "ca":
        entries = _ca_arrays(cols, mc)
    elif model.name == "bicycle":
        entries = _bicycle_arrays(cols, mc)
    else:
        entries = _turn_arrays(cols, mc, model.name == "ctra")
    base = np.eye(n)
    for r, c, v in _CONSTANT_ENTRIES[model.name]:
        base[r, c] = v
    F = xp.broadcast_to(xp.asarray(base.reshape(-1), x.dtype), tuple(x.shape[:-1]) + (n * n,))
    if entries:
        values = xp.stack([v for _, _, v in entries], -1)
        F = F + xp.scatter_columns(values, [r * n + c for r, c, _ in entries], n * n)
    return xp.stack(cols, -1), F.reshape(tuple(x.shape[:-1]) + (n, n))


def _ca_arrays(cols, mc):
    """Constant acceleration: ``p += v + a / 2``, ``v += a`` per axis (``cols`` rewritten);
    ``F`` is constant (no entries)."""
    half = float(mc[HALF])
    for i in range(3):
        cols[i] = (cols[i] + cols[7 + i]) + half * cols[10 + i]
        cols[7 + i] = cols[7 + i] + cols[10 + i]
    return []


def _turn_arrays(cols, mc, accel: bool):
    """CTRV (``accel`` False) / CTRA: ``cols`` rewritten with ``f(x)``; returns the Jacobian's
    entries that depend on ``x``."""
    half, h, two = float(mc[HALF]), float(mc[HEAD]), float(mc[TWO])
    ry, v, om = cols[3], cols[7], cols[9]
    u = half * om  # half the frame's turn
    sm, cm = sincos(ry + u)  # the mid-frame heading m
    su, cu = sincos(u)
    S, H = arc_terms(u, su, cu, mc)
    G = u * H
    if accel:
        a = cols[10]
        ha = half * a
        s = v + ha  # distance driven
        inner_x = (s * cm) * S - (ha * sm) * G  # dx
        inner_z = (s * sm) * S + (ha * cm) * G  # dz / h
        cols[7] = v + a
    else:
        s = v
        inner_x, inner_z = (s * cm) * S, (s * sm) * S
    d_om_x = -inner_z - (s * cm) * G  # d/dm + d/du of dx
    d_om_z = inner_x - (s * sm) * G  # ... of dz / h
    if accel:
        bend = S - two * H  # G'
        d_om_x = d_om_x - (ha * sm) * bend
        d_om_z = d_om_z + (ha * cm) * bend
    cols[0] = cols[0] + inner_x
    cols[1] = cols[1] + cols[8]
    cols[2] = cols[2] + h * inner_z
    cols[3] = ry + om
    entries = [(0, 3, -inner_z), (2, 3, h * inner_x), (0, 7, cm * S), (2, 7, h * (sm * S)),
               (0, 9, half * d_om_x), (2, 9, (half * h) * d_om_z)]
    if accel:
        entries += [(0, 10, half * (cm * S - sm * G)), (2, 10, (half * h) * (sm * S + cm * G))]
    return entries


def _bicycle_arrays(cols, mc):
    """Kinematic bicycle: ``cols`` rewritten with ``f(x)``; returns the Jacobian's entries that
    depend on ``x``."""
    xp = backend_for(cols[0])
    half, h = float(mc[HALF]), float(mc[HEAD])
    ry, length, v, a, beta = cols[3], cols[4], cols[7], cols[9], cols[10]
    long = length > float(mc[LMIN])
    lc = xp.where(long, length, float(mc[LMIN]) + 0 * length)
    lr = float(mc[REAR]) * lc
    sb, cb = sincos(beta)
    k = sb / lr  # curvature sin(beta) / l_r
    s = v + half * a  # distance driven
    dpsi = k * s
    u = half * dpsi
    sm, cm = sincos((ry + beta) + u)
    su, cu = sincos(u)
    S, H = arc_terms(u, su, cu, mc)
    G = u * H
    inner_x, inner_z = (s * cm) * S, (s * sm) * S  # dx, dz / h
    bx, bz = -((s * cm) * G), -((s * sm) * G)  # d/du of dx, dz / h
    hs, hk = half * s, half * k
    dk_x, dk_z = hs * (-inner_z + bx), hs * (inner_x + bz)  # d/dk
    ds_x = cm * S + hk * (-inner_z + bx)  # d/ds
    ds_z = sm * S + hk * (inner_x + bz)
    dk_beta = cb / lr
    dk_l = xp.where(long, -k / lc, 0 * k)
    cols[0] = cols[0] + inner_x
    cols[1] = cols[1] + cols[8]
    cols[2] = cols[2] + h * inner_z
    cols[3] = ry + dpsi
    cols[7] = v + a
    return [(0, 3, -inner_z), (2, 3, h * inner_x),
            (0, 7, ds_x), (2, 7, h * ds_z), (3, 7, k),
            (0, 9, half * ds_x), (2, 9, h * (half * ds_z)), (3, 9, hk),
            (0, 10, -inner_z + dk_x * dk_beta), (2, 10, h * (inner_x + dk_z * dk_beta)),
            (3, 10, s * dk_beta),
            (0, 4, dk_x * dk_l), (2, 4, h * (dk_z * dk_l)), (3, 4, s * dk_l)]


# ----------------------------------------------------------------------------- compiled copies


@_jit
def transition_row(x, code, mc, x_out, F_out):
    """:func:`transition` of one track, compiled: ``x (n,)`` -> ``x_out (n,)``, ``F_out (n,
    n)`` (``code``: :attr:`~trackenv.tracker.motion_models.MotionModel.code`)."""
    n = x.shape[0]
    for i in range(n):
        x_out[i] = x[i]
        for j in range(n):
            F_out[i, j] = mc[ONE] if i == j else mc[ONE] - mc[ONE]
    if code == 1:
        _ca_row(x, mc, x_out, F_out)
    elif code == 4:
        _bicycle_row(x, mc, x_out, F_out)
    else:
        _turn_row(x, mc, code == 3, x_out, F_out)


@_jit
def _ca_row(x, mc, x_out, F_out):
    for i in range(3):
        x_out[i] = (x[i] + x[7 + i]) + mc[HALF] * x[10 + i]
        x_out[7 + i] = x[7 + i] + x[10 + i]
        F_out[i, 7 + i] = mc[ONE]
        F_out[i, 10 + i] = mc[HALF]
        F_out[7 + i, 10 + i] = mc[ONE]


@_jit
def _turn_row(x, mc, accel, x_out, F_out):
    half, h, two = mc[HALF], mc[HEAD], mc[TWO]
    ry, v, om = x[3], x[7], x[9]
    u = half * om
    m = ry + u
    sm, cm = _sincos_scalar(m)
    su, cu = _sincos_scalar(u)
    S, H = arc_terms_scalar(u, su, cu, mc)
    G = u * H
    a, ha, s = mc[ONE] - mc[ONE], mc[ONE] - mc[ONE], v
    if accel:
        a = x[10]
        ha = half * a
        s = v + ha
        inner_x = (s * cm) * S - (ha * sm) * G
        inner_z = (s * sm) * S + (ha * cm) * G
        x_out[7] = v + a
    else:
        inner_x, inner_z = (s * cm) * S, (s * sm) * S
    d_om_x = -inner_z - (s * cm) * G
    d_om_z = inner_x - (s * sm) * G
    if accel:
        bend = S - two * H
        d_om_x = d_om_x - (ha * sm) * bend
        d_om_z = d_om_z + (ha * cm) * bend
        F_out[0, 10] = half * (cm * S - sm * G)
        F_out[2, 10] = (half * h) * (sm * S + cm * G)
        F_out[7, 10] = mc[ONE]
    x_out[0] = x[0] + inner_x
    x_out[1] = x[1] + x[8]
    x_out[2] = x[2] + h * inner_z
    x_out[3] = ry + om
    F_out[0, 3], F_out[2, 3] = -inner_z, h * inner_x
    F_out[0, 7], F_out[2, 7] = cm * S, h * (sm * S)
    F_out[0, 9], F_out[2, 9] = half * d_om_x, (half * h) * d_om_z
    F_out[1, 8], F_out[3, 9] = mc[ONE], mc[ONE]


@_jit
def _bicycle_row(x, mc, x_out, F_out):
    half, h = mc[HALF], mc[HEAD]
    ry, length, v, a, beta = x[3], x[4], x[7], x[9], x[10]
    long = length > mc[LMIN]
    lc = length if long else mc[LMIN]
    lr = mc[REAR] * lc
    sb, cb = _sincos_scalar(beta)
    k = sb / lr
    s = v + half * a
    dpsi = k * s
    u = half * dpsi
    m = (ry + beta) + u
    sm, cm = _sincos_scalar(m)
    su, cu = _sincos_scalar(u)
    S, H = arc_terms_scalar(u, su, cu, mc)
    G = u * H
    inner_x, inner_z = (s * cm) * S, (s * sm) * S
    bx, bz = -((s * cm) * G), -((s * sm) * G)
    hs, hk = half * s, half * k
    dk_x, dk_z = hs * (-inner_z + bx), hs * (inner_x + bz)
    ds_x = cm * S + hk * (-inner_z + bx)
    ds_z = sm * S + hk * (inner_x + bz)
    dk_beta = cb / lr
    dk_l = -k / lc if long else mc[ONE] - mc[ONE]
    x_out[0] = x[0] + inner_x
    x_out[1] = x[1] + x[8]
    x_out[2] = x[2] + h * inner_z
    x_out[3] = ry + dpsi
    x_out[7] = v + a
    F_out[0, 3], F_out[2, 3] = -inner_z, h * inner_x
    F_out[0, 7], F_out[2, 7], F_out[3, 7] = ds_x, h * ds_z, k
    F_out[0, 9], F_out[2, 9], F_out[3, 9] = half * ds_x, h * (half * ds_z), hk
    F_out[0, 10] = -inner_z + dk_x * dk_beta
    F_out[2, 10] = h * (inner_x + dk_z * dk_beta)
    F_out[3, 10] = s * dk_beta
    F_out[0, 4], F_out[2, 4], F_out[3, 4] = dk_x * dk_l, h * (dk_z * dk_l), s * dk_l
    F_out[1, 8], F_out[7, 9] = mc[ONE], mc[ONE]
