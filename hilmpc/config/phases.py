"""The phases of a HIL scenario (``[[hil.phases]]``) as scenarios of their own: each a deep
copy with its mode, causality, rock identification and delays set."""

from __future__ import annotations

from hilmpc.config.schema import Scenario


def hil_phases(scenario: Scenario) -> list[tuple[str, Scenario]]:
    hil = scenario.hil
    if not hil.phases:
        return [(hil.mode, scenario)]
    out = []
    for ph in hil.phases:
        sc = scenario.model_copy(deep=True)
        sc.hil.mode = ph.mode
        if ph.causality:
            sc.hil.causality = ph.causality
        if ph.rock_identification:
            sc.hil.rock_identification = ph.rock_identification
        if sc.hil.stand is not None:
            if ph.actuator_delay is not None:
                sc.hil.stand.delays.actuator = ph.actuator_delay
            if ph.sensor_delay is not None:
                sc.hil.stand.delays.sensor = ph.sensor_delay
        out.append((ph.name, sc))
    return out
