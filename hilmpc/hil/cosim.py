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
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import casadi as ca
import numpy as np
from tqdm import tqdm

from hilmpc.config.schema import Scenario
from hilmpc.control.rock_identification import THETA
from hilmpc.hil.actuator import actuator_step, drive_channels, initial_drive_state
from hilmpc.hil.channels import (
    CHANNEL_SIGNALS,
    CUT_SIGNALS,
    EFFORT,
    LATERAL_CHANNELS,
    LOAD_SIGNALS,
    SOFTWARE_SIGNALS,
    families,
    held_loads,
    interface_dofs,
    reference_speeds,
    sensor_noise,
)
from hilmpc.hil.plant import COUPLING_LENGTH, hardware_model, split_at_cut
from hilmpc.hil.rock import believed_rock, prior_friction, true_rock
from hilmpc.physics.bitrock import BitRockLaw
from hilmpc.physics.fe import assemble, buoyed_weight
from hilmpc.physics.structure import StructuralModel
from hilmpc.reduction.craig_bampton import contact_nodes, craig_bampton
from hilmpc.sim.loads import buoyancy, operating_loads
from hilmpc.sim.newmark import ROCK_INPUTS, Port, build_step, cut_rows, substepped
from hilmpc.sim.simulate import build_model, simulate


@dataclass
class HilResult:
    t: np.ndarray
    signals: dict[str, np.ndarray]  # see HIL_SIGNALS
    stable: bool
    stopped_at: float | None
    info: dict = field(default_factory=dict)


def _structure(desc, which: str, cutoff: float, top: str, dofs: tuple[str, ...],
               rock: bool = False, weight_on_bit: float = 0.0, sim=None) -> StructuralModel:
    fe = assemble(desc, families(dofs), top=top, bottom="free", rock_contact=rock,
                  weight_on_bit=weight_on_bit)
    if which != "m1":
        return StructuralModel.full(fe)
    return craig_bampton(fe, cutoff, lateral_cutoff_hz=sim.lateral_cutoff,
                         contact_spacing=sim.contact_spacing)


def whole_string_static(scenario: Scenario):
    """(fe, loads): the whole string's M0 (its true rock) in the scenario's DOF families
    and its loads, whose static state ``loads.q0`` meets the borehole wall with the
    lateral DOFs (:func:`hilmpc.sim.loads.operating_loads`)."""
    dofs = interface_dofs(scenario)
    fe = assemble(true_rock(scenario).model, families(dofs), top="drive", bottom="free",
                  rock_contact=scenario.operation.wob_mode == "axial",
                  weight_on_bit=scenario.operation.weight_on_bit)
    return fe, operating_loads(fe, scenario.operation)


def specimen_static_start(scenario: Scenario, fe) -> np.ndarray:
    """The whole string's static state (:func:`whole_string_static`) on the DOFs of a
    structure below the cut (the specimen on the stand, ``fe``, whose positions start
    COUPLING_LENGTH above the cut: the actuator and the coupling take the cut's values),
    interpolated along the string: where its lateral stiffness is singular (held at the
    bit only) it starts the search of its static state there."""
    fe_w, loads = whole_string_static(scenario)
    q_w, cut = loads.q0, scenario.model.cut
    out = np.zeros(fe.n)
    for name in LATERAL_CHANNELS:
        rows = [(fe_w.mesh.x[n], q_w[i]) for i, (n, nm) in enumerate(fe_w.labels) if nm == name]
        if not rows:
            continue
        xs, vs = np.array(rows).T
        for i, (n, nm) in enumerate(fe.labels):
            if nm == name:
                out[i] = np.interp(cut + max(fe.mesh.x[n] - COUPLING_LENGTH, 0.0), xs, vs)
    return out


