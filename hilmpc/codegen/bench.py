"""``hilmpc bench``: the compiled controller's step time on a recorded scenario, beside the
Python controller's on the same scenario.

The scenario's predictive controller (its estimator, qrqp MPC: what the C reproduces)
runs once in Python in the HIL loop, each step timed. The generated project is built
with its default flags and runs the same scenario in the loop (software in the loop,
:class:`hilmpc.codegen.sil.CController`), each step's measurements recorded; then
``hilmpc_bench`` replays that recording from the start (after ``hilmpc_reset``) until at
least ``steps`` steps have run, timing each ``hilmpc_step`` with the monotonic clock. The
recording is the C controller's own loop, so the replay retraces it exactly: a replay of
the Python controller's recording would not, where the loop amplifies the rounding
differences (the lateral channel: tenfold every 35 periods, and the controller fed
measurements that no longer answer its commands soon leaves the loop's normal
operation). The two timings come from one run on one machine: compare their ratio, not
absolute numbers across machines.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from hilmpc.codegen.project import build, controller_scenario, generate
from hilmpc.codegen.sil import c_controller_factory, record
from hilmpc.config.schema import Scenario


def _timed_factory(times: list[float]):
    from hilmpc.hil.predictive import PredictiveController

    class Timed(PredictiveController):
        def step(self, *args):
            t0 = time.perf_counter()
            out = super().step(*args)
            times.append(time.perf_counter() - t0)
            return out

    return Timed


def bench(scenario: Scenario, steps: int = 100_000, workdir: Path | None = None) -> dict:
    """Time the C and the Python controller of ``scenario`` (see the module docstring)."""
    sc = controller_scenario(scenario)
    py_times: list[float] = []
    result, _ = record(sc, _timed_factory(py_times))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(workdir) if workdir else Path(tmp)
        project = root / "c_controller"
        summary = generate(sc, project)
        build(project, target="libhilmpc.so")
        build(project, target="hilmpc_bench")
        c_result, rec = record(sc, c_controller_factory(project))
        rec.write_inputs(project / "recorded.txt")
        proc = subprocess.run([str(project / "hilmpc_bench"), str(project / "recorded.txt"),
                               str(steps)], capture_output=True, text=True, check=True)
    fields = proc.stdout.split()
    c = {fields[i]: float(fields[i + 1]) for i in range(0, len(fields), 2)}
    py = np.array(py_times[10:]) * 1e6  # the first steps build the look-ahead functions
    period_us = 1e6 / sc.hil.controller_rate
    return {
        "scenario": sc.name, "problem": summary, "recorded_steps": len(rec.inputs),
        "stable": result.stable, "c_loop_stable": c_result.stable,
        "c": {"steps": int(c["steps"]), "mean_us": c["mean_us"], "p50_us": c["p50_us"],
              "p99_us": c["p99_us"], "p999_us": c["p999_us"], "max_us": c["max_us"]},
        "python": {"steps": int(py.size), "mean_us": float(py.mean()),
                   "p99_us": float(np.percentile(py, 99)), "max_us": float(py.max())},
        "ratio_mean_python_to_c": float(py.mean() / c["mean_us"]),
        "control_period_us": period_us,
        "fits_period": bool(c["max_us"] < period_us),
        "p999_fraction_of_period": c["p999_us"] / period_us,
    }


def format_report(r: dict) -> str:
    p, c, py = r["problem"], r["c"], r["python"]
    return "\n".join([
        f"{r['scenario']}: controller step (O3 {p['estimator']} + O1 prediction + virtual "
        f"string + O2 MPC)",
        f"  problem: {p['channels']} channel(s), observer {p['observer_states']} states, "
        f"virtual string {p['virtual_string_states']} states, horizon {p['horizon']} "
        f"({p['qp_variables']} QP variables, {p['qp_constraints']} constraints), "
        f"prediction across {p['actuator_delay_periods']} + sensor-delay periods",
        f"  C      ({c['steps']} steps): mean {c['mean_us']:.1f} us, p50 {c['p50_us']:.1f}, "
        f"p99 {c['p99_us']:.1f}, p99.9 {c['p999_us']:.1f}, max {c['max_us']:.1f} us",
        f"  Python ({py['steps']} steps): mean {py['mean_us']:.0f} us, p99 "
        f"{py['p99_us']:.0f} us; ratio of means {r['ratio_mean_python_to_c']:.1f}x",
        f"  control period {r['control_period_us']:.0f} us: p99.9 is "
        f"{100 * r['p999_fraction_of_period']:.1f} % of it; "
        + ("the worst step fits" if r["fits_period"] else "the worst step does NOT fit"),
    ])
