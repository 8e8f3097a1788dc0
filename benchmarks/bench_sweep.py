"""A sweep's own cost on a Dask cluster of two workers that share nothing with the client.

    python benchmarks/bench_sweep.py [--points 1000] [--scenario lab_stick_slip]
                                     [--duration 1] [--jobs-too]

Starts ``dask scheduler`` and two ``dask worker`` processes (each in a directory, HOME
and TMPDIR of its own), runs ``hilmpc sweep`` of ``--points`` short points over one
parameter in a client process, and reports:

- the client's peak resident memory (its ``ru_maxrss``);
- throughput in points per second;
- the overhead per point: (wall time x workers - the points' own run time) / points, the
  points' run time read from their ``metrics.json`` (``performance.wall_time_s``);
- with ``--jobs-too``, the same sweep with ``--jobs 2`` beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DASK = str(Path(sys.executable).with_name("dask"))


def _env(home: Path) -> dict:
    (home / "tmp").mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "TMPDIR")}
    env.update(HOME=str(home), TMPDIR=str(home / "tmp"), OPENBLAS_NUM_THREADS="1")
    return env


def _client(args: list[str], cwd: Path) -> tuple[float, int]:
    """Run ``hilmpc sweep args`` as a child; (wall time [s], its peak RSS [MB])."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hilmpc.cli", "sweep", *args], cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, max(peak, before) // 1024


def _own_time(out: Path) -> float:
    return sum(json.loads(p.read_text())["performance"]["wall_time_s"]
               for p in out.glob("points/*/metrics.json"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--scenario", default="lab_stick_slip")
    ap.add_argument("--duration", type=float, default=1.0, help="each point's [s]")
    ap.add_argument("--jobs-too", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hilmpc-bench-sweep-") as tmp:
        base = Path(tmp)
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        address = f"tcp://127.0.0.1:{port}"
        procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port",
                                   str(port), "--no-dashboard"], cwd=base,
                                  env=_env(base / "scheduler"), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)]
        for name in ("w1", "w2"):
            (base / name).mkdir()
            procs.append(subprocess.Popen(
                [DASK, "worker", address, "--nworkers", "1", "--nthreads", "1",
                 "--no-dashboard"], cwd=base / name, env=_env(base / name),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        try:
            from distributed import Client

            with Client(address, timeout=60) as c:
                c.wait_for_workers(2, timeout=120)
            common = [args.scenario, "--set", f"simulation.duration={args.duration}", "--set",
                      f"simulation.analysis_start={args.duration / 2}", "--set",
                      "outputs.plots=false", "--param",
                      f"operation.rig_speed=4:8:{args.points}", "--quiet"]
            client = base / "client"
            client.mkdir()
            runs = [("dask, 2 workers", ["--scheduler", address], "d")]
            if args.jobs_too:
                runs.append(("--jobs 2", ["--jobs", "2"], "j"))
            for label, how, out in runs:
                wall, peak = _client([*common, *how, "--out", out], client)
                own = _own_time(client / out)
                overhead = (wall * 2 - own) / args.points
                print(f"{label}: {args.points} points of {args.scenario} ({args.duration:g} s "
                      f"each) in {wall:.1f} s, {args.points / wall:.1f} points/s; client peak "
                      f"RSS {peak} MB; the points' own run time {own:.1f} s, overhead per "
                      f"point {1e3 * overhead:.1f} ms (wall x 2 workers - own, / points)")
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.wait(timeout=30)


if __name__ == "__main__":
    main()
