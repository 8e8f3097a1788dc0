"""``hilmpc run`` for ``kind = "hil"``: HIL runs against their reference, metrics, plots."""

from __future__ import annotations

import re
import textwrap
import time
from pathlib import Path

import numpy as np
import scipy.io

from hilmpc.analysis.figures import subplots
from hilmpc.analysis.titles import physics_title
from hilmpc.config.phases import hil_phases
from hilmpc.config.schema import Scenario
from hilmpc.controller.predictive import PredictiveController
from hilmpc.hil.cosim import run_hil, run_reference
from hilmpc.hil.fidelity import fidelity
from hilmpc.hil.sensitivity import reference_sensitivity
from hilmpc.results import write_csv
from hilmpc.signals import column, public
from hilmpc.units import in_unit
from hilmpc.version import __version__


def run_mode(scenario: Scenario, controller_factory=None, progress: bool | str = False):
    """One HIL run of ``scenario.hil.mode`` (:func:`hilmpc.hil.cosim.run_hil`), the
    predictive mode with the loop's controller unless ``controller_factory`` gives another:
    the compiled C step (:class:`hilmpc.controller.predictive.PredictiveController`)."""
    factory = controller_factory
    if factory is None and scenario.hil.mode == "predictive":
        factory = PredictiveController
    return run_hil(scenario, progress=progress, controller_factory=factory)


def _mat_name(text: str) -> str:
    """A MATLAB variable name: letters, digits and underscores, at most 63 characters."""
    return re.sub(r"\W", "_", text)[:63]


def hil_run(scenario: Scenario, out: Path, controller: str = "c",
            progress: bool = False) -> dict:
    """Every phase against the reference. The predictive phases run the controller's step
    (:class:`hilmpc.controller.predictive.PredictiveController`: the C step, compiled once per
    model); ``controller = "fmu"``: through the FMU of the C controller generated for the
    phase (:mod:`hilmpc.controller.fmu`, through FMPy; the project written to
    ``out/c_controller_<phase>/``)."""
    start = scenario.simulation.analysis_start or 0.5 * scenario.simulation.duration
    ref = run_reference(scenario)
    metrics: dict = {"scenario": scenario.name, "hilmpc_version": __version__, "runs": {},
                     "controller": controller}
    if scenario.hil.reference_sensitivity > 0:
        metrics["reference_sensitivity"] = reference_sensitivity(
            scenario, ref, scenario.hil.reference_sensitivity)
    panels = []
    mat: dict[str, dict[str, np.ndarray]] = {}  # timeseries.mat: one struct per run
    for name, sc in hil_phases(scenario):
        factory = PredictiveController
        if controller == "fmu" and sc.hil.mode == "predictive":
            from hilmpc.controller.fmu import build_fmu, fmu_controller_factory
            from hilmpc.controller.project import generate

            project = out / f"c_controller_{name}"
            generate(sc, project)
            factory = fmu_controller_factory(build_fmu(project, sc))
        t0 = time.perf_counter()
        res = run_hil(sc, progress=f"{scenario.name} [{name}]" if progress else False,
                      controller_factory=factory)
        wall = time.perf_counter() - t0
        fid = fidelity(res, ref, start)
        fid.update(mode=sc.hil.mode, causality=sc.hil.causality, info=res.info,
                   wall_time_s=wall)
        metrics["runs"][name] = fid
        panels.append((name, res))
        cols = {"t_s": res.t, **{column(k): v for k, v in res.signals.items()}}
        write_csv(out / f"timeseries_{name}.csv", cols)
        mat[_mat_name(f"phase_{name}")] = {k: np.asarray(v, float) for k, v in cols.items()}
    ref_cols = {"t_s": ref.t, **{column(k): v for k, v in public(ref.signals).items()}}
    write_csv(out / "timeseries_reference.csv", ref_cols)
    mat["reference"] = {k: np.asarray(v, float) for k, v in ref_cols.items()}
    # struct fields are column names with their unit, up to 63 characters (MATLAB 7.6)
    scipy.io.savemat(out / "timeseries.mat", mat, do_compression=True, long_field_names=True)
    title = physics_title(scenario)
    _plot(panels, ref, out / "hil.png", title, metrics["runs"])
    identified = [(n, r) for n, r in panels if "identified_static_friction" in r.signals]
    if identified:
        _plot_identification(identified, ref, out / "rock_identification.png", title,
                             scenario)
    return metrics


