"""``hilmpc run``: a scenario file in, a complete result directory out."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import scipy.io

from hilmpc.analysis import plots
from hilmpc.analysis.animation import twist_animation
from hilmpc.analysis.drilling import drilling_metrics
from hilmpc.analysis.modes import bha_span_frequencies, natural_modes, torsional_frequencies
from hilmpc.analysis.reduction_report import reduction_error
from hilmpc.analysis.stick_slip import stick_slip_metrics
from hilmpc.analysis.titles import physics_title
from hilmpc.config.loader import (
    apply_overrides,
    load_model,
    load_scenario_document,
    resolved_document,
    validate_scenario,
)
from hilmpc.config.schema import ModelDescription, Scenario
from hilmpc.errors import InputError
from hilmpc.physics.fe import assemble
from hilmpc.physics.structure import StructuralModel
from hilmpc.results import atomic_directory, write_csv, write_json, write_table, write_toml
from hilmpc.signals import column, public
from hilmpc.sim.initial import write_state
from hilmpc.sim.simulate import SimulationResult, build_model, simulate
from hilmpc.version import __version__


def load(path: str | Path, overrides: dict | None = None,
         model: str | None = None) -> tuple[Scenario, Path]:
    """Validated scenario with ``--set`` overrides and an optional ``--model`` choice."""
    overrides = dict(overrides or {})
    if model is not None:
        overrides["simulation.model"] = model
    doc, origins = load_scenario_document(path, overrides)
    return validate_scenario(doc, str(path), origins), Path(path)


def run(path: str | Path, out: str | Path | None = None, overrides: dict | None = None,
        model: str | None = None, progress: bool = True, controller: str = "c") -> dict:
    """Run a scenario file and write its result directory; returns the metrics.
    ``controller``: HIL runs step the predictive controller's C step in the loop
    (``"c"``) or its FMU (``"fmu"``)."""
    scenario, spath = load(path, overrides, model)
    out_dir = Path(out) if out else Path("results") / scenario.name
    with atomic_directory(out_dir) as tmp:
        if scenario.kind == "frequency_vs_length":
            metrics = frequency_study(scenario, spath, tmp)
        elif scenario.kind == "torque_drag":
            from hilmpc.drag.study import scenario_study

            metrics = scenario_study(scenario, tmp)
        elif scenario.kind == "hil":
            from hilmpc.hil.runner import hil_run

            metrics = hil_run(scenario, tmp, controller=controller, progress=progress)
        else:
            metrics = simulation_run(scenario, tmp, progress=progress)
        write_toml(tmp / "scenario.resolved.toml", resolved_document(scenario, __version__))
        write_json(tmp / "metrics.json", metrics)
    metrics["_out"] = str(out_dir)
    return metrics


def simulation_run(scenario: Scenario, out: Path, progress: bool = True,
                   plots_enabled: bool | None = None) -> dict:
    sim = scenario.simulation
    t_wall = time.perf_counter()
    model = build_model(scenario)
    result = simulate(scenario, model, progress=progress)
    metrics = simulation_metrics(scenario, result, time.perf_counter() - t_wall)
    write_timeseries(result, out)
    write_state(out / "final_state.npz", result.final_state, result.state_signature,
                sim.duration)
    if model.name == "m1":
        m0 = StructuralModel.full(model.fe)
        rep = reduction_error(m0, model)
        omega, y0, y1 = rep.pop("_frd")
        metrics["reduction"] = rep
        if plots_enabled if plots_enabled is not None else scenario.outputs.plots:
            plots.reduction_admittance(omega, y0, y1, out / "reduction_admittance.png",
                                       f"{scenario.name}: interface admittance, M0 vs M1")
    if plots_enabled if plots_enabled is not None else scenario.outputs.plots:
        write_plots(scenario, result, metrics, out)
    return metrics


def simulation_metrics(scenario: Scenario, result: SimulationResult, wall: float) -> dict:
    """The metrics of a simulation run (``metrics.json``): the stick-slip features over
    the analysis window (:func:`hilmpc.analysis.stick_slip.stick_slip_metrics`), the
    string's first torsional modes beside the period, the surface torque, the drilling
    metrics on a formation, and the run's speed (``wall`` [s] of wall time)."""
    sim = scenario.simulation
    start = sim.analysis_start if sim.analysis_start is not None else 0.5 * sim.duration
    s = result.signals
    metrics = {
        "scenario": scenario.name,
        "hilmpc_version": __version__,
        "model": result.model_info,
        "stick_slip": stick_slip_metrics(result.t, s["omega_bit"], s["torque_bit"],
                                         s["stick"], start),
        "performance": {"wall_time_s": wall, "simulated_s": sim.duration,
                        "real_time_factor": sim.duration / wall},
    }
    metrics["stick_slip"].update(torsional_mode_metrics(scenario.model,
                                                        metrics["stick_slip"].get("period_s")))
    if "torque_rig" in s:  # the surface torque, over the analysis window
        rig = s["torque_rig"][result.t >= start]
        metrics["stick_slip"].update(torque_rig_mean_Nm=float(np.mean(rig)),
                                     torque_rig_peak_Nm=float(np.max(np.abs(rig))))
    drilling = drilling_metrics(result.t, s, scenario.formation, scenario.model.bit.diameter)
    if drilling:
        metrics["drilling"] = drilling
    return metrics


