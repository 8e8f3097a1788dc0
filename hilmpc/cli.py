"""The ``hilmpc`` command.

    hilmpc run SCENARIO.toml [--out DIR] [--set key=value ...] [--model m0|m1]
    hilmpc sweep SCENARIO.toml [--param key=start:stop:count ...] [--jobs N] [--resume]
    hilmpc modes MODEL.toml [--json] [--count N] [--shapes FILE] [--dofs ...] [--set k=v]
    hilmpc reduce SCENARIO.toml [--json]
    hilmpc stability SCENARIO.toml [--simulate] [--json]
    hilmpc codegen SCENARIO.toml --out DIR [--set key=value ...]
    hilmpc bench [SCENARIO.toml] [--steps N] [--tight F] [--rt] [--cflags FLAGS] [--json]
    hilmpc well SURVEY.csv|toml [--out DIR] [--max-dls DEG] [--step M] [--json]
    hilmpc drag SURVEY MODEL.toml [--mu-cased F] [--mu-open F] [--shoe M] [--wob KN] ...
    hilmpc emulate SCENARIO.toml --udp HOST:PORT [--drop P] [--corrupt P] [--bye]
    hilmpc examples DIR

A SCENARIO, MODEL or SURVEY argument is a file, or the name of one that ships with the
package (``stick_slip``, ``scenarios/hil_phases.toml``, ``models/wells/j_well.csv``):
``hilmpc examples DIR`` copies them all for editing.

Bad input exits with code 2 and one line naming the file, the key and the problem;
a numerical failure exits with code 3, a run that could not finish otherwise (a sweep
worker killed) with 1; Ctrl-C with 130 and SIGTERM with 143, leaving no result
directory half-written. ``--out`` replaces only what hilmpc wrote there.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from hilmpc.errors import InputError, NumericalFailure, RunFailure
from hilmpc.shipped import resolve as resolve_file
from hilmpc.threads import single_blas_thread
from hilmpc.version import __version__


def _overrides(items: list[str] | None) -> dict:
    from hilmpc.config.loader import parse_set_value

    out = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(None, "--set", f"expected key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = parse_set_value(value.strip())
    return out


def _positive(kind: type):
    """An argparse type: an integer >= 1 (``kind`` int) or a finite number > 0 (float);
    argparse prints the one-line error, exit 2."""
    word = "an integer" if kind is int else "a number"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {word}, got {text!r}") from None
        if not np.isfinite(value) or value <= 0:
            limit = ">= 1" if kind is int else "a finite number > 0"
            raise argparse.ArgumentTypeError(f"must be {limit}, got {text!r}")
        return value

    return parse


_positive_int, _positive_number = _positive(int), _positive(float)


def _count(text: str) -> int:
    """An argparse type: an integer from 0 to 10."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value <= 10:
        raise argparse.ArgumentTypeError(f"must be from 0 to 10, got {text!r}")
    return value


