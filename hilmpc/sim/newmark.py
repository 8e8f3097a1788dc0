"""One time step of the drill string with exact sticking at the bit, as a CasADi function.

Integrator: trapezoidal rule on (q, v) with boundary forces as impulses (see
:mod:`hilmpc.sim.linear_step`):

    S v+ = (M - h/2 C - h^2/4 K) v - h K q + h (f0 + F),   q+ = q + h/2 (v + v+),
    S = M + h/2 C + h^2/4 K.

Why this scheme (measured by ``benchmarks/bench_simulation.py``): it is A-stable, so
the step is set by the accuracy of the stick-slip features and not by the mesh: at
h = 1 ms the stick-slip period is within 0.1 % of h = 0.25 ms. The highest mode of M0 at
5 m elements is 570 Hz, so an explicit central-difference scheme would need h < 0.56 ms
here, and that limit shrinks with the element length (as h_el for bars, as h_el^2 for the
beams of the lateral DOFs); the rock contact spring stiffens it further. The implicit
scheme also gives the exact linear sensitivity of the bit speed to the bit torque that
the set-valued friction below needs. S is constant, so it is factorised once.

Non-smooth bit (set-valued friction, implicit): the linear step is taken without the bit
torque, giving the "free" bit speed w_f; the bit torque T enters the end-of-step speed
linearly, w+ = w_f + d T with d = h e^T S^-1 e > 0. The torque that holds the bit
still, T_s = -w_f / d, is applied if |T_s| <= WOB R mu_s: the bit then stands exactly
still (Karnopp-type sticking, no velocity band). Otherwise the bit slips and the friction
is evaluated at the end-of-step speed, w+ = w_f - sign(w_f) d WOB R mu(|w+|) (backward
Euler in the friction). For a falling law the map w -> w_f - d T(w) is increasing, so
fixed-point iteration from w_f decreases monotonically to the largest root, the slipping
branch, whatever the steepness of the law: an explicit evaluation at the start-of-step
speed is unstable once d |dT/dw| > 2 and makes the bit chatter at breakaway.
Unilateral rock contact (axial WOB) is handled the same way: a tensile contact force is
cancelled by a consistent correction (the bit lifts off).

Within a step the boundary forces (wall contact and its friction, ports and their speed
constraints, the bit) are kept pending on the free step
(:class:`hilmpc.sim.linear_step.PendingState`): in modal coordinates each part reads the
state through the numbers s D(r) and the state is formed once at the end, one column per
loaded DOF; in physical ones (M0) it is formed when read. A DOF loaded by several parts
(a contact node's normal force and friction, a port) so costs one column, not one per
part; the outputs equal those of a step that forms the state after every part to
rounding (``tests/test_pending.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
import scipy.sparse as sp

from hilmpc.config.schema import Formation, Operation, Simulation
from hilmpc.errors import InputError
from hilmpc.physics.bitrock import BitRockLaw
from hilmpc.physics.contact import (
    PrescribedWall,
    WallContacts,
    contact_loads,
    friction_forces,
    normal_forces,
    slip_velocity,
    wall_contacts,
)
from hilmpc.physics.structure import StructuralModel
from hilmpc.sim.linear_step import (
    DenseTransition,
    PendingState,
    SparseTrapezoid,
    dot_rows,
    dropped,
)
from hilmpc.sim.loads import OperatingLoads, gravity_field, reference_speed, solve_static
from hilmpc.sim.wall_static import passes_wall

FRICTION_ITERATIONS = 12  # contraction d |dT/dw| < 0.5 on the reference: error < 1e-4

SIGNALS = ("omega_rig", "omega_cut", "omega_bit", "torque_bit", "torque_cut", "wob",
           "stick", "u_bit", "v_bit")
AXIAL_SIGNALS = ("force_cut", "v_cut")  # added when the structure has axial DOFs
# added when the hook holds the axial DOF at the rig: the hook load [N], the force with
# which the hook carries the string (:func:`support_rows`)
HOOK_SIGNALS = ("hook_load",)
# added when a constant-speed drive holds the rig's angle: the surface torque [N*m] with
# which it turns the string (:func:`support_rows`)
DRIVE_SIGNALS = ("torque_rig",)
# added on a formation: bit depth [m] and the bending moment of the face pressure [N*m]
FORMATION_SIGNALS = ("depth", "moment_bit_y", "moment_bit_z")
# added with lateral DOFs: displacement at the cut [m], largest wall contact force [N], the
# number of nodes in contact, the lateral force through the cut [N] (momentum balance of
# the part above, as for torque and axial force; wall contact at the cut node itself is
# not in it), the lateral speeds at the cut [m/s], the bending moments through the cut
# [N*m] (conjugate to the slopes ty = dy/dx, tz = dz/dx) and the slope rates [rad/s]
LATERAL_SIGNALS = ("y_cut", "z_cut", "contact_force_max", "contact_nodes", "force_cut_y",
                   "force_cut_z", "vy_cut", "vz_cut", "moment_cut_y", "moment_cut_z",
                   "wy_cut", "wz_cut")


@dataclass(frozen=True)
class Port:
    """An interface DOF with an external input each step.

    ``torque``: the input is a torque [N*m] (on an axial DOF ``name = "u"`` or a lateral
    one, ``"y"``/``"z"``: a force [N])
    applied at the DOF (held over the step), the output is the DOF's absolute speed at
    the end of the step. ``speed``: the input is the absolute speed [rad/s or m/s] the DOF
    must have at the end of the step (a kinematic constraint, solved exactly), the output
    is the constraint torque (force) applied to the structure there. Both are the two
    causalities of a HIL interface.
    """

    point: str  # rig, cut or bit
    kind: str  # "torque" or "speed"
    name: str = "theta"  # "theta" (torsional) or "u" (axial)

    @property
    def output_name(self) -> str:
        if self.name == "u":
            return f"port_{self.point}_" + ("axial_speed" if self.kind == "torque" else "force")
        if self.name in ("y", "z"):
            return f"port_{self.point}_lateral_" + \
                ("speed" if self.kind == "torque" else "force") + f"_{self.name}"
        if self.name in ("ty", "tz"):
            return f"port_{self.point}_tilt_" + \
                ("rate" if self.kind == "torque" else "moment") + f"_{self.name[1]}"
        return f"port_{self.point}_" + ("speed" if self.kind == "torque" else "torque")


@dataclass
class StepFunction:
    fn: ca.Function  # (x[, u]) -> (x+, y)
    n: int  # generalised coordinates
    x0: np.ndarray
    q_rows: np.ndarray  # reads the generalised displacements q from the state
    signals: tuple[str, ...] = SIGNALS
    ports: tuple[Port, ...] = ()
    linear: object = None  # the linear part (rows(), delta()) for observers
    loads: OperatingLoads | None = None  # the loads it was built with
    model: StructuralModel | None = None  # the structure it steps
    # the linear part's force rows at the bit (bit_theta, bit_u, bit_ty, bit_tz) and the
    # cut (cut_y, cut_z): the index k of linear.delta(k)
    force_index: dict = field(default_factory=dict)
    # the last n_roll states: the spin each wall node has taken up by rolling (a curved
    # hole's static wall, :func:`_rolling_wall_friction`) [rad]
    n_roll: int = 0

    def read_row(self, model: StructuralModel, point: str, what: str,
                 name: str = "theta") -> np.ndarray:
        """Row on the state that reads q ("q") or v ("v") of a physical DOF."""
        row = model.row(point, name)
        out = np.zeros(self.nx)
        if row is not None:
            out[:self.linear.nxi] = self.linear.rows(row, what)
        return out

    @property
    def nx(self) -> int:
        return int(self.x0.size)


def substepped(step: StepFunction, substeps: int, op: Operation) -> StepFunction:
    """``substeps`` steps of ``step`` (built at T / substeps) as one step of T with the same
    inputs and outputs: a speed port's target ramps linearly over the substeps from the
    port's speed at the start to the input (the speed the DOF must have at the end), a
    torque port's input is held; the outputs are the last substep's. A port-driven string
    whose cut is fed a speed once per period then moves as the continuous one does
    between the samples (measured on hil_axial_phases, the combined rock at 20 ms,
    interface force J2 (dynamic) 5.3 % with one step of T_c, 4.4 % with four)."""
    if substeps == 1:
        return step
    x = ca.SX.sym("x", step.nx)
    u = ca.SX.sym("u", len(step.ports))
    start = ca.vertcat(*[
        reference_speed(op, p.name) + ca.mtimes(
            ca.DM(step.read_row(step.model, p.point, "v", p.name)).T, x)
        if p.kind == "speed" else u[i] for i, p in enumerate(step.ports)])
    xi, y = x, None
    for i in range(substeps):
        xi, y = step.fn(xi, start + (i + 1) / substeps * (u - start))
    fn = ca.Function(step.fn.name(), [x, u], [xi, y], ["x", "u"], ["x_next", "y"])
    return replace(step, fn=fn)


# The wall's friction at every contact node at once, each node stopping its own slip with
# its own sensitivity, leaves part of the slip through the neighbours' forces (up to 0.2
# of it per pass for 5 m elements at 1 ms, 0.9 in the axial direction): a string lying on
# the wall along many nodes then creeps under a torque the wall holds (a 300 m pipe in a
# 45 deg hole at 0.8 of the wall's torque: its bottom 0.229 rad after 10 s and creeping,
# against 0.116 at rest). Passes that recompute each node's stop with the others' forces
# in the slip (projected Jacobi) bring it to rest at 0.126 (creeping), 0.118, 0.116 rad
# after 1, 2 and 4 passes (the chain that rolls and slides: 0.1155 rad,
# tests/test_curved_hole.py). A contact set whose coupling bound stays below
# WALL_COUPLING takes none (M1's contact nodes 100 m apart are coupled 0.11-0.16 through
# its modes, a specimen's BHA on 0.5 m elements 0.5).
WALL_FRICTION_PASSES = Simulation.model_fields["wall_friction_passes"].default
WALL_COUPLING = 0.01


def build_step(model: StructuralModel, loads: OperatingLoads, op: Operation,
               dt: float, linear: str = "auto", ports: tuple[Port, ...] = (),
               bit_friction: bool = True, formation: Formation | None = None,
               rock_input: bool = False,
               wall_passes: int = WALL_FRICTION_PASSES) -> StepFunction:
    """The trapezoid + set-valued friction step of ``model`` at the operating point ``op``.

    ``linear``: ``sparse`` (sparse trapezoid on (q, v), for M0), ``dense`` (diagonalised
    transition map, for M1) or ``auto`` (dense for M1 and below 200 coordinates). ``ports`` add
    inputs ``u`` (one per port) and outputs (see :class:`Port`); ``bit_friction=False``
    leaves the bit end free (a virtual string whose lower end is the cut). On a
    ``formation`` the state gains the reference depth z_ref = start + ROP t (the bit's
    depth is z_ref + u_bit) and the bit torque follows the rocks in contact.
    ``rock_input``: the bit law's parameters are a run-time input ``rock`` =
    (mu_s, mu_c, decay, T_meas, use_meas) (:data:`ROCK_INPUTS`; the law's shape and its
    reference speed stay the bit's): with use_meas = 1 the bit carries the torque T_meas
    [N*m, the rock's reaction, as the signal ``torque_bit``] in place of the law.
    ``wall_passes``: the wall friction's coupled passes (``simulation.wall_friction_passes``,
    :data:`WALL_FRICTION_PASSES`).
    """
    fe = model.fe
    bit = fe.model.bit
    f0 = model.project_force(loads.f0)
    e_t, e_u = model.row("bit", "theta"), model.row("bit", "u")
    if bit_friction and e_t is None:
        raise ValueError("the bit must have a free torsional DOF")
    port_rows = []
    for p in ports:
        row = model.row(p.point, p.name)
        if row is None:
            raise ValueError(f"port {p.point}.{p.name} is a constrained DOF")
        port_rows.append(row)
    wc = wall_contacts(fe, model.contact_nodes)
    e_my, e_mz = (model.row("bit", "ty"), model.row("bit", "tz")) if wc is not None \
        else (None, None)
    forces = [r for r in (e_t, e_u) if r is not None]
    force_index = {name: k for k, name in enumerate(
        [n for n, r in (("bit_theta", e_t), ("bit_u", e_u)) if r is not None])}
    moment_ks = []  # (force index, component) of the bit's bending moment
    for which, r in enumerate((e_my, e_mz)):
        if r is not None:  # also without a formation: an observer's disturbance input
            force_index[("bit_ty", "bit_tz")[which]] = len(forces)
            if formation is not None:
                moment_ks.append((len(forces), which))
            forces.append(r)
    if wc is not None and fe.mesh.cut_node > 0:  # disturbance inputs: lateral loads at the cut
        for name in ("y", "z"):
            r = model.row("cut", name)
            if r is not None:
                force_index[f"cut_{name}"] = len(forces)
                forces.append(r)
    forces += port_rows
    k_t = 0 if e_t is not None else None
    k_u = (1 if e_t is not None else 0) if e_u is not None else None
    k_ports = list(range(len(forces) - len(ports), len(forces)))
    if linear == "auto":
        # modal damping makes C dense: the diagonalised map steps it in O(n)
        linear = "dense" if model.n < 200 or model.name == "m1" \
            or fe.model.damping.modal_ratio > 0 else "sparse"
    lin = (DenseTransition if linear == "dense" else SparseTrapezoid)(
        model.M, model.C, model.K, f0, dt, forces)

    n_depth = 1 if formation is not None else 0
    wall = None
    # the pipe rolls in its own plane (its friction grouped onto M1's contact nodes there)
    plane = wc is None and loads.wall is not None and "rolling" in fe.dofs
    if wc is None and loads.wall is not None:  # a curved hole's wall without lateral DOFs
        wall = loads.wall if model.contact_nodes is None or plane else \
            loads.wall.lumped(model.contact_nodes, fe.mesh.x)
    n_roll = 0 if wall is None or plane else len(wall.nodes)
    x_all = ca.SX.sym("x", lin.nxi + n_depth + n_roll)
    xi = x_all[:lin.nxi]
    roll = x_all[lin.nxi + n_depth:]
    u = ca.SX.sym("u", len(ports))
    W = op.rig_speed
    contact = _wall_normal(model, lin, wc, xi, dt, wall_passes) if wc is not None else None
    # the state after the free step, its forces pending until the step's end (one column
    # per loaded DOF, see PendingState)
    state = PendingState.after_free_step(lin, xi)
    if contact is not None:
        state = state.plus(*contact.forces)

    def read(row: np.ndarray | None, what: str, s):
        if row is None:
            return ca.SX(0)
        return dot_rows(dropped(lin.rows(row, what)), s)[0]

    # --- interface ports: applied torques, then exact speed constraints
    speed_ports = [i for i, p in enumerate(ports) if p.kind == "speed"]
    for i, p in enumerate(ports):
        if p.kind == "torque":
            state = state.plus(port_rows[i][:, None], u[i])
        elif p.kind != "speed":
            raise ValueError(f"unknown port kind {p.kind!r}")
    Rc = np.array([lin.rows(port_rows[i], "v") for i in speed_ports]).reshape(-1, lin.nxi)
    Dc = np.column_stack([lin.delta(k_ports[i]) for i in speed_ports]) if speed_ports \
        else np.zeros((lin.nxi, 0))
    Sc_inv = np.linalg.inv(Rc @ Dc) if speed_ports else np.zeros((0, 0))
    Fc = np.column_stack([port_rows[i] for i in speed_ports]) if speed_ports \
        else np.zeros((model.n, 0))
    lam = ca.SX.zeros(len(speed_ports))
    target = ca.vertcat(*[u[i] - reference_speed(op, ports[i].name) for i in speed_ports])

    def constrain(s_, lam_):
        """The state projected onto the speed constraints, and their torques summed."""
        if not speed_ports:
            return s_, lam_
        dlam = ca.mtimes(ca.DM(Sc_inv), target - s_.read_rows(Rc))
        return s_.plus(Fc, dlam), lam_ + dlam

    state, lam = constrain(state, lam)
    # --- the wall's friction, implicit in the slip of the free step with the ports'
    # inputs in it (the torque applied at a port, the speed held there), the constraints
    # then kept again: a port next to a node that sticks on the wall (the virtual
    # string's cut in a curved hole) no longer drives it past its stick
    if contact is not None:
        state, lam = constrain(state.plus(*_wall_friction(contact, wc, state, op)), lam)
    elif plane:
        friction = _rolling_plane_friction(model, lin, wall, state, op, wall_passes)
        state, lam = constrain(state.plus(*friction), lam)
    elif wall is not None:
        friction, rolled = _rolling_wall_friction(model, lin, wall, state, roll, op, dt)
        state, lam = constrain(state.plus(*friction), lam)

    def effective(k: int) -> tuple[np.ndarray, np.ndarray]:
        """Delta of force k with the speed constraints kept, and the constraint-torque
        change per unit force k (Schur complement)."""
        d = lin.delta(k)
        if not speed_ports:
            return d, np.zeros(0)
        g = -Sc_inv @ (Rc @ d)
        return d + Dc @ g, g

    def apply(s, lam_, force, k: int):
        """Force k on the pending state s, the speed constraints kept (their torques'
        change g per unit force k, :func:`effective`)."""
        s = s.plus(lin.force_rows[k][:, None], force)
        if not speed_ports:
            return s, lam_
        g = ca.DM(effective(k)[1]) * force
        return s.plus(Fc, g), lam_ + g

    def sensitivity(row: np.ndarray, what: str, k: int) -> float:
        return float(lin.rows(row, what) @ effective(k)[0])

    # --- weight on bit: constant, or unilateral rock contact
    f_static = f0 if loads.preload is None else f0 + model.project_force(loads.preload)
    if plane:  # turning, every pipe has rolled up to where it slides: mu N on s
        f_static = f_static + model.project_force(_sliding_on_the_wall(fe, wall, W))
    x0 = lin.initial(static_state(model, f_static, loads.q0))
    if loads.rock_contact and k_u is not None:
        k_r, c_r = bit.rock_stiffness, bit.rock_damping
        surface_q, surface_v = ca.SX(0), ca.SX(0)  # surface motion beyond s0
        if bit.cutting == "rotation" and e_t is not None and W != 0:
            # the surface follows the bit's rotation: its spring and damper, in the
            # linear part as k_r u + c_r u', get the force of the moved surface added.
            # The step's rotation is not known before the friction that needs the WOB:
            # the mid-step angle is extrapolated from the start, theta + h omega / 2
            # (exact while the bit sticks; a one-step lag biases the WOB by k_r ROP h/2)
            kappa = op.rate_of_penetration / W  # depth of cut per radian [m/rad]
            theta0 = float(lin.rows(e_t, "q") @ x0)
            omega_old = read(e_t, "v", xi)
            surface_q = kappa * (read(e_t, "q", xi) + 0.5 * dt * omega_old - theta0)
            surface_v = kappa * omega_old
            state, lam = apply(state, lam, k_r * surface_q + c_r * surface_v, k_u)
        # the contact force as the trapezoid applies it: spring and damper at the step
        # average of the bit's position and speed
        contact = (k_r * (0.5 * (read(e_u, "q", xi) + read(e_u, "q", state))
                          - loads.rock_offset - surface_q)
                   + c_r * (0.5 * (read(e_u, "v", xi) + read(e_u, "v", state)) - surface_v))
        gain = 0.5 * (k_r * sensitivity(e_u, "q", k_u) + c_r * sensitivity(e_u, "v", k_u))
        correction = ca.if_else(contact < 0, contact / (1.0 - gain), 0.0)
        state, lam = apply(state, lam, correction, k_u)
        wob = ca.fmax(contact, 0.0)
    else:
        wob = ca.SX(op.weight_on_bit)

    # --- bit torque: stick if the holding torque is within the static limit, else
    # implicit slip friction on the slipping branch (monotone fixed-point iteration)
    rock = ca.SX.sym("rock", len(ROCK_INPUTS)) if rock_input else None
    friction = None if rock is None else _SymbolicFriction(
        rock[0], rock[1], rock[2], bit.friction.reference_speed)
    law = BitRockLaw(bit, op, formation, friction)
    depth = 0.0
    if formation is not None:  # the bit's depth: reference plus its axial motion since t = 0
        u0 = float(lin.rows(e_u, "q") @ x0) if e_u is not None else 0.0
        depth = x_all[lin.nxi] + read(e_u, "q", xi) - u0

    if bit_friction:
        w_free = W + read(e_t, "v", state)
        d = sensitivity(e_t, "v", k_t)
        t_stop = -w_free / d
        stick_now = ca.fabs(t_stop) <= law.torque_magnitude(0.0, wob, depth)
        speed_free = ca.fabs(w_free)
        slip_speed = speed_free
        for _ in range(FRICTION_ITERATIONS):
            slip_speed = ca.fmax(
                speed_free - d * law.torque_magnitude(slip_speed, wob, depth), 0.0)
        t_bit = ca.if_else(stick_now, t_stop,
                           -ca.sign(w_free) * law.torque_magnitude(slip_speed, wob, depth))
        stick = ca.if_else(stick_now, 1.0, 0.0)
        if rock is not None:  # the measured torque in place of the law
            t_bit = ca.if_else(rock[4] > 0.5, -rock[3], t_bit)
            stick = ca.if_else(rock[4] > 0.5, 0.0, stick)
        state, lam = apply(state, lam, t_bit, k_t)
    else:
        t_bit, stick = ca.SX(0), ca.SX(0)

    # --- outputs
    def abs_speed(point: str) -> ca.SX:
        return W + read(model.row(point, "theta"), "v", state)

    torque_cut = _interface_effort(model, loads, lin, xi, state, "theta")
    y = [abs_speed("rig"), abs_speed("cut"), abs_speed("bit"), -t_bit, torque_cut, wob,
         stick, read(e_u, "q", state), read(e_u, "v", state)]
    names = list(SIGNALS)
    if "axial" in fe.dofs:
        y += [_interface_effort(model, loads, lin, xi, state, "u"),
              reference_speed(op, "u") + read(model.row("cut", "u"), "v", state)]
        names += list(AXIAL_SIGNALS)
    hook = support_rows(model, loads, "u")
    if hook is not None:
        y.append(_momentum_balance(lin, hook, xi, state))
        names += list(HOOK_SIGNALS)
    drive = support_rows(model, loads, "theta")
    if drive is not None:
        y.append(-_momentum_balance(lin, drive, xi, state))
        names += list(DRIVE_SIGNALS)
    if wc is not None:
        y += [read(model.row("cut", "y"), "q", state), read(model.row("cut", "z"), "q", state),
              ca.mmax(contact.normal), ca.sum1(ca.if_else(contact.normal > 0, 1.0, 0.0)),
              _interface_effort(model, loads, lin, xi, state, "y"),
              _interface_effort(model, loads, lin, xi, state, "z"),
              read(model.row("cut", "y"), "v", state), read(model.row("cut", "z"), "v", state),
              _interface_effort(model, loads, lin, xi, state, "ty"),
              _interface_effort(model, loads, lin, xi, state, "tz"),
              read(model.row("cut", "ty"), "v", state),
              read(model.row("cut", "tz"), "v", state)]
        names += list(LATERAL_SIGNALS)
    if formation is not None:
        moments = law.bending_moment(wob, depth)
        for k_m, which in moment_ks:
            state, lam = apply(state, lam, moments[which], k_m)
        y += [depth, *moments]
        names += list(FORMATION_SIGNALS)
    for i, p in enumerate(ports):
        if p.kind == "torque":
            y.append(reference_speed(op, p.name) + read(port_rows[i], "v", state))
        else:
            y.append(lam[speed_ports.index(i)])
        names.append(p.output_name)
    state = state.value()  # every force of the step applied, one column per DOF
    roll_next = rolled(state) if n_roll else None
    if formation is not None:  # the reference depth advances at the ROP
        state = ca.vertcat(state, x_all[lin.nxi] + dt * op.rate_of_penetration)
        x0 = np.append(x0, formation.start_depth)
    if n_roll:  # turning, every pipe has rolled up to where it slides
        state = ca.vertcat(state, roll_next)
        x0 = np.append(x0, np.sign(op.rig_speed) * wall.roll_limit)
    inputs, in_names = ([x_all, u], ["x", "u"]) if ports else ([x_all], ["x"])
    if rock is not None:
        inputs, in_names = inputs + [rock], in_names + ["rock"]
    fn = ca.Function("drillstring_step", inputs, [state, ca.vertcat(*y)], in_names,
                     ["x_next", "y"])
    q_rows = np.pad(_q_reader(lin, model.n), ((0, 0), (0, n_depth + n_roll)))
    return StepFunction(fn=fn, n=model.n, x0=x0, q_rows=q_rows,
                        signals=tuple(names), ports=tuple(ports), linear=lin, loads=loads,
                        force_index=force_index, model=model, n_roll=n_roll)


# the run-time rock input of a step built with ``rock_input`` (see :func:`build_step`)
ROCK_INPUTS = ("static_friction", "kinetic_friction", "decay", "torque_meas", "use_meas")


@dataclass
class _SymbolicFriction:
    """A falling-friction law with run-time (symbolic) parameters."""

    static_friction: ca.SX
    kinetic_friction: ca.SX
    decay: ca.SX
    reference_speed: float


@dataclass
class _Contact:
    """The wall contact of one step: normal forces from the start of the step, and what
    the friction after the free step needs."""

    forces: tuple  # (F, f) of the normal forces, for the linear step's free part
    normal: ca.SX  # normal force per contact node [N]
    direction: tuple  # (n_y, n_z) per node
    readers: dict  # name -> (rows on the generalised coordinates, reader of v on the state)
    sensitivity: tuple  # (d_s, d_a): slip speed change per newton at each node
    passes: int  # coupled passes of the friction (:func:`_wall_friction`)


def _wall_normal(model: StructuralModel, lin, wc: WallContacts, xi: ca.SX,
                 dt: float, passes: int) -> _Contact:
    """Normal wall forces of every candidate node, evaluated explicitly at the mid-step
    position predicted from the start of the step, q + h/2 q' (see
    :mod:`hilmpc.physics.contact`), as generalised forces for the step."""
    readers = {}
    for name in ("y", "z", "theta", "u"):
        rows = model.node_rows(wc.nodes, name)
        readers[name] = (rows, *(_reader(lin, rows, what) for what in ("q", "v")))
    vy = dot_rows(readers["y"][2], xi)
    vz = dot_rows(readers["z"][2], xi)
    y = dot_rows(readers["y"][1], xi) + 0.5 * dt * vy
    z = dot_rows(readers["z"][1], xi) + 0.5 * dt * vz
    normal, ny, nz = normal_forces(wc, y, z, vy, vz, dt)
    zero = ca.SX.zeros(len(wc.nodes))
    f_y, f_z, _, _ = contact_loads(wc, normal, ny, nz, zero, zero)
    F = np.hstack([readers["y"][0].T, readers["z"][0].T])
    D_lat = lin.delassus(readers["y"][0])  # the planes are alike and uncoupled
    D_rot = lin.delassus(readers["theta"][0])
    D_ax = lin.delassus(readers["u"][0])
    s_lat = np.diag(D_lat)
    d_s = s_lat + wc.radius**2 * np.diag(D_rot)
    d_a = np.diag(D_ax)
    _check_explicit_contact(wc, s_lat, dt)
    d_s, d_a = np.maximum(d_s, 1e-30), np.maximum(d_a, 1e-30)
    # the neighbours' coupling of the friction (a bound of the slip that a node's own
    # stop leaves through the others', per unit of its own: |t_i . t_j| <= 1)
    tangential = np.abs(D_lat) + np.outer(wc.radius, wc.radius) * np.abs(D_rot)
    coupling = max(_coupling(tangential, d_s), _coupling(D_ax, d_a))
    return _Contact(forces=(F, ca.vertcat(f_y, f_z)), normal=normal, direction=(ny, nz),
                    readers=readers, sensitivity=(d_s, d_a),
                    passes=passes if coupling > WALL_COUPLING else 0)


def _reader(lin, rows: np.ndarray, what: str) -> np.ndarray:
    """The rows on the linear step's state that read ``what`` (``"q"`` or ``"v"``) of
    ``rows`` (on the generalised coordinates), entries below 1e-13 of its largest
    dropped (modal round-off)."""
    return dropped(np.array([lin.rows(r, what) for r in rows]).reshape(-1, lin.nxi))


def _coupling(D: np.ndarray, d: np.ndarray) -> float:
    """The contacts' coupling bound of a Delassus matrix D (slip per unit force): the
    largest share sum_j!=i |D_ij| / d_i of a contact's own stop d_i that the others'
    forces can leave (see :func:`_coupled_friction`)."""
    return float(np.max((np.abs(D).sum(axis=1) - np.abs(np.diag(D))) / d))


CONTACT_STABILITY = 1.0  # the explicit limit of (h w)^2 / 4 + h c / (2 m)


def _check_explicit_contact(wc: WallContacts, s_lat: np.ndarray, dt: float) -> None:
    """The explicit normal force is stable while (h w)^2 / 4 + h c / (2 m) < 1 at every
    node, with m = h / d the mass a force at the node moves within one step (d its
    self-sensitivity) and w^2 = k / m: refuse a wall beyond that, before it diverges."""
    m = dt / np.maximum(s_lat, 1e-300)
    load = dt * dt * wc.stiffness / (4 * m) + dt * wc.damping / (2 * m)
    worst = int(np.argmax(load))
    if load[worst] > CONTACT_STABILITY:
        raise InputError(None, "model.well",
                         f"wall_stiffness / wall_damping too stiff for the time step "
                         f"{dt:g} s at the node {worst} of the contact set "
                         f"(explicit-contact load {load[worst]:.2f} > {CONTACT_STABILITY}): "
                         "lower them or the time step")


def _wall_friction(contact: _Contact, wc: WallContacts, state: PendingState,
                   op: Operation) -> tuple:
    """The wall friction's generalised forces (F, f), implicit in the end-of-step slip of
    the free step (:func:`hilmpc.physics.contact.friction_forces`), then
    ``contact.passes`` times again with the slip the other nodes' forces leave
    (:func:`_coupled_friction`)."""
    rd = contact.readers
    ny, nz = contact.direction
    F = np.hstack([rd[name][0].T for name in ("y", "z", "theta", "u")])

    def slips(s):
        vy, vz = dot_rows(rd["y"][2], s), dot_rows(rd["z"][2], s)
        omega = reference_speed(op, "theta") + dot_rows(rd["theta"][2], s)
        v_ax = reference_speed(op, "u") + dot_rows(rd["u"][2], s)
        return slip_velocity(wc, ny, nz, vy, vz, omega, v_ax)

    def loads(f_s, f_a):
        f_y, f_z, torque, f_u = contact_loads(wc, 0.0, ny, nz, f_s, f_a)
        return F, ca.vertcat(f_y, f_z, torque, f_u)

    return _coupled_friction(ca.DM(wc.friction) * contact.normal, slips, loads, state,
                             contact.sensitivity, contact.passes)


def _coupled_friction(limit, slips, loads, state: PendingState, sensitivity: tuple,
                      passes: int) -> tuple:
    """The generalised forces (F, f) of Coulomb friction at a set of contacts with the
    limits ``limit`` [N] (mu N), their slips (circumferential, axial) on a state
    ``slips(s)`` and the generalised forces ``loads(f_s, f_a)`` of friction forces: each
    contact's stop (:func:`hilmpc.physics.contact.friction_forces`, with its own
    sensitivities d_s, d_a), then ``passes`` times again from the slip the other
    contacts' forces leave, v - d f, projected onto its cone."""
    d_s, d_a = sensitivity
    v_s, v_a = slips(state)
    f_s, f_a = friction_forces(limit, v_s, v_a, d_s, d_a)
    for _ in range(passes):  # with the others' forces: see WALL_FRICTION_PASSES
        v_s, v_a = slips(state.plus(*loads(f_s, f_a)))
        f_s, f_a = friction_forces(limit, v_s - ca.DM(d_s) * f_s, v_a - ca.DM(d_a) * f_a,
                                   d_s, d_a)
    return loads(f_s, f_a)


