"""How far the scenario travels: follow the Scenario object through one ``hilmpc run``.

    python benchmarks/scenario_flow.py [SCENARIO] [--set key=value ...]

Every call of a hilmpc function that receives the scenario as an argument is recorded
(``sys.setprofile``) with the file of the caller and of the callee. From that sequence:

- **files entered**: the distinct files whose functions receive the scenario;
- **returns**: in the sequence of files the scenario visits (repeats in a row merged), the
  visits to a file it had already left;
- **climbs**: calls from a lower layer to a higher one (the layers of
  ``[tool.importlinter]`` in pyproject.toml, bottom up: config, physics, ... cli), which a
  layered design makes only through a callback.

The default run is ``hil_phases`` shortened to 2 s (every phase, the reference, the
compiled controller from the cache), which takes the scenario through every layer.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# bottom up; a package of the old layout sits where its code went
LAYERS = ["version", "errors", "units", "results", "shipped", "threads", "signals", "well",
          "config", "physics", "reduction", "sim", "stand", "analysis", "drag", "control",
          "controller", "codegen", "hil", "runner", "bench", "rig", "sweep", "parameter_sweep",
          "api", "cli"]


def layer(path: str) -> int:
    """The layer of a hilmpc file (its package, or the module at the package's top)."""
    parts = Path(path).resolve().relative_to(ROOT / "hilmpc").parts
    name = parts[0] if len(parts) > 1 else Path(parts[0]).stem
    return LAYERS.index(name) if name in LAYERS else -1


def follow(argv: list[str]) -> list[tuple[str, str]]:
    """(caller file, callee file) of every hilmpc call that receives the scenario while
    ``hilmpc`` runs with ``argv``."""
    from hilmpc.cli import main
    from hilmpc.config.schema import Scenario

    package = str(ROOT / "hilmpc")
    calls: list[tuple[str, str]] = []

    def profile(frame, event, _arg):
        if event != "call":
            return
        code = frame.f_code
        if not code.co_filename.startswith(package):
            return
        n = code.co_argcount + code.co_kwonlyargcount
        if any(isinstance(frame.f_locals.get(v), Scenario) for v in code.co_varnames[:n]):
            caller = frame.f_back.f_code.co_filename if frame.f_back else ""
            calls.append((caller, code.co_filename))

    sys.setprofile(profile)
    try:
        main(argv)
    finally:
        sys.setprofile(None)
    return calls


def measure(calls: list[tuple[str, str]]) -> dict:
    """The three figures of the module docstring, from the recorded calls."""
    visits: list[str] = []
    for _, callee in calls:
        if not visits or visits[-1] != callee:
            visits.append(callee)
    returns = sum(1 for i, f in enumerate(visits) if f in visits[:max(i - 1, 0)])
    climbs = [(c, f) for c, f in calls if c.startswith(str(ROOT / "hilmpc"))
              and layer(f) > layer(c) >= 0]
    return {"files_entered": len(set(visits)), "returns": returns, "climbs": len(climbs),
            "climb_pairs": sorted({(Path(c).relative_to(ROOT).as_posix(),
                                    Path(f).relative_to(ROOT).as_posix())
                                   for c, f in climbs})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="hil_phases")
    ap.add_argument("--set", action="append", default=None)
    ap.add_argument("--out", default=None, help="the run's directory (default: a temporary one)")
    args = ap.parse_args()
    import tempfile

    sets = args.set if args.set is not None else ["simulation.duration=2",
                                                  "simulation.analysis_start=1"]
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["run", args.scenario, "--out", args.out or str(Path(tmp) / "run")]
        for s in sets:
            argv += ["--set", s]
        m = measure(follow(argv))
    print(f"the scenario of `hilmpc {' '.join(argv[:2])}` entered {m['files_entered']} "
          f"files, returned to a file it had left {m['returns']} times, climbed to a "
          f"higher layer {m['climbs']} times")
    for c, f in m["climb_pairs"]:
        print(f"  climb: {c} -> {f}")


if __name__ == "__main__":
    main()
