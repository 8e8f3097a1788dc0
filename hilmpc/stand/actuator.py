"""M2's drive as seen by the emulator: inner loop, lag and limits, one emulator step.

One channel per interface DOF (torsional: torque [N*m] on the actuator inertia; axial and
each lateral axis: force [N] on the moving mass; each tilt: bending moment [N*m] on the
tilting head), each the same law with its own parameters:

Effort command: E_d = command. Speed command: the drive's own PI speed loop on the
actuator speed, E_d = kp e + ki z, z' = e, e = command - v_act. The drive delivers
E+ = E + clip(a (E_d - E), +-rate h), clipped to +-limit, with a = 1 - exp(-2 pi f_bw h)
(first-order lag of bandwidth f_bw, exact for a held E_d). The axial drive also
compensates the weight of its moving mass: it applies E - b g m (see
:func:`hilmpc.hil.cosim.emulator`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from hilmpc.config.schema import Actuator


@dataclass(frozen=True)
class DriveChannel:
    """Parameters of one drive channel (SI: N*m or N, N*m/s or N/s, ...)."""

    bandwidth: float  # [Hz]
    limit: float
    rate_limit: float
    speed_kp: float
    speed_ki: float


# per channel: the stand's actuator fields of its drive (bandwidth, amplitude limit, rate
# limit, speed-loop kp and ki); the lateral planes share theirs
DRIVE_FIELDS = {
    "theta": ("bandwidth", "torque_limit", "torque_rate_limit", "speed_kp", "speed_ki"),
    "u": ("force_bandwidth", "force_limit", "force_rate_limit", "axial_speed_kp",
          "axial_speed_ki"),
    "y": ("lateral_force_bandwidth", "lateral_force_limit", "lateral_force_rate_limit",
          "lateral_speed_kp", "lateral_speed_ki"),
    "ty": ("lateral_moment_bandwidth", "lateral_moment_limit", "lateral_moment_rate_limit",
           "tilt_speed_kp", "tilt_speed_ki")}  # the bending moment of the tilting head
DRIVE_FIELDS["z"], DRIVE_FIELDS["tz"] = DRIVE_FIELDS["y"], DRIVE_FIELDS["ty"]


def drive_channels(act: Actuator, dofs: tuple[str, ...]) -> list[DriveChannel]:
    """The drive channels for the interface DOFs (``"theta"``, ``"u"``, ``"y"``, ``"ty"``,
    ``"z"``, ``"tz"``) in order (:data:`DRIVE_FIELDS`)."""
    return [DriveChannel(*(getattr(act, f) for f in DRIVE_FIELDS[d])) for d in dofs]


def actuator_step(ch: DriveChannel, h: float, command_kind: str) -> ca.Function:
    """(xa = [E, z], command, v_act) -> (xa+, E applied over the step)."""
    xa = ca.SX.sym("xa", 2)
    cmd = ca.SX.sym("cmd")
    w_act = ca.SX.sym("w_act")
    T, z = xa[0], xa[1]
    if command_kind == "speed":
        e = cmd - w_act
        z1 = z + h * e
        t_des = ch.speed_kp * e + ch.speed_ki * z1
    else:
        z1 = z
        t_des = cmd
    a = 1.0 - math.exp(-2.0 * math.pi * ch.bandwidth * h)
    dT = ca.fmin(ca.fmax(a * (t_des - T), -ch.rate_limit * h), ch.rate_limit * h)
    T1 = ca.fmin(ca.fmax(T + dT, -ch.limit), ch.limit)
    return ca.Function("actuator_step", [xa, cmd, w_act], [ca.vertcat(T1, z1), T1])


def initial_drive_state(effort: float, ch: DriveChannel, command_kind: str) -> list[float]:
    """[E, z] of a drive holding ``effort`` at zero speed error (its integrator loaded)."""
    z = effort / ch.speed_ki if (command_kind == "speed" and ch.speed_ki > 0) else 0.0
    return [effort, z]
