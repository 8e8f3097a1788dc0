"""Borehole-wall contact of the string's nodes (penalty normal force, Coulomb friction).

At a node with lateral displacement (y, z), r = |(y, z)|, the outward normal n = (y, z)/r
and the radial clearance c (hole diameter minus the local outer diameter, or a
stabiliser's blade diameter, halved), the wall pushes back with

    N = max(0, k (r - c) + c_w r')  while r > c   (r' = n . (y', z')),

k and c_w being ``well.wall_stiffness`` and ``well.wall_damping`` times the node's
tributary length (half its two elements). The contact point on the pipe (radius r_p)
slides over the wall with the circumferential speed v_s = t . (y', z') + r_p omega
(t = (-n_z, n_y), omega the absolute spin) and the axial speed v_a; Coulomb friction
|(F_s, F_a)| <= mu N opposes the slip, or holds the contact point still (stick),

giving the lateral force -N n + F_s t, the torque r_p F_s on the spin and the axial
force F_a. The damper only acts while the spring is compressed and the total never
pulls (no adhesion). The step evaluates the normal force explicitly, at the mid-step
state predicted from the start of the step, with the spring as a discrete gradient of
its potential (see :func:`normal_forces`), so that the step in which contact begins or
ends does not add energy; that stays stable while h sqrt(k / m_node) < 2, which the
per-length stiffness makes independent of the mesh (0.39 for 5" pipe at the defaults
and h = 1 ms). Friction is implicit in the slip (:func:`friction_forces`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hilmpc.config.schema import PipeSection
from hilmpc.physics.fe import FESystem


@dataclass(frozen=True)
class WallContacts:
    """The contact candidates of a structure: every node whose lateral DOFs are free."""

    nodes: np.ndarray  # mesh node indices
    clearance: np.ndarray  # radial clearance c [m]
    radius: np.ndarray  # contact radius r_p (outer radius, blade radius) [m]
    stiffness: np.ndarray  # k [N/m]
    damping: np.ndarray  # c_w [N*s/m]
    friction: np.ndarray  # mu (the casing's above the shoe, the open hole's below)


def wall_contacts(fe: FESystem, nodes=None) -> WallContacts | None:
    """Contact candidates of ``fe`` (None without lateral DOFs): every node with free
    lateral DOFs, or only the given ``nodes`` (M1), each with the stiffness and damping of
    its own half elements: a coarser set finds the wall at fewer places, it does not
    make the nodes it keeps stiffer."""
    if "lateral" not in fe.dofs:
        return None
    model, mesh = fe.model, fe.mesh
    well = model.well
    n_nodes = len(mesh.x)
    od, length = np.zeros(n_nodes), np.zeros(n_nodes)
    for el in mesh.elements:
        sec = model.sections[el.section]
        d = max(sec.outer_diameter, sec.tool_joint_outer_diameter) \
            if isinstance(sec, PipeSection) else 0.0
        for node in (el.node, el.node + 1):
            od[node] = max(od[node], d)
            length[node] += 0.5 * el.length
    for st in model.stabilisers:
        node = mesh.node_at(st.at)
        od[node] = max(od[node], st.blade_diameter)
    free = [i for i in range(n_nodes)
            if fe.index(i, "y") is not None and fe.index(i, "z") is not None]
    nodes = np.asarray(sorted(int(i) for i in (free if nodes is None else nodes)))
    trib, md = length[nodes], mesh.x[nodes]
    return WallContacts(nodes=nodes, clearance=0.5 * (model.hole_diameter_at(md) - od[nodes]),
                        radius=0.5 * od[nodes], stiffness=well.wall_stiffness * trib,
                        damping=well.wall_damping * trib,
                        friction=model.wall_friction_at(md))


@dataclass(frozen=True)
class PrescribedWall:
    """The wall's contacts of a string without lateral DOFs in a curved hole: at each of
    ``nodes`` (mesh indices) a constant normal force [N] (the static state's, the string
    lying against the wall: :func:`hilmpc.sim.loads.static_wall`) at the contact radius
    [m] with the radial clearance [m] around it, and Coulomb friction ``friction``
    against the spin and the axial motion there. Around the spin the pipe first rolls
    on the wall (its centre moving around the hole, pulled back by the lateral load N),
    then slides: a spring ``rolling_stiffness`` up to ``roll_limit``
    (:func:`hilmpc.sim.newmark._rolling_wall_friction`), the lateral motion otherwise
    left out."""

    nodes: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    friction: np.ndarray  # mu per node
    clearance: np.ndarray  # radial clearance c [m] (the pipe rolls around it)

    @property
    def rolling_stiffness(self) -> np.ndarray:
        """k = N r^2 / c [N*m/rad] per node: the spin's restoring torque per radian of a
        pipe that rolls on the wall without slipping (its centre moves r / c radians
        around the hole per radian of spin, the lateral load N pulls it back with
        N sin(phi)); up to the friction angle, where it slides."""
        return self.normal * self.radius**2 / self.clearance

    @property
    def roll_limit(self) -> np.ndarray:
        """The spin [rad] a pipe rolls before it slides: mu N r / k = mu c / r."""
        return self.friction * self.clearance / self.radius

    def above(self, node: int) -> PrescribedWall | None:
        """The wall of the mesh nodes above ``node`` only (None if none is left)."""
        keep = self.nodes < node
        if not keep.any():
            return None
        return PrescribedWall(nodes=self.nodes[keep], radius=self.radius[keep],
                              normal=self.normal[keep], friction=self.friction[keep],
                              clearance=self.clearance[keep])

    @property
    def pendulum_stiffness(self) -> np.ndarray:
        """N / c [N/m] per node: the force that pulls a pipe rolled by s around the hole
        back, N sin(s / c), to first order (the rolling plane's spring,
        :func:`hilmpc.sim.loads.with_rolling_plane`)."""
        return self.normal / self.clearance

    def nearest(self, nodes, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the ``nodes`` within the wall's extent, sorted (all of them if none is),
        the index among them of the nearest one to each wall node; mesh positions
        ``x`` [m])."""
        nodes = np.asarray(sorted(int(n) for n in nodes))
        inside = nodes[(nodes >= self.nodes.min()) & (nodes <= self.nodes.max())]
        nodes = inside if inside.size else nodes
        return nodes, np.argmin(np.abs(x[self.nodes][:, None] - x[nodes][None, :]), axis=1)

    def lumped(self, nodes, x: np.ndarray) -> PrescribedWall:
        """The same wall met at fewer ``nodes`` only (M1's): each mesh node's normal force
        goes to the nearest of them within the wall's extent (mesh positions ``x`` [m]:
        the wall of the string above a HIL's cut stays off the cut, where the port
        drives it), their friction mu the normal-weighted mean of the coefficients they
        collect and their radius the mu N-weighted mean of the radii, so that the
        friction's largest torque sum mu N r and axial force sum mu N stay the whole
        wall's; the rolling stiffness summed."""
        nodes, nearest = self.nearest(nodes, x)
        normal = np.bincount(nearest, self.normal, len(nodes))
        held = np.bincount(nearest, self.friction * self.normal, len(nodes))  # sum mu N
        moment = np.bincount(nearest, self.friction * self.normal * self.radius, len(nodes))
        stiff = np.bincount(nearest, self.rolling_stiffness, len(nodes))
        keep = normal > 0
        plain = np.bincount(nearest, self.normal * self.radius, len(nodes))[keep] \
            / normal[keep]  # where mu = 0: no friction to keep, the normal-weighted mean
        radius = np.divide(moment[keep], held[keep], out=plain, where=held[keep] > 0)
        return PrescribedWall(nodes=nodes[keep], radius=radius, normal=normal[keep],
                              friction=held[keep] / normal[keep],
                              clearance=normal[keep] * radius**2 / stiff[keep])


