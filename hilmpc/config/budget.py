"""Resource guards: refuse an absurd run before it starts, with the estimate that says why.

A run costs about (mesh elements) x (time steps); a HIL run also (control periods) x (loop
delay in periods) in the predictive controller. The limits below are far beyond every
shipped scenario (the largest: about 2 000 elements, 10^5 steps, 20 periods of delay)
and well inside what a 24 GiB, 2-core machine finishes:

* ``MAX_ELEMENTS``: finite elements of the string (``ceil(length / element_length)`` per
  section); a 1 mm mesh of a 1 km string (10^6) exhausts the sparse factorisation.
* ``MAX_STEPS``: integration steps of the run (``duration / time_step``; a HIL run's
  emulator, and its reference, take ``controller_rate x emulator_substeps`` per second).
  The time series kept in memory are estimated at ``SERIES_BYTES_PER_STEP``.
* ``MIN_CONTROL_PERIODS``: a HIL run shorter than this many control periods has no
  analysis window.
* ``MAX_DELAY_PERIODS``: the predictive controller predicts across the loop delay, one
  model evaluation per period of it, and keeps a history as long.
* ``MAX_RIG_SPEED``: above 10 000 rpm no drill string is a drill string.
* ``MAX_SWEEP_POINTS``: a sweep larger than this is several studies.
"""

from __future__ import annotations

import math

MAX_ELEMENTS = 20_000
MAX_STEPS = 10_000_000
SERIES_BYTES_PER_STEP = 64 * 8  # about 64 signals of 8 bytes kept per step
MIN_CONTROL_PERIODS = 10
MAX_DELAY_PERIODS = 500
MAX_RIG_SPEED = 10_000 * 2 * math.pi / 60  # rad/s
MAX_SWEEP_POINTS = 10_000


def _gigabytes(steps: float) -> str:
    return f"about {_count(steps * SERIES_BYTES_PER_STEP / 1e9)} GB of time series"


def _count(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else "more than 1e308"


def mesh_elements(model, element_length: float | None) -> int:
    """Finite elements of ``model`` (a :class:`~hilmpc.config.schema.ModelDescription`)
    meshed with at most ``element_length`` [m] (default the model's own)."""
    h = element_length or model.mesh.element_length
    return sum(max(1, math.ceil(s.length / h - 1e-9)) for s in model.sections
               if getattr(s, "kind", "") != "spring")


def check_mesh(model, element_length: float | None,
               key: str = "simulation.element_length") -> None:
    """Raise ``ValueError("key: ...")`` for a mesh beyond ``MAX_ELEMENTS`` (``key``
    names the element length given, else ``model.mesh.element_length``)."""
    n = mesh_elements(model, element_length)
    if n > MAX_ELEMENTS:
        h = element_length or model.mesh.element_length
        raise ValueError(f"{key if element_length else 'model.mesh.element_length'}: "
                         f"{h:g} m gives {n} elements (limit {MAX_ELEMENTS}): choose a "
                         "longer element")


def check_scenario(sc) -> None:
    """Raise ``ValueError("key: problem, estimate")`` for a scenario (a validated
    :class:`~hilmpc.config.schema.Scenario`) beyond the limits of this module."""
    sim, op = sc.simulation, sc.operation
    if abs(op.rig_speed) > MAX_RIG_SPEED:
        raise ValueError(f"operation.rig_speed: {op.rig_speed:.3g} rad/s is beyond "
                         f"{MAX_RIG_SPEED * 60 / (2 * math.pi):.0f} rpm")
    if sc.model is not None:
        check_mesh(sc.model, sim.element_length)
    steps = sim.duration / sim.time_step
    if steps > MAX_STEPS:
        raise ValueError(f"simulation.duration: {sim.duration:g} s in steps of "
                         f"{sim.time_step:g} s is {_count(steps)} steps (limit {MAX_STEPS:.0e}, "
                         f"{_gigabytes(steps)}): shorten the run or lengthen the step")
    hil = sc.hil
    if sc.kind != "hil" or hil is None:
        return
    periods = sim.duration * hil.controller_rate
    emulator_steps = periods * hil.emulator_substeps
    if emulator_steps > MAX_STEPS:
        raise ValueError(f"hil.controller_rate: {hil.controller_rate:g} Hz x "
                         f"{hil.emulator_substeps} emulator substeps over {sim.duration:g} s "
                         f"is {_count(emulator_steps)} emulator steps (limit {MAX_STEPS:.0e}, "
                         f"{_gigabytes(emulator_steps)})")
    if periods < MIN_CONTROL_PERIODS:
        raise ValueError(f"hil.controller_rate: {hil.controller_rate:g} Hz over "
                         f"{sim.duration:g} s is {periods:.3g} control periods (at least "
                         f"{MIN_CONTROL_PERIODS})")
    if hil.stand is None:
        return
    phases = hil.phases or [None]
    for i, ph in enumerate(phases):
        sensor = ph.sensor_delay if ph and ph.sensor_delay is not None else \
            hil.stand.delays.sensor
        actuator = ph.actuator_delay if ph and ph.actuator_delay is not None else \
            hil.stand.delays.actuator
        key = f"hil.phases[{i}]" if ph else "hil.stand.delays"
        mode = ph.mode if ph else hil.mode
        delay = sensor + actuator
        if delay >= 0.5 * sim.duration:
            raise ValueError(f"{key}: a loop delay of {delay:g} s (sensor {sensor:g} s + "
                             f"actuator {actuator:g} s) leaves nothing of a "
                             f"{sim.duration:g} s run (it must be below half of it)")
        if mode == "predictive" and delay * hil.controller_rate > MAX_DELAY_PERIODS:
            raise ValueError(f"{key}: a loop delay of {delay:g} s is "
                             f"{delay * hil.controller_rate:.3g} control periods to predict "
                             f"across (limit {MAX_DELAY_PERIODS})")


def check_sweep_points(count: int) -> None:
    """Raise ``ValueError`` for a sweep of more than ``MAX_SWEEP_POINTS`` points."""
    if count > MAX_SWEEP_POINTS:
        raise ValueError(f"the sweep has {count} points (limit {MAX_SWEEP_POINTS}): split "
                         "it into several studies")
