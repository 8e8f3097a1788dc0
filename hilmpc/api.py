"""The public Python API: a handful of verbs over the same path the command line takes.

Every verb takes a scenario as a shipped name (``"stick_slip"``), a path to a scenario file,
or a :class:`~hilmpc.config.schema.Scenario` already loaded, and works from any directory.
Results carry their time series in SI units under one signal vocabulary
(:mod:`hilmpc.signals`), their metrics, ``plot()`` (matplotlib figures) and ``save(dir)``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hilmpc.config.loader import apply_overrides, load_model, validate_scenario
from hilmpc.config.loader import load_scenario as _load_scenario_file
from hilmpc.config.phases import hil_phases
from hilmpc.config.schema import ModelDescription, Scenario
from hilmpc.errors import InputError
from hilmpc.hil.cosim import HilResult, run_reference
from hilmpc.hil.fidelity import fidelity as _fidelity
from hilmpc.hil.runner import run_mode
from hilmpc.results import atomic_directory, write_csv, write_json, write_toml
from hilmpc.shipped import resolve
from hilmpc.signals import column, public, unit_of
from hilmpc.version import __version__

ScenarioLike = str | Path | Scenario


def dotted(overrides: dict[str, Any]) -> dict[str, Any]:
    """Keyword overrides as ``--set`` keys: each double underscore a dot
    (``operation__weight_on_bit`` -> ``operation.weight_on_bit``)."""
    return {k.replace("__", "."): v for k, v in overrides.items()}


def load_scenario(name_or_path: ScenarioLike, **overrides: Any) -> Scenario:
    """A validated scenario, with its model, stand and formation inline, in SI units.

    Parameters
    ----------
    name_or_path
        The name of a shipped scenario (``"stick_slip"``, ``"hil_phases"``; ``hilmpc
        examples DIR`` copies them all), a path to a scenario file, or a scenario already
        loaded (returned as a copy with ``overrides`` applied).
    **overrides
        Keys as ``hilmpc run --set`` takes them, a double underscore for each dot:
        ``load_scenario("stick_slip", operation__weight_on_bit="120 kN")``. Values may
        carry units (``"20 ms"``, ``"80 rpm"``).

    Raises
    ------
    hilmpc.errors.InputError
        A missing file, an unknown key or a value out of range, naming the file and key.
    """
    changes = dotted(overrides)
    if isinstance(name_or_path, Scenario):
        if not changes:
            return name_or_path.model_copy(deep=True)
        doc = apply_overrides(name_or_path.model_dump(mode="json", exclude_none=True),
                              changes, name_or_path.name)
        return validate_scenario(doc, name_or_path.name)
    return _load_scenario_file(resolve(str(name_or_path)), changes or None)


def _scenario(scenario: ScenarioLike, overrides: dict | None = None) -> Scenario:
    if isinstance(scenario, Scenario) and not overrides:
        return scenario
    return load_scenario(scenario, **(overrides or {}))


@dataclass
class Result:
    """One run's result.

    Attributes
    ----------
    scenario
        The scenario that ran (resolved: ``save`` writes it as ``scenario.resolved.toml``,
        which ``hilmpc run`` takes to repeat the run).
    t
        Time [s].
    signals
        Time series in SI units, in the public vocabulary (:mod:`hilmpc.signals`):
        ``bit_speed`` [rad/s], ``bit_torque`` [N*m], ``wob`` [N], ...
    metrics
        The figures of the run (as in ``metrics.json`` of ``hilmpc run``).
    kind
        ``"simulation"`` or ``"hil"``.
    raw
        The lower layer's result (:class:`hilmpc.sim.simulate.SimulationResult` or
        :class:`hilmpc.hil.cosim.HilResult`).
    reference
        A HIL run's all-software reference (a ``Result`` of kind ``"reference"``), when it
        was run:
        ``run_hil(..., reference=True)`` or the first ``plot()``, which draws the run
        against it.
    """

    scenario: Scenario
    t: np.ndarray
    signals: dict[str, np.ndarray]
    metrics: dict
    kind: str
    raw: Any = field(repr=False, default=None)
    reference: Any = field(repr=False, default=None)

    @property
    def units(self) -> dict[str, str]:
        """Each signal's SI unit."""
        return {name: unit_of(name) for name in self.signals}

    def to_dataframe(self):
        """The time series as a :class:`pandas.DataFrame` indexed by time [s] (column
        units in ``DataFrame.attrs["units"]``)."""
        import pandas as pd

        frame = pd.DataFrame(self.signals, index=pd.Index(self.t, name="t_s"))
        frame.attrs["units"] = self.units
        return frame

    def plot(self) -> list:
        """The run's figures (:class:`matplotlib.figure.Figure`), as ``hilmpc run`` draws
        them; in a notebook each shows itself when it is the cell's value."""
        if self.kind == "simulation":
            from hilmpc.runner import write_plots

            return write_plots(self.scenario, self.raw, self.metrics, None)
        from hilmpc.hil.runner import hil_figure

        if self.reference is None:
            self.reference = _reference(self.scenario)
        fid = {k: v for k, v in self.metrics.items() if k in ("tracking", "global", "features")}
        name = self.metrics.get("phase") or self.scenario.hil.mode
        return [hil_figure(self.scenario, name, self.raw, self.reference.raw,
                           fid if "tracking" in fid else None)]

    def save(self, directory: str | Path) -> Path:
        """Write ``metrics.json``, ``timeseries.csv`` (SI units in the column names),
        ``scenario.resolved.toml`` and the plots into ``directory``. The directory appears
        only when complete; an earlier result is replaced only while it holds nothing but
        what hilmpc wrote (anything else is refused, never deleted)."""
        out = Path(directory)
        with atomic_directory(out) as tmp:
            cols = {"t_s": self.t}
            cols.update({column(k): v for k, v in self.signals.items()})
            write_csv(tmp / "timeseries.csv", cols)
            from hilmpc.config.loader import resolved_document

            write_toml(tmp / "scenario.resolved.toml",
                       resolved_document(self.scenario, __version__))
            write_json(tmp / "metrics.json", self.metrics)
            for i, fig in enumerate(self.plot()):
                fig.savefig(tmp / f"{fig.get_label() or f'figure_{i + 1}'}.png", dpi=100)
        return out


