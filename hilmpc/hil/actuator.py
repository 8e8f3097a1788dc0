"""M2's drive as seen by the emulator: inner loop, lag and limits, one emulator step.

Torque command: T_d = command. Speed command: the drive's own PI speed loop on the
actuator speed, T_d = kp e + ki z, z' = e, e = command - w_act. The drive delivers
T+ = T + clip(a (T_d - T), +-rate h), clipped to +-limit, with a = 1 - exp(-2 pi f_bw h)
(first-order lag of bandwidth f_bw, exact for a held T_d).
"""

from __future__ import annotations

import math

import casadi as ca

from hilmpc.config.schema import Actuator


def actuator_step(act: Actuator, h: float, command_kind: str):
    """(xa = [T, z], command, w_act) -> (xa+, T applied over the step) as SX expressions."""
    xa = ca.SX.sym("xa", 2)
    cmd = ca.SX.sym("cmd")
    w_act = ca.SX.sym("w_act")
    T, z = xa[0], xa[1]
    if command_kind == "speed":
        e = cmd - w_act
        z1 = z + h * e
        t_des = act.speed_kp * e + act.speed_ki * z1
    else:
        z1 = z
        t_des = cmd
    a = 1.0 - math.exp(-2.0 * math.pi * act.bandwidth * h)
    dT = ca.fmin(ca.fmax(a * (t_des - T), -act.torque_rate_limit * h),
                 act.torque_rate_limit * h)
    T1 = ca.fmin(ca.fmax(T + dT, -act.torque_limit), act.torque_limit)
    return ca.Function("actuator_step", [xa, cmd, w_act], [ca.vertcat(T1, z1), T1])
