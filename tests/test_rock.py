"""The true rock and the controller's belief are separate,
the rock load cell measures torque and weight on bit, the controller identifies the law
online, and the predictive coupling stays faithful on a rock it was not told about."""

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.config.schema import FallingFriction
from hilmpc.control.rock_identification import MEMORY, RockIdentifier
from hilmpc.controller.predictive import PredictiveController
from hilmpc.hil.cosim import initial_readings, run_reference
from hilmpc.hil.fidelity import fidelity
from hilmpc.hil.runner import run_mode
from hilmpc.physics.bitrock import friction_coefficient
from hilmpc.stand.channels import rock_readings
from hilmpc.stand.rock import prior_friction, true_rock
from tests.conftest import ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

# the hardest combination: static +20 %, kinetic -20 %, decay x2
COMBINED = {"hil.rock_mismatch.static_friction": 0.2,
            "hil.rock_mismatch.kinetic_friction": -0.2, "hil.rock_mismatch.decay": 1.0}


def predictive(duration: float = 5.0, **extra):
    """The predictive phase of hil_phases (20 ms loop delay)."""
    return load_scenario(ROOT / "scenarios/hil_phases.toml", {
        "simulation.duration": duration, "simulation.analysis_start": 0.5 * duration,
        "hil.mode": "predictive", "hil.stand.delays.sensor": 0.010,
        "hil.stand.delays.actuator": 0.009, **extra})


def test_true_rock_and_belief_are_separate():
    """The mismatch scales the true law (stand and reference), not the controller's prior;
    ``rock_prior`` is the controller's belief alone."""
    sc = predictive(**COMBINED)
    law = sc.model.bit.friction
    truth = true_rock(sc).model.bit.friction
    assert (truth.static_friction, truth.kinetic_friction, truth.decay) == pytest.approx(
        (1.2 * law.static_friction, 0.8 * law.kinetic_friction, 2.0 * law.decay))
    assert prior_friction(sc) == law  # the controller starts from the file's law
    # the stand's load cell reads the true rock before the first sample
    W, wob, R = sc.operation.rig_speed, sc.operation.weight_on_bit, 0.5 * sc.model.bit.diameter
    assert initial_readings(sc)["torque_bit"] == pytest.approx(
        wob * R * float(friction_coefficient(W, truth)), rel=1e-12)
    # the reference drills the true rock: its slipping bit's torque in the first period
    ref = run_reference(predictive(0.05, **COMBINED))
    omega, torque = ref.signals["omega_bit"][0], ref.signals["torque_bit"][0]
    mu = torque / (wob * R)
    assert mu == pytest.approx(float(friction_coefficient(omega, truth)), rel=1e-3)
    assert abs(mu - float(friction_coefficient(omega, law))) > 0.05
    # the controller's own prior, set apart from the truth
    believed = FallingFriction(static_friction=0.7, kinetic_friction=0.45, decay=1.2,
                               reference_speed=3.0)
    sc2 = predictive(**COMBINED)
    sc2.hil.rock_prior = believed
    from hilmpc.stand.emulator import emulator, software_string

    ctl = PredictiveController(sc2, software_string(sc2)[0], emulator)
    np.testing.assert_array_equal(ctl.design.o3.law, [0.7, 0.45, 1.2])
    np.testing.assert_array_equal(ctl.identified_law()[0], [0.7, 0.45, 1.2])  # in the C
    assert true_rock(sc2).model.bit.friction == truth


