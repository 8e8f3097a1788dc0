"""Fidelity of a HIL run (docs/hil.md).

Tracking at the cut (real-time hybrid simulation benchmark, Silva et al. 2020): between
the command the virtual side issues and what the stand does there, J1 = the lag that
maximises their cross-correlation [s], J2 = RMS(error) / RMS(command), J3 = max|error| /
max|command|. Global fidelity against the all-software reference: J2 / J3 of interface
and bit speed and torque over the transient up to the end of the first stick-slip cycle
of the reference, and the limit-cycle features (period, severity, peak torque) over the
analysis window.
"""

from __future__ import annotations

import numpy as np

from hilmpc.analysis.stick_slip import _cycle_starts, stick_slip_metrics
from hilmpc.control.rock_identification import THETA


def j_scores(reference: np.ndarray, actual: np.ndarray) -> dict:
    err = actual - reference
    rms_ref = float(np.sqrt(np.mean(reference**2)))
    return {"J2": float(np.sqrt(np.mean(err**2)) / rms_ref) if rms_ref else None,
            "J3": float(np.abs(err).max() / np.abs(reference).max())
            if np.abs(reference).max() else None}


def j_scores_dynamic(reference: np.ndarray, actual: np.ndarray) -> dict:
    """J2/J3 as :func:`j_scores`, plus J2_dynamic = RMS(error) / RMS(reference - its mean):
    for signals dominated by a static part (axial force, WOB, axial speed at the ROP),
    the error relative to their fluctuation."""
    out = j_scores(reference, actual)
    fluct = float(np.sqrt(np.mean((reference - reference.mean()) ** 2)))
    err = float(np.sqrt(np.mean((actual - reference) ** 2)))
    out["J2_dynamic"] = err / fluct if fluct else None
    return out


def tracking_lag(t: np.ndarray, command: np.ndarray, measured: np.ndarray,
                 max_lag: float = 0.2) -> float:
    """J1: the lag [s] of ``measured`` behind ``command`` maximising their correlation."""
    dt = t[1] - t[0]
    a, b = command - command.mean(), measured - measured.mean()
    n = int(max_lag / dt)
    best, best_lag = -np.inf, 0
    for k in range(0, min(n, len(a) - 2)):
        c = float(np.dot(a[: len(a) - k], b[k:]))
        if c > best:
            best, best_lag = c, k
    return best_lag * dt


def first_cycle_end(t: np.ndarray, omega_bit: np.ndarray, cycle: int = 1) -> float:
    """End of the reference's ``cycle``-th stick-slip cycle (start of the next)."""
    starts = _cycle_starts(t, omega_bit)
    return float(starts[cycle]) if len(starts) > cycle else float(t[-1])


def identification_errors(hil, ref) -> dict | None:
    """The identified bit law against the true one (a single rock): relative errors of
    static and kinetic friction and decay at the end of the run, and their largest
    magnitude after the end of the reference's second stick-slip cycle."""
    rock = hil.info.get("rock") or {}
    truth = rock.get("true", {})
    if not rock.get("identified") or "formation" in truth:
        return None
    t_2 = first_cycle_end(ref.t, ref.signals["omega_bit"], cycle=2)
    after = hil.t >= t_2
    out: dict = {"after_s": t_2}
    for key in THETA:
        err = hil.signals[f"identified_{key}"] / truth[key] - 1.0
        out[f"{key}_relative_error_end"] = float(err[-1])
        out[f"{key}_relative_error_max_after"] = float(np.max(np.abs(err[after]))) \
            if after.any() else None
    return out


def lateral_j2(y_ref, z_ref, y, z) -> dict:
    """The lateral displacement at the actuator position (the cut) against the reference:
    J2 of the displacement vector, RMS|(y, z) - (y, z)_ref| / RMS|(y, z)_ref|, and J2 and
    J3 of the amplitude a = |(y, z)|."""
    err = np.sqrt(np.mean((y - y_ref) ** 2 + (z - z_ref) ** 2))
    ref = np.sqrt(np.mean(y_ref**2 + z_ref**2))
    return {"J2_vector": float(err / ref) if ref > 0 else None,
            **{f"{k}_amplitude": v for k, v in j_scores(np.hypot(y_ref, z_ref),
                                                        np.hypot(y, z)).items()}}


