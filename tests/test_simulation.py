"""The simulator against independent results: closed-form stick-slip of a 1-DOF oscillator,
exact Karnopp invariants, equivalence of the two linear-step forms, M1 against M0."""

import math

import numpy as np
import pytest

from hilmpc.analysis.stick_slip import stick_slip_metrics
from hilmpc.config.loader import load_scenario
from hilmpc.physics.bitrock import friction_torque_magnitude
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.newmark import build_step
from hilmpc.sim.simulate import build_model, chunked, simulate
from tests.conftest import ROOT

ONE_DOF = """
name = "one-dof"
[[sections]]
kind = "spring"
length = "1 m"
torsional_stiffness = "{k} N*m/rad"
[bit]
diameter = "0.2 m"
inertia = "{J} kg*m^2"
[bit.friction]
static_friction = 0.8
kinetic_friction = 0.5
decay = 1000
reference_speed = "1 rad/s"
"""

ONE_DOF_SCENARIO = """
name = "one_dof"
model = "m.toml"
[operation]
rig_speed = "{W} rad/s"
weight_on_bit = "100 N"
[simulation]
duration = "20 s"
time_step = "{dt} s"
dofs = ["torsion"]
analysis_start = "5 s"
"""


def one_dof_closed_form(k, J, W, Ts, Tk):
    """Rig at speed W drives a disc J through a spring k; Coulomb friction Ts / Tk.

    Slip starts at deflection x_s = Ts/k with the disc at rest; during slip
    x - x_k = a cos(w0 t) + (W/w0) sin(w0 t), a = x_s - x_k; it ends when the disc speed
    W (1 - cos phi) + a w0 sin phi returns to zero: phi = 2 pi - 2 atan(a w0 / W).
    """
    w0 = math.sqrt(k / J)
    xs, xk = Ts / k, Tk / k
    a = xs - xk
    phi = 2 * math.pi - 2 * math.atan(a * w0 / W)
    x_end = xk + a * math.cos(phi) + (W / w0) * math.sin(phi)
    t_slip, t_stick = phi / w0, (xs - x_end) / W
    return {"period": t_slip + t_stick, "stick_fraction": t_stick / (t_slip + t_stick),
            "peak": W + math.sqrt(W * W + (a * w0) ** 2)}


@pytest.mark.parametrize("k,J,W", [(10.0, 0.1, 1.0), (40.0, 0.1, 2.0)])
def test_one_dof_stick_slip_closed_form(write, k, J, W):
    write("m.toml", ONE_DOF.format(k=k, J=J))
    sc = load_scenario(write("s.toml", ONE_DOF_SCENARIO.format(W=W, dt=2e-4)))
    r = simulate(sc, progress=False)
    s = r.signals
    m = stick_slip_metrics(r.t, s["omega_bit"], s["torque_bit"], s["stick"], 5.0)
    cf = one_dof_closed_form(k, J, W, Ts=100 * 0.1 * 0.8, Tk=100 * 0.1 * 0.5)
    assert m["period_s"] == pytest.approx(cf["period"], rel=3e-3)
    assert m["stick_time_fraction"] == pytest.approx(cf["stick_fraction"], abs=5e-3)
    assert m["bit_speed_max_rad_s"] == pytest.approx(cf["peak"], rel=5e-3)
    assert m["periodic"]


@pytest.fixture(scope="module")
def reference_runs():
    sc = load_scenario(ROOT / "scenarios/stick_slip.toml")
    out = {}
    for which in ("m0", "m1"):
        model = build_model(sc, which)
        out[which] = (model, simulate(sc, model, progress=False))
    return sc, out


def test_karnopp_invariants(reference_runs):
    """Stuck: speed exactly zero, torque within the static limit. Slipping: the torque is
    the falling-friction torque at the end-of-step speed (implicit friction)."""
    sc, runs = reference_runs
    _, r = runs["m0"]
    s = r.signals
    bit = sc.model.bit
    wob = sc.operation.weight_on_bit
    stuck = s["stick"] > 0.5
    assert stuck.mean() > 0.2
    assert np.all(np.abs(s["omega_bit"][stuck]) < 1e-9)
    t_static = float(friction_torque_magnitude(0.0, wob, bit))
    assert np.all(np.abs(s["torque_bit"][stuck]) <= t_static * (1 + 1e-12))
    slip = ~stuck
    expected = np.array([float(friction_torque_magnitude(w, wob, bit))
                         for w in s["omega_bit"][slip]])
    np.testing.assert_allclose(np.abs(s["torque_bit"][slip]), expected, rtol=1e-4)


def test_m1_reproduces_m0_stick_slip(reference_runs):
    """Stick-slip period and severity of M1 within 2 % of M0."""
    sc, runs = reference_runs
    start = sc.simulation.analysis_start
    feats = {}
    for which, (_, r) in runs.items():
        s = r.signals
        feats[which] = stick_slip_metrics(r.t, s["omega_bit"], s["torque_bit"], s["stick"],
                                          start)
    for key in ("period_s", "severity", "stick_time_fraction", "bit_torque_mean_Nm"):
        assert feats["m1"][key] == pytest.approx(feats["m0"][key], rel=0.02), key
    assert feats["m0"]["state"] == "stick-slip"


