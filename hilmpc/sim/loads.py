"""Constant loads of an operating point and the initial (pre-contact) state.

In coordinates relative to the reference motion r(t) (rig speed W on every angle, rate
of penetration on every axial position), the load vector is

    f0 = -C_abs r'  +  M a_g  -  WOB e_bit,u (constant WOB)  +  k_r s0 e_bit,u (rock)
         + T_motor e_rig,theta (constant-torque drive)  +  f_hole,

where C_abs are the dampers acting on absolute velocity (Rayleigh, mud drag, bearings),
a_g the buoyed gravity field (:func:`gravity_field`; b = 1 - rho_mud / rho_steel), s0
the rock-surface offset that makes the static contact force equal the target WOB, and
f_hole the loads of a curved hole on the lateral DOFs (:func:`hole_curvature_loads`:
its curvature forcing the string in, the static axial force pulling it to the centre of
the bend). In a curved hole the lateral dynamics are thus those about the hole's axis
with the static axial force of the rotating string (the geometric stiffness and the
pull of :func:`hilmpc.physics.fe.static_axial_force`): the axial force's dynamic part
does not move the string across the hole, nor the string's lateral motion its length.

``preload`` is the constant part of a port's input (a HIL interface force): it enters
the static initial state, K q0 = f0 + preload, but not f0, because the port supplies it
as an input at run time. A structure whose axial DOFs rest on the rock alone (the
specimen on the stand) has its contact force set by the loads, not by s0: there s0 puts
the static bit position at zero.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hilmpc.config.schema import Operation, PipeSection
from hilmpc.errors import InputError
from hilmpc.physics.contact import PrescribedWall, wall_contacts
from hilmpc.physics.fe import ROLLING_NAMES, FESystem, Parts, assemble
from hilmpc.physics.sections import buoyancy_factor, pipe_properties
from hilmpc.sim.wall_static import MAX_ITERATIONS, resting_normal_forces, wall_equilibrium
from hilmpc.well.geometry import HoleGeometry


@dataclass
class OperatingLoads:
    f0: np.ndarray  # physical free-DOF load vector
    r_dot_full: np.ndarray  # reference velocity on all mesh DOFs
    rock_offset: float  # s0 [m] (0 without rock contact)
    q0: np.ndarray  # physical initial displacement (static, pre-contact twist)
    rock_contact: bool = False  # unilateral contact spring at the bit
    preload: np.ndarray | None = None  # static port input, physical free DOFs
    wall: PrescribedWall | None = None  # a curved hole's wall without lateral DOFs


def reference_speed(op: Operation, name: str) -> float:
    """The reference motion's speed of a DOF: rig speed on angles ("theta") [rad/s], rate
    of penetration on axial positions ("u") [m/s], 0 otherwise."""
    return {"theta": op.rig_speed, "u": op.rate_of_penetration}.get(name, 0.0)


def reference_velocity(fe: FESystem, op: Operation) -> np.ndarray:
    """r' on all mesh DOFs (:func:`reference_speed` of each)."""
    return np.array([reference_speed(op, name) for _, name in fe.all_labels])


def buoyancy(fe: FESystem) -> float:
    """b = 1 - rho_mud / rho_steel."""
    return buoyancy_factor(fe.model)


def gravity_field(fe: FESystem) -> np.ndarray:
    """The buoyed gravity acceleration on every mesh DOF [m/s^2]: b g t_z along the
    hole (u), b g (e_down . e1, e_down . e2) across it (y, z; in a straight hole of
    inclination i: 0 and -b g sin(i), towards the low side), 0 elsewhere, with the hole's
    axis at each node (:mod:`hilmpc.well.geometry`); the gravity load is M a
    (consistent nodal forces and moments)."""
    g = buoyancy(fe) * fe.model.gravity
    geo = fe.geometry
    per = {"u": geo.node_tz, "y": geo.node_gravity[:, 0], "z": geo.node_gravity[:, 1]}
    return np.array([g * per[nm][node] if nm in per else 0.0 for node, nm in fe.all_labels])


