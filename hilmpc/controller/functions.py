"""The numeric parts of the predictive controller as CasADi functions for code generation.

They are built from the controller's design (:class:`hilmpc.controller.design.
ControllerDesign`): the same model block, virtual-string step, Kalman matrices and MPC
data, so that nothing is modelled twice. The branching logic of a controller step (stale
or bad samples, the innovation monitor, the unconstrained MPC shortcut, the fallbacks) is
``c/hilmpc_controller.c``, the one implementation of the step, which the loop runs too
(:class:`hilmpc.controller.predictive.PredictiveController`). The O2 QP is not a CasADi
function: ``c/hilmpc_qp.c`` solves its blocks with DAQP.

Functions (prefix ``hm_``; nx: observer state with the offset states and the held bit
loads, nc channels):

* ``hm_advance(x, xa, w, cmd) -> (x+, xa+, w+, y)``: one control period of the nominal
  stand model, y = (coupling efforts, top speeds, actuator speeds).
* ``hm_output(x) -> y_meas``: measured outputs of a state, C x + offset.
* ``hm_kf_predict(P, Q) -> A P A^T + Q``.
* ``hm_kf_correct(x, xa, w, cmd, P, y, frac, R) -> (x+, P+, nis)``: the Kalman correction
  with the sample at fraction ``frac`` of the period after the observer's time
  (C_eff = (1 - f) C + f C A), and the normalised innovation squared.
* ``hm_tail(xp, xap, wp, x_sw, T_prev) -> (x_sw+, T_des, free)``: the MPC's free
  response and the virtual string's step on the top motion it predicts at the end of
  the landing period.
The MHE's bounded window QP (``estimator = "mhe"``, the bounds on the bit-torque input
active) is solved by DAQP too, in ``hilmpc_controller.c``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hilmpc.sim.newmark import ROCK_INPUTS


def controller_functions(ctl) -> list[ca.Function]:
    """The ``hm_*`` functions of the controller design ``ctl``."""
    o3, nominal = ctl.o3, ctl.nominal
    nc, nx = ctl.nc, nominal.nx
    nxa, nsw = nominal.xa0.size, ctl.x_sw.size
    x = ca.SX.sym("x", nx)
    xa = ca.SX.sym("xa", nxa)
    w = ca.SX.sym("w", nc)
    cmd = ca.SX.sym("cmd", nc)
    nr = len(ROCK_INPUTS)
    rock = ca.SX.sym("rock", nr)
    x1, xa1, y = nominal.block(x, xa, cmd, w, rock)
    advance = ca.Function("hm_advance", [x, xa, w, cmd, rock], [x1, xa1, y[2 * nc:], y],
                          ["x", "xa", "w", "cmd", "rock"],
                          ["x_next", "xa_next", "w_next", "y"])
    C, offset = ca.DM(nominal.C), ca.DM(nominal.y_offset)
    output = ca.Function("hm_output", [x], [ca.mtimes(C, x) + offset], ["x"], ["y"])

    A = ca.DM(o3.A)
    P = ca.MX.sym("P", nx, nx)
    Q = ca.MX.sym("Q", nx, nx)  # run-time parameters: process and sensor noise
    R = ca.MX.sym("R", C.shape[0], C.shape[0])
    predict = ca.Function("hm_kf_predict", [P, Q], [ca.mtimes([A, P, A.T]) + Q], ["P", "Q"],
                          ["P_next"])

    ny = C.shape[0]
    S_sym = ca.SX.sym("S", ny, ny)
    d = ca.DM(o3.R_scale)  # S^-1 = D (D S D)^-1 D, as the design computes it
    D = ca.diag(d)
    inverse = ca.Function("hm_inverse", [S_sym],
                          [ca.mtimes([D, ca.inv(ca.mtimes([D, S_sym, D])), D])])
    xm, xam, wm, cm, rm = (ca.MX.sym(n, s) for n, s in (
        ("x", nx), ("xa", nxa), ("w", nc), ("cmd", nc), ("rock", nr)))
    ym, frac = ca.MX.sym("y", ny), ca.MX.sym("frac")
    x_one = advance(xm, xam, wm, cm, rm)[0]
    y_hat = (1 - frac) * output(xm) + frac * output(x_one)
    C_eff = (1 - frac) * C + frac * ca.mtimes(C, A)
    S = ca.mtimes([C_eff, P, C_eff.T]) + R
    S_inv = inverse(S)
    innovation = ym - y_hat
    K = ca.mtimes([P, C_eff.T, S_inv])
    correct = ca.Function(
        "hm_kf_correct", [xm, xam, wm, cm, P, ym, frac, R, rm],
        [xm + ca.mtimes(K, innovation), P - ca.mtimes([K, C_eff, P]),
         ca.mtimes([innovation.T, S_inv, innovation])],
        ["x", "xa", "w", "cmd", "P", "y", "frac", "R", "rock"], ["x_next", "P_next", "nis"])

    x_sw = ca.SX.sym("x_sw", nsw)
    t_prev = ca.SX.sym("T_prev", nc)
    tail = ca.Function("hm_tail", [x, xa, w, x_sw, t_prev, rock],
                       ctl.o1.tail(x, xa, w, x_sw, t_prev, rock),
                       ["xp", "xap", "wp", "x_sw", "T_prev", "rock"],
                       ["x_sw_next", "T_des", "free"])

    functions = [advance, output, predict, correct, tail]
    if o3.identifier is not None:  # the bit-rock law's identification
        functions.append(_renamed(o3.identifier.update, "hm_rock_update"))
    return functions


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name (the generated C symbol)."""
    args = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    return ca.Function(name, args, f(*args), f.name_in(), f.name_out())


