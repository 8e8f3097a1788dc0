"""Virtual HIL: ideal coupling against the reference, the naive coupling's distortion and
divergence, and the stability analysis against a closed form and against simulation."""

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.hil import stability
from hilmpc.hil.cosim import run_reference
from hilmpc.hil.fidelity import fidelity
from hilmpc.hil.runner import run_mode
from hilmpc.physics.sections import polar_moment
from tests.conftest import ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

SHORT = {"simulation.duration": 4.0, "simulation.analysis_start": 2.0}


def phases(**extra):
    return load_scenario(ROOT / "scenarios/hil_phases.toml", {**SHORT, **extra})


@pytest.fixture(scope="module")
def reference():
    return run_reference(phases())


@pytest.fixture(scope="module")
def reference_tc():
    """The reference at the control period's step (the ideal coupling's own)."""
    return run_reference(phases(), substeps=1)


@pytest.mark.parametrize("causality", ["torque", "speed"])
def test_ideal_coupling_reproduces_the_reference(reference_tc, causality):
    """Ideal coupling (exact interface, no stand, no delay), J2 <= 1 % against
    the reference at the coupling's own step T_c, in both causalities (like with like:
    the reference that judges the HIL runs steps at T_c / 4, and its convergence is
    tested in test_rock.py)."""
    sc = phases(**{"hil.mode": "ideal", "hil.causality": causality, "hil.phases": []})
    f = fidelity(run_mode(sc), reference_tc, 2.0)
    assert f["stable"]
    for key in ("bit_speed", "interface_speed", "interface_torque"):
        assert f["global"][key]["J2"] <= 0.01, key


def test_stand_elasticity_distorts_and_delay_diverges(reference):
    naive = fidelity(run_mode(phases(**{"hil.mode": "naive"})), reference, 2.0)
    assert naive["stable"]
    assert naive["global"]["bit_speed"]["J2"] > 0.03  # visibly distorted
    sc = phases(**{"hil.mode": "naive", "hil.stand.delays.actuator": 0.06,
                   "simulation.duration": 8.0})
    r = run_mode(sc)
    assert not r.stable and r.stopped_at < 8.0  # detected, then stopped


def test_speed_command_needs_hardware_softer_than_software():
    """|Z_hw| > |Z_sw| at high frequency (BHA inertia against the pipe): the uncompensated
    speed command is unstable for any delay, as docs/physics.md states."""
    r = stability.critical_delay(phases(), "ideal", "speed", points=3000)
    assert r["unstable_for_any_delay"]


def test_critical_delay_closed_form():
    """A (nearly) non-reflecting pipe on the specimen's inertia: tau_cr = pi J / (2 zeta)."""
    sc = load_scenario(ROOT / "scenarios/hil_phases.toml", {
        "model.sections[0].length": 20000.0, "model.mesh.element_length": 20.0,
        "model.cut_position": 20000.0, "model.damping.rayleigh_ratio": 0.08,
        "model.damping.rayleigh_frequencies": [0.5, 50.0], "hil.mode": "ideal",
        "operation.weight_on_bit": 1.0})
    r = stability.critical_delay(sc, "ideal", "torque", points=3000)
    c = sc.model.sections[1]
    J = 7850.0 * polar_moment(c.outer_diameter, c.inner_diameter) * c.length \
        + sc.model.bit.inertia
    zeta = 7850.0 * polar_moment(0.127, 0.1086) * math.sqrt(79.3e9 / 7850.0)
    assert r["critical_delay_s"] == pytest.approx(math.pi * J / (2 * zeta), rel=0.05)


@pytest.mark.parametrize("causality,delays", [
    ("torque", [0.002, 0.003, 0.004, 0.005, 0.006, 0.008]),
    ("speed", [0.0, 0.0005, 0.001, 0.0015, 0.002, 0.0025, 0.003])])
def test_analysis_agrees_with_simulation(causality, delays):
    """The naive critical delay from analysis and from simulation within 20 %
    (measured 5.31 vs 5.68 ms torque, 2.30 vs 1.96 ms speed command). The speed command's
    crossing lies at 106 Hz, where M1's cut impedance must stay close to M0's."""
    sc = load_scenario(ROOT / "scenarios/hil_steady_slip.toml")
    analysed = stability.critical_delay(sc, "naive", causality)["critical_delay_s"]
    sim = stability.simulated_critical_delay(sc, "naive", causality, delays)
    assert sim["critical_total_delay_s"] == pytest.approx(analysed, rel=0.20)