def hole_curvature_loads(fe: FESystem, node_force: np.ndarray,
                         geometry: HoleGeometry | None = None) -> np.ndarray:
    """The lateral loads of a curved hole on ``fe``'s free DOFs (zero in a straight one):
    the hole's curvature forcing the straight string into it, by the bending energy
    1/2 EI int (kappa + v'')^2 ds per element (kappa at its middle) the nodal moments
    EI kappa (+ at the upper node, - at the lower) on the tilts; and the axial force
    ``node_force`` [N, tension positive, per mesh node] pulling the string to the centre
    of the bend, F kappa (at the node) times the node's tributary length, on y and z
    (:mod:`hilmpc.well.geometry` for the frame; ``geometry``: another hole than
    ``fe``'s own)."""
    f = np.zeros(fe.n)
    geo = geometry or fe.geometry
    if geo is None or not geo.curved or "lateral" not in fe.dofs:
        return f
    model, mesh = fe.model, fe.mesh
    trib = np.zeros(len(mesh.x))
    for k, el in enumerate(mesh.elements):
        trib[[el.node, el.node + 1]] += 0.5 * el.length
        sec = model.sections[el.section]
        if not isinstance(sec, PipeSection):
            continue  # a spring section: no curvature moment
        ei = pipe_properties(sec, model).bending_stiffness
        for plane, tilt in ((0, "ty"), (1, "tz")):
            for node, sign in ((el.node, 1.0), (el.node + 1, -1.0)):
                i = fe.index(node, tilt)
                if i is not None:
                    f[i] += sign * ei * geo.mid_curvature[k, plane]
    for node in range(len(mesh.x)):
        for plane, name in ((0, "y"), (1, "z")):
            i = fe.index(node, name)
            if i is not None:
                f[i] += trib[node] * node_force[node] * geo.node_curvature[node, plane]
    return f


def node_axial_force(fe: FESystem) -> np.ndarray:
    """The axial force behind ``fe``'s geometric stiffness at its nodes [N]: each
    element's middle value, averaged over a node's two elements (its one at the ends)."""
    el = fe.axial_force
    if el is None or not len(el):
        return np.zeros(len(fe.mesh.x))
    padded = np.concatenate([[el[0]], el, [el[-1]]])
    return 0.5 * (padded[:-1] + padded[1:])


def operating_loads(fe: FESystem, op: Operation, preload: np.ndarray | None = None,
                    lateral_start: np.ndarray | None = None,
                    wall_tolerance: float = 1e-8,
                    wall_iterations: int = MAX_ITERATIONS,
                    wall: PrescribedWall | None | str = "own") -> OperatingLoads:
    """Loads and static initial state of ``fe`` at ``op`` (see the module docstring).
    ``lateral_start``: a state whose lateral entries start the search of the static state
    against the wall where ``fe``'s stiffness is singular (a specimen on the stand, held
    laterally at the bit only: :func:`hilmpc.hil.cosim.specimen_static_start`);
    ``wall_tolerance``, ``wall_iterations``: that search's tolerance (relative to the
    largest load) and its most Newton steps; ``wall``: the static wall of a string
    without lateral DOFs in a curved hole, ``"own"`` (:func:`static_wall` of ``fe``) or
    one given (the HIL's virtual string: the whole string's above the cut)."""
    sel = fe.selection
    r_dot = reference_velocity(fe, op)
    c_abs = fe.full_components["string"].C + fe.full_components["bha"].C
    f0 = -(sel @ (c_abs @ r_dot))
    bit = fe.index(fe.mesh.bit_node, "u")
    m_full = fe.full_components["string"].M + fe.full_components["bha"].M
    f0 = f0 + sel @ (m_full @ gravity_field(fe)) + hole_curvature_loads(fe, node_axial_force(fe))
    top = fe.index(0, "theta")
    if fe.model.top_drive.kind == "constant_torque" and top is not None:
        f0[top] += fe.model.top_drive.torque
    rock = fe.components["reference"].K[bit, bit] if bit is not None else 0.0
    s0 = 0.0
    extra = np.zeros(fe.n) if preload is None else np.asarray(preload, float)
    if bit is not None and rock > 0:
        # contact force k_r (u_bit - s0) must equal WOB at static equilibrium
        ax = [i for i, (_, nm) in enumerate(fe.labels) if nm == "u"]
        lu = spla.splu(fe.K[ax][:, ax].tocsc())
        ib = ax.index(bit)
        a = lu.solve((f0 + extra)[ax])[ib]
        e = np.zeros(len(ax))
        e[ib] = rock
        b = lu.solve(e)[ib]
        # resting on the rock alone (b = 1): s0 only moves the origin
        s0 = -a if abs(b - 1.0) < 1e-9 else (op.weight_on_bit / rock - a) / (b - 1.0)
        f0[bit] += rock * s0
    elif bit is not None:
        f0[bit] -= op.weight_on_bit
    q0 = _static_state(fe, f0 + extra, lateral_start, wall_tolerance, wall_iterations)
    return OperatingLoads(f0=f0, r_dot_full=r_dot, rock_offset=s0, q0=q0,
                          rock_contact=bool(bit is not None and rock > 0),
                          preload=None if preload is None else extra,
                          wall=static_wall(fe, op) if wall == "own" else wall)


