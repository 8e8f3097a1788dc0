"""Soft-string torque and drag (Johancsik et al., 1984, in its continuous form) along a
well path (:class:`hilmpc.well.path.WellPath`).

The string lies on the low or high side of the hole as a cable: no bending stiffness.
With s the measured depth (down), t(s) the path's unit tangent and t' = dt/ds its
curvature vector, the effective axial force F (tension positive; buoyancy by the buoyed
weight per length w = b g m, b = 1 - rho_mud / rho_steel) and the torque T obey

    dF/ds = -(w t_z + sigma mu N),    dT/ds = -rho mu N r,
    N = | w (e_z - t_z t) + F t' |    (the wall's normal force per length),

with e_z downwards, t_z = cos(inclination), r the pipe's outer radius and mu the friction
factor of the hole section (cased above the shoe, open below). Gravity pulls the pipe to
the low side, tension pulls it towards the centre of a bend: the high side of a build,
so that in a build w sin I and F dI/ds oppose. The operation sets the friction's
direction: tripping out sigma = +1 (friction opposes the upward motion: the hook load
grows), tripping in and sliding sigma = -1, rotating sigma = 0 with rho = 1 (all friction
is circumferential: torque). At the bit F = -WOB on bottom (the bit's overpull
``bit_force`` off bottom, default 0) and T = the torque on bit when rotating on bottom.

Integrated from the bit to the surface by the classical Runge-Kutta scheme (steps of at
most ``step`` metres, default 10, breaking at the survey stations, the shoe and the
string's section ends, where the geometry, friction and weight change; on the J-well
1 m steps change the hook load by 1e-12 relative). Closed forms (tests): a vertical hole
(F = w L - WOB), a straight inclined one (F = w L (cos I +- mu sin I)) and a weightless
arc (capstan, F = F_bit exp(+- mu dtheta)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hilmpc.config.schema import ModelDescription, PipeSection
from hilmpc.physics.sections import buoyed_weight_per_length
from hilmpc.well.path import WellPath

OPERATIONS = {"trip_out": (1.0, 0.0), "trip_in": (-1.0, 0.0), "slide": (-1.0, 0.0),
              "rotate_off_bottom": (0.0, 1.0), "rotate_on_bottom": (0.0, 1.0)}
ON_BOTTOM = ("slide", "rotate_on_bottom")


@dataclass(frozen=True)
class StringLoads:
    """The string from the bit upwards: section lengths [m] (the top one is extended to
    the surface), buoyed weight per length [N/m] and outer radius [m] of each."""

    lengths: np.ndarray
    weight: np.ndarray
    radius: np.ndarray

    @classmethod
    def from_model(cls, model: ModelDescription) -> StringLoads:
        """The pipe sections of a model description (from the bit up; its springs and
        lumped masses are left out: a soft string carries weight and friction only)."""
        pipes = [s for s in model.sections if isinstance(s, PipeSection)][::-1]
        return cls(np.array([s.length for s in pipes]),
                   np.array([buoyed_weight_per_length(s, model) for s in pipes]),
                   np.array([0.5 * s.outer_diameter for s in pipes]))

    def at(self, height: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(weight per length, radius) at ``height`` [m] above the bit."""
        ends = np.cumsum(self.lengths)[:-1]
        k = np.searchsorted(ends, height, side="right")
        return self.weight[k], self.radius[k]


@dataclass(frozen=True)
class TorqueDragProfile:
    """Along the string, from the bit (first) to the surface (last): measured depth [m],
    effective axial force [N, tension positive], torque [N*m], normal force per length
    [N/m]. ``hook_load`` and ``surface_torque`` are the last values."""

    md: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    normal: np.ndarray

    @property
    def hook_load(self) -> float:
        return float(self.force[-1])

    @property
    def surface_torque(self) -> float:
        return float(self.torque[-1])


