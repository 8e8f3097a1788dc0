"""Co-simulation of a virtual HIL run and of its all-software reference.

Software side (the controller's world, one step per control period T_c, made of
``string_substeps`` steps: :func:`hilmpc.sim.newmark.substepped`): the virtual string
above the cut, a CasADi step with a *port* at the cut (see
:class:`hilmpc.sim.newmark.Port`). Speed command: the measured interface torque acts on
the string, the string's cut speed is commanded. Torque command: the string's cut follows
the measured speed, its constraint torque is commanded.

Hardware side (the emulator, ``emulator_substeps`` steps per period): ``ideal`` is the
specimen itself with the command imposed exactly at its top (no stand, no delay);
``naive`` is the specimen on the stand (actuator M2 + elastic coupling M3, true parameters
with mismatch), the command going through the drive, with sensor and actuator delays,
noise and quantisation: a direct exchange without compensation.

The two sides meet only through measurements and setpoints, as on the rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from tqdm import tqdm

from hilmpc.config.schema import Scenario
from hilmpc.control.rock_identification import THETA
from hilmpc.errors import InputError
from hilmpc.physics.bitrock import BitRockLaw
from hilmpc.sim.newmark import Port
from hilmpc.sim.simulate import build_model, simulate
from hilmpc.stand.channels import (
    CHANNEL_SIGNALS,
    CUT_SIGNALS,
    LOAD_SIGNALS,
    SOFTWARE_SIGNALS,
    reference_speeds,
    sensor_noise,
)
from hilmpc.stand.emulator import (
    emulator,
    interface_preload,
    interface_signals,
    software_string,
)
from hilmpc.stand.rock import prior_friction, true_rock


@dataclass
class HilResult:
    t: np.ndarray
    signals: dict[str, np.ndarray]  # see HIL_SIGNALS
    stable: bool
    stopped_at: float | None
    info: dict = field(default_factory=dict)


def run_hil(scenario: Scenario, progress: bool | str = False,
            controller_factory=None) -> HilResult:
    """One HIL run of ``scenario.hil.mode`` over ``simulation.duration`` (``progress``: a
    progress bar on stderr, in simulated seconds, labelled with it when it is a string).

    ``controller_factory(scenario, software_step, emulator)`` makes the controller of the
    predictive mode, any :class:`hilmpc.stand.interface.StandController`: the compiled
    predictive controller (:class:`hilmpc.controller.predictive.PredictiveController`, what
    :func:`hilmpc.run_hil` takes by default), a built project's library, its FMU, a recorder
    around either, the UDP link to a rig controller. The loop imports no controller."""
    hil, sim = scenario.hil, scenario.simulation
    predictive = hil.mode == "predictive"
    if predictive and controller_factory is None:
        raise TypeError("run_hil: the predictive mode needs a controller_factory (hilmpc.run_hil "
                        "takes the compiled predictive controller by default)")
    if predictive and hil.causality != "torque":
        raise InputError(None, "hil.causality",
                         "the predictive mode commands actuator torque: use \"torque\"")
    Tc = 1.0 / hil.controller_rate
    n = int(round(sim.duration / Tc))
    sw, _ = software_string(scenario)
    emu = emulator(scenario)
    block, hw_step, names, m, h = emu.fn, emu.step, emu.names, emu.substeps, emu.h
    dofs = emu.dofs
    nc = len(dofs)
    ideal = hil.mode == "ideal"
    stand = hil.stand
    rng = np.random.default_rng(hil.seed)
    delays = stand.delays if (stand is not None and not ideal) else None
    sensors = stand.sensors if (stand is not None and not ideal) else None
    d_sensor = delays.sensor if delays else 0.0
    jitter = delays.jitter if delays else 0.0
    d_act = (delays.actuator if delays else 0.0) + (0.0 if ideal else hil.compute_delay)
    j_act = int(round(d_act / h))
    ref_speed = reference_speeds(scenario, dofs)
    speed_cmd = hil.causality == "speed"
    effort0 = interface_preload(scenario)
    noise = sensor_noise(sensors, dofs) if sensors is not None else []
    initial = initial_readings(scenario)

    x_sw, x_hw, xa = sw.x0.copy(), hw_step.x0.copy(), emu.xa0.copy()
    command_prev = effort0.copy()
    controller = None
    if predictive:
        controller = controller_factory(scenario, sw, emulator)
    w_act = ref_speed.copy()
    cmd_line = np.tile((ref_speed if speed_cmd else effort0)[:, None], (1, n * m + j_act + m))
    hw_hist = np.zeros((len(names), n * m))
    sw_out = np.zeros((2 * nc, n))  # software cut speeds, software efforts on the specimen
    last_sample_time = -np.inf
    speed_rows = [names.index(Port("rig", "torque", d).output_name) for d in dofs]
    top_rows = [names.index(CUT_SIGNALS[d][1]) for d in dofs]
    residual = _interface_residual(sw, block, top_rows) if ideal else None
    stable, stopped = True, None
    identifying = controller is not None and controller.identified_law() is not None
    laws = np.full((3, n), np.nan)  # the law the controller predicts with, per period
    label = progress if isinstance(progress, str) else f"{scenario.name} [{hil.mode}]"
    bar = tqdm(total=round(n * Tc, 3), desc=label, disable=not progress, leave=False,
               mininterval=0.5, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/"
               "{total:.2f} s simulated [{elapsed}<{remaining}]")
    for k in range(n):
        t_k = k * Tc
        if k % 100 == 99:
            bar.update(round(100 * Tc, 6))
        # --- measurement sampled at t_k - delay (emulator resolution), noise, quantisation
        t_s = max(last_sample_time, t_k - d_sensor - (rng.uniform(0, jitter) if jitter else 0))
        last_sample_time = t_s
        j = int(math.floor(t_s / h + 1e-9)) - 1
        if j < 0:
            efforts_m, speeds_m = effort0.copy(), ref_speed.copy()
        else:
            meas = interface_signals(hil.mode, names, hw_hist[:, j:j + 1], dofs)
            efforts_m = np.array([float(meas[CHANNEL_SIGNALS[d][0]][0]) for d in dofs])
            speeds_m = np.array([float(meas[CHANNEL_SIGNALS[d][1]][0]) for d in dofs])
        for c in range(nc if sensors is not None else 0):
            efforts_m[c] = _measure(efforts_m[c], *noise[c][0], rng)
            speeds_m[c] = _measure(speeds_m[c], *noise[c][1], rng)
        # --- software step
        if ideal:
            command, x_next, x_hw_next, Y = _exact_interface(residual, x_sw, x_hw, xa,
                                                              command_prev, top_rows)
            command_prev = command
            sw_out[:, k] = np.concatenate([Y[top_rows, -1], command])
            x_sw, x_hw = x_next, x_hw_next
            hw_hist[:, k:k + 1] = Y
            if not np.all(np.isfinite(Y)):
                stable, stopped, n = False, t_k + Tc, k + 1
                break
            continue
        if controller is not None:
            # the rock load cell's readings, if any
            readings = tuple(controller.held) + tuple(controller.rock_signals)
            loads = [_measured_loads(readings, names, hw_hist, j, sensors, rng,
                                     initial)] if readings else []
            command, w_hat, e_des = controller.step(t_k, t_s, efforts_m, speeds_m, *loads)
            sw_out[:, k] = np.concatenate([w_hat, e_des])
            if identifying:
                laws[:, k] = controller.identified_law()[0]
            x_next = x_sw
        elif speed_cmd:
            x_next, y = sw.fn(x_sw, -efforts_m)
            command = np.asarray(y).ravel()[-nc:]
            sw_out[:, k] = np.concatenate([command, efforts_m])
        else:
            x_next, y = sw.fn(x_sw, speeds_m)
            command = -np.asarray(y).ravel()[-nc:]
            sw_out[:, k] = np.concatenate([speeds_m, command])
        x_sw = np.asarray(x_next).ravel()
        cmd_line[:, k * m + j_act:] = command[:, None]
        # --- emulator block
        args = [x_hw, xa, cmd_line[:, k * m:(k + 1) * m]] + ([] if ideal else [w_act])
        x_next, xa_next, Y = block(*args)
        x_hw, xa = np.asarray(x_next).ravel(), np.asarray(xa_next).ravel()
        Y = np.asarray(Y)
        hw_hist[:, k * m:(k + 1) * m] = Y
        w_act = Y[speed_rows, -1]
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(x_sw))) or \
                np.abs(Y[names.index("omega_bit")]).max() > hil.divergence_speed or \
                np.abs(command[0]) > (hil.divergence_speed if speed_cmd else 1e9) or \
                ("u" in dofs and np.abs(Y[names.index("v_bit")]).max()
                 > hil.divergence_axial_speed) or \
                ("y" in dofs and np.abs(Y[[names.index("vy_cut"), names.index("vz_cut")]]
                                        ).max() > hil.divergence_lateral_speed):
            stable, stopped = False, t_k + Tc
            n = k + 1
            break
    bar.close()
    # controller-rate series (hardware sampled at the end of each period)
    idx = np.arange(1, n + 1) * m - 1
    hw = interface_signals(hil.mode, names, hw_hist[:, idx], dofs)
    t = Tc * np.arange(1, n + 1)
    signals = dict(hw)
    for c, d in enumerate(dofs):
        speed, effort = SOFTWARE_SIGNALS[d]
        signals[speed], signals[effort] = sw_out[c, :n], sw_out[nc + c, :n]
    if identifying:  # the identified law (dimensionless), per period
        for i, name in enumerate(IDENTIFIED_SIGNALS):
            signals[name] = laws[i, :n]
    info = {"mode": hil.mode, "causality": hil.causality, "emulator_step_s": h,
            "substeps": m, "sensor_delay_s": d_sensor, "actuator_delay_s": j_act * h,
            "channels": [{"theta": "torsional", "u": "axial", "y": "lateral force y",
                          "z": "lateral force z", "ty": "bending moment y",
                          "tz": "bending moment z"}[d] for d in dofs],
            "software_states": int(sw.nx), "hardware_states": int(hw_step.nx),
            "safe_mode": controller.safe_mode if controller is not None else None,
            "controller_faults": controller.faults if controller is not None else None,
            "rock": rock_summary(scenario, controller)}
    return HilResult(t=t, signals=signals, stable=stable, stopped_at=stopped, info=info)


IDENTIFIED_SIGNALS = tuple(f"identified_{name}" for name in THETA)


def rock_summary(scenario: Scenario, controller) -> dict:
    """The true rock's law (bit law or formation layers), the controller's prior, and, when
    it identifies the law, its estimate at the end and the breakaways it saw."""
    truth = true_rock(scenario)
    out: dict = {"true": truth.model.bit.friction.model_dump()}
    if truth.formation is not None:
        out["true"] = {"formation": [lay.friction.model_dump()
                                     for lay in truth.formation.layers]}
    if controller is None:
        return out
    out["prior"] = prior_friction(scenario).model_dump()
    identified = controller.identified_law()
    out["identification"] = identified is not None
    if identified is not None:
        out["identified"] = dict(zip(THETA, map(float, identified[0]), strict=True))
        out["breakaways"] = identified[1]
    return out


def _exact_interface(fn: ca.Function, x_sw, x_hw, xa, guess: np.ndarray, top_rows: list,
                     tol: float = 1e-9, iterations: int = 8):
    """Ideal coupling: the interface efforts E (torque, force) that give both sides the
    same cut speeds at the end of the step (no delay, no stand). Both sides are affine in
    E except through the bit's stick/slip and contact switches, so Newton's method with
    the exact Jacobian (CasADi) ends in one or two iterations."""
    E = np.asarray(guess, float).copy()
    for _ in range(iterations):
        r, J, xs, xh, Y = (np.asarray(v) for v in fn(x_sw, x_hw, xa, E))
        r = r.ravel()
        scale = 1.0 + np.abs(Y[top_rows, -1])
        if np.all(np.abs(r) < tol * scale):
            break
        E = E - np.linalg.solve(J, r)
    return E, xs.ravel(), xh.ravel(), Y


def _interface_residual(sw, block, top_rows: list) -> ca.Function:
    """(x_sw, x_hw, xa, E) -> (speed mismatch r(E), dr/dE, x_sw+, x_hw+, Y); ``top_rows``:
    the rows of the block's outputs with the specimen-top speeds of the channels."""
    nc = len(top_rows)
    xs = ca.SX.sym("xs", sw.nx)
    xh = ca.SX.sym("xh", block.size1_in(0))
    xa = ca.SX.sym("xa", block.size1_in(1))
    E = ca.SX.sym("E", nc)
    xs1, ys = sw.fn(xs, -E)
    xh1, _, Y = block(xh, xa, E)
    r = ys[ys.size1() - nc:] - ca.vertcat(*[Y[i, -1] for i in top_rows])
    return ca.Function("interface_residual", [xs, xh, xa, E],
                       [r, ca.jacobian(r, E), xs1, xh1, Y])