def _true_laws(scenario: Scenario) -> list[tuple[str, tuple[float, float, float]]]:
    """(label, (mu_s, mu_c, decay)) of the true rock: the bit law, or per formation layer
    the law the load cell sees, mu + cutting torque / (WOB R) (the cutting torque is a
    constant at constant ROP and WOB: it shifts both friction coefficients)."""
    from hilmpc.physics.bitrock import BitRockLaw
    from hilmpc.stand.rock import true_rock

    sc = true_rock(scenario)
    if sc.formation is None:
        f = sc.model.bit.friction
        return [("true rock", (f.static_friction, f.kinetic_friction, f.decay))]
    op = sc.operation
    law = BitRockLaw(sc.model.bit, op, sc.formation)
    out = []
    for i, lay in enumerate(sc.formation.layers):
        shift = law.cutting_torque(lay.strength) / (op.weight_on_bit * law.R)
        f = lay.friction
        out.append((lay.name or f"layer {i}", (f.static_friction + shift,
                                               f.kinetic_friction + shift, f.decay)))
    return out


def _plot_identification(panels, ref, path: Path, title: str, scenario: Scenario) -> None:
    """The identified bit law against the truth over time, one column per run: static and
    kinetic friction, the decay of the falling branch, and the bit speed (the breakaways
    that reveal the static friction) against the reference's."""
    fig, axes = subplots(3, len(panels), figsize=(6.5 * len(panels) + 1, 8.5),
                         sharex=True, squeeze=False)
    truths = _true_laws(scenario)
    rpm = in_unit("rpm")
    for col, (name, res) in enumerate(panels):
        ax_mu, ax_decay, ax_speed = axes[:, col]
        for key, label, color in (("static", "static", "C3"), ("kinetic", "kinetic", "C0")):
            ax_mu.plot(res.t, res.signals[f"identified_{key}_friction"], color=color, lw=1.2,
                       label=f"identified {label}")
        ax_decay.plot(res.t, res.signals["identified_decay"], color="C2", lw=1.2,
                      label="identified decay")
        for k, (label, (mu_s, mu_c, decay)) in enumerate(truths):
            style = dict(ls=("--", ":", "-.")[k % 3], lw=1.0)
            ax_mu.axhline(mu_s, color="C3", **style, label=f"{label}: static {mu_s:.3g}")
            ax_mu.axhline(mu_c, color="C0", **style, label=f"{label}: kinetic {mu_c:.3g}")
            ax_decay.axhline(decay, color="C2", **style, label=f"{label}: {decay:.3g}")
        ax_mu.set_ylabel("friction coefficient [-]")
        ax_decay.set_ylabel("decay of the falling branch [-]")
        ax_mu.set_title(f"{name}: bit-rock law identified from the rock load cell",
                        fontsize=9)
        ax_speed.plot(ref.t, rpm * ref.signals["omega_bit"], color="0.6", lw=2.0,
                      label="reference")
        ax_speed.plot(res.t, rpm * res.signals["bit_speed"], lw=1.0, label="HIL")
        ax_speed.set_ylabel("bit speed [rpm]")
        ax_speed.set_xlabel("time [s]")
        for ax in (ax_mu, ax_decay, ax_speed):
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=7)
    fig.suptitle(textwrap.fill(f"{title}: identified bit-rock law against the true rock",
                               int(9 * fig.get_figwidth())), fontsize=11)  # chars per line
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _fidelity_label(fid: dict | None) -> str:
    """The run's fidelity for its title: global bit-speed J2 and the stick-slip period and
    severity errors against the reference [%]."""
    if not fid:
        return ""
    parts = []
    j2 = fid.get("global", {}).get("bit_speed", {}).get("J2")
    if j2 is not None:
        parts.append(f"J2 bit speed {100 * j2:.2f} %")
    feats = fid.get("features", {})
    for key, label in (("period_s_relative_error", "period"),
                       ("severity_relative_error", "severity")):
        if feats.get(key) is not None:
            parts.append(f"{label} {100 * feats[key]:+.1f} %")
    return "\n" + ", ".join(parts) if parts else ""


def hil_figure(scenario: Scenario, name: str, result, reference,
               fidelity_figures: dict | None = None):
    """The figure of one HIL run (``result``, a :class:`hilmpc.hil.cosim.HilResult`)
    against its reference (:func:`_plot`'s panels, one row)."""
    fig = _plot([(name, result)], reference, None, physics_title(scenario),
                {name: fidelity_figures} if fidelity_figures else None)
    fig.set_label("hil")
    return fig


