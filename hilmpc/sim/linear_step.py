"""The linear part of one step: trapezoidal rule with boundary forces as impulses.

For M q'' + C q' + K q = f0 + F, with F (bit torque, contact force) held constant over
the step (zero-order hold, an impulse h F) and the linear dynamics by the trapezoidal
rule, the step from (q, v) to (q+, v+) is

    S v+ = (M - h/2 C - h^2/4 K) v - h K q + h (f0 + F),   S = M + h/2 C + h^2/4 K,
    q+   = q + h/2 (v + v+),

and it satisfies exactly the discrete momentum balance at the midpoint
M (v+ - v)/h + C (v + v+)/2 + K (q + q+)/2 = f0 + F, from which interface forces are read.
No force is remembered from one step to the next, so a sticking bit's holding torque does
not ring (the period-2 oscillation that a trapezoidal force average produces).

Two exactly equivalent representations, chosen by the structure's density:

* ``SparseTrapezoid`` (M0): state (q, v); S is factorised once and its solve emitted as
  sparse triangular substitutions, O(nnz(LU)) per step.
* ``DenseTransition`` (M1): the step as a matrix map on z = (q, v), diagonalised into real
  2x2 blocks (modal coordinates of the transition matrix), O(n) per step.

Both expose one interface to the non-smooth boundary logic in :mod:`hilmpc.sim.newmark`:
a free step, the state increment per unit force at a physical DOF, and rows reading
displacements and speeds.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components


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


def _force(forces: tuple) -> ca.SX:
    """F f of a (F, f) pair: F a (sparse) n x k matrix, f k symbols."""
    return ca.mtimes(ca.DM(sp.csc_matrix(forces[0])), forces[1])


# entries below this share of the largest are round-off: in modal coordinates torsional
# rows vanish on axial modes up to rounding, and CasADi would otherwise multiply every one
# of those 1e-17 entries at each step
ROUNDOFF = 1e-13


def dropped(values: np.ndarray, rel: float = ROUNDOFF) -> np.ndarray:
    """A copy of ``values`` (a vector, or rows k x nxi) with the entries at or below
    ``rel`` of its largest set to zero (modal round-off)."""
    out = np.atleast_1d(np.array(values, dtype=float))
    out[np.abs(out) <= rel * max(float(np.abs(out).max(initial=0.0)), 1e-300)] = 0.0
    return out


def sparse_dm(vec: np.ndarray, rel: float = ROUNDOFF) -> ca.DM:
    """Column DM of ``vec`` without its round-off (:func:`dropped`)."""
    v = dropped(np.asarray(vec, dtype=float).ravel(), rel)
    idx = np.flatnonzero(v)
    return ca.DM(ca.Sparsity(v.size, 1, [0, idx.size], idx.tolist()), v[idx].tolist())


class _Common:
    n: int
    nxi: int

    def increment(self, row: np.ndarray) -> np.ndarray:
        """The state increment per unit generalised force ``row`` (on the coordinates)
        held over the step: dv = h S^-1 row, dq = h/2 dv, in the state's basis (the
        :meth:`delta` of a force row that is no force row of the step)."""
        dv = self.h * self._solve(np.asarray(row, dtype=float))
        return self._state_of(0.5 * self.h * dv, dv)

    def delta(self, k: int) -> np.ndarray:
        """The state increment per unit force along the step's force row k."""
        return self.increment(self.force_rows[k])

    def self_sensitivity(self, rows: np.ndarray) -> np.ndarray:
        """h r S^-1 r^T for each row r (k x n): the end-of-step speed change of a DOF
        per unit force held at it over the step."""
        return np.array([self.h * float(r @ self._solve(r)) for r in rows])

    def delassus(self, rows: np.ndarray) -> np.ndarray:
        """h R S^-1 R^T (k x k) for the rows R (k x n): the end-of-step speed change of
        each DOF per unit force held at each (its diagonal is :meth:`self_sensitivity`)."""
        rows = np.atleast_2d(np.asarray(rows, dtype=float))
        return self.h * rows @ np.asarray(self._solve(rows.T)).reshape(self.n, -1)


