"""Torque and drag of a model's string in a surveyed well as one study: the soft-string
profile of every operation (:func:`hilmpc.drag.torque_drag.torque_drag`), the broomstick
plot's hook loads, their summary in engineers' units and the figures. The ``hilmpc drag``
command and the ``kind = "torque_drag"`` scenarios both run it.

Rotating on bottom the torque on bit, unless given, is the bit law's at the rig speed,
T = WOB R mu(W), mu the model's falling friction (docs/physics.md), R the bit's radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilmpc.config.schema import ModelDescription, Scenario
from hilmpc.drag.torque_drag import (
    OPERATIONS,
    StringLoads,
    TorqueDragProfile,
    broomstick,
    torque_drag,
)
from hilmpc.physics.bitrock import friction_coefficient
from hilmpc.units import in_unit
from hilmpc.well.path import WellPath


@dataclass(frozen=True)
class DragCase:
    """The inputs of one study (SI): bit depth [m MD], friction factors of the cased hole
    above the shoe [m MD] and of the open hole below, WOB [N] and torque on bit [N*m] on
    bottom, the integration step [m]."""

    bit_depth: float
    mu_cased: float
    mu_open: float
    shoe: float
    wob: float
    torque_on_bit: float
    step: float = 10.0


def bit_law_torque(model: ModelDescription, weight_on_bit: float, rig_speed: float) -> float:
    """T = WOB R mu(W) [N*m]: the torque on bit of the model's falling law at the speed
    ``rig_speed`` [rad/s] with ``weight_on_bit`` [N] (module docstring)."""
    mu = float(friction_coefficient(rig_speed, model.bit.friction))
    return weight_on_bit * 0.5 * model.bit.diameter * mu


def profiles(well: WellPath, string: StringLoads, case: DragCase
             ) -> dict[str, TorqueDragProfile]:
    """The soft-string profile of every operation (:data:`OPERATIONS`) for ``case``."""
    return {op: torque_drag(well, string, case.bit_depth, op, mu_cased=case.mu_cased,
                            mu_open=case.mu_open, shoe=case.shoe, wob=case.wob,
                            torque_on_bit=case.torque_on_bit, step=case.step)
            for op in OPERATIONS}


def surface_loads(result: dict[str, TorqueDragProfile]) -> dict:
    """Hook load [kN] and surface torque [kN*m] per operation."""
    kn, knm = in_unit("kN"), in_unit("kN*m")
    return {"hook_load_kN": {op: p.hook_load * kn for op, p in result.items()},
            "surface_torque_kNm": {op: p.surface_torque * knm for op, p in result.items()}}


def broomstick_depths(bit_depth: float, count: int) -> np.ndarray:
    """The broomstick plot's bit depths [m MD]: ``count`` evenly from bit_depth / count."""
    return np.linspace(bit_depth / count, bit_depth, count)


