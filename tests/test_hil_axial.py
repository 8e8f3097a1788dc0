"""The axial HIL channel: static preload across the cut from the weights, the WOB build-up
of a stuck bit against the series stiffness (closed form), and the two-channel couplings
(ideal, naive with delay, predictive) against the reference."""

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.hil.cosim import run_reference
from hilmpc.hil.fidelity import fidelity
from hilmpc.hil.runner import run_mode
from hilmpc.physics.sections import area
from hilmpc.stand.emulator import emulator, interface_preload
from tests.conftest import ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

SHORT = {"simulation.duration": 3.0, "simulation.analysis_start": 1.5}


def axial(**extra):
    return load_scenario(ROOT / "scenarios/hil_axial_phases.toml", {**SHORT, **extra})


@pytest.fixture(scope="module")
def reference():
    return run_reference(axial())


def _specimen_weight(sc) -> float:
    """Buoyed weight of the BHA below the cut from its geometry: collars and bit [N]."""
    m = sc.model
    collar = m.sections[1]
    rho = m.materials["steel"].density
    mass = rho * area(collar.outer_diameter, collar.inner_diameter) * collar.length
    mass += m.bit.mass
    return (1.0 - m.mud_density / rho) * m.gravity * mass


def test_static_interface_force_is_wob_less_the_specimen_weight():
    """F_int = WOB - W_specimen; the drag of the descent at the ROP (Rayleigh a M ROP,
    about 2 N here) is the only other static load, hence the 1e-4 tolerance."""
    sc = axial()
    torque, force = interface_preload(sc)
    expected = sc.operation.weight_on_bit - _specimen_weight(sc)
    assert force == pytest.approx(expected, rel=1e-4)
    assert abs(torque) < 100.0  # the specimen's drag torque before the bit bites


@pytest.mark.parametrize("compensation_error", [0.0, -0.2])
def test_the_stand_starts_in_the_references_static_state(compensation_error):
    """The emulated stand holding its initial efforts stays at rest axially: WOB and the
    coupling force stay at their static values (no start-up transient), whatever its
    moving mass (+20 % here). A weight compensation 20 % short adds exactly that part of
    the weight to the WOB. The rock is not cut here (cutting = "none"), so that the bit's
    torsion, which starts at once, leaves the axial channel alone."""
    mass_mismatch = 0.2
    sc = axial(**{"model.bit.cutting": "none", "hil.mode": "naive",
                  "hil.mismatch.actuator_mass": mass_mismatch,
                  "hil.mismatch.weight_compensation": compensation_error})
    emu = emulator(sc)
    m, nc = emu.substeps, len(emu.dofs)
    assert emu.dofs == ("theta", "u")
    effort0 = interface_preload(sc)
    x, xa = emu.step.x0.copy(), emu.xa0.copy()
    w = np.array([sc.operation.rig_speed, sc.operation.rate_of_penetration])
    names = emu.names
    wob, force = [], []
    for _ in range(50):
        held = np.tile(effort0[:, None], (1, m))
        x, xa, Y = (np.asarray(v) for v in emu.fn(x, xa, held, w))
        x, xa = x.ravel(), xa.ravel()
        w = Y[[names.index("port_rig_speed"), names.index("port_rig_axial_speed")], -1]
        wob.extend(Y[names.index("wob")])
        force.extend(Y[names.index("force_cut")])
    extra = -compensation_error * (1 + mass_mismatch) * sc.hil.stand.actuator.mass * \
        sc.model.gravity
    np.testing.assert_allclose(wob, sc.operation.weight_on_bit + extra, rtol=1e-6)
    # the coupling also carries the drag of the moving mass's descent (a m ROP, 0.08 N)
    np.testing.assert_allclose(force, effort0[1] + extra, rtol=1e-5)
    assert nc == 2


def test_wob_builds_while_the_bit_sticks(reference):
    """With the rock cut by the rotation, a stuck bit stops cutting while the hook keeps
    descending: the WOB rises at ROP k, k the series stiffness of pipe, collars and rock,
    1 / k = L_p / (E A_p) + L_c / (E A_c) + 1 / k_r. Axial waves make it a staircase with
    the round-trip time 2 L / c of the pipe, so the slope is taken over two round trips
    inside the initial stick (the string winding up)."""
    sc = axial()
    m = sc.model
    E = m.materials["steel"].youngs_modulus
    pipe, collar = m.sections
    k = 1.0 / (pipe.length / (E * area(pipe.outer_diameter, pipe.inner_diameter))
               + collar.length / (E * area(collar.outer_diameter, collar.inner_diameter))
               + 1.0 / m.bit.rock_stiffness)
    c = math.sqrt(E / m.materials["steel"].density)
    t, s = reference.t, reference.signals
    t1 = 0.2
    t2 = t1 + 2 * (2 * pipe.length / c)
    window = (t >= t1) & (t <= t2)
    assert np.all(s["stick"][window] == 1.0)  # the bit is stuck throughout
    slope = (np.interp(t2, t, s["wob"]) - np.interp(t1, t, s["wob"])) / (t2 - t1)
    # measured 0.75 % apart; the staircase sampled over whole round trips
    assert slope == pytest.approx(sc.operation.rate_of_penetration * k, rel=0.02)


def test_ideal_two_channel_coupling_reproduces_the_reference():
    """The exact interface against the reference at its own step T_c (as in test_hil.py)."""
    f = fidelity(run_mode(axial(**{"hil.mode": "ideal"})), run_reference(axial(), substeps=1),
                 1.5)
    g = f["global"]
    assert f["stable"]
    for key in ("bit_speed", "interface_speed", "interface_torque", "interface_axial_speed"):
        assert g[key]["J2"] <= 0.01, key
    assert g["interface_force"]["J2_dynamic"] <= 0.01  # of the fluctuation, not the mean
    assert g["wob"]["J2_dynamic"] <= 0.01


def test_uncompensated_delay_diverges_axially_and_is_stopped():
    r = run_mode(axial(**{"hil.mode": "naive", "hil.stand.delays.sensor": 0.01,
                         "hil.stand.delays.actuator": 0.009}))
    assert not r.stable and r.stopped_at < 3.0


def test_predictive_two_channels_at_20ms(reference):
    """The predictive figure with the axial channel: 10 ms sensor + 9 ms actuator + 1 ms
    exchange, both channels compensated by one MPC."""
    r = run_mode(axial(**{"hil.mode": "predictive", "hil.stand.delays.sensor": 0.01,
                         "hil.stand.delays.actuator": 0.009}))
    f = fidelity(r, reference, 1.5)
    g = f["global"]
    assert r.stable and r.info["safe_mode"] is False and r.info["controller_faults"] == 0
    assert g["bit_speed"]["J2"] <= 0.05
    assert g["interface_torque"]["J2"] <= 0.05
    assert g["interface_force"]["J2_dynamic"] <= 0.1
    assert g["wob"]["J2_dynamic"] <= 0.1
