"""Stability of the uncompensated HIL coupling: loop gain, impedance ratio, critical delay.

Frequency responses at the cut come from the same structural models as the simulation
(the bit linearised in slip at the rig speed: damping c_b = dT/dw, negative for a falling
law). With Y_sw the virtual string's cut admittance (w/T) and, on the stand,

* torque command: software torque Z_sw w_m, hardware G_hw = w_top / T_cmd,
  loop gain L = Z_sw G_hw e^{-s tau};
* speed command: software speed Y_sw (-T_m), hardware H_hw = T_m / w_cmd (drive speed
  loop, coupling, specimen), loop gain L = Y_sw H_hw e^{-s tau};

the closed loop is 1 + L = 0. For an open-loop stable L0 the critical total loop delay is
min over gain crossovers w_i of (pi + arg L0(j w_i)) / w_i (the phase margin turned into
delay; python-control's ``stability_margins`` on an FRD); where |L0| > 1 up to the
controller's Nyquist frequency no delay is safe. docs/physics.md: a non-reflecting pipe
(zeta = rho J_p c) on a pure inertia J gives tau_cr = pi J / (2 zeta).
"""

from __future__ import annotations

import math

import control
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hilmpc.config.schema import Scenario
from hilmpc.physics.fe import assemble
from hilmpc.stand.actuator import drive_channels
from hilmpc.stand.plant import hardware_model, split_at_cut

FMIN_HZ = 0.01


def _dynamic(fe, extra_damping: dict[int, float] | None = None):
    M, C, K = fe.M.tocsc(), fe.C.tolil(), fe.K.tocsc()
    for i, c in (extra_damping or {}).items():
        C[i, i] += c
    return M, C.tocsc(), K


def admittance(fe, out_dof: int, in_dof: int, omega: np.ndarray,
               extra_damping: dict[int, float] | None = None) -> np.ndarray:
    """w_out / T_in = jw e_out^T (K - w^2 M + jw C)^-1 e_in."""
    M, C, K = _dynamic(fe, extra_damping)
    e = np.zeros(fe.n, dtype=complex)
    e[in_dof] = 1.0
    out = np.empty(len(omega), dtype=complex)
    for k, w in enumerate(omega):
        x = spla.spsolve(sp.csc_matrix(K - w * w * M + 1j * w * C), e)
        out[k] = 1j * w * x[out_dof]
    return out


def bit_damping(scenario: Scenario) -> float:
    """dT/dw of the bit torque magnitude at the rig speed [N*m*s/rad] (negative: falling)."""
    f = scenario.model.bit.friction
    wob, R, W = scenario.operation.weight_on_bit, 0.5 * scenario.model.bit.diameter, \
        scenario.operation.rig_speed
    g = f.decay / f.reference_speed
    return -wob * R * (f.static_friction - f.kinetic_friction) * g * math.exp(-g * W)


def _channel(scenario: Scenario, channel: str) -> dict:
    """Per-channel data of the linear analysis: the DOF, the bit's linearised damping
    (torsion) or the rock contact (axial, a spring and damper to ground in the FE model)."""
    if channel == "torsion":
        return {"dof": "theta", "rock": False, "bit_damping": bit_damping(scenario)}
    return {"dof": "u", "rock": True, "bit_damping": 0.0}


def loop_gain(scenario: Scenario, mode: str, causality: str, omega: np.ndarray,
              channel: str = "torsion") -> np.ndarray:
    """L0(jw) without delay for ``mode`` (ideal: specimen alone; naive: on the stand), of
    the torsional or the axial channel (each linear and uncoupled from the other here;
    the rock's cutting by the rotation is left out of the analysis)."""
    ch = _channel(scenario, channel)
    d, fam = ch["dof"], (channel,)
    string, specimen = split_at_cut(scenario.model)
    fe_s = assemble(string, fam, top="drive")
    cut = fe_s.index(fe_s.mesh.cut_node, d)
    Y_sw = admittance(fe_s, cut, cut, omega)
    if mode == "ideal":
        fe_h = assemble(specimen, fam, top="free", rock_contact=ch["rock"])
        top, bit = fe_h.index(0, d), fe_h.index(fe_h.mesh.bit_node, d)
        Y_h = admittance(fe_h, top, top, omega, {bit: ch["bit_damping"]})
        return Y_h ** -1 * Y_sw if causality == "speed" else Y_h / Y_sw
    stand = scenario.hil.stand
    hardware = hardware_model(specimen, stand, scenario.hil.mismatch)  # true parameters
    fe_h = assemble(hardware, fam, top="free", rock_contact=ch["rock"])
    act, top = fe_h.index(0, d), fe_h.index(fe_h.mesh.cut_node, d)
    extra = {fe_h.index(fe_h.mesh.bit_node, d): ch["bit_damping"]}
    Y_aa = admittance(fe_h, act, act, omega, extra)
    Y_ta = admittance(fe_h, top, act, omega, extra)
    s = 1j * omega
    drive = drive_channels(stand.actuator, (d,))[0]
    lag = 1.0 / (1.0 + s / (2 * math.pi * drive.bandwidth))
    if causality == "torque":
        return (1.0 / Y_sw) * lag * Y_ta
    ctrl = lag * (drive.speed_kp + drive.speed_ki / s)
    coupling = hardware.sections[0]  # the stand's spring section, as the emulator has it
    kc, cc = ((coupling.torsional_stiffness, coupling.torsional_damping) if d == "theta"
              else (coupling.axial_stiffness, coupling.axial_damping))
    H = (kc / s + cc) * (Y_aa - Y_ta) * ctrl / (1.0 + ctrl * Y_aa)
    return Y_sw * H