def _rolling_plane_friction(model: StructuralModel, lin, wall: PrescribedWall,
                            state: PendingState, op: Operation, passes: int) -> tuple:
    """The generalised forces (F, f) of the friction on a prescribed wall where the string has its
    rolling plane (family ``rolling``: s, the pipe centre's displacement around the hole,
    :mod:`hilmpc.physics.fe`): at each wall node the contact point's circumferential
    slip s' + r_p omega and its axial slip, Coulomb on the constant normal force N
    (:func:`_coupled_friction`), the circumferential force F_s on s and r_p F_s on the
    spin, the axial one on u. Rolling (s' = -r_p omega, the pipe climbing around the
    hole against its pendulum spring N / c) is the contact sticking. M1 groups the wall
    nodes onto the nearest of its contact nodes: a group slips with the N-weighted mean
    of its nodes' slips and its friction (up to the sum of mu N) is spread over them in
    proportion to N, so that the same rows read the slip and apply the force."""
    r = np.asarray(wall.radius, float)
    rows_g = model.node_rows(wall.nodes, "s") + r[:, None] * model.node_rows(wall.nodes,
                                                                              "theta")
    rows_u = model.node_rows(wall.nodes, "u")
    limit = wall.friction * wall.normal
    if model.contact_nodes is not None:
        _, group = wall.nearest(model.contact_nodes, model.fe.mesh.x)
        member = sp.csr_matrix((np.ones(len(group)), (group, np.arange(len(group)))))
        member = member[np.flatnonzero(member.getnnz(axis=1))]  # groups with wall nodes
        share = sp.diags(1.0 / (member @ wall.normal)) @ member @ sp.diags(wall.normal)
        rows_g, rows_u, r = share @ rows_g, share @ rows_u, share @ r
        limit = member @ limit

    v_g, v_u = _reader(lin, rows_g, "v"), _reader(lin, rows_u, "v")
    D_g, D_u = lin.delassus(rows_g), lin.delassus(rows_u)
    d_s, d_a = np.maximum(np.diag(D_g), 1e-30), np.maximum(np.diag(D_u), 1e-30)
    coupling = max(_coupling(D_g, d_s), _coupling(D_u, d_a))
    F = np.hstack([rows_g.T, rows_u.T])

    def slips(s):
        return (dot_rows(v_g, s) + ca.DM(r * reference_speed(op, "theta")),
                reference_speed(op, "u") + dot_rows(v_u, s))

    def loads(f_s, f_a):
        return F, ca.vertcat(f_s, f_a)

    return _coupled_friction(ca.DM(limit), slips, loads, state,
                             (d_s, d_a), passes if coupling > WALL_COUPLING else 0)