def static_wall(fe: FESystem, op: Operation) -> PrescribedWall | None:
    """The wall of a string without lateral DOFs in a curved hole (None with lateral
    DOFs, or in a straight hole, where the string hangs free of the wall): the normal
    forces of the same string's lateral static state in the hole at ``op`` (its own
    mesh, :func:`operating_loads` of the lateral DOFs alone: the axial force behind
    ``fe``, the rotating string's static one at its WOB, gravity, the hole's curvature,
    the wall's springs) at every node that touches. The torsional and axial dynamics then
    slide or stick on those forces: the lateral motion is left out (but for the rolling
    plane, :func:`with_rolling_plane`), which holds while the string stays where it lies
    (the wall's contact frequency, 66 Hz for 5" pipe at the defaults, far above the
    stick-slip's)."""
    lateral = _lateral_static(fe, op)
    return None if lateral is None else lateral[2]


def _lateral_static(fe: FESystem, op: Operation):
    """(the lateral FE of ``fe``'s string, its static state q against the wall, the
    wall :func:`static_wall`) or None (see there)."""
    if "lateral" in fe.dofs or fe.geometry is None or not fe.geometry.curved:
        return None
    mesh = fe.mesh
    lateral = assemble(fe.model, ("lateral",), max(el.length for el in mesh.elements),
                       top="drive", bottom="free", axial_force=fe.axial_force)
    if not np.array_equal(lateral.mesh.x, mesh.x):
        raise ValueError("the lateral static state's mesh is not the string's")
    # (to 1e-6 of the load in at most 2000 Newton steps, as the stiff string: a long
    # string's state stalls near 1e-8 in rounding, the virtual string's above the cut
    # among them; 20 m elements need more than 100 steps)
    q = operating_loads(lateral, op, wall_tolerance=1e-6, wall_iterations=2000).q0
    wc = wall_contacts(lateral)
    normal = resting_normal_forces(lateral, q, wc)
    touch = normal > 0
    if not touch.any():
        return None
    return lateral, q, PrescribedWall(nodes=wc.nodes[touch], radius=wc.radius[touch],
                                      normal=normal[touch], friction=wc.friction[touch],
                                      clearance=wc.clearance[touch])


