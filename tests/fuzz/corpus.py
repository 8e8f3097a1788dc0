"""The fuzz corpus of ``fuzz_rig.c``: the reproducers of, as record sequences.

``python -m tests.fuzz.corpus DIR NC NL TC`` writes them (NC channels, NL load-cell
readings, control period TC [s]: the generated project's ``HILMPC_NC``, ``HILMPC_NL`` and
``Tc``). Records (see fuzz_rig.c): 1 measurement, 2 hello, 3 bye, 4 silence, 5 clock.
The random mix is seeded.
"""

from __future__ import annotations

import math
import struct
import sys
from pathlib import Path

import numpy as np

TOKEN = 0x5EED
NAN, INF = math.nan, math.inf


def hello(token: int = TOKEN) -> bytes:
    return struct.pack("<BI", 2, token)


def bye() -> bytes:
    return b"\x03"


def silence() -> bytes:
    return b"\x04"


def clock(seconds: float) -> bytes:
    """Advance the rig's monotonic clock by about ``seconds`` (us x 2^shift)."""
    shift = 0
    us = seconds * 1e6
    while us > 65535 and shift < 23:
        us /= 2
        shift += 1
    return struct.pack("<BHB", 5, int(min(us, 65535)), shift)


class Stand:
    """Measurement records of a stand at rest-to-drilling values, tick by tick."""

    def __init__(self, nc: int, nl: int, tc: float) -> None:
        self.nc, self.nl, self.tc = nc, nl, tc

    def measure(self, seq: int, t_k: float | None = None, t_sample: float | None = None,
                effort: float = 0.0, speed: float = 2 * math.pi,
                loads: list[float] | None = None) -> bytes:
        t_k = seq * self.tc if t_k is None else t_k
        t_sample = t_k - 0.01 if t_sample is None else t_sample
        channels = [effort, speed] + [0.0, 0.0] * (self.nc - 1)
        loads = loads if loads is not None else ([6680.0, 1e5] + [0.0] * self.nl)[:self.nl]
        return struct.pack(f"<BIdd{2 * self.nc + self.nl}d", 1, seq & 0xFFFFFFFF, t_k,
                           t_sample, *channels, *loads) + clock(self.tc)

    def run(self, seqs) -> bytes:
        return b"".join(self.measure(k) for k in seqs)


def reproducers(nc: int, nl: int, tc: float) -> dict[str, bytes]:
    """Each hostile case (hilmpc.rig.hostile) as one input (a session opened first)."""
    s = Stand(nc, nl, tc)
    start = hello() + s.run(range(20))
    rng = np.random.default_rng(2026)
    cases = {
        "nominal": start + s.run(range(20, 60)) + bye(),
        "seq_ffffffff": start + s.measure(0xFFFFFFFF) + s.run(range(20, 40)),
        "gap_1000": start + s.measure(1020) + s.run(range(1021, 1030)),
        "gap_3000": start + s.measure(3020) + s.run(range(3021, 3030)),
        "t_k_nan_inf_huge": start + s.measure(20, t_k=NAN) + s.measure(21, t_k=INF)
        + s.measure(22, t_k=1e300) + s.measure(23, t_k=-INF) + s.run(range(24, 40)),
        "t_k_far_ahead": start + s.measure(20, t_k=1e7) + s.run(range(21, 40)),
        "t_sample_ahead_and_nan": start + s.measure(20, t_sample=1000.0)
        + s.measure(21, t_sample=NAN) + s.measure(22, t_sample=-1e300) + s.run(range(23, 40)),
        "frozen_sample_150": start + b"".join(s.measure(k, t_sample=19 * tc - 0.01)
                                              for k in range(20, 170)) + s.run(range(170, 180)),
        "alternating_garbage": start + b"".join(
            s.measure(k) if k % 2 else s.measure(k, effort=NAN, speed=1e300, loads=[NAN] * nl)
            for k in range(20, 120)),
        "negative_decreasing_frozen": start + s.measure(20, t_k=-5.0, t_sample=-6.0)
        + b"".join(s.measure(k, t_k=(40 - k) * tc) for k in range(21, 40))
        + b"".join(s.measure(k, t_k=0.05, t_sample=0.04) for k in range(40, 60)),
        "jump_30s": start + b"".join(s.measure(k, t_k=30.0 + k * tc) for k in range(20, 60)),
        "jump_100s": start + clock(100.0)
        + b"".join(s.measure(k + 100_000, t_k=100.0 + k * tc) for k in range(20, 60)),
        "random_30_percent_bad": start + b"".join(
            s.measure(k, t_k=[NAN, 1e300, -1.0, k * tc + 5.0][int(rng.integers(4))])
            if rng.random() < 0.3 else s.measure(k) for k in range(20, 400)),
        "third_process_and_restart": start + hello(0xBAD) + s.run(range(20, 30))
        + clock(0.1) + hello(0xBEEF) + s.run(range(0, 10)) + hello() + bye(),
        "silences": start + silence() + silence() + clock(5.0) + s.run(range(20, 40)),
    }
    return cases


def write_corpus(directory: Path, nc: int, nl: int, tc: float) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in reproducers(nc, nl, tc).items():
        path = directory / f"{name}.bin"
        path.write_bytes(data)
        paths.append(path)
    return paths


if __name__ == "__main__":
    out, nc, nl, tc = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    for p in write_corpus(out, nc, nl, tc):
        print(p)