def _measured_loads(readings: tuple[str, ...], names: list[str], hw_hist: np.ndarray,
                    j: int, sensors, rng, initial: dict) -> np.ndarray:
    """The rock-sample load cell's readings at emulator step j (the sample), with their
    noise and resolution: the bit loads of ``HELD_LOADS`` (zero for a load the hardware
    does not have: no formation, no rock moment), the torque and weight on bit, the bit
    speed (:func:`rock_readings`). Before the first sample: ``initial``, the hardware's
    initial state (:func:`initial_readings`)."""
    noise = {"torque_bit": (sensors.bit_torque_noise, sensors.bit_torque_resolution),
             "wob": (sensors.wob_noise, sensors.wob_resolution),
             "omega_bit": (sensors.bit_speed_noise, sensors.bit_speed_resolution)}
    out = np.zeros(len(readings))
    for i, k in enumerate(readings):
        signal = LOAD_SIGNALS.get(k, k)
        if j >= 0 and signal in names:
            out[i] = hw_hist[names.index(signal), j]
        elif j < 0:
            out[i] = initial.get(k, 0.0)
        out[i] = _measure(out[i], *noise.get(k, (sensors.bit_moment_noise,
                                                 sensors.bit_moment_resolution)), rng)
    return out


def initial_readings(scenario: Scenario) -> dict[str, float]:
    """The rock load cell's readings in the hardware's initial state (steady rotation at
    the rig speed under the WOB, on the true rock at its start depth): what it measured
    before the run's first sample."""
    sc = true_rock(scenario)
    op = sc.operation
    law = BitRockLaw(sc.model.bit, op, sc.formation)
    depth = sc.formation.start_depth if sc.formation is not None else 0.0
    return {"torque_bit": float(law.torque_magnitude(op.rig_speed, op.weight_on_bit, depth)),
            "wob": op.weight_on_bit, "omega_bit": op.rig_speed}


