"""Damping and the bit's chatter: the undamped M0 against an exact solution
of the wave equation (method of characteristics, :mod:`tests.characteristics`), and modal
damping against its closed form."""

import math

import numpy as np
import pytest
from scipy.signal import welch

from hilmpc.config.loader import load_scenario
from hilmpc.hil.fidelity import j_scores
from hilmpc.sim.simulate import simulate
from tests.characteristics import torsional_stick_slip
from tests.conftest import ROOT


def stick_slip(**over):
    """The stick_slip scenario's string, torsion alone, without Rayleigh damping."""
    return load_scenario(ROOT / "scenarios/stick_slip.toml", {
        "simulation.dofs": ["torsion"], "model.damping.rayleigh_ratio": 0.0,
        "simulation.analysis_start": 1.0, **over})


def exact(sc, duration: float, dx: float) -> dict:
    m, op = sc.model, sc.operation
    sections = [(s.length, s.outer_diameter, s.inner_diameter,
                 m.materials[s.material].shear_modulus, m.materials[s.material].density)
                for s in m.sections]
    f = m.bit.friction
    return torsional_stick_slip(sections, m.bit.inertia, op.rig_speed, op.weight_on_bit,
                                0.5 * m.bit.diameter, f.static_friction, f.kinetic_friction,
                                f.decay, f.reference_speed, duration, dx)


def bands(t, w, dt, start):
    """RMS of the bit speed [rad/s] below 30 Hz and from 30 to 120 Hz after ``start``, and
    the frequency of its largest peak between 75 and 110 Hz (Welch, 2 s segments)."""
    f, p = welch(w[t > start], fs=1.0 / dt, nperseg=int(round(2.0 / dt)))
    df = f[1] - f[0]
    band = (f > 75) & (f < 110)
    return (math.sqrt(p[(f > 0) & (f < 30)].sum() * df),
            math.sqrt(p[(f > 30) & (f < 120)].sum() * df), float(f[band][np.argmax(p[band])]))


def test_the_characteristics_solution_is_converged():
    """The reference itself: halving its cell changes the bit speed over the first 2 s
    (a whole stick and slip) by a J2 below 0.5 % (measured 0.13 % at 0.5 / 0.25 m)."""
    sc = stick_slip(**{"simulation.duration": 2.0})
    a, b = exact(sc, 2.0, 1.0), exact(sc, 2.0, 0.5)
    assert j_scores(b["omega_bit"], np.interp(b["t"], a["t"], a["omega_bit"]))["J2"] < 5e-3


def test_undamped_m0_converges_to_the_exact_wave_solution():
    """M0 without damping against the exact solution over the first 2 s: J2 of the bit
    speed 6.0 % at 5 m elements and 1 ms, 2.6 % at 1 m and 0.25 ms (floors 8 and 3.5 %):
    mesh and step refined, M0 approaches the continuum, chatter and all."""
    sc = stick_slip(**{"simulation.duration": 2.0})
    ref = exact(sc, 2.0, 0.5)
    errors = []
    for element, step in ((5.0, 1e-3), (1.0, 2.5e-4)):
        r = simulate(stick_slip(**{"simulation.duration": 2.0, "simulation.time_step": step,
                                   "model.mesh.element_length": element}), progress=False)
        errors.append(j_scores(np.interp(r.t, ref["t"], ref["omega_bit"]),
                               r.signals["omega_bit"])["J2"])
    assert errors[0] < 0.08 and errors[1] < 0.035
    assert errors[1] < 0.6 * errors[0]


def test_the_undamped_bha_chatters_in_the_continuum_too():
    """The chatter is the physics of an undamped BHA under a falling law, not the
    integrator's: the exact solution chatters as M0 does, both at the collars' free-free
    modes (the pipe above is a soft end, its impedance a sixth of theirs): c / 2 L = 45.4
    and 90.8 Hz. Measured from 4 to 12 s, the peak between 75 and 110 Hz: exact 90.0 Hz,
    M0 89.0 Hz; the 30-120 Hz band 13 % of the slow motion exact, 29 % in M0. Modal
    damping of 1 % removes it (the band below 3 %)."""
    sc = stick_slip(**{"simulation.duration": 12.0, "simulation.analysis_start": 4.0})
    collar = sc.model.sections[-1]
    mat = sc.model.materials[collar.material]
    f2 = math.sqrt(mat.shear_modulus / mat.density) / collar.length  # 2 c / 2 L
    ex = exact(sc, 12.0, 1.0)
    m0 = simulate(sc, progress=False)
    damped = simulate(stick_slip(**{"simulation.duration": 12.0, "simulation.analysis_start":
                                    4.0, "model.damping.modal_ratio": 0.01}), progress=False)
    for t, w, dt in ((ex["t"], ex["omega_bit"], ex["dt"]), (m0.t, m0.signals["omega_bit"], 1e-3)):
        slow, fast, peak = bands(t, w, dt, 4.0)
        assert fast > 0.08 * slow
        assert peak == pytest.approx(f2, rel=0.03)
    slow, fast, _ = bands(damped.t, damped.signals["omega_bit"], 1e-3, 4.0)
    assert fast < 0.03 * slow


def test_modal_damping_damps_every_mode_by_its_ratio():
    """C = M Phi diag(2 zeta w) Phi^T M: the damped system's eigenvalues lambda of every
    mode have -Re(lambda) / |lambda| = zeta (classical damping), to 1e-6."""
    from hilmpc.physics.fe import assemble

    zeta = 0.03
    sc = stick_slip(**{"model.damping.modal_ratio": zeta, "model.mesh.element_length": 25.0})
    fe = assemble(sc.model, ("torsion",))
    M, C, K = (A.toarray() for A in (fe.M, fe.C, fe.K))
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    lam = np.linalg.eigvals(A)
    lam = lam[np.imag(lam) > 0]
    assert lam.size == n
    np.testing.assert_allclose(-lam.real / np.abs(lam), zeta, rtol=1e-6)


def test_modal_damping_is_refused_in_a_hil_scenario():
    from hilmpc.errors import InputError

    with pytest.raises(InputError, match="modal_ratio"):
        load_scenario(ROOT / "scenarios/hil_phases.toml", {"model.damping.modal_ratio": 0.02})
