"""How well a HIL run *can* be judged: the reference's own sensitivity to its rock.

The global fidelity figures (:func:`hilmpc.hil.fidelity.fidelity`) compare a HIL run with
the all-software reference over the transient to the end of its first stick-slip cycle.
A breakaway happens when the torque holding the stuck bit reaches mu_s W R; on some rocks
that torque only touches the limit (a local maximum just below it) before the later rise
that breaks the bit free, and the breakaway time then jumps with the smallest change of
the rock. Measured on point 15 of ``hil_axial_rock_mismatch_sweep`` (static +4.3 %,
kinetic -20 %, decay x1.93): the reference with mu_s x (1 +- 0.0005) is 4.9-5.6 % from
itself in bit-speed J2, x (1 +- 0.001) 9.6 %, x (1 - 0.002) 14 % (on the model's own rock
x (1 +- 0.001) moves it by 0.4 %); the rock load cell's own noise is 0.05 % of that torque
(5 N m of 9.3 kN m) and 0.1 % of the WOB (100 N).

:func:`reference_sensitivity` runs the reference twice more, with the true static
friction scaled by 1 + p and 1 - p, and reports the larger J2 of each against the
nominal one over the same window: a HIL run cannot be expected closer to the reference
than the reference is to itself under a change of the rock that small.
"""

from __future__ import annotations

from hilmpc.config.schema import Scenario
from hilmpc.hil.cosim import run_reference
from hilmpc.hil.fidelity import first_cycle_end, j_scores


def with_static_friction_scaled(scenario: Scenario, factor: float,
                                duration: float | None = None) -> Scenario:
    """A copy of ``scenario`` whose true rock has its static friction times ``factor``
    (every formation layer's too): mu_s,true' = factor (1 + m_s) mu_s; run for
    ``duration`` [s] if given."""
    sc = scenario.model_copy(deep=True)
    m = sc.hil.rock_mismatch
    m.static_friction = factor * (1.0 + m.static_friction) - 1.0
    if duration is not None:
        sc.simulation.duration = duration
    return sc


def reference_sensitivity(scenario: Scenario, ref, relative: float) -> dict:
    """The largest global J2 (bit speed, interface torque) of the reference with the true
    static friction scaled by 1 +- ``relative`` against ``ref`` (the nominal reference,
    :func:`hilmpc.hil.cosim.run_reference`) over ``ref``'s first stick-slip cycle, the
    window of the global fidelity figures."""
    t_end = first_cycle_end(ref.t, ref.signals["omega_bit"])
    win = ref.t <= t_end
    worst = {"bit_speed": 0.0, "interface_torque": 0.0}
    for sign in (1.0, -1.0):
        # only the window is compared: run to its end (and a period past it)
        other = run_reference(with_static_friction_scaled(
            scenario, 1.0 + sign * relative,
            min(scenario.simulation.duration, t_end + 2.0 / scenario.hil.controller_rate)))
        n = min(len(other.t), len(ref.t))
        w = win[:n]
        for key, signal in (("bit_speed", "omega_bit"), ("interface_torque", "torque_cut")):
            j2 = j_scores(ref.signals[signal][:n][w], other.signals[signal][:n][w])["J2"]
            worst[key] = max(worst[key], j2 or 0.0)
    return {"static_friction_relative": relative, "window_s": [0.0, float(t_end)],
            **{f"J2_{k}": v for k, v in worst.items()}}
