"""The compiled controller in Python: ctypes over ``libhilmpc.so`` of a generated
project, a :class:`hilmpc.stand.interface.StandController`, so that the emulator runs it in
the loop (the loop's own controller, :class:`hilmpc.controller.predictive.PredictiveController`,
is one); its run-time parameters set from Python (:mod:`hilmpc.controller.params`), so that
one compiled library serves every tuning of its model; and a recorder of a controller's
inputs and outputs for replay (equivalence, benchmarks), itself a controller."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from hilmpc.controller.params import TYPE_CODES, flat_parameters

_D = ctypes.POINTER(ctypes.c_double)
# the numpy type of each HILMPC_PARAM_* code (hilmpc.h)
_DTYPES = {TYPE_CODES["double"]: np.float64, TYPE_CODES["int"]: np.intc,
           TYPE_CODES["int64"]: np.int64, TYPE_CODES["uint64"]: np.uint64}


class _Field(ctypes.Structure):
    """An entry of ``hilmpc_param_fields`` (``hilmpc_param_field`` in hilmpc.h)."""

    _fields_ = [("name", ctypes.c_char_p), ("offset", ctypes.c_size_t),
                ("count", ctypes.c_size_t), ("type", ctypes.c_int)]


def parameter_fields(lib: ctypes.CDLL) -> dict[str, tuple[int, int, int]]:
    """{field: (byte offset, element count, HILMPC_PARAM_* type)} of a compiled
    controller's ``hilmpc_params``, read from its table (NULL-terminated)."""
    first = _Field.in_dll(lib, "hilmpc_param_fields")
    table = ctypes.cast(ctypes.addressof(first), ctypes.POINTER(_Field))
    out, i = {}, 0
    while table[i].name is not None:
        f = table[i]
        out[f.name.decode()] = (int(f.offset), int(f.count), int(f.type))
        i += 1
    return out


def parameter_block(lib: ctypes.CDLL, params: dict) -> ctypes.Array:
    """A ``hilmpc_params`` of ``lib`` holding ``params`` (the keys of
    :func:`hilmpc.controller.functions.default_parameters` and ``model_hash``): every field of
    the library's table must be given, with the element count and type it has there (a
    parameter set made for another model is refused here, by its shape, or by
    ``hilmpc_init``, by its ``model_hash``)."""
    lib.hilmpc_params_size.restype = ctypes.c_size_t
    block = ctypes.create_string_buffer(int(lib.hilmpc_params_size()))
    raw = np.frombuffer(block, dtype=np.uint8)
    fields = parameter_fields(lib)
    given = flat_parameters(params)
    missing = sorted(set(fields) - {name for name, _, _ in given})
    if missing:
        raise ValueError(f"parameters missing for the compiled controller: {missing}")
    for name, ctype, values in given:
        if name not in fields:
            raise ValueError(f"the compiled controller has no parameter {name!r}")
        offset, count, code = fields[name]
        if code != TYPE_CODES[ctype] or count != values.size:
            raise ValueError(f"parameter {name!r}: {values.size} values of {ctype}, the "
                             f"compiled controller has {count} of type {code}")
        dtype = np.dtype(_DTYPES[code])
        raw[offset:offset + count * dtype.itemsize] = \
            np.ascontiguousarray(values, dtype=dtype).view(np.uint8)
    return block