def write_timeseries(result: SimulationResult, out: Path) -> None:
    """``timeseries.csv`` and ``timeseries.mat``: every signal in the public vocabulary with
    its SI unit in the column's name (:func:`hilmpc.signals.column`); the .mat also holds
    the twist field."""
    cols = {"t_s": result.t}
    for k, v in public(result.signals).items():
        cols[column(k)] = v
    write_csv(out / "timeseries.csv", cols)
    mat = {k: np.asarray(v) for k, v in cols.items()}
    mat.update(field_t_s=result.field_t, twist_rad=result.twist, node_x_m=result.node_x)
    scipy.io.savemat(out / "timeseries.mat", mat, do_compression=True, long_field_names=True)


def _in(out: Path | None, name: str) -> Path | None:
    return None if out is None else out / name


def _named(name: str, fig):
    """The figure labelled with its file's stem (``Result.save`` names its PNG so)."""
    fig.set_label(name)
    return fig


def write_plots(scenario: Scenario, result: SimulationResult, metrics: dict,
                out: Path | None) -> list:
    """The run's figures (stick-slip time series, its last cycles, the drilling and lateral
    panels on a formation), saved as PNG into ``out`` unless it is None (and the twist
    animation, ``twist.gif``, when asked for and ``out`` is given); returns the figures."""
    s, t = result.signals, result.t
    title = f"{physics_title(scenario)} ({result.model_info['name'].upper()})"
    figures = [_named("stick_slip", plots.stick_slip_timeseries(
        t, s, _in(out, "stick_slip.png"), title))]
    ss = metrics["stick_slip"]
    period = ss.get("period_s")
    if period:
        t1 = t[-1]
        figures.append(_named("stick_slip_zoom", plots.stick_slip_timeseries(
            t, s, _in(out, "stick_slip_zoom.png"), f"{title}: last cycles",
            window=(max(0.0, t1 - 4 * period), t1))))
    if "drilling" in metrics:
        spans = metrics["drilling"].get("phases", [])
        if "depth" in s:
            figures.append(_named("drilling", plots.drilling_timeseries(
                t, s, spans, _in(out, "drilling.png"), title)))
        if "y_cut" in s:
            figures.append(_named("lateral_spectrum", plots.lateral_spectrum(
                t, s, spans, _in(out, "lateral_spectrum.png"),
                f"{title}:\nlateral motion at the cut (2)",
                bha_span_frequencies(scenario.model, scenario.operation.weight_on_bit, 3))))
    if scenario.outputs.animation and out is not None:
        if period:
            t1 = result.field_t[-1]
            t0 = t1 - period
        else:
            t0, t1 = result.field_t[0], result.field_t[-1]
        n = twist_animation(result.field_t, result.twist, result.node_x, t0, t1,
                            scenario.outputs.animation_frames, out / "twist.gif",
                            f"{physics_title(scenario)}:\ntwist through one cycle",
                            cut_x=scenario.model.cut,
                            speed=(t, s["omega_bit"], s["stick"]) if "stick" in s else None)
        metrics["animation"] = {"file": "twist.gif", "frames": n, "t_start_s": t0,
                                "t_end_s": t1}
    return figures


def torsional_mode_metrics(model: ModelDescription, period: float | None) -> dict:
    """The string's first two torsional natural frequencies (M0, rig clamped, bit free:
    the stick-slip cycle's candidates) and the stick-slip period in units of the first
    mode's period, period x f1: near 1 the cycle rides the first mode, near f1 / f2 the
    second."""
    f1, f2 = (float(v) for v in torsional_frequencies(model, 2))
    return {"f1_torsion_hz": f1, "f2_torsion_hz": f2,
            "period_times_f1": period * f1 if period else None}


def frequency_study(scenario: Scenario, spath: Path, out: Path) -> dict:
    """First torsional frequencies against the length of one section (rig clamped, bit free)."""
    st = scenario.study
    base = scenario.model.model_dump(mode="json")
    rows, freqs = [], []
    for L in st.lengths:
        doc = apply_overrides(base, {f"sections[{st.section}].length": L}, str(spath))
        doc.pop("cut_position", None)
        model = ModelDescription.model_validate(doc)
        f = torsional_frequencies(model, st.count)
        freqs.append(f)
        rows.append({"length_m": L, **{f"f{k + 1}_hz": float(v) for k, v in enumerate(f)}})
    specimen_hz = None
    if st.specimen:
        spec_path = (spath.parent / st.specimen).resolve()
        if not spec_path.is_file():
            raise InputError(str(spath), "study.specimen", f"model file not found: {st.specimen}")
        spec = load_model(spec_path)
        fe = assemble(spec, ("torsion",), top=spec.boundary.top, bottom=spec.boundary.bottom)
        specimen_hz = float(natural_modes(fe, 1).of_family("torsion", 1)[0])
    write_table(out / "frequencies.csv", rows)
    plots.frequency_vs_length(np.array(st.lengths), np.array(freqs),
                              out / "frequency_vs_length.png", specimen_hz,
                              f"{scenario.name}: first torsional frequencies")
    ratio = specimen_hz / freqs[0][0] if specimen_hz else None
    return {"scenario": scenario.name, "hilmpc_version": __version__, "lengths": rows,
            "specimen_first_torsional_hz": specimen_hz,
            "specimen_over_shortest_string_first_hz": ratio}
