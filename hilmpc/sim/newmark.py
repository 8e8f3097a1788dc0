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
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hilmpc.config.schema import Operation
from hilmpc.physics.bitrock import friction_torque_magnitude
from hilmpc.physics.structure import StructuralModel
from hilmpc.sim.linear_step import DenseTransition, SparseTrapezoid
from hilmpc.sim.loads import OperatingLoads, buoyancy, reference_speed, solve_static

FRICTION_ITERATIONS = 12  # contraction d |dT/dw| < 0.5 on the reference: error < 1e-4

SIGNALS = ("omega_rig", "omega_cut", "omega_bit", "torque_bit", "torque_cut", "wob",
           "stick", "u_bit", "v_bit")
AXIAL_SIGNALS = ("force_cut", "v_cut")  # added when the structure has axial DOFs


@dataclass(frozen=True)
class Port:
    """An interface DOF with an external input each step.

    ``torque``: the input is a torque [N*m] (on an axial DOF ``name = "u"``: a force [N])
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

    def read_row(self, model: StructuralModel, point: str, what: str,
                 name: str = "theta") -> np.ndarray:
        """Row on the state that reads q ("q") or v ("v") of a physical DOF."""
        row = model.row(point, name)
        return np.zeros(self.nx) if row is None else self.linear.rows(row, what)

    @property
    def nx(self) -> int:
        return int(self.x0.size)


def build_step(model: StructuralModel, loads: OperatingLoads, op: Operation,
               dt: float, linear: str = "auto", ports: tuple[Port, ...] = (),
               bit_friction: bool = True) -> StepFunction:
    """The trapezoid + set-valued friction step of ``model`` at the operating point ``op``.

    ``linear``: ``sparse`` (sparse trapezoid on (q, v), for M0), ``dense`` (diagonalised
    transition map, for M1) or ``auto`` (dense below 200 coordinates). ``ports`` add
    inputs ``u`` (one per port) and outputs (see :class:`Port`); ``bit_friction=False``
    leaves the bit end free (a virtual string whose lower end is the cut).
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
    forces = [r for r in (e_t, e_u) if r is not None] + port_rows
    k_t = 0 if e_t is not None else None
    k_u = (1 if e_t is not None else 0) if e_u is not None else None
    k_ports = list(range(len(forces) - len(ports), len(forces)))
    if linear == "auto":
        linear = "dense" if model.n < 200 else "sparse"
    lin = (DenseTransition if linear == "dense" else SparseTrapezoid)(
        model.M, model.C, model.K, f0, dt, forces)

    xi = ca.SX.sym("x", lin.nxi)
    u = ca.SX.sym("u", len(ports))
    state = lin.free(xi)
    W = op.rig_speed

    def read(row: np.ndarray | None, what: str, s):
        if row is None:
            return ca.SX(0)
        return ca.mtimes(sparse_dm(lin.rows(row, what)).T, s)

    # --- interface ports: applied torques, then exact speed constraints
    speed_ports = [i for i, p in enumerate(ports) if p.kind == "speed"]
    for i, p in enumerate(ports):
        if p.kind == "torque":
            state = state + sparse_dm(lin.delta(k_ports[i])) * u[i]
        elif p.kind != "speed":
            raise ValueError(f"unknown port kind {p.kind!r}")
    Rc = np.array([lin.rows(port_rows[i], "v") for i in speed_ports]).reshape(-1, lin.nxi)
    Dc = np.column_stack([lin.delta(k_ports[i]) for i in speed_ports]) if speed_ports \
        else np.zeros((lin.nxi, 0))
    Sc_inv = np.linalg.inv(Rc @ Dc) if speed_ports else np.zeros((0, 0))
    lam = ca.SX.zeros(len(speed_ports))
    if speed_ports:
        target = ca.vertcat(*[u[i] - reference_speed(op, ports[i].name)
                              for i in speed_ports])
        lam = ca.mtimes(ca.DM(Sc_inv), target - ca.mtimes(ca.DM(Rc), state))
        state = state + ca.mtimes(ca.DM(Dc), lam)

    def effective(k: int) -> tuple[np.ndarray, np.ndarray]:
        """Delta of force k with the speed constraints kept, and the constraint-torque
        change per unit force k (Schur complement)."""
        d = lin.delta(k)
        if not speed_ports:
            return d, np.zeros(0)
        g = -Sc_inv @ (Rc @ d)
        return d + Dc @ g, g

    def apply(s, lam_, force, k: int):
        d, g = effective(k)
        return s + sparse_dm(d) * force, lam_ + ca.DM(g) * force

    def sensitivity(row: np.ndarray, what: str, k: int) -> float:
        return float(lin.rows(row, what) @ effective(k)[0])

    # --- weight on bit: constant, or unilateral rock contact
    f_static = f0 if loads.preload is None else f0 + model.project_force(loads.preload)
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
    if bit_friction:
        w_free = W + read(e_t, "v", state)
        d = sensitivity(e_t, "v", k_t)
        t_stop = -w_free / d
        stick_now = ca.fabs(t_stop) <= friction_torque_magnitude(0.0, wob, bit)
        speed_free = ca.fabs(w_free)
        slip_speed = speed_free
        for _ in range(FRICTION_ITERATIONS):
            slip_speed = ca.fmax(
                speed_free - d * friction_torque_magnitude(slip_speed, wob, bit), 0.0)
        t_bit = ca.if_else(stick_now, t_stop,
                           -ca.sign(w_free) * friction_torque_magnitude(slip_speed, wob, bit))
        state, lam = apply(state, lam, t_bit, k_t)
        stick = ca.if_else(stick_now, 1.0, 0.0)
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
    for i, p in enumerate(ports):
        if p.kind == "torque":
            y.append(reference_speed(op, p.name) + read(port_rows[i], "v", state))
        else:
            y.append(lam[speed_ports.index(i)])
        names.append(p.output_name)
    inputs, in_names = ([xi, u], ["x", "u"]) if ports else ([xi], ["x"])
    fn = ca.Function("drillstring_step", inputs, [state, ca.vertcat(*y)], in_names,
                     ["x_next", "y"])
    return StepFunction(fn=fn, n=model.n, x0=x0, q_rows=_q_reader(lin, model.n),
                        signals=tuple(names), ports=tuple(ports), linear=lin, loads=loads)


