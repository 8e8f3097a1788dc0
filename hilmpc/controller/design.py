"""The design of the predictive controller: what the step needs, computed from the
scenario before the first period, and the constants of the step's door and last line.

:class:`ControllerDesign` builds the controller's nominal copy of the hardware (M2
actuator + M3 coupling + specimen with the believed bit law; the *same* FE model and step
function as the emulator, with nominal parameters: :class:`hilmpc.stand.nominal.
NominalStand`) and on it the three parts of the step:

* O3 (:class:`hilmpc.controller.observer.StandObserver`): the observer's model, its
  linearisation at the initial steady state with the prior law, the Kalman gain and
  covariances, the MHE's window matrices, the bit-rock law's identifier;
* O1 (:class:`hilmpc.controller.prediction.DelayPredictor`): the prediction across the loop
  delay, the virtual string's step on the predicted motion and the MPC's free response,
  as CasADi functions;
* O2 (:class:`hilmpc.control.stand_mpc.StandCompensator`): the MPC's impulse response,
  Hessian, unconstrained gain and the QP's independent blocks.

The step itself (the door, O3, O1, O2, the last line: :mod:`hilmpc.controller.predictive`) is
written once, in C (``hilmpc/controller/c/hilmpc_controller.c``); the design's CasADi
functions become its generated functions and its matrices its run-time parameters
(:mod:`hilmpc.controller.functions`).
"""

from __future__ import annotations

import math

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.stand_mpc import StandCompensator, move_response
from hilmpc.controller.observer import StandObserver
from hilmpc.controller.prediction import DelayPredictor
from hilmpc.errors import InputError
from hilmpc.stand.actuator import drive_channels
from hilmpc.stand.channels import LATERAL_CHANNELS
from hilmpc.stand.nominal import NominalStand

__all__ = ["HELD_LIMIT", "MAX_TICKS", "ControllerDesign"]

# the door and the wedges: a clock beyond this many periods is not a clock; a
# result held (non-finite) for longer than HELD_LIMIT periods in a row enters safe mode
MAX_TICKS = 1e12
HELD_LIMIT = 20


class ControllerDesign:
    """The predictive controller's design (module docstring) for ``scenario``, the virtual
    string ``software_step`` and the emulator's builder: its parts ``nominal``, ``o3``,
    ``o1``, ``o2``, and the step's sizes, limits and initial state."""

    def __init__(self, scenario: Scenario, software_step, emulator_builder):
        hil = scenario.hil
        stand = hil.stand
        nominal = self.nominal = NominalStand(scenario, emulator_builder)
        self.Tc, self.nc, self.horizon = nominal.Tc, nominal.nc, hil.mpc_horizon
        self.held, self.effort0, dofs = nominal.held, nominal.effort0, nominal.dofs
        self.n_a = int(round((stand.delays.actuator + hil.compute_delay) / self.Tc))
        # O3; its linearisation of the block (at the initial steady state, with the prior
        # law) gives the MPC its responses too
        self.o3 = StandObserver(scenario, nominal, self.n_a)
        lin = self.o3.linearisation
        self.rock_signals = self.o3.rock_signals
        # the periods a sample can be old (sensor delay and jitter)
        self.sampling_periods = math.ceil((stand.delays.sensor + stand.delays.jitter)
                                          * hil.controller_rate)
        self.o1 = DelayPredictor(scenario, nominal, software_step, self.horizon,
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
                      else hil.mpc_move_weight for d in dofs]), self.horizon)
        self.constrained = hil.mpc_solver != "unconstrained"
        self.x_sw = software_step.x0.copy()  # the virtual string's initial state
        self.blind_time = hil.blind_time
        if hil.blind_time <= stand.delays.sensor + stand.delays.jitter + 2 * self.Tc:
            raise InputError(None, "hil.blind_time", f"{hil.blind_time:g} s must exceed the "
                             "sensor delay and jitter by two control periods (every sample "
                             "would be too old)")
        # the longest gap of samples the observer bridges (beyond it: blind, safe mode)
        self.max_gap = int(math.ceil(hil.blind_time / self.Tc)) + 2
