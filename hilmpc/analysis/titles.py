"""Figure titles that state the physics of a run (what a drilling engineer reads first):
the string's length, the rig speed [rpm], the weight on bit [kN] and the rock, beside the
scenario's name."""

from __future__ import annotations

from pathlib import Path

from hilmpc.config.schema import FallingFriction, Scenario
from hilmpc.units import in_unit


def _law(f: FallingFriction) -> str:
    return (f"mu_s {f.static_friction:.2f}, mu_c {f.kinetic_friction:.2f}, "
            f"decay {f.decay:.2f}")


def rock_description(scenario: Scenario) -> str:
    """The rock drilled: the formation's layers (top to bottom) or the bit law; for a HIL
    scenario the true rock on the stand (``hil.rock_mismatch`` applied)."""
    from hilmpc.stand.rock import prior_friction, true_rock

    sc = true_rock(scenario) if scenario.hil is not None else scenario
    if sc.formation is not None and sc.formation.layers:
        return "rock " + " over ".join(layer.name for layer in sc.formation.layers)
    text = f"rock {_law(sc.model.bit.friction)}"
    if scenario.hil is not None and prior_friction(scenario) != sc.model.bit.friction:
        text += f" (controller's prior {_law(prior_friction(scenario))})"
    return text


def physics_title(scenario: Scenario) -> str:
    """'<name>: <L> m string[ in a <I> deg hole | in <survey>], <rpm> rpm, WOB <kN> kN,
    <rock>' (the hole's inclination said where it is not vertical, a surveyed hole by its
    survey file's name)."""
    op = scenario.operation
    well = scenario.model.well
    inclination = in_unit("deg") * well.inclination
    hole = f" in a {inclination:g} deg hole" if inclination > 0 else ""
    if well.survey is not None:
        hole = f" in {Path(well.survey).stem}"
    return (f"{scenario.name}: {scenario.model.total_length:.0f} m string{hole}, "
            f"{in_unit('rpm') * op.rig_speed:.0f} rpm, WOB {op.weight_on_bit / 1e3:.0f} kN, "
            f"{rock_description(scenario)}")
