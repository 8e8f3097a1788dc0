"""Co-simulation of a virtual HIL run and of its all-software reference.

Software side (the controller's world, one step per control period T_c): the virtual
string above the cut, a CasADi step with a *port* at the cut (see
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
from typing import NamedTuple

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.hil.actuator import actuator_step
from hilmpc.hil.plant import hardware_model, split_at_cut
from hilmpc.physics.fe import assemble
from hilmpc.physics.structure import StructuralModel
from hilmpc.reduction.craig_bampton import craig_bampton
from hilmpc.sim.loads import operating_loads
from hilmpc.sim.newmark import Port, build_step
from hilmpc.sim.simulate import build_model, simulate


@dataclass
class HilResult:
    t: np.ndarray
    signals: dict[str, np.ndarray]  # see HIL_SIGNALS
    stable: bool
    stopped_at: float | None
    info: dict = field(default_factory=dict)


def _structure(desc, which: str, cutoff: float, top: str) -> StructuralModel:
    fe = assemble(desc, ("torsion",), top=top, bottom="free")
    return craig_bampton(fe, cutoff) if which == "m1" else StructuralModel.full(fe)


def software_string(scenario: Scenario):
    """The virtual string's step, port at the cut; returns (step, port output index)."""
    hil, sim = scenario.hil, scenario.simulation
    string, _ = split_at_cut(scenario.model)
    model = _structure(string, sim.model, sim.reduction_cutoff, "drive")
    loads = operating_loads(model.fe, scenario.operation)
    kind = "torque" if (hil.causality == "speed" or hil.mode == "ideal") else "speed"
    step = build_step(model, loads, scenario.operation, 1.0 / hil.controller_rate,
                      ports=(Port("cut", kind),), bit_friction=False)
    return step, model


class EmulatorBlock(NamedTuple):
    fn: ca.Function  # (x, xa, cmds[m][, w0]) -> (x+, xa+, Y[:, m])
    step: object  # the structure's StepFunction
    names: list[str]  # rows of Y
    substeps: int
    h: float  # emulator step [s]
    model: StructuralModel  # the structure behind ``step``


def emulator(scenario: Scenario, nominal: bool = False) -> EmulatorBlock:
    """The hardware's fused block of substeps: (x, xa, cmds[m][, w0]) -> (x+, xa+, Y[:, m]).

    ``nominal``: the controller's own copy (nominal stand parameters, no mismatch), which
    the predictive controller runs ahead of the rig.
    """
    hil = scenario.hil
    _, specimen = split_at_cut(scenario.model)
    ideal = hil.mode == "ideal"
    m = 1 if ideal else hil.emulator_substeps
    h = 1.0 / hil.controller_rate / m
    desc = specimen if ideal else hardware_model(specimen, hil.stand,
                                                 None if nominal else hil.mismatch)
    model = _structure(desc, "m0", 0.0, "free")
    loads = operating_loads(model.fe, scenario.operation)
    port = Port("rig", "torque")
    step = build_step(model, loads, scenario.operation, h, ports=(port,))
    x = ca.SX.sym("x", step.nx)
    xa = ca.SX.sym("xa", 2)
    cmds = ca.SX.sym("cmds", m)
    sig = {name: i for i, name in enumerate(step.signals)}
    ys, xs, xas = [], x, xa
    if ideal:
        for j in range(m):
            xs, y = step.fn(xs, cmds[j])
            ys.append(ca.vertcat(y, cmds[j]))
    else:
        act = actuator_step(hil.stand.actuator, h,
                            "torque" if hil.mode == "predictive" else hil.causality)
        w_act_sym = ca.SX.sym("w0")  # actuator speed at the end of the previous block
        w_prev = w_act_sym
        for j in range(m):
            xas, torque = act(xas, cmds[j], w_prev)
            xs, y = step.fn(xs, torque)
            w_prev = y[sig["omega_rig"]]
            ys.append(ca.vertcat(y, torque))
    names = [*step.signals, "applied"]
    inputs = [x, xa, cmds] + ([] if ideal else [w_act_sym])
    fn = ca.Function("emulator_block", inputs, [xs, xas, ca.horzcat(*ys)])
    return EmulatorBlock(fn, step, names, m, h, model)


