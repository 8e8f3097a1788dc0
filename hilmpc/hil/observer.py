"""O3: the state of the stand and the bit-rock law, estimated at the sample times.

The observer runs on the controller's nominal copy of the stand
(:class:`hilmpc.hil.nominal.NominalStand`), linearised at steady slip for its gain, with
the unknown bit loads (bit torque, bit axial force, the lateral loads) as process noise
and the sensor noise as R; the bit's non-smooth law stays in the (nonlinear) propagation.
It is kept at the sample grid j Tc: :meth:`StandObserver.advance` moves it to the period
of a new sample with the commands that were acting then (:class:`hilmpc.hil.nominal.
CommandHistory`), :meth:`StandObserver.correct` corrects it once per sample:

* ``kalman``: x <- x + K (y - y_hat), the Kalman filter with its covariance propagated
  along (P <- A P A^T + Q, K = P C^T S^-1, P <- (I - K C) P); it starts from, and without
  jitter stays at, the steady-state (Riccati) solution. A sample at the fraction f of a
  period is compared with the output interpolated between the grid states,
  C_eff = (1 - f) C + f C A.
* ``mhe``: a moving-horizon estimator (:class:`hilmpc.control.estimation.
  MovingHorizonEstimator`) over the last N_e samples, the bit-torque input bounded by the
  friction range, the arrival cost the Riccati covariance, the window start moved on to
  the smoothed estimate (arrival update).

Divergence is watched through the normalised innovation squared, NIS = nu^T S^-1 nu
(chi-square with 2 n_c degrees of freedom per sample for a consistent filter), averaged
over ``NIS_WINDOW`` samples: above ``NIS_LIMIT`` per channel the estimate is not trusted
(:meth:`StandObserver.correct` returns ``DIVERGED``). A single sample whose NIS exceeds
``NIS_GATE`` per channel is an outlier (garbage from a sensor or the link, not a
measurement of this stand): it is not used (``OUTLIER``) and does not enter the window.

The bit-rock law: when the stand's rock load cell measures the torque on bit, the observer
is propagated with the measured torque in place of the law (a ring of the last readings,
by sample index) and the law is identified from the readings
(:class:`hilmpc.control.rock_identification.RockIdentifier`, :meth:`StandObserver.
identify`); predictions (:meth:`StandObserver.rock_prediction`) use the identified law,
the prior (``hil.rock_prior`` or the model's bit law) until then.
"""

from __future__ import annotations

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.estimation import MovingHorizonEstimator, steady_kalman
from hilmpc.control.rock_identification import MAX_FRICTION, RockIdentifier
from hilmpc.hil.channels import rock_readings, sensor_noise
from hilmpc.hil.nominal import CommandHistory, NominalStand
from hilmpc.hil.rock import prior_friction

# per channel: the unknown bit load O3 treats as process noise
# (the lateral loads, wall contact and the bit's bending moment, as a force at the
# specimen top and the moment at the bit)
DISTURBANCE = {"theta": "bit_theta", "u": "bit_u", "y": "cut_y", "z": "cut_z",
               "ty": "bit_ty", "tz": "bit_tz"}
# random walk of the measured bit loads per period [N*m]: they change only with their
# reading, which overwrites them; the tiny walk keeps the MHE's noise weights finite
HELD_WALK = 1e-6
NIS_WINDOW = 200  # samples
NIS_LIMIT = 5000.0  # measured on the lab stand, 200-sample means: healthy runs 60 (no
# mismatch) to 380 (+-20 % stand mismatch); a torque sensor stuck at +5 kN m 7e5, a speed
# sensor offset by +3 rad/s 2.7e4
NIS_GATE = 1e6  # per channel and sample; the largest single-sample NIS of healthy runs
# (hil_phases 282, its 20 % stand mismatch 2.7e3, a rock mismatch 180, two channels 260):
# a margin of 370; efforts a million times too large give 1e19
CORRECTED, OUTLIER, DIVERGED = "corrected", "outlier", "diverged"  # :meth:`correct`
# sensor-noise floors (effort, speed per channel: N*m or N, rad/s or m/s) that keep R
# invertible
R_FLOORS = {"theta": (1.0, 1e-3), "u": (10.0, 1e-5), "y": (1.0, 1e-6), "z": (1.0, 1e-6),
            "ty": (1.0, 1e-6), "tz": (1.0, 1e-6)}


