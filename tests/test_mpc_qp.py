"""Issue [F]: the O2 QP by DAQP on its independent blocks (hilmpc.control.stand_mpc),
against an independent solution of the whole QP (OSQP at 1e-10 with polishing) on
seeded instances whose amplitude and rate limits bind."""

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from hilmpc.control.stand_mpc import StandCompensator, block_variables, qp_blocks


def _coupled(nc: int, N: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    H = np.kron(np.eye(nc), np.ones((N, N)))
    for a, b in pairs:
        H[a * N:(a + 1) * N, b * N:(b + 1) * N] = H[b * N:(b + 1) * N, a * N:(a + 1) * N] = 0.1
    return H


def test_blocks_are_the_connected_channels():
    N = 3
    assert [list(b) for b in qp_blocks(_coupled(5, N, [(1, 2), (3, 4)]), 5, N)] == \
        [[0], [1, 2], [3, 4]]
    # coupled through a third channel: one block
    assert [list(b) for b in qp_blocks(_coupled(4, N, [(0, 2), (2, 3)]), 4, N)] == \
        [[0, 2, 3], [1]]
    assert list(block_variables(np.array([1, 3]), N)) == [3, 4, 5, 9, 10, 11]


def _impulse_response(rng, nc: int, N: int, pairs) -> np.ndarray:
    """A lower block-triangular (causal) response of nc channels over N periods, the
    cross-channel terms only between the channels of ``pairs``."""
    G = np.zeros((nc * N, nc * N))
    for a in range(nc):
        for b in range(nc):
            if a != b and (a, b) not in pairs and (b, a) not in pairs:
                continue
            h = rng.normal(0.3 if a == b else 0.05, 0.1, N)
            if a == b:
                h[0] = 1.0
            G[a * N:(a + 1) * N, b * N:(b + 1) * N] = sum(
                h[k] * np.eye(N, k=-k) for k in range(N))
    return G


def _reference(mpc: StandCompensator, error: np.ndarray, T_prev: np.ndarray) -> np.ndarray:
    """The whole QP (not split) by OSQP at 1e-10: the first commands."""
    N = mpc.horizon
    e = error / mpc.scale
    prev = np.repeat(T_prev / mpc.limit, N)
    lo = np.concatenate([-1.0 - prev, np.repeat(-mpc.rate / mpc.limit, N)])
    hi = np.concatenate([1.0 - prev, np.repeat(mpc.rate / mpc.limit, N)])
    qp = osqp.OSQP()
    qp.setup(P=sp.csc_matrix(np.triu(mpc.H)), q=-2.0 * mpc.G.T @ e,
             A=sp.csc_matrix(mpc.A_qp), l=lo, u=hi, verbose=False, eps_abs=1e-11,
             eps_rel=1e-11, max_iter=200_000, polishing=True)
    x = qp.solve(raise_error=True).x
    return T_prev + x[::N] * mpc.limit


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_daqp_blocks_equal_the_whole_qp_with_the_limits_binding(seed):
    rng = np.random.default_rng(seed)
    nc, N, pairs = 3, 10, [(1, 2)]
    limit, rate = np.array([3e4, 5e4, 2e4]), np.array([1.5e3, 2e3, 1e3])
    G = _impulse_response(rng, nc, N, pairs)
    daqp = StandCompensator(G, limit, rate, np.full(nc, 1e-2), N, "qp-daqp")
    assert [list(b) for b in daqp.blocks] == [[0], [1, 2]]
    for _ in range(40):
        T_prev = rng.uniform(-0.9, 0.9, nc) * limit
        error = rng.normal(0.0, 0.3, nc * N) * np.repeat(limit, N)
        u, ok = daqp.solve(error, T_prev)
        assert ok
        ref = _reference(daqp, error, T_prev)
        assert np.max(np.abs(u - ref) / limit) <= 1e-7
        # the limits hold: amplitude, and the first move within the rate
        assert np.all(np.abs(u) <= limit * (1 + 1e-9))
        assert np.all(np.abs(u - T_prev) <= rate * (1 + 1e-6))
    assert daqp.qp_calls >= 30 and daqp.failures == 0  # the limits bound in most instances