def _reference(scenario: Scenario) -> Result:
    """The all-software reference of a HIL scenario (the virtual string coupled directly to
    the true BHA and bit) as a Result."""
    raw = run_reference(scenario)
    return Result(scenario, raw.t, public(raw.signals), {}, "reference", raw)


def simulate(scenario: ScenarioLike, model: str | None = None, progress: bool = False,
             **overrides: Any) -> Result:
    """Simulate a drill-string scenario (``kind = "simulation"``) with M0 or M1.

    Parameters
    ----------
    scenario
        Name, path or loaded scenario.
    model
        ``"m0"`` (the finite-element string) or ``"m1"`` (its real-time reduction);
        default the scenario's ``simulation.model``.
    progress
        A progress bar on stderr.
    **overrides
        As :func:`load_scenario` takes them (``simulation__duration="8 s"``).

    Returns
    -------
    Result
        Signals such as ``bit_speed`` [rad/s] and ``bit_torque`` [N*m]; metrics
        ``stick_slip`` (``period_s``, ``severity``, ``stick_time_fraction``, the first two
        torsional frequencies) and ``performance`` (``real_time_factor``).
    """
    from hilmpc.runner import simulation_metrics
    from hilmpc.sim.simulate import build_model
    from hilmpc.sim.simulate import simulate as _simulate

    if model is not None:
        overrides["simulation.model"] = model
    sc = _scenario(scenario, overrides)
    if sc.kind != "simulation":
        raise InputError(sc.name, "kind", f"simulate takes a simulation scenario, not "
                         f"{sc.kind!r} (hilmpc.run runs any kind)")
    t0 = time.perf_counter()
    raw = _simulate(sc, build_model(sc), progress=progress)
    metrics = simulation_metrics(sc, raw, time.perf_counter() - t0)
    return Result(sc, raw.t, public(raw.signals), metrics, "simulation", raw)


