"""DAQP against the generated C's qrqp on the predictive controller's own constrained MPC
QPs (issue [F] item 1: the solver chosen by measurement on constrained instances).

The scenario runs in Python with the drive limits scaled by ``--tight`` (so that they
bind) and the MPC's QP solved by qrqp; every QP it had to solve is recorded (gradient,
bounds) with a reference solution by OSQP at eps 1e-10. ``daqp_probe.c``, linked against
the DAQP headers and static library that the installed casadi ships, then solves them in
sequence the way a rig step would (workspace set up once, bounds and gradient updated,
warm from the previous working set) and prints the thread CPU time per solve and the
largest difference to the reference.

    python benchmarks/bench_qp_daqp.py [--scenario scenarios/hil_axial_phases.toml]
        [--tight 0.05] [--duration 1.0]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
from pathlib import Path

import casadi
import numpy as np
import osqp
import scipy.sparse as sp

import hilmpc.control.stand_mpc as stand_mpc
from hilmpc.codegen.bench import tightened
from hilmpc.codegen.project import controller_scenario
from hilmpc.config.loader import load_scenario
from hilmpc.hil.cosim import run_hil

ROOT = Path(__file__).resolve().parents[1]


def record_qps(scenario_path: Path, tight: float, duration: float):
    """(H, D, rows): the MPC's Hessian and rate rows, and per QP solved in the run
    [q, lower bounds, upper bounds] (amplitude bounds, then the rate rows)."""
    sc = tightened(controller_scenario(load_scenario(scenario_path, {
        "hil.mpc_solver": "qp-qrqp", "simulation.duration": duration,
        "simulation.analysis_start": 0.5 * duration})), tight)
    rows, box = [], {}
    solve = stand_mpc.StandCompensator.solve

    def recording(self, error, T_prev):
        calls = self.qp_calls
        out = solve(self, error, T_prev)
        if self.qp_calls > calls:  # the constraints made a QP necessary
            N = self.horizon
            prev = np.repeat(T_prev / self.limit, N)
            rate = np.repeat(self.rate / self.limit, N)
            rows.append(np.concatenate([-2.0 * self.G.T @ (error / self.scale),
                                        -1.0 - prev, -rate, 1.0 - prev, rate]))
            box["o2"] = self
        return out

    stand_mpc.StandCompensator.solve = recording
    try:
        run_hil(sc)
    finally:
        stand_mpc.StandCompensator.solve = solve
    o2 = box["o2"]
    return o2.H, o2.A_rate, np.array(rows)


def reference(H: np.ndarray, D: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The QPs' solutions by OSQP at eps 1e-10 (polished)."""
    n = H.shape[0]
    m = osqp.OSQP()
    m.setup(P=sp.csc_matrix(np.triu(H)), q=np.zeros(n), A=sp.csc_matrix(np.vstack([np.eye(n), D])),
            l=-np.ones(2 * n), u=np.ones(2 * n), verbose=False, eps_abs=1e-10, eps_rel=1e-10,
            max_iter=200_000, polishing=True)
    out = []
    for row in rows:
        m.update(q=row[:n], l=row[n:3 * n], u=row[3 * n:5 * n])
        out.append(m.solve(raise_error=False).x)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios/hil_phases.toml")
    ap.add_argument("--tight", type=float, default=0.05)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    H, D, rows = record_qps(args.scenario, args.tight, args.duration)
    x = reference(H, D, rows)
    casadi_dir = Path(casadi.__file__).parent
    with tempfile.TemporaryDirectory() as tmp:
        prefix = Path(tmp) / "qp"
        np.savetxt(f"{prefix}_H.txt", H)
        np.savetxt(f"{prefix}_D.txt", D)
        np.savetxt(f"{prefix}_qp.txt", np.hstack([rows, x]))
        probe = Path(tmp) / "daqp_probe"
        subprocess.run(["cc", "-O2", "-std=c99", "-Wall", "-Wextra",
                        str(ROOT / "benchmarks/daqp_probe.c"), f"-I{casadi_dir / 'include'}",
                        str(casadi_dir / "libdaqpstat.a"), "-lm", "-o", str(probe)], check=True)
        out = subprocess.run([str(probe), str(prefix), str(H.shape[0]), str(args.repeats)],
                             capture_output=True, text=True, check=True).stdout.split()
    r = {out[i]: float(out[i + 1]) for i in range(0, len(out), 2)}
    print(f"{args.scenario.name}, drive limits x {args.tight:g}: {int(r['qps'])} constrained "
          f"QPs of {int(r['n'])} variables; DAQP (warm, workspace set up once) thread CPU "
          f"p50 {r['cpu_p50_us']:.1f} us, p99 {r['cpu_p99_us']:.1f} us, max "
          f"{r['cpu_max_us']:.1f} us; {int(r['failures'])} failures, at most "
          f"{int(r['max_iterations'])} iterations; largest |x - OSQP(1e-10)| "
          f"{r['max_abs_difference']:.1e}")


if __name__ == "__main__":
    main()