def scenario_study(scenario: Scenario, out: Path) -> dict:
    """A ``kind = "torque_drag"`` scenario (:class:`hilmpc.config.schema.TorqueDragStudy`)
    into ``out``: ``profiles.png``, ``broomstick.png``, ``broomstick.csv``; returns the
    metrics."""
    from hilmpc.analysis.plots import torque_drag_figures
    from hilmpc.config.survey import read_survey
    from hilmpc.results import write_table
    from hilmpc.version import __version__

    td, op = scenario.torque_drag, scenario.operation
    well = read_survey(td.survey)
    depth = td.bit_depth if td.bit_depth is not None else float(well.md[-1])
    if depth > well.md[-1] + 1e-9:
        from hilmpc.errors import InputError

        raise InputError(None, "torque_drag.bit_depth", f"{depth:g} m is beyond the "
                         f"survey's last station ({well.md[-1]:g} m MD)")
    given = td.torque_on_bit is not None
    tob = td.torque_on_bit if given else bit_law_torque(scenario.model, op.weight_on_bit,
                                                        op.rig_speed)
    case = DragCase(depth, td.friction_cased, td.friction_open, td.shoe, op.weight_on_bit,
                    tob, td.step)
    string = StringLoads.from_model(scenario.model)
    result = profiles(well, string, case)
    depths = broomstick_depths(depth, td.broomstick_depths)
    broom = broomstick(well, string, depths, frictions=tuple(td.broomstick_frictions))
    kn = in_unit("kN")
    stiff = stiff_states(well, scenario, case, result) if td.stiff_string else {}
    torque_drag_figures(result, broom, out, f"{scenario.name}: {scenario.model.name} in "
                        f"{Path(td.survey).name}, bit at {depth:.0f} m MD, mu "
                        f"{td.friction_cased:g} cased / {td.friction_open:g} open, shoe "
                        f"{td.shoe:g} m, WOB {op.weight_on_bit * kn:.0f} kN",
                        stiff={o: v for o, v in stiff.items() if not isinstance(v, str)})
    write_table(out / "broomstick.csv", [
        {"bit_depth_m": float(d), **{f"{o}_mu_{mu:g}_kN": float(h[i] * kn)
                                     for (o, mu), (_, h) in broom.items()}}
        for i, d in enumerate(depths)])
    inc = np.degrees(well.inclination)
    return {"scenario": scenario.name, "hilmpc_version": __version__,
            "survey": td.survey, "model": scenario.model.name, "bit_depth_m": depth,
            "max_inclination_deg": float(inc.max()),
            "max_dls_deg_30m": float(np.max(well.dogleg_severity)),
            "friction_cased": td.friction_cased, "friction_open": td.friction_open,
            "shoe_m": td.shoe, "wob_kN": op.weight_on_bit * kn,
            "torque_on_bit_kNm": tob * in_unit("kN*m"),
            "torque_on_bit_from": "given" if given else "the bit law at the rig speed",
            **surface_loads(result),
            **({"stiff_string": stiff_summary(stiff, result)} if td.stiff_string else {})}


def stiff_states(well: WellPath, scenario: Scenario, case: DragCase,
                 soft: dict[str, TorqueDragProfile]) -> dict:
    """The stiff string's static state (:func:`hilmpc.drag.stiff_string.stiff_string`)
    per operation, or the reason it was not found (a string, with the compression the
    soft string's profile ``soft[op]`` shows there)."""
    from hilmpc.drag.stiff_string import stiff_string
    from hilmpc.errors import RunFailure

    out: dict = {}
    for op in OPERATIONS:
        try:
            out[op] = stiff_string(well, scenario.model, case.bit_depth, op,
                                   mu_cased=case.mu_cased, mu_open=case.mu_open,
                                   shoe=case.shoe, wob=case.wob,
                                   torque_on_bit=case.torque_on_bit,
                                   element_length=scenario.torque_drag.element_length)
        except RunFailure as exc:
            out[op] = (f"{exc}; the soft string is compressed by up to "
                       f"{-min(soft[op].force.min(), 0.0) * in_unit('kN'):.0f} kN there")
    return out


def stiff_summary(stiff: dict, soft: dict[str, TorqueDragProfile]) -> dict:
    """Per operation: the stiff string's hook load [kN] and surface torque [kN*m], and
    each relative to the soft string's; or ``not_found`` with the reason."""
    kn, knm = in_unit("kN"), in_unit("kN*m")
    out = {}
    for op, st in stiff.items():
        if isinstance(st, str):
            out[op] = {"not_found": st}
            continue
        p = soft[op]
        moment = np.hypot(*st.bending_moment.T)
        out[op] = {"hook_load_kN": st.hook_load * kn,
                   "surface_torque_kNm": st.surface_torque * knm,
                   "hook_load_relative_to_soft": st.hook_load / p.hook_load - 1.0,
                   "surface_torque_relative_to_soft":
                   st.surface_torque / p.surface_torque - 1.0 if p.surface_torque else None,
                   "max_bending_moment_kNm": float(moment.max()) * knm,
                   "max_bending_moment_at_m": float(st.element_md[int(np.argmax(moment))]),
                   "iterations": st.iterations}
    return out