def test_rock_load_cell_readings_and_their_bad_input():
    """The lab stand's load cell gives torque and WOB with its noise and resolution; a
    non-finite reading is rejected and counted, a reading of the wrong size refused."""
    sc = predictive(0.1)
    assert rock_readings(sc) == ("torque_bit", "wob")
    seen = []

    class Recording(PredictiveController):
        def step(self, t_k, t_s, efforts, speeds, loads=None):
            seen.append(np.array(loads))
            return super().step(t_k, t_s, efforts, speeds, loads)

    res = run_mode(sc, controller_factory=Recording)
    loads = np.array(seen)
    assert loads.shape == (100, 2)
    s = sc.hil.stand.sensors
    assert np.all(np.abs(loads[:, 0] / s.bit_torque_resolution
                         - np.round(loads[:, 0] / s.bit_torque_resolution)) < 1e-9)
    wob_error = loads[:, 1] - sc.operation.weight_on_bit  # constant WOB: noise only
    assert 0.5 * s.wob_noise < np.std(wob_error) < 2.0 * s.wob_noise
    assert res.info["controller_faults"] == 0
    # bad readings, on a controller built for the scenario
    from hilmpc.stand.emulator import emulator, software_string

    ctl = PredictiveController(sc, software_string(sc)[0], emulator)
    y = ctl.design.nominal.output(ctl.design.o3.x)
    ctl.step(0.0, -0.01, y[:1], y[1:], [6680.0, 1e5])
    law, faults = ctl.identified_law()[0], ctl.faults
    ctl.step(1e-3, -0.009, y[:1], y[1:], [np.nan, 1e5])
    assert ctl.faults == faults + 1
    np.testing.assert_array_equal(ctl.identified_law()[0], law)
    with pytest.raises(ValueError, match="readings"):
        ctl.step(2e-3, -0.008, y[:1], y[1:], [6680.0])


def _synthetic_cycles(truth: FallingFriction, wob: float, R: float, cycles: int,
                      rebound: bool = False):
    """Load-cell readings (torque, WOB, bit speed) of stick-slip cycles on the law
    ``truth``: a slip decelerating from 20 rad/s to rest, a stick whose reaction torque
    ramps up to the static limit, the breakaway and the acceleration back to 20 rad/s.
    ``rebound``: each stick first unloads (a reaction that falls, as after an impact)."""
    def slip(omegas):
        return [(wob * R * float(friction_coefficient(w, truth)), wob, w) for w in omegas]

    limit = wob * R * truth.static_friction
    out = []
    for _ in range(cycles):
        out += slip(np.linspace(20.0, 0.3, 200))
        if rebound:  # a short stick, released with its reaction fallen (a sample that
            # reads 0.3 rad/s: neither a breakaway nor a slip sample)
            out += [(0.9 * limit, wob, 0.0)] * 5 + [(0.4 * limit, wob, 0.3)]
        out += [(t, wob, 0.0) for t in np.linspace(0.3 * limit, 0.99995 * limit, 500)]
        out += slip(np.linspace(0.3, 20.0, 100))
    return out


@pytest.mark.parametrize("rebound", [False, True])
def test_identification_recovers_a_known_law(rebound):
    """The identifier alone on synthetic readings of a known law (prior: the reference
    string's): static friction from the breakaway peaks, kinetic friction and decay from
    the slip branch, within 1 % (the decay 5 %) after two cycles; a stick released with its torque
    fallen (a rebound) is not taken as a breakaway."""
    prior = FallingFriction(static_friction=0.8, kinetic_friction=0.5, decay=0.9,
                            reference_speed=3.0)
    truth = FallingFriction(static_friction=0.96, kinetic_friction=0.4, decay=1.8,
                            reference_speed=3.0)
    wob, R = 1e5, 0.108
    ident = RockIdentifier(prior, R, wob, np.zeros(1), 2 * math.pi, speed_sensor=True)
    theta, P, mem = ident.theta0, ident.P0, ident.mem0
    for reading in _synthetic_cycles(truth, wob, R, 2, rebound):
        theta, P, mem, law = ident.update(theta, P, mem, reading, [0.0])
    theta, mem = theta.full().ravel(), mem.full().ravel()
    np.testing.assert_allclose(theta[:2], [0.96, 0.4], rtol=0.01)
    assert theta[2] == pytest.approx(1.8, rel=0.05)
    assert mem[2] == 2  # breakaways: the rebounds are not counted
    # a reaction above the static limit believed when the stick began is not predicted
    # to break the bit free: stuck for 100 samples, peak 1.05, begun under mu_s 0.96
    stuck = (0.99 * wob * R * 1.1, wob, 0.0)
    mem_stuck = _memory(ident, stuck=1.0, peak=1.05, breakaways=2.0, highest=1.05,
                        last=1.05, stuck_samples=100.0, onset=0.96)
    _, _, mem_s, law = ident.update([1.05, 0.4, 1.8], P, mem_stuck, stuck, [0.0])
    assert float(law[0]) > 1.08
    # and the same stick begun under a belief it does not exceed is predicted by the law,
    # its static friction raised by hold_sigmas of its standard deviations (after two
    # cycles a few thousandths) ...
    mem_held = _memory(ident, stuck=1.0, peak=1.05, breakaways=2.0, highest=1.05,
                       last=1.05, stuck_samples=100.0, onset=1.06)
    th1, P1, _, law = ident.update([1.06, 0.4, 1.8], P, mem_held, (wob * R, wob, 0.0), [0.0])
    sigma = math.sqrt(float(P1[0, 0]))
    assert 0 < sigma < 0.01
    assert float(law[0]) == pytest.approx(float(th1[0]) + ident.settings.hold_sigmas * sigma,
                                          rel=1e-9)
    # ... while a slipping bit's law is the identified one
    th_slip, _, _, law = ident.update([1.06, 0.4, 1.8], P, _memory(ident, breakaways=2.0),
                                      (0.5 * wob * R, wob, 10.0), [0.0])
    assert float(law[0]) == float(th_slip[0])
    # before the first breakaway (the prior's spread) a stuck bit is held: no breakaway is
    # predicted below the prior's mu_s plus its standard deviation, 0.8 + 0.24
    _, _, _, law = ident.update(ident.theta0, ident.P0, _memory(ident, stuck=1.0, peak=0.5,
                                                                  highest=0.5, last=0.5,
                                                                  onset=0.8),
                                (0.5 * wob * R, wob, 0.0), [0.0])
    assert float(law[0]) > 1.0