def run_hil(scenario: ScenarioLike, phase: str | None = None,
            controller: Callable | None = None, progress: bool | str = False,
            reference: bool = False, **overrides: Any) -> Result:
    """One virtual HIL run of the scenario's ``hil.mode`` (``ideal``, ``naive`` or
    ``predictive``) over its duration: the virtual string above the cut, the BHA on the
    emulated stand, coupled through delayed, noisy measurements and setpoints.

    Parameters
    ----------
    scenario
        A HIL scenario (name, path or loaded).
    phase
        Of a scenario with ``[[hil.phases]]``, the phase to run by its name
        (``"2_stand_elasticity"``); default its first predictive phase, else its first.
    controller
        For the predictive mode, a factory ``(scenario, software_step, emulator) ->``
        :class:`hilmpc.stand.interface.StandController`. Default: the compiled predictive
        controller (:class:`hilmpc.controller.predictive.PredictiveController`, the
        generated C step, built once per model in the cache ``HILMPC_CACHE``).
    progress
        A progress bar on stderr (its label when a string).
    reference
        Also run the all-software reference and put the fidelity figures (tracking at
        the cut, global J2 against the reference, limit-cycle features) into ``metrics``.
    **overrides
        As :func:`load_scenario` takes them (``simulation__duration="3 s"``).

    Returns
    -------
    Result
        Signals ``bit_speed`` [rad/s], ``interface_torque`` [N*m], ...; metrics ``stable``
        and, with ``reference``, the fidelity figures.
    """
    sc = _scenario(scenario, overrides)
    if sc.kind != "hil" or sc.hil is None:
        raise InputError(sc.name, "kind", "run_hil takes a hil scenario")
    if sc.hil.phases:
        phases = dict(hil_phases(sc))
        if phase is None:
            phase = next((n for n, p in phases.items() if p.hil.mode == "predictive"),
                         next(iter(phases)))
        if phase not in phases:
            raise InputError(sc.name, "phase", f"no phase {phase!r} (the phases: "
                             f"{', '.join(phases)})")
        sc = phases[phase]
    elif phase is not None:
        raise InputError(sc.name, "phase", "the scenario has no [[hil.phases]]")
    raw: HilResult = run_mode(sc, controller, progress)
    metrics: dict = {"phase": phase, "mode": sc.hil.mode, "stable": raw.stable,
                     "stopped_at_s": raw.stopped_at}
    ref = None
    if reference:
        start = sc.simulation.analysis_start or 0.5 * sc.simulation.duration
        ref = _reference(sc)
        metrics.update(_fidelity(raw, ref.raw, start))
    return Result(sc, raw.t, public(raw.signals), metrics, "hil", raw, ref)


def run(scenario: ScenarioLike, out: str | Path | None = None, progress: bool = False,
        **overrides: Any) -> dict:
    """What ``hilmpc run`` does: run a scenario of any kind and write its result directory
    (default ``results/<name>/``: ``metrics.json``, time series as CSV and .mat, plots,
    ``scenario.resolved.toml``). A HIL scenario runs each of its phases against the
    all-software reference. Returns the metrics (``metrics["_out"]``: the directory)."""
    from hilmpc.runner import run as _run

    path = scenario if not isinstance(scenario, Scenario) else None
    if path is None:
        raise InputError(scenario.name, None, "hilmpc.run takes a scenario's name or file "
                         "(a loaded scenario: use simulate, run_hil or Result.save)")
    changes = dotted(overrides)
    return _run(resolve(str(path)), out, changes or None, progress=progress)


def sweep(scenario: ScenarioLike, params: Sequence[str] | None = None,
          out: str | Path | None = None, jobs: int = 1, scheduler: str | None = None,
          resume: bool = False, progress: bool = False, retries: int = 1) -> dict:
    """What ``hilmpc sweep`` does: run every point of a parameter grid.

    Parameters
    ----------
    scenario
        Name or path of a scenario (its ``[sweep]`` table gives the grid unless
        ``params`` does).
    params
        ``["key=start:stop:count", "key=v1,v2"]`` as ``--param`` takes them.
    out
        The sweep's directory (default ``results/<name>_sweep``): ``table.csv``,
        ``sweep.json``, ``points/NNN/`` (each a complete run) and plots.
    jobs, scheduler
        Local worker processes, or the address of a running Dask scheduler.
    resume
        Run only the points an interrupted sweep has not finished.
    retries
        How many more times a point that failed runs before it counts as failed.

    Returns
    -------
    dict
        The sweep's summary (``sweep.json``).
    """
    from hilmpc.parameter_sweep import run_sweep

    return run_sweep(resolve(str(scenario)), out, list(params) if params else None,
                     jobs=jobs, scheduler=scheduler, progress=progress, resume=resume,
                     retries=retries)