def fidelity(hil, ref, analysis_start: float) -> dict:
    """All fidelity figures of one HIL run against its reference (SimulationResult)."""
    n = len(hil.t)
    s, r = hil.signals, {k: v[:n] for k, v in ref.signals.items()}
    t = hil.t
    from hilmpc.hil.stability import growth_rate

    out: dict = {"stable": bool(hil.stable), "stopped_at_s": hil.stopped_at,
                 # envelope growth of the cut-speed tracking error over the second half
                 # [1/s]: > 0 means a slowly diverging coupling not yet caught by the
                 # divergence threshold
                 "tracking_error_growth_rate_1_s": growth_rate(
                     t, s["interface_speed"] - s["software_cut_speed"])}
    out["tracking"] = {
        "interface_speed": {"J1_s": tracking_lag(t, s["software_cut_speed"],
                                                 s["interface_speed"]),
                            **j_scores(s["software_cut_speed"], s["interface_speed"])},
        "interface_torque": {"J1_s": tracking_lag(t, s["software_cut_torque"],
                                                  s["interface_torque"]),
                             **j_scores(s["software_cut_torque"], s["interface_torque"])},
    }
    t_end = first_cycle_end(ref.t, ref.signals["omega_bit"])
    win = t <= t_end
    out["global"] = {
        "window_s": [0.0, min(t_end, float(t[-1]))],
        "interface_speed": j_scores(r["omega_cut"][win], s["interface_speed"][win]),
        "interface_torque": j_scores(r["torque_cut"][win], s["interface_torque"][win]),
        "bit_speed": j_scores(r["omega_bit"][win], s["bit_speed"][win]),
        "bit_torque": j_scores(r["torque_bit"][win], s["bit_torque"][win]),
    }
    if "interface_force" in s and "force_cut" in r:  # the axial channel
        out["tracking"]["interface_force"] = {
            "J1_s": tracking_lag(t, s["software_cut_force"], s["interface_force"]),
            **j_scores_dynamic(s["software_cut_force"], s["interface_force"])}
        out["global"].update({
            "interface_force": j_scores_dynamic(r["force_cut"][win],
                                                s["interface_force"][win]),
            "interface_axial_speed": j_scores_dynamic(r["v_cut"][win],
                                                      s["interface_axial_speed"][win]),
            "wob": j_scores_dynamic(r["wob"][win], s["wob"][win])})
    if "interface_lateral_y" in s and "y_cut" in r:  # the lateral channel
        for d in ("y", "z"):
            out["tracking"][f"interface_lateral_force_{d}"] = {
                "J1_s": tracking_lag(t, s[f"software_cut_lateral_force_{d}"],
                                     s[f"interface_lateral_force_{d}"]),
                **j_scores(s[f"software_cut_lateral_force_{d}"],
                           s[f"interface_lateral_force_{d}"])}
        out["global"]["lateral_cut"] = lateral_j2(r["y_cut"][win], r["z_cut"][win],
                                                  s["interface_lateral_y"][win],
                                                  s["interface_lateral_z"][win])
        out["whole_run"] = {"window_s": [0.0, float(t[-1])],
                            "lateral_cut": lateral_j2(r["y_cut"], r["z_cut"],
                                                      s["interface_lateral_y"],
                                                      s["interface_lateral_z"])}
    ident = identification_errors(hil, ref)
    if ident is not None:
        out["identification"] = ident
    if hil.stable and t[-1] > analysis_start:
        f_h = stick_slip_metrics(t, s["bit_speed"], s["bit_torque"], s["stick"],
                                 analysis_start)
        f_r = stick_slip_metrics(ref.t, ref.signals["omega_bit"], ref.signals["torque_bit"],
                                 ref.signals["stick"], analysis_start)
        out["features"] = {"hil": f_h, "reference": f_r}
        for key in ("period_s", "severity", "bit_torque_peak_Nm"):
            a, b = f_h.get(key), f_r.get(key)
            out["features"][f"{key}_relative_error"] = (a - b) / b if a and b else None
    return out