def test_growth_rate_of_a_known_envelope():
    import numpy as np

    t = np.arange(0, 10, 1e-3)
    x = np.exp(0.3 * t) * np.sin(2 * np.pi * 5 * t)
    assert stability.growth_rate(t, x) == pytest.approx(0.3, rel=0.05)
    assert stability.growth_rate(t, np.exp(-0.2 * t) * np.sin(30 * t)) < 0


@pytest.fixture(scope="module")
def naive_at_20ms(reference):
    """The uncompensated stand's bit-speed J2 at 20 ms total loop delay (over 2-4 s)."""
    naive = run_mode(phases(**{"hil.mode": "naive", "hil.stand.delays.sensor": 0.01,
                              "hil.stand.delays.actuator": 0.009}))
    return fidelity(naive, reference, 2.0)["global"]["bit_speed"]["J2"]


@pytest.mark.parametrize("mismatch", [0.0, 0.2, -0.2])
def test_predictive_restores_fidelity_at_20ms(reference, naive_at_20ms, mismatch):
    """With the stand elasticity present and 20 ms total loop delay, the
    predictive coupling is stable with J2 <= 5 % (here over 0-4 s; stand stiffness and
    actuator inertia off by +-20 % from what the controller knows)."""
    sc = phases(**{"hil.mode": "predictive", "hil.stand.delays.sensor": 0.01,
                   "hil.stand.delays.actuator": 0.009,
                   "hil.mismatch.coupling_stiffness": mismatch,
                   "hil.mismatch.actuator_inertia": -mismatch})
    f = fidelity(run_mode(sc), reference, 2.0)
    assert f["stable"]
    assert f["global"]["bit_speed"]["J2"] <= 0.05
    assert f["global"]["interface_torque"]["J2"] <= 0.05
    assert f["global"]["bit_speed"]["J2"] < 0.25 * naive_at_20ms


def test_predictive_holds_the_last_command_on_a_non_finite_measurement():
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.stand.emulator import emulator, software_string

    sc = phases(**{"hil.mode": "predictive"})
    sw, _ = software_string(sc)
    ctl = PredictiveController(sc, sw, emulator)
    good = [ctl.step(k * 1e-3, k * 1e-3, [0.0], [sc.operation.rig_speed])[0][0] for k in range(5)]
    cmd, _, _ = ctl.step(5e-3, 5e-3, [float("nan")], [float("nan")])
    assert np.all(np.isfinite(cmd))
    assert ctl.faults == 1
    W = sc.operation.rig_speed
    after = [ctl.step(k * 1e-3, k * 1e-3, [0.0], [W])[0][0] for k in range(6, 12)]
    assert all(math.isfinite(c) for c in after)  # the estimate was not poisoned
    assert ctl.faults == 1
    assert good


def test_garbage_samples_are_outliers_and_never_enter_the_estimate():
    """A sample a million times off (its NIS beyond the gate) and a load-cell
    reading beyond its range are rejected and counted; outliers for longer than
    blind_time are running blind: safe mode."""
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.stand.emulator import emulator, software_string

    sc = phases(**{"hil.mode": "predictive"})
    sw, _ = software_string(sc)
    ctl, twin = (PredictiveController(sc, sw, emulator) for _ in range(2))
    W, n_rock = sc.operation.rig_speed, len(ctl.rock_signals)
    assert n_rock == 2  # torque and weight on bit
    nx = ctl.design.o3.x.size
    loads = [0.0, sc.operation.weight_on_bit]
    for k in range(5):
        for c in (ctl, twin):
            c.step(k * 1e-3, k * 1e-3, [0.0], [W], loads)
    used = ctl.corrections
    cmd, _, _ = ctl.step(5e-3, 5e-3, [1e9], [W], loads)
    twin.step(5e-3, 5e-3, [math.nan], [math.nan], loads)  # no measurement at all
    after, j = ctl.estimate(nx)
    assert ctl.faults == 1 and ctl.corrections == used and ctl.status[-1] & 1  # rejected
    assert np.all(np.isfinite(cmd)) and j == 5
    # the outlier left the estimate as no measurement does: the model's alone
    np.testing.assert_array_equal(after, twin.estimate(nx)[0])
    ctl.step(6e-3, 6e-3, [0.0], [W], [1e12, sc.operation.weight_on_bit])  # torque on bit
    assert ctl.faults == 2 and ctl.corrections == used + 1
    k = 7
    while not ctl.safe_mode and k < 500:
        ctl.step(k * 1e-3, k * 1e-3, [1e9], [W], loads)
        k += 1
    # the first step more than blind_time after the last good sample (6 ms) enters it
    assert ctl.safe_mode and (k - 1) == math.floor(6 + sc.hil.blind_time / 1e-3 + 1e-9) + 1


