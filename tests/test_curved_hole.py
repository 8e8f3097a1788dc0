"""The dynamic string in a surveyed hole: the model's ``well.survey``, its
static state against the stiff string's and the soft string's, straight surveys against
the straight holes, the surface torque, bad well input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_model, load_scenario
from hilmpc.config.schema import Operation
from hilmpc.config.survey import read_survey
from hilmpc.drag.stiff_string import stiff_string
from hilmpc.drag.torque_drag import StringLoads, torque_drag
from hilmpc.errors import InputError
from hilmpc.physics.contact import wall_contacts
from hilmpc.physics.fe import assemble, rayleigh_coefficients
from hilmpc.physics.sections import pipe_properties
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.newmark import Port, build_step
from hilmpc.sim.simulate import build_model, simulate
from tests.conftest import ROOT
from tests.test_bad_input import check_error

J_WELL = ROOT / "models/j_well_string.toml"
DOFS = ("torsion", "axial", "lateral")


def _normal_forces(fe, q):
    """The wall's normal force at every contact candidate of ``fe`` in the state q [N]."""
    wc = wall_contacts(fe)
    y = q[[fe.index(int(n), "y") for n in wc.nodes]]
    z = q[[fe.index(int(n), "z") for n in wc.nodes]]
    return wc, wc.stiffness * np.maximum(np.hypot(y, z) - wc.clearance, 0.0)


def _survey(tmp_path, name, inclination_deg, azimuth_deg=0.0, depth=1100.0):
    path = tmp_path / name
    path.write_text("md [m],inclination [deg],azimuth [deg]\n"
                    f"0,{inclination_deg},{azimuth_deg}\n{depth},{inclination_deg},"
                    f"{azimuth_deg}\n")
    return str(path)


def test_straight_surveys_are_the_straight_holes(tmp_path):
    """A vertical survey is the vertical hole, a straight 30 deg survey the hole of
    inclination 30 deg: the same stiffness, and the same static state against the wall
    (the string on the low side, -z in the straight hole's frame, -y in the transported
    one: the same normal forces)."""
    base = load_model(ROOT / "models/reference_string.toml")
    op = Operation(rig_speed=2 * math.pi, weight_on_bit=4e4)

    def state(model):
        fe = assemble(model, DOFS, element_length=10.0, weight_on_bit=op.weight_on_bit)
        return fe, operating_loads(fe, op)

    vertical = base.model_copy(deep=True)
    vertical.well.survey = _survey(tmp_path, "v.csv", 0.0)
    fe_v, loads_v = state(vertical)
    fe_0, loads_0 = state(base)
    assert abs(fe_v.K - fe_0.K).max() == 0.0
    np.testing.assert_array_equal(loads_v.f0, loads_0.f0)
    np.testing.assert_array_equal(loads_v.q0, loads_0.q0)

    inclined = base.model_copy(deep=True)
    inclined.well.inclination = math.radians(30.0)
    surveyed = base.model_copy(deep=True)
    surveyed.well.survey = _survey(tmp_path, "i.csv", 30.0)
    fe_i, loads_i = state(inclined)
    fe_s, loads_s = state(surveyed)
    assert abs(fe_s.K - fe_i.K).max() <= 1e-12 * abs(fe_i.K).max()
    _, n_i = _normal_forces(fe_i, loads_i.q0)
    _, n_s = _normal_forces(fe_s, loads_s.q0)
    assert n_i.sum() > 0.5 * 0.5 * 9.81 * 2e4  # most of the string lies on the wall
    np.testing.assert_allclose(n_s, n_i, rtol=1e-9, atol=1e-6 * n_i.max())
    z_i = np.array([loads_i.q0[fe_i.index(n, "z")] for n in range(1, 50)])
    y_s = np.array([loads_s.q0[fe_s.index(n, "y")] for n in range(1, 50)])
    np.testing.assert_allclose(y_s, z_i, rtol=1e-9, atol=1e-12)


