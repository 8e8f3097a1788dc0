"""Run the step function over a scenario's duration, in chunks evaluated by CasADi."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
from tqdm import tqdm

from hilmpc.config.schema import Scenario
from hilmpc.errors import NumericalFailure
from hilmpc.physics.fe import FESystem, assemble
from hilmpc.physics.structure import StructuralModel
from hilmpc.reduction.craig_bampton import craig_bampton
from hilmpc.sim.initial import initial_state, state_signature
from hilmpc.sim.loads import operating_loads, with_rolling_plane
from hilmpc.sim.newmark import StepFunction, build_step

# a speed along the string that no drilling run reaches: beyond DIVERGED_SPEED_FACTOR times
# the rig speed (at least DIVERGED_SPEED_MIN) a run has diverged, even while its state is
# still finite (a stick-slip bit peaks at 2-3 times the rig speed; an M1 whose contact
# nodes were too far apart for its wall ran on to 3e12 rad/s at the bit, reported steady)
DIVERGED_SPEED_FACTOR = 100.0
DIVERGED_SPEED_MIN = 100.0  # [rad/s]
SPEED_SIGNALS = ("omega_rig", "omega_cut", "omega_bit")


def check_diverged(signals: dict[str, np.ndarray], t: np.ndarray, rig_speed: float) -> None:
    """NumericalFailure if a run's signals are non-finite or a speed of
    :data:`SPEED_SIGNALS` [rad/s] exceeds max(DIVERGED_SPEED_FACTOR |rig_speed|,
    DIVERGED_SPEED_MIN), naming the first time and signal."""
    limit = max(DIVERGED_SPEED_FACTOR * abs(rig_speed), DIVERGED_SPEED_MIN)
    first = None
    for name in SPEED_SIGNALS:
        w = np.asarray(signals.get(name, ()), float)
        bad = np.flatnonzero(~(np.abs(w) <= limit))  # NaN counts
        if bad.size and (first is None or bad[0] < first[0]):
            first = (bad[0], name, w[bad[0]])
    if first is not None:
        i, name, value = first
        raise NumericalFailure(
            f"the run diverged at t = {t[i]:.3f} s: {name} = {value:.3g} rad/s, beyond "
            f"{limit:.3g} rad/s ({DIVERGED_SPEED_FACTOR:g} x the rig speed), a speed no "
            "drill string reaches (the model or its step does not hold this case)")


@dataclass
class SimulationResult:
    t: np.ndarray  # [s]
    signals: dict[str, np.ndarray]  # SI units, see hilmpc.sim.newmark.SIGNALS
    field_t: np.ndarray  # times of the field snapshots [s]
    twist: np.ndarray  # angle relative to the rig along the string [rad], (snapshots, nodes)
    node_x: np.ndarray  # node positions from the rig [m]
    model_info: dict = field(default_factory=dict)
    final_state: np.ndarray | None = None  # the step's state at the end (a restart's start)
    state_signature: dict = field(default_factory=dict)  # what that state belongs to


def build_model(scenario: Scenario, which: str | None = None,
                physical_bha: bool = False) -> StructuralModel:
    """M0 or M1 of a scenario (``which`` overrides ``simulation.model``); ``physical_bha``
    keeps the BHA below the cut unreduced in M1 (see :func:`craig_bampton`)."""
    sim = scenario.simulation
    fe: FESystem = assemble(scenario.model, dofs=sim.dofs, element_length=sim.element_length,
                            top="drive", bottom="free",
                            rock_contact=scenario.operation.wob_mode == "axial",
                            weight_on_bit=scenario.operation.weight_on_bit)
    fe = with_rolling_plane(fe, scenario.operation)
    if (which or sim.model) == "m1":
        return craig_bampton(fe, sim.reduction_cutoff, physical_below_cut=physical_bha,
                             lateral_cutoff_hz=sim.lateral_cutoff,
                             contact_spacing=sim.contact_spacing)
    return StructuralModel.full(fe)


UNROLL = 5  # steps per CasADi call: halves the per-step call overhead (measured)


def chunked(step: StepFunction, steps: int, every: int, jit: bool = False) -> ca.Function:
    """x0 -> (state every ``every`` steps, outputs of every step) over ``steps`` steps.

    ``steps`` must be a multiple of ``every``; ``UNROLL`` steps are fused into one
    function when it divides ``every``.
    """
    # compiled, one step per call is as fast, and gcc fails on five fused large steps;
    # -O1 compiles in half the time of -O2 and ran as fast (formation_89 M1, 9 us/step)
    unroll = 1 if jit else next(u for u in (UNROLL, 4, 2, 1)
                                if every % u == 0 and steps % u == 0)
    x = ca.SX.sym("x", step.nx)
    xs, ys = x, []
    for _ in range(unroll):
        xs, y = step.fn(xs)
        ys.append(y)
    opts = ({"jit": True, "compiler": "shell",
             "jit_options": {"flags": ["-O1"], "verbose": False}} if jit else {})
    fused = ca.Function("drillstring_steps", [x], [xs, ca.horzcat(*ys)], opts)
    acc = fused.mapaccum("chunk", steps // unroll)
    x0 = ca.MX.sym("x0", step.nx)
    X, Y = acc(x0)
    stride = every // unroll
    return ca.Function("chunk_sampled", [x0], [X[:, stride - 1::stride], Y])


def simulate(scenario: Scenario, model: StructuralModel | None = None,
             progress: bool = True, bha_wall: bool = True) -> SimulationResult:
    """Simulate the scenario; raises NumericalFailure on a non-finite state or a run that
    diverges while still finite (:func:`check_diverged`, checked after every chunk).
    ``bha_wall=False``: a curved hole's static wall (:func:`hilmpc.sim.loads.static_wall`)
    acts on the string above the cut only (a HIL's reference: the BHA is on the stand)."""
    sim, out = scenario.simulation, scenario.outputs
    model = model or build_model(scenario)
    loads = operating_loads(model.fe, scenario.operation)
    if not bha_wall and loads.wall is not None:
        loads = replace(loads, wall=loads.wall.above(model.fe.mesh.cut_node))
    step = build_step(model, loads, scenario.operation, sim.time_step,
                      formation=scenario.formation, wall_passes=sim.wall_friction_passes)
    n_steps = int(round(sim.duration / sim.time_step))
    every = max(1, int(round(out.field_interval / sim.time_step)))
    chunk = every * max(1, 1000 // every)
    n_chunks = -(-n_steps // chunk)
    fn = chunked(step, chunk, every, jit=sim.jit)
    signature = state_signature(scenario, model, step)
    x = initial_state(step, scenario.operation, sim.initial_state, signature)
    reader = _theta_rows(model) @ step.q_rows
    ys, snaps = [], [reader @ x]
    for c in tqdm(range(n_chunks), desc=scenario.name, unit="s" if chunk == 1000 else "chunk",
                  disable=not progress, leave=False, mininterval=0.5):
        Xs, Y = fn(x)
        Xs = np.asarray(Xs)
        x = Xs[:, -1].copy()
        if not np.all(np.isfinite(x)):
            raise NumericalFailure("simulation state became non-finite")
        Y = np.asarray(Y)
        check_diverged({name: Y[i] for i, name in enumerate(step.signals)},
                       sim.time_step * (c * chunk + np.arange(1, Y.shape[1] + 1)),
                       scenario.operation.rig_speed)
        ys.append(Y)
        snaps.append((reader @ Xs).T)
    Y = np.concatenate(ys, axis=1)[:, :n_steps]
    t = sim.time_step * np.arange(1, n_steps + 1)
    signals = {name: Y[i] for i, name in enumerate(step.signals)}
    twist = np.vstack([snaps[0][None, :], *snaps[1:]])
    field_t = sim.time_step * every * np.arange(len(twist))
    keep = field_t <= t[-1] + 1e-12
    info = dict(model.info)
    info.update(name=model.name, states=int(step.nx))
    return SimulationResult(t=t, signals=signals, field_t=field_t[keep], twist=twist[keep],
                            node_x=model.fe.mesh.x.copy(), model_info=info,
                            final_state=x, state_signature=signature)


def _theta_rows(model: StructuralModel) -> np.ndarray:
    """Map generalised q to the angle of every mesh node (constrained nodes are 0)."""
    fe = model.fe
    rows = np.zeros((len(fe.mesh.x), model.n))
    Td = model.T.toarray() if model.n < 4000 else None
    for node in range(len(fe.mesh.x)):
        i = fe.index(node, "theta")
        if i is not None:
            rows[node] = Td[i] if Td is not None else model.T[i].toarray().ravel()
    return rows
