"""Predictive compensation (torque command): O3 estimation, O1 prediction across the loop
delay, O2 stand compensation, all on the controller's nominal copy of the hardware
(M2 actuator + M3 coupling + specimen with the nominal bit law; the *same* FE model and
step function as the emulator, with nominal parameters).

Each control period k (time t_k = k T_c), with measurements of the coupling torque and
the specimen-top speed sampled at t_s = t_k - tau_s (placed at their sample time):

* O3 (estimation), on the model linearised at steady slip (CasADi Jacobian of the fused
  emulator block) with the unknown bit torque as the process noise and the sensor noise
  as R; the bit's non-smooth law stays in the (nonlinear) propagation. ``kalman``: the
  observer, kept at the sample times, is advanced to t_s with the commands that were
  acting then and corrected, x <- x + K (y - y_hat), the Kalman filter with its
  covariance propagated along (it starts from, and without jitter stays at, the
  steady-state solution).
  ``mhe``: a moving-horizon estimator (:class:`hilmpc.control.estimation.
  MovingHorizonEstimator`) over the last N_e samples, each placed at its sample time,
  the bit-torque input bounded by the friction range, the arrival cost the Riccati
  covariance, the window start moved on to the smoothed estimate (arrival update).
* O1 (prediction): the estimate is propagated across the whole loop delay
  tau_s + tau_a with the commands already sent, to the time t_k + tau_a at which the
  command computed now lands. The virtual string (M1), its cut following the predicted
  specimen-top speed, gives the torque T_des the specimen must feel then.
* O2 (stand compensation): MPC over N control periods from the predicted state. The
  coupling torque over the horizon is the nonlinear model's free response (command held
  at T_prev) plus G du, G the impulse-response (Toeplitz) matrix of the linearised block
  from command to coupling torque (CasADi Jacobians). It minimises
      sum_i (T_c,i - T_des)^2 + r sum_i (u_i - u_{i-1})^2,  u_{-1} = T_prev,
  subject to |u_i| <= T_max and |u_i - u_{i-1}| <= (dT/dt)_max T_c: a dense QP in N
  variables, warm-started (``qp-osqp``: OSQP; ``qp-qrqp``: CasADi's qrqp), or without
  the constraints in closed form, clipped (``unconstrained``). A failed QP falls back to
  the clipped closed form and counts a fault. A one-step inversion rings the
  actuator-coupling mode (50 Hz, ~8 % damping on the lab stand): the horizon must span
  its period.

Faults are handled on the rig path, never passed to the actuator: a non-finite
measurement is rejected (the model carries the estimate until the next good sample), and
a non-finite prediction or command is never sent (the last finite command is held).
Both are counted in ``faults``. Estimator divergence is watched through the normalised
innovation squared (NIS, chi-square with 2 degrees of freedom per sample for a consistent
filter) averaged over ``NIS_WINDOW`` samples: above ``NIS_LIMIT`` the controller leaves
the loop for good (``safe_mode``) and ramps the torque to zero at the drive's rate
limit: no jump, no NaN.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.estimation import MovingHorizonEstimator, steady_kalman

NIS_WINDOW = 200  # samples
NIS_LIMIT = 5000.0  # measured on the lab stand, 200-sample means: healthy runs 60 (no
# mismatch) to 380 (+-20 % stand mismatch); a torque sensor stuck at +5 kN m 7e5, a speed
# sensor offset by +3 rad/s 2.7e4


class PredictiveController:
    def __init__(self, scenario: Scenario, software_step, emulator_builder):
        hil = scenario.hil
        horizon, move_weight = hil.mpc_horizon, hil.mpc_move_weight
        bit_torque_noise = hil.observer_bit_torque_noise
        self.Tc = 1.0 / hil.controller_rate
        self.W = scenario.operation.rig_speed
        block, step, names, m, h, model = emulator_builder(scenario, nominal=True)
        stand = hil.stand
        self.i_tc, self.i_top = names.index("torque_cut"), names.index("omega_cut")
        self.i_act = names.index("omega_rig")
        x = ca.SX.sym("x", step.nx)
        xa = ca.SX.sym("xa", 2)
        cmd = ca.SX.sym("cmd")
        w0 = ca.SX.sym("w0")
        xs, xas, Y = block(x, xa, ca.repmat(cmd, m, 1), w0)
        y_end = ca.vertcat(Y[self.i_tc, -1], Y[self.i_top, -1], Y[self.i_act, -1])
        self.block = ca.Function("model_block", [x, xa, cmd, w0], [xs, xas, y_end])
        # --- O3 gain: linearise the block at the initial steady state
        x0 = step.x0.copy()
        lin_fn = ca.Function("AB", [x, xa, cmd, w0],
                             [ca.jacobian(xs, x), ca.jacobian(xs, xa), ca.jacobian(xas, xa),
                              ca.jacobian(xs, cmd), ca.jacobian(xas, cmd),
                              ca.jacobian(Y[self.i_tc, -1], ca.vertcat(x, xa, cmd))])
        Axx, Axa, Aaa, Bx, Ba, Ctc = (np.asarray(v) for v in lin_fn(x0, np.zeros(2), 0.0,
                                                                       self.W))
        A = Axx
        kc = stand.coupling.torsional_stiffness
        cc = stand.coupling.torsional_damping
        C = np.vstack([
            kc * (step.read_row(model, "rig", "q") - step.read_row(model, "cut", "q"))
            + cc * (step.read_row(model, "rig", "v") - step.read_row(model, "cut", "v")),
            step.read_row(model, "cut", "v")])
        e_bit = model.row("bit", "theta")
        k_bit = 0  # the bit torque is the linear part's first force row
        Bw = m * step.linear.delta(k_bit) if e_bit is not None else np.zeros(step.nx)
        Q = np.outer(Bw, Bw) * bit_torque_noise**2 + 1e-12 * np.eye(step.nx)
        sens = stand.sensors
        R = np.diag([max(sens.torque_noise, 1.0) ** 2, max(sens.speed_noise, 1e-3) ** 2])
        self.L, P_prior, P_post = steady_kalman(A, C, Q, R)
        self.C, self.A, self.P_prior, self.R = C, A, P_prior, R
        self.Q = Q
        self.P = P_prior.copy()  # the filter's covariance at the observer time
        self.mhe = None
        if hil.estimator == "mhe":
            bit = scenario.model.bit
            t_static = scenario.operation.weight_on_bit * 0.5 * bit.diameter * \
                bit.friction.static_friction
            Bw1 = Bw[:, None] if Bw.ndim == 1 else Bw
            self.mhe = MovingHorizonEstimator(
                A, Bw1, C, np.array([[bit_torque_noise**2]]), R,
                P_post + 1e-9 * np.eye(step.nx), hil.mhe_horizon,
                w_bounds=(-2 * t_static, 2 * t_static))
            self.window: list[tuple[int, np.ndarray]] = []  # (sample index, y)
            self.mhe_start = None  # (j, x, xa, w) at the window start
        # --- O2: impulse response of the coupling torque to command moves over N periods
        nx = step.nx
        Af = np.block([[Axx, Axa], [np.zeros((2, nx)), Aaa]])
        Bf = np.concatenate([Bx.ravel(), Ba.ravel()])
        c_state, d_cmd = Ctc[0, :nx + 2], float(Ctc[0, nx + 2])
        N = horizon
        h_imp = np.zeros(N)  # T_c at period i per unit step of the command from period 0
        z = np.zeros(nx + 2)
        for i in range(N):  # response to a unit step held from period 0
            h_imp[i] = c_state @ z + d_cmd
            z = Af @ z + Bf
        G = np.zeros((N, N))
        for i in range(N):
            for j in range(i + 1):
                G[i, j] = h_imp[i - j] - (h_imp[i - j - 1] if i - j - 1 >= 0 else 0.0)
        D = np.eye(N) - np.eye(N, k=-1)
        self.mpc_gain_full = np.linalg.solve(G.T @ G + move_weight * D.T @ D, G.T)
        self.mpc_gain = self.mpc_gain_full[0]
        self.horizon = N
        self.G = G
        self.H = 2.0 * (G.T @ G + move_weight * D.T @ D)
        self.rate = stand.actuator.torque_rate_limit * self.Tc
        self.A_qp = np.vstack([np.eye(N), D])
        self.solver = hil.mpc_solver
        self._setup_qp()
        # fused CasADi functions: free response over the horizon, prediction over the delay
        xs_, xas_, w_ = x, xa, w0
        free = []
        for _ in range(N):
            xs_, xas_, y_ = self.block(xs_, xas_, cmd, w_)
            w_ = y_[2]
            free.append(y_[0])
        self.free_fn = ca.Function("free_response", [x, xa, cmd, w0], [ca.vertcat(*free)])
        self._predict_fns: dict[int, ca.Function] = {}
        self._traj_fns: dict[int, ca.Function] = {}
        # --- state: observer at the sample grid, command history
        self.x_obs, self.xa_obs, self.w_obs = x0.copy(), np.zeros(2), self.W
        self.j_obs = 0  # observer time = j_obs * Tc
        self.j_corrected = 0
        self.sw, self.x_sw = software_step, software_step.x0.copy()
        self.n_a = int(round((stand.delays.actuator + hil.compute_delay) / self.Tc))
        self.limit = stand.actuator.torque_limit
        self.commands: list[float] = []  # command issued at tick i lands at (i + n_a) Tc
        self.nis: list[float] = []
        self.safe_mode = False
        self.T_prev = 0.0
        self.faults = 0

    def _ramp_down(self) -> float:
        """Safe setpoint: the last command moved towards zero at the drive's rate limit."""
        cmd = float(np.sign(self.T_prev) * max(abs(self.T_prev) - self.rate, 0.0))
        self.T_prev = cmd
        self.commands.append(cmd)
        return cmd

    def _trajectory(self, x, xa, w, j0: int, n: int):
        """States after each of n periods from j0 (nonlinear model, applied commands),
        one fused CasADi call."""
        if n <= 0:
            return []
        if n not in self._traj_fns:
            xs_ = ca.SX.sym("x", self.x_obs.size)
            xa_ = ca.SX.sym("xa", 2)
            w_ = ca.SX.sym("w")
            cmds = ca.SX.sym("cmds", n)
            X, XA, WW = [], [], []
            xc, xac, wc = xs_, xa_, w_
            for i in range(n):
                xc, xac, y = self.block(xc, xac, cmds[i], wc)
                wc = y[2]
                X.append(xc)
                XA.append(xac)
                WW.append(wc)
            self._traj_fns[n] = ca.Function(f"trajectory_{n}", [xs_, xa_, w_, cmds],
                                            [ca.horzcat(*X), ca.horzcat(*XA),
                                             ca.horzcat(*WW)])
        cmds = np.array([self._applied(j) for j in range(j0, j0 + n)])
        X, XA, WW = (np.asarray(v) for v in self._traj_fns[n](x, xa, w, cmds))
        return [(X[:, i], XA[:, i], float(WW[0, i])) for i in range(n)]

    def _mhe_update(self, j_s: int, y: np.ndarray, frac: float = 0.0) -> None:
        """O3 by MHE over the last N control periods up to the sample at j_s; periods
        without a sample (jitter) carry no residual weight."""
        N = self.mhe.N
        self.window.append((j_s, y, frac))
        if self.mhe_start is None:
            self.mhe_start = (j_s - 1, self.x_obs.copy(), self.xa_obs.copy(), self.w_obs)
        self.x_obs = self.x_obs + self.L @ (y - self.C @ self.x_obs)  # filter until full
        j_begin = j_s - N  # window start (state before its first period)
        self.window = [(j, yy, f) for j, yy, f in self.window if j > j_begin]
        j0, x0, xa0, w0 = self.mhe_start
        if j0 > j_begin:
            return  # not enough history yet
        if j0 < j_begin:  # move the start up to the window start along the model
            x0, xa0, w0 = self._trajectory(x0, xa0, w0, j0, j_begin - j0)[-1]
            j0 = j_begin
        traj = self._trajectory(x0, xa0, w0, j0, N + 1)  # one past: fractional samples
        residuals = np.zeros((N, self.C.shape[0]))
        mask = np.zeros(N, bool)
        fractions = np.zeros(N)
        for j, yy, f in self.window:
            i = j - j0 - 1
            y_hat = (1 - f) * (self.C @ traj[i][0]) + f * (self.C @ traj[i + 1][0])
            residuals[i] = yy - y_hat
            mask[i], fractions[i] = True, f
        z, ok = self.mhe.solve(np.zeros(self.x_obs.size), residuals, mask, fractions)
        if not ok:
            self.faults += 1
        self.x_obs = traj[N - 1][0] + self.mhe.end_deviation(z)
        self.xa_obs, self.w_obs = traj[N - 1][1], traj[N - 1][2]
        d1 = self.mhe.end_deviation(z, 1)  # arrival update: smoothed state one step in
        self.mhe_start = (j0 + 1, traj[0][0] + d1, traj[0][1], traj[0][2])

    def _setup_qp(self) -> None:
        N = self.horizon
        if self.solver == "qp-osqp":
            import osqp
            import scipy.sparse as sp

            self.qp = osqp.OSQP()
            self.qp.setup(P=sp.csc_matrix(np.triu(self.H)), q=np.zeros(N),
                          A=sp.csc_matrix(self.A_qp), l=-np.ones(2 * N), u=np.ones(2 * N),
                          verbose=False, warm_starting=True, polishing=False,
                          eps_abs=1e-6, eps_rel=1e-6, max_iter=400)
        elif self.solver == "qp-qrqp":
            H, A = ca.DM(self.H), ca.DM(self.A_qp)
            self.qp = ca.conic("o2", "qrqp", {"h": H.sparsity(), "a": A.sparsity()},
                               {"print_iter": False, "print_header": False,
                                "error_on_fail": False})
            self._H, self._A = H, A
        self.mpc_failures = 0
        self.qp_calls = 0  # solves the constraints made necessary
        self._x_warm = np.zeros(N)

    def _solve_mpc(self, error: np.ndarray) -> float:
        """First command of the O2 MPC for the free-response error T_des - T_c,free."""
        closed = float(np.clip(self.T_prev + self.mpc_gain @ error, -self.limit, self.limit))
        if self.solver == "unconstrained":
            return closed
        N = self.horizon
        q = -2.0 * self.G.T @ error
        lo = np.concatenate([np.full(N, -self.limit - self.T_prev), np.full(N, -self.rate)])
        hi = np.concatenate([np.full(N, self.limit - self.T_prev), np.full(N, self.rate)])
        # convex QP: the unconstrained minimiser, if feasible, is the optimum
        delta_u = self.mpc_gain_full @ error
        c = self.A_qp @ delta_u
        if np.all(c >= lo) and np.all(c <= hi):
            self._x_warm = np.concatenate([delta_u[1:], delta_u[-1:]])
            return float(self.T_prev + delta_u[0])
        self.qp_calls += 1
        if self.solver == "qp-osqp":
            self.qp.update(q=q, l=lo, u=hi)
            res = self.qp.solve(raise_error=False)
            ok = res.info.status_val in (1, 2)  # solved, solved inaccurate
            delta = res.x
        else:
            sol = self.qp(h=self._H, g=q, a=self._A, lba=lo, uba=hi, x0=self._x_warm)
            ok = bool(self.qp.stats()["success"])
            delta = np.asarray(sol["x"]).ravel()
        if not ok or delta is None or not np.all(np.isfinite(delta)):
            self.mpc_failures += 1
            self.faults += 1
            return closed
        self._x_warm = np.concatenate([delta[1:], delta[-1:]])
        return float(np.clip(self.T_prev + delta[0], -self.limit, self.limit))

    def _applied(self, j: int) -> float:
        """Command acting on the rig during period [j Tc, (j+1) Tc)."""
        i = j - self.n_a
        return self.commands[i] if 0 <= i < len(self.commands) else 0.0

    def _predictor(self, n: int) -> ca.Function:
        """(x, xa, w, cmds[n]) -> (x, xa, w, y) after n periods, one fused function."""
        if n not in self._predict_fns:
            x = ca.SX.sym("x", self.x_obs.size)
            xa = ca.SX.sym("xa", 2)
            w = ca.SX.sym("w")
            cmds = ca.SX.sym("cmds", n)
            xs, xas, ws, y = x, xa, w, ca.SX.zeros(3)
            for i in range(n):
                xs, xas, y = self.block(xs, xas, cmds[i], ws)
                ws = y[2]
            self._predict_fns[n] = ca.Function(f"predict_{n}", [x, xa, w, cmds],
                                               [xs, xas, ws, y])
        return self._predict_fns[n]

    def _advance(self, x, xa, w, j0: int, j1: int):
        if j1 <= j0:
            return x, xa, w, None
        cmds = np.array([self._applied(j) for j in range(j0, j1)])
        xn, xan, wn, y = self._predictor(j1 - j0)(x, xa, w, cmds)
        return (np.asarray(xn).ravel(), np.asarray(xan).ravel(), float(wn),
                np.asarray(y).ravel())

    def step(self, t_k: float, t_sample: float, torque_meas: float,
             speed_meas: float) -> tuple[float, float, float]:
        """(command torque, predicted cut speed, desired interface torque)."""
        k = int(round(t_k / self.Tc))
        j_s = max(0, int(math.floor(t_sample / self.Tc + 1e-9)))
        # O3: advance the observer to the sample time and correct it; a non-finite
        # measurement is rejected (counted) and the model alone carries the estimate
        valid = math.isfinite(torque_meas) and math.isfinite(speed_meas)
        if not valid:
            self.faults += 1
        if j_s > self.j_obs:
            for _ in range(j_s - self.j_obs):  # covariance along (Riccati prediction)
                self.P = self.A @ self.P @ self.A.T + self.Q
            self.x_obs, self.xa_obs, self.w_obs, _ = self._advance(
                self.x_obs, self.xa_obs, self.w_obs, self.j_obs, j_s)
            self.j_obs = j_s
        if self.safe_mode:
            return self._ramp_down(), float("nan"), 0.0
        if valid and j_s == self.j_obs and j_s > self.j_corrected:
            self.j_corrected = j_s  # each sample corrects the estimate once
            y = np.array([torque_meas, speed_meas - self.W])
            # the measurement at its sample time t_s = (j_s + f) Tc: output interpolated
            # between the grid states, measurement matrix C_eff = (1 - f) C + f C A
            frac = min(max(t_sample / self.Tc - j_s, 0.0), 1.0)
            y_hat, C_eff = self.C @ self.x_obs, self.C
            if frac > 1e-9:
                x1, _, _ = self.block(self.x_obs, self.xa_obs, self._applied(j_s), self.w_obs)
                y_hat = (1 - frac) * y_hat + frac * (self.C @ np.asarray(x1).ravel())
                C_eff = (1 - frac) * self.C + frac * (self.C @ self.A)
            S = C_eff @ self.P @ C_eff.T + self.R
            innovation = y - y_hat
            self.nis.append(float(innovation @ np.linalg.solve(S, innovation)))
            if len(self.nis) >= NIS_WINDOW and \
                    float(np.mean(self.nis[-NIS_WINDOW:])) > NIS_LIMIT:
                self.safe_mode = True
                self.faults += 1
                return self._ramp_down(), float("nan"), 0.0
            K = self.P @ C_eff.T @ np.linalg.inv(S)
            # the covariance recursion does not depend on the estimate: kept in both modes
            # (for the innovation test, and as the filter's when estimator = "kalman")
            self.P = (np.eye(self.P.shape[0]) - K @ C_eff) @ self.P
            if self.mhe is not None:
                self._mhe_update(j_s, y, frac)
            else:
                self.x_obs = self.x_obs + K @ innovation
        # O1: predict to the landing time of the command computed now
        xp, xap, wp, y = self._advance(self.x_obs, self.xa_obs, self.w_obs, self.j_obs,
                                       k + self.n_a)
        # no delay to cross: the estimate itself (never the raw measurement)
        w_hat = float(y[1]) if y is not None else float(self.C[1] @ xp) + self.W
        x_next, ys = self.sw.fn(self.x_sw, w_hat)
        t_des = -float(ys[-1])
        # O2: MPC over the horizon from the predicted state (free response + G du)
        free = np.asarray(self.free_fn(xp, xap, self.T_prev, wp)).ravel()
        cmd = self._solve_mpc(t_des - free)
        if not (math.isfinite(cmd) and math.isfinite(w_hat) and np.all(np.isfinite(xp))):
            self.faults += 1
            self.commands.append(self.T_prev)
            return self.T_prev, w_hat, t_des  # hold the last finite command
        self.x_sw = np.asarray(x_next).ravel()
        self.commands.append(cmd)
        self.T_prev = cmd
        return cmd, w_hat, t_des