def test_the_dynamic_string_rests_where_the_stiff_string_does():
    """The 2500 m string in the J-well (3 deg/30 m to 45 deg), rotating on bottom: the
    dynamics' static state (consistent gravity, the bit's and the collars' mass in it)
    presses the wall as the stiff string's static state does (lumped pipe weight, its own
    axial-force recursion): the normal forces' sum and the wall's torque sum mu N r
    within 0.5 % (measured 0.17 % / 0.20 %), and the torque within 3 % of the soft
    string's (Johancsik; the stiff string's floor)."""
    model = load_model(J_WELL)
    wob = 1e5
    fe = assemble(model, DOFS, weight_on_bit=wob)
    loads = operating_loads(fe, Operation(rig_speed=2 * math.pi, weight_on_bit=wob))
    wc, normal = _normal_forces(fe, loads.q0)
    mu = model.well.wall_friction
    torque = float(mu * normal @ wc.radius)
    well = read_survey(ROOT / "models/wells/j_well.csv")
    kw = {"mu_cased": mu, "mu_open": mu, "wob": wob, "torque_on_bit": 0.0}
    stiff = stiff_string(well, model, 2500.0, "rotate_on_bottom", **kw)
    soft = torque_drag(well, StringLoads.from_model(model), 2500.0, "rotate_on_bottom", **kw)
    assert normal.sum() == pytest.approx(stiff.normal.sum(), rel=0.005)
    assert torque == pytest.approx(stiff.surface_torque, rel=0.005)
    assert torque == pytest.approx(soft.surface_torque, rel=0.03)
    assert np.count_nonzero(normal) > 0.5 * len(normal)  # it lies along the hold
    # the axial force behind the lateral stiffness: the rotating string's, whose top
    # carries each mass's buoyed weight along the hole, less the WOB (stiff: its hook)
    assert fe.axial_force[0] == pytest.approx(stiff.hook_load, rel=2e-3)


def test_the_surface_torque_turns_the_string_against_its_drag():
    """Nearly off bottom (1 N on the bit: 0.05 N m of torque) in steady rotation from the
    static state, the constant-speed drive turns the string against the bit and the
    dampers that act on its absolute speed alone: the mass-proportional Rayleigh part,
    a W sum(J) = 84 N m (the stiffness part annihilates the rigid rotation); to 0.1 N m
    (the bit's torque is not in the static state)."""
    sc = load_scenario(ROOT / "scenarios/stick_slip.toml", {
        "operation.weight_on_bit": 1.0, "simulation.duration": 0.2,
        "simulation.analysis_start": 0.1, "simulation.dofs": ["torsion"]})
    res = simulate(sc, progress=False)
    model = sc.model
    inertia = model.bit.inertia + sum(
        pipe_properties(s, model).rotary_inertia_per_length * s.length
        for s in model.sections)
    a, _ = rayleigh_coefficients(model.damping.rayleigh_ratio,
                                 *model.damping.rayleigh_frequencies)
    drag = a * sc.operation.rig_speed * inertia
    assert drag == pytest.approx(84.0, rel=0.02)
    np.testing.assert_allclose(res.signals["torque_rig"], drag + res.signals["torque_bit"],
                               rtol=0.0, atol=0.1)


def test_bad_well_input(tmp_path, capsys):
    """A survey not found, a survey that ends above the bit, a survey beside an
    inclination: one line each, exit 2."""
    scenario = tmp_path / "s.toml"
    text = (ROOT / "scenarios/j_well_stick_slip.toml").read_text().replace(
        "../models/", f"{ROOT / 'models'}/")
    scenario.write_text(text)
    out = ["--out", str(tmp_path / "o")]
    check_error(capsys, ["run", str(scenario), "--set", "model.well.survey=none.csv", *out],
                "s.toml", "model.well.survey", "survey file not found: none.csv")
    short = _survey(tmp_path, "short.csv", 0.0, depth=2000.0)
    check_error(capsys, ["run", str(scenario), "--set", f"model.well.survey={short}", *out],
                "j_well_string.toml", "well.survey",
                f"the string reaches 2500 m, below the last station of {short} at 2000 m MD")
    # a sweep's points are checked before any runs; an error in a worker process reaches
    # the parent as itself (it used to break the pool: "a worker process died")
    check_error(capsys, ["sweep", str(scenario), "--param",
                         f"model.well.survey={short},{short}", "--jobs", "2", *out],
                "j_well_string.toml", "well.survey", "below the last station of")
    check_error(capsys, ["run", str(scenario), "--set", "model.well.inclination=1 deg", *out],
                "j_well_string.toml", "well", "either an inclination or a survey")
    check_error(capsys, ["run", str(scenario), "--set", "model.well.wall_friction_cased=0.2",
                         *out], "j_well_string.toml", "well", "give the shoe's measured depth")
    check_error(capsys, ["run", str(scenario), "--set", "model.well.shoe=1000 m", "--set",
                         "model.well.casing_inner_diameter=120 mm", *out],
                "j_well_string.toml", "sections[0].outer_diameter",
                "does not fit in the casing (0.12 m, well.casing_inner_diameter)")
    model = tmp_path / "m.toml"
    model.write_text(J_WELL.read_text().replace("wells/j_well.csv", "wells/nowhere.csv"))
    with pytest.raises(InputError, match="survey file not found: wells/nowhere.csv"):
        load_model(model)
    assert not (tmp_path / "o").exists()


