"""Controller-step benchmark for issue [B]: one predictive controller step (O3 update,
O1 prediction across the loop delay, virtual-string M1 step, O2 MPC) in Python/CasADi,
timed inside a HIL run of `hil_phases` (torsion; or `--scenario` another phases
scenario, e.g. `hil_axial_phases` for both channels) at 20 ms total loop delay.

    python benchmarks/bench_controller.py [--duration 10] [--scenario scenarios/X.toml]
        [--only mhe+qp-osqp]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import hilmpc.hil.predictive as predictive
from hilmpc.config.loader import load_scenario
from hilmpc.hil.cosim import run_hil, run_reference
from hilmpc.hil.fidelity import fidelity

ROOT = Path(__file__).resolve().parents[1]
MHE_HORIZON = int(__import__("os").environ.get("MHE_HORIZON", "5"))  # the default


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios/hil_phases.toml"))
    ap.add_argument("--only", default=None, help="one estimator+solver, e.g. mhe+qp-osqp")
    ap.add_argument("--out", default=str(ROOT / "results/bench_controller.json"))
    args = ap.parse_args()
    configs = (("kalman", "unconstrained"), ("kalman", "qp-osqp"), ("mhe", "qp-osqp"),
               ("mhe", "qp-qrqp"))
    reports = {f"{est}+{solver}": measure(solver, args.duration, est, args.scenario)
               for est, solver in configs if args.only in (None, f"{est}+{solver}")}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(reports, indent=2) + "\n")


def measure(solver: str, duration: float, estimator: str, scenario: str) -> dict:
    times: list[float] = []
    original = predictive.PredictiveController.step

    def timed(self, *a):
        t0 = time.perf_counter()
        out = original(self, *a)
        times.append(time.perf_counter() - t0)
        return out

    predictive.PredictiveController.step = timed
    sc = load_scenario(scenario, {
        "simulation.duration": duration, "simulation.analysis_start": duration / 2,
        "hil.phases": [], "hil.mode": "predictive", "hil.stand.delays.sensor": 0.01,
        "hil.stand.delays.actuator": 0.009, "hil.mpc_solver": solver,
        "hil.mhe_horizon": MHE_HORIZON,
        "hil.estimator": estimator})
    ref = run_reference(sc)
    r = run_hil(sc)
    predictive.PredictiveController.step = original
    j2 = fidelity(r, ref, duration / 2)["global"]["bit_speed"]["J2"]
    t = np.array(times[10:]) * 1e6
    report = {"steps": int(t.size), "mean_us": float(t.mean()),
              "p50_us": float(np.percentile(t, 50)), "p99_us": float(np.percentile(t, 99)),
              "max_us": float(t.max()), "control_period_us": 1e6 / sc.hil.controller_rate,
              "channels": r.info["channels"], "stable": r.stable,
              "software_states": r.info["software_states"],
              "hardware_model_states": r.info["hardware_states"], "global_J2_bit_speed": j2}
    print(f"{sc.name} {'+'.join(r.info['channels'])}: "
          f"{estimator:6s} + {solver:13s} controller step over {report['steps']} steps: mean "
          f"{report['mean_us']:.0f} us, p50 {report['p50_us']:.0f} us, p99 "
          f"{report['p99_us']:.0f} us, max {report['max_us']:.0f} us "
          f"(period {report['control_period_us']:.0f} us; virtual string "
          f"{report['software_states']} states, stand model {report['hardware_model_states']}"
          f"; J2 bit speed {j2:.4f})")
    return report


if __name__ == "__main__":
    main()
