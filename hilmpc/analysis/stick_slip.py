"""Stick-slip features of a bit-speed time series.

* severity = (w_max - w_min) / (2 w_mean) of the bit speed over the analysis window
  (None where it is undefined: a bit stuck for the whole window, state ``stuck``, or a
  mean speed below ``STUCK_SPEED``, a bit rocking about zero);
* stick-time fraction = share of the window in which the bit stands still;
* period = mean interval between successive rises of the speed through its mean
  (with hysteresis, so one stick-slip cycle counts once);
* limit cycle reached: a sustained cycle, at least three full cycles in the window
  whose last three periods and peak speeds vary by less than ``tolerance`` (10 %);
  ``periodic`` additionally asks for less than 2 % (a strictly periodic cycle).
"""

from __future__ import annotations

import numpy as np

SEVERITY_STEADY = 0.05  # below this the bit turns steadily: no torsional cycle
STUCK_SPEED = 1e-3  # [rad/s] a bit never faster than this in the window is stuck


def _cycle_starts(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Instants where the speed rises through its mean after having dropped below the
    point halfway between its minimum and its mean (hysteresis: the chatter of a bit that
    re-sticks for a few milliseconds while it comes to rest does not start a new cycle)."""
    mean = omega.mean()
    low = 0.5 * (omega.min() + mean)
    starts = []
    armed = False
    for i in range(1, len(omega)):
        if omega[i] < low:
            armed = True
        elif armed and omega[i - 1] < mean <= omega[i]:
            frac = (mean - omega[i - 1]) / (omega[i] - omega[i - 1])
            starts.append(t[i - 1] + frac * (t[i] - t[i - 1]))
            armed = False
    return np.array(starts)


def stick_slip_metrics(t: np.ndarray, omega_bit: np.ndarray, torque_bit: np.ndarray,
                       stick: np.ndarray | None = None, start: float = 0.0,
                       tolerance: float = 0.10) -> dict:
    """Stick-slip features over t >= start (units: s, rad/s, N*m). The severity is
    (max - min) / (2 mean) of the bit speed, its mean over the window's whole cycles where
    it has two cycle starts (over the window otherwise)."""
    win = t >= start
    tw, w, tq = t[win], omega_bit[win], torque_bit[win]
    sw = stick[win] if stick is not None else None
    mean = float(np.mean(w))
    stuck = float(np.max(np.abs(w))) < STUCK_SPEED or (sw is not None and bool(np.all(sw > 0.5)))
    severity = None if stuck or abs(mean) < STUCK_SPEED else \
        float((w.max() - w.min()) / (2 * mean))
    out = {
        "window_start_s": float(start),
        "window_end_s": float(tw[-1]),
        "bit_speed_mean_rad_s": mean,
        "bit_speed_max_rad_s": float(w.max()),
        "bit_speed_min_rad_s": float(w.min()),
        "severity": severity,
        "stick_time_fraction": float(np.mean(sw > 0.5)) if sw is not None else 0.0,
        "bit_torque_mean_Nm": float(np.mean(tq)),
        "bit_torque_peak_Nm": float(np.max(np.abs(tq))),
        "period_s": None,
        "period_spread": None,
        "peak_spread": None,
        "cycles": 0,
        "limit_cycle": False,
        "periodic": False,
        "state": "steady",
    }
    if stuck:
        out["state"] = "stuck"
        return out
    if severity is not None and severity < SEVERITY_STEADY:
        return out
    out["state"] = "stick-slip" if out["stick_time_fraction"] > 0 else "torsional oscillation"
    starts = _cycle_starts(tw, w)
    if len(starts) < 2:
        return out
    # the mean over the whole cycles: a window that ends inside a cycle biases it by the
    # part it holds (measured on the J-well runs: up to 8 % of the severity between two
    # runs of the same cycle in another phase)
    whole = (tw >= starts[0]) & (tw < starts[-1])
    mean = float(np.mean(w[whole]))
    out["bit_speed_mean_rad_s"] = mean
    out["severity"] = float((w.max() - w.min()) / (2 * mean))
    periods = np.diff(starts)
    peaks = np.array([w[(tw >= a) & (tw < b)].max() for a, b in zip(starts[:-1], starts[1:],
                                                                   strict=True)])
    out["period_s"] = float(periods.mean())
    out["cycles"] = int(len(periods))
    last = slice(-3, None)
    spread_p = float(np.ptp(periods[last]) / periods[last].mean())
    spread_w = float(np.ptp(peaks[last]) / peaks[last].mean())
    out["period_spread"] = spread_p
    out["peak_spread"] = spread_w
    enough = len(periods) >= 3
    out["limit_cycle"] = bool(enough and spread_p < tolerance and spread_w < tolerance)
    out["periodic"] = bool(enough and spread_p < 0.02 and spread_w < 0.02)
    return out
