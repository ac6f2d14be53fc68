"""The extended Kalman filter of the motion models on a dense covariance ``P (..., n, n)``.

Constant velocity keeps its packed 16 entries (:mod:`trackenv.kalman`); the other models
(:mod:`trackenv.tracker.motion_models`) couple position, yaw, speed and turn, so their ``P`` is
dense. The observation is the box, ``H = [I7 | 0]`` for every model:

    predict:  x = f(x),  F = df/dx (at the old x),  P = F P F^T + Q
    update:   S = H P H^T + R = P[:7, :7] + R,   K = P H^T S^-1,   x = x + K y
              P = (I - K H) P                                    (simple form)
           or P = (I - K H) P (I - K H)^T + K R K^T                (Joseph form)

with ``y`` the innovation (the yaw's orientation-corrected, :mod:`trackenv.tracker.bank_forms`),
``Q = diag(q)``, ``R = diag(r)``. ``S`` is factored as ``L D L^T`` (``L`` unit lower-triangular;
no square root) and ``K^T = S^-1 H P`` solved by forward and back substitution; ``P`` is made
symmetric, ``(P + P^T) / 2``, after each step. Every product is summed in index order, so the
array form (:func:`predict_dense`, :func:`update_dense`: numpy or torch, differentiable, out of
place) and the compiled copies for one track (:func:`predict_dense_row`,
:func:`update_dense_row`) give the same bits (tested).
"""

from __future__ import annotations

import numba
import numpy as np

from trackenv.backend import backend_for
from trackenv.tracker.motion_models import HALF, MotionModel
from trackenv.tracker.motion_transitions import transition, transition_row

__all__ = ["predict_dense", "predict_dense_row", "update_dense", "update_dense_row",
           "dense_scratch", "diagonal_matrix", "rotated_covariance"]

DIM_Z = 7
_jit = numba.njit(cache=True, nogil=True, inline="always")


def _matmul(A, B):
    """``A (..., n, m) @ B (..., m, p)``, the sum over ``m`` in index order."""
    acc = A[..., :, 0:1] * B[..., 0:1, :]
    for k in range(1, A.shape[-1]):
        acc = acc + A[..., :, k:k + 1] * B[..., k:k + 1, :]
    return acc


def diagonal_matrix(values, n: int):
    """``diag(values) (..., n, n)`` of ``values (..., n)``."""
    xp = backend_for(values)
    flat = xp.scatter_columns(values, [i * (n + 1) for i in range(n)], n * n)
    return flat.reshape(tuple(values.shape[:-1]) + (n, n))


def _symmetric(P, mc):
    """``(P + P^T) / 2``."""
    return float(mc[HALF]) * (P + P.swapaxes(-1, -2))


def predict_dense(x, P, q, model: MotionModel, mc):
    """``x = f(x)``, ``P = F P F^T + diag(q)`` (symmetrized) for ``x (..., n)``, ``P (..., n,
    n)``, ``q (n,)``; the yaw is not wrapped here."""
    x_new, F = transition(x, model, mc)
    FP = _matmul(F, P)
    Q = diagonal_matrix(backend_for(x).broadcast_to(q, x.shape), x.shape[-1])
    P = _matmul(FP, F.swapaxes(-1, -2)) + Q
    return x_new, _symmetric(P, mc)


def _ldl(S):
    """``S (..., 7, 7) = L D L^T`` with ``L`` unit lower-triangular: its entries ``L[i][j]
    (...)`` (``i > j``) and ``D[j] (...)`` (no square root: numpy's, torch's and the compiled
    one are not all the same bits)."""
    L = [[None] * DIM_Z for _ in range(DIM_Z)]
    D = [None] * DIM_Z
    for j in range(DIM_Z):
        acc = S[..., j, j]
        for k in range(j):
            acc = acc - (L[j][k] * L[j][k]) * D[k]
        D[j] = acc
        for i in range(j + 1, DIM_Z):
            acc = S[..., i, j]
            for k in range(j):
                acc = acc - (L[i][k] * L[j][k]) * D[k]
            L[i][j] = acc / D[j]
    return L, D


