"""``hilmpc bench``: the controller's step time on a recorded scenario.

The generated project of the scenario's predictive controller is built with ``cflags``
(default ``-O2``, the generated Makefile's portable default; ``hilmpc bench --cflags``) and
``-DHILMPC_PROFILE``, and runs the scenario in the HIL loop (through ctypes,
:class:`hilmpc.controller.sil.CController`: the step the loop always runs, written once),
each step's measurements recorded; then ``hilmpc_bench`` replays that recording from the
start (after ``hilmpc_reset``) until at least ``steps`` steps have run, timing each
``hilmpc_step`` with the monotonic clock (wall) and the thread's CPU clock (what the step
costs, without what the shared machine gave to other processes). Each pass over the
recording computes the same steps, so each step's least thread CPU over the passes is its
own cost without the noise the thread CPU clock still counts (a neighbour's cache and
memory traffic): on five channels, two runs minutes apart gave thread CPU p99 150 and
222 us for one recording. The recording is the loop's own, so the replay retraces it
exactly. Compare figures taken in one run on one machine, not absolute numbers across
machines.

``cflags``: what the rig's build would use, e.g. ``-O2 -march=native`` for the x86 machine
that runs it (the generated Makefile takes ``CFLAGS`` the same way). In ISO C99 mode the
compiler contracts no multiply-add, so such a build computes the same commands bit for bit
(measured: ``hilmpc_replay`` of a five-channel recording, both builds, identical files);
only its speed differs.

``tight`` (``hilmpc bench --tight F``): the stand's drive limits, amplitude and rate of
every channel, scaled by F (the amplitude never below 1.05 times the static interface
effort, so that the start stays feasible), so that the limits bind and the MPC solves its
QP in many periods; the report gives that fraction and the thread CPU p99 of those
steps. The bench's project is built with ``-DHILMPC_PROFILE``: the step's parts
(estimation, prediction, O2) are timed too (four clock reads per step, included in the
step's figures).

``rt`` (``hilmpc bench --rt``): the recording also goes through ``hilmpc_rt``, the
generated project's real-time loop (absolute ``clock_nanosleep``, SCHED_FIFO and
``mlockall`` where permitted), one record per control period: the wake-up latency (the
operating system's part, which the step's figures above leave out), overruns and missed
periods, and what the loop could not get.
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.controller.project import build, controller_scenario, generate
from hilmpc.controller.sil import c_controller_factory
from hilmpc.hil.record import record


def c_step_times(project: Path, recording: Path, steps: int) -> dict[str, float]:
    """``hilmpc_bench`` of a built project on a recording (the replay format): steps, then
    mean, p50, p99, p99.9 and max step time [us], wall (``*_us``) and thread CPU
    (``cpu_*_us``)."""
    proc = subprocess.run([str(project / "hilmpc_bench"), str(recording), str(steps)],
                          capture_output=True, text=True, check=True)
    return _summary(proc.stdout)


def _summary(line: str) -> dict:
    """A generated program's one-line summary "key value key value ..." as a dict (a
    value that is no number stays text)."""
    fields = line.split()
    out: dict = {}
    for key, value in zip(fields[::2], fields[1::2], strict=True):
        for kind in (int, float, str):
            try:
                out[key] = kind(value)
                break
            except ValueError:
                continue
    return out


def rt_loop(project: Path, recording: Path, periods: int | None = None,
            extra: tuple[str, ...] = ()) -> dict:
    """``hilmpc_rt`` of a built project on a recording: the real-time loop paced by the
    monotonic clock (one period per record, at most ``periods``), its one-line summary as
    a dict (numbers as numbers; ``sched_fifo``, ``mlockall``, ``cpu`` as said) and the
    lines on stderr of what it could not get (``refused``)."""
    args = [str(project / "hilmpc_rt"), *extra]
    if periods is not None:
        args += ["-n", str(periods)]
    proc = subprocess.run([*args, str(recording)], capture_output=True, text=True,
                          check=True)
    out = _summary(proc.stdout)
    out["refused"] = [line for line in proc.stderr.splitlines() if line.strip()]
    return out


def tightened(scenario: Scenario, factor: float) -> Scenario:
    """A copy of ``scenario`` whose stand drive limits (amplitude and rate, every channel)
    are scaled by ``factor``, the amplitude at least 1.05 x the static interface effort."""
    from hilmpc.stand.actuator import DRIVE_FIELDS
    from hilmpc.stand.channels import interface_dofs
    from hilmpc.stand.emulator import interface_preload

    sc = scenario.model_copy(deep=True)
    act = sc.hil.stand.actuator
    preload = dict(zip(interface_dofs(sc), np.abs(interface_preload(sc)), strict=True))
    limits = {d: DRIVE_FIELDS[d][1:3] for d in preload}  # (amplitude, rate) fields
    for amplitude, rate in dict.fromkeys(limits.values()):
        floor = 1.05 * max(v for d, v in preload.items() if limits[d][0] == amplitude)
        setattr(act, amplitude, max(factor * getattr(act, amplitude), floor))
        setattr(act, rate, factor * getattr(act, rate))
    return sc


def bench(scenario: Scenario, steps: int = 100_000, workdir: Path | None = None,
          tight: float | None = None, rt: bool = False, cflags: str = "-O2") -> dict:
    """Time the controller step of ``scenario`` (see the module docstring) built with the
    compiler flags ``cflags``; ``rt``: also run the recording through ``hilmpc_rt``
    (:func:`rt_loop`), one period of the controller's clock per record (the scenario's
    duration in wall time)."""
    sc = controller_scenario(scenario)
    if tight is not None:
        sc = tightened(sc, tight)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(workdir) if workdir else Path(tmp)
        project = root / "c_controller"
        summary = generate(sc, project)
        profiled = f"{cflags} -DHILMPC_PROFILE"
        build(project, cflags=profiled, target="libhilmpc.so")
        build(project, cflags=profiled, target="hilmpc_bench")
        result, rec = record(sc, c_controller_factory(project))
        rec.write_inputs(project / "recorded.txt")
        c = c_step_times(project, project / "recorded.txt", steps)
        if rt:
            build(project, cflags=cflags, target="hilmpc_rt")
            loop = rt_loop(project, project / "recorded.txt")
    period_us = 1e6 / sc.hil.controller_rate
    report = {
        "scenario": sc.name, "problem": summary, "recorded_steps": len(rec.inputs),
        "cflags": cflags,
        "tight": tight, "stable": result.stable,
        "c": {"steps": int(c["steps"]), "mean_us": c["mean_us"], "p50_us": c["p50_us"],
              "p99_us": c["p99_us"], "p999_us": c["p999_us"], "max_us": c["max_us"],
              **{k: c[k] for k in c if "cpu_" in k}, "qp_fraction": c["qp_fraction"],
              "qp_iterations_max": int(c["qp_iterations_max"]), "passes": int(c["passes"]),
              "mhe_qp_fraction": c["mhe_qp_fraction"],
              "mhe_qp_iterations_max": int(c["mhe_qp_iterations_max"]),
              "faults": int(c["faults"])},
        "control_period_us": period_us,
        # the step's own worst cost (thread CPU) against the period; the wall-clock worst
        # case adds the time the shared machine took the thread away (hilmpc_rt, --rt,
        # measures what the operating system adds)
        "fits_period": bool(c["cpu_max_us"] < period_us),
        "fits_period_wall": bool(c["max_us"] < period_us),
        "p999_fraction_of_period": c["cpu_p999_us"] / period_us,
    }
    if rt:
        report["rt"] = loop
    return report


def format_report(r: dict) -> str:
    p, c = r["problem"], r["c"]
    limits = "" if r["tight"] is None else f"; drive limits x {r['tight']:g}"
    return "\n".join([
        f"{r['scenario']}: controller step (O3 {p['estimator']} + O1 prediction + virtual "
        f"string + O2 MPC), built with {r['cflags']}",
        f"  problem: {p['channels']} channel(s), observer {p['observer_states']} states, "
        f"virtual string {p['virtual_string_states']} states, horizon {p['horizon']} "
        f"({p['qp_variables']} QP variables, {p['qp_constraints']} constraints), "
        f"prediction across {p['actuator_delay_periods']} + sensor-delay periods",
        f"  C      ({c['steps']} steps): mean {c['mean_us']:.1f} us, p50 {c['p50_us']:.1f}, "
        f"p99 {c['p99_us']:.1f}, p99.9 {c['p999_us']:.1f}, max {c['max_us']:.1f} us wall; "
        f"thread CPU mean {c['cpu_mean_us']:.1f}, p99 {c['cpu_p99_us']:.1f}, p99.9 "
        f"{c['cpu_p999_us']:.1f}, max {c['cpu_max_us']:.1f} us",
        (f"  C per step, its least thread CPU over {c['passes']} passes of the recording "
         f"(the step's own cost, the machine's noise removed): mean "
         f"{c['cpu_least_mean_us']:.1f}, p99 {c['cpu_least_p99_us']:.1f}, max "
         f"{c['cpu_least_max_us']:.1f} us" if c["passes"] >= 2 else
         f"  C per step, its own cost (the least over passes of the recording): needs "
         f"--steps {2 * r['recorded_steps']} or more (two passes of {r['recorded_steps']} "
         f"records)"),
        f"  C step parts, thread CPU p99 / max: estimation {c['estimation_cpu_p99_us']:.1f} / "
        f"{c['estimation_cpu_max_us']:.1f}, prediction {c['prediction_cpu_p99_us']:.1f} / "
        f"{c['prediction_cpu_max_us']:.1f}, O2 {c['o2_cpu_p99_us']:.1f} / "
        f"{c['o2_cpu_max_us']:.1f} us",
        f"  MPC QP solved in {100 * c['qp_fraction']:.1f} % of the steps (a limit active "
        f"over the horizon{limits}), their thread CPU p99 {c['qp_cpu_p99_us']:.1f} us; "
        f"DAQP iterations at most {c['qp_iterations_max']} (cap 4 n + 10); faults "
        f"{c['faults']}",
        *([f"  MHE window QP (a bound active on the window) solved in "
           f"{100 * c['mhe_qp_fraction']:.2f} % of the steps; DAQP iterations at most "
           f"{c['mhe_qp_iterations_max']} (cap 2 n + 10)"]
          if p["estimator"] == "moving-horizon" else []),
        f"  control period {r['control_period_us']:.0f} us: p99.9 is "
        f"{100 * r['p999_fraction_of_period']:.1f} % of it (thread CPU); "
        + (f"the worst step fits (thread CPU max {c['cpu_max_us']:.0f} us)"
           if r["fits_period"] else
           f"the worst step does NOT fit (thread CPU max {c['cpu_max_us']:.0f} us)")
        + ("" if r["fits_period_wall"] else
           f"; by the wall clock {c['max_us']:.0f} us, the machine's preemption included"),
        *_rt_lines(r.get("rt")),
    ])


def _rt_lines(rt: dict | None) -> list[str]:
    if rt is None:
        return []
    return [f"  real-time loop hilmpc_rt ({rt['periods']} periods of {rt['period_us']:.0f} us):"
            f" wake-up latency p50 {rt['wake_p50_us']}, p99 {rt['wake_p99_us']}, p99.9 "
            f"{rt['wake_p999_us']}, max {rt['wake_max_us']} us; step thread CPU p99 "
            f"{rt['step_cpu_p99_us']} us; overruns {rt['overruns']}, missed periods "
            f"{rt['missed']}; SCHED_FIFO {rt['sched_fifo']}, mlockall {rt['mlockall']}"]
