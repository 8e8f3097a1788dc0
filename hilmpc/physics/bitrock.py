"""Bit-rock interaction: falling (velocity-weakening) friction, DESIGN.md §3.

    T_bit = WOB * R_bit * mu(w),  mu(w) = mu_c + (mu_s - mu_c) exp(-gamma |w| / nu_f)

The functions accept floats, numpy arrays or CasADi symbols (they use only operations
all three support), so the simulator, the controller's model and generated code share
one law.
"""

from __future__ import annotations

import casadi as ca

from hilmpc.config.schema import Bit


def friction_coefficient(omega, bit: Bit):
    """mu(w) of the falling friction law (dimensionless)."""
    f = bit.friction
    return f.kinetic_friction + (f.static_friction - f.kinetic_friction) * ca.exp(
        -f.decay * ca.fabs(omega) / f.reference_speed)


def friction_torque_magnitude(omega, wob, bit: Bit):
    """|T_bit| = WOB R mu(w) [N*m] while slipping; at w = 0 the static limit."""
    return wob * (0.5 * bit.diameter) * friction_coefficient(omega, bit)
