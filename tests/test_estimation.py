"""The estimator cores against independent computations."""

import numpy as np
import pytest

from hilmpc.control.estimation import MovingHorizonEstimator, information, steady_kalman


def system(seed=0, nx=4):
    rng = np.random.default_rng(seed)
    A = sla_stable(rng, nx)
    B = rng.normal(size=(nx, 1))
    C = rng.normal(size=(2, nx))
    return A, B, C, np.array([[0.5]]), np.diag([0.1, 0.2])


def sla_stable(rng, n):
    A = rng.normal(size=(n, n))
    return 0.9 * A / max(abs(np.linalg.eigvals(A)))


def test_steady_kalman_is_a_fixed_point_of_the_riccati_recursion():
    A, B, C, Qw, R = system()
    L, P, Pp = steady_kalman(A, C, B @ Qw @ B.T, R)
    P_next = A @ Pp @ A.T + B @ Qw @ B.T
    np.testing.assert_allclose(P_next, P, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("horizon", [1, 4, 8])
def test_unconstrained_mhe_with_exact_arrival_cost_equals_the_kalman_filter(horizon):
    """Linear, Gaussian, bounds inactive, arrival cost = the filter's prior at the window
    start: the MHE's end estimate is the (time-varying) Kalman filter's, exactly."""
    A, B, C, Qw, R = system(seed=horizon)
    rng = np.random.default_rng(42)
    nx, T = A.shape[0], 30
    x = np.zeros(nx)
    ys = []
    for _ in range(T):
        x = A @ x + B @ rng.normal(size=1) * np.sqrt(Qw[0, 0])
        ys.append(C @ x + rng.normal(size=2) * np.sqrt(np.diag(R)))
    # time-varying Kalman filter from x0 ~ N(0, P0), measurement y_t of the state after
    # step t; record the filtered estimate before the window (the arrival) and at the end
    P0 = np.eye(nx)
    s = T - horizon  # the window holds the last `horizon` measurements
    xp, Pp = A @ np.zeros(nx), A @ P0 @ A.T + B @ Qw @ B.T
    x_f, P = np.zeros(nx), P0
    x_start, P_start = x_f, P
    for t, y in enumerate(ys):
        if t == s:
            x_start, P_start = x_f, P  # filtered estimate one step before the window
        K = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + R)
        x_f = xp + K @ (y - C @ xp)
        P = (np.eye(nx) - K @ C) @ Pp
        xp, Pp = A @ x_f, A @ P @ A.T + B @ Qw @ B.T
    # the MHE's arrival cost is on the state at the window start (before its first step)
    mhe = MovingHorizonEstimator(A, B, C, Qw, R, P_start, horizon)
    xbar = [x_start]
    for _ in range(horizon):
        xbar.append(A @ xbar[-1])
    residuals = np.array([ys[s + j] - C @ xbar[j + 1] for j in range(horizon)])
    # the regular window's solution, as the step computes it (z = K_r r, no prior offset)
    z = mhe.K_r @ residuals.ravel()
    x_mhe = xbar[-1] + mhe.end_map() @ z
    np.testing.assert_allclose(x_mhe, x_f, rtol=1e-8, atol=1e-10)


def test_information_of_a_covariance_over_many_units():
    """P^-1 for the MHE's arrival cost: the exact inverse of a well-conditioned P; for a
    P spanning 1e-14 m^2 and 1e4 N^2 whose correlation is singular to rounding (two
    states measured as one), a symmetric positive definite matrix that is still the
    inverse on the well-determined directions."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(6, 6))
    P = X @ X.T + 6 * np.eye(6)
    np.testing.assert_allclose(information(P) @ P, np.eye(6), atol=1e-10)
    scale = np.array([1e-7, 1e-7, 1e2, 1e2, 1.0, 1e-3])
    C = np.zeros((6, 6))
    C[:2, :2] = 2.0  # states 0 and 1 perfectly correlated: P singular
    Y = rng.normal(size=(4, 4))
    C[2:, 2:] = Y @ Y.T + np.eye(4)
    P = scale[:, None] * C * scale[None, :]
    inv = information(P)
    np.testing.assert_allclose(inv, inv.T, rtol=0, atol=1e-12 * np.abs(inv).max())
    assert np.linalg.eigvalsh(inv / np.outer(1 / scale, 1 / scale)).min() > 0
    # on the directions P resolves (states 2..5) it is the inverse
    np.testing.assert_allclose(inv[2:, 2:] @ P[2:, 2:], np.eye(4), atol=1e-9)
