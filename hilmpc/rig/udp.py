"""The rig link over UDP: the stand side (here the emulator) of the protocol that the
generated ``hilmpc_rig`` program serves (DIR/README.md, "Rig link").

Datagrams are fixed-layout, little-endian, with a CRC-32 (IEEE, zlib's) over all bytes
before it:

    header (16 B): magic u32 "HMPC" | version u16 = 1 | type u16 | seq u32 | nc u16 |
                   flags/status u16
    measurement (type 1, stand -> rig, 36 + 16 S + 8 L B): header | t_k f64 |
                   t_sample f64 | efforts f64[S] | speeds f64[S] | loads f64[L] | crc u32
    setpoint    (type 2, rig -> stand, 28 + 24 S B): header (status) | t_k f64 |
                   command f64[S] | speed_hat f64[S] | effort_des f64[S] | crc u32
    bye         (type 3, stand -> rig, 20 B): header | crc u32

with S = max(nc, 2) channel slots (68 and 76 B for one or two channels without a rock
load cell) and L the readings of the rock load cell (``sensors.rock_load_cell``: the two
bending moments with the lateral channel, then torque and weight on bit, then the bit
speed with ``sensors.bit_speed_sensor``; else 0). seq is the control tick k
(t_k = k T_c); unused channel slots are zero. The stand sends the measurement of tick k
and waits up to ``timeout_s`` for the setpoint of tick k.
Malformed datagrams (size, magic, version, type, CRC) and setpoints of another tick (late,
duplicated, reordered) are counted and dropped. A period without a valid setpoint holds
the last setpoint; after ``watchdog_s`` without one the stand's watchdog ramps every
effort to zero at its drive's rate limit and stays stopped (latched) for the rest of the
run. By default the stand runs in lock-step with the rig (as fast as both go);
``realtime`` paces each period to the wall clock (late starts counted as overruns).
Faults can be injected on the stand side (seeded): dropped, corrupted and re-sent older
measurements, dropped setpoints.
"""

from __future__ import annotations

import socket
import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC, VERSION = 0x43504D48, 1
MEASUREMENT, SETPOINT, BYE = 1, 2, 3
_HEAD = struct.Struct("<IHHIHH")


def slots(nc: int) -> int:
    """Channel slots of the datagrams: nc, at least two."""
    return max(nc, 2)


def _measurement_struct(nc: int, nl: int) -> struct.Struct:
    return struct.Struct(f"<IHHIHH{2 + 2 * slots(nc) + nl}d")


def _setpoint_struct(nc: int) -> struct.Struct:
    return struct.Struct(f"<IHHIHH{1 + 3 * slots(nc)}d")


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def pack_measurement(seq: int, t_k: float, t_sample: float, efforts, speeds,
                     loads=()) -> bytes:
    nc = len(efforts)
    e, s = np.zeros(slots(nc)), np.zeros(slots(nc))
    e[:nc], s[:nc] = efforts, speeds
    return _with_crc(_measurement_struct(nc, len(loads)).pack(
        MAGIC, VERSION, MEASUREMENT, seq, nc, 0, t_k, t_sample, *e, *s, *loads))


def pack_bye() -> bytes:
    return _with_crc(_HEAD.pack(MAGIC, VERSION, BYE, 0, 0, 0))


def unpack_setpoint(data: bytes, nc: int):
    """(seq, status, command, speed_hat, effort_des) or None if malformed."""
    layout, S = _setpoint_struct(nc), slots(nc)
    if len(data) != layout.size + 4:
        return None
    body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
    if zlib.crc32(body) != crc:
        return None
    magic, version, kind, seq, n, status, t_k, *v = layout.unpack(body)
    if magic != MAGIC or version != VERSION or kind != SETPOINT or n != nc:
        return None
    return (seq, status, np.array(v[0:nc]), np.array(v[S:S + nc]),
            np.array(v[2 * S:2 * S + nc]))


@dataclass
class LinkFaults:
    """Injected on the stand side, each per datagram (probabilities), seeded."""

    drop_measurement: float = 0.0
    corrupt_measurement: float = 0.0
    resend_old_measurement: float = 0.0
    drop_setpoint: float = 0.0
    seed: int = 0


@dataclass
class LinkCounters:
    sent: int = 0
    dropped_measurements: int = 0  # injected
    corrupted_measurements: int = 0  # injected
    resent_old_measurements: int = 0  # injected (the rig must see them as reordered)
    dropped_setpoints: int = 0  # injected
    received_setpoints: int = 0
    malformed_setpoints: int = 0
    late_or_duplicate_setpoints: int = 0
    rejected_setpoints: int = 0  # non-finite or beyond the drive's amplitude limits
    missing_periods: int = 0  # periods that held the last setpoint
    watchdog_periods: int = 0
    overruns: int = 0  # real-time pacing: periods that started late
    rig_status_nonzero: int = 0


