import math

import pytest

from hilmpc.units import parse_quantity


@pytest.mark.parametrize("value,dim,expected", [
    (0.127, "length", 0.127),
    ("127.0 mm", "length", 0.127),
    ("5 in", "length", 0.127),
    ("60 rpm", "angular_velocity", 2 * math.pi),
    ("10 m/h", "velocity", 10 / 3600),
    ("100 kN", "force", 1e5),
    ("210 GPa", "pressure", 210e9),
    ("7850 kg/m^3", "density", 7850.0),
    ("7850 kg/m³", "density", 7850.0),
    ("1.5 kN·m", "torque", 1500.0),
    ("2 %", "dimensionless", 0.02),
    ("3", "length", 3.0),
])
def test_conversion_to_si(value, dim, expected):
    assert parse_quantity(value, dim) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("value,dim,fragment", [
    ("60 rpm", "length", "expected a length"),
    ("12 furlongs", "length", "unknown unit"),
    ("abc", "length", "cannot read"),
    (True, "length", "boolean"),
    ([1, 2], "length", "got list"),
    ("inf m", "length", "cannot read"),
])
def test_bad_quantities(value, dim, fragment):
    with pytest.raises(ValueError, match=fragment):
        parse_quantity(value, dim)


def test_figure_titles_state_the_physics_in_engineering_units():
    """A figure's title says the string's length, the rig speed in rpm, the
    WOB in kN and the rock (for a HIL scenario the true rock on the stand, beside the
    controller's prior when they differ; a formation by its layers), not only the file."""
    from hilmpc.analysis.titles import physics_title
    from hilmpc.config.loader import load_scenario
    from tests.conftest import ROOT

    sc = load_scenario(ROOT / "scenarios/stick_slip.toml")
    length = sum(s.length for s in sc.model.sections)
    title = physics_title(sc)
    assert title.startswith(f"stick_slip: {length:.0f} m string, ")
    assert f"{sc.operation.rig_speed * 30 / math.pi:.0f} rpm" in title
    assert f"WOB {sc.operation.weight_on_bit / 1e3:.0f} kN" in title
    f = sc.model.bit.friction
    assert f"mu_s {f.static_friction:.2f}" in title
    hil = load_scenario(ROOT / "scenarios/hil_phases.toml",
                        {"hil.rock_mismatch.static_friction": 0.25})
    f = hil.model.bit.friction
    title = physics_title(hil)
    assert f"rock mu_s {1.25 * f.static_friction:.2f}" in title
    assert f"(controller's prior mu_s {f.static_friction:.2f}" in title
    formation = load_scenario(ROOT / "scenarios/hil_unknown_formation.toml")
    names = [layer.name for layer in formation.formation.layers]
    assert "rock " + " over ".join(names) in physics_title(formation)
    inclined = load_scenario(ROOT / "scenarios/stick_slip.toml",
                             {"model.well.inclination": "10 deg"})
    assert f"{length:.0f} m string in a 10 deg hole, " in physics_title(inclined)
    curved = load_scenario(ROOT / "scenarios/j_well_stick_slip.toml")
    assert physics_title(curved).startswith("j_well_stick_slip: 2500 m string in j_well, ")


def test_sweep_axes_are_readable_and_constant_panels_dropped(tmp_path):
    """Sweep plots name parameters and metrics in words and engineering
    units (a mismatch in %, J2 in %, the peak torque in kN m), and leave out a metric that
    does not vary over the sweep (nor one varying by round-off)."""
    from hilmpc.analysis import plots

    assert plots.display("hil.rock_mismatch.static_friction") == (
        "rock static friction mismatch [%]", 100.0)
    assert plots.display("model.sections[0].length") == ("section 0 length [m]", 1.0)
    assert plots.display("global_J2_bit_speed") == ("bit-speed J2 [%]", 100.0)
    assert plots.display("bit_torque_peak_Nm")[1] == pytest.approx(1e-3)
    table = [{"k": float(i), "severity": 1.0 + 0.1 * i, "period_s": 0.5,
              "bit_torque_peak_Nm": 8635.4 + 1e-3 * i} for i in range(3)]
    assert plots._varying(table, ["severity", "period_s", "bit_torque_peak_Nm"]) == [
        "severity"]
    plots.sweep_lines(table, "k", ["severity", "period_s", "bit_torque_peak_Nm"],
                      tmp_path / "lines.png")
    assert (tmp_path / "lines.png").stat().st_size > 0