def prediction_inputs(law: np.ndarray) -> np.ndarray:
    """The bit law's run-time inputs of a prediction (:data:`hilmpc.sim.newmark.
    ROCK_INPUTS`): the law (mu_s, mu_c, decay), no measured torque."""
    return np.concatenate([law, [0.0, 0.0]])


class StandObserver:
    """O3 (module docstring). State: ``x``, ``xa``, ``w`` (observer state, drive state,
    actuator speeds) at ``j`` Tc; ``P`` its covariance; ``law`` the bit law in use.
    ``linearisation``: the block's Jacobians at the initial steady state with the prior
    law, from which the gain is computed (and the MPC's responses)."""

    def __init__(self, scenario: Scenario, nominal: NominalStand, history: CommandHistory):
        hil, op = scenario.hil, scenario.operation
        self.nominal, self.history = nominal, history
        dofs, nc, nx = nominal.dofs, nominal.nc, nominal.nx
        self.faults = 0
        # --- the bit-rock law: the prior, identified online from the rock load cell
        prior = prior_friction(scenario)
        self.law = np.array([prior.static_friction, prior.kinetic_friction, prior.decay])
        self.rock_signals = rock_readings(scenario)
        # the load cell's plausible range (a reading beyond it is garbage, rejected): the
        # torque of the identification's largest friction at ten times the nominal WOB,
        # ten times the nominal WOB, the divergence speed
        radius = 0.5 * scenario.model.bit.diameter
        self.rock_range = np.array([{"torque_bit": MAX_FRICTION * 10.0 * op.weight_on_bit
                                     * radius,
                                     "wob": 10.0 * op.weight_on_bit,
                                     "omega_bit": hil.divergence_speed}[s]
                                    for s in self.rock_signals])
        self.measured_torque = "torque_bit" in self.rock_signals
        self.identifier = None
        if self.measured_torque and hil.rock_identification == "on":
            self.identifier = RockIdentifier(
                prior, 0.5 * scenario.model.bit.diameter, op.weight_on_bit,
                nominal.state_row("bit", "v"), op.rig_speed,
                speed_sensor="omega_bit" in self.rock_signals)
            self.theta = self.identifier.theta0.copy()
            self.P_theta = self.identifier.P0.copy()
            self.mem = self.identifier.mem0.copy()
        # the last sample the law was identified from: the first is the load cell's
        # reading of the initial state (before the run's first sample), at j = 0
        self.j_identified = -1
        # --- the gain: the block linearised at the initial steady state, prior law
        self.linearisation = nominal.linearise(self.rock_prediction())
        A = self.linearisation.A_xx
        # --- noise model: the unknown bit loads as impulses, the random walks of the
        # offsets and of the held bit loads
        noise = [{"theta": hil.observer_bit_torque_noise, "u": hil.observer_bit_force_noise,
                  "y": hil.observer_lateral_force_noise, "z": hil.observer_lateral_force_noise
                  }.get(d, hil.observer_bit_moment_noise) for d in dofs]
        Bw = nominal.disturbance_columns([DISTURBANCE[d] for d in dofs])
        Bw = np.hstack([Bw, np.vstack([np.zeros((nominal.n_structure, nominal.nd)),
                                       np.eye(nominal.nd)])])
        walk = [{"theta": hil.observer_offset_torque_noise,
                 "u": hil.observer_offset_force_noise}.get(d, hil.observer_offset_lateral_noise)
                for d in dofs] + [HELD_WALK] * len(nominal.held)
        Qw = np.diag(np.square(noise + walk))
        Q = Bw @ Qw @ Bw.T + 1e-12 * np.eye(nx)
        noise_of = sensor_noise(hil.stand.sensors, dofs)
        r_eff = [max(n[0][0], R_FLOORS[d][0]) ** 2 for n, d in zip(noise_of, dofs, strict=True)]
        r_spd = [max(n[1][0], R_FLOORS[d][1]) ** 2 for n, d in zip(noise_of, dofs, strict=True)]
        R = np.diag(r_eff + r_spd)
        C = nominal.C
        self.L, P_prior, P_post = steady_kalman(A, C, Q, R)
        self.C, self.A, self.P_prior, self.R, self.Q = C, A, P_prior, R, Q
        self.R_scale = 1.0 / np.sqrt(np.diag(R))
        # the covariance at the observer time. While every period brings one sample on the
        # grid it stays on the Riccati fixed point (prior P_prior, posterior P_post, gain
        # L): the steady mode uses those and skips the recursion; any irregular sample
        # (missing, rejected, off the grid) leaves it for the full recursion for good
        self.P_post, self.S_inv_ss = P_post, self._inverse_innovation(C @ P_prior @ C.T + R)
        self.P = P_post.copy()  # as if corrected at t = 0
        self.steady, self.P_is_post = True, True
        self.nis: list[float] = []
        self.nis_limit_total = NIS_LIMIT * nc  # on the window mean, 2 nc dof per sample
        self.nis_gate_total = NIS_GATE * nc
        self.outliers = 0
        self.mhe = None
        if hil.estimator == "mhe":
            bit = scenario.model.bit
            t_static = op.weight_on_bit * 0.5 * bit.diameter * bit.friction.static_friction
            # the moment of the WOB at the bit's edge bounds the bending moment
            limits = {"theta": 2 * t_static, "u": 10 * op.weight_on_bit,
                      "y": op.weight_on_bit, "z": op.weight_on_bit}
            bound = np.concatenate([[limits.get(d, op.weight_on_bit * bit.diameter)
                                     for d in dofs], np.full(nominal.nd, np.inf)])
            self.mhe = MovingHorizonEstimator(
                A, Bw, C, Qw, R, P_post + 1e-9 * np.eye(nx), hil.mhe_horizon,
                w_bounds=(np.tile(-bound, hil.mhe_horizon), np.tile(bound, hil.mhe_horizon)))
            self.window: list[tuple[int, np.ndarray, float]] = []  # (sample, y, fraction)
            self.mhe_start = None  # (j, x, xa, w) at the window start
        # --- state at the sample grid
        self.x, self.xa, self.w = nominal.x0.copy(), nominal.xa0.copy(), nominal.ref_speed.copy()
        self.j = 0  # observer time = j * Tc
        self.j_corrected = 0
        # the measured bit torques of the last n_hist samples (a ring by sample index)
        self.n_hist = max(history.n_a, 1) + (hil.mhe_horizon if self.mhe is not None else 0) + 2
        self._tq_j = np.full(self.n_hist, -1, dtype=np.int64)
        self._tq_v = np.zeros(self.n_hist)

    # --- the bit-rock law
    def rock_prediction(self) -> np.ndarray:
        """The bit law's inputs of a prediction: the identified law (the prior until the
        identification starts), no measured torque."""
        return prediction_inputs(self.law)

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

    def record_torque(self, j_s: int, torque: float) -> None:
        """The load cell's bit torque [N*m] of the new sample at j_s: the observer's bit
        load for the period that ends there (when the stand measures it)."""
        if self.measured_torque and j_s > self.j:
            self._tq_j[j_s % self.n_hist], self._tq_v[j_s % self.n_hist] = j_s, torque

    def identify(self, rock: np.ndarray) -> None:
        """Identify the law from the readings ``rock`` of the sample just corrected
        (once per sample; without the identification nothing)."""
        if self.identifier is None or self.j != self.j_corrected \
                or self.j <= self.j_identified:
            return
        self.j_identified = self.j
        theta, P, mem, law = self.identifier.update(self.theta, self.P_theta, self.mem,
                                                    rock, self.x)
        self.theta, self.mem = theta.full().ravel(), mem.full().ravel()
        self.P_theta, self.law = P.full(), law.full().ravel()

    def hold_loads(self, loads: np.ndarray) -> None:
        """The measured bit loads, held in the model from their sample on."""
        self.x[self.nominal.i_held] = loads

    def finite(self) -> bool:
        """The estimate and its covariance are finite (no overflow)."""
        return bool(np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.P)))

    # --- propagation and correction
    def advance(self, j_s: int) -> None:
        """Move the estimate and its covariance (Riccati prediction) to the period of a
        new sample at j_s > j, along the nonlinear model with the commands applied."""
        if j_s <= self.j:
            return
        if self.steady and self.P_is_post and j_s - self.j == 1:
            self.P = self.P_prior  # the Riccati prediction of P_post
        else:
            self.steady = False
            for _ in range(j_s - self.j):  # covariance along (Riccati prediction)
                self.P = self.A @ self.P @ self.A.T + self.Q
        self.P_is_post = False
        n = j_s - self.j
        xn, xan, wn, _ = self.nominal.predictor(n)(
            self.x, self.xa, self.w, self.history.applied_range(self.j, n),
            self._rock_range(self.j, n))
        self.x, self.xa, self.w = xn.full().ravel(), xan.full().ravel(), wn.full().ravel()
        self.j = j_s

    def correct(self, j_s: int, y: np.ndarray, t_sample: float) -> str:
        """Correct the estimate with the sample y (coupling efforts, top speeds) taken at
        t_sample, in the observer's period j_s; each sample once. ``CORRECTED`` (or a
        sample already used), ``OUTLIER`` (its NIS beyond the gate: not used, counted) or
        ``DIVERGED`` (the innovation monitor finds the filter inconsistent; the estimate
        is then left)."""
        if j_s != self.j or j_s <= self.j_corrected:
            return CORRECTED
        self.j_corrected = j_s
        Tc = self.nominal.Tc
        # the measurement at its sample time t_s = (j_s + f) Tc: output interpolated
        # between the grid states, measurement matrix C_eff = (1 - f) C + f C A
        frac = min(max(t_sample / Tc - j_s, 0.0), 1.0)
        y_hat, C_eff = self.nominal.output(self.x), self.C
        if frac > 1e-9:
            x1, _, _ = self.nominal.block(self.x, self.xa, self.history.applied(j_s), self.w,
                                          self.rock_prediction())
            y_hat = (1 - frac) * y_hat + frac * self.nominal.output(x1.full().ravel())
            C_eff = (1 - frac) * self.C + frac * (self.C @ self.A)
        if self.steady and frac <= 1e-9 and not self.P_is_post:
            S_inv = self.S_inv_ss
        else:
            self.steady = False
            S_inv = self._inverse_innovation(C_eff @ self.P @ C_eff.T + self.R)
        innovation = y - y_hat
        nis = float(innovation @ S_inv @ innovation)
        if not nis <= self.nis_gate_total:
            self.outliers += 1
            return OUTLIER
        self.nis.append(nis)
        if len(self.nis) >= NIS_WINDOW and \
                float(np.mean(self.nis[-NIS_WINDOW:])) > self.nis_limit_total:
            return DIVERGED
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
            self.x = self.x + K @ innovation
        return CORRECTED

    def _inverse_innovation(self, S: np.ndarray) -> np.ndarray:
        """S^-1 through the sensor-noise scaling D = diag(R)^-1/2: S^-1 = D (D S D)^-1 D.
        S spans the units of torque, force and speeds (condition 1e13 with the axial
        channel); D S D is of order one."""
        d = self.R_scale
        return d[:, None] * np.linalg.inv(d[:, None] * S * d[None, :]) * d[None, :]

    def _trajectory(self, x, xa, w, j0: int, n: int):
        """States after each of n periods from j0 (nonlinear model, applied commands),
        one fused CasADi call."""
        if n <= 0:
            return []
        X, XA, WW = (v.full() for v in self.nominal.trajectory(n)(
            x, xa, w, self.history.applied_range(j0, n), self._rock_range(j0, n)))
        return [(X[:, i], XA[:, i], WW[:, i]) for i in range(n)]

    def _mhe_update(self, j_s: int, y: np.ndarray, frac: float = 0.0) -> None:
        """O3 by MHE over the last N control periods up to the sample at j_s; periods
        without a sample (jitter) carry no residual weight."""
        N = self.mhe.N
        self.window.append((j_s, y, frac))
        if self.mhe_start is None:
            self.mhe_start = (j_s - 1, self.x.copy(), self.xa.copy(), self.w)
        self.x = self.x + self.L @ (y - self.nominal.output(self.x))  # until full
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
        output = self.nominal.output
        for j, yy, f in self.window:
            i = j - j0 - 1
            y_hat = (1 - f) * output(traj[i][0]) + f * output(traj[i + 1][0])
            residuals[i] = yy - y_hat
            mask[i], fractions[i] = True, f
        z, ok = self.mhe.solve(np.zeros(self.x.size), residuals, mask, fractions)
        if not ok:
            self.faults += 1
        self.x = traj[N - 1][0] + self.mhe.end_deviation(z)
        self.xa, self.w = traj[N - 1][1], traj[N - 1][2]
        d1 = self.mhe.end_deviation(z, 1)  # arrival update: smoothed state one step in
        self.mhe_start = (j0 + 1, traj[0][0] + d1, traj[0][1], traj[0][2])
