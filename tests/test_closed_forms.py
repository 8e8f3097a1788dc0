"""M0 natural frequencies against the closed forms of docs/physics.md (first three within 0.5 %
at the default 5 m mesh; the consistent-mass bar error is ~(k h)^2 / 24, < 1e-4 here)."""

import math

import numpy as np
import pytest

from hilmpc.analysis.modes import natural_modes
from hilmpc.config.loader import load_model
from hilmpc.physics.closed_forms import (
    clamped_free_uniform,
    pipe_with_tip_inertia,
    two_section_clamped_free,
)
from hilmpc.physics.fe import assemble
from hilmpc.physics.sections import area, axial_wave_speed, polar_moment, torsional_wave_speed
from tests.conftest import ROOT, model_text

OD, ID = 0.127, 0.1086
RHO, G, E = 7850.0, 79.3e9, 210e9


def test_closed_form_limits_are_consistent():
    """Tip inertia -> 0 gives the clamped-free bar; two equal sections give the same."""
    c = math.sqrt(G / RHO)
    f_tip = pipe_with_tip_inertia(1000.0, c, 1.0, 1e-9, count=3)
    np.testing.assert_allclose(f_tip, clamped_free_uniform(1000.0, c, 3), rtol=1e-6)
    f_two = two_section_clamped_free(600.0, 2.0, 400.0, 2.0, c, count=3)
    np.testing.assert_allclose(f_two, clamped_free_uniform(1000.0, c, 3), rtol=1e-9)


@pytest.mark.parametrize("tip", [20.0, 100.0, 500.0])
def test_torsion_pipe_with_lumped_bha(write, tip):
    path = write("m.toml", model_text(bit_inertia=f"{tip} kg*m^2", bit_mass="1000 kg"))
    fe = assemble(load_model(path), ("torsion",), top="clamped", bottom="free")
    f_fe = natural_modes(fe, 3).of_family("torsion", 3)
    f_cf = pipe_with_tip_inertia(1000.0, math.sqrt(G / RHO), RHO * polar_moment(OD, ID), tip)
    np.testing.assert_allclose(f_fe, f_cf, rtol=5e-3)
    np.testing.assert_allclose(f_fe, f_cf, rtol=2e-4)  # what the mesh actually achieves


@pytest.mark.parametrize("mass", [2000.0, 10000.0])
def test_axial_pipe_with_lumped_bha(write, mass):
    path = write("m.toml", model_text(bit_mass=f"{mass} kg", bit_inertia="1 kg*m^2"))
    fe = assemble(load_model(path), ("torsion", "axial"), top="clamped", bottom="free")
    f_fe = natural_modes(fe, 3).of_family("axial", 3)
    f_cf = pipe_with_tip_inertia(1000.0, math.sqrt(E / RHO), RHO * area(OD, ID), mass)
    np.testing.assert_allclose(f_fe, f_cf, rtol=5e-3)


def test_two_section_reference_string():
    """The shipped reference string (bit inertia removed) against the two-section form."""
    model = load_model(ROOT / "models/reference_string.toml",
                       {"bit.mass": 0.0, "bit.inertia": 0.0})
    fe = assemble(model, ("torsion", "axial"), top="clamped", bottom="free")
    modes = natural_modes(fe, 3)
    p, c = model.sections
    mat = model.material_of(p)
    ft = two_section_clamped_free(p.length, polar_moment(p.outer_diameter, p.inner_diameter),
                                  c.length, polar_moment(c.outer_diameter, c.inner_diameter),
                                  torsional_wave_speed(mat))
    fa = two_section_clamped_free(p.length, area(p.outer_diameter, p.inner_diameter),
                                  c.length, area(c.outer_diameter, c.inner_diameter),
                                  axial_wave_speed(mat))
    np.testing.assert_allclose(modes.of_family("torsion", 3), ft, rtol=5e-3)
    np.testing.assert_allclose(modes.of_family("axial", 3), fa, rtol=5e-3)
    assert ft[0] == pytest.approx(0.66, abs=0.005)  # docs/physics.md


def test_bha_specimen_first_frequency():
    """35 m collar clamped at one end: c_t / (4 L) = 22.7 Hz (bit inertia removed)."""
    model = load_model(ROOT / "models/bha_specimen.toml", {"bit.mass": 0.0, "bit.inertia": 0.0})
    fe = assemble(model, ("torsion",), top="clamped", bottom="free")
    f = natural_modes(fe, 3).of_family("torsion", 3)
    np.testing.assert_allclose(f, clamped_free_uniform(35.0, math.sqrt(G / RHO), 3), rtol=5e-3)
    assert f[0] == pytest.approx(22.7, abs=0.1)


def test_mesh_refinement_converges(write):
    """The FE error falls like h^2 (consistent mass): halving h quarters it."""
    tip = 50.0
    f_cf = pipe_with_tip_inertia(1000.0, math.sqrt(G / RHO), RHO * polar_moment(OD, ID), tip)[2]
    errs = []
    for h in ("50 m", "25 m"):
        path = write(f"m{h[:2]}.toml", model_text(bit_inertia=f"{tip} kg*m^2", h=h))
        fe = assemble(load_model(path), ("torsion",), top="clamped", bottom="free")
        errs.append(abs(natural_modes(fe, 3).of_family("torsion", 3)[2] - f_cf) / f_cf)
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)
