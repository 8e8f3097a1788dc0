"""Figures written by ``hilmpc run`` and ``hilmpc sweep`` (on the pyplot-free figures of
:mod:`hilmpc.analysis.figures`)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from hilmpc.analysis.figures import figure, subplots
from hilmpc.units import in_unit

RPM = in_unit("rpm")

# how sweep parameters (SI in the tables) are shown on plot axes
DISPLAY = {
    "operation.rig_speed": ("rig speed [rpm]", RPM),
    "operation.weight_on_bit": ("weight on bit [kN]", in_unit("kN")),
    "operation.rate_of_penetration": ("rate of penetration [m/h]", in_unit("m/h")),
    "hil.stand.delays.sensor": ("sensor delay [ms]", in_unit("ms")),
    "hil.stand.delays.actuator": ("actuator delay [ms]", in_unit("ms")),
    "hil.seed": ("seed of the sensor noise and jitter [-]", 1.0),
    "model.well.survey": ("well (survey file)", 1.0),
}


# how sweep metrics (SI, fractions) are shown on plot axes
METRIC_DISPLAY = {
    "severity": ("stick-slip severity [-]", 1.0),
    "stick_time_fraction": ("stick time fraction [%]", 100.0),
    "period_s": ("stick-slip period [s]", 1.0),
    "bit_torque_peak_Nm": ("peak torque on bit [kN m]", in_unit("kN")),
    "bit_torque_mean_Nm": ("mean torque on bit [kN m]", in_unit("kN")),
    "torque_rig_mean_Nm": ("mean surface torque [kN m]", in_unit("kN")),
    "global_J2_bit_speed": ("bit-speed J2 [%]", 100.0),
    "tracking_J2_interface_speed": ("cut-speed tracking J2 [%]", 100.0),
    "stable": ("stable (1 yes, 0 no)", 1.0),
    "global_J2_lateral_cut": ("lateral J2 at the cut, first cycle [-]", 1.0),
    "whole_run_J2_lateral_cut": ("lateral J2 at the cut, whole run [-]", 1.0),
    "period_times_f1": ("stick-slip period x f1 [-] (1: first mode, f1/f2: second)", 1.0),
}



def _finish(fig: Figure, path: Path | None, dpi: int) -> Figure:
    """Save ``fig`` to ``path`` (PNG, ``dpi``) when one is given; return the figure."""
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


def display(key: str) -> tuple[str, float]:
    """Axis label and factor from SI for a sweep key: the table's, else a mismatch key's
    relative change in %, a length in m, or the key's last part in words."""
    if key in DISPLAY:
        return DISPLAY[key]
    if key in METRIC_DISPLAY:
        return METRIC_DISPLAY[key]
    last = key.split(".")[-1].replace("_", " ")
    if ".rock_mismatch." in key or ".mismatch." in key:
        return (f"{'rock ' if '.rock_' in key else ''}{last} mismatch [%]", 100.0)
    if key.endswith(".length"):
        section = key.split(".")[-2].replace("sections[", "section ").rstrip("]")
        return (f"{section} length [m]", 1.0)
    return (last, 1.0)


def value_label(key: str, value) -> str:
    """A sweep point's value as a legend or axis reads it: a number in the key's
    engineering unit, a file by its name without the directory and suffix."""
    if isinstance(value, str):
        return Path(value).stem if value.endswith((".csv", ".toml", ".npz")) else value
    label, factor = display(key)
    return f"{label.split(' [')[0]} {factor * value:g}"


def _varying(table: list[dict], metrics: list[str], tolerance: float = 1e-3) -> list[str]:
    """The metrics that vary over the table by more than ``tolerance`` of their largest
    magnitude (a panel of a constant says nothing, least of all on an axis that
    magnifies the round-off); all of them if none varies."""
    def varies(m):
        v = np.array([float(r[m]) for r in table if r.get(m) is not None], float)
        v = v[np.isfinite(v)]
        return v.size > 1 and np.ptp(v) > tolerance * max(np.abs(v).max(), 1e-300)
    return [m for m in metrics if varies(m)] or metrics


