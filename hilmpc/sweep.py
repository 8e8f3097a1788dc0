"""``hilmpc sweep``: a grid of scenario variants, run in parallel, collected in one table.

Points run in local processes (``--jobs N``) or on an existing Dask cluster
(``--scheduler ADDRESS``, optional extra ``hilmpc[dask]``). Each point writes its own
complete result directory under ``points/``; the sweep directory appears only when every
point has finished (see :func:`hilmpc.results.atomic_directory`).
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hilmpc import __version__
from hilmpc.analysis import plots
from hilmpc.config.loader import (
    apply_overrides,
    load_scenario_document,
    parse_set_value,
    resolved_document,
    split_key_path,
    validate_scenario,
)
from hilmpc.config.schema import SweepParameter
from hilmpc.errors import InputError
from hilmpc.results import atomic_directory, write_json, write_table, write_toml

TABLE_METRICS = ("severity", "stick_time_fraction", "period_s", "torque_bit_mean_Nm",
                 "torque_bit_peak_Nm", "omega_bit_max_rad_s", "limit_cycle")


def parse_param(text: str) -> SweepParameter:
    """``key=start:stop:count`` or ``key=v1,v2,...`` (each a TOML value)."""
    if "=" not in text:
        raise InputError(None, "--param", f"expected key=start:stop:count, got {text!r}")
    key, spec = text.split("=", 1)
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            return SweepParameter(key=key, start=float(a), stop=float(b), count=int(n))
        return SweepParameter(key=key, values=[parse_set_value(v) for v in spec.split(",")])
    except (ValueError, TypeError) as exc:
        raise InputError(None, f"--param {key}", f"cannot read {spec!r}: {exc}") from None


def _run_point(doc: dict, file: str, origins: dict, out: str) -> dict:
    """Worker: validate and run one point (top-level so that it pickles)."""
    from hilmpc.runner import simulation_run

    scenario = validate_scenario(doc, file, origins)
    with atomic_directory(Path(out)) as tmp:
        if scenario.kind == "hil":
            from hilmpc.hil.runner import hil_run

            metrics = hil_run(scenario, tmp)
            series, column = next(Path(tmp).glob("timeseries_*.csv")).name, "bit_speed"
        else:
            metrics = simulation_run(scenario, tmp, progress=False, plots_enabled=False)
            series, column = "timeseries.csv", "omega_bit_rad_s"
        write_toml(tmp / "scenario.resolved.toml", resolved_document(scenario, __version__))
        write_json(tmp / "metrics.json", metrics)
    data = np.loadtxt(Path(out) / series, delimiter=",", skiprows=1, ndmin=2)
    header = (Path(out) / series).read_text().splitlines()[0].split(",")
    return {"metrics": metrics, "t": data[::10, 0], "omega_bit": data[::10, header.index(column)]}


def row_metrics(metrics: dict) -> dict:
    """The table columns of one point: stick-slip features, or HIL stability and fidelity."""
    if "runs" in metrics:
        runs = metrics["runs"]
        # the predictive run is the point's figure; an uncompensated phase beside it
        # (hil.phases) gives the floor to beat on the same rock
        r = next((v for v in runs.values() if v.get("mode") == "predictive"),
                 next(iter(runs.values())))
        naive = next((v for v in runs.values() if v.get("mode") == "naive"), None)
        rock = r.get("info", {}).get("rock") or {}
        ident = r.get("identification") or {}
        extra = {}
        if naive is not None:
            extra.update(uncompensated_J2_bit_speed=naive["global"]["bit_speed"]["J2"],
                         uncompensated_J2_interface_torque=naive["global"]
                         ["interface_torque"]["J2"])
        if "static_friction" in rock.get("true", {}):
            extra.update({f"true_{k}": rock["true"][k] for k in
                          ("static_friction", "kinetic_friction", "decay")})
        if rock.get("identified"):
            extra.update({f"identified_{k}": v for k, v in rock["identified"].items()})
            extra.update({k: ident.get(k) for k in (
                "static_friction_relative_error_max_after",
                "kinetic_friction_relative_error_max_after") if k in ident})
        return {"stable": r["stable"], "stopped_at_s": r["stopped_at_s"],
                "global_J2_bit_speed": r["global"]["bit_speed"]["J2"],
                "global_J2_interface_torque": r["global"]["interface_torque"]["J2"],
                "tracking_J2_interface_speed": r["tracking"]["interface_speed"]["J2"],
                "tracking_J1_s": r["tracking"]["interface_speed"]["J1_s"],
                **{k: r.get("features", {}).get(k) for k in (
                    "period_s_relative_error", "severity_relative_error",
                    "torque_bit_peak_Nm_relative_error")},
                **({"global_J2dyn_interface_force":
                    r["global"]["interface_force"]["J2_dynamic"],
                    "global_J2dyn_wob": r["global"]["wob"]["J2_dynamic"]}
                   if "wob" in r["global"] else {}), **extra}
    ss = metrics["stick_slip"]
    row = {m: ss.get(m) for m in TABLE_METRICS}
    row["real_time_factor"] = metrics["performance"]["real_time_factor"]
    return row


def run_sweep(path: str | Path, out: str | Path | None = None,
              params: list[str] | None = None, overrides: dict | None = None,
              model: str | None = None, jobs: int = 1, scheduler: str | None = None,
              progress: bool = True) -> dict:
    overrides = dict(overrides or {})
    if model is not None:
        overrides["simulation.model"] = model
    doc, origins = load_scenario_document(path, overrides)
    base = validate_scenario(doc, str(path), origins)
    sweep_params = [parse_param(p) for p in params] if params else (
        base.sweep.parameters if base.sweep else [])
    if not sweep_params:
        raise InputError(str(path), "sweep", "no sweep parameters: add [[sweep.parameters]] "
                         "to the scenario or give --param key=start:stop:count")
    keys = [p.key for p in sweep_params]
    monte_carlo = all(p.random for p in sweep_params)
    if monte_carlo:
        if not (base.sweep and base.sweep.samples):
            raise InputError(str(path), "sweep.samples", "a Monte-Carlo study needs samples")
        rng = np.random.default_rng(base.sweep.seed)
        grid = [tuple(float(rng.uniform(p.low, p.high)) for p in sweep_params)
                for _ in range(base.sweep.samples)]
    else:
        grid = list(itertools.product(*[p.points() for p in sweep_params]))
    point_docs, si_values = [], []
    for values in grid:
        d = apply_overrides(doc, dict(zip(keys, values, strict=True)), str(path))
        d.pop("sweep", None)
        # every point is validated before any runs; the table shows the SI values
        resolved = validate_scenario(d, str(path), origins).model_dump(mode="json")
        si_values.append([lookup(resolved, k) for k in keys])
        point_docs.append(d)
    out_dir = Path(out) if out else Path("results") / f"{base.name}_sweep"
    t0 = time.perf_counter()
    with atomic_directory(out_dir) as tmp:
        (tmp / "points").mkdir()
        outs = [str(tmp / "points" / f"{i:03d}") for i in range(len(grid))]
        args = [(d, str(path), origins, o) for d, o in zip(point_docs, outs, strict=True)]
        results = _execute(args, jobs, scheduler, progress)
        table = []
        for i, (values, res) in enumerate(zip(si_values, results, strict=True)):
            row: dict[str, Any] = {"point": i}
            row.update({k: _number(v) for k, v in zip(keys, values, strict=True)})
            row.update(row_metrics(res["metrics"]))
            table.append(row)
        write_table(tmp / "table.csv", table)
        _sweep_plots(table, keys, results, tmp, base.sweep.overlay if base.sweep else None,
                     monte_carlo)
        summary = {"scenario": base.name, "hilmpc_version": __version__, "parameters": keys,
                   "points": len(grid), "wall_time_s": time.perf_counter() - t0,
                   "executor": f"dask:{scheduler}" if scheduler else f"processes:{jobs}",
                   "table": table}
        write_json(tmp / "sweep.json", summary)
    summary["_out"] = str(out_dir)
    return summary


def _number(v):
    return v if isinstance(v, str) else float(v)


def lookup(doc: dict, key: str):
    """Value at a dotted key (``a.b[0].c``) of a nested document."""
    node = doc
    for part in split_key_path(key):
        node = node[part]
    return node


def _execute(args: list[tuple], jobs: int, scheduler: str | None, progress: bool) -> list:
    from tqdm import tqdm

    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise InputError(None, "--scheduler",
                             "dask is not installed (pip install 'hilmpc[dask]')") from None
        with Client(scheduler) as client:
            futures = client.map(_run_point, *zip(*args, strict=True), pure=False)
            return client.gather(futures)
    if jobs <= 1:
        return [_run_point(*a) for a in tqdm(args, disable=not progress, desc="sweep")]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_run_point, *a) for a in args]
        return [f.result() for f in tqdm(futures, disable=not progress, desc="sweep")]


def _sweep_plots(table, keys, results, out: Path, overlay: str | None,
                 monte_carlo: bool = False) -> None:
    numeric = (("severity", "stick_time_fraction", "period_s", "torque_bit_peak_Nm")
               if "severity" in table[0] else
               ("global_J2_bit_speed", "tracking_J2_interface_speed", "stable"))
    if monte_carlo:
        plots.sweep_scatter(table, keys, list(numeric), out / "sweep_scatter.png")
        if "identified_static_friction" in table[0]:
            plots.rock_sweep(table, out / "rock_sweep.png")
    elif len(keys) == 1:
        plots.sweep_lines(table, keys[0], list(numeric), out / "sweep_metrics.png")
        if overlay:
            series = [(f"{keys[0].split('.')[-1]}={row[keys[0]]:g}", r["t"], r["omega_bit"])
                      for row, r in zip(table, results, strict=True)]
            plots.sweep_overlay(series, out / "sweep_omega_bit.png", "bit speed [rad/s]")
    elif len(keys) == 2 and any(isinstance(row[k], str) for row in table for k in keys):
        cat = next(k for k in keys if isinstance(table[0][k], str))
        num = next(k for k in keys if k != cat)
        plots.sweep_lines_by(table, num, cat, list(numeric), out / "sweep_metrics.png")
    elif len(keys) == 2:
        for m in numeric[:2]:
            plots.sweep_map(table, keys[0], keys[1], m, out / f"map_{m}.png")
