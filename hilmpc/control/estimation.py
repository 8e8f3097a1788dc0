"""State estimation on a linear(ised) model x+ = A x + B_w w, y = C x + v.

* :func:`steady_kalman`: the steady-state Kalman gain and covariances (discrete Riccati).
* :class:`MovingHorizonEstimator`: over a window of N measurement steps, with the state
  deviation at the window start d0 and the process noise w_0..w_{N-1} as unknowns,

      min  |d0 - d_prior|^2_{P^-1} + sum_j |w_j|^2_{Q^-1} + sum_{j=1..N} |y_j - C x_j|^2_{R^-1}
      s.t. x_j = xbar_j + d_j,  d_{j+1} = A d_j + B_w w_j,  w_lo <= w_j <= w_hi,

  condensed into one QP in z = (d0, w). ``xbar`` is the nominal (e.g. nonlinear-model)
  trajectory; the arrival cost P is the filter's prior covariance. With a sample at every
  step of the window its unconstrained solution is linear in the output residuals r,
  z = K_prior d_prior + K_r r (from the cost's square-root form: the Hessian reaches
  1e18); when that violates a bound, the QP with the bounds (in the C step: DAQP, at most
  :func:`mhe_iterations` iterations). The step computes both from these matrices. For a
  linear model with the exact arrival cost (the Kalman prior at the window start) and
  inactive bounds the MHE estimate of x_N equals the Kalman filter's;
  the bounds are what the MHE adds (Rao, Rawlings & Mayne 2003).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

DARE_CONTRACTION = 1e-9  # relative; see steady_kalman


def steady_kalman(A, C, Q, R) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, P_prior, P_post): x_post = x_prior + L (y - C x_prior), from the Riccati
    equation P = A P A^T - A P C^T (C P C^T + R)^-1 C P A^T + Q.

    The Riccati equation has a stabilising solution only if every mode on or outside the
    unit circle is seen by the measurements. A stand with a free top has one that is not:
    its rigid rotation angle (eigenvalue 1; with the rock cut by the rotation it reaches
    the measured force only through the depth of cut, 1e-8 of the other modes). The
    equation is therefore solved for (1 - 1e-9) A, which moves such modes just inside the
    circle and changes the gain of the others by O(1e-9).
    """
    A = np.asarray(A, float)
    P = sla.solve_discrete_are((1.0 - DARE_CONTRACTION) * A.T, C.T, Q, R)
    L = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    return L, P, (np.eye(A.shape[0]) - L @ C) @ P


