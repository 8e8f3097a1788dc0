"""Recording a HIL run: every controller step's inputs and outputs, for replaying the
same steps through the generated C (``hilmpc_replay``) and for the bench."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hilmpc.controller.predictive import PredictiveController
from hilmpc.hil.cosim import run_hil


class Recorder:
    """Wraps a controller; keeps each step's inputs (t_k, t_sample, efforts, speeds[,
    loads]) and outputs (commands, predicted speeds, desired efforts)."""

    def __init__(self, inner):
        self.inner = inner
        self.held, self.rock_signals = inner.held, inner.rock_signals
        self.inputs: list[np.ndarray] = []
        self.outputs: list[np.ndarray] = []

    def step(self, t_k, t_sample, efforts, speeds, loads=None):
        out = self.inner.step(t_k, t_sample, efforts, speeds, loads)
        self.inputs.append(np.concatenate([[t_k, t_sample], np.atleast_1d(efforts),
                                           np.atleast_1d(speeds),
                                           [] if loads is None else np.atleast_1d(loads)]))
        self.outputs.append(np.concatenate([np.atleast_1d(v) for v in out]))
        return out

    @property
    def faults(self) -> int:
        return self.inner.faults

    @property
    def safe_mode(self) -> bool:
        return self.inner.safe_mode

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        return self.inner.identified_law()

    def write_inputs(self, path: Path) -> None:
        np.savetxt(path, np.array(self.inputs), fmt="%.17g")


def record(scenario, controller_factory=None):
    """Run the scenario with the loop's controller (or the given one's) under a recorder:
    (HilResult, Recorder)."""
    box = {}

    def factory(sc, sw, emu):
        box["r"] = Recorder((controller_factory or PredictiveController)(sc, sw, emu))
        return box["r"]

    result = run_hil(scenario, controller_factory=factory)
    return result, box["r"]