def _udp_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` resolved to an IPv4 address (the rig link is IPv4)."""
    import socket

    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(None, "--udp", f"expected HOST:PORT, got {text!r}")
    if ":" in host or host.startswith("["):
        raise InputError(None, "--udp", f"{host!r} is an IPv6 address: the rig link is "
                         "IPv4 (e.g. 127.0.0.1:PORT)")
    try:
        info = socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise InputError(None, "--udp", f"cannot resolve {host!r} to an IPv4 address "
                         f"({exc})") from None
    return info[0][4][0], int(port)


def cmd_run(args) -> int:
    from hilmpc.runner import run

    m = run(args.scenario, args.out, _overrides(args.set), args.model,
            progress=not args.quiet, controller=args.controller)
    out = m["_out"]
    if "stick_slip" in m:
        ss, perf = m["stick_slip"], m["performance"]
        period = f"{ss['period_s']:.3f} s" if ss["period_s"] else "-"
        severity = "-" if ss["severity"] is None else f"{ss['severity']:.3f}"
        print(f"{m['scenario']}: {ss['state']}, severity {severity}, "
              f"stick fraction {ss['stick_time_fraction']:.3f}, period {period}, "
              f"limit cycle {ss['limit_cycle']}; "
              f"{m['model']['name'].upper()} ({m['model']['states']} states) ran "
              f"{perf['real_time_factor']:.1f}x real time")
    elif "runs" in m:
        for name, r in m["runs"].items():
            g = r["global"]["bit_speed"]["J2"]
            tr = r["tracking"]["interface_speed"]["J2"]
            print(f"{m['scenario']} [{name}]: {r['mode']}, {r['causality']} command, "
                  f"stable {r['stable']}, global J2 bit speed {g:.4f} "
                  f"(0-{r['global']['window_s'][1]:.2f} s), tracking J2 cut speed {tr:.4f}")
        sens = m.get("reference_sensitivity")
        if sens is not None:
            warn = "; the reference cannot judge the runs closer than this" \
                if sens["J2_bit_speed"] > 0.01 else ""
            print(f"{m['scenario']} [reference]: with its static friction changed by "
                  f"±{100 * sens['static_friction_relative']:g} % the reference moves by "
                  f"J2 bit speed {sens['J2_bit_speed']:.4f}{warn}")
    elif "hook_load_kN" in m:
        hook, torque = m["hook_load_kN"], m["surface_torque_kNm"]
        print(f"{m['scenario']}: bit at {m['bit_depth_m']:.0f} m MD, hook load tripping out "
              f"{hook['trip_out']:.1f} kN, in {hook['trip_in']:.1f} kN, rotating off bottom "
              f"{hook['rotate_off_bottom']:.1f} kN; surface torque on bottom "
              f"{torque['rotate_on_bottom']:.2f} kN*m")
        for op, st in m.get("stiff_string", {}).items():
            if "not_found" in st:
                print(f"  stiff string, {op.replace('_', ' ')}: not found ({st['not_found']})")
            else:
                print(f"  stiff string, {op.replace('_', ' ')}: hook load "
                      f"{st['hook_load_kN']:.1f} kN ({100 * st['hook_load_relative_to_soft']:+.2f} "
                      f"% of the soft string's), surface torque {st['surface_torque_kNm']:.2f} "
                      "kN*m" + ("" if st["surface_torque_relative_to_soft"] is None else
                                f" ({100 * st['surface_torque_relative_to_soft']:+.2f} %)"))
        print(f"results in {out}/ (metrics.json, profiles.png, broomstick.png, "
              "broomstick.csv)")
        return 0
    else:
        print(f"{m['scenario']}: frequencies of {len(m['lengths'])} lengths")
    print(f"results in {out}/ (metrics.json, plots *.png, time series)")
    return 0


def cmd_sweep(args) -> int:
    from hilmpc.parameter_sweep import run_sweep

    s = run_sweep(args.scenario, args.out, args.param, _overrides(args.set), args.model,
                  jobs=args.jobs, scheduler=args.scheduler, progress=not args.quiet,
                  resume=args.resume, retries=args.retries)
    resumed = f", {s['resumed_points']} kept from before" if s["resumed_points"] else ""
    if s["retried_points"]:
        resumed += f", {s['retried_points']} retried"
    print(f"{s['scenario']}: {s['points']} points over {', '.join(s['parameters'])} in "
          f"{s['wall_time_s']:.1f} s ({s['executor']}{resumed})")
    print(f"results in {s['_out']}/ (table.csv, sweep.json, plots *.png)")
    return 0


def _report(args, summary: dict, json_name: str, write, text: str) -> None:
    """With ``--out``: ``write(tmp)`` and the summary as ``json_name`` into a directory
    that appears only when complete; then the summary as JSON (``--json``) or ``text``."""
    from hilmpc.results import atomic_directory

    if args.out:
        with atomic_directory(Path(args.out)) as tmp:
            write(tmp)
            (tmp / json_name).write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2) if args.json else text)


MAX_PATH_POINTS = 1e6  # the well path written every --step metres: 1 m over 1000 km


def cmd_well(args) -> int:
    """A survey's minimum-curvature well path: summary, and with ``--out`` the plots and
    the path every ``--step`` metres (CSV)."""
    from hilmpc.analysis.plots import well_path_figure
    from hilmpc.config.survey import read_survey

    well = read_survey(args.survey, max_dls=args.max_dls)
    points = (well.md[-1] - well.md[0]) / args.step
    if args.out and points > MAX_PATH_POINTS:
        raise InputError(None, "--step", f"{args.step:g} m gives {points:.3g} points along "
                         f"the {well.md[-1] - well.md[0]:g} m well: at most "
                         f"{MAX_PATH_POINTS:.0e} (a larger step)")
    st = well.stations
    k = int(np.argmax(well.dogleg_severity))
    summary = {"survey": str(args.survey), "stations": int(well.md.size),
               "md_m": float(well.md[-1]), "tvd_m": float(st[-1, 2]),
               "north_m": float(st[-1, 0]), "east_m": float(st[-1, 1]),
               "horizontal_displacement_m": float(np.hypot(st[-1, 0], st[-1, 1])),
               "max_inclination_deg": float(np.degrees(well.inclination.max())),
               "max_dls_deg_30m": float(well.dogleg_severity[k]),
               "max_dls_between_m": [float(well.md[k]), float(well.md[k + 1])]}

    def write(tmp: Path) -> None:
        md = np.append(np.arange(well.md[0], well.md[-1], args.step), well.md[-1])
        pos, _ = well.at(md)
        inc, azi = well.inclination_azimuth_at(md)
        seg = np.clip(np.searchsorted(well.md, md, side="right") - 1, 0, well.md.size - 2)
        np.savetxt(tmp / "well_path.csv",
                   np.column_stack([md, np.degrees(inc), np.degrees(azi), pos,
                                    well.dogleg_severity[seg]]),
                   delimiter=",", fmt="%.12g", comments="",
                   header="md [m],inclination [deg],azimuth [deg],north [m],east [m],"
                          "tvd [m],dls [deg/30 m]")
        well_path_figure(well, tmp / "well.png", f"{Path(args.survey).name}: MD "
                         f"{well.md[-1]:.0f} m, TVD {st[-1, 2]:.0f} m, max DLS "
                         f"{well.dogleg_severity[k]:.2f} deg/30 m")

    _report(args, summary, "well.json", write, (
        f"{args.survey}: {summary['stations']} stations, MD {summary['md_m']:.1f} m, "
        f"TVD {summary['tvd_m']:.1f} m, north {summary['north_m']:.1f} m, east "
        f"{summary['east_m']:.1f} m, max inclination {summary['max_inclination_deg']:.1f} "
        f"deg, max DLS {summary['max_dls_deg_30m']:.2f} deg/30 m ({well.md[k]:.0f}-"
        f"{well.md[k + 1]:.0f} m)" + (f"; plots in {args.out}/" if args.out else "")))
    return 0


def cmd_drag(args) -> int:
    """Soft-string torque and drag of a model's string in a surveyed well: hook load and
    surface torque per operation at the survey's total depth; with ``--out`` the force
    and torque profiles and the broomstick plot."""
    from hilmpc.analysis.plots import torque_drag_figures
    from hilmpc.config.loader import load_model
    from hilmpc.config.survey import read_survey
    from hilmpc.drag.study import DragCase, broomstick_depths, profiles, surface_loads
    from hilmpc.drag.torque_drag import StringLoads, broomstick
    from hilmpc.units import in_unit

    for key in ("mu_cased", "mu_open", "shoe", "wob", "tob"):
        value = getattr(args, key)
        if not (np.isfinite(value) and value >= 0):
            raise InputError(None, f"--{key.replace('_', '-')}",
                             f"must be a finite number >= 0, got {value:g}")
    kn, knm = in_unit("kN"), in_unit("kN*m")
    well = read_survey(args.survey)
    model = load_model(args.model)
    string = StringLoads.from_model(model)
    depth = float(well.md[-1])
    result = profiles(well, string, DragCase(depth, args.mu_cased, args.mu_open, args.shoe,
                                             args.wob / kn, args.tob / knm))
    summary = {"survey": str(args.survey), "model": model.name, "bit_depth_m": depth,
               **{k: v for k, v in vars(args).items() if k in ("mu_cased", "mu_open", "shoe")},
               "wob_kN": args.wob, "torque_on_bit_kNm": args.tob, **surface_loads(result)}

    def write(tmp: Path) -> None:
        broom = broomstick(well, string, broomstick_depths(depth, 10))
        torque_drag_figures(result, broom, tmp, f"{model.name} in "
                            f"{Path(args.survey).name}, mu {args.mu_cased:g} cased / "
                            f"{args.mu_open:g} open, shoe {args.shoe:g} m")

    _report(args, summary, "drag.json", write, "\n".join(
        [f"{model.name} in {args.survey}, bit at {depth:.0f} m MD:"] +
        [f"  {op.replace('_', ' '):18s} hook load {p.hook_load * kn:9.1f} kN, "
         f"surface torque {p.surface_torque * knm:7.2f} kN*m" for op, p in result.items()]))
    return 0


def cmd_modes(args) -> int:
    import numpy as np

    from hilmpc.analysis.modes import natural_modes
    from hilmpc.config.budget import check_mesh
    from hilmpc.config.loader import load_model
    from hilmpc.physics.fe import assemble

    model = load_model(args.model, _overrides(args.set))
    dofs = [d.strip() for d in args.dofs.split(",")]
    for d in dofs:
        if d not in ("torsion", "axial", "lateral"):
            raise InputError(None, "--dofs",
                             f"unknown DOF family {d!r} (torsion, axial, lateral)")
    top = args.top or model.boundary.top
    bottom = args.bottom or model.boundary.bottom
    try:
        check_mesh(model, args.element_length, key="--element-length")
    except ValueError as exc:
        raise InputError(str(args.model), None, str(exc)) from None
    fe = assemble(model, dofs, element_length=args.element_length, top=top, bottom=bottom)
    modes = natural_modes(fe, args.count)
    result = {"model": model.name, "file": str(args.model), "top": top, "bottom": bottom,
              "nodes": len(fe.mesh.x), "dofs": fe.n,
              "element_length_m": args.element_length or model.mesh.element_length}
    for fam in dofs:
        result[f"{fam}_hz"] = modes.of_family(fam, args.count).tolist()
    if args.shapes:
        path = Path(args.shapes)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = [f"{name}@{fe.mesh.x[node]:.6g}m" for node, name in fe.labels]
        header = "dof," + ",".join(f"{fam}_{k + 1}_{f:.6g}Hz" for k, (f, fam) in
                                   enumerate(zip(modes.frequency_hz, modes.family,
                                                 strict=True)))
        rows = [f"{n}," + ",".join(f"{v:.9g}" for v in modes.shapes[i])
                for i, n in enumerate(names)]
        path.write_text(header + "\n" + "\n".join(rows) + "\n")
        result["shapes_file"] = str(path)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{model.name}: {result['nodes']} nodes, {fe.n} DOFs, top {top}, bottom {bottom}")
    for fam in dofs:
        f = np.array(result[f"{fam}_hz"])
        print(f"  {fam:8s} " + "  ".join(f"{v:10.4f}" for v in f) + "  Hz")
    if args.shapes:
        print(f"mode shapes written to {args.shapes}")
    return 0


def cmd_reduce(args) -> int:
    from hilmpc.analysis.reduction_report import reduction_error
    from hilmpc.physics.structure import StructuralModel
    from hilmpc.runner import load
    from hilmpc.sim.simulate import build_model

    scenario, _ = load(args.scenario, _overrides(args.set), "m1")
    m1 = build_model(scenario)
    rep = reduction_error(StructuralModel.full(m1.fe), m1, count=args.count)
    rep.pop("_frd")
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    info = rep["model"]
    print(f"M1: {info['order']} coordinates from {info['m0_order']} M0 DOFs "
          f"(cut-off {info['cutoff_hz']:g} Hz, boundary {', '.join(info['boundary_dofs'])})")
    for fam, r in rep["frequencies"].items():
        print(f"  {fam}: M0 " + " ".join(f"{v:.4f}" for v in r["m0_hz"]) + " Hz")
        print(f"  {' ' * len(fam)}  M1 " + " ".join(f"{v:.4f}" for v in r["m1_hz"])
              + f" Hz  (max error {100 * r['max_abs_relative_error']:.4f} %)")
    ia = rep["interface_admittance"]
    print(f"  interface admittance at the cut, {ia['f_min_hz']:g}-{ia['f_max_hz']:g} Hz: "
          f"relative L2 error {100 * ia['relative_l2_error']:.4f} %")
    return 0


def cmd_stability(args) -> int:
    from hilmpc.hil.stability import critical_delay, simulated_critical_delay
    from hilmpc.runner import load

    scenario, _ = load(args.scenario, _overrides(args.set))
    if scenario.hil is None or scenario.hil.stand is None:
        raise InputError(args.scenario, "hil.stand", "stability needs a [hil] table with a stand")
    channels = ["torsion"] + (["axial"] if "axial" in scenario.simulation.dofs else [])
    rows = [critical_delay(scenario, m, c, channel=ch) for m in ("ideal", "naive")
            for c in ("torque", "speed") for ch in channels]
    if args.simulate:  # a run has all channels: checked against the most critical one
        for causality in ("torque", "speed"):
            r = min((r for r in rows if r["mode"] == "naive" and r["causality"] == causality),
                    key=lambda r: r["critical_delay_s"])
            if r["unstable_for_any_delay"] or r["critical_delay_s"] >= 0.2:
                continue
            tau, period = r["critical_delay_s"], 1.0 / scenario.hil.controller_rate
            grid = [max(0.0, tau * f - period) for f in (0.5, 0.7, 0.85, 1.0, 1.15, 1.3, 1.6,
                                                         2.0)]
            r["simulation"] = simulated_critical_delay(scenario, "naive", causality, grid)
    if args.json:
        print(json.dumps(rows, indent=2, default=float))
        return 0
    print(f"{scenario.name}: critical total loop delay of the uncompensated coupling "
          f"(bit linearised in slip, c_b = {rows[0]['bit_damping_Nms']:.1f} N m s/rad)")
    for r in rows:
        tau = r["critical_delay_s"]
        text = ("unstable for any delay" if r["unstable_for_any_delay"]
                else f"{1e3 * tau:8.2f} ms at {r['critical_frequency_hz']:.2f} Hz"
                if np.isfinite(tau) else "stable for all delays")
        line = f"  {r['mode']:6s} {r['causality']:6s} command, {r['channel']:7s}: {text}"
        sim = r.get("simulation")
        if sim and sim["critical_total_delay_s"] is not None:
            line += f"; simulation {1e3 * sim['critical_total_delay_s']:.2f} ms"
        print(line)
    return 0


def cmd_codegen(args) -> int:
    from hilmpc.controller.project import build, generate
    from hilmpc.runner import load

    scenario, _ = load(args.scenario, _overrides(args.set))
    if args.fmu and args.no_build:
        raise InputError(None, "--fmu", "the FMU is a build: it cannot go with --no-build")
    s = generate(scenario, Path(args.out), params_only=args.params_only, prefix=args.prefix)
    if not args.no_build:
        build(Path(args.out))
    fmu = ""
    if args.fmu:
        from hilmpc.controller.fmu import build_fmu

        fmu = f"; FMU {build_fmu(Path(args.out), scenario, prefix=args.prefix)}"
    print(f"{s['scenario']}: C controller in {args.out}/ ({s['channels']} channel(s), "
          f"observer {s['observer_states']} states, virtual string "
          f"{s['virtual_string_states']} states, MPC {s['qp_variables']} variables / "
          f"{s['qp_constraints']} constraints)" + ("" if args.no_build else "; built") + fmu)
    return 0


def cmd_examples(args) -> int:
    from hilmpc.shipped import copy_examples, scenario_names

    written = copy_examples(args.dir)
    print(f"wrote {len(written)} files to {args.dir}: scenarios/ ({len(scenario_names())} "
          f"scenarios: {', '.join(scenario_names())}) and models/ (strings, stands/, "
          f"formations/, wells/); run one with hilmpc run {Path(args.dir) / 'scenarios'}/NAME.toml")
    return 0


def cmd_bench(args) -> int:
    from hilmpc.bench import bench, format_report
    from hilmpc.runner import load

    scenario, _ = load(args.scenario, _overrides(args.set))
    r = bench(scenario, steps=args.steps, tight=args.tight, rt=args.rt, cflags=args.cflags)
    print(json.dumps(r, indent=2) if args.json else format_report(r))
    return 0


def cmd_emulate(args) -> int:
    import dataclasses

    from hilmpc.controller.project import controller_scenario
    from hilmpc.hil.cosim import run_hil, run_reference
    from hilmpc.hil.fidelity import fidelity
    from hilmpc.results import atomic_directory, check_output_directory, write_json
    from hilmpc.rig.udp import LinkFaults, UdpLink
    from hilmpc.runner import load

    address = _udp_address(args.udp)
    if args.out:
        check_output_directory(Path(args.out))
    for name in ("drop", "corrupt", "resend", "drop_setpoints"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise InputError(None, f"--{name.replace('_', '-')}", "must be in [0, 1]")
    scenario, _ = load(args.scenario, _overrides(args.set))
    sc = controller_scenario(scenario)
    faults = LinkFaults(args.drop, args.corrupt, args.resend, args.drop_setpoints, args.seed)
    link = UdpLink(sc, address, faults, timeout_s=args.timeout_ms * 1e-3,
                   watchdog_s=args.watchdog_ms * 1e-3, realtime=args.realtime)
    try:
        if not link.connect():
            raise RunFailure(f"no rig controller answers at {args.udp} (is hilmpc_rig "
                             "running there?)")
        result = run_hil(sc, controller_factory=lambda *_: link)
    finally:
        link.close(bye=args.bye)
    start = sc.simulation.analysis_start or 0.5 * sc.simulation.duration
    counters = dataclasses.asdict(link.counters)
    if link.counters.received_setpoints == 0:
        raise NumericalFailure(f"no setpoint from a rig controller at {args.udp} in "
                               f"{link.counters.sent} measurements (is hilmpc_rig running "
                               "there?)")
    fid = fidelity(result, run_reference(sc), start)
    if args.out:
        with atomic_directory(Path(args.out)) as tmp:
            write_json(tmp / "metrics.json", {"scenario": sc.name, "link": counters,
                                              "fidelity": fid})
    print(f"{sc.name} over UDP {args.udp}: stable {result.stable}, watchdog "
          f"{'tripped' if link.stopped else 'not tripped'}, global J2 bit speed "
          f"{fid['global']['bit_speed']['J2']:.4f}")
    print("  link: " + ", ".join(f"{k} {v}" for k, v in counters.items()))
    return 0


class _Help(argparse.HelpFormatter):
    """Help texts that state each option's default where it has one."""

    def _get_help_string(self, action):
        text = action.help or ""
        if not action.option_strings or "default" in text or \
                action.default in (None, False, argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


# help of the options that many commands share, where a command gives none
_COMMON_HELP = {
    "scenario": "scenario description (.toml)",
    "--set": "override a scenario value, KEY=VALUE (repeatable)",
    "--json": "print the result as JSON",
    "--quiet": "no progress bar",
    "--model": "drill-string model to simulate",
}


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (``hilmpc run: error: ...``, exit 2), no usage
    block; ``--help`` shows the usage, every option's help and its default."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hilmpc", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"hilmpc {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario and write its result directory")
    r.add_argument("scenario", type=resolve_file,
                   help="scenario file, or the name of a shipped one (hilmpc examples)")
    r.add_argument("--out", help="result directory (default results/<scenario name>)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. operation.rig_speed='80 rpm' or "
                        "model.sections[0].length=2000")
    r.add_argument("--model", choices=["m0", "m1"], help="drill-string model to simulate")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--controller", choices=["c", "fmu"], default="c",
                   help="c (default): the predictive phases run the controller's step, "
                        "written once in C (compiled once per model, cached); fmu: its "
                        "FMI 2.0 FMU, through FMPy")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sweep", help="run a parameter sweep of a scenario")
    s.add_argument("scenario", type=resolve_file,
                   help="scenario file, or the name of a shipped one (hilmpc examples)")
    s.add_argument("--out", help="result directory (default results/<scenario name>_sweep)")
    s.add_argument("--param", action="append", metavar="KEY=START:STOP:COUNT",
                   help="sweep parameter (repeat for a grid); replaces the file's [sweep]")
    s.add_argument("--set", action="append", metavar="KEY=VALUE")
    s.add_argument("--model", choices=["m0", "m1"])
    s.add_argument("--jobs", type=_positive_int, default=1, help="local worker processes")
    s.add_argument("--scheduler", help="address of a running Dask scheduler")
    s.add_argument("--retries", type=_count, default=1,
                   help="runs more of a point that failed before it counts as failed")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--resume", action="store_true",
                   help="continue an interrupted sweep: run only the points it has not "
                   "completed (same scenario and parameters)")
    s.set_defaults(func=cmd_sweep)

    m = sub.add_parser("modes", help="natural frequencies of a model description")
    m.add_argument("model", type=resolve_file, help="model description (.toml)")
    m.add_argument("--json", action="store_true")
    m.add_argument("--count", type=_positive_int, default=5, help="modes per DOF")
    m.add_argument("--shapes", metavar="FILE", help="write mode shapes (CSV)")
    m.add_argument("--top", choices=["clamped", "free"],
                   help="boundary at the top (default: the model's drive)")
    m.add_argument("--bottom", choices=["clamped", "free"],
                   help="boundary at the bit (default: the model's bit)")
    m.add_argument("--dofs", default="torsion,axial",
                   help="degrees of freedom, comma-separated: torsion, axial, lateral")
    m.add_argument("--element-length", type=_positive_number, help="largest element length [m]")
    m.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a model value, e.g. sections[0].length=2000")
    m.set_defaults(func=cmd_modes)

    w = sub.add_parser("well", help="a survey's well path (minimum curvature)")
    w.add_argument("survey", type=resolve_file,
                   help="CSV (md [m], inclination [deg], azimuth [deg]) or TOML")
    w.add_argument("--out", help="write well.png, well_path.csv and well.json here")
    w.add_argument("--max-dls", type=_positive_number, default=30.0, metavar="DEG",
                   help="refuse a dogleg severity above DEG per 30 m (default 30)")
    w.add_argument("--step", type=_positive_number, default=10.0, metavar="M",
                   help="spacing of well_path.csv [m] (default 10)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_well)

    g = sub.add_parser("drag", help="soft-string torque and drag in a surveyed well")
    g.add_argument("survey", type=resolve_file,
                   help="CSV (md [m], inclination [deg], azimuth [deg]) or TOML")
    g.add_argument("model", type=resolve_file, help="the string (its pipe sections, mud density)")
    g.add_argument("--mu-cased", type=float, default=0.2, help="friction factor above the shoe")
    g.add_argument("--mu-open", type=float, default=0.3, help="friction factor below the shoe")
    g.add_argument("--shoe", type=float, default=0.0, help="casing shoe [m MD] (default 0)")
    g.add_argument("--wob", type=float, default=0.0, help="weight on bit on bottom [kN]")
    g.add_argument("--tob", type=float, default=0.0, help="torque on bit on bottom [kN*m]")
    g.add_argument("--out", help="write profiles.png, broomstick.png and drag.json here")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_drag)

    d = sub.add_parser("reduce", help="M1 reduction error against M0 for a scenario")
    d.add_argument("scenario", type=resolve_file,
                   help="scenario file, or the name of a shipped one (hilmpc examples)")
    d.add_argument("--json", action="store_true")
    d.add_argument("--count", type=_positive_int, default=5, help="modes compared per DOF")
    d.add_argument("--set", action="append", metavar="KEY=VALUE")
    d.set_defaults(func=cmd_reduce)
    st = sub.add_parser("stability", help="critical loop delay of the uncompensated coupling")
    st.add_argument("scenario", type=resolve_file,
                    help="scenario file, or the name of a shipped one (hilmpc examples)")
    st.add_argument("--simulate", action="store_true",
                    help="check the naive critical delays against HIL simulations")
    st.add_argument("--json", action="store_true")
    st.add_argument("--set", action="append", metavar="KEY=VALUE")
    st.set_defaults(func=cmd_stability)

    cg = sub.add_parser("codegen", help="the predictive controller as a C99 project")
    cg.add_argument("scenario", type=resolve_file,
                    help="scenario file, or the name of a shipped one (hilmpc examples)")
    cg.add_argument("--out", required=True, help="project directory (a previous project is "
                    "replaced; a file of yours in it is refused, user/ carried over)")
    cg.add_argument("--set", action="append", metavar="KEY=VALUE")
    cg.add_argument("--no-build", action="store_true", help="write the sources only")
    cg.add_argument("--params-only", action="store_true",
                    help="retune DIR: rewrite only its run-time parameters")
    cg.add_argument("--prefix", default="hilmpc",
                    help="prefix of the C names, files and libraries (default: hilmpc), "
                         "so that two controllers link into one program")
    cg.add_argument("--fmu", action="store_true",
                    help="also build DIR/PREFIX.fmu, the controller as an FMI 2.0 "
                         "co-simulation FMU (needs FMPy: pip install 'hilmpc[fmu]')")
    cg.set_defaults(func=cmd_codegen)

    b = sub.add_parser("bench", help="time the controller step (the generated C)")
    b.add_argument("scenario", nargs="?", type=resolve_file, default="hil_phases",
                   help="scenario file, or the name of a shipped one")
    b.add_argument("--steps", type=_positive_int, default=100_000,
                   help="controller steps the C bench times")
    b.add_argument("--tight", type=_positive_number, metavar="F",
                   help="scale the drive's amplitude and rate limits by F so that they bind")
    b.add_argument("--rt", action="store_true",
                   help="also run the recording through the real-time loop hilmpc_rt "
                        "(wake-up latency, overruns; the scenario's duration in wall time)")
    b.add_argument("--cflags", default="-O2", metavar="FLAGS",
                   help="the compiler flags of the bench's build (default: -O2, the "
                        "generated Makefile's; the rig's build for its own CPU adds e.g. "
                        "-march=native; one flag alone as --cflags=-O3)")
    b.add_argument("--set", action="append", metavar="KEY=VALUE")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    x = sub.add_parser("examples", help="copy the shipped scenarios and models into DIR")
    x.add_argument("dir", help="where scenarios/ and models/ are written (never overwritten)")
    x.set_defaults(func=cmd_examples)

    e = sub.add_parser("emulate", help="the emulated stand against a rig controller over UDP")
    e.add_argument("scenario", type=resolve_file,
                   help="scenario file, or the name of a shipped one (hilmpc examples)")
    e.add_argument("--udp", required=True, metavar="HOST:PORT",
                   help="where hilmpc_rig (from hilmpc codegen) listens")
    e.add_argument("--set", action="append", metavar="KEY=VALUE")
    e.add_argument("--drop", type=float, default=0.0, help="drop measurements (probability)")
    e.add_argument("--corrupt", type=float, default=0.0, help="corrupt measurements")
    e.add_argument("--resend", type=float, default=0.0, help="re-send old measurements")
    e.add_argument("--drop-setpoints", type=float, default=0.0,
                   help="drop setpoints (probability)")
    e.add_argument("--seed", type=int, default=0, help="seed of the injected link faults")
    e.add_argument("--timeout-ms", type=_positive_number, default=20.0, help="wait for a setpoint")
    e.add_argument("--watchdog-ms", type=_positive_number, default=20.0,
                   help="no setpoint for this long: ramp to zero and stop")
    e.add_argument("--bye", action="store_true", help="end the rig program afterwards")
    e.add_argument("--realtime", action="store_true",
                   help="pace the stand to the wall clock (default: lock-step)")
    e.add_argument("--out", help="write metrics.json there")
    e.set_defaults(func=cmd_emulate)
    sub_parsers = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    for parser in sub_parsers.choices.values():
        for action in parser._actions:
            name = action.option_strings[0] if action.option_strings else action.dest
            if action.help is None and name in _COMMON_HELP:
                action.help = _COMMON_HELP[name]
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    single_blas_thread()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"hilmpc: error: {exc}", file=sys.stderr)
        return 2
    except NumericalFailure as exc:
        print(f"hilmpc: numerical failure: {exc}", file=sys.stderr)
        return 3
    except RunFailure as exc:
        print(f"hilmpc: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hilmpc: interrupted; no result directory was completed", file=sys.stderr)
        return 130
    except Exception as exc:
        # Ctrl-C inside compiled code (CasADi) can surface as a SystemError around it
        if any(isinstance(e, KeyboardInterrupt) for e in _chain(exc)):
            print("hilmpc: interrupted; no result directory was completed",
                  file=sys.stderr)
            return 130
        raise
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _chain(exc: BaseException):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def _terminate(signum, frame) -> None:
    """SIGTERM: the clean-ups of Ctrl-C (no half-written result directory, sweep workers
    ended, a sweep's completed points kept), then exit 143 at once."""
    from hilmpc.results import abort

    abort()
    print("hilmpc: terminated; no result directory was completed", file=sys.stderr)
    sys.stderr.flush()
    sys.stdout.flush()
    os._exit(143)


if __name__ == "__main__":
    sys.exit(main())