def critical_delay(scenario: Scenario, mode: str, causality: str,
                   points: int = 20000, channel: str = "torsion") -> dict:
    """Critical total loop delay [s] of 1 + L0(s) e^{-s tau} = 0.

    Each gain crossover w_i of L0 (|L0| = 1; python-control ``stability_margins`` on the
    FRD gives w_i and the phase margins) puts a pair of roots on the imaginary axis at the
    delays tau_ik = (pm_i + 2 pi k) / w_i. They cross into the right half-plane where |L0|
    falls through 1 (d|L0|/dw < 0) and back where it rises (Walton & Marshall 1987).
    Starting from the undelayed loop (assumed stable, as the ideal coupling shows), the
    critical delay is the first tau at which the count of right-half-plane roots is > 0.
    If |L0| > 1 at the controller's Nyquist frequency no delay is safe (the discrete
    exchange itself is one sample late).
    """
    f_max = 0.5 * scenario.hil.controller_rate
    omega = 2 * math.pi * np.logspace(math.log10(FMIN_HZ), math.log10(f_max), points)
    L0 = loop_gain(scenario, mode, causality, omega, channel)
    mag = np.abs(L0)
    frd = control.frd(L0, omega)
    _, pm, _, _, wgc, _ = control.stability_margins(frd, returnall=True)
    crossings = []
    for p, w in zip(np.atleast_1d(pm), np.atleast_1d(wgc), strict=True):
        if not (np.isfinite(p) and np.isfinite(w) and w > 0):
            continue
        i = int(np.clip(np.searchsorted(omega, w), 1, len(omega) - 1))
        direction = 1 if mag[i] < mag[i - 1] else -1  # +1: destabilising
        phi = math.radians(p) % (2 * math.pi)
        for k in range(64):
            tau = (phi + 2 * math.pi * k) / w
            if tau > 10.0:
                break
            crossings.append((tau, direction, w))
    crossings.sort()
    unstable_any = bool(mag[-1] > 1.0)
    tau_cr, w_cr, count = math.inf, None, 0
    for tau, direction, w in crossings:
        count += 2 * direction
        if count > 0:
            tau_cr, w_cr = tau, w
            break
    if unstable_any:
        tau_cr, w_cr = 0.0, None
    return {"mode": mode, "causality": causality, "channel": channel,
            "critical_delay_s": float(tau_cr),
            "critical_frequency_hz": None if w_cr is None else float(w_cr / 2 / math.pi),
            "gain_crossovers": len(set(w for _, _, w in crossings)),
            "loop_gain_peak": float(mag.max()),
            "loop_gain_at_nyquist": float(mag[-1]),
            "unstable_for_any_delay": unstable_any,
            "bit_damping_Nms": bit_damping(scenario) if channel == "torsion" else None}


GROWTH_LIMIT = 0.0  # [1/s] a growing envelope is an unstable coupling


def growth_rate(t: np.ndarray, x: np.ndarray, window: float = 0.5) -> float:
    """Exponential growth rate [1/s] of the envelope of ``x`` over the second half of the
    record: the least-squares slope of log(peak-to-peak) of consecutive windows. A
    diverged (truncated) record returns +inf."""
    if len(t) < 4 or not np.all(np.isfinite(x)):
        return math.inf
    dt = t[1] - t[0]
    n = max(2, int(round(window / dt)))
    k = len(x) // n
    if k < 4:
        return math.inf
    ptp = np.ptp(x[: k * n].reshape(k, n), axis=1)
    centres = (np.arange(k) + 0.5) * n * dt
    half = slice(k // 2, k)
    return float(np.polyfit(centres[half], np.log(ptp[half] + 1e-12), 1)[0])


def simulated_critical_delay(scenario: Scenario, mode: str, causality: str,
                             delays: list[float]) -> dict:
    """The smallest added actuator delay [s] at which the HIL run becomes unstable.

    Each run's stability is the growth rate of its tracking-error envelope (the larger of
    the channels' when the run has the axial one)
    (:func:`growth_rate`; divergence counts as unstable); the critical delay is where the
    rate first passes through zero, interpolated between the scanned delays. A scan, not
    a bisection: with several gain crossovers stability can switch back and forth as the
    delay grows (as the analysis predicts). The loop's own exchange adds one control period
    to the total delay.
    """
    from hilmpc.hil.cosim import run_hil

    tried = []
    for delay in sorted(delays):
        sc = scenario.model_copy(deep=True)
        sc.hil.mode, sc.hil.causality = mode, causality
        sc.hil.stand.delays.actuator = delay
        sc.hil.stand.delays.sensor = 0.0
        sc.hil.compute_delay = 0.0
        r = run_hil(sc)
        rate = max(growth_rate(r.t, r.signals[a] - r.signals[b]) for a, b in (
            ("interface_speed", "software_cut_speed"),
            ("interface_axial_speed", "software_cut_axial_speed")) if a in r.signals)
        stable = r.stable and rate < GROWTH_LIMIT
        tried.append({"added_delay_s": delay, "stable": stable, "growth_rate_1_s": rate,
                      "diverged": not r.stable})
        if not stable:
            period = 1.0 / scenario.hil.controller_rate
            crit = delay
            if len(tried) > 1 and math.isfinite(rate):  # growth rate through zero
                d0, g0 = tried[-2]["added_delay_s"], tried[-2]["growth_rate_1_s"]
                crit = d0 + (delay - d0) * (0.0 - g0) / (rate - g0)
            return {"critical_added_delay_s": crit,
                    "critical_total_delay_s": crit + period, "runs": tried}
    return {"critical_added_delay_s": None, "critical_total_delay_s": None, "runs": tried}
