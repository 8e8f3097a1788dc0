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