def _solve(L, D, B):
    """``X = S^-1 B`` for ``B (..., 7, n)`` with ``S = L D L^T``: ``L Z = B`` forward, then
    ``L^T X = Z / D`` backward; returns the rows ``X[i] (..., n)``."""
    Z = []
    for i in range(DIM_Z):
        acc = B[..., i, :]
        for k in range(i):
            acc = acc - L[i][k][..., None] * Z[k]
        Z.append(acc)
    X = [None] * DIM_Z
    for i in range(DIM_Z - 1, -1, -1):
        acc = Z[i] / D[i][..., None]
        for k in range(i + 1, DIM_Z):
            acc = acc - L[k][i][..., None] * X[k]
        X[i] = acc
    return X


def update_dense(x, P, y, r, *, joseph: bool, mc):
    """The Kalman update with innovation ``y (..., 7)`` and ``R = diag(r)``, ``r (..., 7)``, of
    ``x (..., n)``, ``P (..., n, n)``; returns ``(x, P)`` (``P`` symmetrized)."""
    xp = backend_for(x)
    B = P[..., :DIM_Z, :]  # H P
    S = B[..., :DIM_Z] + diagonal_matrix(r, DIM_Z)  # S = H P H^T + R
    Kt = xp.stack(_solve(*_ldl(S), B), -2)  # K^T = S^-1 H P  (..., 7, n)
    Ky = Kt[..., 0, :] * y[..., 0:1]
    for j in range(1, DIM_Z):
        Ky = Ky + Kt[..., j, :] * y[..., j:j + 1]
    x = x + Ky  # x = x + K y
    W = P - _matmul(Kt.swapaxes(-1, -2), B)  # (I - K H) P
    if joseph:
        K = Kt.swapaxes(-1, -2)
        KR = K * r[..., None, :]
        W = (W - _matmul(W[..., :DIM_Z], Kt)) + _matmul(KR, Kt)  # ... (I - K H)^T + K R K^T
    return x, _symmetric(W, mc)


def rotated_covariance(P, alive, ego, pairs):
    """The covariances ``P (B, K, n, n)`` of the live tracks (``alive (B, K)``) of environments
    with a turning receiver (``ego (B, 5)``, :mod:`trackenv.geometry.ego_motion`) turned with
    the ground plane: ``P = G P G^T``, ``G`` the rotation by ``rot`` on the columns ``(0, 2)``
    and on each pair of ``pairs`` (velocity, acceleration), the identity elsewhere; ``cos``,
    ``sin`` taken once in float64 numpy (the same bits on both backends)."""
    xp = backend_for(P)
    motion = np.asarray(backend_for(ego).numpy(ego), np.float64)
    turning = alive & xp.asarray(motion[:, 3] != 0)[:, None]
    c = xp.asarray(np.cos(motion[:, 3])[:, None, None], P.dtype)  # (B, 1, 1)
    s = xp.asarray(np.sin(motion[:, 3])[:, None, None], P.dtype)
    n, turned = P.shape[-1], P
    for axis in (-2, -1):  # rows (G P), then columns ((G P) G^T)
        lines = [turned[..., i, :] if axis == -2 else turned[..., :, i] for i in range(n)]
        for i, j in ((0, 2), *pairs):
            a, b = lines[i], lines[j]
            lines[i], lines[j] = c * a - s * b, s * a + c * b
        turned = xp.stack(lines, axis)
    return xp.where(turning[..., None, None], turned, P)


# ----------------------------------------------------------------------------- compiled copies


@numba.njit(cache=True, nogil=True)
def dense_scratch(n, like):
    """Work arrays of the compiled rows for a state of length ``n`` in ``like``'s dtype: ``F``,
    ``T (n, n)``, ``x (n,)``, ``L (7, 7)``, ``X (7, n)``, ``W (n, n)``."""
    dt = like.dtype
    return (np.empty((n, n), dt), np.empty((n, n), dt), np.empty(n, dt),
            np.empty((DIM_Z, DIM_Z), dt), np.empty((DIM_Z, n), dt), np.empty((n, n), dt))


