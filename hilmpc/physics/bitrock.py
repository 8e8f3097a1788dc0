"""Bit-rock interaction: falling (velocity-weakening) friction, docs/physics.md.

    T_bit = WOB * R_bit * mu(w),  mu(w) = mu_c + (mu_s - mu_c) exp(-gamma |w| / nu_f)

On a formation (:mod:`hilmpc.physics.formation`) the rocks in contact share it:

    T_bit = sum_j c_j WOB R mu_j(w) + sum_j a_j eps_j R^2 delta / 2,

with c_j the face fraction a_j of rock j (``torque_weighting = "area"``) or its share of
the WOB (``"load"``), mu_j its friction law and eps_j its strength (intrinsic specific
energy) at the nominal depth of cut per revolution delta = 2 pi ROP / W (the cutting
term of Detournay & Defourny, Int. J. Rock Mech. Min. Sci. 29 (1992)).

The functions accept floats, numpy arrays or CasADi symbols (they use only operations
all three support), so the simulator, the controller's model and generated code share
one law.
"""

from __future__ import annotations

import math

import casadi as ca

from hilmpc.config.schema import Bit, FallingFriction, Formation, Operation
from hilmpc.physics.formation import FaceLoad, face_load


def falling_friction(omega, static, kinetic, decay, reference_speed):
    """mu(w) = mu_c + (mu_s - mu_c) exp(-decay |w| / reference_speed) (dimensionless), its
    parameters given one by one (symbols where the law is identified online)."""
    return kinetic + (static - kinetic) * ca.exp(-decay * ca.fabs(omega) / reference_speed)


def friction_coefficient(omega, friction: FallingFriction):
    """:func:`falling_friction` of the law ``friction``."""
    f = friction
    return falling_friction(omega, f.static_friction, f.kinetic_friction, f.decay,
                            f.reference_speed)


def friction_torque_magnitude(omega, wob, bit: Bit, friction=None):
    """|T_bit| = WOB R mu(w) [N*m] of the bit's own rock while slipping; at w = 0 the
    static limit. ``friction``: a law in place of the bit's (any object with the
    attributes of :class:`FallingFriction`, also CasADi symbols: run-time parameters)."""
    return wob * (0.5 * bit.diameter) * friction_coefficient(
        omega, bit.friction if friction is None else friction)


class BitRockLaw:
    """Bit torque and bending moment of a bit on one rock (the bit's own friction law,
    or ``friction`` in its place) or on a formation (see the module docstring)."""

    def __init__(self, bit: Bit, op: Operation, formation: Formation | None = None,
                 friction=None):
        self.bit, self.formation, self.friction = bit, formation, friction
        self.R = 0.5 * bit.diameter
        self.cut_per_rev = 2 * math.pi * op.rate_of_penetration / op.rig_speed \
            if op.rig_speed else 0.0

    def face(self, depth) -> FaceLoad | None:
        return None if self.formation is None else face_load(self.formation, depth, self.R)

    def torque_magnitude(self, omega, wob, depth=0.0):
        """|T_bit| [N*m] while slipping at the bit speed ``omega``; the static limit at 0."""
        R = self.R
        if self.formation is None:
            return friction_torque_magnitude(omega, wob, self.bit, self.friction)
        face = self.face(depth)
        weights = face.fractions if self.formation.torque_weighting == "area" \
            else face.shares
        layers = self.formation.layers
        friction = sum(c * friction_coefficient(omega, lay.friction)
                       for c, lay in zip(weights, layers, strict=True))
        cutting = sum(a * self.cutting_torque(lay.strength)
                      for a, lay in zip(face.fractions, layers, strict=True))
        return wob * R * friction + cutting

    def cutting_torque(self, strength) -> float:
        """eps R^2 delta / 2 [N*m]: the cutting torque of the whole face in a rock of
        intrinsic specific energy ``strength`` at the nominal depth of cut per revolution."""
        return 0.5 * self.R * self.R * self.cut_per_rev * strength

    def bending_moment(self, wob, depth=0.0) -> tuple:
        """(M_y', M_z') = WOB (e_y, e_z): the generalised moments on the bit's lateral
        slopes [N*m] (zero on a single rock)."""
        face = self.face(depth)
        if face is None:
            return 0.0, 0.0
        return wob * face.offset[0], wob * face.offset[1]