def interface_preload(scenario: Scenario) -> np.ndarray:
    """Static efforts the part above the cut exerts on the specimen, per channel
    (:func:`interface_dofs`): the torque [N*m] that keeps the specimen turning against
    its drag before the bit bites, and the axial force [N], the WOB less the specimen's
    buoyed weight (and the drag of its descent at the ROP). From the specimen's own loads
    with a constant WOB and no bit torque, F = -sum f0 over each DOF family (its
    equilibrium as a rigid body). With the lateral channel, the force and moment at the
    cut of the whole string's static state (:func:`whole_string_static`: the pipe's
    rows at the cut, f_s - r_K q0), all channels from it: where the wall and the bit
    carry part of the specimen's weight (an inclined hole) its rigid-body balance is not
    the cut's (for torsion and axial the two agree to 1e-9)."""
    dofs = interface_dofs(scenario)
    if "y" in dofs:
        fe_w, loads = whole_string_static(scenario)
        rows = [cut_rows(StructuralModel.full(fe_w), loads, d) for d in dofs]
        return np.array([f_cut - float(r_k @ loads.q0) for _, _, r_k, f_cut in rows])
    _, specimen = split_at_cut(scenario.model)
    fe = assemble(specimen, tuple(dict.fromkeys(("torsion", "axial", *families(dofs)))),
                  top="free", bottom="free")
    f0 = operating_loads(fe, scenario.operation).f0
    return np.array([-float(sum(f0[i] for i, (_, nm) in enumerate(fe.labels) if nm == d))
                     for d in dofs])


def _preload_at(fe, node: int, efforts: np.ndarray, dofs: tuple[str, ...]) -> np.ndarray:
    f = np.zeros(fe.n)
    for d, e in zip(dofs, efforts, strict=True):
        f[fe.index(node, d)] = e
    return f


def software_string(scenario: Scenario):
    """The virtual string's step, one port per channel at the cut; returns (step, model).
    With the axial channel its initial state carries the static interface force."""
    hil, sim = scenario.hil, scenario.simulation
    dofs = interface_dofs(scenario)
    string, _ = split_at_cut(scenario.model)
    # its geometric stiffness: the axial force at the cut is the WOB less the specimen's
    # weight, as in the whole string
    _, specimen = split_at_cut(scenario.model)
    model = _structure(string, sim.model, sim.reduction_cutoff, "drive", dofs,
                       weight_on_bit=scenario.operation.weight_on_bit - buoyed_weight(specimen),
                       sim=sim)
    fe = model.fe
    preload = _preload_at(fe, fe.mesh.cut_node, -interface_preload(scenario), dofs)
    # in a curved hole the whole string's wall above the cut, as the reference has it
    # (the BHA, not the string's free end, continues it)
    whole_wall = whole_string_static(scenario)[1].wall if fe.geometry.curved else None
    loads = operating_loads(fe, scenario.operation, preload, wall=None if whole_wall is None
                            else whole_wall.above(fe.mesh.cut_node))
    kind = "torque" if (hil.causality == "speed" or hil.mode == "ideal") else "speed"
    m = hil.string_substeps
    step = build_step(model, loads, scenario.operation, 1.0 / hil.controller_rate / m,
                      ports=tuple(Port("cut", kind, d) for d in dofs), bit_friction=False,
                      wall_passes=scenario.simulation.wall_friction_passes)
    return substepped(step, m, scenario.operation), model


class EmulatorBlock(NamedTuple):
    # (x, xa, cmds[nc, m][, w0[nc][, d, rock]]) -> (x+, xa+, Y[:, m])
    fn: ca.Function
    step: object  # the structure's StepFunction
    names: list[str]  # rows of Y
    substeps: int
    h: float  # emulator step [s]
    model: StructuralModel  # the structure behind ``step``
    xa0: np.ndarray  # initial drive states [E, z] per channel
    dofs: tuple[str, ...] = ("theta",)
    held: tuple[str, ...] = ()  # the bit loads of the nominal block's input d after the offsets