def stick_slip_timeseries(t, signals: dict, path: Path | None, title: str,
                          window: tuple[float, float] | None = None) -> Figure:
    """Angular speed at rig, cut (top of BHA) and bit; torque at bit and at the cut (and
    the surface torque where a constant-speed drive holds the rig); with
    the axial DOFs the weight on bit and the compression through the cut [kN], and the
    hook load [kN] where the hook holds the string."""
    axial = "force_cut" in signals
    hook = "hook_load" in signals
    rows = 2 + int(axial) + int(hook)
    fig, axes = subplots(rows, 1, figsize=(11, 3.25 * rows), sharex=True)
    sel = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    ax = axes[0]
    for key, label in (("omega_rig", "rig"), ("omega_cut", "cut / top of BHA (2)"),
                       ("omega_bit", "bit (1)")):
        ax.plot(t[sel], signals[key][sel] * RPM, label=label, lw=1.0)
    stick = signals["stick"][sel] > 0.5
    if stick.any():
        ax.fill_between(t[sel], 0, 1, where=stick, transform=ax.get_xaxis_transform(),
                        color="tab:red", alpha=0.12, label="bit sticks")
    ax.set_ylabel("angular speed [rpm]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax = axes[1]
    if "torque_rig" in signals:
        ax.plot(t[sel], signals["torque_rig"][sel] / 1e3, label="surface (rig)", lw=1.0,
                color="tab:purple")
    ax.plot(t[sel], signals["torque_bit"][sel] / 1e3, label="bit", lw=1.0)
    ax.plot(t[sel], signals["torque_cut"][sel] / 1e3, label="cut", lw=1.0)
    ax.set_ylabel("torque [kN m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    if axial:
        ax = axes[2]
        ax.plot(t[sel], signals["wob"][sel] / 1e3, label="weight on bit", lw=1.0)
        ax.plot(t[sel], signals["force_cut"][sel] / 1e3, label="compression at the cut",
                lw=1.0)
        ax.set_ylabel("axial force [kN]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    if hook:
        ax = axes[-1]
        ax.plot(t[sel], signals["hook_load"][sel] / 1e3, color="tab:green", lw=1.0)
        ax.set_ylabel("hook load [kN]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return _finish(fig, path, 110)


def reduction_admittance(omega, y0, y1, path: Path | None, title: str) -> Figure:
    f = omega / (2 * np.pi)
    fig, axes = subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].loglog(f, np.abs(y0), label="M0", lw=2)
    axes[0].loglog(f, np.abs(y1), "--", label="M1", lw=1.2)
    axes[0].set_ylabel("|w_cut / T_cut| [rad/(N m s)]")
    axes[0].legend()
    axes[0].grid(alpha=0.3, which="both")
    axes[0].set_title(title)
    axes[1].semilogx(f, np.abs(y1 - y0) / np.abs(y0).max())
    axes[1].set_ylabel("|Y1 - Y0| / max|Y0|")
    axes[1].set_xlabel("frequency [Hz]")
    axes[1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _finish(fig, path, 110)


def frequency_vs_length(lengths, freqs, path: Path | None, specimen_hz: float | None,
                        title: str) -> Figure:
    fig, ax = subplots(figsize=(7.5, 5))
    freqs = np.asarray(freqs)
    for k in range(freqs.shape[1]):
        ax.loglog(lengths, freqs[:, k], "o-", label=f"torsional mode {k + 1}")
    if specimen_hz is not None:
        ax.axhline(specimen_hz, color="tab:red", ls="--",
                   label=f"BHA specimen, 1st torsional: {specimen_hz:.1f} Hz")
    ax.set_xlabel("drill-string length [m]")
    ax.set_ylabel("natural frequency [Hz]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return _finish(fig, path, 110)


def sweep_lines(table: list[dict], key: str, metrics: list[str], path: Path | None) -> Figure:
    """Metrics against one parameter (constant metrics left out), in engineering units."""
    label, factor = display(key)
    metrics = _varying(table, metrics)
    xs = [value_label(key, row[key]) if isinstance(row[key], str) else row[key] * factor
          for row in table]
    fig, axes = subplots(len(metrics), 1, figsize=(7, 2.3 * len(metrics)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, m in zip(axes, metrics, strict=True):
        name, scale = display(m)
        ax.plot(xs, [float(row[m]) * scale if row.get(m) is not None else np.nan
                     for row in table], "o-")
        if m == "period_s" and all(row.get("f2_torsion_hz") for row in table):
            # the first two torsional modes' periods: which one the cycle rides
            for f, style, text in (("f1_torsion_hz", "--", "1/f1"),
                                   ("f2_torsion_hz", ":", "1/f2")):
                ax.plot(xs, [1.0 / row[f] for row in table], style, color="0.4", lw=1.0,
                        label=f"{text} (torsional mode, rig clamped)")
            ax.legend(fontsize=7)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(label)
    fig.tight_layout()
    return _finish(fig, path, 110)


def sweep_lines_by(table: list[dict], key: str, group: str, metrics: list[str],
                   path: Path | None) -> Figure:
    """Metrics against a parameter, one line per value of a categorical one (constant
    metrics left out); a categorical parameter (files, names) on the axis by its values
    in their order."""
    label, factor = display(key)
    metrics = _varying(table, metrics)
    fig, axes = subplots(len(metrics), 1, figsize=(7, 2.3 * len(metrics)), sharex=True)
    axes = np.atleast_1d(axes)
    ticks = list(dict.fromkeys(r[key] for r in table)) \
        if any(isinstance(r[key], str) for r in table) else None

    def position(value) -> float:
        return float(ticks.index(value)) if ticks is not None else value * factor

    for g in sorted({row[group] for row in table}):
        rows = sorted((r for r in table if r[group] == g), key=lambda r: position(r[key]))
        for ax, m in zip(axes, metrics, strict=True):
            name, scale = display(m)
            ax.plot([position(r[key]) for r in rows],
                    [float(r[m]) * scale if r.get(m) is not None else np.nan for r in rows],
                    "o-", label=value_label(group, g) if isinstance(g, str) else str(g))
            ax.set_ylabel(name, fontsize=8)
            ax.grid(alpha=0.3)
    if ticks is not None:
        axes[-1].set_xticks(range(len(ticks)), [value_label(key, v) for v in ticks])
        label = display(key)[0]
    axes[0].legend(fontsize=8, title=display(group)[0])
    axes[-1].set_xlabel(label)
    fig.tight_layout()
    return _finish(fig, path, 110)


def sweep_scatter(table: list[dict], keys: list[str], metrics: list[str],
                  path: Path | None) -> Figure:
    """Monte-Carlo study: each metric against each sampled parameter (constant metrics
    left out)."""
    metrics = _varying(table, metrics)
    fig, axes = subplots(len(metrics), len(keys), figsize=(3.2 * len(keys),
                         2.3 * len(metrics)), squeeze=False, sharey="row")
    for i, m in enumerate(metrics):
        name, scale = display(m)
        ys = [float(row[m]) * scale if row.get(m) is not None else np.nan for row in table]
        for j, k in enumerate(keys):
            label, factor = display(k)
            axes[i, j].plot([row[k] * factor for row in table], ys, "o", ms=4)
            axes[i, j].grid(alpha=0.3)
            if i == len(metrics) - 1:
                axes[i, j].set_xlabel(label, fontsize=8)
        axes[i, 0].set_ylabel(name, fontsize=8)
    fig.tight_layout()
    return _finish(fig, path, 100)


def rock_sweep(table: list[dict], path: Path | None, floor: float = 0.03) -> Figure:
    """A rock-mismatch study: per point the predictive coupling's bit-speed J2 beside the
    uncompensated stand's on the same rock, and the identified static and kinetic
    friction against the true ones."""
    points = np.arange(len(table))
    col = lambda key: np.array([float(r[key]) if r.get(key) is not None else np.nan  # noqa: E731
                                for r in table])
    fig, (ax_j, ax_id) = subplots(1, 2, figsize=(13, 4.2),
                                  gridspec_kw={"width_ratios": [2, 1]})
    ax_j.bar(points - 0.2, 100 * col("global_J2_bit_speed"), 0.4, label="predictive, 20 ms")
    if "uncompensated_J2_bit_speed" in table[0]:
        ax_j.bar(points + 0.2, 100 * col("uncompensated_J2_bit_speed"), 0.4, color="0.7",
                 label="uncompensated stand, 0 ms")
    if "reference_sensitivity_J2_bit_speed" in table[0]:
        p = 100 * float(table[0]["reference_sensitivity_static_friction"])
        ax_j.plot(points, 100 * col("reference_sensitivity_J2_bit_speed"), "k_", ms=12,
                  mew=2, label=f"the reference against itself, static friction ±{p:g} %")
    ax_j.axhline(100 * floor, color="C3", ls="--", lw=1, label=f"{100 * floor:g} %")
    ax_j.set_xlabel("sweep point")
    ax_j.set_ylabel("bit-speed J2 [%] (to the end of the first cycle)")
    ax_j.set_title("fidelity on a rock the controller was not told of", fontsize=10)
    ax_j.legend(fontsize=8)
    ax_j.grid(alpha=0.3, axis="y")
    for key, color in (("static_friction", "C3"), ("kinetic_friction", "C0")):
        if f"identified_{key}" in table[0]:
            ax_id.plot(col(f"true_{key}"), col(f"identified_{key}"), "o", ms=4, color=color,
                       label=key.replace("_", " "))
    lims = ax_id.get_xlim()
    ax_id.plot(lims, lims, color="0.5", lw=0.8)
    ax_id.set_xlabel("true [-]")
    ax_id.set_ylabel("identified at the end of the run [-]")
    ax_id.set_title("the identified law", fontsize=10)
    ax_id.legend(fontsize=8)
    ax_id.grid(alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path, 100)


def sweep_overlay(series: list[tuple], path: Path | None) -> Figure:
    """Per sweep point (label, t, bit speed [rad/s], torque on bit [N m] or None) a row:
    the bit speed [rpm] and beside it the torque on bit [kN m], as the source study's
    Fig. 3 shows stick-slip growing with the string's length."""
    torque = any(s[3] is not None for s in series)
    fig, axes = subplots(len(series), 2 if torque else 1,
                         figsize=(14 if torque else 10, 1.6 * len(series) + 0.8),
                         sharex=True, squeeze=False)
    for row, (label, t, omega, tq) in zip(axes, series, strict=True):
        row[0].plot(t, RPM * omega, lw=0.9)
        row[0].set_ylabel(label, fontsize=8)
        if torque and tq is not None:
            row[1].plot(t, in_unit("kN") * tq, lw=0.9, color="C3")
        for ax in row:
            ax.grid(alpha=0.3)
    axes[0, 0].set_title("bit speed [rpm]")
    if torque:
        axes[0, 1].set_title("torque on bit [kN m]")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    return _finish(fig, path, 100)


def _grid(table: list[dict], kx: str, ky: str, metric: str):
    """(xs, ys, Z[len(ys), len(xs)]) of a metric over a two-parameter grid (NaN where a
    point has none)."""
    xs = sorted({row[kx] for row in table})
    ys = sorted({row[ky] for row in table})
    Z = np.full((len(ys), len(xs)), np.nan)
    for row in table:
        v = row.get(metric)
        if v is not None:
            Z[ys.index(row[ky]), xs.index(row[kx])] = v
    return xs, ys, Z


def regime_map(table: list[dict], kx: str, ky: str, start: str, path: Path | None,
               differ: float = 0.2) -> Figure:
    """The stick-slip regime over a two-parameter grid (WOB x rpm) from each initial state
    (``start``: the sweep's categorical key, simulation.initial_state): per cell the
    period in units of the first torsional mode's, period x f1 (near 1 or above: the cycle
    rides the first mode; near f1 / f2: the second; the colour), and the severity (the
    number); "no stick": a torsional oscillation in which the bit never stops. Cells where
    the starts settle on different cycles (period x f1 apart by more than ``differ``, or
    the bit sticking from one start and not from the other) are outlined in red on every
    panel: there more than one cycle exists."""
    starts = sorted({row[start] for row in table}, key=lambda v: v != "steady_rotation")
    (lx, fx), (ly, fy) = display(kx), display(ky)
    grids = {}
    for st in starts:
        rows = [r for r in table if r[start] == st]
        xs, ys, P = _grid(rows, kx, ky, "period_times_f1")
        _, _, S = _grid(rows, kx, ky, "severity")
        _, _, F = _grid(rows, kx, ky, "stick_time_fraction")
        grids[st] = (P, S, np.nan_to_num(F) > 0)
    P_all = np.array([g[0] for g in grids.values()])
    sticks = np.array([g[2] for g in grids.values()])
    finite = np.isfinite(P_all)
    lo = np.where(finite, P_all, np.inf).min(axis=0)
    hi = np.where(finite, P_all, -np.inf).max(axis=0)
    differs = ((hi - lo) > differ) | (sticks.any(axis=0) & ~sticks.all(axis=0))
    titles = {"steady_rotation": "from the steady rotation", "from_rest": "from rest"}
    fig, axes = subplots(1, len(starts), figsize=(6.2 * len(starts) + 1, 5.6),
                         squeeze=False)
    ex, ey = _edges(np.array(xs) * fx), _edges(np.array(ys) * fy)
    for ax, st in zip(axes[0], starts, strict=True):
        P, S, stick = grids[st]
        mesh = ax.pcolormesh(ex, ey, P, shading="flat", cmap="coolwarm_r", vmin=0.0,
                             vmax=2.0)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                mode = "-" if not np.isfinite(P[i, j]) else \
                    ("2nd" if P[i, j] < 0.7 else "1st")
                if not stick[i, j]:
                    mode = "no stick"
                ax.text(x * fx, y * fy, f"{mode}\n{S[i, j]:.2f}", ha="center",
                        va="center", fontsize=7)
                if differs[i, j]:
                    ax.add_patch(Rectangle((ex[j], ey[i]), ex[j + 1] - ex[j],
                                           ey[i + 1] - ey[i], fill=False, ec="red", lw=1.8))
        ax.set_xlabel(lx)
        ax.set_ylabel(ly)
        ax.set_title(titles.get(st, f"from {st}"), fontsize=10)
    fig.colorbar(mesh, ax=axes[0].tolist(),
                 label="stick-slip period x f1 [-] (1: first mode, f1/f2: second)")
    fig.suptitle("which torsional mode the stick-slip rides (colour) and its severity "
                 "(number);\nred: the two starts settle on different cycles", fontsize=10)
    return _finish(fig, path, 110)


def sweep_map(table: list[dict], kx: str, ky: str, metric: str, path: Path | None) -> Figure:
    (lx, fx), (ly, fy) = display(kx), display(ky)
    xs, ys, Z = _grid(table, kx, ky, metric)
    name, scale = display(metric)
    Z = Z * scale
    fig, ax = subplots(figsize=(7.5, 5.5))
    mesh = ax.pcolormesh(_edges(np.array(xs) * fx), _edges(np.array(ys) * fy), Z,
                         shading="flat", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=name)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            if np.isfinite(Z[i, j]):
                ax.text(x * fx, y * fy, f"{Z[i, j]:.2f}", ha="center", va="center",
                        fontsize=7, color="w")
    ax.set_xlabel(lx)
    ax.set_ylabel(ly)
    ax.set_title(f"{name.split(' [')[0]} map")
    fig.tight_layout()
    return _finish(fig, path, 110)


def _edges(v):
    v = np.asarray(v, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


PHASE_COLOURS = ("tab:green", "tab:orange", "tab:blue", "tab:purple", "tab:brown")


def _shade_phases(ax, spans: list[dict]) -> None:
    names = list(dict.fromkeys(s["phase"] for s in spans))
    for s in spans:
        colour = PHASE_COLOURS[names.index(s["phase"]) % len(PHASE_COLOURS)]
        ax.axvspan(s["t_start_s"], s["t_end_s"], color=colour, alpha=0.08, lw=0)


def drilling_timeseries(t, signals: dict, spans: list[dict], path: Path | None,
                        title: str) -> Figure:
    """A run through a formation: torque at the bit, speeds at bit and rig, bending
    moment at the bit and lateral displacement at the actuator position (the cut), with
    the soft / transition / hard phases shaded."""
    lateral = "y_cut" in signals
    rows = 4 if lateral else 3
    fig, axes = subplots(rows, 1, figsize=(11, 2.3 * rows + 0.8), sharex=True)
    ax = axes[0]
    ax.plot(t, signals["torque_bit"] / 1e3, lw=0.8, color="tab:red")
    ax.set_ylabel("torque at bit [kN m]")
    ax.set_title(title)
    ax = axes[1]
    ax.plot(t, signals["omega_rig"] * RPM, lw=0.8, label="rig")
    ax.plot(t, signals["omega_bit"] * RPM, lw=0.8, label="bit (1)")
    ax.set_ylabel("speed [rpm]")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[2]
    ax.plot(t, np.hypot(signals["moment_bit_y"], signals["moment_bit_z"]) / 1e3, lw=0.9)
    ax.set_ylabel("bending moment\nat bit [kN m]")
    if lateral:
        ax = axes[3]
        ax.plot(t, signals["y_cut"] * 1e3, lw=0.6, label="y")
        ax.plot(t, signals["z_cut"] * 1e3, lw=0.6, label="z")
        ax.plot(t, np.hypot(signals["y_cut"], signals["z_cut"]) * 1e3, lw=0.8, color="k",
                label="amplitude")
        ax.set_ylabel("lateral at cut (2) [mm]")
        ax.legend(loc="upper left", fontsize=8)
    for ax in axes:
        _shade_phases(ax, spans)
        ax.grid(alpha=0.3)
    names = list(dict.fromkeys(s["phase"] for s in spans))
    handles = [Rectangle((0, 0), 1, 1, color=PHASE_COLOURS[i % len(PHASE_COLOURS)],
                             alpha=0.25) for i in range(len(names))]
    axes[0].legend(handles, names, loc="upper left", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return _finish(fig, path, 110)


def lateral_spectrum(t, signals: dict, spans: list[dict], path: Path | None, title: str,
                     natural=()) -> Figure:
    """Amplitude spectra of the lateral displacement at the cut, one line per phase: Welch
    averages (Hann segments of 4 s, or the phase's length if shorter, half overlapping) of
    both planes, as the RMS amplitude per frequency bin [mm] (sqrt of the power spectrum,
    y and z summed). ``natural``: (label, frequencies [Hz]) marked as dashed lines (the
    BHA spans' lateral frequencies, :func:`hilmpc.analysis.modes.bha_span_frequencies`).
    Shown from the segment's resolution to 3 x the highest of them (at least 50 Hz, at most
    the Nyquist frequency)."""
    from scipy.signal import welch

    fig, ax = subplots(figsize=(9, 4.5))
    dt = float(np.mean(np.diff(t)))
    phases = list(dict.fromkeys(s["phase"] for s in spans)) if spans else ["run"]
    f_lo, top = None, 0.0
    for name in phases:
        sel = np.zeros(len(t), dtype=bool)
        for s in spans or [{"phase": "run", "t_start_s": t[0], "t_end_s": t[-1]}]:
            if s["phase"] == name:
                sel |= (t >= s["t_start_s"]) & (t <= s["t_end_s"])
        if sel.sum() < 64:
            continue
        nper = int(min(sel.sum(), round(4.0 / dt)))
        power = 0.0
        for key in ("y_cut", "z_cut"):
            f, p = welch(signals[key][sel], fs=1.0 / dt, window="hann", nperseg=nper,
                         detrend="constant", scaling="spectrum")
            power = power + p
        ax.loglog(f[1:], 1e3 * np.sqrt(power[1:]), lw=0.9, label=name)
        f_lo = f[1] if f_lo is None else min(f_lo, f[1])
        top = max(top, 1e3 * float(np.sqrt(power[1:].max())))
    nyquist = 0.5 / dt
    marked = []
    for k, (label, freqs) in enumerate(natural):
        for i, fn in enumerate(f for f in freqs if 0 < f < nyquist):
            marked.append(fn)
            ax.axvline(fn, color=f"{0.2 + 0.25 * (k % 3):.2f}", ls=("--", ":", "-.")[k % 3],
                       lw=0.9, label=f"BHA span {label}, pinned (lateral modes)"
                       if i == 0 else None)
    if f_lo is not None:
        ax.set_xlim(f_lo, min(nyquist, max(50.0, 3 * max(marked, default=0.0))))
    if top > 0:  # six decades below the largest amplitude (a still phase is not drawn)
        ax.set_ylim(1e-6 * top, 2 * top)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("lateral amplitude at cut [mm]")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _finish(fig, path, 110)


def well_path_figure(well, path: Path | None, title: str, step: float = 5.0) -> Figure:
    """A well path (:class:`hilmpc.well.path.WellPath`) as drilling engineers read it:
    vertical section and plan view (m), dogleg severity against measured depth
    (deg/30 m), and a 3-D view (TVD down), the stations marked."""
    md = np.append(np.arange(well.md[0], well.md[-1], step), well.md[-1])
    pos, _ = well.at(md)
    st = well.stations
    vs, vs_st = well.vertical_section(md), well.vertical_section()
    fig = figure(figsize=(11, 8.5))
    ax = fig.add_subplot(2, 2, 1)
    ax.plot(vs, pos[:, 2], "C0-")
    ax.plot(vs_st, st[:, 2], "k.", ms=4, label="stations")
    ax.invert_yaxis()
    ax.set(xlabel="vertical section [m]", ylabel="TVD [m]", title="vertical section")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(2, 2, 2)
    ax.plot(pos[:, 1], pos[:, 0], "C0-")
    ax.plot(st[:, 1], st[:, 0], "k.", ms=4)
    ax.set(xlabel="east [m]", ylabel="north [m]", title="plan view")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(2, 2, 3)
    ax.stairs(well.dogleg_severity, well.md, color="C1", lw=1.5)
    ax.set(xlabel="measured depth [m]", ylabel="dogleg severity [deg/30 m]",
           title="dogleg severity (constant between stations)")
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(2, 2, 4, projection="3d")
    ax.plot(pos[:, 1], pos[:, 0], pos[:, 2], "C0-")
    ax.scatter(st[:, 1], st[:, 0], st[:, 2], c="k", s=4)
    ax.set(xlabel="east [m]", ylabel="north [m]", zlabel="TVD [m]", title="3-D")
    ax.invert_zaxis()
    fig.suptitle(title)
    fig.tight_layout()
    return _finish(fig, path, 100)


def torque_drag_figures(profiles: dict, broomstick: dict, out: Path | None, title: str,
                        stiff: dict | None = None) -> tuple[Figure, Figure]:
    """``profiles.png``: effective axial force [kN] and torque [kN*m] along the string per
    operation (name -> :class:`hilmpc.drag.torque_drag.TorqueDragProfile`), with the stiff
    string's (name -> :class:`hilmpc.drag.stiff_string.StiffStringState`) dashed and its
    bending moment [kN*m] in a third panel;
    ``broomstick.png``: hook load [kN] against bit depth [m] per operation and friction
    factor ((operation, mu) -> (bit depths, hook loads [N]))."""
    kn = in_unit("kN")
    wide, narrow = textwrap.fill(title, 110), textwrap.fill(title, 75)
    fig, axes = subplots(1, 3 if stiff else 2, figsize=(15 if stiff else 11, 6), sharey=True)
    a1, a2 = axes[0], axes[1]
    for i, (name, p) in enumerate(profiles.items()):
        a1.plot(p.force * kn, p.md, color=f"C{i}", label=name.replace("_", " "))
        a2.plot(p.torque * in_unit("kN*m"), p.md, color=f"C{i}", label=name.replace("_", " "))
        st = (stiff or {}).get(name)
        if st is not None:
            a1.plot(st.force * kn, st.md, "--", color=f"C{i}", lw=1.0,
                    label="stiff string (dashed)" if i == 0 else None)
            a2.plot(st.torque * in_unit("kN*m"), st.md, "--", color=f"C{i}", lw=1.0)
            axes[2].plot(np.hypot(*st.bending_moment.T) * in_unit("kN*m"), st.element_md,
                         "--", color=f"C{i}", lw=1.0)
    a1.invert_yaxis()
    a1.set(xlabel="effective axial force [kN] (tension +)", ylabel="measured depth [m]")
    a2.set(xlabel="torque [kN*m]")
    if stiff:
        axes[2].set(xlabel="bending moment, stiff string [kN*m]")
    for a in axes:
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle(wide, fontsize=10)
    fig.tight_layout()
    first = _finish(fig, None if out is None else out / "profiles.png", 100)
    fig, ax = subplots(figsize=(7, 8))
    styles = {"trip_out": "-", "trip_in": "--", "rotate_off_bottom": ":"}
    mus = sorted({mu for _, mu in broomstick})
    colours = {mu: f"C{i}" for i, mu in enumerate(mus)}
    for (op, mu), (depth, hook) in broomstick.items():
        ax.plot(hook * kn, depth, styles[op], color=colours[mu],
                label=f"{op.replace('_', ' ')}, mu {mu:g}" if op == "trip_out" or mu == mus[0]
                else None)
    ax.invert_yaxis()
    ax.set(xlabel="hook load [kN]", ylabel="bit depth (MD) [m]",
           title=f"broomstick (one friction factor for the whole hole): tripping out "
                 f"(-), in (--), rotating off bottom (:)\n{narrow}")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return first, _finish(fig, None if out is None else out / "broomstick.png", 100)
