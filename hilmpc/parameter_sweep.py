"""``hilmpc sweep``: a grid of scenario variants, run in parallel, collected in one table.

Points run in this process, in local processes (``--jobs N``) or on a Dask cluster
(``--scheduler ADDRESS``, optional extra ``hilmpc[dask]``), always the same way: the
workers compute and the client writes. A point's task carries its whole document and the
files it names; it returns its result directory as data, which the client writes as it
arrives into ``points/NNN/``, so a worker needs nothing of the client's but the
scheduler's address. The sweep directory appears only when every point has finished (see
:func:`run_sweep`). A failed point is retried (``--retries``), then reported and the
others go on; an interrupted sweep keeps its completed points, and ``hilmpc sweep ...
--resume`` runs only the others. Local worker processes end with their parent.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from hilmpc.analysis import plots
from hilmpc.config.budget import check_sweep_points
from hilmpc.config.loader import (
    apply_overrides,
    load_scenario_document,
    parse_set_value,
    resolve_model_reference,
    resolved_document,
    split_key_path,
    validate_scenario,
)
from hilmpc.config.schema import SweepParameter
from hilmpc.errors import InputError, RunFailure
from hilmpc.results import (
    atomic_directory,
    check_output_directory,
    on_abort,
    replace_directory,
    write_json,
    write_table,
    write_toml,
)
from hilmpc.signals import column
from hilmpc.threads import single_blas_thread
from hilmpc.version import __version__

TABLE_METRICS = ("severity", "stick_time_fraction", "period_s", "bit_torque_mean_Nm",
                 "bit_torque_peak_Nm", "bit_speed_max_rad_s", "limit_cycle",
                 "f1_torsion_hz", "f2_torsion_hz", "period_times_f1", "torque_rig_mean_Nm")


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
    except ValidationError as exc:
        problem = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'value'}: {e['msg']}"
                            for e in exc.errors())
        raise InputError(None, f"--param {key}", f"{spec!r}: {problem}") from None
    except (ValueError, TypeError) as exc:
        raise InputError(None, f"--param {key}", f"cannot read {spec!r}: {exc}") from None


def input_files(doc: Any) -> dict[str, bytes]:
    """The files a point's document names (a survey, a state file to start from: every
    string that is the absolute path of an existing file), with their contents: they
    travel with the point's task, so that a worker needs no file of the client's."""
    found: dict[str, bytes] = {}

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
        elif isinstance(node, str) and node.startswith("/") and node not in found:
            path = Path(node)
            if path.is_file():
                found[node] = path.read_bytes()

    walk(doc)
    return found


def _renamed(node: Any, mapping: dict[str, str]) -> Any:
    """``node`` with every string that is a key of ``mapping`` replaced by its value."""
    if isinstance(node, dict):
        return {k: _renamed(v, mapping) for k, v in node.items()}
    if isinstance(node, list):
        return [_renamed(v, mapping) for v in node]
    return mapping.get(node, node) if isinstance(node, str) else node


def compute_point(doc: dict, file: str, origins: dict,
                  inputs: dict[str, bytes]) -> dict[str, bytes]:
    """Worker: validate and run one point; returns its result directory as data, each
    file's path (relative) and bytes (metrics, time series, final state, plots).

    Top-level so that it pickles. It runs in a temporary directory of the worker's own;
    the files the point names arrive as ``inputs`` (:func:`input_files`) and are written
    there, and the names they had on the client are put back into what it returns. One
    BLAS thread, on a Dask worker too."""
    from hilmpc.runner import simulation_run

    single_blas_thread()
    with tempfile.TemporaryDirectory(prefix="hilmpc-point-") as scratch:
        root = Path(scratch)
        here: dict[str, str] = {}
        for k, (name, data) in enumerate(sorted(inputs.items())):
            local = root / "inputs" / str(k) / Path(name).name
            local.parent.mkdir(parents=True)
            local.write_bytes(data)
            here[name] = str(local)
        back = {v: k for k, v in here.items()}
        scenario = validate_scenario(_renamed(doc, here), file, origins)
        out = root / "point"
        out.mkdir()
        if scenario.kind == "hil":
            from hilmpc.hil.runner import hil_run

            metrics = hil_run(scenario, out)
        else:
            metrics = simulation_run(scenario, out, progress=False, plots_enabled=False)
        write_toml(out / "scenario.resolved.toml",
                   _renamed(resolved_document(scenario, __version__), back))
        write_json(out / "metrics.json", _renamed(metrics, back))
        return {p.relative_to(out).as_posix(): p.read_bytes()
                for p in sorted(out.rglob("*")) if p.is_file()}


def write_point(out: Path, files: dict[str, bytes]) -> None:
    """The client: a point's files (:func:`compute_point`) into its directory ``out``,
    which appears only when complete."""
    with atomic_directory(Path(out)) as tmp:
        for rel, data in files.items():
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)


def _load_point(out: Path) -> dict:
    """A complete point's metrics and its bit speed and torque (every 10th sample) for the
    plots."""
    metrics = json.loads((out / "metrics.json").read_text())
    hil = "runs" in metrics
    series = next(out.glob("timeseries_*.csv")).name if hil else "timeseries.csv"
    speed, torque = column("bit_speed"), column("bit_torque")
    data = np.loadtxt(out / series, delimiter=",", skiprows=1, ndmin=2)
    header = (out / series).read_text().splitlines()[0].split(",")
    return {"metrics": metrics, "t": data[::10, 0],
            "omega_bit": data[::10, header.index(speed)],
            "torque_bit": data[::10, header.index(torque)] if torque in header else None}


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
        sens = metrics.get("reference_sensitivity")
        if sens is not None:  # the reference against itself on a rock changed a little
            extra.update(reference_sensitivity_J2_bit_speed=sens["J2_bit_speed"],
                         reference_sensitivity_static_friction=sens[
                             "static_friction_relative"])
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
                    "bit_torque_peak_Nm_relative_error")},
                # the features judge a limit cycle (docs/hil.md): whether the reference's
                # window holds one, and how many whole cycles it holds
                **{f"reference_{k}": r.get("features", {}).get("reference", {}).get(k)
                   for k in ("cycles", "limit_cycle")},
                **({"global_J2dyn_interface_force":
                    r["global"]["interface_force"]["J2_dynamic"],
                    "global_J2dyn_wob": r["global"]["wob"]["J2_dynamic"]}
                   if "wob" in r["global"] else {}),
                # the lateral channel: J2 of the displacement at the cut, over the window
                # and over the whole run
                **({"global_J2_lateral_cut": r["global"]["lateral_cut"]["J2_vector"],
                    "whole_run_J2_lateral_cut": r["whole_run"]["lateral_cut"]["J2_vector"]}
                   if "lateral_cut" in r["global"] else {}), **extra}
    ss = metrics["stick_slip"]
    row = {m: ss.get(m) for m in TABLE_METRICS}
    row["real_time_factor"] = metrics["performance"]["real_time_factor"]
    return row


def run_sweep(path: str | Path, out: str | Path | None = None,
              params: list[str] | None = None, overrides: dict | None = None,
              model: str | None = None, jobs: int = 1, scheduler: str | None = None,
              progress: bool = True, resume: bool = False, retries: int = 1) -> dict:
    """Run every point of the sweep (``[sweep]`` of the scenario, or ``params``) into
    ``out`` (default ``results/<name>_sweep``): ``points/NNN/`` each a complete run,
    ``table.csv``, ``sweep.json`` and the plots.

    The points are written into ``.<out>.partial`` beside ``out``, which becomes ``out``
    when all are done. An interrupted or failed sweep keeps its completed points there;
    ``resume=True`` runs only the others if the plan (the points' documents) is the same.

    Workers compute, the client writes: each point's task carries its whole document and
    the files it names (:func:`input_files`), and returns its result as data
    (:func:`compute_point`), which the client writes as it arrives (:func:`write_point`).
    A worker needs no file, directory or disk of the client's. A point that fails is
    retried ``retries`` times (on a Dask cluster, where another worker takes it); one that
    still fails is a line of the table and of the log, the others go on, and the sweep
    then ends with a RunFailure, its completed points kept for ``--resume``.
    """
    overrides = dict(overrides or {})
    if model is not None:
        overrides["simulation.model"] = model
    doc, origins = load_scenario_document(path, overrides)
    base = validate_scenario(doc, str(path), origins)
    if base.kind not in ("simulation", "hil"):
        raise InputError(str(path), "kind", f"a {base.kind} scenario cannot be swept (a "
                         "sweep runs simulation or hil scenarios)")
    sweep_params = [parse_param(p) for p in params] if params else (
        base.sweep.parameters if base.sweep else [])
    if not sweep_params:
        raise InputError(str(path), "sweep", "no sweep parameters: add [[sweep.parameters]] "
                         "to the scenario or give --param key=start:stop:count")
    keys = [p.key for p in sweep_params]
    monte_carlo = all(p.random for p in sweep_params)
    count = (base.sweep.samples or 0) if monte_carlo and base.sweep else \
        math.prod(len(p.values) if p.values is not None else p.count or 1
                  for p in sweep_params)
    try:
        check_sweep_points(count)
    except ValueError as exc:
        raise InputError(str(path), "sweep", str(exc)) from None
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
        # a point's file values (a survey, a state file) are relative to the scenario,
        # as in the file itself
        d, _ = resolve_model_reference(
            apply_overrides(doc, dict(zip(keys, values, strict=True)), str(path)), Path(path))
        d.pop("sweep", None)
        # every point is validated before any runs; the table shows the SI values
        resolved = validate_scenario(d, str(path), origins).model_dump(mode="json")
        si_values.append([lookup(resolved, k) for k in keys])
        point_docs.append(d)
    out_dir = Path(out) if out else Path("results") / f"{base.name}_sweep"
    plan = {"scenario": base.name, "hilmpc_version": __version__, "parameters": keys,
            "points": [hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode())
                       .hexdigest()[:16] for d in point_docs]}
    t0 = time.perf_counter()
    work = _working_directory(out_dir, plan, resume, str(path))
    outs = [work / "points" / f"{i:03d}" for i in range(len(grid))]
    todo = [(i, (d, str(path), origins, input_files(d)), o)
            for i, (d, o) in enumerate(zip(point_docs, outs, strict=True))
            if not (o / "metrics.json").is_file()]
    def keep_or_remove() -> None:
        done = sum((o / "metrics.json").is_file() for o in outs)
        if done:
            print(f"hilmpc: {done} of {len(outs)} points are kept in {work}/: the same "
                  "command with --resume runs only the others", file=sys.stderr)
        else:
            shutil.rmtree(work, ignore_errors=True)

    try:
        with on_abort(keep_or_remove):
            run = _execute(todo, jobs, scheduler, progress, retries)
    except BaseException:
        keep_or_remove()
        raise
    failed = run["failed"]
    results = [None if i in failed else _load_point(o) for i, o in enumerate(outs)]
    table = []
    for i, (values, res) in enumerate(zip(si_values, results, strict=True)):
        row: dict[str, Any] = {"point": i}
        row.update({k: _number(v) for k, v in zip(keys, values, strict=True)})
        if res is None:
            row["failed"] = failed[i]
        else:
            row.update(row_metrics(res["metrics"]))
        table.append(row)
    write_table(work / "table.csv", table)
    if failed:
        for i, message in sorted(failed.items()):
            print(f"hilmpc: sweep point {i:03d} failed: {message}", file=sys.stderr)
        keep_or_remove()
        raise RunFailure(f"{len(failed)} of {len(outs)} sweep points failed (table.csv in "
                         f"{work} says which); --resume runs them again")
    _sweep_plots(table, keys, results, work, base.sweep.overlay if base.sweep else None,
                 monte_carlo)
    summary = {"scenario": base.name, "hilmpc_version": __version__, "parameters": keys,
               "points": len(grid), "resumed_points": len(grid) - len(todo),
               "retried_points": run["retried"], "wall_time_s": time.perf_counter() - t0,
               "executor": f"dask:{scheduler}" if scheduler else f"processes:{jobs}",
               "table": table}
    write_json(work / "sweep.json", summary)
    replace_directory(work, out_dir)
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


def _working_directory(out_dir: Path, plan: dict, resume: bool, file: str) -> Path:
    """``.<out>.partial`` beside ``out`` with ``plan.json``: kept from an interrupted
    sweep of the same plan if ``resume``, else made afresh (a previous one, hilmpc's own,
    replaced)."""
    check_output_directory(out_dir)
    work = out_dir.with_name(f".{out_dir.name}.partial")
    previous = work / "plan.json"
    if work.exists() and not previous.is_file():
        raise InputError(str(work), None, "is in the way of the sweep's working directory "
                         "and is not one: move it away")
    if resume:
        if not previous.is_file():
            raise InputError(file, "--resume", f"no interrupted sweep in {work} to resume")
        if json.loads(previous.read_text()) != plan:
            raise InputError(file, "--resume", f"the interrupted sweep in {work} has other "
                             "points (scenario, parameters or version changed): run without "
                             "--resume to start afresh")
        for stale in (work / "points").glob(".*.partial-*"):
            shutil.rmtree(stale, ignore_errors=True)
        return work
    if work.exists():
        shutil.rmtree(work)
    try:
        (work / "points").mkdir(parents=True)
    except OSError as exc:
        raise InputError(str(out_dir), "--out", f"cannot write in {out_dir.parent}: "
                         f"{exc.strerror or exc}") from None
    write_json(previous, plan)
    return work


def _worker_init(parent: int) -> None:
    """A sweep worker: leaves interrupts to its parent (which ends it) and ends itself
    when the parent is gone (killed with -9, say), checked twice a second; one BLAS
    thread (:mod:`hilmpc.threads`)."""
    single_blas_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _suspicious(dask_scheduler, keys: list) -> int:
    """On the scheduler: how many times the workers running these tasks died."""
    tasks = dask_scheduler.tasks
    return sum(getattr(tasks[k], "suspicious", 0) for k in keys if k in tasks)


def _execute(tasks: list[tuple], jobs: int, scheduler: str | None, progress: bool,
             retries: int) -> dict:
    """Compute each task ``(index, arguments of compute_point, directory)`` in this
    process, in ``jobs`` local worker processes or on a Dask cluster, and write each
    result as it arrives. Returns ``{"failed": {index: message}, "retried": count}``.

    A point that raises is submitted again up to ``retries`` times, then recorded as
    failed; bad input (InputError) and interrupts end the sweep. A local worker that dies
    is one :class:`~hilmpc.errors.RunFailure` (the pool cannot go on); on a Dask cluster
    the scheduler gives the point to another worker (counted as retried)."""
    from tqdm import tqdm

    failed: dict[int, str] = {}
    retried = 0
    bar = tqdm(total=len(tasks), disable=not progress, desc="sweep", unit="point",
               postfix={"failed": 0, "running": 0})

    def done(index: int, out: Path, files: dict | None, error: BaseException | None,
             tries: int, running: int) -> bool:
        """Record one finished attempt (``running``: the points still in hand); True when
        the point needs another."""
        nonlocal retried
        if error is None:
            write_point(out, files)
        elif isinstance(error, (InputError, KeyboardInterrupt)):
            raise error
        elif tries <= retries:
            retried += 1
            return True
        else:
            failed[index] = f"{type(error).__name__}: {error}".replace("\n", " ")
        bar.update(1)
        bar.set_postfix(failed=len(failed), running=running)
        return False

    try:
        if scheduler:
            retried += _execute_dask(tasks, scheduler, done)
        elif jobs <= 1:
            for index, args, out in tasks:
                tries = 0
                while True:
                    tries += 1
                    try:
                        files, error = compute_point(*args), None
                    except Exception as exc:  # a failed point; done() sorts it out
                        files, error = None, exc
                    if not done(index, out, files, error, tries, 0):
                        break
        else:
            _execute_pool(tasks, jobs, done)
    finally:
        bar.close()
    return {"failed": failed, "retried": retried}


def _execute_pool(tasks: list[tuple], jobs: int, done) -> None:
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init,
                               initargs=(os.getpid(),))

    def kill_workers() -> None:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.kill()

    finished = False
    try:
        with on_abort(kill_workers):
            pending = {pool.submit(compute_point, *args): (index, args, out, 1)
                       for index, args, out in tasks}
            while pending:
                future = next(as_completed(pending))
                index, args, out, tries = pending.pop(future)
                error = future.exception()
                if isinstance(error, BrokenProcessPool):
                    raise error
                if done(index, out, None if error else future.result(), error, tries,
                        min(jobs, len(pending))):
                    pending[pool.submit(compute_point, *args)] = (index, args, out,
                                                                  tries + 1)
        finished = True
    except BrokenProcessPool:
        raise RunFailure("a sweep worker process died (killed, or out of memory)") from None
    finally:
        if not finished:
            kill_workers()
        pool.shutdown(wait=True, cancel_futures=True)


def _execute_dask(tasks: list[tuple], scheduler: str, done) -> int:
    """The tasks on the Dask cluster at ``scheduler``; results streamed back as they
    complete and released once written. Returns how many times a worker died under a
    point (the scheduler gave it to another)."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise InputError(None, "--scheduler",
                         "dask is not installed (pip install 'hilmpc[dask]')") from None
    lost = 0
    with Client(scheduler) as client:
        slots = max(1, sum(w.get("nthreads", 1)
                           for w in client.scheduler_info()["workers"].values()))
        def submit(args):
            return client.submit(compute_point, *args, pure=False)

        pending = {submit(args): (index, args, out, 1) for index, args, out in tasks}
        stream = dask_completed(list(pending))
        for future in stream:
            index, args, out, tries = pending.pop(future)
            lost += client.run_on_scheduler(_suspicious, keys=[future.key])
            error = future.exception() if future.status == "error" else None
            files = None if error else future.result()
            future.release()
            if done(index, out, files, error, tries, min(slots, len(pending))):
                again = submit(args)
                pending[again] = (index, args, out, tries + 1)
                stream.add(again)
    return lost


