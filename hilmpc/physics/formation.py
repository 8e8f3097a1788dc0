"""Formations: rock layers with inclined planar interfaces, as the bit face sees them.

Geometry (docs/physics.md). The bit face is a disc of radius R normal to the hole axis. An
interface that crosses the axis at depth z_i at the angle alpha to the axis lies, at the
offset s along its azimuth direction n = (cos a, sin a) in the bit plane, at the depth
z_i + s / tan(alpha). At bit depth z the part of the face with s < s_c, where

    s_c = clip((z - z_i) tan(alpha), -R, R),

is below the interface (in the new rock): the chord sweeps the face over a drilled length
2 R / tan(alpha) = D / tan(alpha). That part is a circular segment whose chord is at the
distance h = -s_c from the centre, A_seg(h) = R^2 acos(h/R) - h sqrt(R^2 - h^2), with its
centroid 2 (R^2 - h^2)^(3/2) / (3 A_seg) from the centre on the -n side; its first
moment about the centre along n is therefore Q = -(2/3) (R^2 - s_c^2)^(3/2) (no division,
so it stays defined when the segment vanishes).

Pressure and bending moment. A flat, rigid face pressed into rocks of face stiffness k_j
carries the pressure p_j = k_j delta / A_face on each rock: rock j carries the share
w_j = k_j A_j / sum(k A) of the WOB (the stiffer rock carries more), and the resultant
of the pressure sits at the offset e = sum(k_j Q_j) / sum(k_j A_j) (a vector in the bit
plane). The rock's reaction WOB at e acts on the bit as the moment M_b = WOB e, whose
work-conjugates are the bit slopes: f_y' = WOB e_y, f_z' = WOB e_z.

The bit torque these give is :class:`hilmpc.physics.bitrock.BitRockLaw`.

Every function accepts floats or CasADi symbols, so the simulator and generated code
share one law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from hilmpc.config.schema import Formation


def segment_area(h, R: float):
    """A_seg = R^2 acos(h/R) - h sqrt(R^2 - h^2): the part of a disc of radius R beyond
    a chord at the signed distance h in [-R, R] from its centre [m^2]."""
    return R * R * ca.acos(h / R) - h * ca.sqrt(R * R - h * h)


def segment_centroid(h, R: float):
    """Distance of the segment's centroid from the centre, 2 (R^2 - h^2)^(3/2) / (3 A_seg)
    [m] (for a non-empty segment, h < R)."""
    return 2.0 * (R * R - h * h) ** 1.5 / (3.0 * segment_area(h, R))


def _tan(alpha: float) -> float:
    return 1e12 if alpha >= math.pi / 2 - 1e-12 else math.tan(alpha)


def chord_position(depth, top: float, alpha: float, R: float):
    """s_c: the chord of the interface on the face, clipped to [-R, R] [m]."""
    return ca.fmin(ca.fmax((depth - top) * _tan(alpha), -R), R)


def below_interface(depth, top: float, alpha: float, R: float):
    """(area fraction, first moment along the azimuth [m^3]) of the face part below an
    interface (the region s < s_c)."""
    s_c = chord_position(depth, top, alpha, R)
    area = segment_area(-s_c, R)
    moment = -(2.0 / 3.0) * (R * R - s_c * s_c) ** 1.5
    return area / (math.pi * R * R), moment


def transition_length(alpha: float, diameter: float) -> float:
    """Drilled length over which the face is in both rocks, D / tan(alpha) [m]."""
    return 0.0 if alpha >= math.pi / 2 - 1e-12 else diameter / math.tan(alpha)


@dataclass(frozen=True)
class FaceLoad:
    """The state of the bit face at one depth (floats or CasADi expressions)."""

    fractions: list  # face area fraction of each layer (sum 1)
    shares: list  # share of the WOB of each layer (sum 1)
    offset: tuple  # (e_y, e_z): pressure resultant off the axis [m]


def face_load(formation: Formation, depth, R: float) -> FaceLoad:
    """Area fractions, WOB shares and pressure-resultant offset at bit depth ``depth``
    (measured like the layers' tops)."""
    layers = formation.layers
    below = [(1.0, 0.0, 0.0)]  # (fraction, Q_y, Q_z) below each interface; layer 0: all
    for layer in layers[1:]:
        frac, q = below_interface(depth, layer.top, layer.interface_angle, R)
        below.append((frac, q * math.cos(layer.azimuth), q * math.sin(layer.azimuth)))
    below.append((0.0, 0.0, 0.0))
    fractions, qy, qz = [], [], []
    for j in range(len(layers)):
        fractions.append(below[j][0] - below[j + 1][0])
        qy.append(below[j][1] - below[j + 1][1])
        qz.append(below[j][2] - below[j + 1][2])
    area = math.pi * R * R
    k = [layer.contact_stiffness for layer in layers]
    total = sum(kj * a for kj, a in zip(k, fractions, strict=True))
    shares = [kj * a / total for kj, a in zip(k, fractions, strict=True)]
    e_y = sum(kj * q for kj, q in zip(k, qy, strict=True)) / (total * area)
    e_z = sum(kj * q for kj, q in zip(k, qz, strict=True)) / (total * area)
    return FaceLoad(fractions=fractions, shares=shares, offset=(e_y, e_z))
