"""Predictive compensation (effort command): the controller of the HIL loop.

One to six channels, the same code with stacked rows: torsional (coupling torque and
specimen-top speed measured, actuator torque commanded); when the scenario has the axial
DOFs, axial (coupling force and axial speed measured, actuator force commanded); with the
lateral DOFs, per lateral plane the force and the bending moment (coupling force and
moment, specimen-top lateral speed and tilt rate measured, the lateral drive's force and
the tilting head's moment commanded; the rock's bending moments at the bit, when the
stand's rock load cell measures them, are loads held in the model).
Each control period k (time t_k = k T_c), with the measurements sampled at
t_s = t_k - tau_s (placed at their sample time), the step runs

* O3: the observer, kept at the sample times, advanced to t_s with the commands that were
  acting then and corrected (Kalman filter, or MHE while every sample lies on the grid);
  the bit-rock law identified from the rock load cell's readings;
* O1: the estimate propagated across the whole loop delay to the time t_k + tau_a at which
  the command computed now lands, the virtual string's step on the predicted motion
  (T_des) and the MPC's free response;
* O2: the MPC over N control periods from the predicted state (its QP by DAQP on the
  independent blocks, only when a limit binds; a failed QP counts a fault);

and around them the door and the last line: faults are handled on the rig path, never
passed to the actuator. A clock that does not advance or a sample time outside
[t_k - blind_time, t_k] is rejected; a non-finite or outlying measurement is rejected
(the model carries the estimate until the next good sample), and a non-finite prediction
or command is never sent (the last finite command is held). All are counted in
``faults``. Estimator divergence (the innovation monitor), running blind, a gap too long
to bridge, an overflow of the estimate or a result held for longer than ``HELD_LIMIT``
periods make the controller leave the loop for good (``safe_mode``) and ramp every
command to zero at the drive's rate limit: no jump, no NaN. Every command sent is limited
to the drive's rate and amplitude limits from the last one.

**The step is written once**: in C, ``hilmpc/controller/c/hilmpc_controller.c``,
the controller that runs on the rig. :class:`PredictiveController` runs that step in the
loop through ctypes: its design (:class:`hilmpc.controller.design.ControllerDesign`) computed in
Python from the scenario, the generated functions compiled once per model
(:mod:`hilmpc.controller.compiled`, the library cached), the design's matrices and tuning
written into its parameters. A change to the step is made in the C alone, and the loop,
the notebooks, the sweeps and the rig run the same code.
"""

from __future__ import annotations

import os

from hilmpc.config.schema import Scenario
from hilmpc.controller.design import HELD_LIMIT, MAX_TICKS, ControllerDesign
from hilmpc.controller.observer import NIS_WINDOW
from hilmpc.controller.sil import CController

__all__ = ["HELD_LIMIT", "MAX_TICKS", "NIS_WINDOW", "PredictiveController", "loop_cflags",
           "loop_compiler"]

# the compiler flags of the loop's controller library: -O1 compiles the generated
# functions in half the time of -O2 (torsion 5.6 against 11.7 s, five channels 14.8
# against 27.9 s) and steps the five-channel loop within 0.3 s per simulated second of it
LOOP_CFLAGS = "-O1"


def loop_cflags() -> str:
    """The compiler flags of the loop's controller library: ``$HILMPC_CFLAGS``, else
    :data:`LOOP_CFLAGS`. (The rig's build is the generated project's own Makefile.)"""
    return os.environ.get("HILMPC_CFLAGS") or LOOP_CFLAGS


def loop_compiler() -> str:
    """The C compiler of the loop's controller library: ``$CC``, else ``cc``."""
    return os.environ.get("CC") or "cc"


class PredictiveController(CController):
    """The predictive controller of the HIL loop (module docstring), a
    :class:`hilmpc.stand.interface.StandController`: the compiled step of ``scenario``'s
    model with its design's parameters; ``design`` holds the parts (``nominal``, ``o3``,
    ``o1``, ``o2``)."""

    def __init__(self, scenario: Scenario, software_step, emulator_builder,
                 cflags: str | None = None):
        from hilmpc.controller.compiled import controller_library

        self.design = ControllerDesign(scenario, software_step, emulator_builder)
        library, params = controller_library(scenario, self.design,
                                             cflags or loop_cflags(), loop_compiler())
        super().__init__(library, self.design.nc, self.design.held,
                         self.design.rock_signals, params=params)
