"""``make results``: run the commands behind the README's figures and write
``docs/results.md`` with each figure, the command that gives it, the commit and the date.
The page is never edited by hand.

    python benchmarks/results.py [--quick] [--out docs/results.md]

``--quick`` leaves out the two longest studies (the 30-rock sweep and the benchmark of the
simulation's speed), for a first look; the page says which were run. Each command runs in
a scratch directory; the figures are read from the files it writes (``metrics.json``,
``--json``), never from its printed text.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HILMPC = [sys.executable, "-m", "hilmpc.cli"]


def _run(cmd: list[str], cwd: Path, stdout: str = "log.txt") -> Path:
    """Run ``cmd`` in ``cwd``, its standard output into ``cwd/stdout`` (returned), its
    errors into ``cwd/errors.txt``."""
    out = cwd / stdout
    with out.open("w") as fh, (cwd / "errors.txt").open("w") as err:
        done = subprocess.run(cmd, cwd=cwd, stdout=fh, stderr=err,
                              env={**os.environ, "MPLBACKEND": "Agg"})
    if done.returncode != 0:
        tail = (cwd / "errors.txt").read_text().strip().splitlines()[-5:]
        sys.exit(f"results: `{' '.join(cmd[2:])}` failed (exit {done.returncode}):\n"
                 + "\n".join(tail))
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def stick_slip(work: Path) -> list[tuple[str, str, str]]:
    _run([*HILMPC, "run", "stick_slip", "--out", "ss"], work)
    m = json.loads((work / "ss" / "metrics.json").read_text())["stick_slip"]
    return [("`stick_slip` (1000 m, 60 rpm, 100 kN): period, severity",
             f"{m['period_s']:.3f} s, {m['severity']:.3f}", "hilmpc run stick_slip")]


def hil(work: Path, name: str, label: str) -> list[tuple[str, str, str]]:
    _run([*HILMPC, "run", name, "--out", f"{name}_run"], work)
    runs = json.loads((work / f"{name}_run" / "metrics.json").read_text())["runs"]
    pred = next(r for r in runs.values() if r["mode"] == "predictive")
    out = [(f"{label}: predictive across the loop delay, global bit-speed J2",
            _pct(pred["global"]["bit_speed"]["J2"]), f"hilmpc run {name}")]
    for phase, r in runs.items():
        j2 = r.get("global", {}).get("bit_speed", {}).get("J2")
        shown = "diverges" if not r["stable"] else (_pct(j2) if j2 is not None else "-")
        out.append((f"{label}, phase `{phase}`: global bit-speed J2", shown,
                    f"hilmpc run {name}"))
    return out


def bench(work: Path, name: str, label: str) -> list[tuple[str, str, str]]:
    out = _run([*HILMPC, "bench", name, "--tight", "0.05", "--json"], work, f"{name}.json")
    c = json.loads(out.read_text())["c"]
    return [(f"C step, {label}, limits binding: p99 / max of its own cost (thread CPU), "
             f"QP active", f"{c['cpu_least_p99_us']:.1f} / {c['cpu_least_max_us']:.1f} us, "
             f"{100 * c['qp_fraction']:.1f} % of the steps",
             f"hilmpc bench {name} --tight 0.05")]


def rock_sweep(work: Path) -> list[tuple[str, str, str]]:
    _run([*HILMPC, "sweep", "hil_rock_mismatch_sweep", "--jobs", "2", "--out", "rocks"], work)
    with (work / "rocks" / "table.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    j2 = [float(r["global_J2_bit_speed"]) for r in rows if r["global_J2_bit_speed"]]
    within = sum(v <= 0.03 for v in j2)
    return [("30 rocks the controller is not told of: bit-speed J2 <= 3 %",
             f"{within} of {len(rows)} (median {_pct(statistics.median(j2))})",
             "hilmpc sweep hil_rock_mismatch_sweep --jobs 2")]


def simulation_speed(work: Path) -> list[tuple[str, str, str]]:
    _run([sys.executable, str(ROOT / "benchmarks" / "bench_simulation.py"), "--repeat", "1",
          "--out", str(work / "bench_simulation.json")], work)
    r = json.loads((work / "bench_simulation.json").read_text())
    acc = r["m1_vs_m0"]["features"]
    cmd = "python benchmarks/bench_simulation.py"
    return [("M1 / M0 speed on `stick_slip` (wall time, build included)",
             f"{r['m1']['real_time_factor']:.0f}x / {r['m0']['real_time_factor']:.0f}x real "
             "time", cmd),
            ("M1 against M0: stick-slip period / severity",
             f"{100 * abs(acc['period_s']['relative_error']):.3f} % / "
             f"{100 * abs(acc['severity']['relative_error']):.3f} %", cmd)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="leave out the two longest studies")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results.md"))
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip() or "unknown"
    page = Path(args.out).resolve()
    mine = [f":!{page.relative_to(ROOT)}"] if page.is_relative_to(ROOT) else []
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                            *mine], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    rows: list[tuple[str, str, str]] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hilmpc-results-") as tmp:
        work = Path(tmp)
        rows += stick_slip(work)
        if not args.quick:
            rows += simulation_speed(work)
        for name, label in (("hil_phases", "torsion"), ("hil_axial_phases", "two channels"),
                            ("hil_lateral_phases", "five channels")):
            rows += hil(work, name, label)
        for name, label in (("hil_phases", "torsion"), ("hil_axial_phases", "two channels"),
                            ("hil_lateral_phases", "five channels")):
            rows += bench(work, name, label)
        if not args.quick:
            rows += rock_sweep(work)
    minutes = (time.perf_counter() - started) / 60
    lines = ["# Results", "",
             f"Generated by `make results` (`python benchmarks/results.py"
             f"{' --quick' if args.quick else ''}`) on commit `{commit}`"
             f"{' with local changes' if dirty else ''}, "
             f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC, in {minutes:.0f} min on "
             f"{os.cpu_count()} cores. Do not edit: run it again.", "",
             "| figure | value | command |", "|---|---|---|"]
    lines += [f"| {a} | {b} | `{c}` |" for a, b, c in rows]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"written {args.out} ({len(rows)} figures, {minutes:.1f} min)")


if __name__ == "__main__":
    main()
