"""Motion models: each transition against its textbook form and a fine numerical integration,
the Jacobians against central differences and autograd, the compiled copies bit for bit, the
dense EKF against the matrix formulas, gradcheck, and the near-zero yaw rate."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trackenv.tracker import motion_models as mm
from trackenv.tracker.dense_kalman import (
    dense_scratch,
    predict_dense,
    predict_dense_row,
    rotated_covariance,
    update_dense,
    update_dense_row,
)
from trackenv.tracker.motion_transitions import transition, transition_row

DENSE = ("ca", "ctrv", "ctra", "bicycle")
MC64 = mm.model_constants(np.float64, 1.0)


def _state(name, **values):
    """A state of model ``name`` with the box ``(1, 2, 3, 0.3, 4.5, 1.8, 1.5)`` and ``values``."""
    model = mm.motion_model(name)
    x = np.zeros(model.dim)
    x[:7] = (1.0, 2.0, 3.0, 0.3, 4.5, 1.8, 1.5)
    for key, value in values.items():
        x[7 + model.motion.index(key)] = value
    return x


def _f(x, name, mc=MC64):
    return transition(np.asarray(x, np.float64)[None], mm.motion_model(name), mc)[0][0]


def _rk4(rate, y, steps=2000):
    """``y(1)`` of ``dy/dt = rate(y)`` by classical Runge-Kutta."""
    dt = 1.0 / steps
    for _ in range(steps):
        k1 = rate(y)
        k2 = rate(y + 0.5 * dt * k1)
        k3 = rate(y + 0.5 * dt * k2)
        k4 = rate(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_constant_acceleration_by_hand():
    x = _state("ca", vx=2.0, vy=0.5, vz=-1.0, ax=0.4, ay=0.0, az=0.2)
    expected = [1 + 2 + 0.2, 2 + 0.5, 3 - 1 + 0.1, 0.3, 4.5, 1.8, 1.5, 2.4, 0.5, -0.8, 0.4, 0.0,
                0.2]
    np.testing.assert_allclose(_f(x, "ca"), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("heading", [1.0, -1.0])
@pytest.mark.parametrize("w", [0.3, -0.7, 1.5])
def test_ctrv_is_the_textbook_arc(heading, w):
    # Schubert et al. 2008: x + v/w (sin(t + w) - sin t), y + v/w (cos t - cos(t + w)), with the
    # course t = h ry in the ground plane (x, z)
    v, ry = 1.3, 0.3
    out = _f(_state("ctrv", v=v, vy=0.2, w=w), "ctrv", mm.model_constants(np.float64, heading))
    t, wt = heading * ry, heading * w
    np.testing.assert_allclose(out[[0, 1, 2, 3]], [1 + v / wt * (math.sin(t + wt) - math.sin(t)),
                                                   2.2,
                                                   3 + v / wt * (math.cos(t) - math.cos(t + wt)),
                                                   ry + w], rtol=0, atol=1e-14)
    np.testing.assert_allclose(out[4:], _state("ctrv", v=v, vy=0.2, w=w)[4:], atol=0)


@pytest.mark.parametrize("w", [0.4, -1.1])
def test_ctra_is_the_textbook_closed_form_and_its_ode(w):
    v, a, ry = 1.2, 0.3, 0.3
    out = _f(_state("ctra", v=v, w=w, a=a), "ctra")
    c0, s0, c1, s1 = math.cos(ry), math.sin(ry), math.cos(ry + w), math.sin(ry + w)
    dx = ((v * w + a * w) * s1 + a * c1 - v * w * s0 - a * c0) / w ** 2  # Schubert et al. 2008
    dz = ((-v * w - a * w) * c1 + a * s1 + v * w * c0 - a * s0) / w ** 2
    np.testing.assert_allclose(out[[0, 2, 3, 7]], [1 + dx, 3 + dz, ry + w, v + a], atol=1e-14)
    # dx/dt = v cos(ry), dz/dt = v sin(ry), dry/dt = w, dv/dt = a
    ode = _rk4(lambda y: np.array([y[3] * math.cos(y[2]), y[3] * math.sin(y[2]), w, a]),
               np.array([1.0, 3.0, ry, v]))
    np.testing.assert_allclose(out[[0, 2, 3, 7]], ode, atol=1e-11)


@pytest.mark.parametrize(("beta", "a", "length"), [(0.1, 0.0, 4.5), (-0.25, 0.4, 4.5),
                                                   (0.2, -0.3, 0.6)])
def test_bicycle_is_the_kinematic_bicycle_ode(beta, a, length):
    # Kong et al. 2015 (centre of gravity, slip angle beta): x' = v cos(psi + beta), z' = v
    # sin(psi + beta), psi' = v sin(beta) / l_r, v' = a; l_r = 0.4 max(l, 1 m)
    v, ry = 1.4, 0.3
    x = _state("bicycle", v=v, a=a, beta=beta)
    x[4] = length
    out = _f(x, "bicycle")
    lr = mm.BICYCLE_REAR * max(length, mm.BICYCLE_MIN_LENGTH)
    ode = _rk4(lambda y: np.array([y[3] * math.cos(y[2] + beta), y[3] * math.sin(y[2] + beta),
                                   y[3] * math.sin(beta) / lr, a]),
               np.array([1.0, 3.0, ry, v]))
    np.testing.assert_allclose(out[[0, 2, 3, 7]], ode, atol=1e-11)


@pytest.mark.parametrize("name", ["ctrv", "ctra"])
def test_zero_yaw_rate_is_the_straight_line_and_the_series_joins_the_closed_form(name):
    x = _state(name, v=1.5, w=0.0, **({"a": 0.2} if name == "ctra" else {}))
    s = 1.5 + (0.1 if name == "ctra" else 0.0)
    out = _f(x, name)
    np.testing.assert_allclose(out[[0, 2]], [1 + s * math.cos(0.3), 3 + s * math.sin(0.3)],
                               atol=1e-15)
    for w in (0.01, 0.2 - 1e-12, 0.2, 0.2 + 1e-12, 0.05):  # |w / 2| < 0.1: the series
        a = 0.2 if name == "ctra" else 0.0
        x[9] = w
        c0, s0, c1, s1 = math.cos(0.3), math.sin(0.3), math.cos(0.3 + w), math.sin(0.3 + w)
        dx = ((1.5 * w + a * w) * s1 + a * c1 - 1.5 * w * s0 - a * c0) / w ** 2
        tol = 1e-15 / w ** 2 + 1e-14  # the closed form loses eps / w^2
        assert abs(_f(x, name)[0] - (1 + dx)) < tol, w


def _random_states(name, rng, count, dtype=np.float64):
    model = mm.motion_model(name)
    x = rng.normal(size=(count, model.dim)) * 0.8
    x[:, 4] = rng.uniform(0.3, 8.0, count)  # lengths below the bicycle's minimum too
    x[:, 7] = rng.uniform(-3, 3, count)
    turn = {"ctrv": 9, "ctra": 9, "bicycle": 10}.get(name)
    if turn is not None:  # yaw rates / slip angles near and at zero, and across the series
        x[:4, turn] = (0.0, 1e-9, 0.2, -0.2 + 1e-7)
    return x.astype(dtype)


@pytest.mark.parametrize("name", DENSE)
@pytest.mark.parametrize("heading", [1.0, -1.0])
def test_jacobian_equals_central_differences_and_autograd(name, heading):
    model, mc = mm.motion_model(name), mm.model_constants(np.float64, heading)
    x = _random_states(name, np.random.default_rng(3), 12)
    x = x[np.abs(x[:, 4] - mm.BICYCLE_MIN_LENGTH) > 1e-3]  # not on the clamp's kink
    F = transition(x, model, mc)[1]
    eps = 1e-6
    for j in range(model.dim):
        step = np.zeros(model.dim)
        step[j] = eps
        central = (transition(x + step, model, mc)[0] - transition(x - step, model, mc)[0]) / (
            2 * eps)
        np.testing.assert_allclose(F[..., j], central, atol=2e-8, err_msg=f"column {j}")
    for row in x:
        auto = torch.autograd.functional.jacobian(
            lambda t: transition(t[None], model, mc)[0][0], torch.from_numpy(row))
        np.testing.assert_allclose(transition(row[None], model, mc)[1][0], auto.numpy(),
                                   atol=1e-13)


@pytest.mark.parametrize("name", DENSE)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_compiled_transition_and_filter_rows_equal_the_array_forms_bitwise(name, dtype):
    rng = np.random.default_rng(1)
    model, mc = mm.motion_model(name), mm.model_constants(dtype, -1.0)
    n, count = model.dim, 16
    x = _random_states(name, rng, count, dtype)
    A = rng.normal(size=(count, n, n))
    P = (A @ A.swapaxes(1, 2) / n + np.eye(n)).astype(dtype)
    q = rng.uniform(0.01, 1.0, n).astype(dtype)
    y = rng.normal(size=(count, 7)).astype(dtype)
    r = rng.uniform(0.2, 2.0, (count, 7)).astype(dtype)
    x_row, F_row, P_row = np.empty_like(x), np.empty((count, n, n), dtype), np.empty_like(P)
    scratch = dense_scratch(n, x)
    for i in range(count):
        transition_row(x[i], model.code, mc, x_row[i], F_row[i])
    for xp_wrap in (np.asarray, torch.from_numpy):
        f_x, F = transition(xp_wrap(x), model, mc)
        np.testing.assert_array_equal(np.asarray(f_x), x_row)
        np.testing.assert_array_equal(np.asarray(F), F_row)
    for joseph in (True, False):
        x_pred, P_pred = predict_dense(x, P, q, model, mc)
        x_t, P_t = predict_dense(torch.from_numpy(x), torch.from_numpy(P), torch.from_numpy(q),
                                 model, mc)
        x_t, P_t = update_dense(x_t, P_t, torch.from_numpy(y), torch.from_numpy(r),
                                joseph=joseph, mc=mc)
        for i in range(count):
            predict_dense_row(x[i], P[i], q, model.code, mc, scratch, x_row[i], P_row[i])
        np.testing.assert_array_equal(x_row, x_pred)
        np.testing.assert_array_equal(P_row, P_pred)
        for i in range(count):
            update_dense_row(x_row[i], P_row[i], y[i], r[i], joseph, mc, scratch)
        x_up, P_up = update_dense(x_pred, P_pred, y, r, joseph=joseph, mc=mc)
        for got in ((x_row, P_row), (x_t.numpy(), P_t.numpy())):
            np.testing.assert_array_equal(got[0], x_up)
            np.testing.assert_array_equal(got[1], P_up)


@pytest.mark.parametrize("name", DENSE)
@pytest.mark.parametrize("joseph", [True, False])
def test_dense_filter_equals_the_matrix_formulas(name, joseph):
    rng = np.random.default_rng(2)
    model = mm.motion_model(name)
    n = model.dim
    x = _random_states(name, rng, 6)
    A = rng.normal(size=(6, n, n))
    P = A @ A.swapaxes(1, 2) / n + np.eye(n)
    q = rng.uniform(0.01, 1.0, n)
    for _ in range(3):
        y = rng.normal(size=(6, 7))
        R = np.stack([np.diag(v) for v in rng.uniform(0.2, 2.0, (6, 7))])
        f_x, F = transition(x, model, MC64)
        P_ref = F @ P @ F.swapaxes(1, 2) + np.diag(q)  # P = F P F^T + Q
        H = np.eye(7, n)
        K = P_ref @ H.T @ np.linalg.inv(H @ P_ref @ H.T + R)  # K = P H^T S^-1
        x_ref = f_x + (K @ y[..., None])[..., 0]
        I_KH = np.eye(n) - K @ H
        P_ref = I_KH @ P_ref @ I_KH.swapaxes(1, 2) + K @ R @ K.swapaxes(1, 2) if joseph else (
            I_KH @ P_ref)
        x, P = predict_dense(x, P, q, model, MC64)
        x, P = update_dense(x, P, y, np.diagonal(R, axis1=1, axis2=2), joseph=joseph, mc=MC64)
        np.testing.assert_allclose(x, x_ref, atol=1e-12)
        np.testing.assert_allclose(P, (P_ref + P_ref.swapaxes(1, 2)) / 2, atol=1e-12)
        assert (np.linalg.eigvalsh(P) > 0).all()


@pytest.mark.parametrize("name", DENSE)
def test_gradcheck_transition_predict_and_update(name):
    model = mm.motion_model(name)
    n = model.dim
    rng = np.random.default_rng(4)
    x = torch.from_numpy(_random_states(name, rng, 6)[[0, 2, 5]]).requires_grad_()
    A = torch.from_numpy(rng.normal(size=(3, n, n)))
    P = (A @ A.transpose(1, 2) / n + torch.eye(n, dtype=torch.float64)).requires_grad_()
    q = torch.from_numpy(rng.uniform(0.1, 1.0, n))
    y = torch.from_numpy(rng.normal(size=(3, 7))).requires_grad_()
    r = torch.from_numpy(rng.uniform(0.5, 2.0, (3, 7))).requires_grad_()

    def run(x, P, y, r):
        xp, Pp = predict_dense(x, P, q, model, MC64)
        return update_dense(xp, Pp, y, r, joseph=True, mc=MC64)

    assert torch.autograd.gradcheck(lambda t: transition(t, model, MC64), (x,))
    assert torch.autograd.gradcheck(run, (x, P, y, r), fast_mode=True)


def test_sincos_is_the_compiled_routine_and_differentiable():
    a = torch.linspace(-7, 7, 101, dtype=torch.float64, requires_grad=True)
    s, c = mm.sincos(a)
    np.testing.assert_array_equal(s.detach().numpy(), mm.sincos(a.detach().numpy())[0])
    np.testing.assert_allclose(s.detach().numpy(), np.sin(a.detach().numpy()), atol=1e-15)
    assert torch.autograd.gradcheck(mm.sincos, (a[:7].detach().clone().requires_grad_(),))


@pytest.mark.parametrize("name", DENSE)
def test_ground_velocity_and_its_variance_are_the_linearised_transform(name):
    model = mm.motion_model(name)
    rng = np.random.default_rng(5)
    x = _random_states(name, rng, 4)
    A = rng.normal(size=(4, model.dim, model.dim))
    P = A @ A.swapaxes(1, 2)
    vel, var = mm.ground_velocity(x, P, model, MC64)
    for b in range(4):
        cov = torch.from_numpy(P[b])
        auto = torch.autograd.functional.jacobian(
            lambda t, cov=cov: mm.ground_velocity(t, cov, model, MC64)[0],
            torch.from_numpy(x[b])).numpy()
        np.testing.assert_allclose(var[b], np.diag(auto @ P[b] @ auto.T), rtol=1e-12)
    np.testing.assert_allclose(mm.ground_speed(x, name), np.hypot(vel[:, 0], vel[:, 2]),
                               atol=1e-12)
    if name != "ca":  # without turn and acceleration a frame moves by the ground velocity
        straight = np.where(np.arange(model.dim) >= 9, 0.0, x)
        moved = transition(straight, model, MC64)[0][:, :3] - straight[:, :3]
        np.testing.assert_allclose(moved, mm.ground_velocity(straight, P, model, MC64)[0],
                                   atol=1e-12)


def test_rotated_covariance_is_g_p_g_transpose():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(2, 3, 13, 13))
    P = A @ A.swapaxes(-1, -2)
    alive = np.array([[True, False, True], [True, True, True]])
    ego = np.array([[1.0, 0.0, 2.0, 0.3, 0.3], [0.5, 0.0, 0.0, 0.0, 0.0]])  # env 1: no turn
    out = rotated_covariance(P, alive, ego, ((7, 9), (10, 12)))
    G = np.eye(13)
    c, s = math.cos(0.3), math.sin(0.3)
    for i, j in ((0, 2), (7, 9), (10, 12)):
        G[np.ix_([i, j], [i, j])] = [[c, -s], [s, c]]
    np.testing.assert_allclose(out[0, 0], G @ P[0, 0] @ G.T, atol=1e-12)
    np.testing.assert_array_equal(out[0, 1], P[0, 1])
    np.testing.assert_array_equal(out[1], P[1])
    torch_out = rotated_covariance(torch.from_numpy(P), torch.from_numpy(alive), ego,
                                   ((7, 9), (10, 12)))
    np.testing.assert_array_equal(torch_out.numpy(), out)