def torque_drag(well: WellPath, string: StringLoads, bit_depth: float, operation: str,
                mu_cased: float = 0.2, mu_open: float = 0.3, shoe: float = 0.0,
                wob: float = 0.0, torque_on_bit: float = 0.0, bit_force: float = 0.0,
                step: float = 10.0) -> TorqueDragProfile:
    """The soft-string profile of ``operation`` (one of :data:`OPERATIONS`) with the bit
    at measured depth ``bit_depth`` [m] (module docstring); friction factors of the cased
    hole above ``shoe`` [m] and of the open hole below; ``wob`` [N] and ``torque_on_bit``
    [N*m] on bottom, ``bit_force`` [N] (tension) off bottom."""
    if operation not in OPERATIONS:
        raise ValueError(f"unknown operation {operation!r} ({', '.join(OPERATIONS)})")
    if not 0.0 < bit_depth <= well.md[-1] + 1e-9:
        raise ValueError(f"bit depth {bit_depth:g} m outside the survey (0, {well.md[-1]:g}] m")
    sigma, rho = OPERATIONS[operation]
    on_bottom = operation in ON_BOTTOM
    F = -wob if on_bottom else bit_force
    T = torque_on_bit if (on_bottom and rho) else 0.0
    # integration nodes: the bit, every survey station and section end above it, steps
    breaks = {0.0, bit_depth, *well.md[(well.md > 0) & (well.md < bit_depth)],
              *(bit_depth - np.cumsum(string.lengths)[:-1])}
    if 0.0 < shoe < bit_depth:
        breaks.add(shoe)
    knots = sorted(b for b in breaks if 0.0 <= b <= bit_depth)[::-1]
    eps = 1e-9  # evaluate each interval's geometry and weight inside it
    steps = []  # (s0, h) from the bit up
    for a, b in zip(knots[:-1], knots[1:], strict=True):
        n_steps = max(1, int(np.ceil((a - b) / step)))
        h = (a - b) / n_steps
        steps += [(a - k * h, h) for k in range(n_steps)]
    s0 = np.array([x for x, _ in steps])
    hs = np.array([h for _, h in steps])
    ends = s0 - hs
    # the geometry does not depend on F: evaluated at once at every node of the scheme
    # (each step's top and bottom just inside it, its middle) and at each step's end;
    # N = |a + F t'| with a = w (e_z - t_z t)
    nodes = np.concatenate([[bit_depth], s0 - eps, s0 - 0.5 * hs, s0 - hs + eps,
                            np.where(ends > 0, ends + eps, 0.0)])
    _, t = well.at(nodes)
    dt = well.curvature_vector_at(nodes)
    w, r = string.at(bit_depth - nodes)
    a_vec = w[:, None] * (np.array([0.0, 0.0, 1.0]) - t[:, 2:3] * t)
    mu = np.where(nodes < shoe, mu_cased, mu_open)
    geo = list(zip((-w * t[:, 2]).tolist(), (sigma * mu).tolist(), (rho * mu * r).tolist(),
                   a_vec.tolist(), dt.tolist(), strict=True))

    def rates(i: int, F: float) -> tuple[float, float, float]:
        axial, smu, rmu_r, (a1, a2, a3), (d1, d2, d3) = geo[i]
        n = math.hypot(a1 + F * d1, a2 + F * d2, a3 + F * d3)
        return axial - smu * n, -rmu_r * n, n

    m = len(steps)
    md, force, torque, normal = [bit_depth], [F], [T], [rates(0, F)[2]]
    for k, (s_top, h) in enumerate(steps):
        k1 = rates(1 + k, F)
        k2 = rates(1 + m + k, F - 0.5 * h * k1[0])
        k3 = rates(1 + m + k, F - 0.5 * h * k2[0])
        k4 = rates(1 + 2 * m + k, F - h * k3[0])
        F -= h * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]) / 6
        T -= h * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6
        md.append(s_top - h)
        force.append(F)
        torque.append(T)
        normal.append(rates(1 + 3 * m + k, F)[2])
    return TorqueDragProfile(np.array(md), np.array(force), np.array(torque),
                             np.array(normal))


BROOMSTICK_OPERATIONS = ("trip_out", "trip_in", "rotate_off_bottom")
BROOMSTICK_FRICTION = (0.0, 0.1, 0.2, 0.3, 0.4)


def broomstick(well: WellPath, string: StringLoads, depths: np.ndarray,
               frictions=BROOMSTICK_FRICTION, operations=BROOMSTICK_OPERATIONS) -> dict:
    """The broomstick plot's data: (operation, mu) -> (bit depths [m], hook loads [N]), one
    friction factor for the whole hole."""
    return {(op, mu): (depths, np.array([torque_drag(well, string, d, op, mu_cased=mu,
                                                     mu_open=mu).hook_load for d in depths]))
            for op in operations for mu in frictions}
