"""The HIL channels and what each exchanges: one table per property, so that every part
(emulator, controller, generated C, rig link, fidelity) reads the same names.

A channel is a DOF at the cut: ``theta`` (torsion), ``u`` (axial), per lateral plane
``y``/``z`` (force) and ``ty``/``tz`` (bending moment). For each: the effort it exchanges
(:data:`EFFORT`), the interface signals of a HIL run (:data:`CHANNEL_SIGNALS`), the
structure's signals at the cut (:data:`CUT_SIGNALS`), the virtual string's
(:data:`SOFTWARE_SIGNALS`), its sensors' noise (:func:`sensor_noise`). The rock load cell's
readings: the bit loads the controller holds (:func:`held_loads`) and those it identifies
the bit-rock law from (:func:`rock_readings`).
"""

from __future__ import annotations

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.physics.fe import DOF_FAMILIES
from hilmpc.sim.loads import reference_speed


def interface_dofs(scenario: Scenario) -> tuple[str, ...]:
    """The interface channels: torsional ("theta") always, axial ("u") when the scenario's
    ``simulation.dofs`` has ``axial``, and per lateral plane the force and the bending
    moment at the cut ("y", "ty", "z", "tz") when it has ``lateral``."""
    dofs = scenario.simulation.dofs
    return ("theta",) + (("u",) if "axial" in dofs else ()) + \
        (LATERAL_CHANNELS if "lateral" in dofs else ())


LATERAL_CHANNELS = ("y", "ty", "z", "tz")
# bit loads the controller's copy of the hardware takes as inputs, held over a block, when
# the stand measures them (``sensors.rock_load_cell``): the bending moments of the rock at
# the bit (the formation is the true emulator's only), and the signals that measure them
HELD_LOADS = ("bit_ty", "bit_tz")
LOAD_SIGNALS = {"bit_ty": "moment_bit_y", "bit_tz": "moment_bit_z"}


EFFORT = {"theta": "torque", "u": "force", "y": "lateral_force_y", "z": "lateral_force_z",
          "ty": "moment_y", "tz": "moment_z"}  # the effort a channel exchanges
# per channel: (effort signal, speed signal) of the interface
CHANNEL_SIGNALS = {"theta": ("interface_torque", "interface_speed"),
                   "u": ("interface_force", "interface_axial_speed"),
                   "y": ("interface_lateral_force_y", "interface_lateral_speed_y"),
                   "z": ("interface_lateral_force_z", "interface_lateral_speed_z"),
                   "ty": ("interface_moment_y", "interface_tilt_rate_y"),
                   "tz": ("interface_moment_z", "interface_tilt_rate_z")}
# per channel: the structure's signals of (effort through the cut, speed at the cut)
CUT_SIGNALS = {"theta": ("torque_cut", "omega_cut"), "u": ("force_cut", "v_cut"),
               "y": ("force_cut_y", "vy_cut"), "z": ("force_cut_z", "vz_cut"),
               "ty": ("moment_cut_y", "wy_cut"), "tz": ("moment_cut_z", "wz_cut")}
# per channel: the virtual string's (cut speed, effort on the specimen), named after the
# interface's ("interface_speed" -> "software_cut_speed")
SOFTWARE_SIGNALS = {d: tuple("software_cut_" + n.removeprefix("interface_")
                             for n in (speed, effort))
                    for d, (effort, speed) in CHANNEL_SIGNALS.items()}
_FAMILY = {n: family for family, names in DOF_FAMILIES.items() for n in names}


def held_loads(scenario: Scenario) -> tuple[str, ...]:
    """The bit loads the predictive controller's model takes as measured inputs: the
    bending moments of the rock (``HELD_LOADS``) when the scenario has the lateral DOFs
    and its stand a rock load cell; none otherwise."""
    hil = scenario.hil
    measured = hil.mode != "ideal" and hil.stand is not None and \
        hil.stand.sensors.rock_load_cell
    return HELD_LOADS if measured and "lateral" in scenario.simulation.dofs else ()


def rock_readings(scenario: Scenario) -> tuple[str, ...]:
    """The emulator signals the rock load cell gives the predictive controller besides the
    bending moments (:func:`held_loads`): the torque and the weight on bit when the stand
    has a load cell, then the bit speed when it has a near-bit speed sensor."""
    hil = scenario.hil
    if hil.mode == "ideal" or hil.stand is None or not hil.stand.sensors.rock_load_cell:
        return ()
    return ("torque_bit", "wob") + (("omega_bit",) if hil.stand.sensors.bit_speed_sensor
                                    else ())


def families(dofs: tuple[str, ...]) -> tuple[str, ...]:
    """The DOF families of the channels ("theta" -> torsion, "y", "z" -> lateral)."""
    return tuple(dict.fromkeys(_FAMILY[d] for d in dofs))


def reference_speeds(scenario: Scenario, dofs: tuple[str, ...]) -> np.ndarray:
    """The reference speeds of the channels (rig speed, ROP)."""
    return np.array([reference_speed(scenario.operation, d) for d in dofs])


def sensor_noise(sensors, dofs) -> list:
    """Per channel ((effort noise, resolution), (speed noise, resolution)): standard
    deviations and quantisation steps, SI."""
    lateral = ((sensors.lateral_force_noise, sensors.lateral_force_resolution),
               (sensors.lateral_speed_noise, sensors.lateral_speed_resolution))
    tilt = ((sensors.moment_noise, sensors.moment_resolution),
            (sensors.tilt_rate_noise, sensors.tilt_rate_resolution))
    table = {"theta": ((sensors.torque_noise, sensors.torque_resolution),
                       (sensors.speed_noise, sensors.speed_resolution)),
             "u": ((sensors.force_noise, sensors.force_resolution),
                   (sensors.axial_speed_noise, sensors.axial_speed_resolution)),
             "y": lateral, "z": lateral, "ty": tilt, "tz": tilt}
    return [table[d] for d in dofs]
