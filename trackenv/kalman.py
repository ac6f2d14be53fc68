"""Constant-velocity Kalman filter of AB3DMOT / DMSTrack: pure, batched; differentiable on torch.

State ``x = (x, y, z, ry, l, w, h, vx, vy, vz)`` (10), observation ``z = (x, y, z, ry, l, w, h)``
(7), ``dt = 1`` frame: ``F = I10`` with ``F[0,7] = F[1,8] = F[2,9] = 1``, ``H = [I7 | 0]``.

Two equivalent forms:

- general: :func:`predict` / :func:`update` on ``x (..., 10)``, ``P (..., 10, 10)`` with any
  ``F``, ``Q``, ``H``, ``R`` (out of place, differentiable);
- compact (torch or numpy): with diagonal ``Q``, ``R`` and ``P0`` the constant-velocity
  structure keeps ``P`` zero except its diagonal and the position/velocity entries
  ``P[i, i+7]``, ``P[i+7, i]`` (``i < 3``). :func:`pack_covariance` keeps those 16 numbers
  ``(..., 16)`` =
  ``(diag (10), upper (3), lower (3))`` and :func:`predict_cv` / :func:`update_cv` do the same
  arithmetic elementwise, in the same order as the matrix products (each product entry has at
  most two non-zero terms), so they round like the matrix form. The tracker uses these; beside
  each stands its compiled copy for one track (:func:`predict_cv_row`, :func:`update_cv_row`,
  numba: the tracker's path without gradients), the same IEEE operations in the same order
  (tested bitwise equal).

:func:`diagonal_from_residuals` maps a network's residuals ``s`` onto learned variances by one of
:data:`RESIDUAL_MAPS` (DMSTrack's, or the one-to-one ``symlog`` map),
:func:`residuals_from_diagonal` is its inverse; :func:`covariance_from_residuals` builds
DMSTrack's learned ``P0`` and ``R`` from a network's 10-vector per detection.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from trackenv.backend import backend_for

__all__ = [
    "DIM_X",
    "DIM_Z",
    "transition_matrix",
    "observation_matrix",
    "diag_matrix",
    "predict",
    "update",
    "covariance_from_residuals",
    "diagonal_from_residuals",
    "diagonals_from_residuals",
    "residuals_from_diagonal",
    "RESIDUAL_MAPS",
    "pack_covariance",
    "unpack_covariance",
    "predict_cv",
    "predict_cv_row",
    "update_cv",
    "update_cv_row",
]

DIM_X = 10
DIM_Z = 7
N_VEL = 3  # velocities of x, y, z
N_PACKED = DIM_X + 2 * N_VEL  # diag, P[i, i+7], P[i+7, i]
# packed columns: P[j, j] at j, P[i, i+7] at UPPER + i, P[i+7, i] at LOWER + i (i < 3)
UPPER, LOWER = DIM_X, DIM_X + N_VEL
_jit = numba.njit(cache=True, nogil=True, inline="always")

_ROWS = list(range(DIM_X)) + list(range(N_VEL)) + list(range(DIM_Z, DIM_X))
_COLS = list(range(DIM_X)) + list(range(DIM_Z, DIM_X)) + list(range(N_VEL))
_FLAT = [r * DIM_X + c for r, c in zip(_ROWS, _COLS, strict=True)]


def transition_matrix(*, dtype=torch.float64, device=None) -> torch.Tensor:
    """``F (10, 10)``: identity with ``F[i, i+7] = 1`` for ``i < 3`` (constant velocity)."""
    f = torch.eye(DIM_X, dtype=dtype, device=device)
    f[range(N_VEL), range(DIM_Z, DIM_X)] = 1.0
    return f


def observation_matrix(*, dtype=torch.float64, device=None) -> torch.Tensor:
    """``H (7, 10) = [I7 | 0]``."""
    return torch.eye(DIM_Z, DIM_X, dtype=dtype, device=device)


def diag_matrix(values, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """``diag(values)``; ``values`` a sequence or a tensor ``(..., n)`` -> ``(..., n, n)``."""
    return torch.diag_embed(torch.as_tensor(values, dtype=dtype, device=device))


def predict(x, P, F, Q):
    """``x = F x``, ``P = F P F^T + Q``; ``x (..., n)``, ``P (..., n, n)``, ``F``, ``Q (n, n)``."""
    x = (F @ x.unsqueeze(-1)).squeeze(-1)
    P = (F @ P) @ F.transpose(-1, -2) + Q
    return x, P


def update(x, P, z, R, H, *, joseph: bool):
    """Kalman update with observation ``z (..., m)``, noise ``R (..., m, m)``, ``H (m, n)``.

    ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x = x + K (z - H x)``; the covariance is
    ``P = (I - K H) P (I - K H)^T + K R K^T`` (Joseph form) or ``P = (I - K H) P``.
    """
    Ht = H.transpose(-1, -2)
    S = (H @ P) @ Ht + R  # S = H P H^T + R
    K = (P @ Ht) @ torch.linalg.inv(S)  # K = P H^T S^-1
    y = z - (H @ x.unsqueeze(-1)).squeeze(-1)  # innovation z - H x
    x = x + (K @ y.unsqueeze(-1)).squeeze(-1)
    eye = torch.eye(P.shape[-1], dtype=P.dtype, device=P.device)
    A = eye - K @ H  # I - K H
    if joseph:
        P = (A @ P) @ A.transpose(-1, -2) + (K @ R) @ K.transpose(-1, -2)
    else:
        P = A @ P
    return x, P


# the maps of residuals s onto learned variances d (diagonal_from_residuals)
RESIDUAL_MAPS = ("symlog", "dmstrack")


def _check_map(residual_map: str) -> None:
    """A ValueError naming ``residual_map`` unless it is one of :data:`RESIDUAL_MAPS`."""
    if residual_map not in RESIDUAL_MAPS:
        raise ValueError(f"residual_map must be one of {RESIDUAL_MAPS}, got {residual_map!r}")


def _std_factor(s):
    """``f(s) = 1 + s`` (``s >= 0``), ``1 / (1 - s)`` (``s < 0``): ``log f(s) = sign(s) log(1 +
    |s|)`` (symlog). Strictly increasing from ``(-inf, inf)`` onto ``(0, inf)``, ``f(0) = 1``,
    ``f'(0) = 1`` from both sides, ``f(-s) = 1 / f(s)``. The branch not taken sees ``s``
    clamped to 0, so that neither branch divides by zero (nor its gradient)."""
    xp = backend_for(s)
    return xp.where(s >= 0, 1.0 + s, 1.0 / (1.0 - xp.where(s < 0, s, 0.0)))


def diagonal_from_residuals(s, p0_diag, *, min_variance: float, residual_map: str = "dmstrack"):
    """Learned variances ``d (..., n)`` of residuals ``s (..., n)`` around the default diagonal
    ``p0_diag (n,)``, clamped to ``>= min_variance`` (numpy or torch, in ``s``'s dtype).

    ``residual_map`` (:data:`RESIDUAL_MAPS`): ``"dmstrack"``, DMSTrack's ``d = (sqrt(p0_diag) +
    s)^2``, which is not one-to-one (``s`` and ``-2 sqrt(p0_diag) - s`` give the same ``d``);
    ``"symlog"``, ``d = p0_diag f(s)^2`` (:func:`_std_factor`), i.e. ``log sqrt(d) = log
    sqrt(p0_diag) + sign(s) log(1 + |s|)``: a log-std residual, one-to-one, relative (the same
    ``s`` scales every component's std by the same factor), ``s = 0`` gives ``p0_diag`` exactly,
    ``-s`` the inverse factor, and with ``p0_diag = 1`` (the ``dmstrack`` preset) ``s >= 0``
    gives DMSTrack's numbers. It is built from ``+``, ``-``, ``*``, ``/`` only, which numpy and
    torch round alike (the two backends must give the same bits); their ``exp`` (an exact
    log-std map) differs in the last bit on ~40 % of float32 inputs, and torch's float32
    ``sqrt`` on ~16 %."""
    _check_map(residual_map)
    if residual_map == "dmstrack":
        xp = backend_for(s)
        base = xp.sqrt(xp.asarray(p0_diag, s.dtype))
        return xp.clamp_min((base + s) ** 2, min_variance)  # d = (sqrt(p0) + s)^2
    f = _std_factor(s)
    return _scaled_variance(p0_diag, f * f, min_variance)


def _scaled_variance(p0_diag, f2, min_variance: float):
    """``d = p0_diag f(s)^2`` clamped to ``>= min_variance`` (the ``symlog`` map), from the
    squared factors ``f2 (..., n)``."""
    xp = backend_for(f2)
    return xp.clamp_min(xp.asarray(p0_diag, f2.dtype) * f2, min_variance)  # d = p0 f(s)^2


def diagonals_from_residuals(s, p0_diag, r_diag, *, min_variance: float,
                             residual_map: str = "dmstrack"):
    """``(p0 (..., 10), r (..., 7))``: :func:`diagonal_from_residuals` of ``s (..., 10)``
    around ``p0_diag`` and of ``s[..., :7]`` around ``r_diag`` (a detection's ``P0`` and ``R``
    diagonals), the same numbers, the ``symlog`` factor computed once for both."""
    _check_map(residual_map)
    xp = backend_for(s)
    if residual_map == "dmstrack":
        return xp.form(_dmstrack_compiled, _dmstrack_arrays)(s, p0_diag, r_diag, min_variance)
    return xp.form(_symlog_compiled, _symlog_arrays)(s, p0_diag, r_diag, min_variance)


def _dmstrack_arrays(s, p0_diag, r_diag, min_variance: float):
    """The ``dmstrack`` branch of :func:`diagonals_from_residuals` in array operations."""
    return (diagonal_from_residuals(s, p0_diag, min_variance=min_variance),
            diagonal_from_residuals(s[..., :DIM_Z], r_diag, min_variance=min_variance))


def _dmstrack_compiled(s, p0_diag, r_diag, min_variance: float):
    """:func:`_dmstrack_arrays` in one compiled loop (numpy; :func:`_dmstrack_kernel`)."""
    dt = s.dtype
    flat = np.ascontiguousarray(s).reshape(-1, s.shape[-1])
    p0, r = _dmstrack_kernel(flat, np.sqrt(np.asarray(p0_diag, dt)),
                             np.sqrt(np.asarray(r_diag, dt)), np.array([min_variance], dt))
    return p0.reshape(s.shape), r.reshape(s.shape[:-1] + (DIM_Z,))


@numba.njit(cache=True, nogil=True)
def _dmstrack_kernel(s, p0_std, r_std, consts):
    """``(p0 (M, n), r (M, 7))`` of ``s (M, n)``, entry by entry the IEEE operations of
    :func:`_dmstrack_arrays` in ``s``'s dtype (``p0_std``, ``r_std``: the square roots of the
    default diagonals; ``consts = (min_variance,)`` in it): ``v = std + s``, ``d = v v``,
    ``max(d, min_variance)`` (nan kept, as ``np.maximum``)."""
    low = consts[0]
    p0, r = np.empty_like(s), np.empty((s.shape[0], DIM_Z), s.dtype)
    for i in range(s.shape[0]):
        for j in range(s.shape[1]):
            v = p0_std[j] + s[i, j]
            d = v * v
            p0[i, j] = low if d < low else d
            if j < DIM_Z:
                v = r_std[j] + s[i, j]
                d = v * v
                r[i, j] = low if d < low else d
    return p0, r


def _symlog_arrays(s, p0_diag, r_diag, min_variance: float):
    """The ``symlog`` branch of :func:`diagonals_from_residuals` in array operations."""
    f = _std_factor(s)
    f2 = f * f
    return (_scaled_variance(p0_diag, f2, min_variance),
            _scaled_variance(r_diag, f2[..., :DIM_Z], min_variance))


def _symlog_compiled(s, p0_diag, r_diag, min_variance: float):
    """:func:`_symlog_arrays` in one compiled loop (numpy; :func:`_symlog_kernel`)."""
    dt = s.dtype
    flat = np.ascontiguousarray(s).reshape(-1, s.shape[-1])
    p0, r = _symlog_kernel(flat, np.asarray(p0_diag, dt), np.asarray(r_diag, dt),
                           np.array([1.0, min_variance], dt))
    return p0.reshape(s.shape), r.reshape(s.shape[:-1] + (DIM_Z,))


@numba.njit(cache=True, nogil=True)
def _symlog_kernel(s, p0_diag, r_diag, consts):
    """``(p0 (M, n), r (M, 7))`` of ``s (M, n)``, entry by entry the IEEE operations of
    :func:`_symlog_arrays` in ``s``'s dtype (``consts = (1, min_variance)`` in it): ``f = 1 +
    s`` (``s >= 0``) or ``1 / (1 - s)``, ``d = p0 (f f)``, ``max(d, min_variance)`` (nan
    kept, as ``np.maximum``)."""
    one, low = consts[0], consts[1]
    p0, r = np.empty_like(s), np.empty((s.shape[0], DIM_Z), s.dtype)
    for i in range(s.shape[0]):
        for j in range(s.shape[1]):
            v = s[i, j]
            f = one + v if v >= 0 else one / (one - v)
            f2 = f * f
            d = p0_diag[j] * f2
            p0[i, j] = low if d < low else d
            if j < DIM_Z:
                d = r_diag[j] * f2
                r[i, j] = low if d < low else d
    return p0, r


def residuals_from_diagonal(d, p0_diag, *, residual_map: str):
    """The inverse of :func:`diagonal_from_residuals` on variances ``d (..., n) >= min_variance``
    (numpy or torch): ``"dmstrack"``: ``s = sqrt(d) - sqrt(p0_diag)`` (the branch ``s >=
    -sqrt(p0_diag)``); ``"symlog"``: ``s = g - 1`` (``g >= 1``), ``1 - 1 / g`` (``g < 1``) with
    ``g = sqrt(d / p0_diag)`` (``f^-1``)."""
    _check_map(residual_map)
    xp = backend_for(d)
    if residual_map == "dmstrack":
        return xp.sqrt(d) - xp.sqrt(xp.asarray(p0_diag, d.dtype))
    g = xp.sqrt(d / xp.asarray(p0_diag, d.dtype))
    return xp.where(g >= 1, g - 1.0, 1.0 - 1.0 / g)


def covariance_from_residuals(s, P0_def, R_def, *, min_variance: float = 0.01):
    """DMSTrack's learned covariances from residuals ``s (..., 10)``.

    ``d = (sqrt(diag(P0_def)) + s)^2`` clamped to ``>= min_variance``, ``P0 = diag(d)``
    ``(..., 10, 10)``; ``R = diag((sqrt(diag(R_def)) + s[:7])^2)`` clamped the same way
    ``(..., 7, 7)`` (with ``R_def = P0_def[:7, :7]``, as in DMSTrack, ``R = diag(d[:7])``).
    """
    d = diagonal_from_residuals(s, torch.diagonal(P0_def, dim1=-2, dim2=-1),
                                min_variance=min_variance, residual_map="dmstrack")
    r = diagonal_from_residuals(s[..., :DIM_Z], torch.diagonal(R_def, dim1=-2, dim2=-1),
                                min_variance=min_variance, residual_map="dmstrack")
    return torch.diag_embed(d), torch.diag_embed(r)


# ----------------------------------------------------------------------------- compact form


def pack_covariance(P):
    """``P (..., 10, 10)`` -> ``(..., 16)``: diagonal, ``P[i, i+7]``, ``P[i+7, i]`` (``i < 3``)."""
    return P.reshape(tuple(P.shape[:-2]) + (DIM_X * DIM_X,))[..., _FLAT]


def unpack_covariance(packed):
    """Inverse of :func:`pack_covariance`: ``(..., 16)`` -> ``(..., 10, 10)`` (zeros elsewhere)."""
    flat = backend_for(packed).scatter_columns(packed, _FLAT, DIM_X * DIM_X)
    return flat.reshape(tuple(packed.shape[:-1]) + (DIM_X, DIM_X))


def _cat(parts):
    """Concatenate on the last axis; numpy arrays or torch tensors (the compact form runs on
    both: numpy is the tracker's path without gradients)."""
    return backend_for(parts[0]).cat(parts)


def predict_cv(x, Pc, q):
    """Constant-velocity prediction on the compact covariance ``Pc (..., 16)``, ``q (10,)`` diag Q.

    ``F P F^T`` entry by entry, for ``i < 3`` with ``p, u, l, v = P[i,i], P[i,i+7], P[i+7,i],
    P[i+7,i+7]``: ``[i,i] = (p + l) + (u + v)``, ``[i,i+7] = u + v``, ``[i+7,i] = l + v``,
    ``[i+7,i+7] = v``; then ``+ Q`` on the diagonal.
    """
    pos, vel = x[..., :N_VEL], x[..., DIM_Z:]
    x = _cat([pos + vel, x[..., N_VEL:]])  # x = F x
    p, rest, v = Pc[..., :N_VEL], Pc[..., N_VEL:DIM_Z], Pc[..., DIM_Z:DIM_X]
    u, lo = Pc[..., DIM_X:DIM_X + N_VEL], Pc[..., DIM_X + N_VEL:]
    uv = u + v
    diag = _cat([(p + lo) + uv, rest, v]) + q
    Pc = _cat([diag, uv, lo + v])
    return x, Pc


@_jit
def predict_cv_row(x, pc, q, x_out, pc_out):
    """:func:`predict_cv` of one track, compiled: ``x (10,)``, ``pc (16,)``, ``q (10,)`` in the
    filter's dtype; writes ``F x`` into ``x_out`` and ``F P F^T + Q`` into ``pc_out``."""
    for i in range(DIM_X):
        x_out[i] = x[i]
    for i in range(N_VEL):
        x_out[i] = x[i] + x[DIM_Z + i]  # x = F x
        uv = pc[UPPER + i] + pc[DIM_Z + i]  # u + v
        pc_out[i] = ((pc[i] + pc[LOWER + i]) + uv) + q[i]  # (p + l) + (u + v) + q
        pc_out[UPPER + i] = uv
        pc_out[LOWER + i] = pc[LOWER + i] + pc[DIM_Z + i]  # l + v
    for i in range(N_VEL, DIM_X):
        pc_out[i] = pc[i] + q[i]


def update_cv(x, Pc, z, r, *, joseph: bool):
    """Kalman update on the compact covariance; ``z (..., 7)``, ``r (..., 7)`` = diag R.

    ``S = diag(P[:7,:7]) + r`` (diagonal), ``S^-1 = 1 / S``, ``K[j,j] = P[j,j] S^-1_j``,
    ``K[i+7,i] = P[i+7,i] S^-1_i``; ``x = x + K (z - H x)``; ``P = (I - K H) P`` or the
    Joseph form ``(I - K H) P (I - K H)^T + K R K^T``, entry by entry.
    """
    pz = Pc[..., :DIM_Z]
    v = Pc[..., DIM_Z:DIM_X]
    u, lo = Pc[..., DIM_X:DIM_X + N_VEL], Pc[..., DIM_X + N_VEL:]
    s_inv = 1.0 / (pz + r)  # S^-1 (diagonal)
    k = pz * s_inv  # K[j, j]
    kv = lo * s_inv[..., :N_VEL]  # K[i+7, i]
    y = z - x[..., :DIM_Z]  # z - H x
    x = x + _cat([k * y, kv * y[..., :N_VEL]])
    a = 1.0 - k  # (I - K H)[j, j]
    b = -kv  # (I - K H)[i+7, i]
    p3 = pz[..., :N_VEL]
    if joseph:
        ap = a * pz  # (A P)[j, j]
        ap3, a3 = ap[..., :N_VEL], a[..., :N_VEL]
        lo_ap = b * p3 + lo  # (A P)[i+7, i]
        k3, r3 = k[..., :N_VEL], r[..., :N_VEL]
        kr, kvr = k * r, kv * r3  # (K R)[j, j], (K R)[i+7, i]
        diag7 = ap * a + kr * k
        up = (ap3 * b + a3 * u) + kr[..., :N_VEL] * kv
        low = lo_ap * a3 + kvr * k3
        vel = (lo_ap * b + (b * u + v)) + kvr * kv
    else:
        diag7 = a * pz
        up = a[..., :N_VEL] * u
        low = b * p3 + lo
        vel = b * u + v
    Pc = _cat([diag7, vel, up, low])
    return x, Pc


@_jit
def update_cv_row(x, pc, z, r, joseph, one):
    """:func:`update_cv` of one track, compiled and in place: ``x (10,)``, ``pc (16,)``,
    ``z (7,)``, ``r (7,)`` and ``one`` (1 in the filter's dtype: a float literal would promote
    float32 to float64). The velocity blocks read the old ``P`` before the diagonal changes."""
    for j in range(DIM_Z):
        s_inv = one / (pc[j] + r[j])  # S^-1 = 1 / (P_jj + R_jj)
        y = z[j] - x[j]  # z - H x
        if j < N_VEL:
            x[DIM_Z + j] = x[DIM_Z + j] + (pc[LOWER + j] * s_inv) * y  # K[j+7, j] y
        x[j] = x[j] + (pc[j] * s_inv) * y  # K[j, j] y
    for i in range(N_VEL):
        s_inv = one / (pc[i] + r[i])
        k, kv = pc[i] * s_inv, pc[LOWER + i] * s_inv  # K[i, i], K[i+7, i]
        a, b = one - k, -kv  # (I - K H)[i, i], (I - K H)[i+7, i]
        p3, u, lo, v = pc[i], pc[UPPER + i], pc[LOWER + i], pc[DIM_Z + i]
        if joseph:
            ap, kr, kvr = a * p3, k * r[i], kv * r[i]
            lo_ap = b * p3 + lo  # (A P)[i+7, i]
            pc[UPPER + i] = (ap * b + a * u) + kr * kv
            pc[LOWER + i] = lo_ap * a + kvr * k
            pc[DIM_Z + i] = (lo_ap * b + (b * u + v)) + kvr * kv
        else:
            pc[UPPER + i] = a * u
            pc[LOWER + i] = b * p3 + lo
            pc[DIM_Z + i] = b * u + v
    for j in range(DIM_Z):
        k = pc[j] * (one / (pc[j] + r[j]))
        a = one - k
        if joseph:
            pc[j] = (a * pc[j]) * a + (k * r[j]) * k
        else:
            pc[j] = a * pc[j]