_OMEGA_CUT = 1  # index of omega_cut in hilmpc.sim.newmark.SIGNALS


def _interface(mode: str, names: list[str], Y: np.ndarray) -> dict:
    """Hardware interface signals: specimen-top speed and the torque driving the specimen."""
    i = {n: k for k, n in enumerate(names)}
    speed = Y[i["omega_cut"]]
    torque = Y[i["applied"]] if mode == "ideal" else Y[i["torque_cut"]]
    return {"interface_speed": speed, "interface_torque": torque,
            "bit_speed": Y[i["omega_bit"]], "bit_torque": Y[i["torque_bit"]],
            "actuator_speed": Y[i["omega_rig"]], "actuator_torque": Y[i["applied"]],
            "stick": Y[i["stick"]]}


def run_hil(scenario: Scenario, progress: bool = False) -> HilResult:
    """One HIL run of ``scenario.hil.mode`` over ``simulation.duration``."""
    hil, sim = scenario.hil, scenario.simulation
    predictive = hil.mode == "predictive"
    if predictive and hil.causality != "torque":
        from hilmpc.errors import InputError

        raise InputError(None, "hil.causality",
                         "the predictive mode commands actuator torque: use \"torque\"")
    Tc = 1.0 / hil.controller_rate
    n = int(round(sim.duration / Tc))
    sw, _ = software_string(scenario)
    block, hw_step, names, m, h, _ = emulator(scenario)
    ideal = hil.mode == "ideal"
    stand = hil.stand
    rng = np.random.default_rng(hil.seed)
    delays = stand.delays if (stand is not None and not ideal) else None
    sensors = stand.sensors if (stand is not None and not ideal) else None
    d_sensor = delays.sensor if delays else 0.0
    jitter = delays.jitter if delays else 0.0
    d_act = (delays.actuator if delays else 0.0) + (0.0 if ideal else hil.compute_delay)
    j_act = int(round(d_act / h))
    W = scenario.operation.rig_speed
    speed_cmd = hil.causality == "speed"

    x_sw, x_hw, xa = sw.x0.copy(), hw_step.x0.copy(), np.zeros(2)
    command_prev = 0.0
    controller = None
    if predictive:
        from hilmpc.hil.predictive import PredictiveController

        controller = PredictiveController(scenario, sw, emulator)
    w_act = W
    cmd_line = np.full(n * m + j_act + m, W if speed_cmd else 0.0)
    hw_hist = np.zeros((len(names), n * m))
    sw_out = np.zeros((2, n))  # software cut speed, software torque on the specimen
    last_sample_time = -np.inf
    hw0 = None
    stable, stopped = True, None
    for k in range(n):
        t_k = k * Tc
        # --- measurement sampled at t_k - delay (emulator resolution), noise, quantisation
        t_s = max(last_sample_time, t_k - d_sensor - (rng.uniform(0, jitter) if jitter else 0))
        last_sample_time = t_s
        j = int(math.floor(t_s / h + 1e-9)) - 1
        if j < 0:
            if hw0 is None:
                hw0 = {"interface_speed": W, "interface_torque": 0.0}
            meas = hw0
        else:
            meas = _interface(hil.mode, names, hw_hist[:, j:j + 1])
            meas = {k2: float(v[0]) for k2, v in meas.items()}
        torque_m, speed_m = meas["interface_torque"], meas["interface_speed"]
        if sensors is not None:
            torque_m = _measure(torque_m, sensors.torque_noise, sensors.torque_resolution, rng)
            speed_m = _measure(speed_m, sensors.speed_noise, sensors.speed_resolution, rng)
        # --- software step
        if ideal:
            command, x_next, x_hw_next, Y = _exact_interface(sw, block, x_sw, x_hw, xa,
                                                              command_prev)
            command_prev = command
            sw_out[:, k] = (float(Y[names.index("omega_cut"), -1]), command)
            x_sw, x_hw = x_next, x_hw_next
            hw_hist[:, k:k + 1] = Y
            if not np.all(np.isfinite(Y)):
                stable, stopped, n = False, t_k + Tc, k + 1
                break
            continue
        if controller is not None:
            command, w_hat, t_des = controller.step(t_k, t_s, torque_m, speed_m)
            sw_out[:, k] = (w_hat, t_des)
            x_next = x_sw
        elif speed_cmd:
            x_next, y = sw.fn(x_sw, -torque_m)
            command = float(y[-1])
            sw_out[:, k] = (command, torque_m)
        else:
            x_next, y = sw.fn(x_sw, speed_m)
            command = -float(y[-1])
            sw_out[:, k] = (speed_m, command)
        x_sw = np.asarray(x_next).ravel()
        cmd_line[k * m + j_act:] = command
        # --- emulator block
        args = [x_hw, xa, cmd_line[k * m:(k + 1) * m]] + ([] if ideal else [w_act])
        x_next, xa_next, Y = block(*args)
        x_hw, xa = np.asarray(x_next).ravel(), np.asarray(xa_next).ravel()
        Y = np.asarray(Y)
        hw_hist[:, k * m:(k + 1) * m] = Y
        w_act = float(Y[names.index("omega_rig"), -1])
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(x_sw))) or \
                np.abs(Y[names.index("omega_bit")]).max() > hil.divergence_speed or \
                abs(command) > (hil.divergence_speed if speed_cmd else 1e9):
            stable, stopped = False, t_k + Tc
            n = k + 1
            break
    # controller-rate series (hardware sampled at the end of each period)
    idx = np.arange(1, n + 1) * m - 1
    hw = _interface(hil.mode, names, hw_hist[:, idx])
    t = Tc * np.arange(1, n + 1)
    signals = {**hw, "software_cut_speed": sw_out[0, :n], "software_cut_torque": sw_out[1, :n]}
    info = {"mode": hil.mode, "causality": hil.causality, "emulator_step_s": h,
            "substeps": m, "sensor_delay_s": d_sensor, "actuator_delay_s": j_act * h,
            "software_states": int(sw.nx), "hardware_states": int(hw_step.nx),
            "safe_mode": controller.safe_mode if controller is not None else None,
            "controller_faults": controller.faults if controller is not None else None}
    return HilResult(t=t, signals=signals, stable=stable, stopped_at=stopped, info=info)