def _sliding_on_the_wall(fe, wall: PrescribedWall, rig_speed: float) -> np.ndarray:
    """The friction -mu N sign(W) [N] on the rolling plane's s at every wall node of a
    string turning at the rig speed W (the physical free DOFs of ``fe``)."""
    f = np.zeros(fe.n)
    for node, held in zip(wall.nodes, wall.friction * wall.normal, strict=True):
        i = fe.index(int(node), "s")
        if i is not None:
            f[i] -= np.sign(rig_speed) * held
    return f


def _rolling_wall_friction(model: StructuralModel, lin, wall: PrescribedWall,
                           state: PendingState, roll: ca.SX, op: Operation, dt: float):
    """(generalised forces (F, f), roll update) of the friction on a prescribed wall (constant
    normal forces N, no lateral DOFs: :class:`hilmpc.physics.contact.PrescribedWall`).

    Around the spin the pipe rolls on the wall before it slides: the state ``roll`` psi
    [rad] per node is the spin taken up by rolling, the wall's torque on the spin -k psi
    (``rolling_stiffness`` k = N r^2 / c), psi following the spin while |psi| is below
    ``roll_limit`` (mu c / r, the friction angle) and held there while the pipe slides,
    so that a sliding pipe carries mu N r (a Jenkins element: spring k in series with
    the Coulomb slider). k is soft against the string's own stiffness (84 N*m/rad for
    5" pipe on a 5 m node against its 4.7e5 N*m/rad of inertia per step squared), so the
    torque is taken from the start of the step, and psi advances by h omega+ (the spin
    at the end of the step: summed over steps it is the trapezoid's rotation but for
    h/2 of the first and last speed, a bounded offset, not a drift). Along the string
    the contact slides or sticks (implicit Coulomb in one dimension, as
    :func:`hilmpc.physics.contact.friction_forces`) within what the rolling torque leaves
    of the friction cone, sqrt((mu N)^2 - (k psi / r)^2). The roll update maps a final
    state to the next psi."""
    rows_t = model.node_rows(wall.nodes, "theta")
    torque = -ca.DM(wall.rolling_stiffness) * roll
    F, loads = [rows_t], [torque]
    rows_u = model.node_rows(wall.nodes, "u")
    if np.any(rows_u):
        v_u = np.array([lin.rows(r, "v") for r in rows_u])
        speed = reference_speed(op, "u") + dot_rows(v_u, state)
        cone = ca.DM(wall.friction * wall.normal)
        left = ca.sqrt(ca.fmax(cone * cone - (torque / ca.DM(wall.radius)) ** 2, 0.0))
        hold = -speed / ca.DM(np.maximum(lin.self_sensitivity(rows_u), 1e-30))
        F.append(rows_u)
        loads.append(ca.fmin(ca.fmax(hold, -left), left))
    v_t = ca.DM(sp.csr_matrix(np.array([lin.rows(r, "v") for r in rows_t])))
    limit = ca.DM(wall.roll_limit)

    def update(s):
        spin = dt * (reference_speed(op, "theta") + ca.mtimes(v_t, s))
        return ca.fmin(ca.fmax(roll + spin, -limit), limit)

    return (np.hstack([r.T for r in F]), ca.vertcat(*loads)), update