def _plot(panels, ref, path: Path | None, title: str, fidelities: dict | None = None):
    """One row per run: bit and cut speed [rpm] against the reference, the run's fidelity
    in its title (a diverged run with an inset of its growth up to where it was stopped);
    a column with the torque on bit and at the cut [kN m] against the reference's; with
    the axial channel a column with the WOB against the reference's, with the lateral
    channel one with the lateral displacement at the cut (both planes) against the
    reference's."""
    rpm = in_unit("rpm")
    columns = ["speed", "torque"] + (["wob"] if "wob" in panels[0][1].signals else []) + \
        (["lateral"] if "interface_lateral_y" in panels[0][1].signals else [])
    fig, axes = subplots(len(panels), len(columns),
                         figsize=(5.5 * len(columns) + 5, 2.6 * len(panels) + 0.6),
                         sharex=True, squeeze=False,
                         gridspec_kw={"width_ratios": [2] + [1] * (len(columns) - 1)})
    for row, (name, res) in zip(axes, panels, strict=True):
        ax = row[0]
        ax.plot(ref.t, rpm * ref.signals["omega_bit"], color="0.6", lw=2.0,
                label="reference (bit)")
        ax.plot(res.t, rpm * res.signals["bit_speed"], lw=1.0, label="HIL (bit)")
        ax.plot(res.t, rpm * res.signals["interface_speed"], lw=0.8, alpha=0.8,
                label="HIL (cut)")
        state = "stable" if res.stable else f"diverged, stopped at {res.stopped_at:.2f} s"
        ax.set_title(f"{name}: {res.info['mode']}, {res.info['causality']} command, "
                     f"delay sensor {1e3 * res.info['sensor_delay_s']:.0f} ms + actuator "
                     f"{1e3 * res.info['actuator_delay_s']:.0f} ms ({state})"
                     + _fidelity_label((fidelities or {}).get(name)), fontsize=9)
        lim = 1.5 * rpm * float(np.abs(ref.signals["omega_bit"]).max())
        ax.set_ylim(-0.3 * lim, lim)
        ax.set_ylabel("speed [rpm]")
        ax.grid(alpha=0.3)
        if not res.stable:
            _growth_inset(ax, res, rpm)
        for ax, col in zip(row[1:], columns[1:], strict=True):
            if col == "torque":
                kNm = 1e-3
                ax.plot(ref.t, kNm * ref.signals["torque_cut"], color="0.6", lw=2.0,
                        label="reference (cut)")
                ax.plot(ref.t, kNm * ref.signals["torque_bit"], color="0.35", lw=0.8,
                        ls="--", label="reference (bit)")
                ax.plot(res.t, kNm * res.signals["interface_torque"], color="C1", lw=0.9,
                        label="HIL (cut)")
                ax.plot(res.t, kNm * res.signals["bit_torque"], color="C0", lw=0.7,
                        alpha=0.8, label="HIL (bit)")
                top = kNm * float(max(np.abs(ref.signals["torque_bit"]).max(),
                                      np.abs(ref.signals["torque_cut"]).max()))
                ax.set_ylim(-0.3 * top, 1.4 * top)
                ax.set_ylabel("torque [kN m]")
                ax.set_title(f"{name}: torsional channel", fontsize=9)
            elif col == "wob":
                wob = ref.signals["wob"] / 1e3
                ax.plot(ref.t, wob, color="0.6", lw=2.0, label="reference WOB")
                ax.plot(res.t, res.signals["wob"] / 1e3, lw=1.0, label="HIL WOB")
                span = float(wob.max() - wob.min())
                ax.set_ylim(wob.min() - 0.5 * span, wob.max() + 0.5 * span)
                ax.set_ylabel("WOB [kN]")
                ax.set_title(f"{name}: axial channel", fontsize=9)
            else:
                for d, color in (("y", "C0"), ("z", "C1")):
                    ax.plot(ref.t, 1e3 * ref.signals[f"{d}_cut"], color=color, lw=2.5,
                            alpha=0.35, label=f"reference {d}")
                    ax.plot(res.t, 1e3 * res.signals[f"interface_lateral_{d}"], color=color,
                            lw=1.0, label=f"HIL {d}")
                span = 1e3 * float(max(np.abs(ref.signals["y_cut"]).max(),
                                       np.abs(ref.signals["z_cut"]).max(), 1e-6))
                ax.set_ylim(-1.5 * span, 1.5 * span)
                ax.set_ylabel("lateral at the cut [mm]")
                ax.set_title(f"{name}: lateral channel", fontsize=9)
            ax.grid(alpha=0.3)
    for ax in axes[0]:
        ax.legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def _growth_inset(ax, res, rpm: float) -> None:
    """An inset of a diverged run up to where it was stopped: the bit and cut speeds'
    deviation from their first value [rpm] on a symmetric log scale, so that the growth
    (a straight envelope for an exponential one) is visible where the main axes show a
    spike at the start."""
    inset = ax.inset_axes([0.42, 0.45, 0.3, 0.5])
    for key, label in (("bit_speed", "bit"), ("interface_speed", "cut")):
        v = rpm * np.asarray(res.signals[key], float)
        inset.plot(res.t, v - v[0], lw=0.8, label=label)
    inset.set_yscale("symlog", linthresh=1.0)
    inset.set_xlim(0.0, float(res.t[-1]))
    inset.set_title("growth until stopped [rpm]", fontsize=7)
    inset.tick_params(labelsize=6)
    inset.grid(alpha=0.3)
    inset.legend(fontsize=6, loc="upper left")
