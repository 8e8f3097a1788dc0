"""The one signal vocabulary of results: each signal's public name, its SI unit, and what it
is. The simulation's step names its outputs after the DOFs they come from (``omega_bit``,
``torque_cut``); a HIL run already uses the public names (``bit_speed``). :func:`public`
renames a result's signals into the public vocabulary, so that a simulation, a HIL run and
its reference carry the same name for the same quantity.

Positions along the string: the rig (top, 0 m MD), the cut (the top of the BHA, where the
stand's actuator acts), the bit.
"""

from __future__ import annotations

from typing import NamedTuple


class Signal(NamedTuple):
    """A signal's public name, its SI unit and a one-line description."""

    name: str
    unit: str
    description: str


# internal (step output) name -> public signal
_RENAMED = {
    "omega_rig": Signal("rig_speed", "rad/s", "rotary speed at the rig"),
    "omega_cut": Signal("cut_speed", "rad/s", "rotary speed at the cut"),
    "omega_bit": Signal("bit_speed", "rad/s", "rotary speed of the bit"),
    "torque_bit": Signal("bit_torque", "N*m", "torque on bit"),
    "torque_cut": Signal("cut_torque", "N*m", "torque through the cut"),
    "torque_rig": Signal("rig_torque", "N*m", "surface torque of the drive"),
    "wob": Signal("wob", "N", "weight on bit"),
    "stick": Signal("stick", "1", "1 while the bit sticks, else 0"),
    "u_bit": Signal("bit_axial_position", "m", "axial displacement of the bit"),
    "v_bit": Signal("bit_axial_speed", "m/s", "axial speed of the bit"),
    "force_cut": Signal("cut_force", "N", "axial force through the cut (tension +)"),
    "v_cut": Signal("cut_axial_speed", "m/s", "axial speed at the cut"),
    "hook_load": Signal("hook_load", "N", "force with which the hook carries the string"),
    "depth": Signal("bit_depth", "m", "the bit's depth into the formation"),
    "moment_bit_y": Signal("bit_moment_y", "N*m", "bending moment of the face pressure, y"),
    "moment_bit_z": Signal("bit_moment_z", "N*m", "bending moment of the face pressure, z"),
    "y_cut": Signal("cut_lateral_y", "m", "lateral displacement at the cut, y"),
    "z_cut": Signal("cut_lateral_z", "m", "lateral displacement at the cut, z"),
    "contact_force_max": Signal("contact_force_max", "N", "largest wall contact force"),
    "contact_nodes": Signal("contact_nodes", "1", "number of nodes touching the wall"),
    "force_cut_y": Signal("cut_force_y", "N", "lateral force through the cut, y"),
    "force_cut_z": Signal("cut_force_z", "N", "lateral force through the cut, z"),
    "vy_cut": Signal("cut_lateral_speed_y", "m/s", "lateral speed at the cut, y"),
    "vz_cut": Signal("cut_lateral_speed_z", "m/s", "lateral speed at the cut, z"),
    "moment_cut_y": Signal("cut_moment_y", "N*m", "bending moment through the cut, y"),
    "moment_cut_z": Signal("cut_moment_z", "N*m", "bending moment through the cut, z"),
    "wy_cut": Signal("cut_tilt_rate_y", "rad/s", "slope rate at the cut, y"),
    "wz_cut": Signal("cut_tilt_rate_z", "rad/s", "slope rate at the cut, z"),
}

# the units of a HIL run's own names, by their words, the first that matches
_WORD_UNITS = (("tilt_rate", "rad/s"), ("axial_speed", "m/s"), ("lateral_speed", "m/s"),
               ("speed", "rad/s"), ("torque", "N*m"), ("moment", "N*m"), ("force", "N"),
               ("wob", "N"), ("load", "N"), ("lateral", "m"))


def unit_of(name: str) -> str:
    """The SI unit of a public signal name (``"1"``: dimensionless: the stick flag, the
    identified friction coefficients and decay). A HIL run's names say their quantity:
    ``interface_tilt_rate_y`` [rad/s], ``software_cut_axial_speed`` [m/s],
    ``actuator_moment_y`` [N*m], ``interface_lateral_y`` [m]."""
    for signal in _RENAMED.values():
        if signal.name == name:
            return signal.unit
    for word, unit in _WORD_UNITS:
        if word in name:
            return unit
    return "1"


def public(signals: dict) -> dict:
    """``signals`` renamed into the public vocabulary (names already public are kept)."""
    return {(_RENAMED[k].name if k in _RENAMED else k): v for k, v in signals.items()}


_TAGS = {"rad/s": "rad_s", "N*m": "Nm", "m/s": "m_s"}


def column(name: str) -> str:
    """A public signal's column name in a result file: its name and SI unit,
    ``bit_speed_rad_s``, ``bit_torque_Nm``, ``wob_N``, ``stick_1``."""
    unit = unit_of(name)
    return f"{name}_{_TAGS.get(unit, unit)}"


def vocabulary() -> list[Signal]:
    """Every signal a simulation can give, in its public name."""
    return list(_RENAMED.values())
