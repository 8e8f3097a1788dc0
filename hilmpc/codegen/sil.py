"""The compiled controller in Python: ctypes over ``libhilmpc.so`` of a generated project,
a :class:`hilmpc.hil.interface.StandController` like the Python controller, so that the
emulator runs it in the loop (software in the loop); and a recorder of a controller's
inputs and outputs for replay (equivalence, benchmarks), itself a controller."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

_D = ctypes.POINTER(ctypes.c_double)


class CController:
    """The generated controller of ``project`` (built: ``libhilmpc.so`` present)."""

    def __init__(self, project: Path, nc: int, held: tuple[str, ...] = (),
                 rock_signals: tuple[str, ...] = ()):
        self.lib = ctypes.CDLL(str(Path(project) / "libhilmpc.so"))
        self.lib.hilmpc_controller_size.restype = ctypes.c_size_t
        self.lib.hilmpc_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                         _D, _D, _D, _D, _D]
        self.lib.hilmpc_set_loads.argtypes = [ctypes.c_void_p, _D]
        self.lib.hilmpc_faults.restype = ctypes.c_int64
        self.lib.hilmpc_qp_calls.restype = ctypes.c_int64
        self.lib.hilmpc_identified.restype = ctypes.c_int64
        self.lib.hilmpc_identified.argtypes = [ctypes.c_void_p, _D]
        self.mem = ctypes.create_string_buffer(int(self.lib.hilmpc_controller_size()))
        code = self.lib.hilmpc_init(self.mem, None)
        if code != 0:
            self.lib.hilmpc_strerror.restype = ctypes.c_char_p
            raise RuntimeError(f"hilmpc_init failed ({code}): "
                               f"{self.lib.hilmpc_strerror(code).decode()}")
        # the rock load cell's readings: bit loads held in the model, law readings
        self.nc, self.held, self.rock_signals = nc, held, rock_signals
        self._buf = [np.zeros(nc) for _ in range(5)]
        self._loads = np.zeros(max(len(held) + len(rock_signals), 1))
        self.status: list[int] = []

    def reset(self) -> None:
        self.lib.hilmpc_reset(self.mem)

    def step(self, t_k: float, t_sample: float, efforts, speeds, loads=None):
        e, s, cmd, sh, des = self._buf
        if (self.held or self.rock_signals) and loads is not None:
            self._loads[:] = loads
            self.lib.hilmpc_set_loads(self.mem, self._loads.ctypes.data_as(_D))
        e[:] = np.atleast_1d(efforts)
        s[:] = np.atleast_1d(speeds)
        ptr = [a.ctypes.data_as(_D) for a in (e, s, cmd, sh, des)]
        self.status.append(int(self.lib.hilmpc_step(self.mem, t_k, t_sample, *ptr)))
        return cmd.copy(), sh.copy(), des.copy()

    @property
    def faults(self) -> int:
        return int(self.lib.hilmpc_faults(self.mem))

    @property
    def safe_mode(self) -> bool:
        return bool(self.lib.hilmpc_in_safe_mode(self.mem))

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        law = np.zeros(3)
        breakaways = int(self.lib.hilmpc_identified(self.mem, law.ctypes.data_as(_D)))
        return None if breakaways < 0 else (law, breakaways)


def c_controller_factory(project: Path):
    """A ``run_hil`` controller factory that runs the compiled controller."""
    def factory(scenario, software_step, emulator):
        from hilmpc.hil.channels import held_loads, interface_dofs, rock_readings

        return CController(project, len(interface_dofs(scenario)), held_loads(scenario),
                           rock_readings(scenario))
    return factory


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
    """Run the scenario with the (Python, or the given) controller under a recorder:
    (HilResult, Recorder)."""
    from hilmpc.hil.cosim import run_hil
    from hilmpc.hil.predictive import PredictiveController

    box = {}

    def factory(sc, sw, emu):
        box["r"] = Recorder((controller_factory or PredictiveController)(sc, sw, emu))
        return box["r"]

    result = run_hil(scenario, controller_factory=factory)
    return result, box["r"]
