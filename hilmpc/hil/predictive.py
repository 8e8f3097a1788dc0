"""Predictive compensation (effort command): the controller of the HIL loop, O3
estimation, O1 prediction across the loop delay and O2 stand compensation on the
controller's nominal copy of the hardware (M2 actuator + M3 coupling + specimen with the
believed bit law; the *same* FE model and step function as the emulator, with nominal
parameters: :class:`hilmpc.hil.nominal.NominalStand`).

One to six channels, the same code with stacked rows: torsional (coupling torque and
specimen-top speed measured, actuator torque commanded); when the scenario has the axial
DOFs, axial (coupling force and axial speed measured, actuator force commanded); with the
lateral DOFs, per lateral plane the force and the bending moment (coupling force and
moment, specimen-top lateral speed and tilt rate measured, the lateral drive's force and
the tilting head's moment commanded; the rock's bending moments at the bit, when the
stand's rock load cell measures them, are loads held in the model).
Each control period k (time t_k = k T_c), with the measurements sampled at
t_s = t_k - tau_s (placed at their sample time), :meth:`PredictiveController.step` runs

* O3 (:class:`hilmpc.hil.observer.StandObserver`): the observer, kept at the sample
  times, advanced to t_s with the commands that were acting then and corrected (Kalman
  filter or MHE); the bit-rock law identified from the rock load cell's readings;
* O1 (:class:`hilmpc.hil.prediction.DelayPredictor`): the estimate propagated across the
  whole loop delay to the time t_k + tau_a at which the command computed now lands, the
  virtual string's step on the predicted motion (T_des) and the MPC's free response;
* O2 (:class:`hilmpc.control.stand_mpc.StandCompensator`): the MPC over N control
  periods from the predicted state (a failed QP counts a fault).

around them the door and the last line, which are this module's own:
faults are handled on the rig path, never passed to the actuator: a clock that does not
advance or a sample time outside [t_k - blind_time, t_k] is rejected; a non-finite
measurement is rejected (the model carries the estimate until the next good sample), and
a non-finite prediction or command is never sent (the last finite command is held). All
are counted in ``faults``. Estimator divergence (the innovation monitor of O3), running
blind, a gap too long to bridge, an overflow of the estimate or a result held for longer
than ``HELD_LIMIT`` periods make the controller leave the loop for good (``safe_mode``)
and ramp every command to zero at the drive's rate limit: no jump, no NaN. Every command
sent is limited to the drive's rate and amplitude limits from the last one.
"""

from __future__ import annotations

import math

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.stand_mpc import StandCompensator, move_response
from hilmpc.errors import InputError
from hilmpc.hil.actuator import drive_channels
from hilmpc.hil.channels import LATERAL_CHANNELS
from hilmpc.hil.nominal import CommandHistory, NominalStand
from hilmpc.hil.observer import DIVERGED, NIS_WINDOW, OUTLIER, StandObserver
from hilmpc.hil.prediction import DelayPredictor

__all__ = ["HELD_LIMIT", "MAX_TICKS", "NIS_WINDOW", "PredictiveController"]

# the door and the wedges (issue [J]): a clock beyond this many periods is not a clock; a
# result held (non-finite) for longer than HELD_LIMIT periods in a row enters safe mode
MAX_TICKS = 1e12
HELD_LIMIT = 20