def _sweep_plots(table, keys, results, out: Path, overlay: str | None,
                 monte_carlo: bool = False) -> None:
    numeric = (("severity", "stick_time_fraction", "period_s", "bit_torque_peak_Nm")
               + (("torque_rig_mean_Nm",) if table[0].get("torque_rig_mean_Nm") is not None
                  else ())
               if "severity" in table[0] else
               ("global_J2_bit_speed", "tracking_J2_interface_speed", "stable")
               + (("global_J2_lateral_cut", "whole_run_J2_lateral_cut")
                  if "global_J2_lateral_cut" in table[0] else ()))
    if monte_carlo:
        plots.sweep_scatter(table, keys, list(numeric), out / "sweep_scatter.png")
        if "identified_static_friction" in table[0]:
            plots.rock_sweep(table, out / "rock_sweep.png")
    elif len(keys) == 1:
        plots.sweep_lines(table, keys[0], list(numeric), out / "sweep_metrics.png")
        if overlay:
            series = [(plots.value_label(keys[0], row[keys[0]]), r["t"],
                       r["omega_bit"], r.get("torque_bit"))
                      for row, r in zip(table, results, strict=True)]
            plots.sweep_overlay(series, out / "sweep_omega_bit.png")
    elif len(keys) == 2 and any(isinstance(row[k], str) for row in table for k in keys):
        cat = next(k for k in reversed(keys) if isinstance(table[0][k], str))
        num = next(k for k in keys if k != cat)
        plots.sweep_lines_by(table, num, cat, list(numeric), out / "sweep_metrics.png")
        if overlay and len(table) <= 8:
            series = [(", ".join(plots.value_label(k, row[k]) for k in keys), r["t"],
                       r["omega_bit"], r.get("torque_bit"))
                      for row, r in zip(table, results, strict=True)]
            plots.sweep_overlay(series, out / "sweep_omega_bit.png")
    elif len(keys) == 3 and "simulation.initial_state" in keys:
        kx, ky = (k for k in keys if k != "simulation.initial_state")
        plots.regime_map(table, kx, ky, "simulation.initial_state", out / "regime_map.png")
    elif len(keys) == 2:
        maps = numeric[:2] + (("period_times_f1",) if "period_times_f1" in table[0] else ())
        for m in maps:
            plots.sweep_map(table, keys[0], keys[1], m, out / f"map_{m}.png")