def test_without_lateral_dofs_the_string_slides_on_its_static_wall():
    """Torsion and axial DOFs alone in a curved hole: the wall's normal forces are the
    string's lateral static state's (equal to the all-DOF model's), lumped onto M1's
    contact nodes with their largest torque and axial friction kept; in steady rotation
    (1000 m down the J-well's build, 20 s, Rayleigh ratio 0.2 so that the start-up has
    died away) the drive turns the string against the wall's sum mu N r and the drag:
    M0 to 1e-4 (measured 2e-5), M1 (every 100 m) to 0.5 % (measured 0.13 %)."""
    sc = load_scenario(ROOT / "scenarios/j_well_stick_slip.toml", {
        "operation.weight_on_bit": 1.0, "simulation.duration": 20.0,
        "simulation.analysis_start": 10.0, "simulation.dofs": ["torsion", "axial"],
        "simulation.initial_state": "steady_rotation",
        "model.sections[0].length": 965.0, "model.cut_position": 965.0,
        "model.damping.rayleigh_ratio": 0.2})
    model = sc.model
    ta = build_model(sc, "m0")
    wall = operating_loads(ta.fe, sc.operation).wall
    full = assemble(model, DOFS, weight_on_bit=1.0)
    wc, normal = _normal_forces(full, operating_loads(full, sc.operation).q0)
    touching = normal > 0
    np.testing.assert_array_equal(wall.nodes, wc.nodes[touching])
    np.testing.assert_allclose(wall.normal, normal[touching], rtol=1e-9)
    assert wall.normal.sum() > 5e4  # the build's inside carries the tension's pull
    m1 = build_model(sc, "m1")
    lumped = wall.lumped(m1.contact_nodes, ta.fe.mesh.x)
    assert len(lumped.nodes) < len(wall.nodes) / 3
    assert lumped.normal.sum() == pytest.approx(wall.normal.sum(), rel=1e-12)
    assert lumped.normal @ lumped.radius == pytest.approx(wall.normal @ wall.radius,
                                                          rel=1e-12)
    inertia = model.bit.inertia + sum(
        pipe_properties(s, model).rotary_inertia_per_length * s.length
        for s in model.sections)
    a, _ = rayleigh_coefficients(model.damping.rayleigh_ratio,
                                 *model.damping.rayleigh_frequencies)
    expected = wall.friction * wall.normal @ wall.radius + a * sc.operation.rig_speed * inertia
    for structure, tol in ((ta, 1e-4), (m1, 5e-3)):
        res = simulate(sc, structure, progress=False)
        assert res.signals["torque_rig"][-1] == pytest.approx(expected, rel=tol)
        assert res.signals["omega_bit"][-1] == pytest.approx(sc.operation.rig_speed, rel=1e-4)