def static_state(model: StructuralModel, f0: np.ndarray, q0_phys: np.ndarray) -> np.ndarray:
    """Initial displacement: the model's own static solution K q = f0 (steady rotation
    off bottom, hanging under gravity and WOB); if K is singular (free rigid-body rotation
    of a constant-torque drive), or if that solution passes the borehole wall (an
    inclined hole), the M-projection of the physical state of
    :func:`hilmpc.sim.loads.operating_loads` (which meets the wall:
    :func:`hilmpc.sim.wall_static.wall_equilibrium`)."""
    q = solve_static(model.K, f0)
    if q is None:
        return model.from_physical(q0_phys)
    wc = wall_contacts(model.fe)
    if wc is not None and passes_wall(np.asarray(model.T @ q).ravel(), model.fe.labels, wc):
        return model.from_physical(q0_phys)
    return q


def _q_reader(lin, n: int) -> np.ndarray:
    """Matrix that reads the generalised displacements q from the linear state."""
    return np.array([lin.rows(e, "q") for e in np.eye(n)])


def cut_rows(model: StructuralModel, loads: OperatingLoads, name: str):
    """The string component's rows at the cut for DOF ``name`` on the generalised
    coordinates (rM, rC, rK) and its constant load there f_s,cut (-C_s r' drag and, for
    ``"u"``, the buoyed weight M_s a_g); None if the structure has no cut."""
    fe = model.fe
    cut = fe.index(fe.mesh.cut_node, name)
    if cut is None or fe.mesh.cut_node == 0:
        return None
    parts = fe.components["string"]
    T = model.T
    rows = tuple(np.asarray((A[cut, :] @ T).todense()).ravel()
                 for A in (parts.M, parts.C, parts.K))
    full = fe.full_components["string"]
    f_s = -(full.C @ loads.r_dot_full) + full.M @ gravity_field(fe)
    return (*rows, float((fe.selection @ f_s)[cut]))