def generate_controller(scenario: ScenarioLike, out: str | Path, prefix: str = "hilmpc",
                        build: bool = True, fmu: bool = False) -> Path:
    """Generate the scenario's predictive controller as a self-contained C99 project.

    Parameters
    ----------
    scenario
        A HIL scenario with a stand: its ``hil.mode`` or first predictive phase.
    out
        The project's directory (created atomically; ``src/``, ``include/``, a Makefile
        and a CMake build, the rig programs, and a README for the rig engineer).
    prefix
        The C symbols', files' and libraries' prefix, so that two controllers link into
        one program.
    build
        Build it with ``make`` (a C compiler is needed).
    fmu
        Also build the FMI 2.0 co-simulation FMU (needs FMPy).

    Returns
    -------
    Path
        The project's directory.
    """
    from hilmpc.controller.project import build as _build
    from hilmpc.controller.project import controller_scenario, generate

    sc = controller_scenario(_scenario(scenario))
    project = Path(out)
    generate(sc, project, prefix=prefix)
    if build:
        _build(project)
    if fmu:
        from hilmpc.controller.fmu import build_fmu

        build_fmu(project, sc)
    return project


def _model(model: str | Path | ModelDescription) -> ModelDescription:
    if isinstance(model, ModelDescription):
        return model
    text = str(model)
    candidate = resolve(text if text.endswith(".toml") or "/" in text
                        else f"models/{text}.toml")
    return load_model(candidate)


def modes(model: str | Path | ModelDescription, count: int = 5,
          dofs: Sequence[str] = ("torsion",), top: str | None = None,
          bottom: str | None = None) -> dict[str, np.ndarray]:
    """The natural frequencies [Hz] of a model's string (M0, its finite elements).

    Parameters
    ----------
    model
        A model description: a shipped model's name (``"reference_string"``), a path, or
        one loaded (``scenario.model``).
    count
        Modes per DOF family.
    dofs
        DOF families: ``"torsion"``, ``"axial"``, ``"lateral"``.
    top, bottom
        ``"clamped"`` or ``"free"`` (default the model's ``boundary``).

    Returns
    -------
    dict
        Family -> the lowest ``count`` frequencies [Hz].
    """
    from hilmpc.analysis.modes import natural_modes
    from hilmpc.physics.fe import assemble

    desc = _model(model)
    for d in dofs:
        if d not in ("torsion", "axial", "lateral"):
            raise InputError(None, "dofs", f"unknown DOF family {d!r} (torsion, axial, lateral)")
    fe = assemble(desc, list(dofs), top=top or desc.boundary.top,
                  bottom=bottom or desc.boundary.bottom)
    found = natural_modes(fe, count)
    return {fam: found.of_family(fam, count) for fam in dofs}


def well_path(survey: str | Path):
    """The well path of a survey file (CSV or TOML: measured depth, inclination, azimuth)
    by minimum curvature: a :class:`hilmpc.well.path.WellPath` with ``md``, ``north``,
    ``east``, ``tvd`` [m], ``dls`` and positions at any depth (``position(md)``)."""
    from hilmpc.config.survey import read_survey

    return read_survey(resolve(str(survey)))


def torque_drag(survey: str | Path, model: str | Path | ModelDescription,
                bit_depth: float | None = None, mu_cased: float = 0.2, mu_open: float = 0.3,
                shoe: float = 0.0, wob: float = 0.0, torque_on_bit: float = 0.0) -> dict:
    """Soft-string torque and drag (Johancsik) of a model's string in a surveyed well.

    Parameters
    ----------
    survey, model
        The survey file and the model description (names, paths, or loaded).
    bit_depth
        The bit's measured depth [m] (default: the survey's last station).
    mu_cased, mu_open, shoe
        Friction factors above and below the casing shoe's measured depth [m].
    wob, torque_on_bit
        Weight [N] and torque [N*m] on bit, on bottom.

    Returns
    -------
    dict
        Operation (``trip_out``, ``trip_in``, ``rotate_off_bottom``, ``rotate_on_bottom``,
        ...) -> :class:`hilmpc.drag.torque_drag.TorqueDragProfile` (``md``, ``force``
        [N], ``torque`` [N*m], ``hook_load`` [N], ``surface_torque`` [N*m]).
    """
    from hilmpc.drag.study import DragCase, profiles
    from hilmpc.drag.torque_drag import StringLoads

    well = well_path(survey)
    depth = float(well.md[-1]) if bit_depth is None else float(bit_depth)
    string = StringLoads.from_model(_model(model))
    return profiles(well, string, DragCase(depth, mu_cased, mu_open, shoe, wob,
                                           torque_on_bit))


def load_metrics(directory: str | Path) -> dict:
    """The metrics of a result directory written by ``hilmpc run`` or ``Result.save``."""
    path = Path(directory) / "metrics.json"
    if not path.is_file():
        raise InputError(str(path), None, "not found: not a hilmpc result directory")
    return json.loads(path.read_text())