def _memory(ident, **named):
    """The identifier's memory vector with the named entries set (the rest initial)."""
    mem = ident.mem0.copy()
    for key, value in named.items():
        mem[MEMORY.index(key)] = value
    return mem


def test_the_start_is_fitted_as_a_batch():
    """The start-up transient of the rock sweep's point 11 (static +29 %, kinetic -29 %:
    the law (1.029, 0.355, 0.833) against the prior (0.8, 0.5, 0.9)): the bit slows from
    3.1 rad/s into its first stick, 16 samples read by the load cell (its noise) with the
    near-bit speed. Fitted as one batch (the last three samples before the stick
    dropped) the law is within 1 % (decay 3 %) before any breakaway (measured 1.0295 /
    0.3527 / 0.826); sample by sample (``batch_samples = 0``) the first samples, fitted
    under a static friction they had not refuted yet, drove the decay far off (measured
    0.065; to its bound, 0.045, in the closed loop)."""
    from hilmpc.control.rock_identification import IdentifierSettings

    prior = FallingFriction(static_friction=0.8, kinetic_friction=0.5, decay=0.9,
                            reference_speed=3.0)
    truth = FallingFriction(static_friction=1.0289, kinetic_friction=0.3551,
                            decay=0.8326, reference_speed=3.0)
    wob, R = 1e5, 0.108
    rng = np.random.default_rng(11)
    speeds = np.concatenate([[6.283], np.geomspace(3.1, 0.58, 15), [0.0, 0.0]])
    readings = [(float(friction_coefficient(w, truth)) * wob * R + rng.normal(0, 5.0),
                 wob + rng.normal(0, 100.0), w) for w in speeds]
    for batch, tol in ((32, (0.01, 0.01, 0.03)), (0, None)):
        ident = RockIdentifier(prior, R, wob, np.zeros(1), 2 * math.pi, speed_sensor=True,
                               settings=IdentifierSettings(batch_samples=batch))
        theta, P, mem = ident.theta0, ident.P0, ident.mem0
        for reading in readings:
            theta, P, mem, _ = ident.update(theta, P, mem, reading, [0.0])
        theta = theta.full().ravel()
        true = [truth.static_friction, truth.kinetic_friction, truth.decay]
        if tol is not None:
            for value, exact, rel in zip(theta, true, tol, strict=True):
                assert value == pytest.approx(exact, rel=rel), theta
            # 16 slip samples, the last three dropped at the stick's onset
            assert float(mem[MEMORY.index("batch")]) == 16 - ident.settings.batch_drop
        else:
            assert abs(theta[2] / truth.decay - 1.0) > 0.2