def test_sparse_and_dense_steps_are_the_same_scheme():
    """Newmark on (q, v, a) with sparse LU and the diagonalised transition map agree."""
    sc = load_scenario(ROOT / "scenarios/stick_slip.toml",
                       {"simulation.duration": 4.0, "simulation.analysis_start": 1.0,
                        "simulation.element_length": 50.0})
    for which in ("m0", "m1"):
        model = build_model(sc, which)
        loads = operating_loads(model.fe, sc.operation)
        ys = []
        for lin in ("sparse", "dense"):
            st = build_step(model, loads, sc.operation, 1e-3, linear=lin)
            _, Y = chunked(st, 4000, 4000)(st.x0)
            ys.append(np.asarray(Y))
        scale = np.maximum(np.abs(ys[0]).max(axis=1), 1e-3)  # unused signals are ~0
        assert np.max(np.abs(ys[0] - ys[1]).max(axis=1) / scale) < 1e-6


def test_time_step_converged():
    """Halving the 1 ms step changes period and severity by less than 1 %."""
    feats = []
    for dt in (1e-3, 5e-4):
        sc = load_scenario(ROOT / "scenarios/stick_slip.toml",
                           {"simulation.model": "m1", "simulation.time_step": dt,
                            "simulation.duration": 20.0, "simulation.analysis_start": 8.0,
                            "simulation.dofs": ["torsion"]})
        r = simulate(sc, progress=False)
        s = r.signals
        feats.append(stick_slip_metrics(r.t, s["omega_bit"], s["torque_bit"], s["stick"], 8.0))
    assert feats[1]["period_s"] == pytest.approx(feats[0]["period_s"], rel=0.01)
    assert feats[1]["severity"] == pytest.approx(feats[0]["severity"], rel=0.01)


def test_axial_wob_starts_at_target_and_stays_in_contact():
    sc = load_scenario(ROOT / "scenarios/stick_slip_axial.toml",
                       {"simulation.duration": 10.0, "simulation.analysis_start": 5.0})
    r = simulate(sc, progress=False)
    wob = r.signals["wob"]
    target = sc.operation.weight_on_bit
    assert wob[0] == pytest.approx(target, rel=1e-3)
    assert wob.mean() == pytest.approx(target, rel=0.02)
    assert np.all(np.isfinite(wob)) and wob.min() > 0


def test_pi_drive_holds_mean_speed():
    """A PI speed loop (spring ki + damper kp to the reference) has zero mean speed error."""
    sc = load_scenario(ROOT / "scenarios/lab_stick_slip.toml",
                       {"simulation.duration": 20.0, "simulation.analysis_start": 10.0})
    r = simulate(sc, progress=False)
    s = r.signals
    m = stick_slip_metrics(r.t, s["omega_bit"], s["torque_bit"], s["stick"], 10.0)
    assert m["state"] == "stick-slip"
    win = r.t >= r.t[-1] - 10 * m["period_s"]
    cycles = np.mean(s["omega_rig"][win])
    assert cycles == pytest.approx(sc.operation.rig_speed, rel=0.02)


def test_constant_torque_drive_comes_to_rest_against_static_friction():
    """Motor torque 0.55 N m: below the friction at the 20 rpm start (0.57 N m), above the
    kinetic limit (0.525 N m), below the static one (0.9 N m): the string winds down, the
    bit sticks for good and then holds exactly the motor torque."""
    sc = load_scenario(ROOT / "scenarios/lab_stick_slip.toml",
                       {"model.top_drive.kind": "constant_torque", "model.top_drive.kp": 0,
                        "model.top_drive.ki": 0,
                        "model.top_drive.torque": 0.55, "model.damping.rayleigh_ratio": 0.05,
                        "simulation.duration": 40.0, "simulation.analysis_start": 10.0})
    r = simulate(sc, progress=False)
    s = r.signals
    end = r.t > 30.0
    assert np.all(s["stick"][end] > 0.5)
    assert np.all(np.abs(s["omega_bit"][end]) < 1e-9)
    assert np.abs(s["omega_rig"][end]).max() < 0.02  # the drive's mode rings down slowly
    assert s["torque_bit"][-1] == pytest.approx(0.55, rel=1e-3)
    # A bit stuck for good is "stuck", its severity undefined (not the ratio
    # of round-off that the mean speed is)
    ss = stick_slip_metrics(r.t, s["omega_bit"], s["torque_bit"], s["stick"], 30.0)
    assert ss["state"] == "stuck" and ss["severity"] is None and ss["period_s"] is None