def support_rows(model: StructuralModel, loads: OperatingLoads, name: str = "u"):
    """The rows (rM, rC, rK) of a DOF held at the rig, ``name`` = ``"u"`` (the hook, held
    on the reference motion) or ``"theta"`` (a constant-speed drive), on the generalised
    coordinates, and its constant load f_rig = (M a_g - C_abs r')_rig (the buoyed weight
    and drag of the top half element); None when that DOF is not held (absent, or a free
    top). The support carries the string with f_rig - (M (v+ - v)/h + C (v + v+)/2 +
    K (q + q+)/2)_rig (:func:`_momentum_balance`): the hook load H, +u pointing down the
    hole (in static equilibrium in a straight hole, the buoyed weight along the hole less
    the WOB), and minus the torque the drive turns the string with (the surface torque)."""
    fe = model.fe
    if (0, name) not in fe.constrained or (0, name) not in fe.all_labels:
        return None
    i = fe.all_labels.index((0, name))
    full = fe.full_components
    to_full = fe.selection.T @ model.T  # all mesh DOFs from the generalised coordinates
    rows = []
    for A in ("M", "C", "K"):
        row = sum(getattr(full[k], A)[i, :] for k in ("string", "bha", "reference")) @ to_full
        rows.append(np.asarray(row.todense() if sp.issparse(row) else row).ravel())
    absolute = [full[k] for k in ("string", "bha")]  # dampers on absolute velocity
    f_rig = sum(float((p.M @ gravity_field(fe))[i] - (p.C @ loads.r_dot_full)[i])
                for p in absolute)
    return (*rows, f_rig)


