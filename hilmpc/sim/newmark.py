"""One time step of the drill string with exact sticking at the bit, as a CasADi function.

Integrator: Newmark average acceleration (trapezoidal rule), state (q, v, a):

    q+ = q + h v + h^2/4 (a + a+),   v+ = v + h/2 (a + a+),
    S a+ = f0 + B F+ - C (v + h/2 a) - K (q + h v + h^2/4 a),   S = M + h/2 C + h^2/4 K.

Why this scheme (measured, see ``benchmarks/bench_simulation.py``): the FE system is
stiff (highest axial mode of 5 m elements ~ 600 Hz, rock contact stiffer still), so an
explicit scheme needs h < 2/w_max (~0.1 ms); the trapezoidal rule is A-stable, second
order, adds no numerical damping and its period error (w h)^2 / 12 is below 1e-5 for
the stick-slip modes at h = 1 ms. S is constant, so it is factorised once and the solve
is emitted as sparse triangular substitutions (O(nnz) per step).

Non-smooth bit (Karnopp, discrete form): the linear step is taken without the bit
torque, giving the "free" bit speed w_f; the bit torque T enters the end-of-step speed
linearly, w+ = w_f + d T with d = h/2 e^T S^-1 e > 0. The torque that stops the bit,
T_s = -w_f / d, is applied if |T_s| is within the friction limit (static limit
WOB R mu_s while stuck, kinetic WOB R mu(|w|) while slipping): the bit then stands
exactly still. Otherwise the friction torque -sign(w_f) * limit is applied.
Unilateral rock contact (axial WOB) is handled the same way: a tensile contact force is
cancelled by an impulse-consistent correction (the bit lifts off).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hilmpc.config.schema import Operation
from hilmpc.physics.bitrock import friction_torque_magnitude
from hilmpc.physics.structure import StructuralModel
from hilmpc.sim.linear_step import DenseTransition, SparseNewmark
from hilmpc.sim.loads import OperatingLoads

SIGNALS = ("omega_rig", "omega_cut", "omega_bit", "torque_bit", "torque_cut", "wob",
           "stick", "u_bit", "v_bit")


@dataclass
class StepFunction:
    fn: ca.Function  # x -> (x+, y)
    n: int  # generalised coordinates
    x0: np.ndarray
    q_rows: np.ndarray  # reads the generalised displacements q from the state
    signals: tuple[str, ...] = SIGNALS

    @property
    def nx(self) -> int:
        return int(self.x0.size)


def build_step(model: StructuralModel, loads: OperatingLoads, op: Operation,
               dt: float, linear: str = "auto") -> StepFunction:
    """The Newmark + Karnopp step of ``model`` at the operating point ``op``.

    ``linear``: ``sparse`` (Newmark on (q, v, a), for M0), ``dense`` (diagonalised
    transition map, for M1) or ``auto`` (dense below 200 coordinates).
    """
    fe = model.fe
    bit = fe.model.bit
    f0 = model.project_force(loads.f0)
    e_t, e_u = model.row("bit", "theta"), model.row("bit", "u")
    if e_t is None:
        raise ValueError("the bit must have a free torsional DOF")
    forces = [e_t] + ([e_u] if e_u is not None else [])
    if linear == "auto":
        linear = "dense" if model.n < 200 else "sparse"
    lin = (DenseTransition if linear == "dense" else SparseNewmark)(
        model.M, model.C, model.K, f0, dt, forces)

    xi = ca.SX.sym("x", lin.nxi + 1)
    stuck = xi[lin.nxi]
    state = lin.free(xi[:lin.nxi])

    def read(row: np.ndarray | None, what: str, s):
        if row is None:
            return ca.SX(0)
        return ca.dot(ca.DM(lin.rows(row, what)), s)

    def apply(s, force, k: int):
        return s + ca.DM(lin.delta(k)) * force

    def sensitivity(row: np.ndarray, what: str, k: int) -> float:
        return float(lin.rows(row, what) @ lin.delta(k))

    # --- weight on bit: constant, or unilateral rock contact
    if loads.rock_offset != 0.0 and e_u is not None:
        k_r, c_r = bit.rock_stiffness, bit.rock_damping
        contact = (k_r * (read(e_u, "q", state) - loads.rock_offset)
                   + c_r * read(e_u, "v", state))
        gain = k_r * sensitivity(e_u, "q", 1) + c_r * sensitivity(e_u, "v", 1)
        correction = ca.if_else(contact < 0, contact / (1.0 - gain), 0.0)
        state = apply(state, correction, 1)
        wob = ca.fmax(contact, 0.0)
    else:
        wob = ca.SX(op.weight_on_bit)

    # --- bit torque: discrete Karnopp
    W = op.rig_speed
    w_start = W + read(e_t, "v", xi[:lin.nxi])
    w_free = W + read(e_t, "v", state)
    d = sensitivity(e_t, "v", 0)
    t_stop = -w_free / d
    limit = ca.if_else(stuck > 0.5,
                       friction_torque_magnitude(0.0, wob, bit),
                       friction_torque_magnitude(w_start, wob, bit))
    stick_now = ca.fabs(t_stop) <= limit
    t_bit = ca.if_else(stick_now, t_stop, -ca.sign(w_free) * limit)
    state = apply(state, t_bit, 0)

    # --- outputs
    def speed(point: str) -> ca.SX:
        return W + read(model.row(point, "theta"), "v", state)

    torque_cut = _interface_torque(model, loads, lin, state)
    stick = ca.if_else(stick_now, 1.0, 0.0)
    y = ca.vertcat(speed("rig"), speed("cut"), speed("bit"), -t_bit, torque_cut, wob, stick,
                   read(e_u, "q", state), read(e_u, "v", state))
    fn = ca.Function("drillstring_step", [xi], [ca.vertcat(state, stick), y],
                     ["x"], ["x_next", "y"])
    x0 = np.concatenate([lin.initial(model.from_physical(loads.q0)), [0.0]])
    return StepFunction(fn=fn, n=model.n, x0=x0, q_rows=_q_reader(lin, model.n))


def _q_reader(lin, n: int) -> np.ndarray:
    """Matrix that reads the generalised displacements q from the linear state."""
    return np.array([lin.rows(np.eye(n)[i], "q") for i in range(n)])


def _interface_torque(model: StructuralModel, loads: OperatingLoads, lin, state) -> ca.SX:
    """Torque transmitted down through the cut [N*m]:
    T_cut = -(M_s a + C_s (v + r') + K_s x)_cut over the string component above the cut."""
    fe = model.fe
    cut = fe.index(fe.mesh.cut_node, "theta")
    if cut is None or fe.mesh.cut_node == 0:
        return ca.SX(0)
    parts = fe.components["string"]
    T = model.T
    rM = np.asarray((parts.M[cut, :] @ T).todense()).ravel()
    rC = np.asarray((parts.C[cut, :] @ T).todense()).ravel()
    rK = np.asarray((parts.K[cut, :] @ T).todense()).ravel()
    drag = float((fe.selection @ (fe.full_components["string"].C @ loads.r_dot_full))[cut])
    row = lin.rows(rM, "a") + lin.rows(rC, "v") + lin.rows(rK, "q")
    const = drag + lin.accel_constant(rM)
    return -(ca.dot(ca.DM(row), state) + const)
