"""The two sides of the cut as models: the virtual string above it (:func:`software_string`,
a CasADi step with one port per channel) and the emulated stand below it (:func:`emulator`,
the specimen on the actuator and the elastic coupling, or the specimen alone for ideal
coupling), with the static state both start from (:func:`interface_preload`)."""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.physics.fe import assemble, buoyed_weight
from hilmpc.physics.structure import StructuralModel
from hilmpc.reduction.craig_bampton import contact_nodes, craig_bampton
from hilmpc.sim.loads import buoyancy, operating_loads
from hilmpc.sim.newmark import ROCK_INPUTS, Port, build_step, cut_rows, substepped
from hilmpc.stand.actuator import actuator_step, drive_channels, initial_drive_state
from hilmpc.stand.channels import (
    CHANNEL_SIGNALS,
    CUT_SIGNALS,
    EFFORT,
    LATERAL_CHANNELS,
    families,
    held_loads,
    interface_dofs,
)
from hilmpc.stand.plant import COUPLING_LENGTH, hardware_model, split_at_cut
from hilmpc.stand.rock import believed_rock, true_rock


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
        # whole state per substep, and M1's few nodes track the lateral HIL as well as
        # every node does at half the operations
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


def interface_signals(mode: str, names: list[str], Y: np.ndarray, dofs=("theta",)) -> dict:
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
