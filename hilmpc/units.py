"""Physical quantities in description files.

A quantity is written either as a bare number, meaning the SI unit of the key
(metre, kilogram, second, radian, newton, pascal, ...), or as a string with a unit,
``"127.0 mm"``, ``"60 rpm"``, ``"10 m/h"``, ``"100 kN"``. Everything is converted to
SI on load; the rest of the package only sees SI floats.
"""

from __future__ import annotations

import math
import re

# unit symbol -> (factor to SI, dimension name)
_UNITS: dict[str, tuple[float, str]] = {
    # length
    "m": (1.0, "length"), "mm": (1e-3, "length"), "cm": (1e-2, "length"),
    "km": (1e3, "length"), "in": (0.0254, "length"), "ft": (0.3048, "length"),
    # mass
    "kg": (1.0, "mass"), "g": (1e-3, "mass"), "t": (1e3, "mass"),
    # time and frequency
    "s": (1.0, "time"), "ms": (1e-3, "time"), "us": (1e-6, "time"),
    "min": (60.0, "time"), "h": (3600.0, "time"),
    "Hz": (1.0, "frequency"), "kHz": (1e3, "frequency"),
    # angles and angular speed
    "rad": (1.0, "angle"), "deg": (math.pi / 180.0, "angle"),
    "rad/s": (1.0, "angular_velocity"), "rpm": (2.0 * math.pi / 60.0, "angular_velocity"),
    # speed
    "m/s^2": (1.0, "acceleration"),
    "m/s": (1.0, "velocity"), "m/h": (1.0 / 3600.0, "velocity"),
    "ft/h": (0.3048 / 3600.0, "velocity"),
    # force, torque, pressure / modulus, density
    "N": (1.0, "force"), "kN": (1e3, "force"), "MN": (1e6, "force"),
    "N*m": (1.0, "torque"), "kN*m": (1e3, "torque"),
    "N/s": (1.0, "force_rate"), "kN/s": (1e3, "force_rate"), "MN/s": (1e6, "force_rate"),
    "N*m/s": (1.0, "torque_rate"), "kN*m/s": (1e3, "torque_rate"),
    "Pa": (1.0, "pressure"), "kPa": (1e3, "pressure"), "MPa": (1e6, "pressure"),
    "GPa": (1e9, "pressure"),
    "kg/m^3": (1.0, "density"), "kg/m": (1.0, "mass_per_length"),
    # lumped element values
    "kg*m^2": (1.0, "inertia"),
    "N/m": (1.0, "stiffness"), "kN/m": (1e3, "stiffness"), "MN/m": (1e6, "stiffness"),
    "GN/m": (1e9, "stiffness"),
    "N*m/rad": (1.0, "torsional_stiffness"), "kN*m/rad": (1e3, "torsional_stiffness"),
    "N*s/m": (1.0, "damping"), "kN*s/m": (1e3, "damping"),
    "N*m*s/rad": (1.0, "torsional_damping"),
    "N*m*s/rad/m": (1.0, "torsional_damping_per_length"),
    "N*s/m^2": (1.0, "damping_per_length"), "kN*s/m^2": (1e3, "damping_per_length"),
    "N/m^2": (1.0, "stiffness_per_length"), "kN/m^2": (1e3, "stiffness_per_length"),
    "MN/m^2": (1e6, "stiffness_per_length"),
    "s/rad": (1.0, "inverse_angular_velocity"),
    "1": (1.0, "dimensionless"), "%": (0.01, "dimensionless"),
}

# The SI unit of each dimension, for messages and documentation.
SI_UNIT: dict[str, str] = {
    "length": "m", "mass": "kg", "time": "s", "frequency": "Hz", "angle": "rad",
    "angular_velocity": "rad/s", "velocity": "m/s", "acceleration": "m/s^2", "force": "N",
    "torque": "N*m", "torque_rate": "N*m/s", "force_rate": "N/s",
    "pressure": "Pa", "density": "kg/m^3", "mass_per_length": "kg/m", "inertia": "kg*m^2",
    "stiffness": "N/m", "torsional_stiffness": "N*m/rad", "damping": "N*s/m",
    "torsional_damping": "N*m*s/rad", "torsional_damping_per_length": "N*m*s/rad/m",
    "damping_per_length": "N*s/m^2", "stiffness_per_length": "N/m^2",
    "inverse_angular_velocity": "s/rad",
    "dimensionless": "1",
}

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S.*?)?\s*$")


def _normalise_unit(unit: str) -> str:
    return unit.replace("·", "*").replace("²", "^2").replace("³", "^3").replace(" ", "")


def in_unit(unit: str) -> float:
    """Factor that converts an SI value to ``unit`` (e.g. rad/s -> rpm)."""
    return 1.0 / _UNITS[unit][0]


def parse_quantity(value: object, dimension: str) -> float:
    """Convert ``value`` (number in SI, or ``"<number> <unit>"``) to an SI float.

    Raises ``ValueError`` with a message fit for a one-line error.
    """
    if isinstance(value, bool):
        raise ValueError(f"expected a {dimension.replace('_', ' ')} value, got a boolean")
    if isinstance(value, (int, float)):
        try:
            out = float(value)
        except OverflowError:
            raise ValueError(f"{str(value)[:12]}... ({len(str(value))} digits) is too large "
                             f"for a {dimension.replace('_', ' ')}") from None
    elif isinstance(value, str):
        match = _QUANTITY.match(value)
        if not match:
            raise ValueError(
                f"cannot read {value!r} as a {dimension.replace('_', ' ')} "
                f"(write e.g. '1.5 {SI_UNIT[dimension]}')"
            )
        number, unit = match.group(1), match.group(2)
        unit = _normalise_unit(unit) if unit else SI_UNIT[dimension]
        if unit not in _UNITS:
            raise ValueError(f"unknown unit {unit!r} in {value!r}")
        factor, dim = _UNITS[unit]
        if dim != dimension:
            raise ValueError(
                f"unit {unit!r} is a {dim.replace('_', ' ')}, "
                f"expected a {dimension.replace('_', ' ')} (e.g. {SI_UNIT[dimension]})"
            )
        out = float(number) * factor
    else:
        raise ValueError(
            f"expected a {dimension.replace('_', ' ')} (number in {SI_UNIT[dimension]} "
            f"or a string with a unit), got {type(value).__name__}"
        )
    if not math.isfinite(out):
        raise ValueError(f"value {value!r} is not finite")
    return out
