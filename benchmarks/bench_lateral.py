"""Benchmark: speed of M0 (torsion, axial, two lateral planes, 5 m
elements on the 1000 m string) and of M1 with lateral modes on ``formation_45``, and what
limits them.

    python benchmarks/bench_lateral.py [--duration 30] [--wall-passes N]
                                       [--out results/bench_lateral.json]

Each model runs the scenario's first ``--duration`` seconds (the transition starts at
20 s); M1 runs on CasADi's virtual machine and compiled (``simulation.jit``). Reported:
wall time of the whole run (model build and compilation included) and of the stepping
alone, as real-time factors (simulated / wall). ``--wall-passes``: the wall friction's
coupled passes (``simulation.wall_friction_passes``, default the scenario's). Compare
ratios within one run: the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hilmpc.config.loader import load_scenario
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.newmark import build_step
from hilmpc.sim.simulate import build_model, chunked, simulate

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios/formation_45.toml"


def run(model: str, jit: bool, duration: float, passes: int | None = None) -> dict:
    over = {"simulation.model": model, "simulation.jit": jit,
            "simulation.duration": duration, "simulation.analysis_start": duration / 2}
    if passes is not None:
        over["simulation.wall_friction_passes"] = passes
    sc = load_scenario(SCENARIO, over)
    t0 = time.perf_counter()
    structure = build_model(sc)
    t1 = time.perf_counter()
    result = simulate(sc, structure, progress=False)
    t2 = time.perf_counter()
    # the stepping alone: a fresh chunk function, compiled first, then 10 s of steps
    step = build_step(structure, operating_loads(structure.fe, sc.operation), sc.operation,
                      sc.simulation.time_step, formation=sc.formation,
                      wall_passes=sc.simulation.wall_friction_passes)
    fn = chunked(step, 1000, 20, jit=jit)
    x = step.x0.copy()
    t3 = time.perf_counter()
    for _ in range(10):
        X, _ = fn(x)
        x = np.asarray(X)[:, -1]
    t4 = time.perf_counter()
    amp = np.hypot(result.signals["y_cut"], result.signals["z_cut"])
    return {"model": model, "jit": jit, "order": int(structure.n),
            "wall_friction_passes": sc.simulation.wall_friction_passes,
            "instructions_per_step": int(step.fn.n_instructions()),
            "build_s": t1 - t0, "run_wall_s": t2 - t1,
            "real_time_factor_run": duration / (t2 - t0),
            "real_time_factor_stepping": 10.0 / (t4 - t3),
            "lateral_rms_at_cut_m": float(np.sqrt(np.mean(amp**2))),
            "info": {k: v for k, v in structure.info.items() if k != "boundary_dofs"}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--wall-passes", type=int, default=None)
    ap.add_argument("--out", default="results/bench_lateral.json")
    args = ap.parse_args()
    rows = [run(m, jit, args.duration, args.wall_passes)
            for m, jit in (("m0", False), ("m1", False), ("m1", True))]
    for r in rows:
        print(f"{r['model'].upper()} jit={r['jit']!s:5} passes {r['wall_friction_passes']} "
              f"order {r['order']:5d}  "
              f"{r['instructions_per_step']:6d} instr/step  run {r['run_wall_s']:6.1f} s  "
              f"x{r['real_time_factor_run']:5.1f} real time (build, compile included), "
              f"stepping x{r['real_time_factor_stepping']:6.1f}  "
              f"lateral RMS at cut {1e3 * r['lateral_rms_at_cut_m']:.3f} mm")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