@_jit
def predict_dense_row(x, P, q, code, mc, scratch, x_out, P_out):
    """:func:`predict_dense` of one track, compiled: writes ``f(x)`` into ``x_out (n,)`` and
    ``F P F^T + diag(q)`` (symmetrized) into ``P_out (n, n)``."""
    F, T = scratch[0], scratch[1]
    n = x.shape[0]
    transition_row(x, code, mc, x_out, F)
    for i in range(n):
        for j in range(n):
            acc = F[i, 0] * P[0, j]
            for k in range(1, n):
                acc = acc + F[i, k] * P[k, j]
            T[i, j] = acc  # F P
    for i in range(n):
        for j in range(n):
            acc = T[i, 0] * F[j, 0]
            for k in range(1, n):
                acc = acc + T[i, k] * F[j, k]
            P_out[i, j] = acc + q[i] if i == j else acc + (q[i] - q[i])  # + diag(q)
    _symmetrize_row(P_out, mc)


@_jit
def _symmetrize_row(P, mc):
    """``P = (P + P^T) / 2`` in place (``a + b = b + a`` in IEEE arithmetic: one value per
    pair)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            value = mc[HALF] * (P[i, j] + P[j, i])
            P[i, j] = value
            P[j, i] = value
        P[i, i] = mc[HALF] * (P[i, i] + P[i, i])


@_jit
def update_dense_row(x, P, y, r, joseph, mc, scratch):
    """:func:`update_dense` of one track, compiled and in place: ``x (n,)``, ``P (n, n)``, the
    innovation ``y (7,)``, ``r (7,)``."""
    L, X, W = scratch[3], scratch[4], scratch[5]  # L (D on its diagonal), K^T, W
    n = x.shape[0]
    for j in range(DIM_Z):  # S = P[:7, :7] + diag(r) = L D L^T
        acc = P[j, j] + r[j]
        for k in range(j):
            acc = acc - (L[j, k] * L[j, k]) * L[k, k]
        L[j, j] = acc
        for i in range(j + 1, DIM_Z):
            acc = P[i, j] + (r[i] - r[i])
            for k in range(j):
                acc = acc - (L[i, k] * L[j, k]) * L[k, k]
            L[i, j] = acc / L[j, j]
    for i in range(DIM_Z):  # L Z = H P (Z kept in X)
        for col in range(n):
            acc = P[i, col]
            for k in range(i):
                acc = acc - L[i, k] * X[k, col]
            X[i, col] = acc
    for i in range(DIM_Z - 1, -1, -1):  # L^T K^T = Z / D
        for col in range(n):
            acc = X[i, col] / L[i, i]
            for k in range(i + 1, DIM_Z):
                acc = acc - L[k, i] * X[k, col]
            X[i, col] = acc
    for a in range(n):  # x = x + K y
        acc = X[0, a] * y[0]
        for j in range(1, DIM_Z):
            acc = acc + X[j, a] * y[j]
        x[a] = x[a] + acc
    for a in range(n):  # W = (I - K H) P
        for b in range(n):
            acc = X[0, a] * P[0, b]
            for j in range(1, DIM_Z):
                acc = acc + X[j, a] * P[j, b]
            W[a, b] = P[a, b] - acc
    for a in range(n):
        for b in range(n):
            if joseph:  # W (I - K H)^T + K R K^T
                acc = W[a, 0] * X[0, b]
                kr = (X[0, a] * r[0]) * X[0, b]
                for j in range(1, DIM_Z):
                    acc = acc + W[a, j] * X[j, b]
                    kr = kr + (X[j, a] * r[j]) * X[j, b]
                P[a, b] = (W[a, b] - acc) + kr
            else:
                P[a, b] = W[a, b]
    _symmetrize_row(P, mc)