class SparseTrapezoid(_Common):
    """State xi = (q, v)."""

    reads_through = False  # a read is one entry of the formed state (PendingState)

    def __init__(self, M, C, K, f0: np.ndarray, h: float, force_rows: list[np.ndarray]):
        self.n, self.h = M.shape[0], h
        M, C, K = (sp.csc_matrix(A) for A in (M, C, K))
        self.K = K
        S = (M + (h / 2) * C + (h * h / 4) * K).tocsc()
        self.B = (M - (h / 2) * C - (h * h / 4) * K).tocsc()
        self.lu = spla.splu(S, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        # multiply-adds of one substitution (PendingState: forces formed by columns below)
        self.solve_cost = int(self.lu.L.nnz + self.lu.U.nnz)
        self.hf0 = h * f0
        self.force_rows = force_rows
        self.nxi = 2 * self.n

    def _solve(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(np.asarray(b, dtype=float))

    def free(self, xi: ca.SX, forces: tuple | None = None) -> ca.SX:
        """The step without boundary forces; ``forces = (F, f)``: generalised forces
        F f held over the step besides f0 (F a sparse n x k matrix, f k symbols)."""
        n, h = self.n, self.h
        q, v = xi[:n], xi[n:]
        rhs = (ca.mtimes(ca.DM(self.B), v) - h * ca.mtimes(ca.DM(self.K), q)
               + ca.DM(self.hf0))
        if forces is not None:
            rhs = rhs + h * _force(forces)
        v1 = _sx_sparse_solve(self.lu, rhs)
        return ca.vertcat(q + (h / 2) * (v + v1), v1)

    def impulse(self, forces: tuple) -> ca.SX:
        """State increment of generalised forces F f held over the step (F n x k, f k
        symbols): dv = h S^-1 F f, dq = h/2 dv."""
        dv = self.h * _sx_sparse_solve(self.lu, _force(forces))
        return ca.vertcat(0.5 * self.h * dv, dv)

    def _state_of(self, dq: np.ndarray, dv: np.ndarray) -> np.ndarray:
        return np.concatenate([dq, dv])

    def rows(self, r: np.ndarray, what: str) -> np.ndarray:
        z = np.zeros(self.nxi)
        k = {"q": 0, "v": 1}[what]
        z[k * self.n:(k + 1) * self.n] = r
        return z

    def initial(self, q0: np.ndarray, v0: np.ndarray | None = None) -> np.ndarray:
        """The state of displacements q0 and velocities v0 (default zero: the reference
        motion)."""
        return np.concatenate([q0, np.zeros(self.n) if v0 is None else v0])


class DenseTransition(_Common):
    """State xi = W^-1 [q; v] with W the real block-modal basis of the transition map."""

    reads_through = True  # a read is a row over the modes: through the pending forces

    def __init__(self, M, C, K, f0: np.ndarray, h: float, force_rows: list[np.ndarray],
                 diagonalise: bool = True):
        M, C, K = (np.asarray(sp.csr_matrix(X).toarray()) for X in (M, C, K))
        n = M.shape[0]
        self.n, self.h = n, h
        S = M + (h / 2) * C + (h * h / 4) * K
        self._S_lu = sla.lu_factor(S)
        Bv = M - (h / 2) * C - (h * h / 4) * K
        # v+ = S^-1 (Bv v - h K q + h f0); q+ = q + h/2 (v + v+)
        Vv = sla.lu_solve(self._S_lu, Bv)
        Vq = sla.lu_solve(self._S_lu, -h * K)
        cv = sla.lu_solve(self._S_lu, h * f0)
        P = np.block([[np.eye(n) + (h / 2) * Vq, (h / 2) * (np.eye(n) + Vv)], [Vq, Vv]])
        c = np.concatenate([(h / 2) * cv, cv])
        self.force_rows = force_rows
        W = _real_block_basis(P) if diagonalise else np.eye(2 * n)
        self.W, self.Winv = W, np.linalg.inv(W)
        Pt = self.Winv @ P @ W
        Pt[np.abs(Pt) < ROUNDOFF * np.abs(Pt).max()] = 0.0
        self.P_t, self.c_t = Pt, self.Winv @ c
        self.nxi = 2 * n

    def _solve(self, b: np.ndarray) -> np.ndarray:
        return sla.lu_solve(self._S_lu, np.asarray(b, dtype=float))

    def free(self, xi: ca.SX, forces: tuple | None = None) -> ca.SX:
        """As :meth:`SparseTrapezoid.free`: the increment of F f is W^-1 [h/2 dv; dv]
        with dv = h S^-1 F f, one dense nxi x k map."""
        out = ca.mtimes(ca.DM(sp.csc_matrix(self.P_t)), xi) + ca.DM(self.c_t)
        return out if forces is None else out + self.impulse(forces)

    def impulse(self, forces: tuple) -> ca.SX:
        """State increment of generalised forces F f held over the step."""
        F = np.asarray(sp.csr_matrix(forces[0]).toarray())
        dv = self.h * sla.lu_solve(self._S_lu, F)
        E = self.Winv @ np.vstack([0.5 * self.h * dv, dv])
        # each force's column without its modal round-off (below 1e-13 of its largest)
        E[np.abs(E) < ROUNDOFF * np.maximum(np.abs(E).max(axis=0), 1e-300)] = 0.0
        return ca.mtimes(ca.DM(sp.csc_matrix(E)), forces[1])

    def _state_of(self, dq: np.ndarray, dv: np.ndarray) -> np.ndarray:
        return self.Winv @ np.concatenate([dq, dv])

    def rows(self, r: np.ndarray, what: str) -> np.ndarray:
        s = np.zeros(self.nxi)
        k = {"q": 0, "v": 1}[what]
        s[k * self.n:(k + 1) * self.n] = r
        return s @ self.W

    def initial(self, q0: np.ndarray, v0: np.ndarray | None = None) -> np.ndarray:
        """The state of displacements q0 and velocities v0 (default zero: the reference
        motion)."""
        return self.Winv @ np.concatenate([q0, np.zeros(self.n) if v0 is None else v0])


def _real_block_basis(P: np.ndarray) -> np.ndarray:
    """Real basis in which P is block diagonal (1x1 and 2x2 blocks).

    The uncoupled parts of P (DOF families, the two lateral planes: connected components
    of its pattern) are diagonalised one by one, so that the basis does not mix them
    (their modes are often degenerate, the two planes' always) and a physical DOF is
    read from the states of its own part only. A part whose eigenvector basis is ill
    conditioned keeps the identity (no transform).
    """
    N = P.shape[0]
    pattern = sp.csr_matrix(np.abs(P) > ROUNDOFF * np.abs(P).max())
    count, part = connected_components(pattern, directed=False)
    W = np.zeros((N, N))
    for c in range(count):
        idx = np.flatnonzero(part == c)
        W[np.ix_(idx, idx)] = _block_basis(P[np.ix_(idx, idx)])
    return W


def _block_basis(P: np.ndarray) -> np.ndarray:
    N = P.shape[0]
    if N == 1:
        return np.eye(1)
    w, V = sla.eig(P)
    try:
        _, Vr = sla.cdf2rdf(w, V)
    except ValueError:
        return np.eye(N)
    Vr = np.real(Vr)
    if not np.all(np.isfinite(Vr)) or np.linalg.cond(Vr) > 1e8:
        return np.eye(N)
    return Vr


class PendingState:
    """A step's state with its boundary forces pending: x = x_free + sum_j D(r_j) f_j,
    x_free the free step, D(r) the state increment per unit generalised force r held over
    the step (:meth:`_Common.increment`), the f_j CasADi expressions.

    The step's boundary logic (wall contact, its friction, the ports and their speed
    constraints, the bit) applies forces and reads the state between them. Formed after
    each part, the state costs a column over it per force and part, and a force at one
    DOF applied by several parts (the normal force and the friction at a contact node, a
    port at a contact node) costs one column per part. How a pending state is read
    depends on the representation (``lin.reads_through``):

    * modal (:class:`DenseTransition`, a read of a DOF a row over the modes): read
      through the pending forces, s x = s x_free + sum_j (s D(r_j)) f_j, the numbers
      s D(r_j) computed when the step is built; formed once at the end (:meth:`value`),
      one column per loaded DOF;
    * physical (:class:`SparseTrapezoid`, a read one entry, D(r) a dense column): formed
      when first read, every force pending since in one sparse substitution (the first
      time with the free step's own).

    The same arithmetic as forming the state after each part, up to rounding."""

    def __init__(self, lin, base: ca.SX | None = None, xi: ca.SX | None = None,
                 forces: dict | None = None, cache: dict | None = None):
        self.lin, self.base, self.xi = lin, base, xi  # base formed, or the free step's xi
        self._forces = dict(forces or {})  # key -> (force row, coefficient)
        self._cache = {} if cache is None else cache  # key -> increment D(r)
        self._formed = None

    @classmethod
    def after_free_step(cls, lin, xi: ca.SX) -> PendingState:
        """The free step from the state xi, no force pending yet."""
        return cls(lin, base=lin.free(xi)) if lin.reads_through else cls(lin, xi=xi)

    def plus(self, F, f) -> PendingState:
        """This state with the generalised forces F f added (F: n x k, its columns the
        force rows; f: k CasADi expressions); a force on a row already loaded adds to its
        coefficient."""
        F = F.toarray() if sp.issparse(F) else np.asarray(F, dtype=float)
        F = F.reshape(F.shape[0], -1)
        f = ca.vertcat(f)
        if self._formed is not None and not self.lin.reads_through:  # read: start again
            out = PendingState(self.lin, base=self._formed, cache=self._cache)
        else:
            out = PendingState(self.lin, self.base, self.xi, self._forces, self._cache)
        for j in range(F.shape[1]):
            row = F[:, j]
            if not row.any():
                continue
            key = row.tobytes()
            old = out._forces.get(key)
            out._forces[key] = (row, f[j] if old is None else old[1] + f[j])
        return out

    def _increment(self, key: bytes, row: np.ndarray) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = self.lin.increment(row)
        return self._cache[key]

    def read_rows(self, S: np.ndarray) -> ca.SX:
        """S x for rows S (k x nxi) on the state; read through the pending forces, the
        products s D(r) below 1e-13 of the magnitude they sum (modal round-off) dropped."""
        S = np.atleast_2d(np.asarray(S, dtype=float))
        if not self.lin.reads_through:
            return ca.mtimes(ca.DM(sp.csr_matrix(S)), self.value())
        out = ca.mtimes(ca.DM(sp.csr_matrix(S)), self.base)
        if not self._forces:
            return out
        keys = list(self._forces)
        D = np.column_stack([self._increment(k, self._forces[k][0]) for k in keys])
        G = S @ D
        G[np.abs(G) <= ROUNDOFF * (np.abs(S) @ np.abs(D))] = 0.0
        coefs = ca.vertcat(*[self._forces[k][1] for k in keys])
        return out + ca.mtimes(ca.DM(sp.csr_matrix(G)), coefs)

    def read(self, s: np.ndarray) -> ca.SX:
        """s x for one row s on the state."""
        return self.read_rows(np.asarray(s, dtype=float)[None, :])[0]

    def value(self) -> ca.SX:
        """The state formed: every pending force in one impulse (or in the free step)."""
        if self._formed is None:
            forces = None
            if self._forces:
                forces = (np.column_stack([r for r, _ in self._forces.values()]),
                          ca.vertcat(*[c for _, c in self._forces.values()]))
            if self.base is None:
                self._formed = self.lin.free(self.xi, forces)
            elif forces is None:
                self._formed = self.base
            elif self.lin.reads_through or self._columns_cost() >= self.lin.solve_cost:
                self._formed = self.base + self.lin.impulse(forces)
            else:  # a few forces: their columns D(r) cost less than a substitution
                self._formed = self.base + sum(
                    (sparse_dm(self._increment(k, r)) * c for k, (r, c) in
                     self._forces.items()), ca.SX.zeros(self.lin.nxi))
        return self._formed

    def _columns_cost(self) -> int:
        """Multiply-adds of the pending forces' columns D(r) (round-off dropped)."""
        return sum(int(np.count_nonzero(dropped(self._increment(k, r))))
                   for k, (r, _) in self._forces.items())


def dot_rows(S: np.ndarray, s) -> ca.SX:
    """S s for numeric rows S (k x nxi) on a state s, pending (:class:`PendingState`) or
    formed (a CasADi column)."""
    if isinstance(s, PendingState):
        return s.read_rows(S)
    S = np.atleast_2d(np.asarray(S, dtype=float))
    return ca.mtimes(ca.DM(sp.csr_matrix(S)), s)