def _radius(y, z):
    return ca.sqrt(y * y + z * z + 1e-24)


def normal_forces(wc: WallContacts, y, z, vy, vz, h: float = 0.0):
    """(N, n_y, n_z) per node for column vectors of the mid-step node displacements [m]
    and velocities [m/s] (CasADi expressions; see the module docstring).

    With the step ``h`` > 0 the spring part is the discrete gradient of the contact
    potential k max(0, g)^2 / 2 between the gaps g0, g1 at the start and the end of the
    step predicted from the mid-step state (g -+ h/2 g'): k (max(0, g1)^2 -
    max(0, g0)^2) / (2 (g1 - g0)). Inside contact that is k g at mid-step; in the step
    that opens or closes the contact it applies just the energy of the part of the step
    in contact, so that a step which straddles the onset does not gain energy."""
    c = ca.DM(wc.clearance)
    k, cw = ca.DM(wc.stiffness), ca.DM(wc.damping)
    r = _radius(y, z)
    ny, nz = y / r, z / r
    gap = r - c
    vr = ny * vy + nz * vz
    spring = k * ca.fmax(gap, 0.0)
    if h > 0:
        g0 = _radius(y - 0.5 * h * vy, z - 0.5 * h * vz) - c
        g1 = _radius(y + 0.5 * h * vy, z + 0.5 * h * vz) - c
        dg = g1 - g0
        safe = ca.if_else(ca.fabs(dg) > 1e-12, dg, 1.0)
        p0, p1 = ca.fmax(g0, 0.0), ca.fmax(g1, 0.0)
        spring = ca.if_else(ca.fabs(dg) > 1e-12, k * (p1 * p1 - p0 * p0) / (2 * safe), spring)
    normal = ca.fmax(spring + ca.if_else(gap > 0, cw * vr, 0.0), 0.0)
    return normal, ny, nz


