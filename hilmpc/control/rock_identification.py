"""Online identification of the bit-rock law from the rock sample's load cell (O3).

The law's shape is the project's falling friction (docs/physics.md),

    mu(w) = mu_c + (mu_s - mu_c) exp(-gamma |w| / nu_f),

and its parameters theta = (mu_s, mu_c, gamma) are estimated while the stand drills,
from the load cell's torque and weight on bit, mu_m = |T_bit| / (WOB R), and the bit
speed w (the near-bit sensor's, or the observer's estimate). Each sample is classified
from the bit speed: stuck (|w| < ``stick_speed``), breaking away (the first sample
after a stick) or slipping (|w| > 2 ``stick_speed``):

* slipping: the torque is the law, mu_m = mu(w): an iterated extended-Kalman update of
  theta with the law's gradient H = (e, 1 - e, -(mu_s - mu_c) e |w| / nu_f),
  e = exp(-gamma |w| / nu_f), in which mu_s may only fall, only until the first
  breakaway (else the update of mu_c and gamma alone is taken) and never below the
  largest torque seen (any torque on the bit, stuck or slipping, is within the static
  limit: a misclassified sample at a stick's onset once pulled it to mu_c), and
  mu_s >= mu_m (the law falls). Raising mu_s by the slip
  branch would be an extrapolation to zero speed, where the law is steepest (measured:
  from the first 30 ms of slip it gave 1.23 for a true 0.96). A slipping torque above the
  mu_s believed before the sample refutes that mu_s: it raises it (the bound) and is not
  fitted, for under the refuted mu_s only mu_c and gamma could explain it (measured: the
  start-up transient of a rock with mu_s 29 % above the prior drove mu_c to mu_s, 0.93 for
  a true 0.60, until the first slip);
* stuck: the torque is a reaction, any value below WOB R mu_s: nothing about the slip
  branch, only the lower bound mu_s >= mu_m; the stick's peak is kept;
* breaking away: the stick's peak torque is the static friction, mu_s = max(peak, mu_m):
  an update with H = (1, 0, 0). A stick that ends with the torque fallen more than
  ``breakaway_drop`` below its peak did not break away at the static limit (its torque
  was a reaction that unloaded): it says nothing of mu_s; unless the stick lasted at
  least ``min_stick_samples`` and its last stuck sample still held the peak (the release
  is seen on the estimated bit speed, which lags: on a steep law the torque has fallen
  by the first sample that shows it; measured on the combined rock with the string
  substepped, the only breakaway of 2.5 s went uncounted).

The start is a batch (:meth:`RockIdentifier._batch`): until the first breakaway, the
first ``batch_samples`` slip samples are fitted together, all three parameters, by a
regularised least squares about the prior (mu_s >= the largest torque seen), and the
recursion above continues from that fit and its covariance. Sample by sample from the
prior, the first few samples of a rock far from it were fitted under a static friction
they had not refuted yet, and their decay ran to its bound (measured on the rock-mismatch
sweep's point 11, static +29 %, kinetic -29 %: the decay 0.045 for a true 0.83 from the
start-up transient to the first breakaway; batch: (1.049, 0.400, 1.05) for a true (1.029,
0.355, 0.833) from the same 17 samples, (1.030, 0.357, 0.839) with the near-bit speed
sensor). The bit-speed J2 over the first cycle there: 3.4 % -> 2.3 % (0.26 % with the
true law told).

Between samples theta walks (process noise ``walk`` per sample), so that the estimate
follows a formation change. The estimate is kept inside ``bounds`` and mu_c <= mu_s.

What the prediction across the loop delay (O1) and the MPC's free response use
(``law``): the identified theta, except while the bit sticks. A stuck bit's breakaway is
predicted only where the belief is sure of it: its static friction is the identified
mu_s plus ``hold_sigmas`` of its standard deviations (before the first breakaway, when
mu_s is still the prior's or the batch's guess, that holds the predicted bit stuck until
the measurements show it free; after breakaways the deviation is a few thousandths, and
the breakaway is predicted where the peaks put it). Where the stick's torque exceeds the
static friction believed when it began by more than twice the breakaway noise (the
belief is refuted, the bit holds more than was thought), at least (1 + ``hold_margin``)
times the stick's peak. A premature predicted breakaway rings the coupling and frees the
real bit early; a late one is corrected by the next samples (measured on the issue's
combined rock, two channels, bit-speed / interface-force J2 over the first cycle:
``hold_sigmas`` 0 2.70 / 5.3 %, 0.1 2.74 / 5.4 %, 0.3 1.67 / 3.8 %, 1 1.23 / 4.3 %;
the rock sweeps at :attr:`IdentifierSettings.hold_sigmas`).

Everything is one CasADi function (:attr:`RockIdentifier.update`), generated into the C
step (``hm_rock_update``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hilmpc.config.schema import FallingFriction
from hilmpc.physics.bitrock import falling_friction

THETA = ("static_friction", "kinetic_friction", "decay")
# the classifier's state; "highest": the largest torque (as mu) since the last breakaway,
# stuck or slipping: a floor of mu_s (any torque on the bit is within its static limit)
MEMORY = ("stuck", "peak", "breakaways", "highest", "last", "stuck_samples", "onset",
          "batch")
# "last": the last sample's torque (as mu); "stuck_samples": the length of the stick;
# "onset": the static friction believed when the stick began;
# "batch": how many slip samples the start's batch holds (their speeds and torques follow
# the named entries in the memory vector: ``batch_samples`` of each)
ITERATIONS = 3  # of the iterated update
BATCH_ITERATIONS = 4  # Gauss-Newton steps of the start's batch per sample
MAX_FRICTION = 3.0  # the largest static or kinetic friction the estimate may take
DECAY_WALK = 3  # the decay's walk relative to the frictions' (scaled by gamma_0 / mu_s0):
# a walk as small as theirs left it 10 % off after two cycles of exact synthetic data,
# 10 times theirs let it wander in the closed loop (two channels: mu_c ran to its bound)



def _law_and_gradient(theta, speed, nu):
    """The falling law (:func:`hilmpc.physics.bitrock.falling_friction`) at the speed
    magnitude ``speed`` >= 0, and its gradient in theta = (mu_s, mu_c, gamma):
    (e, 1 - e, -(mu_s - mu_c) e |w| / nu_f), e = exp(-gamma |w| / nu_f)."""
    e = ca.exp(-theta[2] * speed / nu)
    return (falling_friction(speed, theta[0], theta[1], theta[2], nu),
            ca.horzcat(e, 1.0 - e, -(theta[0] - theta[1]) * e * speed / nu))


@dataclass(frozen=True)
class IdentifierSettings:
    """Tuning of :class:`RockIdentifier` (SI, friction coefficients dimensionless)."""

    stick_speed: float = 0.2  # [rad/s] |w| below: stuck
    slip_noise: float = 0.003 # std of mu_m about the law while slipping
    breakaway_noise: float = 0.003  # std of the peak about mu_s
    walk: float = 2e-4  # std of the change of mu_s, mu_c per sample (gamma: x gamma_0 / mu)
    prior_spread: float = 0.3  # relative std of the prior
    # relative margin above a stick's peak (see the docstring): the torque a stuck bit
    # holds rises by up to 8 % across the 30 ms from its measurement to the prediction's
    # end (the combined rock, 20 ms loop); 0.1 covers it, and a larger margin gains nothing
    hold_margin: float = 0.1
    # the standard deviations of mu_s added to it while the bit sticks (docstring): one
    # lets a stuck bit hold what the law may still hold; on the combined rock it brings
    # the two-channel figures within their floors, at a small cost on the rock sweeps
    hold_sigmas: float = 1.0
    min_wob_fraction: float = 0.05  # samples with WOB below this x nominal are skipped
    # one sample moves theta at most this many standard deviations of its predicted spread
    # (a larger move is an outlier or a diverging Gauss-Newton iteration)
    step_sigmas: float = 3.0
    breakaway_drop: float = 0.2  # relative torque drop from the peak that still is one
    min_stick_samples: int = 20  # a stick this long held at its peak broke away (docstring)
    batch_samples: int = 32  # the first slip samples fitted as one batch (docstring)
    # the batch's samples dropped at a stick's onset (docstring of RockIdentifier._batch):
    # the estimated bit speed lags the stick by a few periods, and those samples' torque is
    # already a reaction
    batch_drop: int = 3


class RockIdentifier:
    """Recursive estimator of the falling-friction law (module docstring).

    ``omega_row``: the row on the observer state that reads the bit speed relative to
    ``reference_speed`` (the observer's estimate), used when ``speed_sensor`` is False;
    with it the reading's third entry is the measured bit speed [rad/s]."""

    def __init__(self, prior: FallingFriction, bit_radius: float, weight_on_bit: float,
                 omega_row: np.ndarray, reference_speed: float, speed_sensor: bool = False,
                 settings: IdentifierSettings | None = None):
        s = self.settings = settings or IdentifierSettings()
        self.speed_sensor = speed_sensor
        p0 = np.array([prior.static_friction, prior.kinetic_friction, prior.decay])
        self.theta0 = p0
        spread = s.prior_spread * p0
        self.P0 = np.diag(np.square(spread))
        self.mem0 = np.zeros(len(MEMORY) + 2 * s.batch_samples)
        scale = np.array([1.0, 1.0, DECAY_WALK * prior.decay / max(prior.static_friction, 1e-6)])
        self.Q = np.diag(np.square(s.walk * scale))
        self.lo = np.array([0.02, 0.02, 0.05 * prior.decay])
        self.hi = np.array([MAX_FRICTION, MAX_FRICTION, 20.0 * prior.decay])
        nu = prior.reference_speed
        n_read = 3 if speed_sensor else 2
        self.n_readings = n_read

        th = ca.SX.sym("theta", 3)
        P = ca.SX.sym("P", 3, 3)
        mem = ca.SX.sym("mem", self.mem0.size)
        reading = ca.SX.sym("reading", n_read)
        x = ca.SX.sym("x", omega_row.size)
        omega = reading[2] if speed_sensor else \
            reference_speed + ca.mtimes(ca.DM(omega_row).T, x)
        wob = reading[1]
        ok = wob > s.min_wob_fraction * weight_on_bit
        mu_m = ca.fabs(reading[0]) / (ca.fmax(wob, 1e-9) * bit_radius)
        speed = ca.fabs(omega)
        stuck_prev = mem[0] > 0.5
        stuck_now = speed < s.stick_speed
        # a stick ends: a breakaway from the static limit if the torque stays near the
        # peak (the law just above zero speed); a torque that collapsed instead means
        # the reaction unloaded (a rebound, or a misclassified sample): not a breakaway
        released = ca.logic_and(stuck_prev, ca.logic_not(stuck_now))
        # (the release is seen on the estimated speed: on a steep law the torque has
        # collapsed by the first sample that shows it; a stick of at least
        # min_stick_samples whose last stuck sample held the peak broke away too)
        near_peak = (1.0 - s.breakaway_drop) * mem[1]
        breakaway = ca.logic_and(released, ca.logic_or(
            mu_m >= near_peak,
            ca.logic_and(mem[4] >= near_peak, mem[5] >= s.min_stick_samples)))
        slipping = speed > 2.0 * s.stick_speed
        peak = ca.if_else(stuck_now, ca.if_else(stuck_prev, ca.fmax(mem[1], mu_m), mu_m),
                          ca.if_else(breakaway, ca.fmax(mem[1], mu_m), mem[1]))
        r = ca.if_else(breakaway, s.breakaway_noise ** 2, s.slip_noise ** 2)
        # a slipping bit's torque above the static friction believed now refutes that
        # belief: it raises mu_s (the floor below) and says nothing of the slip branch's
        # shape under the old mu_s (fitted, it pushed mu_c up to mu_s)
        fit_slip = ca.logic_and(slipping, mu_m <= th[0])
        use = ca.if_else(ca.logic_and(ok, ca.logic_or(breakaway, fit_slip)), 1.0, 0.0)
        Pp = P + ca.DM(self.Q)
        z = ca.if_else(breakaway, peak, mu_m)
        # iterated extended Kalman update (Gauss-Newton on the law's exponential; the
        # plain one needs many samples when the prior's decay is far off). On the slip
        # branch mu_s may follow the data down until the first breakaway (a prior above a
        # flat law), never up: an upward fit is an extrapolation to zero speed (measured:
        # 1.23 for a true 0.96 from the first 30 ms of slip); up it goes by a breakaway or
        # the bound below. After a breakaway the peaks measure it (down moves alone
        # would ratchet it low: 2.7 % in two synthetic cycles)

        def iterated(static_weight):
            # static_weight 0: mu_s held (not fitted to the slip branch): the gain of the
            # other two alone, M Pp M H' / (H M Pp M H' + r) with M = diag(0, 1, 1), and
            # the covariance of that gain (Joseph form). (Zeroing only mu_s's gradient
            # moved it anyway, through its correlation with the others: from the start-up
            # transient at one speed it ran to 1.34 for a true 0.86, J2 35 %.) A breakaway
            # always fits mu_s
            m = ca.if_else(breakaway, 1.0, static_weight)
            M = ca.diag(ca.vertcat(m, 1.0, 1.0))
            PM = ca.mtimes([M, Pp, M])
            th_i = th
            for _ in range(ITERATIONS):
                law, gradient = _law_and_gradient(th_i, speed, nu)
                H = ca.if_else(breakaway, ca.DM([[1.0, 0.0, 0.0]]), gradient)
                h = ca.if_else(breakaway, th_i[0], law)
                K = ca.mtimes(PM, H.T) / (ca.mtimes([H, PM, H.T]) + r)
                th_i = th + use * K * (z - h - ca.mtimes(H, th - th_i))
            A = ca.DM.eye(3) - use * ca.mtimes(K, H)
            return th_i, ca.mtimes([A, Pp, A.T]) + use * r * ca.mtimes(K, K.T)

        th_joint, P_joint = iterated(1.0)
        th_fixed, P_fixed = iterated(0.0)
        step = s.step_sigmas * ca.sqrt(ca.diag(Pp))
        th_joint = th + ca.fmin(ca.fmax(th_joint - th, -step), step)
        th_fixed = th + ca.fmin(ca.fmax(th_fixed - th, -step), step)
        down = ca.logic_and(th_joint[0] <= th[0], mem[2] < 0.5)
        highest = ca.if_else(ok, ca.fmax(mem[3], mu_m), mem[3])
        th_joint = ca.vertcat(ca.fmax(th_joint[0], highest), th_joint[1], th_joint[2])
        th_i = ca.if_else(down, th_joint, th_fixed)
        P1 = ca.if_else(down, P_joint, P_fixed)
        # a slipping bit's torque is below its static limit (the law falls): a lower
        # bound on mu_s
        th1 = ca.vertcat(ca.if_else(ca.logic_and(ok, slipping), ca.fmax(th_i[0], mu_m),
                                    th_i[0]), th_i[1], th_i[2])
        P1 = 0.5 * (P1 + P1.T)
        th1 = ca.fmin(ca.fmax(th1, ca.DM(self.lo)), ca.DM(self.hi))
        th1 = ca.vertcat(th1[0], ca.fmin(th1[1], th1[0]), th1[2])
        # --- the start: the first slip samples (before any breakaway) as one batch
        onset_of_stick = ca.logic_and(ok, ca.logic_and(stuck_now, ca.logic_not(stuck_prev)))
        th_b, P_b, batch = self._batch(th, mem, ca.logic_and(ok, ca.logic_not(breakaway)),
                                       slipping, onset_of_stick, speed, mu_m, highest, nu)
        add = batch[0]
        th1 = ca.if_else(add, th_b, th1)
        P1 = ca.if_else(add, P_b, P1)
        stuck1 = ca.if_else(ok, ca.if_else(stuck_now, 1.0, 0.0), mem[0])
        # the belief a stick refutes is the one it began under (the floor raises mu_s
        # with every stuck torque: compared with it the stick never refutes anything)
        onset = ca.if_else(onset_of_stick, th[0], mem[MEMORY.index("onset")])
        peak1 = ca.if_else(ok, peak, mem[1])
        count = mem[2] + ca.if_else(ca.logic_and(ok, breakaway), 1.0, 0.0)
        # the floor restarts at a breakaway (a softer rock may follow)
        mem1 = ca.vertcat(stuck1, peak1, count,
                          ca.if_else(ca.logic_and(ok, breakaway), mu_m, highest),
                          ca.if_else(ok, mu_m, mem[4]),
                          ca.if_else(ok, ca.if_else(stuck_now, mem[5] + 1.0, 0.0), mem[5]),
                          onset, *batch[1:])
        refuted = ca.logic_and(stuck1 > 0.5, peak1 > onset + 2.0 * s.breakaway_noise)
        held = ca.fmax(th1[0] + s.hold_sigmas * ca.sqrt(ca.fmax(P1[0, 0], 0.0)),
                       ca.if_else(refuted, (1.0 + s.hold_margin) * peak1, 0.0))
        law_pred = ca.vertcat(ca.if_else(stuck1 > 0.5, held, th1[0]),
                              th1[1], th1[2])
        self.update = ca.Function("rock_update", [th, P, mem, reading, x],
                                  [th1, P1, mem1, law_pred],
                                  ["theta", "P", "mem", "reading", "x"],
                                  ["theta_next", "P_next", "mem_next", "law"])

    def _batch(self, th, mem, ok, slipping, onset_of_stick, speed, mu_m, highest, nu):
        """The start of the identification as one batch (module docstring): the slip
        sample (``ok``: usable and not a breakaway, whose peak is the sequential update's)
        joins the batch while no breakaway has been counted and the batch is not full; at
        the onset of a stick its last ``batch_drop`` samples leave it (the estimated bit
        speed lags the stick by a few periods: their torque is already a reaction; kept,
        measured on the rock sweep's point 18, they pulled mu_s to 1.20 for a true 1.00).
        Then theta is the regularised least-squares fit of the law to every sample in it,

            min  sum_i (mu_i - mu(w_i; theta))^2 / r
                 + (theta - theta_0)' P_0^-1 (theta - theta_0)

        (refitted at every change of the batch: Gauss-Newton from the last estimate, each
        step at most three prior standard deviations, inside the bounds, mu_s >= the
        largest torque seen, mu_c <= mu_s),
        and P its covariance (J' J / r + P_0^-1)^-1. Returns (theta, P, [refitted,
        count, speeds..., torques...]) for the memory."""
        s = self.settings
        n, nb = s.batch_samples, len(MEMORY)
        count = mem[MEMORY.index("batch")]
        add = ca.logic_and(ca.logic_and(ok, slipping),
                           ca.logic_and(mem[2] < 0.5, count < n - 0.5))
        slot = [ca.logic_and(add, ca.fabs(count - i) < 0.5) for i in range(n)]
        speeds = [ca.if_else(slot[i], speed, mem[nb + i]) for i in range(n)]
        torques = [ca.if_else(slot[i], mu_m, mem[nb + n + i]) for i in range(n)]
        drop = ca.logic_and(onset_of_stick, ca.logic_and(mem[2] < 0.5, count > 0.5))
        count1 = ca.if_else(drop, ca.fmax(count - s.batch_drop, 0.0),
                            count + ca.if_else(add, 1.0, 0.0))
        refit = ca.logic_or(add, drop)
        weight = [ca.if_else(count1 > i + 0.5, 1.0, 0.0) / s.slip_noise ** 2
                  for i in range(n)]
        p0_inv = ca.DM(np.linalg.inv(self.P0))
        step_max = ca.DM(3.0 * np.sqrt(np.diag(self.P0)))
        th_b = th
        for _ in range(BATCH_ITERATIONS):
            A = p0_inv
            g = -ca.mtimes(p0_inv, th_b - ca.DM(self.theta0))
            for i in range(n):
                law, H = _law_and_gradient(th_b, speeds[i], nu)
                A = A + weight[i] * ca.mtimes(H.T, H)
                g = g + weight[i] * H.T * (torques[i] - law)
            step = ca.fmin(ca.fmax(ca.solve(A, g), -step_max), step_max)
            th_b = ca.fmin(ca.fmax(th_b + step, ca.DM(self.lo)), ca.DM(self.hi))
            th_b = ca.vertcat(ca.fmax(th_b[0], highest), ca.fmin(th_b[1], th_b[0]), th_b[2])
        P_b = ca.inv(A)
        return th_b, 0.5 * (P_b + P_b.T), [refit, count1, *speeds, *torques]