def with_rolling_plane(fe: FESystem, op: Operation) -> FESystem:
    """``fe`` with its rolling plane (family ``rolling``, :mod:`hilmpc.physics.fe`) in
    the hole's wall at ``op``: the lateral FE of the string (both planes, its supports,
    masses and damping) projected onto the wall's tangent at every node,
    (y, z) = e s and (ty, tz) = e ts with e = (-n_z, n_y) and n the direction of the
    node's lateral static displacement (:func:`static_wall`: on the high side of a build,
    the low side of a hold; where it turns, the rolls of its two sides are coupled with
    the turn), and the pendulum spring N / c [N/m] on s at each wall node, a spring to
    the ground (component ``reference``). ``fe`` itself without the family or a wall."""
    if "rolling" not in fe.dofs:
        return fe
    static = _lateral_static(fe, op)
    if static is None:
        return fe
    if fe.model.damping.modal_ratio > 0:
        raise InputError(None, "simulation.dofs", "the rolling plane takes Rayleigh "
                         "damping only (model.damping.modal_ratio = 0)")
    lateral, q, wall = static
    index = {lab: i for i, lab in enumerate(fe.all_labels)}
    # the tangent at every node, from its static displacement (a node at the axis: y)
    tangent = np.tile([1.0, 0.0], (len(fe.mesh.x), 1))
    for node in range(len(fe.mesh.x)):
        iy, iz = lateral.index(node, "y"), lateral.index(node, "z")
        if iy is not None and iz is not None and np.hypot(q[iy], q[iz]) > 1e-9:
            r = np.hypot(q[iy], q[iz])
            tangent[node] = (-q[iz] / r, q[iy] / r)
    rows, cols, vals = [], [], []
    for i, (node, name) in enumerate(lateral.all_labels):
        rows.append(i)
        cols.append(index[(node, ROLLING_NAMES[name])])
        vals.append(tangent[node, 0 if name in ("y", "ty") else 1])
    P = sp.csr_matrix((vals, (rows, cols)), shape=(len(lateral.all_labels), len(index)))
    rolling = fe.family_mask("rolling", full=True).astype(float)
    keep = sp.diags(1.0 - rolling)
    k = np.zeros(len(fe.all_labels))
    np.add.at(k, [index[(int(node), "s")] for node in wall.nodes], wall.pendulum_stiffness)

    def projected(key: str, which: str) -> sp.csr_matrix:
        A = keep @ getattr(fe.full_components[key], which) @ keep \
            + P.T @ getattr(lateral.full_components[key], which) @ P
        if key == "reference" and which == "K":
            A = A + sp.diags(k)
        return A.tocsr()

    full = {key: Parts(*(projected(key, w) for w in ("M", "C", "K")))
            for key in fe.full_components}
    sel = fe.selection
    free = {key: Parts(*((sel @ getattr(p, w) @ sel.T).tocsr() for w in ("M", "C", "K")))
            for key, p in full.items()}
    total = {w: sum(getattr(p, w) for p in free.values()).tocsr() for w in ("M", "C", "K")}
    return replace(fe, M=total["M"], C=total["C"], K=total["K"], components=free,
                   full_components=full)


def solve_static(K: sp.spmatrix, f: np.ndarray) -> np.ndarray | None:
    """q with K q = f, or None if K is singular (e.g. a free rigid-body rotation)."""
    try:
        q = spla.splu(sp.csc_matrix(K)).solve(f)
    except RuntimeError:
        return None
    scale = max(float(np.abs(f).max()), 1e-300)
    if not np.all(np.isfinite(q)) or np.abs(K @ q - f).max() > 1e-8 * scale:
        return None
    return q


def _static_state(fe: FESystem, f0: np.ndarray, lateral_start: np.ndarray | None = None,
                  tolerance: float = 1e-8, iterations: int = MAX_ITERATIONS) -> np.ndarray:
    """Static solution K q = f0 (steady off-bottom state), against the borehole wall where
    that passes it (:func:`hilmpc.sim.wall_static.wall_equilibrium`); axial only if K is
    singular, and the lateral DOFs against the wall from ``lateral_start`` if given."""
    q = solve_static(fe.K, f0)
    wc = wall_contacts(fe)
    if q is not None:
        return q if wc is None else wall_equilibrium(fe.K, f0, q, fe.labels, wc, tolerance,
                                                     max_iterations=iterations)
    q = _axial_static(fe, f0)
    if wc is not None and lateral_start is not None:
        q = wall_equilibrium(fe.K, f0, q, fe.labels, wc, tolerance, start=lateral_start,
                             max_iterations=iterations)
    return q


def _axial_static(fe: FESystem, f0: np.ndarray) -> np.ndarray:
    """The axial DOFs' static state alone (the others zero), where the whole K is
    singular."""
    q = np.zeros(fe.n)
    ax = [i for i, (_, nm) in enumerate(fe.labels) if nm == "u"]
    if ax:
        q_ax = solve_static(fe.K[ax][:, ax], f0[ax])
        if q_ax is not None:
            q[ax] = q_ax
    return q