def _momentum_balance(lin, rows, old, new) -> ca.SX:
    """f - (rM (v+ - v)/h + rC (v + v+)/2 + rK (q + q+)/2) over the step from ``old`` to
    ``new`` for rows = (rM, rC, rK, f) on the generalised coordinates: the force of a
    part on the rest, from its discrete momentum balance (the trapezoid's midpoint)."""
    rM, rC, rK, f = rows
    h = lin.h
    row_new = lin.rows(rM / h + rC / 2, "v") + lin.rows(rK / 2, "q")
    row_old = lin.rows(-rM / h + rC / 2, "v") + lin.rows(rK / 2, "q")
    return f - (dot_rows(dropped(row_new), new)[0] + dot_rows(dropped(row_old), old)[0])


def _interface_effort(model: StructuralModel, loads: OperatingLoads, lin, old, new,
                      name: str) -> ca.SX:
    """Torque [N*m] (``name = "theta"``) or axial force [N] (``"u"``) transmitted down
    through the cut (by the part above onto the part below), from the discrete momentum
    balance of the string component above the cut over the step (see :func:`cut_rows`):
    F_cut = f_s,cut - (M_s (v+ - v)/h + C_s ((v + v+)/2) + K_s (q + q+)/2)_cut."""
    rows = cut_rows(model, loads, name)
    if rows is None:
        return ca.SX(0)
    return _momentum_balance(lin, rows, old, new)
