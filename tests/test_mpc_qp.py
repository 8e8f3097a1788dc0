"""The O2 QP by DAQP on its independent blocks (hilmpc.control.stand_mpc,
solved in the C step), against an independent solution of the whole QP (OSQP at 1e-11
with polishing) on seeded instances whose amplitude and rate limits bind."""

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from hilmpc.control.stand_mpc import block_variables, qp_blocks

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler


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


def _reference(mpc, error: np.ndarray, T_prev: np.ndarray) -> np.ndarray:
    """The whole QP (not split) by OSQP at 1e-11 with polishing, from the design's
    matrices: the first commands."""
    N, nz = mpc.horizon, mpc.H.shape[0]
    e = error / mpc.scale
    prev = np.repeat(T_prev / mpc.limit, N)
    lo = np.concatenate([-1.0 - prev, np.repeat(-mpc.rate / mpc.limit, N)])
    hi = np.concatenate([1.0 - prev, np.repeat(mpc.rate / mpc.limit, N)])
    qp = osqp.OSQP()
    qp.setup(P=sp.csc_matrix(np.triu(mpc.H)), q=-2.0 * mpc.G.T @ e,
             A=sp.csc_matrix(np.vstack([np.eye(nz), mpc.A_rate])), l=lo, u=hi,
             verbose=False, eps_abs=1e-11, eps_rel=1e-11, max_iter=200_000, polishing=True)
    x = qp.solve(raise_error=True).x
    return T_prev + x[::N] * mpc.limit


def test_the_steps_qp_equals_the_whole_qp_with_the_limits_binding():
    """The step's O2 (the C, hilmpc_mpc) on the five-channel controller (drive limits at
    5 %: three blocks, torsion and each lateral plane's force and moment) for 60 seeded
    free-response errors and previous commands: the commands of the whole QP within 1e-7
    of each limit, the limits held, no fallback; the QP solved in most instances."""
    from hilmpc.bench import tightened
    from hilmpc.config.loader import load_scenario
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.controller.project import controller_scenario
    from hilmpc.stand.emulator import emulator, software_string
    from tests.conftest import ROOT

    sc = tightened(controller_scenario(load_scenario(
        ROOT / "scenarios/hil_lateral_phases.toml",
        {"simulation.duration": 0.2, "simulation.analysis_start": 0.1})), 0.05)
    ctl = PredictiveController(sc, software_string(sc)[0], emulator)
    mpc = ctl.design.o2
    assert len(mpc.blocks) == 3 and mpc.nc == 5
    rng = np.random.default_rng(7)
    limit, rate, N = mpc.limit, mpc.rate, mpc.horizon
    for _ in range(60):
        T_prev = rng.uniform(-0.9, 0.9, mpc.nc) * limit
        error = rng.normal(0.0, 0.3, mpc.nc * N) * np.repeat(limit, N)
        u, status = ctl.mpc(error, T_prev)
        assert status == 0
        ref = _reference(mpc, error, T_prev)
        assert np.max(np.abs(u - ref) / limit) <= 1e-7
        assert np.all(np.abs(u) <= limit * (1 + 1e-9))
        assert np.all(np.abs(u - T_prev) <= rate * (1 + 1e-6))
    assert ctl.qp_calls >= 45  # the limits bound in most instances


def test_the_mhe_window_qp_is_optimal_within_the_bounds():
    """The step's bounded MHE window QP (the C, hilmpc_window_qp: DAQP, the variables
    scaled to the Hessian's unit diagonal) on the torsional controller's window (29
    variables, condition 6e18) for 200 seeded unconstrained solutions whose bit-torque
    inputs lie beyond their bounds: within the bounds and at the box QP's minimum (its
    optimality conditions checked directly, to 1e-9 of the gradient's scale, measured
    6e-12; OSQP does not converge to 1e-12 on a problem of this condition, 1e13 scaled).
    CasADi's qrqp, which solved it before, passes this test on the torsional
    and two-channel windows, but on a small well-conditioned window (the 4-state seeded
    system of tests/test_estimation.py, 5 steps, noise bounds 0.01) it reported success
    with the bounds violated by up to 200 times their size on 9 of 200 instances."""
    from hilmpc.config.loader import load_scenario
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.controller.project import controller_scenario
    from hilmpc.stand.emulator import emulator, software_string
    from tests.conftest import ROOT

    sc = controller_scenario(load_scenario(ROOT / "scenarios/hil_phases.toml", {
        "hil.estimator": "mhe", "simulation.duration": 0.2,
        "simulation.analysis_start": 0.1}))
    ctl = PredictiveController(sc, software_string(sc)[0], emulator)
    mhe = ctl.design.o3.mhe
    H, lo, hi = mhe.H, mhe.lo, mhe.hi
    bounded = np.isfinite(lo)
    s = 1.0 / np.sqrt(np.diag(H))
    Hs = s[:, None] * H * s[None, :]
    rng = np.random.default_rng(11)
    solved = 0
    for _ in range(200):
        z0 = rng.normal(size=H.shape[0]) * s  # about one unit of the cost per variable
        z0[bounded] = rng.uniform(-3.0, 3.0, bounded.sum()) * hi[bounded]
        z, status = ctl.window_qp(z0)
        assert status == 0
        assert np.all(z[bounded] >= lo[bounded] * (1 + 1e-9))
        assert np.all(z[bounded] <= hi[bounded] * (1 + 1e-9))
        # optimal (the KKT conditions of the box QP in y = z / s, convex: sufficient):
        # the gradient vanishes on the free variables and points into the box on the
        # bounds that hold them
        y, f = z / s, -s * (H @ z0)
        grad = Hs @ y + f
        tol = 1e-9 * (np.abs(f).max() + np.abs(Hs) @ np.abs(y)).max()
        at_lo = bounded & np.isclose(z, lo, rtol=1e-9, atol=0)
        at_hi = bounded & np.isclose(z, hi, rtol=1e-9, atol=0)
        free = ~(at_lo | at_hi)
        assert np.all(np.abs(grad[free]) <= tol)
        assert np.all(grad[at_lo] >= -tol) and np.all(grad[at_hi] <= tol)
        solved += np.any(np.abs(z0[bounded]) > hi[bounded])
    assert solved >= 150  # the bounds bound in most instances