def emulator(scenario: Scenario, nominal: bool = False) -> EmulatorBlock:
    """The hardware's fused block of substeps: (x, xa, cmds[nc, m][, w0]) -> (x+, xa+, Y).

    One command row per channel (torque [N*m], axial force [N] or their speeds). The
    axial drive compensates the weight of its moving mass (calibrated on the stand: the
    true mass, with the relative error ``mismatch.weight_compensation``; the controller's
    copy assumes the nominal mass), and starts holding the static interface force, so
    that the run starts in the reference's static state.
    ``nominal``: the controller's own copy (nominal stand parameters, no mismatch), which
    the predictive controller runs ahead of the rig; it takes one more input d (estimated
    by O3): offsets added to the efforts at the actuator, one per channel, then the bit
    loads of ``HELD_LOADS`` the structure has when the stand measures them (the bit's
    bending moments with the lateral DOFs and ``sensors.rock_load_cell``), held over the
    block and applied as the formation's are in the true emulator.
    """
    # the stand drills the true rock; the controller's copy starts from its prior
    scenario = believed_rock(scenario) if nominal else true_rock(scenario)
    hil = scenario.hil
    dofs = interface_dofs(scenario)
    nc = len(dofs)
    _, specimen = split_at_cut(scenario.model)
    ideal = hil.mode == "ideal"
    m = 1 if ideal else (hil.controller_substeps or hil.emulator_substeps) if nominal \
        else hil.emulator_substeps
    h = 1.0 / hil.controller_rate / m
    desc = specimen if ideal else hardware_model(specimen, hil.stand,
                                                 None if nominal else hil.mismatch)
    rock = scenario.operation.wob_mode == "axial"
    model = _structure(desc, "m0", 0.0, "free", dofs, rock,
                       weight_on_bit=scenario.operation.weight_on_bit)
    if nominal and "y" in dofs:
        # the controller's copy meets the wall where M1 does (the stabilisers, the cut and
        # every contact_spacing): each contact node costs a read and an impulse over the
        # whole state per substep. Measured on hil_lateral_phases at 20 ms (bit-speed J2,
        # lateral J2 at the cut through the shock / whole run): every node 1.320 % /
        # 0.0230 / 0.182, M1's 4 nodes 1.319 % / 0.0230 / 0.181; the block's operations
        # 28 871 -> 15 249
        model = replace(model, contact_nodes=contact_nodes(model.fe,
                                                           scenario.simulation.contact_spacing))
    fe = model.fe
    axial = "u" in dofs
    f_int = interface_preload(scenario)
    weight = 0.0
    if axial and not ideal:  # b g m, as the FE loads carry the moving mass
        mm = hil.mismatch
        calibrated = 1.0 if nominal else (1.0 + mm.actuator_mass) * (
            1.0 + mm.weight_compensation)
        weight = buoyancy(fe) * scenario.model.gravity * hil.stand.actuator.mass * calibrated
    offset_np = np.array([weight if d == "u" else 0.0 for d in dofs])
    preload = _preload_at(fe, 0, f_int - offset_np, dofs)
    loads = operating_loads(fe, scenario.operation, preload, lateral_start=(
        specimen_static_start(scenario, fe) if "y" in dofs else None))
    # the stand drills the real rock: the formation is the true emulator's, the
    # controller's copy does not know it (its bit loads are O3's process noise)
    rock_in = nominal and not ideal  # the controller's law: run-time parameters
    step = build_step(model, loads, scenario.operation, h,
                      ports=tuple(Port("rig", "torque", d) for d in dofs),
                      formation=None if nominal else scenario.formation, rock_input=rock_in,
                      wall_passes=scenario.simulation.wall_friction_passes)
    x = ca.SX.sym("x", step.nx)
    xa = ca.SX.sym("xa", 2 * nc)
    held = held_loads(scenario) if nominal else ()  # the measured bit loads it holds
    cmds = ca.SX.sym("cmds", nc, m)
    sig = {name: i for i, name in enumerate(step.signals)}
    speed_rows = [sig[Port("rig", "torque", d).output_name] for d in dofs]
    offset = ca.DM(offset_np)
    ys, xs, xas = [], x, xa
    kinds = "torque" if hil.mode == "predictive" else hil.causality
    channels = drive_channels(hil.stand.actuator, dofs) if not ideal else []
    xa0 = np.zeros(2 * nc)
    if ideal:
        for j in range(m):
            xs, y = step.fn(xs, cmds[:, j])
            ys.append(ca.vertcat(y, cmds[:, j]))
    else:
        acts = [actuator_step(ch, h, kinds) for ch in channels]
        for c, ch in enumerate(channels):
            xa0[2 * c:2 * c + 2] = initial_drive_state(f_int[c], ch, kinds)
        w_act_sym = ca.SX.sym("w0", nc)  # actuator speeds at the end of the previous block
        # effort offsets, then held bit loads (the controller's model only)
        d_sym = ca.SX.sym("d", nc + len(held))
        r_sym = ca.SX.sym("rock", len(ROCK_INPUTS))
        rock_arg = [r_sym] if rock_in else []
        held_delta = [ca.DM(step.linear.delta(step.force_index[k])) for k in held]
        w_prev = w_act_sym
        for j in range(m):
            new_xa, efforts = [], []
            for c in range(nc):
                xc, e = acts[c](xas[2 * c:2 * c + 2], cmds[c, j], w_prev[c])
                new_xa.append(xc)
                efforts.append(e)
            xas = ca.vertcat(*new_xa)
            applied = ca.vertcat(*efforts)
            xs, y = step.fn(xs, applied - offset + (d_sym[:nc] if nominal else 0.0),
                            *rock_arg)
            for i, delta in enumerate(held_delta):  # as the formation's loads are applied
                xs = xs + delta * d_sym[nc + i]
            w_prev = ca.vertcat(*[y[r] for r in speed_rows])
            ys.append(ca.vertcat(y, applied))
    names = [*step.signals, *[f"applied_{EFFORT[d]}" for d in dofs]]
    inputs = [x, xa, cmds] + ([] if ideal else [w_act_sym]) + \
        ([d_sym, r_sym] if nominal and not ideal else [])
    fn = ca.Function("emulator_block", inputs, [xs, xas, ca.horzcat(*ys)])
    return EmulatorBlock(fn, step, names, m, h, model, xa0, dofs, held)


