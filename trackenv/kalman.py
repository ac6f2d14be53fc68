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

:func:`covariance_from_residuals` builds DMSTrack's learned ``P0`` and ``R`` from a network's
10-vector per detection.
"""

from __future__ import annotations

import numba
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


def diagonal_from_residuals(s, p0_diag, *, min_variance: float):
    """``d = (sqrt(p0_diag) + s)^2`` clamped to ``>= min_variance``; ``s (..., n)`` -> ``(..., n)``
    (numpy or torch, in ``s``'s dtype)."""
    xp = backend_for(s)
    base = xp.sqrt(xp.asarray(p0_diag, s.dtype))
    return xp.clamp_min((base + s) ** 2, min_variance)


def covariance_from_residuals(s, P0_def, R_def, *, min_variance: float = 0.01):
    """DMSTrack's learned covariances from residuals ``s (..., 10)``.

    ``d = (sqrt(diag(P0_def)) + s)^2`` clamped to ``>= min_variance``, ``P0 = diag(d)``
    ``(..., 10, 10)``; ``R = diag((sqrt(diag(R_def)) + s[:7])^2)`` clamped the same way
    ``(..., 7, 7)`` (with ``R_def = P0_def[:7, :7]``, as in DMSTrack, ``R = diag(d[:7])``).
    """
    d = diagonal_from_residuals(s, torch.diagonal(P0_def, dim1=-2, dim2=-1),
                                min_variance=min_variance)
    r = diagonal_from_residuals(s[..., :DIM_Z], torch.diagonal(R_def, dim1=-2, dim2=-1),
                                min_variance=min_variance)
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