def static_state(model: StructuralModel, f0: np.ndarray, q0_phys: np.ndarray) -> np.ndarray:
    """Initial displacement: the model's own static solution K q = f0 (steady rotation
    off bottom, hanging under gravity and WOB); if K is singular (free rigid-body rotation
    of a constant-torque drive) the M-projection of the physical state of
    :func:`hilmpc.sim.loads.operating_loads`."""
    q = solve_static(model.K, f0)
    return q if q is not None else model.from_physical(q0_phys)


def sparse_dm(vec: np.ndarray, rel: float = 1e-13) -> ca.DM:
    """Column DM with the entries below ``rel`` of the largest dropped: in modal
    coordinates torsional rows vanish on axial modes up to rounding, and CasADi would
    otherwise multiply every one of those 1e-17 entries at each step."""
    v = np.asarray(vec, dtype=float).ravel()
    keep = np.abs(v) > rel * max(float(np.abs(v).max()), 1e-300)
    idx = np.flatnonzero(keep)
    return ca.DM(ca.Sparsity(v.size, 1, [0, idx.size], idx.tolist()), v[idx].tolist())


def _q_reader(lin, n: int) -> np.ndarray:
    """Matrix that reads the generalised displacements q from the linear state."""
    return np.array([lin.rows(np.eye(n)[i], "q") for i in range(n)])


def cut_rows(model: StructuralModel, loads: OperatingLoads, name: str):
    """The string component's rows at the cut for DOF ``name`` on the generalised
    coordinates (rM, rC, rK) and its constant load there f_s,cut (-C_s r' drag and, for
    ``"u"``, the buoyed weight b g M_s 1_u); None if the structure has no cut."""
    fe = model.fe
    cut = fe.index(fe.mesh.cut_node, name)
    if cut is None or fe.mesh.cut_node == 0:
        return None
    parts = fe.components["string"]
    T = model.T
    rows = tuple(np.asarray((A[cut, :] @ T).todense()).ravel()
                 for A in (parts.M, parts.C, parts.K))
    full = fe.full_components["string"]
    f_s = -(full.C @ loads.r_dot_full)
    if name == "u":
        ones_u = np.array([1.0 if nm == "u" else 0.0 for _, nm in fe.all_labels])
        f_s = f_s + buoyancy(fe) * fe.model.gravity * (full.M @ ones_u)
    return (*rows, float((fe.selection @ f_s)[cut]))


def _interface_effort(model: StructuralModel, loads: OperatingLoads, lin, old, new,
                      name: str) -> ca.SX:
    """Torque [N*m] (``name = "theta"``) or axial force [N] (``"u"``) transmitted down
    through the cut (by the part above onto the part below), from the discrete momentum
    balance of the string component above the cut over the step (see :func:`cut_rows`):
    F_cut = f_s,cut - (M_s (v+ - v)/h + C_s ((v + v+)/2) + K_s (q + q+)/2)_cut."""
    rows = cut_rows(model, loads, name)
    if rows is None:
        return ca.SX(0)
    rM, rC, rK, f_cut = rows
    h = lin.h
    row_new = lin.rows(rM / h + rC / 2, "v") + lin.rows(rK / 2, "q")
    row_old = lin.rows(-rM / h + rC / 2, "v") + lin.rows(rK / 2, "q")
    return f_cut - (ca.mtimes(sparse_dm(row_new).T, new)
                    + ca.mtimes(sparse_dm(row_old).T, old))