def test_every_loop_controller_satisfies_one_interface():
    """The loop's controller (its design's parts O3, O1, O2 separate),
    the recorder around it and the UDP link satisfy :class:`StandController`; the
    controller module does not import the loop (no import circle)."""
    import subprocess
    import sys

    from hilmpc.controller.observer import StandObserver
    from hilmpc.controller.prediction import DelayPredictor
    from hilmpc.controller.predictive import PredictiveController
    from hilmpc.hil.record import Recorder
    from hilmpc.rig.udp import UdpLink
    from hilmpc.stand.emulator import emulator, software_string
    from hilmpc.stand.interface import StandController

    sc = phases(**{"hil.mode": "predictive"})
    sw, _ = software_string(sc)
    ctl = PredictiveController(sc, sw, emulator)
    assert isinstance(ctl.design.o3, StandObserver)
    assert isinstance(ctl.design.o1, DelayPredictor)
    link = UdpLink(sc, ("127.0.0.1", 9))
    try:
        for c in (ctl, Recorder(ctl), link):
            assert isinstance(c, StandController), type(c).__name__
    finally:
        link.close(bye=False)
    law, breakaways = Recorder(ctl).identified_law()
    np.testing.assert_array_equal(law, ctl.design.o3.identifier.theta0)
    assert breakaways == 0 and link.identified_law() is None
    code = "import sys, hilmpc.controller.predictive; sys.exit('hilmpc.hil.cosim' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_predictive_needs_torque_command():
    """Refused when the scenario is loaded, naming the file and the phase."""
    from hilmpc.errors import InputError

    with pytest.raises(InputError, match=r"hil_phases.toml: hil.phases\[4\].causality: phase "
                       r"'4_predictive' is predictive.*torque"):
        phases(**{"hil.causality": "speed"})


def test_estimator_divergence_ramps_to_a_safe_setpoint():
    """Measurements that contradict the model (a broken torque sensor reading +5 kN m):
    the innovation test trips, the controller leaves the loop and ramps the torque to
    zero at the drive's rate limit, without a jump."""
    from hilmpc.controller.predictive import NIS_WINDOW, PredictiveController
    from hilmpc.stand.emulator import emulator, software_string

    sc = phases(**{"hil.mode": "predictive"})
    sw, _ = software_string(sc)
    ctl = PredictiveController(sc, sw, emulator)
    W = sc.operation.rig_speed
    cmds, trip = [], None
    for k in range(NIS_WINDOW + 400):
        cmds.append(ctl.step(k * 1e-3, k * 1e-3, [5000.0], [W])[0][0])
        if trip is None and ctl.safe_mode:
            trip = k
    assert trip is not None and ctl.faults >= 1
    rate = sc.hil.stand.actuator.torque_rate_limit * 1e-3
    after = np.array(cmds[trip - 1:])
    assert np.all(np.abs(np.diff(after)) <= rate + 1e-9)  # no jump
    assert np.all(np.abs(np.diff(np.abs(after))) <= 1e-9 + rate) and after[-1] == 0.0
    assert all(math.isfinite(c) for c in cmds)


def test_consistent_measurements_do_not_trip_the_innovation_test(reference):
    sc = phases(**{"hil.mode": "predictive", "hil.stand.delays.sensor": 0.01,
                   "hil.stand.delays.actuator": 0.009})
    r = run_mode(sc)
    assert r.stable and r.info.get("safe_mode") is False


@pytest.mark.parametrize("estimator", ["mhe", "kalman"])
def test_predictive_with_jitter_and_a_fractional_delay(reference, estimator):
    """Samples between grid points (10.5 ms sensor delay plus 0-2 ms jitter) are placed at
    their sample times: no false divergence alarm, fidelity kept."""
    sc = phases(**{"hil.mode": "predictive", "hil.estimator": estimator,
                   "hil.stand.delays.sensor": 0.0105, "hil.stand.delays.jitter": 0.002,
                   "hil.stand.delays.actuator": 0.009})
    r = run_mode(sc)
    f = fidelity(r, reference, 2.0)
    assert r.stable and r.info["safe_mode"] is False
    assert f["global"]["bit_speed"]["J2"] <= 0.05


