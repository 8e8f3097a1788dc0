"""The controller step's time under hostile timing and input, beside the
nominal step's, in one run: the torsional controller of ``hil_phases`` (its own estimator,
the MPC QP by DAQP) recorded over 1.5 s, then each variant of
:func:`hilmpc.rig.hostile.hostile_inputs` replayed by ``hilmpc_bench`` (the recording
replayed from a reset until ``--steps`` steps have run), wall and thread CPU time per
step. (The step exists once, in C: there is no Python step to time.)

The figure of the issue is the ratio of each case's p99 to the nominal p99, taken in the
same run (these machines are shared: compare ratios, not absolute numbers).

    python benchmarks/bench_hostile.py [--steps 30000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from hilmpc.bench import c_step_times
from hilmpc.config.loader import load_scenario
from hilmpc.controller.project import build, controller_scenario, generate
from hilmpc.hil.record import record
from hilmpc.rig.hostile import CASES, hostile_inputs

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30000, help="C steps per case")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    sc = controller_scenario(load_scenario(ROOT / "scenarios/hil_phases.toml", {
        "simulation.duration": 1.5, "simulation.analysis_start": 0.75}))
    _, rec = record(sc)
    rows = np.array(rec.inputs)
    Tc = 1.0 / sc.hil.controller_rate
    cases = {"nominal": rows, **hostile_inputs(rows, Tc)}
    assert set(cases) == {"nominal", *CASES}
    report: dict = {"scenario": sc.name, "estimator": sc.hil.estimator,
                    "mpc_solver": sc.hil.mpc_solver, "recorded_steps": len(rows), "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        project = Path(tmp) / "torsion"
        generate(sc, project)
        build(project, cflags="-O2 -DHILMPC_PROFILE", target="hilmpc_bench")
        for name, data in cases.items():
            path = Path(tmp) / f"{name}.txt"
            np.savetxt(path, data, fmt="%.17g")
            c = c_step_times(project, path, args.steps)
            report["cases"][name] = {
                "c_wall_p99_us": c["p99_us"], "c_cpu_p50_us": c["cpu_p50_us"],
                "c_cpu_p99_us": c["cpu_p99_us"], "c_cpu_max_us": c["cpu_max_us"],
                "c_qp_fraction": c["qp_fraction"],
                **{f"c_{k}_cpu_p99_us": c[f"{k}_cpu_p99_us"]
                   for k in ("estimation", "prediction", "o2")}}
    nominal = report["cases"]["nominal"]
    print(f"{sc.name}: step time under hostile input ({sc.hil.estimator}, "
          f"{sc.hil.mpc_solver}; {args.steps} steps per case)")
    print(f"{'case':22s} {'C wall p99':>11s} {'C CPU p99':>10s} {'C CPU max':>10s} "
          f"{'ratio':>6s} {'QP':>5s} {'est/pred/O2 p99':>17s}")
    for name, r in report["cases"].items():
        r["c_cpu_p99_ratio"] = r["c_cpu_p99_us"] / nominal["c_cpu_p99_us"]
        parts = "/".join(f"{r.get(f'c_{k}_cpu_p99_us', float('nan')):.0f}"
                         for k in ("estimation", "prediction", "o2"))
        print(f"{name:22s} {r['c_wall_p99_us']:9.1f}us {r['c_cpu_p99_us']:8.1f}us "
              f"{r['c_cpu_max_us']:8.1f}us {r['c_cpu_p99_ratio']:6.2f} "
              f"{100 * r['c_qp_fraction']:4.0f}% {parts:>17s}")
    worst = max(r["c_cpu_p99_ratio"] for r in report["cases"].values())
    print(f"worst C CPU p99 ratio to nominal: {worst:.2f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