class CController:
    """The generated controller: ``library`` is its ``libhilmpc.so`` or a built project
    holding one. Initialised with the library's default parameters, or with ``params``
    (:func:`parameter_block`; :func:`hilmpc.controller.compiled.controller_library` gives
    both for a scenario)."""

    def __init__(self, library: Path, nc: int, held: tuple[str, ...] = (),
                 rock_signals: tuple[str, ...] = (), params: dict | None = None):
        library = Path(library)
        if library.is_dir():
            library = library / "libhilmpc.so"
        self.library = library
        self.lib = ctypes.CDLL(str(library))
        self.lib.hilmpc_controller_size.restype = ctypes.c_size_t
        self.lib.hilmpc_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                         _D, _D, _D, _D, _D]
        self.lib.hilmpc_set_loads.argtypes = [ctypes.c_void_p, _D]
        self.lib.hilmpc_faults.restype = ctypes.c_int64
        self.lib.hilmpc_qp_calls.restype = ctypes.c_int64
        self.lib.hilmpc_identified.restype = ctypes.c_int64
        self.lib.hilmpc_identified.argtypes = [ctypes.c_void_p, _D]
        self.lib.hilmpc_estimate.restype = ctypes.c_int64
        self.lib.hilmpc_estimate.argtypes = [ctypes.c_void_p, _D]
        self.lib.hilmpc_corrections.restype = ctypes.c_int64
        self.lib.hilmpc_mpc.argtypes = [ctypes.c_void_p, _D, _D, _D]
        self.lib.hilmpc_window_qp.argtypes = [ctypes.c_void_p, _D, _D]
        self.mem = ctypes.create_string_buffer(int(self.lib.hilmpc_controller_size()))
        self._params = None if params is None else parameter_block(self.lib, params)
        offset = parameter_fields(self.lib)["model_hash"][0]
        source = self._params if self._params is not None else \
            (ctypes.c_char * (offset + 8)).in_dll(self.lib, "hilmpc_default_params")
        self.model_hash = int(np.frombuffer(source, np.uint64, 1, offset)[0])
        code = self.lib.hilmpc_init(self.mem, self._params)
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
        if loads is not None:
            loads = np.atleast_1d(np.asarray(loads, float))
            if loads.size != len(self.held) + len(self.rock_signals):
                raise ValueError(f"the rock load cell gives {len(self.held)} held loads "
                                 f"{self.held} and {len(self.rock_signals)} readings "
                                 f"{self.rock_signals}, not {loads.size} values")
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

    @property
    def qp_calls(self) -> int:
        """The MPC QPs solved so far (steps in which a limit bound)."""
        return int(self.lib.hilmpc_qp_calls(self.mem))

    @property
    def corrections(self) -> int:
        """The samples that corrected the estimate so far."""
        return int(self.lib.hilmpc_corrections(self.mem))

    def estimate(self, nx: int) -> tuple[np.ndarray, int]:
        """(the observer's estimate of ``nx`` states, its period j on the sample grid)."""
        x = np.zeros(nx)
        j = int(self.lib.hilmpc_estimate(self.mem, x.ctypes.data_as(_D)))
        return x, j

    def mpc(self, error: np.ndarray, T_prev: np.ndarray) -> tuple[np.ndarray, int]:
        """O2 alone (``hilmpc_mpc``): (the first commands for the free-response error
        after the commands ``T_prev``, the status: 0 or HILMPC_QP_FALLBACK)."""
        e = np.ascontiguousarray(error, float)
        prev = np.ascontiguousarray(T_prev, float)
        cmd = np.zeros(self.nc)
        status = int(self.lib.hilmpc_mpc(self.mem, e.ctypes.data_as(_D),
                                         prev.ctypes.data_as(_D), cmd.ctypes.data_as(_D)))
        return cmd, status

    def window_qp(self, z0: np.ndarray) -> tuple[np.ndarray, int]:
        """The MHE's bounded window QP alone (``hilmpc_window_qp``): (z, the status: 0,
        -1 not solved and z0 clipped, -2 without the MHE)."""
        z0 = np.ascontiguousarray(z0, float)
        z = np.zeros_like(z0)
        status = int(self.lib.hilmpc_window_qp(self.mem, z0.ctypes.data_as(_D),
                                               z.ctypes.data_as(_D)))
        return z, status

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        law = np.zeros(3)
        breakaways = int(self.lib.hilmpc_identified(self.mem, law.ctypes.data_as(_D)))
        return None if breakaways < 0 else (law, breakaways)


def c_controller_factory(project: Path):
    """A ``run_hil`` controller factory that runs the compiled controller."""
    def factory(scenario, software_step, emulator):
        from hilmpc.stand.channels import held_loads, interface_dofs, rock_readings

        return CController(project, len(interface_dofs(scenario)), held_loads(scenario),
                           rock_readings(scenario))
    return factory