def test_the_substepped_string_is_its_steps_with_the_cut_speed_ramped():
    """The virtual string's step of T_c (``hil.string_substeps`` = 4) equals four steps of
    T_c / 4 fed the cut speed ramped linearly from its value at the start of the period to
    the input (1e-12), and a cut speed that changes within the period moves the string
    closer to a fine step's answer than one step of T_c does (a 3 rad/s step of the cut
    speed, the cut torque over 50 ms against 32 substeps)."""
    from hilmpc.stand.emulator import software_string

    sc = phases(**{"hil.mode": "predictive"})
    sw4, _ = software_string(sc)
    fine_sc = phases(**{"hil.mode": "predictive", "hil.string_substeps": 1,
                        "hil.controller_rate": 4 * sc.hil.controller_rate})
    sw_h, _ = software_string(fine_sc)  # the same string at T_c / 4, one step each
    row = sw4.read_row(sw4.model, "cut", "v")
    w0 = sc.operation.rig_speed
    x, target = sw4.x0.copy(), w0 + 3.0
    x4, y4 = (v.full().ravel() for v in sw4.fn(x, [target]))
    xs = x.copy()
    start = w0 + row @ xs
    for i in range(4):
        xs, ys = (v.full().ravel() for v in sw_h.fn(xs, [start + (i + 1) / 4 * (target - start)]))
    np.testing.assert_allclose(x4, xs, rtol=0, atol=1e-12 * max(1.0, np.abs(xs).max()))
    np.testing.assert_allclose(y4, ys, rtol=1e-12, atol=1e-9)

    def cut_torque(m: int, periods: int = 50) -> np.ndarray:
        s = software_string(phases(**{"hil.mode": "predictive", "hil.string_substeps": m}))[0]
        x, out = s.x0.copy(), []
        for _ in range(periods):
            x, y = (v.full().ravel() for v in s.fn(x, [w0 + 3.0]))
            out.append(y[-1])
        return np.array(out)

    fine = cut_torque(32)
    err = {m: float(np.sqrt(np.mean((cut_torque(m) - fine) ** 2))) for m in (1, 4)}
    assert err[4] < 0.3 * err[1]  # measured 0.24: first order in the substeps (the ramp)


def test_the_linearised_free_response_is_the_nonlinear_one_to_first_order():
    """hil.free_response_nonlinear: the first n periods are the nonlinear block's exactly,
    the rest its linearisation at the initial steady state, whose error from the
    nonlinear rollout grows as the square of the state's distance from it (first-order
    exact), on the bit's slipping branch."""
    from hilmpc.controller.design import ControllerDesign
    from hilmpc.stand.emulator import emulator, software_string

    def controller(n):
        sc = phases(**{"hil.mode": "predictive", "hil.free_response_nonlinear": n})
        sw, _ = software_string(sc)
        return ControllerDesign(sc, sw, emulator)

    full, part, linear = controller(None), controller(3), controller(0)
    nom, N = full.nominal, full.horizon
    rock = full.o3.rock_prediction()
    # a direction: the observer's state after a torque step of 2 % of the drive's limit
    x1, xa1, _ = nom.block(nom.x0, nom.xa0, nom.effort0 + 0.02 * full.limit, nom.ref_speed,
                           rock)
    dx, dxa = (np.asarray(a).ravel() - b for a, b in ((x1, nom.x0), (xa1, nom.xa0)))

    def free(ctl, eps):
        return np.asarray(ctl.o1.tail(nom.x0 + eps * dx, nom.xa0 + eps * dxa, nom.ref_speed,
                                      ctl.x_sw, nom.effort0, rock)[2]).ravel()

    assert np.allclose(free(linear, 0.0), free(full, 0.0), rtol=0, atol=1e-6)
    e1, e2 = (np.max(np.abs(free(linear, e) - free(full, e))) for e in (0.5, 1.0))
    spread = np.max(np.abs(free(full, 1.0) - free(full, 0.0)))
    assert e2 < 0.05 * spread  # the linear map carries the response
    assert 3.0 < e2 / e1 < 5.0  # second order
    f_full, f_part = free(full, 1.0), free(part, 1.0)
    head = np.arange(N) < 3  # channel-major, one channel
    assert np.array_equal(f_part[head], f_full[head])
    assert np.max(np.abs(f_part[~head] - f_full[~head])) < 0.05 * spread