def test_above_the_shoe_the_string_turns_in_the_casing():
    """A cased hole above the shoe (700 m MD, in the J-well's build): the casing's wall
    (9 5/8" casing, 220.5 mm inside, friction 0.2) above it, the open hole's (215.9 mm,
    0.3) below, node by node, in the lateral static state and the dynamics alike. In
    steady rotation (as the test above, 1000 m of string, torsion + axial) the drive
    turns the string against sum mu_i N_i r_i and the drag: M0 to 1e-4, M1 to 0.5 %
    (its contact nodes take the mu N they collect), 9.5 % below the uniform wall's."""
    over = {"operation.weight_on_bit": 1.0, "simulation.duration": 20.0,
            "simulation.analysis_start": 10.0, "simulation.dofs": ["torsion", "axial"],
            "simulation.initial_state": "steady_rotation",
            "model.sections[0].length": 965.0, "model.cut_position": 965.0,
            "model.damping.rayleigh_ratio": 0.2, "model.well.shoe": 700.0,
            "model.well.casing_inner_diameter": 0.2205, "model.well.wall_friction_cased": 0.2}
    sc = load_scenario(ROOT / "scenarios/j_well_stick_slip.toml", over)
    model = sc.model
    full = assemble(model, DOFS, weight_on_bit=1.0)
    wc = wall_contacts(full)
    cased = full.mesh.x[wc.nodes] < 700.0
    np.testing.assert_allclose(wc.clearance[cased], 0.5 * (0.2205 - 0.127))
    np.testing.assert_allclose(wc.clearance[~cased & (full.mesh.x[wc.nodes] < 960.0)],
                               0.5 * (0.2159 - 0.127))
    np.testing.assert_array_equal(wc.friction, np.where(cased, 0.2, 0.3))
    ta = build_model(sc, "m0")
    wall = operating_loads(ta.fe, sc.operation).wall
    assert 0.2 in wall.friction and 0.3 in wall.friction  # the wall lies on both
    inertia = model.bit.inertia + sum(
        pipe_properties(s, model).rotary_inertia_per_length * s.length
        for s in model.sections)
    a, _ = rayleigh_coefficients(model.damping.rayleigh_ratio,
                                 *model.damping.rayleigh_frequencies)
    held = (wall.friction * wall.normal) @ wall.radius
    expected = held + a * sc.operation.rig_speed * inertia
    assert held < 0.93 * 0.3 * wall.normal @ wall.radius
    m1 = build_model(sc, "m1")
    lumped = wall.lumped(m1.contact_nodes, ta.fe.mesh.x)
    assert (lumped.friction * lumped.normal) @ lumped.radius == pytest.approx(held, rel=1e-12)
    for structure, tol in ((ta, 1e-4), (m1, 5e-3)):
        res = simulate(sc, structure, progress=False)
        assert res.signals["torque_rig"][-1] == pytest.approx(expected, rel=tol)


def _rolling_chain_angle(fe, nodes, normal, radius, clearance, friction: float,
                         torque: float) -> float:
    """Independent quasi-static answer: the bottom angle [rad] of a torsional chain (the
    elements' GJ / L, the top held) whose wall nodes are elastic-plastic springs to the
    ground (stiffness N r^2 / c, yielding at ``friction`` N r), under a torque raised
    monotonically at the bottom: the minimum of the chain's energy (each spring's
    potential quadratic to its yield, then linear) less the torque's work, by L-BFGS."""
    from scipy.optimize import minimize
    model, n = fe.model, len(fe.mesh.x)
    k, limit = np.zeros(n), np.zeros(n)
    k[nodes] = normal * radius**2 / clearance
    limit[nodes] = friction * normal * radius
    yield_angle = np.divide(limit, k, out=np.full(n, np.inf), where=k > 0)
    gj = np.array([pipe_properties(model.sections[e.section], model).torsional_stiffness
                   / e.length for e in fe.mesh.elements])

    def energy(free):
        th = np.concatenate([[0.0], free])
        d, a = np.diff(th), np.abs(th)
        elastic = a <= yield_angle
        e = 0.5 * gj @ (d * d) - torque * th[-1] + np.sum(np.where(
            elastic, 0.5 * k * a * a, limit * (a - 0.5 * np.where(elastic, 0.0, yield_angle))))
        grad = np.where(elastic, k * th, limit * np.sign(th))
        grad[1:] += gj * d
        grad[:-1] -= gj * d
        grad[-1] -= torque
        return e, grad[1:]

    res = minimize(energy, np.zeros(n - 1), jac=True, method="L-BFGS-B",
                   options={"maxiter": 20000, "gtol": 1e-11})
    assert res.success
    return float(res.x[-1])


