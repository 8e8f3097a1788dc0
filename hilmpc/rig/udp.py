"""The rig link over UDP: the stand side (here the emulator) of the protocol that the
generated ``hilmpc_rig`` program serves (DIR/README.md, "Rig link").

Datagrams are fixed-layout, little-endian, with a CRC-32 (IEEE, zlib's) over all bytes
before it:

    header (20 B): magic u32 "HMPC" | version u16 = 2 | type u16 | seq u32 | nc u16 |
                   flags/status u16 | session u32
    measurement (type 1, stand -> rig, 40 + 16 S + 8 L B): header | t_k f64 |
                   t_sample f64 | efforts f64[S] | speeds f64[S] | loads f64[L] | crc u32
    setpoint    (type 2, rig -> stand, 32 + 24 S B): header (status) | t_k f64 |
                   command f64[S] | speed_hat f64[S] | effort_des f64[S] | crc u32
    bye         (type 3, stand -> rig, 24 B): header | crc u32
    hello       (type 4, stand -> rig, 24 B): header (session = the stand's token) | crc
    welcome     (type 5, rig -> stand, 24 B): header (session echoed; flags 0 accepted,
                   1 busy: the rig serves another stand) | crc u32

with S = max(nc, 2) channel slots and L the readings of the rock load cell
(``sensors.rock_load_cell``: the two bending moments with the lateral channel, then
torque and weight on bit, then the bit speed with ``sensors.bit_speed_sensor``; else 0).
seq is the control tick k (t_k = k T_c); unused channel slots are zero.

A session: the stand opens it with a hello carrying a random non-zero 32-bit token
(:meth:`UdpLink.connect`); the rig takes it if it has none, or if its session has been
silent longer than its watchdog (the stand is gone: a restarted stand takes over), and
answers welcome, else busy. After a period without a setpoint the stand says hello again
with its token before each measurement: a live rig answers welcome and goes on, a
restarted rig (which knows no session and drops the measurements as foreign) takes the
session with its controller afresh, and the loop is back in lock-step at the next
period (that controller knows no history of the run: blind, it is in safe mode and ramps
the drive down). From then on it answers only datagrams from that address with
that token: a third process can neither steer nor end the loop (its datagrams are
counted as foreign). A new session starts the controller afresh. (The token is drawn
from the operating system's random source: it changes no result.)

The stand sends the measurement of tick k and waits up to ``timeout_s`` for the setpoint
of tick k. Malformed datagrams (size, magic, version, type, CRC), setpoints of another
tick (late, duplicated, reordered) or session are counted and dropped, as are setpoints
beyond the drive's amplitude limits. A period without a valid setpoint holds the last
setpoint; after ``watchdog_s`` without one the stand's watchdog ramps every effort to zero
at its drive's rate limit and stays stopped (latched) for the rest of the run. By
default the stand runs in lock-step with the rig (as fast as both go); ``realtime`` paces
each period to the wall clock (late starts counted as overruns). Faults can be injected
on the stand side (seeded): dropped, corrupted and re-sent older measurements, dropped
setpoints.
"""

from __future__ import annotations

import secrets
import socket
import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC, VERSION = 0x43504D48, 2
MEASUREMENT, SETPOINT, BYE, HELLO, WELCOME = 1, 2, 3, 4, 5
ACCEPTED, BUSY = 0, 1  # the flags of a welcome
_HEAD = struct.Struct("<IHHIHHI")


def slots(nc: int) -> int:
    """Channel slots of the datagrams: nc, at least two."""
    return max(nc, 2)


def _measurement_struct(nc: int, nl: int) -> struct.Struct:
    return struct.Struct(f"<IHHIHHI{2 + 2 * slots(nc) + nl}d")


def _setpoint_struct(nc: int) -> struct.Struct:
    return struct.Struct(f"<IHHIHHI{1 + 3 * slots(nc)}d")


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def pack_measurement(seq: int, t_k: float, t_sample: float, efforts, speeds,
                     loads=(), session: int = 0) -> bytes:
    nc = len(efforts)
    e, s = np.zeros(slots(nc)), np.zeros(slots(nc))
    e[:nc], s[:nc] = efforts, speeds
    return _with_crc(_measurement_struct(nc, len(loads)).pack(
        MAGIC, VERSION, MEASUREMENT, seq, nc, 0, session, t_k, t_sample, *e, *s, *loads))


def pack_bye(session: int = 0) -> bytes:
    return _with_crc(_HEAD.pack(MAGIC, VERSION, BYE, 0, 0, 0, session))


def pack_hello(session: int) -> bytes:
    return _with_crc(_HEAD.pack(MAGIC, VERSION, HELLO, 0, 0, 0, session))


def _checked(data: bytes, size: int) -> bytes | None:
    """The body of a datagram of ``size`` bytes (with its CRC) or None."""
    if len(data) != size + 4:
        return None
    body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
    return body if zlib.crc32(body) == crc else None