def test_a_constant_torque_drive_with_its_own_damping_settles_where_the_torques_balance():
    """A constant-torque motor (2.9 N m) with its own loss to ground
    (top_drive.damping 0.3 N m s/rad), started at 20 rpm, speeds up and settles at the
    speed w where T = (c_drive + c_disc) w + WOB R mu(w) (closed form: the string turns
    rigidly, the coupling's damping acts on the twist only; Rayleigh off). Without the
    loss there is no such speed: the motor torque exceeds the kinetic friction and the
    string would spin up for ever. Measured: 7.863761 rad/s in both, to 1e-9."""
    from scipy.optimize import brentq

    c, torque = 0.3, 2.9
    sc = load_scenario(ROOT / "scenarios/lab_stick_slip.toml",
                       {"model.top_drive.kind": "constant_torque", "model.top_drive.kp": 0,
                        "model.top_drive.ki": 0, "model.top_drive.torque": torque,
                        "model.top_drive.damping": c, "model.damping.rayleigh_ratio": 0.0,
                        "simulation.duration": 30.0, "simulation.analysis_start": 10.0})
    s = simulate(sc, progress=False).signals
    f, m = sc.model.bit.friction, sc.model
    disc = sum(lp.torsional_damping_to_ground for lp in m.lumped)
    load = sc.operation.weight_on_bit * 0.5 * m.bit.diameter

    def mu(w):
        return f.kinetic_friction + (f.static_friction - f.kinetic_friction) \
            * np.exp(-f.decay * w / f.reference_speed)

    w = brentq(lambda w: torque - (c + disc) * w - load * mu(w), 0.1, 50.0)
    assert w > 3 * sc.operation.rig_speed  # it did speed up
    assert s["omega_rig"][-1] == pytest.approx(w, rel=1e-6)
    assert s["omega_bit"][-1] == pytest.approx(w, rel=1e-6)
    assert s["torque_bit"][-1] == pytest.approx(load * mu(w), rel=1e-6)


@pytest.mark.parametrize("model", ["m0", "m1"])
@pytest.mark.parametrize("wob_mode", ["constant", "axial"])
def test_the_hook_carries_the_buoyed_weight_less_the_wob(model, wob_mode):
    """Hook load: static, the buoyed weight along the hole less the WOB and the drag of
    the string's descent at the ROP (sum of C_abs r' over the axial DOFs), to 1e-7;
    through axial stick-slip its mean plus the mean WOB is the same, up to the change of
    the string's axial momentum over the run (Delta p / T: 2 x 36 t x 6 mm/s / 3 s = 0.15
    kN at most), while the hook load itself swings by kilonewtons."""
    from hilmpc.physics.fe import assemble, buoyed_weight
    from hilmpc.sim.loads import reference_velocity

    sc = load_scenario(ROOT / "scenarios/stick_slip_axial.toml",
                       {"simulation.duration": 3.0, "simulation.analysis_start": 1.0,
                        "simulation.model": model, "operation.wob_mode": wob_mode})
    s = simulate(sc, progress=False).signals
    fe = assemble(sc.model, ("torsion", "axial"))
    c_abs = fe.full_components["string"].C + fe.full_components["bha"].C
    axial = [i for i, (_, name) in enumerate(fe.all_labels) if name == "u"]
    drag = float((c_abs @ reference_velocity(fe, sc.operation))[axial].sum())
    W = buoyed_weight(sc.model)
    static = W - sc.operation.weight_on_bit - drag
    assert s["hook_load"][0] == pytest.approx(static, rel=1e-7)
    residual = s["hook_load"] + s["wob"] - (W - drag)
    if wob_mode == "axial":
        assert np.ptp(s["hook_load"]) > 1e3
        assert abs(residual.mean()) < 150.0


def test_a_run_that_blows_up_while_still_finite_is_a_numerical_failure():
    """A blow-up is reported even before the state overflows (an M1 of the J-well string
    with lateral DOFs and contact nodes 20 m apart reached 3e12 rad/s at the bit in 10 s
    and was reported steady): beyond 100 x the rig speed, NumericalFailure naming the
    first time and signal. A stick-slip cycle (the bit at up to 3 x the rig speed, some
    backward spin) and a rig at rest are not failures."""
    from hilmpc.errors import NumericalFailure
    from hilmpc.sim.simulate import check_diverged

    t = np.arange(1, 10001) * 1e-3
    W = 2 * math.pi  # 60 rpm
    cycle = W * (1.0 + 2.0 * np.sin(2 * math.pi * t / 4.8))  # -1 to 3 x the rig speed
    check_diverged({"omega_rig": np.full_like(t, W), "omega_bit": cycle}, t, W)
    check_diverged({"omega_bit": 50.0 * np.sin(t)}, t, 0.0)  # below 100 rad/s at rest
    growing = np.where(t < 4.0, cycle, -W * np.exp(3.0 * (t - 4.0)))  # 100 W at 5.535 s
    with pytest.raises(NumericalFailure, match=r"t = 5\.536 s: omega_bit = -630 rad/s, beyond "
                                               r"628 rad/s"):
        check_diverged({"omega_rig": np.full_like(t, W), "omega_bit": growing}, t, W)
    with pytest.raises(NumericalFailure, match=r"t = 0\.500 s: omega_cut = nan"):
        check_diverged({"omega_cut": np.where(t < 0.5, W, np.nan)}, t, W)