def sqrt_information(P: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """S with S^T S = P^-1 for a covariance whose states span many units (rad, m, N):
    with D = diag(P)^-1/2 the correlation D P D = V diag(l) V^T is inverted through its
    eigenvalues, those below ``floor`` raised to it, S = diag(l)^-1/2 V^T D, so that the
    result is of full rank even when P is numerically singular (a direct inverse of a P
    of condition 1e20 is not)."""
    P = 0.5 * (np.asarray(P, float) + np.asarray(P, float).T)
    var = np.diag(P)
    d = np.where(var > 0, 1.0 / np.sqrt(np.where(var > 0, var, 1.0)), 1.0)
    w, V = np.linalg.eigh(d[:, None] * P * d[None, :])
    return (V.T / np.sqrt(np.maximum(w, floor))[:, None]) * d[None, :]


def information(P: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """P^-1 = S^T S of :func:`sqrt_information` (symmetric positive definite)."""
    S = sqrt_information(P, floor)
    inv = S.T @ S
    return 0.5 * (inv + inv.T)


def least_squares(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X minimising |A X - B| (A of full column rank) by a QR factorisation of A with its
    columns scaled to unit norm: the error grows with cond(A), not with cond(A^T A) =
    cond(A)^2 as through the normal equations (an MHE window's Hessian reaches 1e18)."""
    scale = 1.0 / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    Q, R = np.linalg.qr(A * scale[None, :])
    return scale.reshape((-1,) + (1,) * (np.ndim(B) - 1)) * sla.solve_triangular(R, Q.T @ B)


class MovingHorizonEstimator:
    """The MHE's window (module docstring) over ``horizon`` steps: the maps ``Phi``,
    ``Gam`` (d_j = Phi_j d0 + Gam_j w), the Hessian ``H``, the regular window's gains
    ``K_prior``, ``K_r`` and the bounds ``lo``, ``hi`` on z."""

    def __init__(self, A, B_w, C, Q_w, R, P_arrival, horizon: int,
                 w_bounds: tuple[float, float] | None = None):
        A, C = np.asarray(A, float), np.asarray(C, float)
        B_w = np.asarray(B_w, float).reshape(A.shape[0], -1)
        self.A, self.B, self.C, self.N = A, B_w, C, horizon
        nx, nw, ny = A.shape[0], B_w.shape[1], C.shape[0]
        self.nx, self.nw, self.ny = nx, nw, ny
        # d_j = Phi_j d0 + Gam_j w  (j = 0..N)
        self.Phi = [np.eye(nx)]
        self.Gam = [np.zeros((nx, nw * horizon))]
        for j in range(horizon):
            self.Phi.append(A @ self.Phi[-1])
            g = A @ self.Gam[-1]
            g[:, j * nw:(j + 1) * nw] += B_w
            self.Gam.append(g)
        rows = [np.hstack([C @ self.Phi[j], C @ self.Gam[j]])
                for j in range(1, horizon + 1)]  # each step's output map from z
        Pinv = information(P_arrival)
        Qinv = np.kron(np.eye(horizon), np.linalg.inv(np.atleast_2d(Q_w)))
        self.H_prior = sla.block_diag(Pinv, Qinv)
        Rj = np.linalg.inv(R)
        # the square-root form of the same cost, |S_prior (z - z_prior)|^2 + sum_j
        # |S_R (r_j - M_j z)|^2, which the unconstrained window solution is computed from
        self._S_prior = sla.block_diag(sqrt_information(P_arrival), *[
            np.linalg.cholesky(np.linalg.inv(np.atleast_2d(Q_w))).T] * horizon)
        self._S_R = np.linalg.cholesky(Rj).T
        H = self.H_prior + sum(M.T @ Rj @ M for M in rows)
        self.H = 0.5 * (H + H.T)
        nz = nx + nw * horizon
        lo = np.full(nz, -np.inf)
        hi = np.full(nz, np.inf)
        if w_bounds is not None:
            lo[nx:], hi[nx:] = w_bounds
        self.lo, self.hi = lo, hi
        # the regular window (a sample on the grid every period): z = K_prior d_prior +
        # K_r r, the gain the generated C uses too (hilmpc.controller.functions.mhe_parameters)
        self.K_prior, self.K_r = self._gains(rows)

    def _gains(self, rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(K_prior, K_r): the unconstrained window solution z = K_prior d_prior + K_r r
        for output residuals r of the sampled periods, whose output maps from z are
        ``rows``: the least-squares solution of the cost's square-root form."""
        nx, ny, nz = self.nx, self.ny, self.H_prior.shape[0]
        A = np.vstack([self._S_prior] + [self._S_R @ R for R in rows])
        rhs = np.zeros((A.shape[0], nx + ny * len(rows)))
        rhs[:nz, :nx] = self._S_prior[:, :nx]
        for i in range(len(rows)):
            rhs[nz + i * ny:nz + (i + 1) * ny, nx + i * ny:nx + (i + 1) * ny] = self._S_R
        K = least_squares(A, rhs)
        return K[:, :nx], K[:, nx:]

    def end_map(self, j: int | None = None) -> np.ndarray:
        """E_j with d_j = E_j z = Phi_j d0 + Gam_j w for a window solution z = (d0, w)
        (default: the window end, j = N)."""
        j = self.N if j is None else j
        return np.hstack([self.Phi[j], self.Gam[j]])


def mhe_iterations(n: int) -> int:
    """The iteration cap of the MHE's bounded window QP (n variables, simple bounds): an
    active-set method from the unconstrained point adds one bound per iteration, so
    2 n + 10 leaves room to drop some again; beyond it the clipped solution is used (a
    fault), and the step's time stays bounded."""
    return 2 * n + 10
