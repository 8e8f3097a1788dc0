"""The controller interface of the HIL loop: what :func:`hilmpc.hil.cosim.run_hil` (and
the recorder, the benchmarks, the rig link) ask of a controller.

The implementations: the loop's predictive controller (:class:`hilmpc.controller.predictive.
PredictiveController`, the generated C step compiled once per model), a built project's
library through ctypes (:class:`hilmpc.controller.sil.CController`, which the first is), the
FMU (:mod:`hilmpc.controller.fmu`), the recorder around any of them
(:class:`hilmpc.controller.sil.Recorder`) and the UDP link to a rig controller
(:class:`hilmpc.rig.udp.UdpLink`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class StandController(Protocol):
    """One control period per :meth:`step`; the rock load cell's readings it takes
    (``held`` bit loads, then ``rock_signals``); its fault count and latched safe mode;
    the bit-rock law it identified, when it identifies one."""

    held: tuple[str, ...]
    rock_signals: tuple[str, ...]

    @property
    def faults(self) -> int:
        """Faults counted so far (rejected inputs, failed solves, held results)."""

    @property
    def safe_mode(self) -> bool:
        """True once the controller has left the loop (commands ramping to zero)."""

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        """The identified bit-rock law (mu_s, mu_c, decay) and the breakaways seen so far;
        None without identification (or where it cannot be read, as over the rig link)."""

    def step(self, t_k: float, t_sample: float, efforts, speeds, loads=None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At t_k [s], with the measurements sampled at t_sample [s] (coupling efforts
        [N*m, N] and top speeds [rad/s, m/s] per channel, the load cell's readings):
        (commands, predicted cut speeds, desired interface efforts)."""
