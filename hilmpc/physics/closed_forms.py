"""Closed-form natural frequencies of docs/physics.md (independent of the FE code).

* uniform pipe clamped at the rig with a lumped inertia J_B at the free end:
  beta tan beta = rho J_p L / J_B,  f_n = beta_n c / (2 pi L);
* two uniform sections (L1, J1 over L2, J2), clamped at the rig, free at the bit:
  J2 tan(w L1 / c) tan(w L2 / c) = J1;
* the axial forms are the same with (E, A, mass) for (G, J_p, inertia).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq


def _roots(g, upper: float, count: int, samples: int = 200000) -> list[float]:
    x = np.linspace(1e-9, upper, samples)
    y = g(x)
    out = []
    for i in np.flatnonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0):
        out.append(brentq(g, x[i], x[i + 1], xtol=1e-14, rtol=1e-14))
        if len(out) == count:
            break
    return out


def pipe_with_tip_inertia(length: float, wave_speed: float, line_inertia: float,
                          tip_inertia: float, count: int = 3) -> list[float]:
    """f_n [Hz] for beta tan beta = (line_inertia * L) / tip_inertia.

    line_inertia: rho J_p [kg*m] (torsion) or rho A [kg/m] (axial); tip_inertia: J_B or m_B.
    Written as beta sin beta - ratio cos beta = 0 to avoid the poles of tan.
    """
    ratio = line_inertia * length / tip_inertia
    betas = _roots(lambda b: b * np.sin(b) - ratio * np.cos(b), (count + 1) * math.pi, count)
    return [b * wave_speed / (2 * math.pi * length) for b in betas]


def two_section_clamped_free(l1: float, p1: float, l2: float, p2: float, wave_speed: float,
                             count: int = 3) -> list[float]:
    """f_n [Hz] for p2 tan(w l1 / c) tan(w l2 / c) = p1 (p = J_p or A, one material).

    Written as p2 sin a sin b - p1 cos a cos b = 0 (no poles).
    """
    def g(w):
        a, b = w * l1 / wave_speed, w * l2 / wave_speed
        return p2 * np.sin(a) * np.sin(b) - p1 * np.cos(a) * np.cos(b)

    upper = (count + 2) * math.pi * wave_speed / (l1 + l2)
    return [w / (2 * math.pi) for w in _roots(g, upper, count)]


def clamped_free_uniform(length: float, wave_speed: float, count: int = 3) -> list[float]:
    """f_n = (2n - 1) c / (4 L) [Hz]."""
    return [(2 * n - 1) * wave_speed / (4 * length) for n in range(1, count + 1)]


def pinned_pinned_lateral(length: float, ei: float, mass_per_length: float, tension: float,
                          count: int = 3) -> np.ndarray:
    """f_n [Hz] of a pinned-pinned beam under the axial tension T [N] (docs/physics.md):
    w_n = (n pi / L)^2 sqrt(EI / (rho A)) sqrt(1 + T L^2 / (n^2 pi^2 EI))."""
    n = np.arange(1, count + 1)
    w = (n * math.pi / length) ** 2 * math.sqrt(ei / mass_per_length) * np.sqrt(
        1.0 + tension * length**2 / (n**2 * math.pi**2 * ei))
    return w / (2 * math.pi)


def euler_buckling_load(length: float, ei: float) -> float:
    """P_cr = pi^2 EI / L^2 [N] of a pinned-pinned column."""
    return math.pi**2 * ei / length**2