def work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    """The largest work-array sizes over the functions: one static set serves them all."""
    return {"arg": max(int(f.sz_arg()) for f in functions),
            "res": max(int(f.sz_res()) for f in functions),
            "iw": max(int(f.sz_iw()) for f in functions),
            "w": max(int(f.sz_w()) for f in functions)}


def default_parameters(ctl, scenario) -> dict[str, np.ndarray | float | int]:
    """The run-time parameter set of the C controller (tuning and initial state), in SI."""
    o3 = ctl.o3
    return {
        "Tc": ctl.Tc, "n_a": ctl.n_a, "nis_limit": float(o3.nis_limit_total),
        "nis_gate": float(o3.nis_gate_total),
        "rock_range": o3.rock_range if o3.rock_range.size else np.ones(1),
        "blind_time": ctl.blind_time, "max_gap": ctl.max_gap,
        "constrained": int(ctl.constrained),
        "limit": ctl.limit, "rate": ctl.rate, "effort0": ctl.effort0,
        "scale": ctl.o2.scale, "mpc_gain": ctl.o2.gain, "G": ctl.o2.G,
        "x0": o3.x, "xa0": o3.xa, "w0": o3.w, "P0": o3.P,
        "P_prior_ss": o3.P_prior, "P_post_ss": o3.P_post, "K_ss": o3.L,
        "S_inv_ss": o3.S_inv_ss, "Q": o3.Q, "R": o3.R, "H": ctl.o2.H, "x_sw0": ctl.x_sw,
        "law0": o3.law, **(rock_parameters(o3.identifier) if o3.identifier is not None
                           else {}),
        **(mhe_parameters(o3.mhe) if o3.mhe is not None else {})}


def rock_parameters(identifier) -> dict:
    """The identifier's initial state: the prior law, its covariance, the classifier."""
    return {"theta0": identifier.theta0, "P_theta0": identifier.P0, "mem0": identifier.mem0}


# an infinite bound in the C parameters: DAQP's infinity (DAQP_INF of its constants.h,
# whose other macros clash with the controller's; HILMPC_QP_INF in the generated C)
BIG = 1e30


def mhe_parameters(mhe) -> dict:
    """The MHE of a regular window (every period one sample on the grid) in closed form:
    z = Kz r with Kz = H^-1 M^T R^-1 (the unconstrained window solution for output
    residuals r: the estimator's own gain ``K_r``, from the cost's square-root form), the
    window end and the arrival update d_N = E_N z, d_1 = E_1 z; the bounds on z and H for
    the bounded case (:class:`hilmpc.control.estimation.MovingHorizonEstimator`)."""
    return {"mhe_Kz": mhe.K_r, "mhe_EN": mhe.end_map(), "mhe_E1": mhe.end_map(1),
            "mhe_lo": np.clip(mhe.lo, -BIG, BIG), "mhe_hi": np.clip(mhe.hi, -BIG, BIG),
            "mhe_H": mhe.H}
