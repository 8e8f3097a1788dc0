"""O3: the state of the stand and the bit-rock law, estimated at the sample times: the
observer's design (the step that runs it is the C step, :mod:`hilmpc.controller.predictive`).

The observer runs on the controller's nominal copy of the stand
(:class:`hilmpc.stand.nominal.NominalStand`), linearised at steady slip for its gain, with
the unknown bit loads (bit torque, bit axial force, the lateral loads) as process noise
and the sensor noise as R; the bit's non-smooth law stays in the (nonlinear) propagation.
It is kept at the sample grid j Tc: each new sample's period it is advanced to with the
commands that were acting then, and corrected once per sample:

* ``kalman``: x <- x + K (y - y_hat), the Kalman filter with its covariance propagated
  along (P <- A P A^T + Q, K = P C^T S^-1, P <- (I - K C) P); it starts from, and without
  jitter stays at, the steady-state (Riccati) solution. A sample at the fraction f of a
  period is compared with the output interpolated between the grid states,
  C_eff = (1 - f) C + f C A.
* ``mhe``: a moving-horizon estimator (:class:`hilmpc.control.estimation.
  MovingHorizonEstimator`) over the last N_e samples, the bit-torque input bounded by the
  friction range, the arrival cost the Riccati covariance, the window start moved on to
  the smoothed estimate (arrival update); while every sample lies on the grid (the first
  sample off it, or a missing one, hands over to the Kalman filter for good).

Divergence is watched through the normalised innovation squared, NIS = nu^T S^-1 nu
(chi-square with 2 n_c degrees of freedom per sample for a consistent filter), averaged
over ``NIS_WINDOW`` samples: above ``NIS_LIMIT`` per channel the estimate is not trusted
(safe mode). A single sample whose NIS exceeds ``NIS_GATE`` per channel is an outlier
(garbage from a sensor or the link, not a measurement of this stand): it is not used and
does not enter the window.

The bit-rock law: when the stand's rock load cell measures the torque on bit, the observer
is propagated with the measured torque in place of the law (a ring of the last readings,
by sample index) and the law is identified from the readings
(:class:`hilmpc.control.rock_identification.RockIdentifier`); predictions use the
identified law, the prior (``hil.rock_prior`` or the model's bit law) until then
(:meth:`StandObserver.rock_prediction`: the prior's inputs).
"""

from __future__ import annotations

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.estimation import MovingHorizonEstimator, steady_kalman
from hilmpc.control.rock_identification import MAX_FRICTION, RockIdentifier
from hilmpc.stand.channels import rock_readings, sensor_noise
from hilmpc.stand.nominal import NominalStand
from hilmpc.stand.rock import prior_friction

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
# sensor-noise floors (effort, speed per channel: N*m or N, rad/s or m/s) that keep R
# invertible
R_FLOORS = {"theta": (1.0, 1e-3), "u": (10.0, 1e-5), "y": (1.0, 1e-6), "z": (1.0, 1e-6),
            "ty": (1.0, 1e-6), "tz": (1.0, 1e-6)}


def prediction_inputs(law: np.ndarray) -> np.ndarray:
    """The bit law's run-time inputs of a prediction (:data:`hilmpc.sim.newmark.
    ROCK_INPUTS`): the law (mu_s, mu_c, decay), no measured torque."""
    return np.concatenate([law, [0.0, 0.0]])


class StandObserver:
    """O3's design (module docstring) for a loop delay of ``n_a`` periods: the initial
    state ``x``, ``xa``, ``w`` (observer state, drive state, actuator speeds) and its
    covariance ``P``; ``law`` the prior bit law; the Kalman filter's steady gain ``L`` and
    covariances, ``Q`` and ``R``; the MHE (``mhe``) and the law's identifier
    (``identifier``) when the scenario has them. ``linearisation``: the block's Jacobians
    at the initial steady state with the prior law, from which the gain is computed (and
    the MPC's responses)."""

    def __init__(self, scenario: Scenario, nominal: NominalStand, n_a: int):
        hil, op = scenario.hil, scenario.operation
        self.nominal = nominal
        dofs, nc, nx = nominal.dofs, nominal.nc, nominal.nx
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
        # the Riccati fixed point (prior P_prior, posterior P_post, gain L): while every
        # period brings one sample on the grid the step stays on it and skips the
        # recursion; any irregular sample (missing, rejected, off the grid) leaves it for
        # the full recursion for good. The step starts from P_post (as if corrected at 0)
        self.P_post, self.S_inv_ss = P_post, self._inverse_innovation(C @ P_prior @ C.T + R)
        self.P = P_post.copy()
        self.nis_limit_total = NIS_LIMIT * nc  # on the window mean, 2 nc dof per sample
        self.nis_gate_total = NIS_GATE * nc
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
        # --- the initial state at the sample grid
        self.x, self.xa, self.w = nominal.x0.copy(), nominal.xa0.copy(), nominal.ref_speed.copy()
        # the measured bit torques the step keeps (a ring by sample index): the loop delay,
        # the MHE's window and two
        self.n_hist = max(n_a, 1) + (hil.mhe_horizon if self.mhe is not None else 0) + 2

    def rock_prediction(self) -> np.ndarray:
        """The bit law's inputs of a prediction with the prior law, no measured torque."""
        return prediction_inputs(self.law)

    def _inverse_innovation(self, S: np.ndarray) -> np.ndarray:
        """S^-1 through the sensor-noise scaling D = diag(R)^-1/2: S^-1 = D (D S D)^-1 D.
        S spans the units of torque, force and speeds (condition 1e13 with the axial
        channel); D S D is of order one."""
        d = self.R_scale
        return d[:, None] * np.linalg.inv(d[:, None] * S * d[None, :]) * d[None, :]
