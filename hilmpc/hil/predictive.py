"""Predictive compensation (effort command): O3 estimation, O1 prediction across the loop
delay, O2 stand compensation, all on the controller's nominal copy of the hardware
(M2 actuator + M3 coupling + specimen with the nominal bit law; the *same* FE model and
step function as the emulator, with nominal parameters).

One to six channels, the same code with stacked rows: torsional (coupling torque and
specimen-top speed measured, actuator torque commanded); when the scenario has the axial
DOFs, axial (coupling force and axial speed measured, actuator force commanded); with the
lateral DOFs, per lateral plane the force and the bending moment (coupling force and
moment, specimen-top lateral speed and tilt rate measured, the lateral drive's force and
the tilting head's moment commanded; the rock's bending moments at the bit, when the
stand's rock load cell measures them, are loads held in the model).
Each control period k (time t_k = k T_c), with the measurements sampled at
t_s = t_k - tau_s (placed at their sample time):

* O3 (estimation), on the model linearised at steady slip (CasADi Jacobian of the fused
  emulator block) with the unknown bit torque (and bit axial force) as the process
  noise and the sensor noise as R; the bit's non-smooth law stays in the (nonlinear)
  propagation. ``kalman``: the observer, kept at the sample times, is advanced to t_s
  with the commands that were acting then and corrected, x <- x + K (y - y_hat), the
  Kalman filter with its covariance propagated along (it starts from, and without
  jitter stays at, the steady-state solution).
  ``mhe``: a moving-horizon estimator (:class:`hilmpc.control.estimation.
  MovingHorizonEstimator`) over the last N_e samples, each placed at its sample time,
  the bit-torque input bounded by the friction range, the arrival cost the Riccati
  covariance, the window start moved on to the smoothed estimate (arrival update).
* O1 (prediction): the estimate is propagated across the whole loop delay
  tau_s + tau_a with the commands already sent, to the time t_k + tau_a at which the
  command computed now lands. The virtual string (M1), its cut following the
  specimen-top motion predicted to the end of that period (one more period along the
  free response below), gives the efforts T_des the specimen must feel then.
* O2 (stand compensation): the MPC over N control periods from the predicted state,
  :class:`hilmpc.control.stand_mpc.StandCompensator` (its free response here, from the
  nonlinear model; a failed QP counts a fault).

The bit-rock law (O3 and O1): the controller's copy of the hardware takes the law's
parameters as run-time inputs (:data:`hilmpc.sim.newmark.ROCK_INPUTS`). When the stand's
rock load cell measures torque and weight on bit, O3 propagates the observer with the
measured bit torque in place of the law and identifies the law from the readings
(:class:`hilmpc.control.rock_identification.RockIdentifier`); O1 and the free response
predict with the identified law (the prior, ``hil.rock_prior`` or the model's bit law,
until then).

Faults are handled on the rig path, never passed to the actuator: a non-finite
measurement is rejected (the model carries the estimate until the next good sample), and
a non-finite prediction or command is never sent (the last finite command is held).
Both are counted in ``faults``. Estimator divergence is watched through the normalised
innovation squared (NIS, chi-square with 2 n_c degrees of freedom per sample for a
consistent filter) averaged over ``NIS_WINDOW`` samples: above ``NIS_LIMIT`` per channel
the controller leaves the loop for good (``safe_mode``) and ramps every command to zero
at the drive's rate limit: no jump, no NaN.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.estimation import MovingHorizonEstimator, steady_kalman
from hilmpc.control.rock_identification import RockIdentifier
from hilmpc.control.stand_mpc import StandCompensator, move_response
from hilmpc.errors import InputError
from hilmpc.hil.actuator import drive_channels
from hilmpc.hil.channels import (
    CUT_SIGNALS,
    LATERAL_CHANNELS,
    reference_speeds,
    rock_readings,
    sensor_noise,
)
from hilmpc.hil.rock import prior_friction
from hilmpc.sim.newmark import ROCK_INPUTS, Port, cut_rows

# per channel: the unknown bit load O3 treats as process noise
# (the lateral loads, wall contact and the bit's bending moment, as a force at the
# specimen top and the moment at the bit)
DISTURBANCE = {"theta": "bit_theta", "u": "bit_u", "y": "cut_y", "z": "cut_z",
               "ty": "bit_ty", "tz": "bit_tz"}
# random walk of the measured bit loads per period [N*m]: they change only with their
# reading, which overwrites them; the tiny walk keeps the MHE's noise weights finite
HELD_WALK = 1e-6
# the door and the wedges (issue [J]): a clock beyond this many periods is not a clock; a
# result held (non-finite) for longer than HELD_LIMIT periods in a row enters safe mode
MAX_TICKS = 1e12
HELD_LIMIT = 20
NIS_WINDOW = 200  # samples
NIS_LIMIT = 5000.0  # measured on the lab stand, 200-sample means: healthy runs 60 (no
# mismatch) to 380 (+-20 % stand mismatch); a torque sensor stuck at +5 kN m 7e5, a speed
# sensor offset by +3 rad/s 2.7e4


class PredictiveController:
    def __init__(self, scenario: Scenario, software_step, emulator_builder):
        hil = scenario.hil
        horizon, move_weight = hil.mpc_horizon, hil.mpc_move_weight
        self.Tc = 1.0 / hil.controller_rate
        emu = emulator_builder(scenario, nominal=True)
        block, step, names, m, model = emu.fn, emu.step, emu.names, emu.substeps, emu.model
        dofs = emu.dofs
        nc = self.nc = len(dofs)
        op = scenario.operation
        self.ref_speed = reference_speeds(scenario, dofs)
        self.effort0 = np.asarray(emu.xa0[0::2], float).copy()  # drives' initial efforts
        stand = hil.stand
        i_e = [names.index(CUT_SIGNALS[d][0]) for d in dofs]
        i_top = [names.index(CUT_SIGNALS[d][1]) for d in dofs]
        i_act = [names.index(Port("rig", "torque", d).output_name) for d in dofs]
        # the observer's state: the structure's x, the effort offsets d at the actuator
        # (constant, estimated: offset-free estimation) and, when the stand measures them,
        # the bit loads (the bending moments of the rock, which the nominal model does not
        # know): set from each sample, held in between and across the prediction
        nx = step.nx
        nd = nc + len(emu.held)  # offsets and held loads
        self.held = emu.held
        self._i_held = np.arange(nx + nc, nx + nd)
        x = ca.SX.sym("x", nx + nd)
        xa = ca.SX.sym("xa", 2 * nc)
        cmd = ca.SX.sym("cmd", nc)
        w0 = ca.SX.sym("w0", nc)
        rock = ca.SX.sym("rock", len(ROCK_INPUTS))  # the bit law's run-time parameters
        xs, xas, Y = block(x[:nx], xa, ca.repmat(cmd, 1, m), w0, x[nx:], rock)
        xs = ca.vertcat(xs, x[nx:])
        y_end = ca.vertcat(*[Y[i, -1] for i in i_e + i_top + i_act])  # efforts, tops, acts
        self.block = ca.Function("model_block", [x, xa, cmd, w0, rock], [xs, xas, y_end])
        # --- the bit-rock law: the prior, identified online from the rock load cell
        prior = prior_friction(scenario)
        self.law = np.array([prior.static_friction, prior.kinetic_friction, prior.decay])
        self.rock_signals = rock_readings(scenario)
        # O3 propagates the observer to each sample with the bit torque the load cell
        # measured (in place of the law) when the stand measures it
        self.measured_torque = "torque_bit" in self.rock_signals
        self.identifier = None
        if "torque_bit" in self.rock_signals and hil.rock_identification == "on":
            self.identifier = RockIdentifier(
                prior, 0.5 * scenario.model.bit.diameter, op.weight_on_bit,
                np.concatenate([step.read_row(model, "bit", "v"), np.zeros(nd)]),
                op.rig_speed, speed_sensor="omega_bit" in self.rock_signals)
            self.theta = self.identifier.theta0.copy()
            self.P_theta = self.identifier.P0.copy()
            self.mem = self.identifier.mem0.copy()

        # --- O3 gain: linearise the block at the initial steady state
        x0 = np.concatenate([step.x0, np.zeros(nd)])
        # position-correction rows (:attr:`string_input`): q_top / tau of the observer's
        # state and q_cut / tau of the virtual string's, on the lateral channels
        tau = hil.lateral_position_time
        lateral = [d in LATERAL_CHANNELS and tau > 0 for d in dofs]
        self._pos_hw = np.array([
            np.concatenate([step.read_row(model, "cut", "q", d), np.zeros(nd)]) / tau if lat
            else np.zeros(nx + nd) for d, lat in zip(dofs, lateral, strict=True)])
        self._pos_sw = np.array([software_step.read_row(software_step.model, "cut", "q", d)
                                 / tau if lat else np.zeros(software_step.nx)
                                 for d, lat in zip(dofs, lateral, strict=True)])
        lin_fn = ca.Function("AB", [x, xa, cmd, w0, rock],
                             [ca.jacobian(xs, x), ca.jacobian(xs, xa), ca.jacobian(xas, xa),
                              ca.jacobian(xs, cmd), ca.jacobian(xas, cmd),
                              ca.jacobian(y_end[:nc], ca.vertcat(x, xa, cmd))])
        Axx, Axa, Aaa, Bx, Ba, Ce = (np.asarray(v) for v in lin_fn(
            x0, emu.xa0, self.effort0, self.ref_speed, self.rock_prediction()))
        A = Axx
        # measurement rows: instantaneous coupling efforts (the string component's cut
        # rows: elastic + damping forces of the massless coupling), then top speeds
        rows, offsets = [], []
        for d in dofs:
            _, rC, rK, f_cut = cut_rows(model, step.loads, d)
            rows.append(-(step.linear.rows(rC, "v") + step.linear.rows(rK, "q")))
            offsets.append(f_cut)
        rows += [step.read_row(model, "cut", "v", d) for d in dofs]
        C = np.hstack([np.vstack(rows), np.zeros((2 * nc, nd))])
        self.y_offset = np.concatenate([offsets, self.ref_speed])
        # process noise: the unknown bit torque (bit axial force, bit bending moments), as
        # impulses, and the random walks of the offsets and of the held bit loads
        k_forces = [step.force_index[DISTURBANCE[d]] for d in dofs]
        noise = [{"theta": hil.observer_bit_torque_noise, "u": hil.observer_bit_force_noise,
                  "y": hil.observer_lateral_force_noise, "z": hil.observer_lateral_force_noise
                  }.get(d, hil.observer_bit_moment_noise) for d in dofs]
        Bw = np.vstack([np.column_stack([m * step.linear.delta(k) for k in k_forces]),
                        np.zeros((nd, nc))])
        Bw = np.hstack([Bw, np.vstack([np.zeros((nx, nd)), np.eye(nd)])])
        walk = [{"theta": hil.observer_offset_torque_noise,
                 "u": hil.observer_offset_force_noise}.get(d, hil.observer_offset_lateral_noise)
                for d in dofs] + [HELD_WALK] * len(emu.held)
        Qw = np.diag(np.square(noise + walk))
        Q = Bw @ Qw @ Bw.T + 1e-12 * np.eye(nx + nd)
        # sensor noise as R, with floors (N*m, rad/s; N, m/s) that keep it invertible
        floors = {"theta": (1.0, 1e-3), "u": (10.0, 1e-5), "y": (1.0, 1e-6), "z": (1.0, 1e-6),
                  "ty": (1.0, 1e-6), "tz": (1.0, 1e-6)}
        noise_of = sensor_noise(stand.sensors, dofs)
        r_eff = [max(n[0][0], floors[d][0]) ** 2 for n, d in zip(noise_of, dofs, strict=True)]
        r_spd = [max(n[1][0], floors[d][1]) ** 2 for n, d in zip(noise_of, dofs, strict=True)]
        R = np.diag(r_eff + r_spd)
        self.L, P_prior, P_post = steady_kalman(A, C, Q, R)
        self.C, self.A, self.P_prior, self.R = C, A, P_prior, R
        self.R_scale = 1.0 / np.sqrt(np.diag(R))
        self.Q = Q
        # the covariance at the observer time. While every period brings one sample on the
        # grid it stays on the Riccati fixed point (prior P_prior, posterior P_post, gain
        # L): the steady mode uses those and skips the recursion; any irregular sample
        # (missing, rejected, off the grid) leaves it for the full recursion for good
        self.P_post, self.S_inv_ss = P_post, self._inverse_innovation(C @ P_prior @ C.T + R)
        self.P = P_post.copy()  # as if corrected at t = 0
        self.steady, self.P_is_post = True, True
        self.mhe = None
        if hil.estimator == "mhe":
            bit = scenario.model.bit
            t_static = op.weight_on_bit * 0.5 * bit.diameter * bit.friction.static_friction
            # the moment of the WOB at the bit's edge bounds the bending moment
            limits = {"theta": 2 * t_static, "u": 10 * op.weight_on_bit,
                      "y": op.weight_on_bit, "z": op.weight_on_bit}
            bound = np.concatenate([[limits.get(d, op.weight_on_bit * bit.diameter)
                                     for d in dofs], np.full(nd, np.inf)])
            self.mhe = MovingHorizonEstimator(
                A, Bw, C, Qw, R, P_post + 1e-9 * np.eye(nx + nd), hil.mhe_horizon,
                w_bounds=(np.tile(-bound, hil.mhe_horizon), np.tile(bound, hil.mhe_horizon)))
            self.window: list[tuple[int, np.ndarray, float]] = []  # (sample, y, fraction)
            self.mhe_start = None  # (j, x, xa, w) at the window start
        # --- O2: block impulse response of the coupling efforts to command moves
        nx = nx + nd
        Af = np.block([[Axx, Axa], [np.zeros((2 * nc, nx)), Aaa]])
        Bf = np.vstack([Bx, Ba])  # (nx + 2 nc, nc)
        N = self.horizon = horizon
        channels = drive_channels(stand.actuator, dofs)
        self.limit = np.array([ch.limit for ch in channels])
        self.rate = np.array([ch.rate_limit for ch in channels]) * self.Tc
        # move weight per channel (the lateral channels' own, see Hil.mpc_move_weight_lateral)
        self.o2 = StandCompensator(
            move_response(Af, Bf, Ce, N), self.limit, self.rate,
            np.array([hil.mpc_move_weight_lateral if d in LATERAL_CHANNELS else move_weight
                      for d in dofs]), N, hil.mpc_solver)
        # the virtual string's cut follows the predicted top speeds; on the lateral
        # channels with a correction towards the predicted top position,
        # v = v_hat + (q_top - q_cut) / tau: the string's lateral cut is so stiff that
        # speed errors integrated into a position mismatch become large forces
        xp_s, xsw_s, w_s = (ca.SX.sym(n, k) for n, k in (("xp", nx), ("x_sw", software_step.nx),
                                                          ("w_hat", nc)))
        self.string_input = ca.Function(
            "string_input", [xp_s, xsw_s, w_s],
            [w_s + ca.mtimes(ca.DM(self._pos_hw), xp_s) - ca.mtimes(ca.DM(self._pos_sw), xsw_s)])
        self._predict_fns: dict[int, ca.Function] = {}
        self._traj_fns: dict[int, ca.Function] = {}
        self._lookahead_fns: dict[int, ca.Function] = {}
        # --- state: observer at the sample grid, command history
        self.x_obs, self.xa_obs, self.w_obs = x0.copy(), emu.xa0.copy(), self.ref_speed.copy()
        self.j_obs = 0  # observer time = j_obs * Tc
        self.j_corrected = 0
        self.sw, self.x_sw = software_step, software_step.x0.copy()
        self.tail = self._tail_function(x0.size, software_step.nx)
        self.n_a = int(round((stand.delays.actuator + hil.compute_delay) / self.Tc))
        self.commands: list[np.ndarray] = []  # issued at tick i, lands at (i + n_a) Tc
        self.nis: list[float] = []
        self.nis_limit_total = NIS_LIMIT * nc  # on the window mean, 2 nc dof per sample
        self.safe_mode = False
        self.T_prev = self.effort0.copy()
        self.faults = 0
        self.time_faults = 0  # rejected clocks and sample times
        self.clamps = 0  # commands the last line limited
        self.held_periods = 0
        self.k_last: int | None = None
        self.t_sample_last = -math.inf
        self.t_good = 0.0  # time of the last good sample (the start counts as one)
        self.blind_time = hil.blind_time
        if hil.blind_time <= stand.delays.sensor + stand.delays.jitter + 2 * self.Tc:
            raise InputError(None, "hil.blind_time", f"{hil.blind_time:g} s must exceed the "
                             "sensor delay and jitter by two control periods (every sample "
                             "would be too old)")
        # the longest gap of samples the observer bridges (beyond it: blind, safe mode)
        self.max_gap = int(math.ceil(hil.blind_time / self.Tc)) + 2
        # the last sample the law was identified from: the first is the load cell's
        # reading of the initial state (before the run's first sample), at j = 0
        self.j_identified = -1
        # the measured bit torques of the last n_hist samples (a ring by sample index)
        self.n_hist = max(self.n_a, 1) + (hil.mhe_horizon if self.mhe is not None else 0) + 2
        self._tq_j = np.full(self.n_hist, -1, dtype=np.int64)
        self._tq_v = np.zeros(self.n_hist)

    def _tail_function(self, nx: int, nsw: int) -> ca.Function:
        """(xp, xap, wp, x_sw, T_prev, rock) -> (x_sw+, T_des, free): with the bit law's
        inputs ``rock`` (:meth:`rock_prediction`), from the state predicted to
        the landing time of the command, the MPC's free response (the coupling efforts over
        the horizon with the commands held at T_prev, channel-major) and the virtual
        string's step over the landing period, its cut following the top motion of that
        free response at the end of the period (T_des: the string's efforts on the
        specimen). The string's speed port imposes the cut speed at the end of its step:
        fed the top speed at the start of the period instead, the string lags the specimen
        by one period, an explicit exchange that the stiff lateral cut turns unstable
        unless the lateral move weight is high (measured on hil_lateral_phases at 20 ms,
        J2 at the cut over the shock / whole run with move weight 30: 0.38 / 0.58 with
        the lag, 0.025 / 0.10 without)."""
        nc, N = self.nc, self.horizon
        xp, w, t_prev = ca.SX.sym("xp", nx), ca.SX.sym("wp", nc), ca.SX.sym("T_prev", nc)
        xap, x_sw = ca.SX.sym("xap", 2 * nc), ca.SX.sym("x_sw", nsw)
        rock = ca.SX.sym("rock", len(ROCK_INPUTS))
        X, _, _, Y = self._rollout(xp, xap, w, [t_prev] * N, [rock] * N)
        x_sw1, ys = self.sw.fn(x_sw, self.string_input(X[0], x_sw, Y[0][nc:2 * nc]))
        free = ca.vec(ca.horzcat(*[y[:nc] for y in Y]).T)
        return ca.Function("tail", [xp, xap, w, x_sw, t_prev, rock],
                           [x_sw1, -ys[ys.size1() - nc:], free],
                           ["xp", "xap", "wp", "x_sw", "T_prev", "rock"],
                           ["x_sw_next", "T_des", "free"])

    def _ramp_down(self) -> np.ndarray:
        """Safe setpoint: the last commands moved towards zero at the drives' rate limits."""
        cmd = np.sign(self.T_prev) * np.maximum(np.abs(self.T_prev) - self.rate, 0.0)
        self.T_prev = cmd
        self.commands.append(cmd)
        return cmd.copy()

    def _trajectory(self, x, xa, w, j0: int, n: int):
        """States after each of n periods from j0 (nonlinear model, applied commands),
        one fused CasADi call."""
        if n <= 0:
            return []
        if n not in self._traj_fns:
            xs, xas, ws, cmds = self._symbols(n)
            rocks = ca.SX.sym("rocks", len(ROCK_INPUTS), n)
            X, XA, WW, _ = self._rollout(xs, xas, ws, [cmds[:, i] for i in range(n)],
                                         [rocks[:, i] for i in range(n)])
            self._traj_fns[n] = ca.Function(f"trajectory_{n}", [xs, xas, ws, cmds, rocks],
                                            [ca.horzcat(*X), ca.horzcat(*XA),
                                             ca.horzcat(*WW)])
        X, XA, WW = (v.full() for v in self._traj_fns[n](
            x, xa, w, self._applied_range(j0, n), self._rock_range(j0, n)))
        return [(X[:, i], XA[:, i], WW[:, i]) for i in range(n)]

    def _mhe_update(self, j_s: int, y: np.ndarray, frac: float = 0.0) -> None:
        """O3 by MHE over the last N control periods up to the sample at j_s; periods
        without a sample (jitter) carry no residual weight."""
        N = self.mhe.N
        self.window.append((j_s, y, frac))
        if self.mhe_start is None:
            self.mhe_start = (j_s - 1, self.x_obs.copy(), self.xa_obs.copy(), self.w_obs)
        self.x_obs = self.x_obs + self.L @ (y - self._output(self.x_obs))  # until full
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
            y_hat = (1 - f) * self._output(traj[i][0]) + f * self._output(traj[i + 1][0])
            residuals[i] = yy - y_hat
            mask[i], fractions[i] = True, f
        z, ok = self.mhe.solve(np.zeros(self.x_obs.size), residuals, mask, fractions)
        if not ok:
            self.faults += 1
        self.x_obs = traj[N - 1][0] + self.mhe.end_deviation(z)
        self.xa_obs, self.w_obs = traj[N - 1][1], traj[N - 1][2]
        d1 = self.mhe.end_deviation(z, 1)  # arrival update: smoothed state one step in
        self.mhe_start = (j0 + 1, traj[0][0] + d1, traj[0][1], traj[0][2])

    def _inverse_innovation(self, S: np.ndarray) -> np.ndarray:
        """S^-1 through the sensor-noise scaling D = diag(R)^-1/2: S^-1 = D (D S D)^-1 D.
        S spans the units of torque, force and speeds (condition 1e13 with the axial
        channel); D S D is of order one."""
        d = self.R_scale
        return d[:, None] * np.linalg.inv(d[:, None] * S * d[None, :]) * d[None, :]

    def _output(self, x: np.ndarray) -> np.ndarray:
        """Measured outputs of a state: coupling efforts, then absolute top speeds."""
        return self.C @ x + self.y_offset

    def _solve_mpc(self, error: np.ndarray) -> np.ndarray:
        """O2: the first commands for the free-response error (a failed QP counts)."""
        cmd, solved = self.o2.solve(error, self.T_prev)
        if not solved:
            self.faults += 1
        return cmd

    def _applied(self, j: int) -> np.ndarray:
        """Commands acting on the rig during period [j Tc, (j+1) Tc)."""
        i = j - self.n_a
        return self.commands[i] if 0 <= i < len(self.commands) else self.effort0

    def _applied_range(self, j0: int, n: int) -> np.ndarray:
        return np.column_stack([self._applied(j) for j in range(j0, j0 + n)])

    def _symbols(self, n: int):
        """Symbols of a rollout over n periods: state, drive state, actuator speeds,
        commands[nc, n]."""
        nc = self.nc
        return (ca.SX.sym("x", self.x_obs.size), ca.SX.sym("xa", 2 * nc),
                ca.SX.sym("w", nc), ca.SX.sym("cmds", nc, n))

    def _rollout(self, x, xa, w, cmds: list, rocks: list):
        """The nominal model over len(cmds) periods (symbolic), with the bit law's inputs
        ``rocks`` per period: the states, drive states, actuator speeds and outputs after
        each period."""
        X, XA, WW, Y = [], [], [], []
        for c, r in zip(cmds, rocks, strict=True):
            x, xa, y = self.block(x, xa, c, w, r)
            w = y[2 * self.nc:]
            X.append(x)
            XA.append(xa)
            WW.append(w)
            Y.append(y)
        return X, XA, WW, Y

    def _predictor(self, n: int) -> ca.Function:
        """(x, xa, w, cmds[nc, n], rocks[5, n]) -> (x, xa, w, y) after n periods, one
        fused function."""
        if n not in self._predict_fns:
            x, xa, w, cmds = self._symbols(n)
            rocks = ca.SX.sym("rocks", len(ROCK_INPUTS), n)
            X, XA, WW, Y = self._rollout(x, xa, w, [cmds[:, i] for i in range(n)],
                                         [rocks[:, i] for i in range(n)])
            self._predict_fns[n] = ca.Function(f"predict_{n}", [x, xa, w, cmds, rocks],
                                               [X[-1], XA[-1], WW[-1], Y[-1]])
        return self._predict_fns[n]

    def _lookahead(self, n: int) -> ca.Function:
        """(x, xa, w, cmds[nc, n], x_sw, T_prev, rock) -> (x_pred, w_hat, x_sw+, T_des,
        free): O1 over n periods with the bit law ``rock``, the virtual string's step on
        the predicted cut speeds, and the MPC's free response from the predicted state,
        fused."""
        if n not in self._lookahead_fns:
            nc = self.nc
            x, xa, w, cmds = self._symbols(n)
            x_sw = ca.SX.sym("x_sw", self.x_sw.size)
            t_prev = ca.SX.sym("t_prev", nc)
            rock = ca.SX.sym("rock", len(ROCK_INPUTS))
            xp, xap, wp, y = self._predictor(n)(x, xa, w, cmds, ca.repmat(rock, 1, n))
            w_hat = y[nc:2 * nc]
            x_sw1, t_des, free = self.tail(xp, xap, wp, x_sw, t_prev, rock)
            self._lookahead_fns[n] = ca.Function(f"lookahead_{n}",
                                                 [x, xa, w, cmds, x_sw, t_prev, rock],
                                                 [xp, w_hat, x_sw1, t_des, free])
        return self._lookahead_fns[n]

    def rock_prediction(self) -> np.ndarray:
        """The bit law's inputs of a prediction: the identified law (the prior until the
        identification starts), no measured torque."""
        return np.concatenate([self.law, [0.0, 0.0]])

    def _rock_input(self, j: int) -> np.ndarray:
        """The bit law's inputs of the observer's period [j Tc, (j+1) Tc): the torque the
        load cell measured at its end when there is one (:attr:`measured_torque`), the law
        otherwise."""
        i = (j + 1) % self.n_hist
        if j + 1 < 0 or self._tq_j[i] != j + 1:
            return self.rock_prediction()
        return np.concatenate([self.law, [self._tq_v[i], 1.0]])

    def _rock_range(self, j0: int, n: int) -> np.ndarray:
        return np.column_stack([self._rock_input(j) for j in range(j0, j0 + n)])

    def _advance(self, x, xa, w, j0: int, j1: int):
        if j1 <= j0:
            return x, xa, w, None
        xn, xan, wn, y = self._predictor(j1 - j0)(x, xa, w, self._applied_range(j0, j1 - j0),
                                                  self._rock_range(j0, j1 - j0))
        return xn.full().ravel(), xan.full().ravel(), wn.full().ravel(), y.full().ravel()

    def step(self, t_k: float, t_sample: float, efforts_meas, speeds_meas, loads_meas=None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(commands, predicted cut speeds, desired interface efforts), one per channel;
        measurements: coupling efforts [N*m, N] and top speeds [rad/s, m/s], and the rock
        load cell's readings when the stand has one: the bit loads of :attr:`held` [N*m],
        then :attr:`rock_signals` (torque [N*m] and weight on bit [N], bit speed [rad/s]
        with the near-bit sensor)."""
        nc = self.nc
        nan = np.full(nc, np.nan)
        efforts_meas = np.atleast_1d(np.asarray(efforts_meas, float))
        speeds_meas = np.atleast_1d(np.asarray(speeds_meas, float))
        # --- the door: the controller's clock must advance; the sample must lie in
        # [t_k - blind_time, t_k] and not before the previous one (else it is rejected)
        k_f = t_k / self.Tc if math.isfinite(t_k) else math.nan
        if not (math.isfinite(k_f) and abs(k_f) < MAX_TICKS) or \
                (self.k_last is not None and round(k_f) <= self.k_last):
            self.faults += 1
            self.time_faults += 1
            return self._hold(), nan, np.zeros(nc)
        k = self.k_last = int(round(k_f))
        fresh = math.isfinite(t_sample) and t_k - self.blind_time <= t_sample <= t_k + 1e-9 \
            and t_sample >= self.t_sample_last
        if not fresh:
            self.faults += 1
            self.time_faults += 1
        else:
            self.t_sample_last = t_sample
        j_s = max(0, int(math.floor(t_sample / self.Tc + 1e-9))) if fresh else self.j_obs
        # running blind (no good sample for longer than blind_time), or a gap too long to
        # bridge: safe mode, before any work that would grow with the gap
        if not self.safe_mode and (t_k - self.t_good > self.blind_time
                                   or j_s - self.j_obs > self.max_gap):
            self._enter_safe_mode()
        if self.safe_mode:
            return self._ramp_down(), nan, np.zeros(nc)
        rock = None
        if loads_meas is not None:
            loads_meas = np.atleast_1d(np.asarray(loads_meas, float))
            if loads_meas.size != len(self.held) + len(self.rock_signals):
                raise ValueError(f"the rock load cell gives {len(self.held)} held loads "
                                 f"{self.held} and {len(self.rock_signals)} readings "
                                 f"{self.rock_signals}, not {loads_meas.size} values")
        if loads_meas is not None and self.rock_signals:
            rock = loads_meas[len(self.held):]
            loads_meas = loads_meas[:len(self.held)] if self.held else None
            if not np.all(np.isfinite(rock)):
                self.faults += 1
                rock = None
            elif self.measured_torque and j_s > self.j_obs:  # the observer's bit load
                self._tq_j[j_s % self.n_hist], self._tq_v[j_s % self.n_hist] = j_s, rock[0]
        # O3: advance the observer to the sample time and correct it; a non-finite
        # measurement is rejected (counted) and the model alone carries the estimate
        valid = fresh and bool(np.all(np.isfinite(efforts_meas))
                               and np.all(np.isfinite(speeds_meas)))
        if fresh and not valid:
            self.faults += 1
        if valid:
            self.t_good = t_sample
        if j_s > self.j_obs:
            if self.steady and self.P_is_post and j_s - self.j_obs == 1:
                self.P = self.P_prior  # the Riccati prediction of P_post
            else:
                self.steady = False
                for _ in range(j_s - self.j_obs):  # covariance along (Riccati prediction)
                    self.P = self.A @ self.P @ self.A.T + self.Q
            self.P_is_post = False
            self.x_obs, self.xa_obs, self.w_obs, _ = self._advance(
                self.x_obs, self.xa_obs, self.w_obs, self.j_obs, j_s)
            self.j_obs = j_s
        if valid and j_s == self.j_obs and j_s > self.j_corrected:
            self.j_corrected = j_s  # each sample corrects the estimate once
            y = np.concatenate([efforts_meas, speeds_meas])
            # the measurement at its sample time t_s = (j_s + f) Tc: output interpolated
            # between the grid states, measurement matrix C_eff = (1 - f) C + f C A
            frac = min(max(t_sample / self.Tc - j_s, 0.0), 1.0)
            y_hat, C_eff = self._output(self.x_obs), self.C
            if frac > 1e-9:
                x1, _, _ = self.block(self.x_obs, self.xa_obs, self._applied(j_s), self.w_obs,
                                      self.rock_prediction())
                y_hat = (1 - frac) * y_hat + frac * self._output(x1.full().ravel())
                C_eff = (1 - frac) * self.C + frac * (self.C @ self.A)
            if self.steady and frac <= 1e-9 and not self.P_is_post:
                S_inv = self.S_inv_ss
            else:
                self.steady = False
                S_inv = self._inverse_innovation(C_eff @ self.P @ C_eff.T + self.R)
            innovation = y - y_hat
            self.nis.append(float(innovation @ S_inv @ innovation))
            if len(self.nis) >= NIS_WINDOW and \
                    float(np.mean(self.nis[-NIS_WINDOW:])) > self.nis_limit_total:
                self._enter_safe_mode()
                return self._ramp_down(), nan, np.zeros(nc)
            # the covariance recursion does not depend on the estimate: kept in both modes
            # (for the innovation test, and as the filter's when estimator = "kalman")
            if self.steady:
                K, self.P = self.L, self.P_post
            else:
                K = self.P @ C_eff.T @ S_inv
                self.P = (np.eye(self.P.shape[0]) - K @ C_eff) @ self.P
            self.P_is_post = True
            if self.mhe is not None:
                self._mhe_update(j_s, y, frac)
            else:
                self.x_obs = self.x_obs + K @ innovation
        # the bit-rock law, identified from the new sample (and the corrected state)
        if self.identifier is not None and rock is not None and j_s == self.j_corrected \
                and j_s > self.j_identified:
            self.j_identified = j_s
            theta, P, mem, law = self.identifier.update(self.theta, self.P_theta, self.mem,
                                                        rock, self.x_obs)
            self.theta, self.mem = theta.full().ravel(), mem.full().ravel()
            self.P_theta, self.law = P.full(), law.full().ravel()
        # the measured bit loads: held from their sample on (a bad reading keeps the last)
        if self.held and loads_meas is not None:
            loads_meas = np.asarray(loads_meas, float)
            if np.all(np.isfinite(loads_meas)):
                self.x_obs[self._i_held] = loads_meas
            else:
                self.faults += 1
        # a non-finite estimate or covariance (an overflow): safe mode, never a wedge
        if not (np.all(np.isfinite(self.x_obs)) and np.all(np.isfinite(self.P))):
            self._enter_safe_mode()
            return self._ramp_down(), nan, np.zeros(nc)
        # O1: predict to the landing time of the command computed now; the free response
        # over the MPC horizon from the predicted state and the virtual string's step on
        # its motion at the end of the landing period (:meth:`_tail_function`): one fused
        # CasADi call
        n_ahead = k + self.n_a - self.j_obs
        if n_ahead > 0:
            xp, w_hat, x_next, t_des, free = (v.full().ravel() for v in self._lookahead(
                n_ahead)(self.x_obs, self.xa_obs, self.w_obs,
                         self._applied_range(self.j_obs, n_ahead), self.x_sw, self.T_prev,
                         self.rock_prediction()))
        else:  # no delay to cross: the estimate itself (never the raw measurement)
            xp = self.x_obs
            w_hat = self._output(xp)[nc:]
            x_next, t_des, free = (v.full().ravel() for v in self.tail(
                xp, self.xa_obs, self.w_obs, self.x_sw, self.T_prev, self.rock_prediction()))
        # O2: MPC over the horizon from the predicted state (free response + G du)
        cmd = self._solve_mpc(np.repeat(t_des, self.horizon) - free)
        if not (np.all(np.isfinite(cmd)) and np.all(np.isfinite(w_hat))
                and np.all(np.isfinite(xp))):
            self.faults += 1
            return self._hold(), w_hat, t_des  # hold the last finite commands
        self.held_periods = 0
        self.x_sw = np.asarray(x_next, float).ravel()
        cmd = self._limited(cmd)
        self.commands.append(cmd)
        self.T_prev = cmd
        return cmd.copy(), w_hat, t_des

    def _limited(self, cmd: np.ndarray) -> np.ndarray:
        """The last line of every step: the command never moves faster than the drive's
        rate limit from the last one sent nor beyond its amplitude limit (whatever came
        before: a fallback, stale history, a recovered estimator); each clamp counted."""
        out = np.clip(np.clip(cmd, self.T_prev - self.rate, self.T_prev + self.rate),
                      -self.limit, self.limit)
        if np.any(np.abs(out - cmd) > 1e-9 * self.limit):
            self.clamps += 1
        return out

    def _hold(self) -> np.ndarray:
        """Hold the last command for this period (a bad clock or a non-finite result);
        held for longer than ``HELD_LIMIT`` periods in a row: safe mode."""
        self.held_periods += 1
        if self.held_periods > HELD_LIMIT:
            self._enter_safe_mode()
        if self.safe_mode:  # in safe mode the ramp goes on, whatever the clock says
            return self._ramp_down()
        self.commands.append(self.T_prev.copy())
        return self.T_prev.copy()

    def _enter_safe_mode(self) -> None:
        """Leave the loop for good: from now on every command ramps to zero (latched)."""
        if not self.safe_mode:
            self.safe_mode = True
            self.faults += 1
