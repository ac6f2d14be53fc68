"""Kalman filter: a float64 NumPy reference, the compact form, gradients, positive definiteness."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from trackenv import kalman as KF

Q_DIAG = np.array([1.0] * 7 + [0.01] * 3)


def _np_predict(x, P):
    F = np.eye(10)
    F[0, 7] = F[1, 8] = F[2, 9] = 1.0
    return F @ x, F @ P @ F.T + np.diag(Q_DIAG)


def _np_update(x, P, z, R, joseph):
    H = np.eye(7, 10)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    A = np.eye(10) - K @ H
    P = A @ P @ A.T + K @ R @ K.T if joseph else A @ P
    return x, P


def _random_problem(rng, batch):
    x = rng.normal(size=(batch, 10))
    P = np.stack([np.diag(rng.uniform(0.5, 20, 10)) for _ in range(batch)])
    z = rng.normal(size=(4, batch, 7))
    r = rng.uniform(0.2, 3, size=(4, batch, 7))
    return x, P, z, r


@pytest.mark.parametrize("joseph", [True, False])
def test_batched_filter_equals_numpy_reference(joseph):
    rng = np.random.default_rng(0)
    x, P, z, r = _random_problem(rng, 6)
    F = KF.transition_matrix()
    H = KF.observation_matrix()
    Q = KF.diag_matrix(Q_DIAG)
    q = torch.tensor(Q_DIAG)
    tx, tP = torch.tensor(x), torch.tensor(P)
    cx, cP = tx, KF.pack_covariance(tP)
    for t in range(4):
        ref = [_np_predict(x[b], P[b]) for b in range(6)]
        ref = [_np_update(xb, Pb, z[t, b], np.diag(r[t, b]), joseph) for b, (xb, Pb) in
               enumerate(ref)]
        x = np.stack([v[0] for v in ref])
        P = np.stack([v[1] for v in ref])
        tx, tP = KF.predict(tx, tP, F, Q)
        tx, tP = KF.update(tx, tP, torch.tensor(z[t]), torch.diag_embed(torch.tensor(r[t])), H,
                           joseph=joseph)
        cx, cP = KF.predict_cv(cx, cP, q)
        cx, cP = KF.update_cv(cx, cP, torch.tensor(z[t]), torch.tensor(r[t]), joseph=joseph)
        np.testing.assert_allclose(tx.numpy(), x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(tP.numpy(), P, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cx.numpy(), x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(KF.unpack_covariance(cP).numpy(), P, rtol=0, atol=1e-9)


def test_compact_form_rounds_like_the_matrix_form_in_float32():
    rng = np.random.default_rng(1)
    x, P, z, r = _random_problem(rng, 5)
    dt = torch.float32
    F, H = KF.transition_matrix(dtype=dt), KF.observation_matrix(dtype=dt)
    q = torch.tensor(Q_DIAG, dtype=dt)
    tx, tP = torch.tensor(x, dtype=dt), torch.tensor(P, dtype=dt)
    cx, cP = tx, KF.pack_covariance(tP)
    for t in range(4):
        tx, tP = KF.predict(tx, tP, F, torch.diag(q))
        tx, tP = KF.update(tx, tP, torch.tensor(z[t], dtype=dt),
                           torch.diag_embed(torch.tensor(r[t], dtype=dt)), H, joseph=False)
        cx, cP = KF.predict_cv(cx, cP, q)
        cx, cP = KF.update_cv(cx, cP, torch.tensor(z[t], dtype=dt), torch.tensor(r[t], dtype=dt),
                              joseph=False)
    torch.testing.assert_close(cx, tx, rtol=0, atol=1e-5)
    torch.testing.assert_close(KF.unpack_covariance(cP), tP, rtol=0, atol=1e-4)


def test_pack_unpack_round_trip_and_matrices():
    rng = np.random.default_rng(2)
    P = torch.tensor(_random_problem(rng, 3)[1])
    P[:, 0, 7] = P[:, 7, 0] = 0.3
    assert torch.equal(KF.unpack_covariance(KF.pack_covariance(P)), P)
    F = KF.transition_matrix()
    assert F[0, 7] == F[1, 8] == F[2, 9] == 1 and F.sum() == 13
    assert torch.equal(KF.observation_matrix(), torch.eye(7, 10, dtype=torch.float64))


def test_covariance_from_residuals():
    P0_def = KF.diag_matrix([1.0] * 10)
    s = torch.zeros(4, 10, dtype=torch.float64)
    P0, R = KF.covariance_from_residuals(s, P0_def, P0_def[:7, :7])
    assert torch.equal(P0, P0_def.expand(4, 10, 10))
    assert torch.equal(R, torch.eye(7, dtype=torch.float64).expand(4, 7, 7))
    s = torch.tensor([[0.5, -1.0, -0.95, 2.0, 0, 0, 0, 0.1, 0.2, 0.3]], dtype=torch.float64)
    P0, R = KF.covariance_from_residuals(s, P0_def, P0_def[:7, :7])
    d = torch.clamp((1 + s) ** 2, min=0.01)
    assert torch.equal(torch.diagonal(P0, dim1=-2, dim2=-1), d)
    assert torch.equal(torch.diagonal(R, dim1=-2, dim2=-1), d[:, :7])
    assert d[0, 1] == 0.01 and d[0, 2] == 0.01  # clamped
    ab = KF.diag_matrix([10.0] * 7 + [10000.0] * 3)
    P0, R = KF.covariance_from_residuals(torch.ones(1, 10, dtype=torch.float64), ab, torch.eye(7))
    torch.testing.assert_close(torch.diagonal(P0, dim1=-2, dim2=-1)[0, 7],
                               torch.tensor((100.0 + 1) ** 2, dtype=torch.float64))
    torch.testing.assert_close(torch.diagonal(R, dim1=-2, dim2=-1)[0, 0],
                               torch.tensor(4.0, dtype=torch.float64))


_PROJECTION = torch.rand(10, 10, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(5))


def _summary(x, P):
    """Few outputs keep gradcheck cheap (one backward pass per output): a random projection."""
    return x.sum(0), (P.sum(0)[..., None] * _PROJECTION).sum((0, 1))


@pytest.mark.parametrize("joseph", [True, False])
def test_gradcheck_predict_update_wrt_residuals(joseph):
    torch.manual_seed(0)
    x0 = torch.randn(2, 7, dtype=torch.float64)
    z = torch.randn(2, 2, 7, dtype=torch.float64)
    p0_diag = (1.0,) * 10
    q = torch.tensor(Q_DIAG)

    def run(s_birth, s_obs):
        p0 = KF.diagonal_from_residuals(s_birth, p0_diag, min_variance=0.01)
        x = torch.cat([x0, torch.zeros(2, 3, dtype=torch.float64)], -1)
        pc = torch.cat([p0, torch.zeros(2, 6, dtype=torch.float64)], -1)
        for t in range(2):
            x, pc = KF.predict_cv(x, pc, q)
            r = KF.diagonal_from_residuals(s_obs[t], p0_diag[:7], min_variance=0.01)
            x, pc = KF.update_cv(x, pc, z[t], r, joseph=joseph)
        return _summary(x, KF.unpack_covariance(pc))

    s_birth = (0.3 * torch.randn(2, 10, dtype=torch.float64)).requires_grad_()
    s_obs = (0.3 * torch.randn(2, 2, 7, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(run, (s_birth, s_obs), fast_mode=True)

    def run_full(s_birth, s_obs):  # the matrix form, through covariance_from_residuals
        P0_def = KF.diag_matrix(p0_diag)
        P, _ = KF.covariance_from_residuals(s_birth, P0_def, P0_def[:7, :7])
        x = torch.cat([x0, torch.zeros(2, 3, dtype=torch.float64)], -1)
        F, H, Q = KF.transition_matrix(), KF.observation_matrix(), KF.diag_matrix(Q_DIAG)
        for t in range(2):
            x, P = KF.predict(x, P, F, Q)
            _, R = KF.covariance_from_residuals(
                torch.cat([s_obs[t], torch.zeros(2, 3, dtype=torch.float64)], -1), P0_def,
                P0_def[:7, :7])
            x, P = KF.update(x, P, z[t], R, H, joseph=joseph)
        return _summary(x, P)

    if joseph:  # the matrix form once: it is the slow one
        assert torch.autograd.gradcheck(run_full, (s_birth, s_obs), fast_mode=True)


@settings(deadline=None, max_examples=25)
@given(
    st.lists(st.floats(0.05, 50.0), min_size=10, max_size=10),
    st.lists(st.lists(st.floats(0.01, 30.0), min_size=7, max_size=7), min_size=1, max_size=12),
    st.lists(st.booleans(), min_size=12, max_size=12),
    st.booleans(),
)
def test_covariance_stays_symmetric_positive_definite(p0, rs, observed, joseph):
    x = torch.zeros(1, 10, dtype=torch.float64)
    pc = torch.cat([torch.tensor([p0], dtype=torch.float64), torch.zeros(1, 6,
                                                                          dtype=torch.float64)], -1)
    q = torch.tensor(Q_DIAG)
    for t, r in enumerate(rs):
        x, pc = KF.predict_cv(x, pc, q)
        if observed[t]:
            z = torch.randn(1, 7, dtype=torch.float64)
            x, pc = KF.update_cv(x, pc, z, torch.tensor([r], dtype=torch.float64), joseph=joseph)
        P = KF.unpack_covariance(pc)[0]
        assert torch.allclose(P, P.T, rtol=1e-9, atol=1e-9 * float(P.abs().max()))
        eig = torch.linalg.eigvalsh((P + P.T) / 2)
        assert float(eig.min()) > 0


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("joseph", [True, False])
def test_compiled_rows_equal_the_compact_formulas_bitwise(dtype, joseph):
    """predict_cv_row / update_cv_row (numba) are the same IEEE operations as predict_cv /
    update_cv, in the filter's dtype."""
    rng = np.random.default_rng(3)
    n = 64
    x = rng.normal(size=(n, KF.DIM_X)).astype(dtype)
    pc = KF.pack_covariance(np.stack([np.diag(rng.uniform(0.1, 5.0, KF.DIM_X))] * n))
    pc[:, KF.UPPER:] = rng.uniform(-0.5, 0.5, (n, 2 * KF.N_VEL))
    pc = pc.astype(dtype)
    q, z = rng.uniform(0.01, 1.0, KF.DIM_X).astype(dtype), rng.normal(size=(n, 7)).astype(dtype)
    r = rng.uniform(0.1, 2.0, (n, 7)).astype(dtype)
    x_pred, pc_pred = KF.predict_cv(x, pc, q)
    x_upd, pc_upd = KF.update_cv(x_pred, pc_pred, z, r, joseph=joseph)
    for i in range(n):
        xo, po = np.empty_like(x[i]), np.empty_like(pc[i])
        KF.predict_cv_row(x[i], pc[i], q, xo, po)
        np.testing.assert_array_equal(xo, x_pred[i])
        np.testing.assert_array_equal(po, pc_pred[i])
        KF.update_cv_row(xo, po, z[i], r[i], joseph, dtype(1.0))
        np.testing.assert_array_equal(xo, x_upd[i])
        np.testing.assert_array_equal(po, pc_upd[i])
