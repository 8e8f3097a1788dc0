"""Hostile timing and input on the rig path, the
loop's controller (the C step through ctypes) and the generated project's replay alike.
Whatever the clock and the samples do (an outage of 1000 periods, jumps of 30 s and
100 s, a 30 % random mix of bad input, alternating garbage, negative, decreasing, frozen
or future times, NaN and infinite clocks), every command is finite, within the drive's
amplitude limit and never moves faster than its rate limit; a controller that cannot go
on enters safe mode (a ramp to zero, latched) instead of wedging; and the project's
replay program gives the loop's commands on every case."""

import subprocess

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.controller.project import build, build_controller, controller_scenario, generate
from hilmpc.hil.record import record
from hilmpc.rig.hostile import CASES, hostile_inputs
from tests.conftest import CHECK_CFLAGS, ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The torsional controller of hil_phases (Kalman, DAQP) over 1.5 s: the project, the
    recorded inputs (t_k, t_sample, effort, speed, torque and WOB on bit)."""
    sc = controller_scenario(load_scenario(ROOT / "scenarios/hil_phases.toml", {
        "hil.estimator": "kalman", "hil.mpc_solver": "qp-daqp",
        "simulation.duration": 1.5, "simulation.analysis_start": 0.75}))
    project = tmp_path_factory.mktemp("adv") / "torsion"
    generate(sc, project)
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_replay")
    _, rec = record(sc)
    return sc, project, np.array(rec.inputs)


def _loop(sc, rows: np.ndarray) -> np.ndarray:
    """The loop's controller (the C step through ctypes, its library at the tests'
    flags) on ``rows``: commands, predicted speeds, desired efforts, safe mode."""
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.stand.emulator import emulator, software_string

    ctl = PredictiveController(sc, software_string(sc)[0], emulator)
    nc = ctl.nc
    out = []
    for row in rows:
        cmd, w, e = ctl.step(row[0], row[1], row[2:2 + nc], row[2 + nc:2 + 2 * nc],
                             row[2 + 2 * nc:])
        out.append(np.concatenate([cmd, w, e, [float(ctl.safe_mode)]]))
    return np.array(out)


def _c(project, rows: np.ndarray, tmp_path) -> np.ndarray:
    np.savetxt(tmp_path / "in.txt", rows, fmt="%.17g")
    subprocess.run([str(project / "hilmpc_replay"), str(tmp_path / "in.txt"),
                    str(tmp_path / "out.txt")], check=True, timeout=60)
    return np.loadtxt(tmp_path / "out.txt", ndmin=2)


@pytest.mark.parametrize("case", CASES)
def test_hostile_timing_and_input(recorded, tmp_path, case):
    sc, project, rows = recorded
    ctl = build_controller(sc)
    data = hostile_inputs(rows, ctl.Tc)[case]
    py = _loop(sc, data)
    c = _c(project, data, tmp_path)
    assert c.shape[0] == len(data)
    for cmd, safe in ((py[:, 0], py[:, -1] > 0), (c[:, 0], c[:, -1].astype(int) & 8 > 0)):
        _check_safe(ctl, case, cmd, safe)
    # garbage (values a million times too large) is rejected by the innovation gate and
    # the load cell's range, so the replay (-O0 -Werror build of the project) and the loop
    # agree on every case
    np.testing.assert_allclose(c[:, 0], py[:, 0], rtol=1e-6, atol=1e-6 * ctl.limit[0])
    assert np.array_equal(c[:, -1].astype(int) & 8 > 0, py[:, -1] > 0)


def _check_safe(ctl, case: str, cmd: np.ndarray, safe: np.ndarray) -> None:
    """Finite, within the amplitude limit, never faster than the rate limit; and no
    wedge: the controller runs on, or ramps down in safe mode, latched."""
    limit, rate = ctl.limit[0], ctl.rate[0]
    assert np.all(np.isfinite(cmd))
    assert np.all(np.abs(cmd) <= limit * (1 + 1e-12))
    steps = np.abs(np.diff(np.concatenate([[ctl.effort0[0]], cmd])))
    assert np.all(steps <= rate * (1 + 1e-9)), (case, steps.max(), rate)
    if safe.any():
        first = int(np.argmax(safe))
        assert np.all(safe[first:])  # latched
        tail = np.abs(cmd[first:])
        assert np.all(np.diff(tail) <= 1e-9)  # towards zero
        assert tail[-1] == 0.0 or len(tail) * rate < tail[0]
    elif case in ("outage_1000", "jump_30s", "jump_100s", "frozen_samples"):
        pytest.fail(f"{case}: running blind without entering safe mode")