def _interface(mode: str, names: list[str], Y: np.ndarray, dofs=("theta",)) -> dict:
    """Hardware interface signals: specimen-top speed and the effort driving the specimen
    (coupling torque / force), bit, actuator, per channel."""
    i = {n: k for k, n in enumerate(names)}
    ideal = mode == "ideal"
    out = {"interface_speed": Y[i["omega_cut"]],
           "interface_torque": Y[i["applied_torque"]] if ideal else Y[i["torque_cut"]],
           "bit_speed": Y[i["omega_bit"]], "bit_torque": Y[i["torque_bit"]],
           "actuator_speed": Y[i["omega_rig"]], "actuator_torque": Y[i["applied_torque"]],
           "stick": Y[i["stick"]]}
    if "u" in dofs:
        out.update({"interface_axial_speed": Y[i["v_cut"]],
                    "interface_force": Y[i["applied_force"]] if ideal else Y[i["force_cut"]],
                    "wob": Y[i["wob"]], "bit_axial_speed": Y[i["v_bit"]],
                    "actuator_force": Y[i["applied_force"]]})
    for d in LATERAL_CHANNELS:
        if d in dofs:  # the lateral axes (force and moment each)
            effort, speed = CHANNEL_SIGNALS[d]
            out.update({effort: Y[i[f"applied_{EFFORT[d]}"]] if ideal
                        else Y[i[CUT_SIGNALS[d][0]]],
                        speed: Y[i[CUT_SIGNALS[d][1]]],
                        f"actuator_{EFFORT[d]}": Y[i[f"applied_{EFFORT[d]}"]]})
            if d in ("y", "z"):  # the specimen top's displacement too
                out[f"interface_lateral_{d}"] = Y[i[f"{d}_cut"]]
    if "y" in dofs:
        out["contact_force_max"] = Y[i["contact_force_max"]]
    return out


def run_hil(scenario: Scenario, progress: bool | str = False,
            controller_factory=None) -> HilResult:
    """One HIL run of ``scenario.hil.mode`` over ``simulation.duration`` (``progress``: a
    progress bar on stderr, in simulated seconds, labelled with it when it is a string).

    ``controller_factory(scenario, software_step, emulator)`` replaces the predictive
    controller (:class:`hilmpc.hil.predictive.PredictiveController`, the C step) by
    another :class:`hilmpc.hil.interface.StandController`: a built project's library, its
    FMU, a recorder around either, the UDP link to a rig controller."""
    hil, sim = scenario.hil, scenario.simulation
    predictive = hil.mode == "predictive"
    if predictive and hil.causality != "torque":
        from hilmpc.errors import InputError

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
        from hilmpc.hil.predictive import PredictiveController

        controller = (controller_factory or PredictiveController)(scenario, sw, emulator)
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
            meas = _interface(hil.mode, names, hw_hist[:, j:j + 1], dofs)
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
    hw = _interface(hil.mode, names, hw_hist[:, idx], dofs)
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
