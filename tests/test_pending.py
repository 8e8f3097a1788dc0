"""The step's pending boundary forces (:class:`hilmpc.sim.linear_step.PendingState`):
reading the state through them equals reading it formed, in both representations, and
forming it applies each force once, as the linear step's increments say."""

import casadi as ca
import numpy as np
import pytest

from hilmpc.sim.linear_step import DenseTransition, PendingState, SparseTrapezoid


def _chain(n: int = 6):
    """A damped spring-mass chain (M, C, K) fixed at one end [SI]."""
    K = np.diag(np.full(n, 2.0e4)) - np.diag(np.full(n - 1, 1.0e4), 1) \
        - np.diag(np.full(n - 1, 1.0e4), -1)
    K[-1, -1] = 1.0e4
    M = np.diag(np.linspace(1.0, 2.0, n))
    return M, 1e-3 * K + 0.5 * M, K


@pytest.mark.parametrize("kind", [DenseTransition, SparseTrapezoid])
def test_reading_through_pending_forces_equals_reading_the_formed_state(kind):
    n, h = 6, 1e-3
    M, C, K = _chain(n)
    rng = np.random.default_rng(3)
    lin = kind(M, C, K, rng.standard_normal(n), h, [np.eye(n)[0]])
    xi = ca.SX.sym("xi", lin.nxi)
    f = ca.SX.sym("f", 4)
    F1 = np.eye(n)[:, [1, 4]]  # two DOFs loaded by one part ...
    F2 = np.column_stack([np.eye(n)[4], rng.standard_normal(n)])  # ... and DOF 4 again
    state = PendingState.after_free_step(lin, xi).plus(F1, f[:2]).plus(F2, f[2:])
    S = rng.standard_normal((3, lin.nxi))
    read = ca.Function("read", [xi, f], [state.read_rows(S), state.value()])
    x0, f0 = rng.standard_normal(lin.nxi), rng.standard_normal(4)
    through, formed = (np.asarray(v).ravel() for v in read(x0, f0))
    # the formed state: the free step plus the increment of each force (independently)
    free = np.asarray(ca.Function("free", [xi], [lin.free(xi)])(x0)).ravel()
    expected = free + (lin.increment(np.eye(n)[1]) * f0[0]
                       + lin.increment(np.eye(n)[4]) * (f0[1] + f0[2])
                       + lin.increment(F2[:, 1]) * f0[3])
    scale = np.abs(expected).max()
    assert np.abs(formed - expected).max() <= 1e-12 * scale
    assert np.abs(through - S @ expected).max() <= 1e-12 * np.abs(S).sum(axis=1).max() * scale
    # DOF 4's two forces are one column: three forces pending, not four
    assert len(state._forces) == 3