@pytest.mark.slow
@pytest.mark.parametrize("dofs", [("torsion", "axial"), ("torsion", "axial", "rolling"), DOFS])
def test_a_pipe_on_the_wall_rolls_then_slides_under_a_ramped_torque(tmp_path, dofs):
    """A 300 m string lying on the low side of a straight 45 deg hole, top held, the
    bottom's torque raised over 12 s to 0.8 of what the wall can hold and held 4 s.
    Turning, a pipe rolls on the wall before it slides (its centre climbs around the
    hole, the lateral load pulls it back: k = N r^2 / c per node, 84 N m/rad for 5" pipe
    here, up to the friction angle), so that the torque reaches past the sliding part,
    237 m down the string's own stiffness. The bottom's angle comes to rest within 3 %
    of the elastic-plastic chain's quasi-static minimum, more than twice the angle a
    rigid stick would give. Torsion + axial on the static wall (the rolling a state per
    node, sliding at mu N r): measured 0.1216 against 0.1207 rad (0.75 %; the model
    before the rolling: 0.056). All DOFs (the rolling in the lateral DOFs; the pipe at
    the friction angle presses N cos(phi), so it slides at mu N / sqrt(1 + mu^2)):
    0.1173 against 0.1155 rad with the wall's coupled passes (1.6 %); without them
    (``simulation.wall_friction_passes = 0``) the string creeps on: 0.176 rad over the
    last 2 s, +0.013 rad in them."""
    sc = load_scenario(ROOT / "scenarios/j_well_stick_slip.toml", {
        "simulation.dofs": list(dofs),
        "model.well.survey": _survey(tmp_path, "s45.csv", 45.0, depth=400.0),
        "model.sections[0].length": 265.0, "model.cut_position": 265.0,
        "operation.rig_speed": 0.0, "operation.weight_on_bit": 1.0,
        "operation.rate_of_penetration": 0.0})
    h = 1e-3
    model = build_model(sc)
    loads = operating_loads(model.fe, sc.operation)
    mu = sc.model.well.wall_friction
    if "lateral" in dofs:
        wc, normal = _normal_forces(model.fe, loads.q0)
        nodes, radius, clearance = wc.nodes, wc.radius, wc.clearance
        sliding = mu / math.sqrt(1.0 + mu * mu)
    else:
        wall = loads.wall
        nodes, normal, radius, clearance = wall.nodes, wall.normal, wall.radius, wall.clearance
        sliding = mu
    step = build_step(model, loads, sc.operation, h, ports=(Port("bit", "torque"),),
                      bit_friction=False, wall_passes=sc.simulation.wall_friction_passes)
    torque = 0.8 * sliding * normal @ radius
    ramp, hold = int(12.0 / h), int(4.0 / h)
    u = torque * np.minimum(1.0, np.arange(1, ramp + hold + 1) / ramp)
    X, _ = step.fn.mapaccum("ramp", ramp + hold)(step.x0, u[None, :])
    lin, bit = step.linear, model.row("bit", "theta")
    angle = lin.rows(bit, "q") @ (np.asarray(X)[:lin.nxi] - step.x0[:lin.nxi, None])
    last = angle[-int(2.0 / h):]  # the rolling mode rings on about the rest (2 % damping)
    expected = _rolling_chain_angle(model.fe, nodes, normal, radius, clearance, sliding,
                                    torque)
    print(f"{'+'.join(dofs)}: bit angle {last.mean():.4f} rad (ringing "
          f"+-{np.ptp(last) / 2:.4f}, drift {last[-1] - last[0]:+.4f}), quasi-static "
          f"{expected:.4f}")
    assert last.mean() == pytest.approx(expected, rel=0.03)
    assert np.ptp(last) < 0.1 * expected
    rigid = _rolling_chain_angle(model.fe, nodes, normal, radius, clearance * 1e-9, sliding,
                                 torque)
    assert expected > 2.0 * rigid


@pytest.mark.compiler
def test_the_hil_on_the_j_well_string():
    """The virtual string in the J-well (torsion, sliding and sticking on its
    static wall), the BHA on the straight stand, through the first breakaway (0-6.5 s):
    the ideal coupling within 1 % of the reference (measured 0.4 % over 12 s), the
    predictive one across 20 ms within the floor of 3 % (0.7 %), stable. Two mistakes
    this catches (measured before their fixes, ideal 6.2 % / 7.8 %): the wall's friction
    computed before a port's input, and the wall lumped onto the port's own node."""
    from hilmpc.hil.cosim import run_reference
    from hilmpc.hil.fidelity import fidelity
    from hilmpc.hil.runner import run_mode

    short = {"simulation.duration": 6.5, "simulation.analysis_start": 3.0}
    sc = load_scenario(ROOT / "scenarios/hil_j_well_phases.toml", short)
    reference = run_reference(sc)
    assert reference.signals["omega_bit"].max() > 2 * sc.operation.rig_speed  # it slipped
    for mode, extra, floor in (
            ("ideal", {}, 0.01),
            ("predictive", {"hil.stand.delays.sensor": 0.01,
                            "hil.stand.delays.actuator": 0.009}, 0.03)):
        run = run_mode(load_scenario(ROOT / "scenarios/hil_j_well_phases.toml",
                                    {**short, "hil.mode": mode, **extra}))
        f = fidelity(run, reference, 3.0)
        assert f["stable"], mode
        assert f["global"]["bit_speed"]["J2"] <= floor, (mode, f["global"]["bit_speed"])


