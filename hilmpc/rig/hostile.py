"""Hostile timing and input for the rig path: variants of a recorded run's
controller inputs that a real stand can produce (an outage, a clock that jumps, runs
backwards or stops, lost and garbage samples, non-finite clocks), shared by the tests
(:mod:`tests.test_adversarial`: safe on the Python and the C controller alike) and the
benchmark of the step's time under them (``benchmarks/bench_hostile.py``)."""

from __future__ import annotations

import numpy as np

CASES = ("outage_1000", "jump_30s", "jump_100s", "random_mix_30", "alternating_garbage",
         "decreasing_negative", "frozen_samples", "non_finite_clock")


def hostile_inputs(rows: np.ndarray, Tc: float) -> dict[str, np.ndarray]:
    """Hostile variants of recorded controller inputs ``rows`` (the replay format:
    t_k [s], t_sample [s], the measurements), one per name of :data:`CASES`; the control
    period Tc [s]. Seeded: the same variants every time."""
    rng = np.random.default_rng(7)
    out = {}
    r = rows.copy()  # an outage: 1000 periods of lost samples (NaN, as the rig passes them)
    extra = np.tile(r[-1], (1000, 1))
    extra[:, 0] = r[-1, 0] + Tc * np.arange(1, 1001)
    extra[:, 1:] = np.nan
    out["outage_1000"] = np.vstack([r, extra])
    for jump in (30.0, 100.0):  # the clock and the samples jump ahead mid-run
        r = rows.copy()
        r[700:, :2] += jump
        out[f"jump_{jump:g}s"] = r
    r = rows.copy()  # a random 30 % mix of bad input
    bad = rng.random(len(r)) < 0.3
    kinds = rng.integers(0, 5, len(r))
    for i in np.flatnonzero(bad):
        if kinds[i] == 0:
            r[i, 2:] = np.nan
        elif kinds[i] == 1:
            r[i, 1] = np.nan
        elif kinds[i] == 2:
            r[i, 1] = r[i, 0] + 1000.0  # a sample from the future
        elif kinds[i] == 3:
            r[i, 0] = r[i - 1, 0] if i else -1.0  # a clock that does not advance
        else:
            r[i, 2:] *= 1e6  # garbage values
    out["random_mix_30"] = r
    r = rows.copy()  # alternating garbage
    r[1::2, 2:] = 1e12
    out["alternating_garbage"] = r
    r = rows.copy()  # the clock runs backwards, then is negative
    r[600:700, 0] = r[600, 0] - Tc * np.arange(100)
    r[700:720, 0] = -5.0
    out["decreasing_negative"] = r
    r = rows.copy()  # the samples freeze (the same sample again and again)
    r[500:, 1:] = r[500, 1:]
    out["frozen_samples"] = r
    r = rows.copy()  # non-finite and absurd clocks
    r[300, 0], r[301, 0], r[302, 0], r[303, 0] = np.nan, np.inf, -np.inf, 1e300
    r[400, 1] = 1e7
    out["non_finite_clock"] = r
    return out