def test_a_slipping_torque_above_the_believed_static_friction_is_not_fitted():
    """After the start's batch, a slip sample above the static friction believed refutes
    it: mu_s rises to it, and
    mu_c and the decay are left as they were (fitting them under the refuted mu_s drove
    mu_c up to mu_s); a slip sample below it is fitted."""
    prior = FallingFriction(static_friction=0.8, kinetic_friction=0.5, decay=0.9,
                            reference_speed=3.0)
    wob, R = 1e5, 0.108
    ident = RockIdentifier(prior, R, wob, np.zeros(1), 2 * math.pi, speed_sensor=True)
    # after a breakaway (the start's batch, which fits all three, is over)
    theta, P, mem = ident.theta0, ident.P0, _memory(ident, breakaways=1.0)
    above = (0.93 * wob * R, wob, 0.8)  # slipping at 0.8 rad/s with mu 0.93 > 0.8
    th1 = ident.update(theta, P, mem, above, [0.0])[0].full().ravel()
    assert th1[0] == pytest.approx(0.93, rel=1e-9)
    np.testing.assert_allclose(th1[1:], theta[1:], rtol=1e-12)
    below = (0.70 * wob * R, wob, 0.8)  # mu 0.70: below the prior's mu(0.8) = 0.74
    th2 = ident.update(theta, P, mem, below, [0.0])[0].full().ravel()
    def law(th):
        return float(friction_coefficient(0.8, FallingFriction(
            static_friction=th[0], kinetic_friction=th[1], decay=th[2], reference_speed=3.0)))

    assert law(th2) < law(theta) - 0.01  # moved towards the sample