def unpack_welcome(data: bytes) -> tuple[int, int] | None:
    """(session, flags) of a welcome, or None if it is not one."""
    body = _checked(data, _HEAD.size)
    if body is None:
        return None
    magic, version, kind, _, _, flags, session = _HEAD.unpack(body)
    if magic != MAGIC or version != VERSION or kind != WELCOME:
        return None
    return session, flags


def unpack_setpoint(data: bytes, nc: int, session: int | None = None):
    """(seq, status, command, speed_hat, effort_des) or None if malformed (or of another
    session than ``session``, when given)."""
    layout, S = _setpoint_struct(nc), slots(nc)
    body = _checked(data, layout.size)
    if body is None:
        return None
    magic, version, kind, seq, n, status, token, t_k, *v = layout.unpack(body)
    if magic != MAGIC or version != VERSION or kind != SETPOINT or n != nc or \
            (session is not None and token != session):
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
    busy_answers: int = 0  # welcomes saying the rig serves another stand
    hellos_resent: int = 0  # a hello of the open session after a period without setpoint
    welcomes: int = 0  # their answers (a restarted rig takes the session afresh)


class UdpLink:
    """The rig controller seen from the stand, a :class:`hilmpc.stand.interface.
    StandController` (for ``run_hil``)."""

    def __init__(self, scenario, address: tuple[str, int], faults: LinkFaults | None = None,
                 timeout_s: float = 0.02, watchdog_s: float = 0.02, realtime: bool = False):
        from hilmpc.stand.actuator import drive_channels
        from hilmpc.stand.channels import held_loads, interface_dofs, rock_readings
        from hilmpc.stand.emulator import interface_preload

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
        self.session: int | None = None  # the token of an open session (connect)
        self._token = secrets.randbits(32) | 1

    def connect(self, timeout_s: float = 2.0) -> bool:
        """Open the session: a hello every 50 ms until the rig welcomes it or
        ``timeout_s`` passes (a busy rig may free itself: its session goes silent).
        True if open; False if no rig answered; raises RunFailure if the rig stayed busy
        with another stand."""
        from hilmpc.errors import RunFailure

        end = time.monotonic() + timeout_s
        busy = False
        while time.monotonic() < end:
            self.sock.sendto(pack_hello(self._token), self.address)
            resend = min(end, time.monotonic() + 0.05)
            while (left := resend - time.monotonic()) > 0:
                self.sock.settimeout(left)
                try:
                    got = unpack_welcome(self.sock.recv(512))
                except (TimeoutError, ConnectionRefusedError):
                    break
                if got is None or got[0] != self._token:
                    continue
                if got[1] == ACCEPTED:
                    self.session = self._token
                    return True
                busy = True
                self.counters.busy_answers += 1
                break
            time.sleep(max(0.0, resend - time.monotonic()))
        if busy:
            raise RunFailure(f"the rig controller at {self.address[0]}:{self.address[1]} "
                             "serves another stand (its session did not go silent)")
        return False

    # --- the step interface used by run_hil
    @property
    def safe_mode(self) -> bool:
        return self.stopped

    @property
    def faults(self) -> int:
        c = self.counters
        return c.malformed_setpoints + c.late_or_duplicate_setpoints + c.missing_periods

    def identified_law(self) -> None:
        """The rig's identified law is not sent over the link: None."""
        return None

    def _readings(self, loads) -> np.ndarray:
        """The load-cell slots of a measurement: ``loads``, or NaN (no reading, which the
        rig rejects and counts) when the caller has none."""
        n = len(self.held) + len(self.rock_signals)
        return np.full(n, np.nan) if loads is None else np.atleast_1d(loads)

    def step(self, t_k: float, t_sample: float, efforts, speeds, loads=None):
        if self.stopped:  # latched: the actuator ramps down and stays stopped
            self._ramp()
            return self.last.copy(), self.speed_hat.copy(), self.effort_des.copy()
        if self.session is None and self.counters.sent == 0:
            self.connect(timeout_s=self.timeout_s)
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
        if self.session is not None and self.missing_run >= 1:
            # no setpoint last period: a restarted rig knows no session and drops the
            # measurements as foreign; a hello of this session makes it take it (a live
            # rig answers it without starting its controller afresh)
            self.sock.sendto(pack_hello(self.session), self.address)
            self.counters.hellos_resent += 1
        self._send(pack_measurement(k, t_k, t_sample, np.atleast_1d(efforts),
                                    np.atleast_1d(speeds), self._readings(loads),
                                    session=self.session or 0))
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
            self.sock.sendto(pack_bye(self.session or 0), self.address)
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
            except (TimeoutError, ConnectionRefusedError):
                return None
            welcome = unpack_welcome(data)
            if welcome is not None and welcome[0] == self.session:
                if welcome[1] == ACCEPTED:
                    self.counters.welcomes += 1
                else:
                    self.counters.busy_answers += 1
                continue
            got = unpack_setpoint(data, self.nc, self.session or 0)
            if got is None:
                self.counters.malformed_setpoints += 1
                continue
            if got[0] != k:
                self.counters.late_or_duplicate_setpoints += 1
                continue
            self.counters.received_setpoints += 1
            return got
