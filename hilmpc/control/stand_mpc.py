"""O2, stand compensation: the MPC that makes the coupling efforts follow the virtual
string's demand over N control periods, from the state predicted across the loop delay.

The coupling efforts over the horizon are the nonlinear model's free response (commands
held at T_prev) plus G du, G the impulse-response (block Toeplitz) matrix of the
linearised period map from commands to coupling efforts (:func:`move_response`). In each
channel's units scaled by its limit s_c, it minimises

    sum_c,i ((T_c,i - T_des,c) / s_c)^2 + r_c sum_c,i ((u_c,i - u_c,i-1) / s_c)^2,

u_c,-1 = T_prev,c, subject to |u_c,i| <= s_c and |u_c,i - u_c,i-1| <= (dT/dt)_max,c T_c: a
QP in n_c N variables (the amplitude limits simple bounds on them, the rate limits a
bidiagonal constraint matrix per channel, the Hessian dense). The step (the C step,
``hilmpc_controller.c``) solves it by DAQP, a dual active-set method for dense QPs
(Arnström, Bemporad, Axehill, "A dual active-set solver for embedded quadratic programming
using recursive LDL' updates", IEEE TAC 67(8), 2022), on each independent block of the QP
(:func:`qp_blocks`: channels whose moves the Hessian does not couple are separate QPs),
each block warm-started from its last working set, iterations capped
(:func:`daqp_iterations`); with ``mpc_solver = "unconstrained"`` in closed form, clipped.
The feasible unconstrained minimiser is the QP's optimum (convex), so a block's QP is
solved only when one of its limits binds. A failed QP falls back to the clipped closed
form and counts a failure. A one-step inversion rings the actuator-coupling mode (50 Hz,
~8 % damping on the lab stand): the horizon must span its period.
"""

from __future__ import annotations

import numpy as np


def daqp_iterations(n: int) -> int:
    """DAQP's iteration cap on a block of n variables (2 n constraints): each iteration
    adds or removes one constraint of the working set, which holds at most n; 4 n + 10
    leaves room to remove some again. The most measured on the controller's constrained
    QPs (limits at 5 %): 52 at n = 20, 65 at n = 40; ``hilmpc bench --tight``
    prints the most of a run."""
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
    """The O2 MPC's design (module docstring) for ``nc`` channels over ``horizon`` periods,
    in the units scaled by each channel's limit (``scale``): the impulse response ``G``,
    the QP's Hessian ``H``, the unconstrained minimiser ``gain`` (moves = gain e for the
    scaled free-response error e) and the QP's independent ``blocks`` of channels.

    ``G``: the impulse response of the coupling efforts to command moves (physical units,
    :func:`move_response`); ``limit``, ``rate``: each channel's effort limit and its change
    per period; ``weights``: the move weight r_c per channel."""

    def __init__(self, G: np.ndarray, limit: np.ndarray, rate: np.ndarray,
                 weights: np.ndarray, horizon: int):
        nc, N = limit.size, horizon
        self.nc, self.horizon = nc, N
        self.limit, self.rate = np.asarray(limit, float), np.asarray(rate, float)
        scale = np.repeat(self.limit, N)  # per-channel scaling of efforts and moves
        Gs = G / scale[:, None] * scale[None, :]  # in scaled units
        D = np.kron(np.eye(nc), np.eye(N) - np.eye(N, k=-1))
        DWD = D.T @ (np.repeat(weights, N)[:, None] * D)
        self.scale = scale
        self.gain = np.linalg.solve(Gs.T @ Gs + DWD, Gs.T)  # unconstrained minimiser
        self.G = Gs
        self.H = 2.0 * (Gs.T @ Gs + DWD)
        self.A_rate = D  # the rate rows (the amplitude limits are simple bounds)
        self.blocks = qp_blocks(self.H, nc, N)  # the QP's structure (what the step solves by)
