"""Simulation benchmark: speed of M0 and M1 on `stick_slip`, M1 accuracy,
and the measurements behind the choice of integrator.

    python benchmarks/bench_simulation.py [--repeat 3] [--out results/bench_simulation.json]

Speeds are wall-clock on this machine (median of --repeat runs, model build included);
compare ratios within one run, the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

from hilmpc.analysis.reduction_report import reduction_error
from hilmpc.analysis.stick_slip import stick_slip_metrics
from hilmpc.config.loader import load_scenario
from hilmpc.physics.structure import StructuralModel
from hilmpc.sim.simulate import build_model, simulate

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios/stick_slip.toml"


def timed_run(overrides: dict, repeat: int):
    sc = load_scenario(SCENARIO, overrides)
    walls, result, model = [], None, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        model = build_model(sc)
        result = simulate(sc, model, progress=False)
        walls.append(time.perf_counter() - t0)
    s = result.signals
    feats = stick_slip_metrics(result.t, s["omega_bit"], s["torque_bit"], s["stick"],
                               sc.simulation.analysis_start)
    wall = statistics.median(walls)
    return {"wall_s": wall, "real_time_factor": sc.simulation.duration / wall,
            "states": result.model_info["states"], "features": feats}, model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "results/bench_simulation.json"))
    args = ap.parse_args()
    report: dict = {}

    print("== speed on stick_slip (60 s simulated, torsion + axial, 5 m elements)")
    for name, ov in (("m1", {"simulation.model": "m1"}),
                     ("m1_jit", {"simulation.model": "m1", "simulation.jit": True}),
                     ("m0", {"simulation.model": "m0"})):
        r, model = timed_run(ov, args.repeat)
        report[name] = r
        report[name + "_model"] = model.info
        print(f"  {name:7s} {r['states']:5d} states  wall {r['wall_s']:6.2f} s  "
              f"{r['real_time_factor']:7.1f}x real time")

    print("== M1 against M0 (stick-slip features over 30-60 s)")
    f0, f1 = report["m0"]["features"], report["m1"]["features"]
    acc = {}
    for key in ("period_s", "severity", "stick_time_fraction", "bit_torque_mean_Nm"):
        acc[key] = {"m0": f0[key], "m1": f1[key], "relative_error": (f1[key] - f0[key]) / f0[key]}
        print(f"  {key:22s} M0 {f0[key]:10.4f}  M1 {f1[key]:10.4f}  "
              f"error {100 * acc[key]['relative_error']:+.3f} %")
    sc = load_scenario(SCENARIO, {"simulation.model": "m1"})
    m1 = build_model(sc)
    rep = reduction_error(StructuralModel.full(m1.fe), m1, count=5)
    rep.pop("_frd")
    tors = rep["frequencies"]["torsion"]
    print("  first five torsional frequencies, max error "
          f"{100 * tors['max_abs_relative_error']:.5f} %; interface admittance L2 error "
          f"{100 * rep['interface_admittance']['relative_l2_error']:.4f} %")
    report["m1_vs_m0"] = {"features": acc, "reduction": rep}

    print("== integrator: why implicit trapezoid at 1 ms")
    m0 = StructuralModel.full(m1.fe)
    w2_max = spla.eigsh(m0.K.tocsc(), k=1, M=m0.M.tocsc(), which="LM",
                        return_eigenvectors=False)[0]
    w_max = float(np.sqrt(w2_max))
    lim_cd, lim_rk4 = 2.0 / w_max, 2.785 / w_max
    print(f"  highest M0 mode {w_max / 2 / np.pi:.0f} Hz: explicit central difference needs "
          f"h < {1e6 * lim_cd:.0f} us, RK4 h < {1e6 * lim_rk4:.0f} us "
          f"({1e-3 / lim_cd:.0f}x / {4 * 1e-3 / lim_rk4:.0f}x the work of one 1 ms step)")
    conv = []
    for dt in (2e-3, 1e-3, 5e-4, 2.5e-4):
        r, _ = timed_run({"simulation.model": "m1", "simulation.time_step": dt}, 1)
        conv.append({"time_step_s": dt, "period_s": r["features"]["period_s"],
                     "severity": r["features"]["severity"], "wall_s": r["wall_s"]})
    ref = conv[-1]
    for c in conv:
        c["period_error"] = (c["period_s"] - ref["period_s"]) / ref["period_s"]
        c["severity_error"] = (c["severity"] - ref["severity"]) / ref["severity"]
        print(f"  h = {1e3 * c['time_step_s']:5.2f} ms: period {c['period_s']:.4f} s "
              f"({100 * c['period_error']:+.3f} %), severity {c['severity']:.4f} "
              f"({100 * c['severity_error']:+.3f} %) vs h = 0.25 ms")
    report["integrator"] = {"highest_mode_hz": w_max / 2 / np.pi,
                            "central_difference_limit_s": lim_cd, "rk4_limit_s": lim_rk4,
                            "convergence": conv}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    print(f"written {out}")


if __name__ == "__main__":
    main()
