"""The static state against the borehole wall (:mod:`hilmpc.sim.wall_static`): in a
straight inclined hole the stiff string lies on the low side with the soft string's
normal force per length, and a run starts there."""

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.physics.contact import wall_contacts
from hilmpc.physics.fe import assemble
from hilmpc.physics.sections import area, buoyancy_factor
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.simulate import simulate
from tests.conftest import ROOT


def formation(inclination_deg: float, **over):
    return load_scenario(ROOT / "scenarios/formation_89.toml", {
        "model.well.inclination": f"{inclination_deg} deg", **over})


@pytest.mark.parametrize("inclination", [1.0, 10.0, 60.0])
def test_the_string_lies_on_the_low_side_with_the_soft_strings_normal_force(inclination):
    """Where the pipe lies on the wall along its length, far from the rig and the BHA, the
    wall carries the buoyed weight's component across the hole: N per length = w_b sin I
    (the soft string's closed form in a straight hole), here to 1e-6; every node in
    contact sits at its clearance plus N / k, on the low side (-z); the linear static
    state it replaces bent the string metres through the wall (4.7 m at 1 deg)."""
    sc = formation(inclination)
    m = sc.model
    fe = assemble(m, ("torsion", "axial", "lateral"), top="drive",
                  weight_on_bit=sc.operation.weight_on_bit)
    q0 = operating_loads(fe, sc.operation).q0
    wc = wall_contacts(fe)
    iy = [fe.index(int(n), "y") for n in wc.nodes]
    iz = [fe.index(int(n), "z") for n in wc.nodes]
    y, z = q0[iy], q0[iz]
    gap = np.hypot(y, z) - wc.clearance
    normal = wc.stiffness * np.maximum(gap, 0.0)
    per_length = normal / (wc.stiffness / m.well.wall_stiffness)
    pipe = m.sections[0]
    w_b = m.materials[pipe.material].density * area(pipe.outer_diameter, pipe.inner_diameter) \
        * m.gravity * buoyancy_factor(m)
    x = fe.mesh.x[wc.nodes]
    middle = (x > 200.0) & (x < 800.0)
    np.testing.assert_allclose(per_length[middle], w_b * math.sin(math.radians(inclination)),
                               rtol=1e-6)
    assert np.all(z[middle] < 0) and np.all(np.abs(y[middle]) < 1e-9 * wc.clearance[middle])
    assert gap.max() < 2.5e-3  # metres before; now N / k: at most 1.6 mm (60 deg, a stabiliser)


def test_a_vertical_hole_keeps_the_straight_static_state():
    sc = formation(0.0)
    fe = assemble(sc.model, ("torsion", "axial", "lateral"), top="drive",
                  weight_on_bit=sc.operation.weight_on_bit)
    q0 = operating_loads(fe, sc.operation).q0
    lateral = [i for i, (_, nm) in enumerate(fe.labels) if nm in ("y", "z", "ty", "tz")]
    assert np.abs(q0[lateral]).max() == 0.0


def test_an_inclined_run_starts_on_the_wall_and_stays_near_it():
    """formation_89 in a 10 deg hole for 1 s (before this, its start lay metres inside
    the wall and the run blew up: bit speed 1026 rad/s, the cut 40 m off the axis): the
    cut starts on the low side at the collars' clearance and stays within 1 mm of the
    wall's reach, the bit turns at a sane speed."""
    sc = formation(10.0, **{"simulation.duration": 1.0, "simulation.analysis_start": 0.5})
    s = simulate(sc, progress=False).signals
    collar = sc.model.sections[-1]
    clearance = 0.5 * (sc.model.hole_diameter - collar.outer_diameter)
    assert s["z_cut"][0] == pytest.approx(-clearance, abs=2e-4)  # -25.49 mm: c + N / k
    assert np.hypot(s["y_cut"], s["z_cut"]).max() < clearance + 1e-3
    assert np.abs(s["omega_bit"]).max() < 3 * sc.operation.rig_speed