def _measure(value: float, noise: float, resolution: float, rng) -> float:
    if noise > 0:
        value += rng.normal(0.0, noise)
    if resolution > 0:
        value = resolution * round(value / resolution)
    return value


def run_reference(scenario: Scenario, substeps: int | None = None):
    """The same scenario with the string coupled directly to the true BHA and bit: the
    virtual string's model (M0 or M1) above the cut, the BHA as the emulator has it.

    It is integrated at the emulator's step, T_c / ``emulator_substeps`` (the finest step
    of the HIL run), and sampled at T_c as the HIL run is recorded. At T_c itself the
    breakaway of a violent rock is not resolved (measured, the rock-mismatch sweep's
    point 13, bit-speed J2 over the first cycle against a T_c / 8 reference: T_c 8.1 %,
    T_c / 2 1.1 %, T_c / 4 0.32 %): the HIL, whose specimen steps at T_c / 4, was judged
    against a reference further from the physics than itself. ``substeps``: steps per
    control period other than the emulator's (1: the ideal coupling's own step)."""
    hil = scenario.hil
    m = substeps or hil.emulator_substeps
    ref = true_rock(scenario).model_copy(deep=True)
    ref.simulation.time_step = 1.0 / hil.controller_rate / m
    ref.kind = "simulation"
    # in a curved hole the wall holds the virtual string only: the BHA is on the stand
    res = simulate(ref, build_model(ref, physical_bha=True), progress=False, bha_wall=False)
    if m > 1:  # sampled at T_c: the samples at k T_c, k = 1, 2, ...
        res.t = res.t[m - 1::m]
        res.signals = {k: v[m - 1::m] for k, v in res.signals.items()}
    return res
