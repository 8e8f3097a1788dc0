"""Lateral DOFs of M0: beam frequencies with tension against the pinned-pinned closed
form, buckling, the static axial force behind the geometric stiffness, and the wall
contact (impact energy and restitution against an independent ODE solution, friction
against the statics of a pipe rolling up the wall)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hilmpc.analysis.modes import natural_modes
from hilmpc.config.loader import load_model
from hilmpc.config.schema import ModelDescription, Operation
from hilmpc.physics.closed_forms import euler_buckling_load, pinned_pinned_lateral
from hilmpc.physics.fe import assemble, static_axial_force
from hilmpc.physics.sections import area, polar_moment
from hilmpc.physics.structure import StructuralModel
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.newmark import build_step
from tests.conftest import ROOT

E, RHO = 210e9, 7850.0
PIPE = (0.127, 0.1086)
COLLAR = (0.1651, 0.0714)
FRICTION = dict(static_friction=0.5, kinetic_friction=0.5)


def beam(length: float, od_id, h: float, well: dict, gravity: float = 0.0,
         hole: float | None = None) -> ModelDescription:
    return ModelDescription(
        name="beam", gravity=gravity,
        sections=[dict(kind="pipe", length=length, outer_diameter=od_id[0],
                       inner_diameter=od_id[1])],
        bit=dict(diameter=hole or 0.2159, friction=FRICTION), mesh=dict(element_length=h),
        well=dict(well, hole_diameter=hole) if hole else well)


def props(od_id):
    return E * polar_moment(*od_id) / 2, RHO * area(*od_id)


@pytest.mark.parametrize("length,od_id,h,tension", [
    (1000.0, PIPE, 5.0, 0.0), (1000.0, PIPE, 5.0, 2e5), (30.0, COLLAR, 1.0, 0.0),
    (30.0, COLLAR, 1.0, 2e5), (30.0, COLLAR, 1.0, -2e4)])
def test_pinned_pinned_with_tension(length, od_id, h, tension):
    """First three lateral frequencies of each plane within 1 % (the mesh gives 1e-5)."""
    m = beam(length, od_id, h, dict(lateral_top="pinned", lateral_bottom="pinned"))
    fe = assemble(m, ("torsion", "axial", "lateral"), top="drive", weight_on_bit=-tension)
    f = natural_modes(fe, count=6).of_family("lateral", 6)
    ei, ra = props(od_id)
    expected = np.repeat(pinned_pinned_lateral(length, ei, ra, tension, 3), 2)  # y and z
    np.testing.assert_allclose(f, expected, rtol=1e-2)
    np.testing.assert_allclose(f, expected, rtol=1e-4)  # what the mesh achieves


def test_buckling_load():
    """Compression just below pi^2 EI / L^2 is stable, just above it is not."""
    m = beam(30.0, COLLAR, 1.0, dict(lateral_top="pinned", lateral_bottom="pinned"))
    p_cr = euler_buckling_load(30.0, props(COLLAR)[0])
    lowest = []
    for p in (0.99 * p_cr, 1.01 * p_cr):
        fe = assemble(m, ("lateral",), top="drive", weight_on_bit=p)
        lowest.append(np.linalg.eigvalsh(np.linalg.solve(
            np.linalg.cholesky(fe.M.toarray()), np.linalg.solve(
                np.linalg.cholesky(fe.M.toarray()), fe.K.toarray()).T))[0])
    assert lowest[0] > 0 > lowest[1]


@pytest.mark.parametrize("inclination", [0.0, 45.0])
def test_static_axial_force_matches_the_axial_static_state(inclination):
    """N(x) behind the geometric stiffness equals E A du/dx of the axial FE static state
    (a different computation: the sparse static solve of the assembled axial DOFs)."""
    model = load_model(ROOT / "models/reference_string.toml")
    model = model.model_copy(update={"well": model.well.model_copy(
        update={"inclination": math.radians(inclination)})})
    wob = 40e3
    fe = assemble(model, ("axial",), top="drive")
    op = Operation(weight_on_bit=wob, rate_of_penetration=0.0)  # no drag of the descent
    q = operating_loads(fe, op).q0
    u = np.zeros(len(fe.mesh.x))
    for i, (node, _) in enumerate(fe.labels):
        u[node] = q[i]
    strain_force = []
    for el in fe.mesh.elements:
        sec = model.sections[el.section]
        ea = E * area(sec.outer_diameter, sec.inner_diameter)
        strain_force.append(ea * (u[el.node + 1] - u[el.node]) / el.length)
    n_ax = static_axial_force(model, fe.mesh, wob)
    # the consistent load vector puts the element's weight at its nodes: a linear field
    # per element, whose mid value is the element's mean force
    np.testing.assert_allclose(strain_force, n_ax, atol=1e-6 * np.abs(n_ax).max())
    last = fe.mesh.elements[-1].length  # bit (50 kg) and half the last element hang below
    assert n_ax[-1] == pytest.approx(-wob + 9.81 * math.cos(math.radians(inclination))
                                     * (50.0 + 0.5 * RHO * area(*COLLAR) * last), rel=1e-9)


def _impact(damping: float, dt: float, v0: float):
    """A 2 m collar, laterally free, flying at v0 into the wall 10 mm away."""
    c = 0.01
    m = beam(2.0, COLLAR, 1.0, dict(lateral_top="free", lateral_bottom="free",
                                    wall_friction=0.0, wall_damping=damping),
             hole=COLLAR[0] + 2 * c)
    fe = assemble(m, ("torsion", "axial", "lateral"), top="drive")
    op = Operation(rig_speed=0.0, weight_on_bit=1e-6, rate_of_penetration=0.0)
    step = build_step(StructuralModel.full(fe), operating_loads(fe, op), op, dt,
                      bit_friction=False, linear="sparse")  # state (q, v) physical
    n = fe.n
    ys = np.array([i for i, (_, nm) in enumerate(fe.labels) if nm == "y"])
    x = step.x0.copy()
    x[n + ys] = v0
    M, K = fe.M.toarray(), fe.K.toarray()

    def energy(x):
        return 0.5 * x[n:] @ M @ x[n:] + 0.5 * x[:n] @ K @ x[:n]

    e0, pen = energy(x), 0.0
    while pen == 0.0 or x[ys].max() > c:  # until the rebound has left the wall
        x = np.asarray(step.fn(x)[0]).ravel()
        pen = max(pen, x[ys].max() - c)
    mass = RHO * area(*COLLAR) * 2.0
    return energy(x) / e0, pen, x[n + ys].mean() / v0, mass, m.well


@pytest.mark.parametrize("v0", [0.05, 0.29, 0.77, 2.0])
@pytest.mark.parametrize("dt", [1e-3, 2.5e-4])
def test_undamped_impact_gains_no_energy(v0, dt):
    """Whatever the phase of the contact onset within a step: the energy after the
    rebound is not above the energy before, and within 1e-4 of it (measured 6e-5 at
    1 ms), and the penetration is bounded by v0 sqrt(m / k)."""
    ratio, pen, _, mass, well = _impact(0.0, dt, v0)
    assert 1.0 - 1e-4 < ratio <= 1.0
    assert pen <= v0 * math.sqrt(mass / (well.wall_stiffness * 2.0)) * 1.01


def test_damped_impact_against_an_ode_solution():
    """Restitution and peak penetration of the FE impact against a scipy solve_ivp of the
    rigid mass on the same spring-damper (no adhesion), tolerances 1 % and 2 %."""
    v0 = 0.5
    _, pen, e_fe, mass, well = _impact(2e3, 2.5e-4, v0)
    k, c = well.wall_stiffness * 2.0, well.wall_damping * 2.0

    def rhs(_, s):
        return [s[1], -max(k * s[0] + c * s[1], 0.0) / mass if s[0] > 0 else 0.0]

    def leave(_, s):
        return s[0] + 1e-12 if s[1] < 0 else 1.0
    leave.terminal, leave.direction = True, -1
    sol = solve_ivp(rhs, (0, 1.0), [0.0, v0], events=leave, rtol=1e-10, atol=1e-13,
                    max_step=1e-5)
    assert -e_fe == pytest.approx(-sol.y[1, -1] / v0, rel=1e-2)
    assert pen == pytest.approx(sol.y[0].max(), rel=2e-2)
    assert -e_fe < 1.0


def test_friction_holds_the_pipe_up_the_wall():
    """A turning pipe on the low side of a horizontal hole rests where the tangential
    weight balances the friction: at atan(mu) from the low side, with the friction
    torque r_p W mu / sqrt(1 + mu^2) (W the weight). Started there (nothing damps its
    pendulum motion along the wall, so a start at the bottom swings about this angle),
    the pipe must stay there, and the rig must supply that torque. One element, so that
    its two nodes carry half the weight each (on more supports a continuous beam's
    reactions are not the tributary weights: 11/28 w l at the ends of four spans)."""
    mu, L, h = 0.3, 5.0, 5.0
    m = beam(L, PIPE, h, dict(lateral_top="free", lateral_bottom="free", wall_friction=mu,
                              inclination=math.pi / 2), gravity=9.81)
    fe = assemble(m, ("torsion", "axial", "lateral"), top="drive")
    op = Operation(rig_speed=2 * math.pi, weight_on_bit=1e-6, rate_of_penetration=0.0)
    step = build_step(StructuralModel.full(fe), operating_loads(fe, op), op, 1e-3,
                      bit_friction=False, linear="sparse")  # state (q, v) physical
    clearance = 0.5 * (m.hole_diameter - PIPE[0])
    phi = math.atan(mu)
    x = step.x0.copy()
    for i, (node, nm) in enumerate(fe.labels):
        trib = h / 2 if node in (0, len(fe.mesh.x) - 1) else h
        r = clearance + RHO * area(*PIPE) * trib * 9.81 * math.cos(phi) / (
            m.well.wall_stiffness * trib)
        if nm == "y":
            x[i] = -r * math.sin(phi)  # the rotation (+x) rolls it towards -y
        elif nm == "z":
            x[i] = -r * math.cos(phi)
    torques, gj = [], 79.3e9 * polar_moment(*PIPE)
    for k in range(3000):
        x = np.asarray(step.fn(x)[0]).ravel()
        if k >= 1000:  # the twist oscillates (nothing damps it) about its mean
            theta1 = x[fe.index(1, "theta")]  # the rig node's angle is held at 0
            torques.append(-gj * theta1 / h)
    y = np.array([x[i] for i, (_, nm) in enumerate(fe.labels) if nm == "y"])
    z = np.array([x[i] for i, (_, nm) in enumerate(fe.labels) if nm == "z"])
    np.testing.assert_allclose(np.arctan2(-y, -z), phi, rtol=1e-2)
    # the rig turns the lower node through the element (the rig node's own friction goes
    # straight into the rig)
    weight = RHO * area(*PIPE) * 9.81 * L / 2
    assert np.mean(torques) == pytest.approx(PIPE[0] / 2 * weight * mu / math.hypot(1, mu),
                                             rel=1e-2)


def test_m1_lateral_modes_and_admittance():
    """M1 keeps the lateral fixed-interface modes below its lateral cut-off, part by part:
    its lowest stable lateral frequencies match M0's within 1e-4 and the lateral
    driving-point admittance at the cut (to half the cut-off) within 3 % (measured 1.7 %
    on the formation scenarios' string at 5 m elements)."""
    from hilmpc.analysis.reduction_report import reduction_error
    from hilmpc.runner import load
    from hilmpc.sim.simulate import build_model

    sc, _ = load(ROOT / "scenarios/formation_89.toml",
                 {"simulation.model": "m1", "simulation.element_length": 10.0})
    m1 = build_model(sc)
    assert m1.info["lateral_modes"] > 0 and m1.info["contact_nodes"] >= 3
    rep = reduction_error(StructuralModel.full(m1.fe), m1)
    lat = rep["frequencies"]["lateral"]
    assert lat["max_abs_relative_error"] < 1e-4
    assert rep["interface_admittance_lateral"]["relative_l2_error"] < 0.03
    assert rep["interface_admittance"]["relative_l2_error"] < 1e-3


def test_bha_span_frequencies_are_the_fe_beam_between_the_stabilisers():
    """The lateral frequencies marked on the formation scenario's spectrum,
    its BHA span between the two stabilisers (17 m of collar, pinned-pinned under the WOB's
    compression), against the FE model of that span alone."""
    from hilmpc.analysis.modes import bha_span_frequencies
    from hilmpc.config.loader import load_scenario

    sc = load_scenario(ROOT / "scenarios/formation_89.toml")
    spans = bha_span_frequencies(sc.model, sc.operation.weight_on_bit, 3)
    assert [label for label, _ in spans] == ["1017-1034 m"]  # the 1 m to the bit left out
    collar = sc.model.sections[-1]
    m = beam(17.0, (collar.outer_diameter, collar.inner_diameter), 0.25,
             dict(lateral_top="pinned", lateral_bottom="pinned"))
    fe = assemble(m, ("torsion", "axial", "lateral"), top="drive",
                  weight_on_bit=sc.operation.weight_on_bit)
    f = natural_modes(fe, count=6).of_family("lateral", 6)[::2]  # one per plane pair
    np.testing.assert_allclose(spans[0][1], f, rtol=1e-3)
