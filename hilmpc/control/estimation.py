"""State estimation on a linear(ised) model x+ = A x + B_w w, y = C x + v.

* :func:`steady_kalman`: the steady-state Kalman gain and covariances (discrete Riccati).
* :class:`MovingHorizonEstimator`: over a window of N measurement steps, with the state
  deviation at the window start d0 and the process noise w_0..w_{N-1} as unknowns,

      min  |d0 - d_prior|^2_{P^-1} + sum_j |w_j|^2_{Q^-1} + sum_{j=1..N} |y_j - C x_j|^2_{R^-1}
      s.t. x_j = xbar_j + d_j,  d_{j+1} = A d_j + B_w w_j,  w_lo <= w_j <= w_hi,

  condensed into one QP in (d0, w) and solved by OSQP (warm-started). ``xbar`` is the
  nominal (e.g. nonlinear-model) trajectory; the arrival cost P is the filter's prior
  covariance. For a linear model with the exact arrival cost (the Kalman prior at the
  window start) and inactive bounds the MHE estimate of x_N equals the Kalman filter's;
  the bounds are what the MHE adds (Rao, Rawlings & Mayne 2003).
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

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
        for j in range(horizon + 1):  # one step past the window: fractional samples
            if j == horizon:
                self.Phi.append(A @ self.Phi[-1])
                self.Gam.append(A @ self.Gam[-1])
                break
            self.Phi.append(A @ self.Phi[-1])
            g = A @ self.Gam[-1]
            g[:, j * nw:(j + 1) * nw] += B_w
            self.Gam.append(g)
        M = np.vstack([np.hstack([C @ self.Phi[j], C @ self.Gam[j]])
                       for j in range(1, horizon + 1)])  # stacked outputs from z
        Pinv = information(P_arrival)
        Qinv = np.kron(np.eye(horizon), np.linalg.inv(np.atleast_2d(Q_w)))
        Rinv = np.kron(np.eye(horizon), np.linalg.inv(R))
        self.M, self.Rinv, self.Pinv = M, Rinv, Pinv
        self.H_prior = sla.block_diag(Pinv, Qinv)
        Rj = np.linalg.inv(R)
        self._Rj = Rj
        # the square-root form of the same cost, |S_prior (z - z_prior)|^2 + sum_j
        # |S_R (r_j - M_j z)|^2, which the unconstrained window solution is computed from
        self._S_prior = sla.block_diag(sqrt_information(P_arrival), *[
            np.linalg.cholesky(np.linalg.inv(np.atleast_2d(Q_w))).T] * horizon)
        self._S_R = np.linalg.cholesky(Rj).T
        self._terms = [M[j * ny:(j + 1) * ny].T @ Rj @ M[j * ny:(j + 1) * ny]
                       for j in range(horizon)]
        self.H = self._hessian(np.ones(horizon, bool))
        nz = nx + nw * horizon
        lo = np.full(nz, -np.inf)
        hi = np.full(nz, np.inf)
        if w_bounds is not None:
            lo[nx:], hi[nx:] = w_bounds
        self.lo, self.hi = lo, hi
        self._mask = np.ones(horizon, bool)
        # the regular window (a sample on the grid every period): z = K_prior d_prior +
        # K_r r, the gain the generated C uses too (hilmpc.codegen.functions.mhe_parameters)
        self.K_prior, self.K_r = self._gains([M[j * ny:(j + 1) * ny] for j in range(horizon)])
        self.qp_calls = 0
        # the full upper triangle as the QP's pattern, so that masks can change values
        rows, cols = np.triu_indices(nz)
        pattern = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(nz, nz))
        self._P_rows = pattern.indices.copy()
        self._P_cols = np.repeat(np.arange(nz), np.diff(pattern.indptr))
        P = sp.csc_matrix((self.H[self._P_rows, self._P_cols], pattern.indices,
                           pattern.indptr), shape=(nz, nz))
        self.qp = osqp.OSQP()
        self.qp.setup(P=P, q=np.zeros(nz),
                      A=sp.identity(nz, format="csc"), l=np.maximum(lo, -1e30),
                      u=np.minimum(hi, 1e30), verbose=False, warm_starting=True,
                      polishing=True, eps_abs=1e-7, eps_rel=1e-7, max_iter=4000)
        self.failures = 0

    def _hessian(self, mask: np.ndarray) -> np.ndarray:
        H = self.H_prior + sum(t for t, m in zip(self._terms, mask, strict=True) if m)
        return 0.5 * (H + H.T)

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

    def _row(self, j: int, f: float) -> np.ndarray:
        """Output map from z of a sample taken a fraction f of a step after step j
        (outputs interpolated between steps j and j + 1)."""
        C = self.C
        a = np.hstack([C @ self.Phi[j], C @ self.Gam[j]])
        if f == 0.0:
            return a
        b = np.hstack([C @ self.Phi[j + 1], C @ self.Gam[j + 1]])
        return (1.0 - f) * a + f * b

    def solve(self, d_prior: np.ndarray, residuals: np.ndarray,
              mask: np.ndarray | None = None,
              fractions: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Window solution z = (d0, w) for output residuals y_j - yhat_j (j = 1..N).

        ``mask[j]`` False: no measurement at step j (a sample missing from the grid, e.g.
        under jitter); its residual carries no weight. ``fractions[j]``: the sample was
        taken that fraction of a step after step j (placed at its sample time; the
        residual must then be against the interpolated model output).
        """
        mask = np.ones(self.N, bool) if mask is None else np.asarray(mask, bool)
        r = np.asarray(residuals, float).reshape(self.N, self.ny) * mask[:, None]
        d_prior = np.asarray(d_prior, float)
        if fractions is not None and np.any(np.asarray(fractions)[mask] > 0):
            rows = [self._row(j + 1, float(f)) for j, f in enumerate(fractions)]
            H = self.H_prior + sum(R.T @ self._Rj @ R for R, m in zip(rows, mask, strict=True)
                                   if m)
            self.H = 0.5 * (H + H.T)
            self.qp.update(Px=self.H[self._P_rows, self._P_cols])
            self._mask = None  # the cached Hessian no longer matches any mask
            Mr = sum(R.T @ self._Rj @ rr for R, rr, m in zip(rows, r, mask, strict=True) if m)
            g = np.concatenate([-(self.Pinv @ d_prior), np.zeros(self.nw * self.N)]) - Mr
            K_prior, K_r = self._gains([R for R, m in zip(rows, mask, strict=True) if m])
            z = K_prior @ d_prior + K_r @ r[mask].reshape(-1)
        else:
            if self._mask is None or not np.array_equal(mask, self._mask):
                self._mask = mask.copy()
                self.H = self._hessian(mask)
                self.qp.update(Px=self.H[self._P_rows, self._P_cols])
            g = -(self.Pinv @ d_prior)
            g = np.concatenate([g, np.zeros(self.nw * self.N)]) \
                - self.M.T @ self.Rinv @ r.reshape(-1)
            if mask.all():
                z = self.K_prior @ d_prior + self.K_r @ r.reshape(-1)
            else:
                ny = self.ny
                K_prior, K_r = self._gains([self.M[j * ny:(j + 1) * ny]
                                            for j in np.flatnonzero(mask)])
                z = K_prior @ d_prior + K_r @ r[mask].reshape(-1)
        # convex QP: an unconstrained minimiser inside the bounds is the optimum
        if np.all(z >= self.lo) and np.all(z <= self.hi):
            return z, True
        self.qp_calls += 1
        self.qp.update(q=g)
        res = self.qp.solve(raise_error=False)
        ok = res.info.status_val in (1, 2) and res.x is not None and np.all(np.isfinite(res.x))
        if not ok:
            self.failures += 1
            return np.clip(z, self.lo, self.hi), False  # clipped unconstrained solution
        return res.x, True

    def end_deviation(self, z: np.ndarray, j: int | None = None) -> np.ndarray:
        """d_j of a window solution (default: the window end, j = N)."""
        j = self.N if j is None else j
        return self.Phi[j] @ z[:self.nx] + self.Gam[j] @ z[self.nx:]
