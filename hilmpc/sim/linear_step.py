"""The linear part of one trapezoidal (Newmark average-acceleration) step.

Two exactly equivalent representations, chosen by the structure's density:

* ``SparseNewmark`` (M0): state (q, v, a); S = M + h/2 C + h^2/4 K is factorised once
  and its solve emitted as sparse triangular substitutions, O(nnz(LU)) per step.
* ``DenseTransition`` (M1): the same scheme written on z = (q, v) with the boundary
  forces of the previous step kept in the state,
      z+ = (I - h/2 A)^-1 [(I + h/2 A) z + h/2 B (f_n + f_n+1)],
  and diagonalised into real 2x2 blocks (modal coordinates of the transition matrix),
  O(n) per step.

Both expose the same interface to the non-smooth boundary logic in
:mod:`hilmpc.sim.newmark`: a free step, the state increment per unit end-of-step force
at a physical DOF, and rows that read speeds, displacements and accelerations.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def _sx_sparse_solve(lu, rhs: ca.SX) -> ca.SX:
    """x = S^-1 rhs as explicit SX substitutions of a SuperLU factor (P_r S P_c = L U)."""
    n = rhs.shape[0]
    L, U = lu.L.tocsr(), lu.U.tocsr()
    pr, pc = lu.perm_r, lu.perm_c
    b = [None] * n
    for i in range(n):
        b[pr[i]] = rhs[i]
    y = [None] * n
    for i in range(n):
        acc = b[i]
        for k in range(L.indptr[i], L.indptr[i + 1]):
            j = L.indices[k]
            if j < i:
                acc = acc - L.data[k] * y[j]
        y[i] = acc
    z = [None] * n
    diag = U.diagonal()
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(U.indptr[i], U.indptr[i + 1]):
            j = U.indices[k]
            if j > i:
                acc = acc - U.data[k] * z[j]
        z[i] = acc / diag[i]
    return ca.vertcat(*[z[pc[i]] for i in range(n)])


class SparseNewmark:
    """State xi = (q, v, a); forces at the end of the step enter through S^-1."""

    def __init__(self, M, C, K, f0: np.ndarray, h: float, force_rows: list[np.ndarray]):
        self.n, self.h = M.shape[0], h
        self.M, self.C, self.K = (sp.csc_matrix(A) for A in (M, C, K))
        self.f0 = f0
        S = (self.M + (h / 2) * self.C + (h * h / 4) * self.K).tocsc()
        self.lu = spla.splu(S, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        self.force_rows = force_rows
        self.nxi = 3 * self.n

    def free(self, xi: ca.SX) -> ca.SX:
        n, h = self.n, self.h
        q, v, a = xi[:n], xi[n:2 * n], xi[2 * n:]
        qt, vt = q + h * v + (h * h / 4) * a, v + (h / 2) * a
        rhs = ca.DM(self.f0) - ca.mtimes(ca.DM(self.C), vt) - ca.mtimes(ca.DM(self.K), qt)
        a1 = _sx_sparse_solve(self.lu, rhs)
        return ca.vertcat(qt + (h * h / 4) * a1, vt + (h / 2) * a1, a1)

    def delta(self, k: int) -> np.ndarray:
        g = self.lu.solve(self.force_rows[k])
        h = self.h
        return np.concatenate([(h * h / 4) * g, (h / 2) * g, g])

    def rows(self, r: np.ndarray, what: str) -> np.ndarray:
        """Row on xi that reads r.q ("q"), r.v ("v") or r.a ("a")."""
        z = np.zeros(self.nxi)
        k = {"q": 0, "v": 1, "a": 2}[what]
        z[k * self.n:(k + 1) * self.n] = r
        return z

    def accel_constant(self, r: np.ndarray) -> float:
        return 0.0

    def initial(self, q0: np.ndarray) -> np.ndarray:
        a0 = spla.spsolve(self.M, self.f0 - self.K @ q0)
        return np.concatenate([q0, np.zeros(self.n), np.atleast_1d(a0)])


class DenseTransition:
    """State xi = W^-1 [q; v; F_1..F_m] with W the real block-modal basis of the map."""

    def __init__(self, M, C, K, f0: np.ndarray, h: float, force_rows: list[np.ndarray],
                 diagonalise: bool = True):
        M, C, K = (np.asarray(sp.csr_matrix(X).toarray()) for X in (M, C, K))
        n, m = M.shape[0], len(force_rows)
        self.n, self.m, self.h = n, m, h
        Minv = np.linalg.inv(M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
        Bf = np.vstack([np.zeros((n, n)), Minv])  # maps a generalised force to z'
        Lhs = np.eye(2 * n) - (h / 2) * A
        P = np.linalg.solve(Lhs, np.eye(2 * n) + (h / 2) * A)
        G = np.linalg.solve(Lhs, h * Bf)  # z+ gets h/2 (f_n + f_n+1): here for 2 f0
        Fr = np.column_stack(force_rows) if m else np.zeros((n, 0))
        gam = np.linalg.solve(Lhs, (h / 2) * (Bf @ Fr))  # per unit force, each end
        # full map on s = [z; F]: z+ = P z + G f0 + gam F_prev + gam F_new ; F slots reset
        N = 2 * n + m
        Phi = np.zeros((N, N))
        Phi[:2 * n, :2 * n] = P
        Phi[:2 * n, 2 * n:] = gam
        c = np.concatenate([G @ f0, np.zeros(m)])
        self._M, self._C, self._K, self._Minv, self._f0, self._Fr = M, C, K, Minv, f0, Fr
        W = np.eye(N)
        if diagonalise:
            W = _real_block_basis(P, N, 2 * n)
        self.W, self.Winv = W, np.linalg.inv(W)
        self.Phi_t = self.Winv @ Phi @ W
        self.Phi_t[np.abs(self.Phi_t) < 1e-13 * np.abs(self.Phi_t).max()] = 0.0
        self.c_t = self.Winv @ c
        self._gam = gam
        self.nxi = N

    def free(self, xi: ca.SX) -> ca.SX:
        return ca.mtimes(ca.DM(sp.csc_matrix(self.Phi_t)), xi) + ca.DM(self.c_t)

    def delta(self, k: int) -> np.ndarray:
        d = np.concatenate([self._gam[:, k], np.eye(self.m)[k]])
        return self.Winv @ d

    def rows(self, r: np.ndarray, what: str) -> np.ndarray:
        n = self.n
        s = np.zeros(self.nxi)
        if what == "q":
            s[:n] = r
        elif what == "v":
            s[n:2 * n] = r
        elif what == "a":  # a = M^-1 (f0 + Fr F - C v - K q): the constant part separately
            s[:n] = -r @ self._Minv @ self._K
            s[n:2 * n] = -r @ self._Minv @ self._C
            s[2 * n:] = r @ self._Minv @ self._Fr
        return s @ self.W

    def accel_constant(self, r: np.ndarray) -> float:
        return float(r @ self._Minv @ self._f0)

    def initial(self, q0: np.ndarray) -> np.ndarray:
        s = np.concatenate([q0, np.zeros(self.n), np.zeros(self.m)])
        return self.Winv @ s


def _real_block_basis(P: np.ndarray, N: int, nz: int) -> np.ndarray:
    """Real basis in which P is block diagonal (1x1 and 2x2 blocks); identity on F slots.

    Falls back to the identity (no transform) if the eigenvector basis is ill conditioned.
    """
    w, V = sla.eig(P)
    try:
        _, Vr = sla.cdf2rdf(w, V)
    except ValueError:
        return np.eye(N)
    if not np.all(np.isfinite(Vr)) or np.linalg.cond(Vr) > 1e8:
        return np.eye(N)
    W = np.eye(N)
    W[:nz, :nz] = Vr.real
    return W