class UdpLink:
    """The rig controller seen from the stand, with the step interface of
    :class:`hilmpc.hil.predictive.PredictiveController` (for ``run_hil``)."""

    def __init__(self, scenario, address: tuple[str, int], faults: LinkFaults | None = None,
                 timeout_s: float = 0.02, watchdog_s: float = 0.02, realtime: bool = False):
        from hilmpc.hil.actuator import drive_channels
        from hilmpc.hil.channels import held_loads, interface_dofs, rock_readings
        from hilmpc.hil.cosim import interface_preload

        hil = scenario.hil
        self.Tc = 1.0 / hil.controller_rate
        dofs = interface_dofs(scenario)
        self.nc = len(dofs)
        # the rock load cell's readings, sent along
        self.held, self.rock_signals = held_loads(scenario), rock_readings(scenario)
        channels = drive_channels(hil.stand.actuator, dofs)
        self.rate = np.array([c.rate_limit for c in channels]) * self.Tc
        self.limit = np.array([c.limit for c in channels])
        self.last = interface_preload(scenario).astype(float)
        self.address = address
        self.injected = faults or LinkFaults()
        self.rng = np.random.default_rng(self.injected.seed)
        self.timeout_s, self.watchdog_periods = timeout_s, int(round(watchdog_s / self.Tc))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.counters = LinkCounters()
        self.missing_run = 0
        self.stopped = False
        self.sent: list[bytes] = []
        self.speed_hat = np.full(self.nc, np.nan)
        self.effort_des = np.full(self.nc, np.nan)
        self.realtime, self.t0 = realtime, None

    # --- the step interface used by run_hil
    @property
    def safe_mode(self) -> bool:
        return self.stopped

    @property
    def faults(self) -> int:
        c = self.counters
        return c.malformed_setpoints + c.late_or_duplicate_setpoints + c.missing_periods

    def _readings(self, loads) -> np.ndarray:
        """The load-cell slots of a measurement: ``loads``, or NaN (no reading, which the
        rig rejects and counts) when the caller has none."""
        n = len(self.held) + len(self.rock_signals)
        return np.full(n, np.nan) if loads is None else np.atleast_1d(loads)

    def step(self, t_k: float, t_sample: float, efforts, speeds, loads=None):
        if self.stopped:  # latched: the actuator ramps down and stays stopped
            self._ramp()
            return self.last.copy(), self.speed_hat.copy(), self.effort_des.copy()
        k = int(round(t_k / self.Tc))
        if self.realtime:  # period k starts at t0 + k Tc on the wall clock
            now = time.monotonic()
            if self.t0 is None:
                self.t0 = now - k * self.Tc
            wait = self.t0 + k * self.Tc - now
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.1 * self.Tc:
                self.counters.overruns += 1
        self._send(pack_measurement(k, t_k, t_sample, np.atleast_1d(efforts),
                                    np.atleast_1d(speeds),
                                    self._readings(loads)))
        got = self._receive(k)
        if got is not None and self.rng.random() < self.injected.drop_setpoint:
            self.counters.dropped_setpoints += 1
            got = None
        if got is not None and not (np.all(np.isfinite(got[2])) and
                                    np.all(np.abs(got[2]) <= self.limit)):
            self.counters.rejected_setpoints += 1  # the drive takes nothing it cannot do
            got = None
        if got is not None:
            _, status, cmd, self.speed_hat, self.effort_des = got
            self.counters.rig_status_nonzero += int(status != 0)
            self.last, self.missing_run = cmd, 0
        else:
            self.counters.missing_periods += 1
            self.missing_run += 1
            if self.missing_run > self.watchdog_periods:
                self.stopped = True
                self._ramp()
        return self.last.copy(), self.speed_hat.copy(), self.effort_des.copy()

    def close(self, bye: bool = True) -> None:
        if bye:
            self.sock.sendto(pack_bye(), self.address)
        self.sock.close()

    # --- internals
    def _ramp(self) -> None:
        self.counters.watchdog_periods += 1
        self.last = np.sign(self.last) * np.maximum(np.abs(self.last) - self.rate, 0.0)

    def _send(self, pkt: bytes) -> None:
        f, c = self.injected, self.counters
        if self.sent and self.rng.random() < f.resend_old_measurement:
            old = self.sent[int(self.rng.integers(max(0, len(self.sent) - 5), len(self.sent)))]
            self.sock.sendto(old, self.address)
            c.resent_old_measurements += 1
        self.sent = (self.sent + [pkt])[-8:]
        if self.rng.random() < f.drop_measurement:
            c.dropped_measurements += 1
            return
        if self.rng.random() < f.corrupt_measurement:
            b = bytearray(pkt)
            b[int(self.rng.integers(0, len(b)))] ^= 0xFF
            pkt = bytes(b)
            c.corrupted_measurements += 1
        self.sock.sendto(pkt, self.address)
        c.sent += 1

    def _receive(self, k: int):
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(512)
            except TimeoutError:
                return None
            got = unpack_setpoint(data, self.nc)
            if got is None:
                self.counters.malformed_setpoints += 1
                continue
            if got[0] != k:
                self.counters.late_or_duplicate_setpoints += 1
                continue
            self.counters.received_setpoints += 1
            return got