def test_a_long_stick_seen_released_late_is_a_breakaway():
    """On a steep law the first sample whose (estimated) speed shows the release already
    has the collapsed torque: a stick of at least ``min_stick_samples`` whose last stuck
    sample held the peak is a breakaway all the same (its peak measures mu_s), where a
    short stick released so is a rebound (``test_identification_recovers_a_known_law``)."""
    prior = FallingFriction(static_friction=0.8, kinetic_friction=0.5, decay=0.9,
                            reference_speed=3.0)
    wob, R = 1e5, 0.108
    ident = RockIdentifier(prior, R, wob, np.zeros(1), 2 * math.pi, speed_sensor=True)
    n = ident.settings.min_stick_samples
    for length, counted in ((n, 1), (n // 4, 0)):
        theta, P, mem = ident.theta0, ident.P0, ident.mem0
        stick = [(t, wob, 0.0) for t in np.linspace(0.5, 0.9, length) * wob * R]
        for reading in [*stick, (0.55 * wob * R, wob, 3.0)]:
            theta, P, mem, _ = ident.update(theta, P, mem, reading, [0.0])
        assert float(mem[2]) == counted, length
        if counted:
            assert float(theta[0]) == pytest.approx(0.9, rel=0.01)


def test_the_reference_is_converged_in_its_step():
    """The judge of every HIL figure: the reference at the emulator's step (T_c / 4) agrees
    with one at half that step to within 1 % (bit-speed J2 over the first stick-slip cycle,
    measured 0.32 %) on the sweep's most violent rock (point 13: static +7.6 %, kinetic
    -27.9 %, decay x0.86), while a reference at T_c is 8 % off (its breakaway is not
    resolved: the HIL, whose specimen steps at T_c / 4, used to be judged against it)."""
    from hilmpc.hil.fidelity import first_cycle_end


    violent = {"hil.rock_mismatch.static_friction": 0.0761,
               "hil.rock_mismatch.kinetic_friction": -0.2792,
               "hil.rock_mismatch.decay": -0.1419}
    sc = load_scenario(ROOT / "scenarios/hil_rock_mismatch_sweep.toml",
                       {"simulation.duration": 3.8, "simulation.analysis_start": 1.0, **violent})
    ref = run_reference(sc)
    Tc = 1.0 / sc.hil.controller_rate
    assert ref.t[0] == pytest.approx(Tc) and np.allclose(np.diff(ref.t), Tc)

    def at(substeps):  # the reference's bit speed at T_c / substeps, sampled at T_c
        return run_reference(sc, substeps=substeps).signals["omega_bit"]

    win = ref.t <= first_cycle_end(ref.t, ref.signals["omega_bit"])
    assert ref.t[win][-1] > 3.0  # the window holds the first breakaway and slip

    def j2(w):
        fine_w = fine[win]
        return float(np.sqrt(np.mean((w[win] - fine_w) ** 2)) / np.sqrt(np.mean(fine_w ** 2)))

    fine = at(2 * sc.hil.emulator_substeps)
    assert j2(ref.signals["omega_bit"]) <= 0.01
    assert j2(at(1)) > 0.03


def test_the_reference_sensitivity_finds_a_rock_that_cannot_be_judged():
    """Point 15 of the two-channel rock sweep (static +4.3 %, kinetic -20 %, decay x1.93):
    the torque holding the stuck bit touches mu_s W R before the rise that breaks it free,
    so the reference with its static friction changed by 0.1 % (the load cell's WOB noise)
    is more than 3 % (the issue's floor) from itself over the first cycle (measured
    9.6 %); on the model's own rock the same change moves it by less than 1 % (measured
    0.4 %). The perturbed rock is the true one scaled, not the prior."""
    from hilmpc.hil.sensitivity import reference_sensitivity, with_static_friction_scaled

    marginal = {"hil.rock_mismatch.static_friction": 0.0432,
                "hil.rock_mismatch.kinetic_friction": -0.2014,
                "hil.rock_mismatch.decay": 0.9297, "simulation.duration": 4.0,
                "simulation.analysis_start": 1.0}
    sc = load_scenario(ROOT / "scenarios/hil_axial_rock_mismatch_sweep.toml", marginal)
    scaled = with_static_friction_scaled(sc, 1.001, duration=2.0)
    assert true_rock(scaled).model.bit.friction.static_friction == pytest.approx(
        1.001 * true_rock(sc).model.bit.friction.static_friction, rel=1e-12)
    assert scaled.simulation.duration == 2.0 and sc.simulation.duration == 4.0
    s = reference_sensitivity(sc, run_reference(sc), 1e-3)
    assert s["window_s"][1] > 3.0 and s["J2_bit_speed"] > 0.03
    known = load_scenario(ROOT / "scenarios/hil_axial_rock_mismatch_sweep.toml",
                          {"simulation.duration": 4.0, "simulation.analysis_start": 1.0})
    assert reference_sensitivity(known, run_reference(known), 1e-3)["J2_bit_speed"] < 0.01


def test_predictive_coupling_on_an_unknown_rock():
    """The issue's combined mismatch (static +20 %, kinetic -20 %, decay x2) at 20 ms, over
    the first stick-slip cycle: with the identification the bit-speed J2 is within 3 %
    (121 % without it, over 12 s) and better than the uncompensated stand without delay;
    the identified static and kinetic friction end within 5 % of the truth."""
    ref = run_reference(predictive(**COMBINED))
    on = run_mode(predictive(**COMBINED))
    f_on = fidelity(on, ref, 2.5)
    off = fidelity(run_mode(predictive(**COMBINED, **{"hil.rock_identification": "off"})),
                   ref, 2.5)
    naive = fidelity(run_mode(predictive(**COMBINED, **{
        "hil.mode": "naive", "hil.stand.delays.sensor": 0.0,
        "hil.stand.delays.actuator": 0.0})), ref, 2.5)
    assert f_on["stable"] and not on.info["safe_mode"]
    j2 = f_on["global"]["bit_speed"]["J2"]
    assert j2 <= 0.03
    assert j2 < 0.5 * naive["global"]["bit_speed"]["J2"]
    assert off["global"]["bit_speed"]["J2"] > 3 * j2
    truth = on.info["rock"]["true"]
    for key in ("static_friction", "kinetic_friction"):
        assert on.info["rock"]["identified"][key] == pytest.approx(truth[key], rel=0.05)


def test_two_channels_on_the_combined_rock_meet_their_floors():
    """The issue's two-channel figure: the combined mismatch on hil_axial_phases's
    predictive coupling at 20 ms, over the reference's first stick-slip cycle (to 4.6 s):
    bit-speed J2 within 3 % and interface-force J2 (dynamic) within 5 % (measured 1.23 %
    and 4.3 %)."""
    sc = load_scenario(ROOT / "scenarios/hil_axial_phases.toml", {
        "simulation.duration": 5.5, "simulation.analysis_start": 2.75,
        "hil.mode": "predictive", "hil.phases": [], "hil.stand.delays.sensor": 0.010,
        "hil.stand.delays.actuator": 0.009, **COMBINED})
    ref = run_reference(sc)
    res = run_mode(sc)
    f = fidelity(res, ref, sc.simulation.analysis_start)
    assert f["stable"] and not res.info["safe_mode"]
    assert f["global"]["window_s"][1] < 5.5  # the whole first cycle is in the window
    assert f["global"]["bit_speed"]["J2"] <= 0.03
    assert f["global"]["interface_force"]["J2_dynamic"] <= 0.05


def test_rock_sweep_table_and_plot(tmp_path):
    """The sweep table's rock columns from a run's metrics (predictive beside the
    uncompensated phase, truth and identified law) and the study's plot."""
    from hilmpc.analysis.plots import rock_sweep
    from hilmpc.parameter_sweep import row_metrics

    def run(mode, j2):
        return {"mode": mode, "stable": True, "stopped_at_s": None,
                "global": {"bit_speed": {"J2": j2}, "interface_torque": {"J2": j2}},
                "tracking": {"interface_speed": {"J2": 0.1, "J1_s": 0.0}},
                "info": {"rock": {"true": {"static_friction": 0.9, "kinetic_friction": 0.4,
                                           "decay": 1.0},
                                  "identified": {"static_friction": 0.89,
                                                 "kinetic_friction": 0.41, "decay": 1.1}}},
                "identification": {"static_friction_relative_error_max_after": 0.011,
                                   "kinetic_friction_relative_error_max_after": 0.025}}

    predictive = run("predictive", 0.01)
    predictive["features"] = {"severity_relative_error": 0.10, "reference": {
        "cycles": 1, "limit_cycle": False}}
    row = row_metrics({"runs": {"uncompensated": run("naive", 0.06),
                                "predictive": predictive},
                       "reference_sensitivity": {"static_friction_relative": 1e-3,
                                                 "J2_bit_speed": 0.002,
                                                 "J2_interface_torque": 0.001}})
    assert row["global_J2_bit_speed"] == 0.01 and row["uncompensated_J2_bit_speed"] == 0.06
    assert row["reference_sensitivity_J2_bit_speed"] == 0.002
    assert row["true_static_friction"] == 0.9 and row["identified_kinetic_friction"] == 0.41
    # a feature error beside whether the reference's window held a limit cycle to judge
    assert row["severity_relative_error"] == 0.10 and row["reference_cycles"] == 1 \
        and row["reference_limit_cycle"] is False
    rock_sweep([row, row], tmp_path / "rock_sweep.png")
    assert (tmp_path / "rock_sweep.png").stat().st_size > 10_000


def test_the_sweep_table_has_the_lateral_figures():
    """A run with the lateral channel gives the sweep table the lateral J2 at the cut over
    the first cycle and over the whole run (hil_lateral_seed_sweep); a run without it
    has neither column."""
    from hilmpc.parameter_sweep import row_metrics

    run = {"mode": "predictive", "stable": True, "stopped_at_s": None,
           "global": {"bit_speed": {"J2": 0.013}, "interface_torque": {"J2": 0.01},
                      "lateral_cut": {"J2_vector": 0.023, "J2_amplitude": 0.02}},
           "whole_run": {"lateral_cut": {"J2_vector": 0.16, "J2_amplitude": 0.06}},
           "tracking": {"interface_speed": {"J2": 0.1, "J1_s": 0.0}}}
    row = row_metrics({"runs": {"predictive": run}})
    assert row["global_J2_lateral_cut"] == 0.023 and row["whole_run_J2_lateral_cut"] == 0.16
    del run["global"]["lateral_cut"], run["whole_run"]
    assert "global_J2_lateral_cut" not in row_metrics({"runs": {"predictive": run}})