def slip_velocity(wc: WallContacts, ny, nz, vy, vz, omega, v_axial):
    """(v_s, v_a): circumferential slip t . (y', z') + r_p omega and axial slip of the
    contact points [m/s]."""
    return -nz * vy + ny * vz + ca.DM(wc.radius) * omega, v_axial


def friction_forces(limit, v_s, v_a, d_s, d_a):
    """Coulomb friction (F_s, F_a) [N] per node, implicit in the slip like the bit's
    (:mod:`hilmpc.sim.newmark`): v_s, v_a are the end-of-step slips without friction and
    d_s, d_a their change per newton of friction at the node itself. The friction that
    stops the slip, (-v_s / d_s, -v_a / d_a), is applied if its magnitude is within
    mu N (the contact sticks); else mu N against the free slip. Applied at every node at
    once, with each node's own sensitivity (the coupling through the neighbours is
    left out), it cannot drive a slip past zero, which an explicit evaluation does as
    soon as h r_p^2 mu N / (J_node v) > 2. ``limit``: mu N [N] per node."""
    d_s, d_a = ca.DM(d_s), ca.DM(d_a)
    hold_s, hold_a = -v_s / d_s, -v_a / d_a
    stick = hold_s * hold_s + hold_a * hold_a <= limit * limit
    speed = ca.sqrt(v_s * v_s + v_a * v_a + 1e-30)
    f_s = ca.if_else(stick, hold_s, -limit * v_s / speed)
    f_a = ca.if_else(stick, hold_a, -limit * v_a / speed)
    return f_s, f_a


def contact_loads(wc: WallContacts, normal, ny, nz, f_s, f_a):
    """(f_y, f_z, torque, f_axial) on the nodes: -N n + F_s t, r_p F_s and F_a."""
    return (-normal * ny - f_s * nz, -normal * nz + f_s * ny, ca.DM(wc.radius) * f_s, f_a)