def test_a_pipe_that_rolls_on_the_wall_carries_its_mass_around_the_hole(tmp_path):
    """The rolling plane (``simulation.dofs`` with ``"rolling"``) in motion: the 300 m
    string of the test above in the straight 45 deg hole, top held, a torque stepped on at
    the bottom, 0.2 of what its weakest wall node holds. Every pipe sticks to the wall and rolls
    (its centre moves r_p around the hole per radian of spin), so the spin carries the
    pipe's lateral mass, m r_p^2 on top of its polar inertia J (2.3 J for 5" pipe), and
    the pendulum spring N / c as N r_p^2 / c. The bottom's ringing against an independent
    chain: the torsional FE's own M and K plus, at every wall node, m r_p^2 (the section's
    mass per length times the node's half elements) and N r_p^2 / c (N the static wall's),
    its lowest frequency from the generalised eigenproblem. Measured: M0 2.323 Hz, M1
    (24 coordinates: the rolling plane a spline through its contact nodes every 100 m)
    2.308 Hz, the chain 2.323 Hz; without m r_p^2 3.35 Hz, where the static wall's spring
    model, which has no rolling mass, rings (3.39 Hz)."""
    import scipy.linalg as sla

    sc = load_scenario(ROOT / "scenarios/j_well_stick_slip.toml", {
        "simulation.dofs": ["torsion", "axial", "rolling"],
        "model.well.survey": _survey(tmp_path, "s45.csv", 45.0, depth=400.0),
        "model.sections[0].length": 265.0, "model.cut_position": 265.0,
        "operation.rig_speed": 0.0, "operation.weight_on_bit": 1.0,
        "operation.rate_of_penetration": 0.0,
        # the collars as the pipe: where the radius changes, a rolling pipe's centre
        # would jump (r_p per radian) and the string's bending makes that contact slip
        "model.sections[1].outer_diameter": 0.127, "model.sections[1].inner_diameter": 0.1086})
    h = 1e-3
    ringing = {}
    for which in ("m0", "m1"):
        model = build_model(sc, which)
        loads = operating_loads(model.fe, sc.operation)
        wall = loads.wall
        step = build_step(model, loads, sc.operation, h, ports=(Port("bit", "torque"),),
                          bit_friction=False, wall_passes=sc.simulation.wall_friction_passes)
        n = int(4.0 / h)
        # small enough that no pipe slides, even the bottom one that takes it first
        torque = 0.2 * sc.model.well.wall_friction * np.min(wall.normal * wall.radius)
        X, _ = step.fn.mapaccum("step", n)(step.x0, np.full((1, n), torque))
        lin, bit = step.linear, model.row("bit", "theta")
        angle = lin.rows(bit, "q") @ (np.asarray(X)[:lin.nxi] - step.x0[:lin.nxi, None])
        swing = angle - angle[-int(1.0 / h):].mean()
        ups = np.flatnonzero((swing[:-1] < 0) & (swing[1:] >= 0))  # upward zero crossings
        assert len(ups) >= 6
        ringing[which] = (len(ups) - 1) / ((ups[-1] - ups[0]) * h)

    fe = model.fe
    tor = assemble(sc.model, ("torsion",), weight_on_bit=1.0)
    K, M = tor.K.toarray(), tor.M.toarray()
    trib = np.zeros(len(fe.mesh.x))
    mass = np.zeros(len(fe.mesh.x))
    for el in fe.mesh.elements:
        m = pipe_properties(sc.model.sections[el.section], sc.model).mass_per_length
        trib[[el.node, el.node + 1]] += 0.5 * el.length
        mass[[el.node, el.node + 1]] += 0.5 * el.length * m
    chain_k, chain_m = np.zeros(tor.n), np.zeros(tor.n)
    for node, N, r, c in zip(wall.nodes, wall.normal, wall.radius, wall.clearance,
                             strict=True):
        i = tor.index(int(node), "theta")
        chain_k[i] += N * r * r / c
        chain_m[i] += mass[node] * r * r
    lowest = [math.sqrt(sla.eigh(K + np.diag(chain_k), M + np.diag(m_add),
                                 eigvals_only=True)[0]) / (2 * math.pi)
              for m_add in (chain_m, 0.0 * chain_m)]
    print(f"rolling pipe: M0 {ringing['m0']:.3f} Hz, M1 {ringing['m1']:.3f} Hz, chain "
          f"{lowest[0]:.3f} Hz (without the rolling mass {lowest[1]:.3f} Hz)")
    for measured in ringing.values():
        assert measured == pytest.approx(lowest[0], rel=0.02)
    assert lowest[1] > 1.2 * lowest[0]