class PredictiveController:
    """The Python controller of the HIL loop (module docstring), a
    :class:`hilmpc.hil.interface.StandController`: its parts are ``nominal`` (the
    controller's copy of the stand), ``history`` (the commands sent), ``o3``, ``o1`` and
    ``o2``."""

    def __init__(self, scenario: Scenario, software_step, emulator_builder):
        hil = scenario.hil
        stand = hil.stand
        nominal = self.nominal = NominalStand(scenario, emulator_builder)
        self.Tc, self.nc, self.horizon = nominal.Tc, nominal.nc, hil.mpc_horizon
        self.held, self.effort0, dofs = nominal.held, nominal.effort0, nominal.dofs
        self.n_a = int(round((stand.delays.actuator + hil.compute_delay) / self.Tc))
        self.history = CommandHistory(self.n_a, self.effort0)
        # O3; its linearisation of the block (at the initial steady state, with the prior
        # law) gives the MPC its responses too
        self.o3 = StandObserver(scenario, nominal, self.history)
        lin = self.o3.linearisation
        self.rock_signals = self.o3.rock_signals
        # the periods a sample can be old (sensor delay and jitter)
        self.sampling_periods = math.ceil((stand.delays.sensor + stand.delays.jitter)
                                          * hil.controller_rate)
        self.o1 = DelayPredictor(scenario, nominal, software_step, self.horizon,
                                 longest=self.n_a + self.sampling_periods + 2,
                                 rock_prior=self.o3.rock_prediction())
        # O2: block impulse response of the coupling efforts to command moves
        nx = nominal.nx
        Af = np.block([[lin.A_xx, lin.A_xa], [np.zeros((2 * self.nc, nx)), lin.A_aa]])
        Bf = np.vstack([lin.B_x, lin.B_a])  # (nx + 2 nc, nc)
        channels = drive_channels(stand.actuator, dofs)
        self.limit = np.array([ch.limit for ch in channels])
        self.rate = np.array([ch.rate_limit for ch in channels]) * self.Tc
        # move weight per channel (the lateral channels' own, see Hil.mpc_move_weight_lateral)
        self.o2 = StandCompensator(
            move_response(Af, Bf, lin.C_e, self.horizon), self.limit, self.rate,
            np.array([hil.mpc_move_weight_lateral if d in LATERAL_CHANNELS
                      else hil.mpc_move_weight for d in dofs]), self.horizon, hil.mpc_solver)
        # --- state: the virtual string, the last command, the counters, the door
        self.x_sw = software_step.x0.copy()
        self.safe_mode = False
        self.T_prev = self.effort0.copy()
        self._faults = 0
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

    @property
    def faults(self) -> int:
        """Faults counted: the door's and the last line's, and O3's failed window QPs."""
        return self._faults + self.o3.faults

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        """(mu_s, mu_c, decay) identified so far and the breakaways seen; None without
        the identification."""
        if self.o3.identifier is None:
            return None
        return self.o3.theta.copy(), int(self.o3.mem[2])

    def _ramp_down(self) -> np.ndarray:
        """Safe setpoint: the last commands moved towards zero at the drives' rate limits."""
        cmd = np.sign(self.T_prev) * np.maximum(np.abs(self.T_prev) - self.rate, 0.0)
        self.T_prev = cmd
        self.history.append(cmd)
        return cmd.copy()

    def _solve_mpc(self, error: np.ndarray) -> np.ndarray:
        """O2: the first commands for the free-response error (a failed QP counts)."""
        cmd, solved = self.o2.solve(error, self.T_prev)
        if not solved:
            self._faults += 1
        return cmd

    def step(self, t_k: float, t_sample: float, efforts_meas, speeds_meas, loads_meas=None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(commands, predicted cut speeds, desired interface efforts), one per channel;
        measurements: coupling efforts [N*m, N] and top speeds [rad/s, m/s], and the rock
        load cell's readings when the stand has one: the bit loads of :attr:`held` [N*m],
        then :attr:`rock_signals` (torque [N*m] and weight on bit [N], bit speed [rad/s]
        with the near-bit sensor)."""
        nc, o3 = self.nc, self.o3
        nan = np.full(nc, np.nan)
        efforts_meas = np.atleast_1d(np.asarray(efforts_meas, float))
        speeds_meas = np.atleast_1d(np.asarray(speeds_meas, float))
        # --- the door: the controller's clock must advance; the sample must lie in
        # [t_k - blind_time, t_k] and not before the previous one (else it is rejected)
        k_f = t_k / self.Tc if math.isfinite(t_k) else math.nan
        if not (math.isfinite(k_f) and abs(k_f) < MAX_TICKS) or \
                (self.k_last is not None and round(k_f) <= self.k_last):
            self._faults += 1
            self.time_faults += 1
            return self._hold(), nan, np.zeros(nc)
        k = self.k_last = int(round(k_f))
        fresh = math.isfinite(t_sample) and t_k - self.blind_time <= t_sample <= t_k + 1e-9 \
            and t_sample >= self.t_sample_last
        if not fresh:
            self._faults += 1
            self.time_faults += 1
        else:
            self.t_sample_last = t_sample
        j_s = max(0, int(math.floor(t_sample / self.Tc + 1e-9))) if fresh else o3.j
        # running blind (no good sample for longer than blind_time), or a gap too long to
        # bridge: safe mode, before any work that would grow with the gap
        if not self.safe_mode and (t_k - self.t_good > self.blind_time
                                   or j_s - o3.j > self.max_gap):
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
            if not np.all(np.abs(rock) <= o3.rock_range):  # non-finite, or beyond the range
                self._faults += 1
                rock = None
            else:  # the observer's bit load
                o3.record_torque(j_s, rock[0])
        # O3: advance the observer to the sample time and correct it; a non-finite
        # measurement is rejected (counted) and the model alone carries the estimate
        valid = fresh and bool(np.all(np.isfinite(efforts_meas))
                               and np.all(np.isfinite(speeds_meas)))
        if fresh and not valid:
            self._faults += 1
        o3.advance(j_s)
        if valid:
            used = o3.correct(j_s, np.concatenate([efforts_meas, speeds_meas]), t_sample)
            if used == DIVERGED:  # the innovation monitor: the estimate diverges
                self._enter_safe_mode()
                return self._ramp_down(), nan, np.zeros(nc)
            if used == OUTLIER:  # not a good sample (blind after blind_time of them)
                self._faults += 1
            else:
                self.t_good = t_sample
        # the bit-rock law, identified from the new sample (and the corrected state)
        if rock is not None:
            o3.identify(rock)
        # the measured bit loads: held from their sample on (a bad reading keeps the last)
        if self.held and loads_meas is not None:
            loads_meas = np.asarray(loads_meas, float)
            if np.all(np.isfinite(loads_meas)):
                o3.hold_loads(loads_meas)
            else:
                self._faults += 1
        # a non-finite estimate or covariance (an overflow): safe mode, never a wedge
        if not o3.finite():
            self._enter_safe_mode()
            return self._ramp_down(), nan, np.zeros(nc)
        # O1: predict to the landing time of the command computed now; the free response
        # over the MPC horizon from the predicted state and the virtual string's step on
        # its motion at the end of the landing period: one fused CasADi call
        n_ahead = k + self.n_a - o3.j
        xp, w_hat, x_next, t_des, free = self.o1.predict(
            o3.x, o3.xa, o3.w, self.history.applied_range(o3.j, n_ahead), self.x_sw,
            self.T_prev, o3.rock_prediction())
        # O2: MPC over the horizon from the predicted state (free response + G du)
        cmd = self._solve_mpc(np.repeat(t_des, self.horizon) - free)
        if not (np.all(np.isfinite(cmd)) and np.all(np.isfinite(w_hat))
                and np.all(np.isfinite(xp))):
            self._faults += 1
            return self._hold(), w_hat, t_des  # hold the last finite commands
        self.held_periods = 0
        self.x_sw = np.asarray(x_next, float).ravel()
        cmd = self._limited(cmd)
        self.history.append(cmd)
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
        self.history.append(self.T_prev.copy())
        return self.T_prev.copy()

    def _enter_safe_mode(self) -> None:
        """Leave the loop for good: from now on every command ramps to zero (latched)."""
        if not self.safe_mode:
            self.safe_mode = True
            self._faults += 1
