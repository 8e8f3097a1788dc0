"""The initial state of a simulation run (``simulation.initial_state``).

The step's coordinates are relative to the reference motion r(t): every angle turns at
the rig speed W (r = W t), every axial position advances at the ROP
(:mod:`hilmpc.sim.loads`). ``steady_rotation`` (the default) starts from the step's own
static state: the string turning rigidly at W, twisted by the steady torques, hanging
under gravity and the WOB. ``from_rest`` starts the string at rest: its torsional twist
removed (every angle at the reference angle, r(0) = 0) and every free angle's absolute
speed zero, v = -W in those coordinates (a constant-speed drive's rig angle is
constrained: the rig starts at W, the string below it at rest; a PI drive starts at rest
with its integrator empty, since its integral is the rig's angle from the reference);
the axial and lateral state stays the static one (hanging, the WOB on); on a curved
hole's static wall the pipe lies unrolled (turning, it has rolled up to the friction
angle), with the rolling plane its centre at the bottom of its pendulum (turning, where
mu N holds it). The same scenario can settle on different stick-slip cycles from the two
starts.
A state file (``.npz``, written by ``hilmpc run`` as ``final_state.npz``) starts a run
where another ended: its state vector, taken only by a step of the same structure (the
:func:`state_signature` it carries: the model file's content, the DOFs, M0 or M1 and the
state's size).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from hilmpc.config.schema import Operation, Scenario
from hilmpc.errors import InputError
from hilmpc.sim.loads import reference_speed
from hilmpc.sim.newmark import StepFunction

KEY = "simulation.initial_state"


def state_signature(scenario: Scenario, model, step: StepFunction) -> dict:
    """What a state vector belongs to: a hash of the model description, the DOFs, M0 or
    M1 and the state's size (a state of another structure would be read as garbage)."""
    text = json.dumps(scenario.model.model_dump(mode="json"), sort_keys=True)
    return {"model_hash": hashlib.sha256(text.encode()).hexdigest()[:16],
            "dofs": ",".join(scenario.simulation.dofs), "model": model.name,
            "states": int(step.nx)}


def write_state(path: Path, x: np.ndarray, signature: dict, time_s: float) -> None:
    """A run's final state and its signature as ``.npz`` (a start for another run)."""
    np.savez(path, state=np.asarray(x, float), time_s=float(time_s),
             **{k: np.asarray(v) for k, v in signature.items()})


def _from_file(path: str, signature: dict) -> np.ndarray:
    try:
        data = np.load(path)
        x = np.asarray(data["state"], float)
        theirs = {k: data[k].item() if data[k].ndim == 0 else data[k].tolist()
                  for k in signature}
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(path, KEY, f"not a state file written by hilmpc run ({exc})") \
            from None
    if theirs != signature:
        diff = ", ".join(f"{k} {theirs[k]} (this run: {signature[k]})" for k in signature
                         if theirs[k] != signature[k])
        raise InputError(path, KEY, f"the state is of another structure: {diff}")
    if x.shape != (signature["states"],) or not np.all(np.isfinite(x)):
        raise InputError(path, KEY, "the state vector is malformed or not finite")
    return x


def initial_state(step: StepFunction, op: Operation, kind: str,
                  signature: dict | None = None) -> np.ndarray:
    """The state vector of ``step`` for the initial state ``kind`` (module docstring):
    ``steady_rotation``, ``from_rest`` or the path of a state file (checked against
    ``signature``)."""
    if kind == "steady_rotation":
        return step.x0.copy()
    if kind.endswith(".npz"):
        return _from_file(kind, signature or {})
    if kind != "from_rest":
        raise ValueError(f"unknown initial state {kind!r}")
    model, lin = step.model, step.linear
    nxi = lin.nxi
    q = step.q_rows[:, :nxi] @ step.x0[:nxi]
    angle = np.array([name == "theta" for _, name in model.fe.labels])
    rolled = model.fe.family_mask("rolling")
    q_phys = np.asarray(model.T @ q).ravel()
    q_phys[angle | rolled] = 0.0
    v_phys = -reference_speed(op, "theta") * angle.astype(float)
    x = step.x0.copy()
    x[:nxi] = lin.initial(model.from_physical(q_phys), model.from_physical(v_phys))
    if step.n_roll:  # at rest the pipe lies where the wall pushes it, not rolled
        x[len(x) - step.n_roll:] = 0.0
    return x