def _exact_interface(sw, block, x_sw, x_hw, xa, guess: float, tol: float = 1e-9,
                     iterations: int = 8):
    """Ideal coupling: the interface torque T that gives both sides the same cut speed at
    the end of the step (no delay, no stand). Both sides are affine in T except through
    the bit's stick/slip switch, so secant iteration ends in two or three evaluations."""
    def residual(T):
        xs, ys = sw.fn(x_sw, -T)
        xh, _, Y = block(x_hw, xa, np.array([T]))
        Y = np.asarray(Y)
        r = float(ys[-1]) - float(Y[_OMEGA_CUT, -1])
        return r, np.asarray(xs).ravel(), np.asarray(xh).ravel(), Y

    T0, T1 = guess, guess + 100.0
    r0, *_ = residual(T0)
    for _ in range(iterations):
        r1, xs, xh, Y = residual(T1)
        if abs(r1) < tol * (1.0 + abs(float(Y[_OMEGA_CUT, -1]))) or r1 == r0:
            break
        T0, T1, r0 = T1, T1 - r1 * (T1 - T0) / (r1 - r0), r1
    return T1, xs, xh, Y


def _measure(value: float, noise: float, resolution: float, rng) -> float:
    if noise > 0:
        value += rng.normal(0.0, noise)
    if resolution > 0:
        value = resolution * round(value / resolution)
    return value


def run_reference(scenario: Scenario):
    """The same scenario with the string coupled directly to the true BHA and bit: the
    virtual string's model (M0 or M1) above the cut, the BHA as the emulator has it."""
    hil = scenario.hil
    ref = scenario.model_copy(deep=True)
    ref.simulation.dofs = ["torsion"]
    ref.simulation.time_step = 1.0 / hil.controller_rate
    ref.kind = "simulation"
    return simulate(ref, build_model(ref, physical_bha=True), progress=False)
