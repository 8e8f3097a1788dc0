"""O2, stand compensation: the MPC that makes the coupling efforts follow the virtual
string's demand over N control periods, from the state predicted across the loop delay.

The coupling efforts over the horizon are the nonlinear model's free response (commands
held at T_prev) plus G du, G the impulse-response (block Toeplitz) matrix of the
linearised period map from commands to coupling efforts (:func:`move_response`). In each
channel's units scaled by its limit s_c, it minimises

    sum_c,i ((T_c,i - T_des,c) / s_c)^2 + r_c sum_c,i ((u_c,i - u_c,i-1) / s_c)^2,

u_c,-1 = T_prev,c, subject to |u_c,i| <= s_c and |u_c,i - u_c,i-1| <= (dT/dt)_max,c T_c: a
QP in n_c N variables (the amplitude limits simple bounds on them, the rate limits a
bidiagonal constraint matrix per channel, the Hessian dense). Solvers: ``qp-daqp`` (the
default, and the generated C's): DAQP, a dual active-set method for dense QPs (Arnström,
Bemporad, Axehill, "A dual active-set solver for embedded quadratic programming using
recursive LDL' updates", IEEE TAC 67(8), 2022), on each independent block of the QP
(:func:`qp_blocks`: channels whose moves the Hessian does not couple are separate QPs),
iterations capped (:func:`daqp_iterations`); ``qp-osqp``: OSQP, warm-started;
``qp-qrqp``: CasADi's qrqp on the true sparsity, iterations bounded; or without the
constraints in closed form, clipped (``unconstrained``). The feasible unconstrained
minimiser is the QP's optimum (convex), so a block's QP is solved only when one of its
limits binds. A failed QP falls back to the clipped closed form and counts a failure. A
one-step inversion rings the actuator-coupling mode (50 Hz, ~8 % damping on the lab
stand): the horizon must span its period.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

# the O2 QP by CasADi's qrqp (Python and the generated C): its iterations bounded, so that
# a step's time is bounded; a QP not solved within them falls back to the clipped closed
# form (a fault). One iteration of the dense 100-variable five-channel QP takes about
# 5 ms in C, of the 20-variable torsional one about 0.1 ms
QRQP_OPTIONS = {"print_iter": False, "print_header": False, "error_on_fail": False,
                "max_iter": 50}


def daqp_iterations(n: int) -> int:
    """DAQP's iteration cap on a block of n variables (2 n constraints): each iteration
    adds or removes one constraint of the working set, which holds at most n; 4 n + 10
    leaves room to remove some again. The most measured on the controller's constrained
    QPs (``benchmarks/bench_qp_daqp.py``, limits at 5 %): 52 at n = 20, 65 at n = 40."""
    return 4 * n + 10


def qp_blocks(H: np.ndarray, nc: int, N: int) -> list[np.ndarray]:
    """The channels of the O2 QP in independent blocks: channels a and b are in one block
    when the Hessian couples their moves (a non-zero entry in H's (a, b) block, directly
    or through other channels: the connected components). The rate rows never couple
    channels. Returned as arrays of channel indices, in channel order."""
    coupled = np.array([[np.any(H[a * N:(a + 1) * N, b * N:(b + 1) * N] != 0.0)
                         for b in range(nc)] for a in range(nc)])
    block = -np.ones(nc, int)
    for start in range(nc):
        if block[start] >= 0:
            continue
        block[start], stack = start, [start]
        while stack:
            a = stack.pop()
            for b in np.flatnonzero(coupled[a]):
                if block[b] < 0:
                    block[b] = start
                    stack.append(b)
    return [np.flatnonzero(block == b) for b in np.unique(block)]


def block_variables(channels: np.ndarray, N: int) -> np.ndarray:
    """The QP variables (channel-major moves) of a block of channels."""
    return (np.asarray(channels)[:, None] * N + np.arange(N)[None, :]).ravel()


def move_response(Af: np.ndarray, Bf: np.ndarray, Cy: np.ndarray, N: int) -> np.ndarray:
    """Block-Toeplitz response matrix of outputs to command moves over N periods,
    channel-major: M[(a, i), (b, j)] = output a at the end of period i per unit move of
    command b at period j, from the linearised period map z+ = Af z + Bf u and the output
    y = Cy [z; u] (Cy = [C_state, D_cmd]) at the end of a period."""
    n_out, nz = Cy.shape[0], Af.shape[0]
    nu = Bf.shape[1]
    steps = np.zeros((N, n_out, nu))  # outputs at period i per unit step held from 0
    z = np.zeros((nz, nu))
    for i in range(N):
        steps[i] = Cy[:, :nz] @ z + Cy[:, nz:]
        z = Af @ z + Bf
    M = np.zeros((n_out * N, nu * N))
    for i in range(N):
        for j in range(i + 1):
            M[i::N, j::N] = steps[i - j] - (steps[i - j - 1] if i - j - 1 >= 0 else 0.0)
    return M


class StandCompensator:
    """The O2 MPC (module docstring) of ``nc`` channels over ``horizon`` periods.

    ``G``: the impulse response of the coupling efforts to command moves (physical units,
    :func:`move_response`); ``limit``, ``rate``: each channel's effort limit and its change
    per period; ``weights``: the move weight r_c per channel."""

    def __init__(self, G: np.ndarray, limit: np.ndarray, rate: np.ndarray,
                 weights: np.ndarray, horizon: int, solver: str):
        nc, N = limit.size, horizon
        self.nc, self.horizon, self.solver = nc, N, solver
        self.limit, self.rate = np.asarray(limit, float), np.asarray(rate, float)
        scale = np.repeat(self.limit, N)  # per-channel scaling of efforts and moves
        Gs = G / scale[:, None] * scale[None, :]  # in scaled units
        D = np.kron(np.eye(nc), np.eye(N) - np.eye(N, k=-1))
        DWD = D.T @ (np.repeat(weights, N)[:, None] * D)
        self.scale = scale
        self.gain = np.linalg.solve(Gs.T @ Gs + DWD, Gs.T)  # unconstrained minimiser
        self.G = Gs
        self.H = 2.0 * (Gs.T @ Gs + DWD)
        self.A_qp = np.vstack([np.eye(nc * N), D])  # amplitude, then rate rows
        self.A_rate = D
        nz = nc * N
        if solver == "qp-osqp":
            import osqp
            import scipy.sparse as sp

            self.qp = osqp.OSQP()
            self.qp.setup(P=sp.csc_matrix(np.triu(self.H)), q=np.zeros(nz),
                          A=sp.csc_matrix(self.A_qp), l=-np.ones(2 * nz), u=np.ones(2 * nz),
                          verbose=False, warm_starting=True, polishing=False,
                          eps_abs=1e-6, eps_rel=1e-6, max_iter=400)
        elif solver == "qp-qrqp":
            H, A = ca.DM(self.H), self.rate_matrix()
            self.qp = ca.conic("o2", "qrqp", {"h": H.sparsity(), "a": A.sparsity()},
                               QRQP_OPTIONS)
            self._H, self._A = H, A
        self.blocks = qp_blocks(self.H, nc, N)  # the QP's structure (what C solves by)
        self._daqp = [self._daqp_block(b) for b in self.blocks] if solver == "qp-daqp" \
            else []
        self.failures = 0
        self.qp_calls = 0  # solves the constraints made necessary
        self._x_warm = np.zeros(nz)

    def _daqp_block(self, channels: np.ndarray) -> tuple:
        """(variables, solver, H, rate rows) of one block's DAQP QP (dense, as DAQP
        solves it; the generated C solves the same block with the same library)."""
        z = block_variables(channels, self.horizon)
        H, A = ca.DM(self.H[np.ix_(z, z)]), ca.DM(self.A_rate[np.ix_(z, z)])
        n = z.size
        qp = ca.conic(f"o2_block{channels[0]}", "daqp",
                      {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(n, n)},
                      {"daqp": {"iter_limit": daqp_iterations(n)}, "error_on_fail": False})
        return z, qp, ca.densify(H), ca.densify(A)

    def rate_matrix(self) -> ca.DM:
        """The rate rows D of the QP with their true (bidiagonal) sparsity, for qrqp
        (``qp-qrqp``): the amplitude rows are its simple bounds."""
        import scipy.sparse as sp

        return ca.DM(sp.csc_matrix(self.A_rate))

    def _shift(self, delta: np.ndarray) -> np.ndarray:
        """Warm start for the next period: each channel's moves shifted by one."""
        d = delta.reshape(self.nc, self.horizon)
        return np.concatenate([d[:, 1:], d[:, -1:]], axis=1).ravel()

    def solve(self, error: np.ndarray, T_prev: np.ndarray) -> tuple[np.ndarray, bool]:
        """(first commands, solved) of the MPC for the free-response error
        T_des - T_c,free (stacked channel-major, physical units) after the commands
        T_prev; not solved: the clipped closed form (a failure)."""
        N = self.horizon
        e = error / self.scale
        delta_u = self.gain @ e  # scaled moves
        first = delta_u[::N] * self.limit
        closed = np.clip(T_prev + first, -self.limit, self.limit)
        if self.solver == "unconstrained":
            return closed, True
        prev = np.repeat(T_prev / self.limit, N)
        lo = np.concatenate([-1.0 - prev, np.repeat(-self.rate / self.limit, N)])
        hi = np.concatenate([1.0 - prev, np.repeat(self.rate / self.limit, N)])
        c = self.A_qp @ delta_u
        violated = (c < lo) | (c > hi)
        if not np.any(violated):
            self._x_warm = self._shift(delta_u)
            return T_prev + first, True
        self.qp_calls += 1
        q = -2.0 * self.G.T @ e
        nz = q.size
        if self.solver == "qp-daqp":
            delta, ok = delta_u.copy(), True
            for z, qp, H, A in self._daqp:
                if not np.any(violated[z] | violated[nz + z]):
                    continue  # this block's unconstrained minimiser is feasible
                sol = qp(h=H, g=q[z], a=A, lbx=lo[z], ubx=hi[z], lba=lo[nz + z],
                         uba=hi[nz + z])
                ok = ok and bool(qp.stats()["success"])
                delta[z] = np.asarray(sol["x"]).ravel()
        elif self.solver == "qp-osqp":
            self.qp.update(q=q, l=lo, u=hi)
            res = self.qp.solve(raise_error=False)
            ok = res.info.status_val in (1, 2)  # solved, solved inaccurate
            delta = res.x
        else:
            sol = self.qp(h=self._H, g=q, a=self._A, lbx=lo[:nz], ubx=hi[:nz],
                          lba=lo[nz:], uba=hi[nz:], x0=self._x_warm)
            ok = bool(self.qp.stats()["success"])
            delta = np.asarray(sol["x"]).ravel()
        if not ok or delta is None or not np.all(np.isfinite(delta)):
            self.failures += 1
            return closed, False
        self._x_warm = self._shift(delta)
        return np.clip(T_prev + delta[::N] * self.limit, -self.limit, self.limit), True
