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
the axial and lateral state stays the static one (hanging, the WOB on). The same
scenario can settle on different stick-slip cycles from the two starts (issue [H] 1).
"""

from __future__ import annotations

import numpy as np

from hilmpc.config.schema import Operation
from hilmpc.sim.loads import reference_speed
from hilmpc.sim.newmark import StepFunction


def initial_state(step: StepFunction, op: Operation, kind: str) -> np.ndarray:
    """The state vector of ``step`` for the initial state ``kind`` (module docstring)."""
    if kind == "steady_rotation":
        return step.x0.copy()
    if kind != "from_rest":
        raise ValueError(f"unknown initial state {kind!r}")
    model, lin = step.model, step.linear
    nxi = lin.nxi
    q = step.q_rows[:, :nxi] @ step.x0[:nxi]
    angle = np.array([name == "theta" for _, name in model.fe.labels])
    q_phys = np.asarray(model.T @ q).ravel()
    q_phys[angle] = 0.0
    v_phys = -reference_speed(op, "theta") * angle.astype(float)
    x = step.x0.copy()
    x[:nxi] = lin.initial(model.from_physical(q_phys), model.from_physical(v_phys))
    return x
