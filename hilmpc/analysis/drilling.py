"""Metrics of a run through a formation and of the lateral motion.

* phases: each sample is in a layer (the face in one rock) or in the transition into
  layer j (the face in two rocks, top_j +- R / tan(alpha_j) of bit depth);
* stick-slip onset: the first stick of the sustained stick-slip sequence, the run of
  sticks up to the end whose gaps stay below ``ONSET_GAP`` (s) (so that sticks of the
  start-up transient, followed by steady rotation, do not count), with its time and
  bit depth;
* bending moment at the bit |M_b| = WOB |e|: peak and RMS over the run and per phase;
* lateral amplitude at the actuator position (the cut) a = sqrt(y^2 + z^2): RMS and peak,
  the dominant frequency of the lateral motion (largest peak of the summed power spectra
  of y and z, linear trend removed, Hann window, at least ``MIN_CYCLES`` cycles in the
  window) and the RMS of its part above
  ``HIGH_FREQUENCY`` (high-frequency content);
* peak wall contact force along the string.
"""

from __future__ import annotations

import math

import numpy as np

from hilmpc.config.schema import Formation
from hilmpc.physics.formation import transition_length

ONSET_GAP = 5.0  # s: a longer gap between sticks ends a stick-slip sequence
HIGH_FREQUENCY = 5.0  # Hz
MIN_CYCLES = 3  # a dominant frequency must fit this many cycles into the window


def phase_labels(formation: Formation, bit_diameter: float, depth: np.ndarray) -> list[str]:
    """Name of the phase of every sample: a layer's name (or ``layer j``) or
    ``transition j`` while the face is in layers j-1 and j."""
    names = [lay.name or f"layer {j}" for j, lay in enumerate(formation.layers)]
    out = np.array([names[0]] * len(depth), dtype=object)
    for j, lay in enumerate(formation.layers[1:], start=1):
        half = 0.5 * transition_length(lay.interface_angle, bit_diameter)
        out[depth >= lay.top - half] = f"transition {j}"
        out[depth >= lay.top + half] = names[j]
    return list(out)


def stick_slip_onset(t: np.ndarray, stick: np.ndarray, depth: np.ndarray | None = None
                     ) -> dict:
    """Time [s] and bit depth [m] of the first stick of the sustained sequence."""
    rises = np.flatnonzero((stick[1:] > 0.5) & (stick[:-1] <= 0.5)) + 1
    if stick[0] > 0.5:
        rises = np.concatenate([[0], rises])
    if len(rises) == 0:
        return {"time_s": None, "depth_m": None, "sticks": 0}
    first = len(rises) - 1
    while first > 0 and t[rises[first]] - t[rises[first - 1]] < ONSET_GAP:
        first -= 1
    i = rises[first]
    return {"time_s": float(t[i]), "depth_m": None if depth is None else float(depth[i]),
            "sticks": int(len(rises) - first)}


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def bending_moment_metrics(moment: np.ndarray, phases: list[str]) -> dict:
    """Peak and RMS of |M_b| [N*m] over the run and per phase."""
    labels = np.array(phases, dtype=object)
    out = {"peak_Nm": float(np.max(moment)), "rms_Nm": _rms(moment), "phases": {}}
    for name in dict.fromkeys(phases):
        m = moment[labels == name]
        out["phases"][name] = {"peak_Nm": float(np.max(m)), "rms_Nm": _rms(m),
                               "samples": int(len(m))}
    return out


def lateral_metrics(t: np.ndarray, y: np.ndarray, z: np.ndarray) -> dict:
    """RMS and peak amplitude [m], dominant frequency [Hz] and high-frequency RMS [m] of
    the lateral motion (y, z) sampled at the times t."""
    dt = float(np.mean(np.diff(t)))
    amp = np.hypot(y, z)
    win = np.hanning(len(t))
    spec = 0.0
    high = 0.0
    freqs = np.fft.rfftfreq(len(t), dt)
    for s in (y, z):
        detrended = s - np.polyval(np.polyfit(t - t[0], s, 1), t - t[0])
        spec = spec + np.abs(np.fft.rfft(detrended * win)) ** 2
        keep = np.fft.rfft(s - s.mean())
        keep[freqs < HIGH_FREQUENCY] = 0.0
        high = high + np.fft.irfft(keep, len(s)) ** 2
    spec[freqs < MIN_CYCLES / (t[-1] - t[0] + dt)] = 0.0  # trends are no vibration
    return {"amplitude_rms_m": _rms(amp), "amplitude_peak_m": float(np.max(amp)),
            "dominant_frequency_hz": float(freqs[int(np.argmax(spec))]),
            f"rms_above_{HIGH_FREQUENCY:g}hz_m": float(math.sqrt(np.mean(high)))}


def drilling_metrics(t: np.ndarray, signals: dict, formation: Formation | None,
                     bit_diameter: float) -> dict:
    """The formation and lateral metrics of a run (those its signals allow)."""
    out: dict = {}
    depth = signals.get("depth")
    if formation is not None and depth is not None:
        phases = phase_labels(formation, bit_diameter, depth)
        moment = np.hypot(signals["moment_bit_y"], signals["moment_bit_z"])
        out["stick_slip_onset"] = stick_slip_onset(t, signals["stick"], depth)
        out["bending_moment"] = bending_moment_metrics(moment, phases)
        out["phases"] = _phase_spans(t, depth, phases)
        if "y_cut" in signals:
            labels = np.array(phases, dtype=object)
            out["lateral_by_phase"] = {
                name: lateral_metrics(t[labels == name], signals["y_cut"][labels == name],
                                      signals["z_cut"][labels == name])
                for name in dict.fromkeys(phases) if np.sum(labels == name) > 16}
    if "y_cut" in signals:
        out["lateral_cut"] = lateral_metrics(t, signals["y_cut"], signals["z_cut"])
        out["contact_force_peak_N"] = float(np.max(signals["contact_force_max"]))
        out["contact_nodes_max"] = int(np.max(signals["contact_nodes"]))
    return out


def _phase_spans(t: np.ndarray, depth: np.ndarray, phases: list[str]) -> list[dict]:
    spans, start = [], 0
    for i in range(1, len(phases) + 1):
        if i == len(phases) or phases[i] != phases[start]:
            spans.append({"phase": phases[start], "t_start_s": float(t[start]),
                          "t_end_s": float(t[i - 1]), "depth_start_m": float(depth[start]),
                          "depth_end_m": float(depth[i - 1])})
            start = i
    return spans
