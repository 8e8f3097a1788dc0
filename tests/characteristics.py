"""An independent solution of the undamped torsional string with stick-slip at the bit:
the method of characteristics on the wave equation, exact in space and time.

Per section, rho I_p w_t = tau_x and tau_t = G I_p w_x (w the angular speed, tau = G I_p
theta_x the internal torque): w - tau / Z is constant along dx/dt = +c and w + tau / Z
along dx/dt = -c, with c = sqrt(G / rho) and the impedance Z = I_p sqrt(G rho). On a grid
with dx = c dt (every section a whole number of cells) the invariants move one cell per
step without error. At a node between cells of impedance Z1 (above) and Z2 (below), the
speed and torque are continuous:

    w - tau / Z1 = A (from above),  w + tau / Z2 = B (from below),
    tau = (B - A) / (1 / Z1 + 1 / Z2),  w = A + tau / Z1.

Rig: w = W. Bit (inertia J): J w' = Z (A - w) - T_bit, the string's torque on the bit
-tau = Z (A - w), integrated by backward Euler over dt (the bit's time constant J / Z is a
few dt; the test checks the result against half the step); stuck when the holding torque
Z A + J w / dt lies within the static limit WOB R mu_s, else the slip speed is the root
of J (w+ - w) / dt = Z (A - w+) - sign(w+) WOB R mu(|w+|), found by bisection (the law of
:mod:`hilmpc.physics.bitrock`, written again here from docs/physics.md).

This shares nothing with the FE model but the description file's numbers: it is the
reference the M0 / M1 stick-slip is checked against.
"""

from __future__ import annotations

import math

import numpy as np


def bisect(f, lo: float, hi: float, tol: float = 1e-12) -> float:
    """A root of f in [lo, hi] (f(lo) and f(hi) of opposite signs) by bisection."""
    flo = f(lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
        if hi - lo < tol * max(1.0, abs(hi)):
            break
    return 0.5 * (lo + hi)


def torsional_stick_slip(sections: list[tuple[float, float, float, float, float]],
                         bit_inertia: float, rig_speed: float, wob: float,
                         bit_radius: float, mu_s: float, mu_c: float, decay: float,
                         reference_speed: float, duration: float, dx: float,
                         every: int = 1) -> dict:
    """Run the string from rigid rotation at the rig speed without twist (w = W, tau = 0
    everywhere). ``sections``: (length, outer diameter, inner diameter, shear modulus,
    density) from the rig down, each length a whole number of ``dx``. Returns t, the bit
    speed [rad/s], the bit torque (the rock's reaction on the bit, positive resisting
    forward rotation) [N*m], the stick flag and the torque at the top of the last section
    [N*m], every ``every``-th step."""
    c = math.sqrt(sections[0][3] / sections[0][4])
    Z = []
    for length, do, di, G, rho in sections:
        if abs(math.sqrt(G / rho) - c) > 1e-9 * c:
            raise ValueError("one wave speed for all sections (one material)")
        cells = length / dx
        if abs(cells - round(cells)) > 1e-9:
            raise ValueError(f"section length {length} m is not a whole number of dx")
        ip = math.pi / 32.0 * (do ** 4 - di ** 4)
        Z += [ip * math.sqrt(G * rho)] * int(round(cells))
    Z = np.array(Z)  # impedance of each cell, rig to bit
    n = Z.size  # cells; nodes 0..n
    dt = dx / c
    steps = int(round(duration / dt))
    w = np.full(n + 1, rig_speed)
    tau = np.zeros(n + 1)
    t_limit = wob * bit_radius * mu_s

    def mu(speed):
        return mu_c + (mu_s - mu_c) * math.exp(-decay * abs(speed) / reference_speed)

    Z_up, Z_dn = Z[:-1], Z[1:]  # the cells above and below each inner node
    i_bha = n - int(round(sections[-1][0] / dx))  # the node at the top of the last section
    out_t, out_w, out_T, out_s, out_tb = [], [], [], [], []
    J = bit_inertia
    for k in range(1, steps + 1):
        A = w[:-1] - tau[:-1] / Z  # down-going invariant leaving each node's cell below it
        B = w[1:] + tau[1:] / Z  # up-going invariant leaving each node's cell above it
        w_new, tau_new = np.empty_like(w), np.empty_like(tau)
        # inner nodes 1..n-1: A from the node above (cell i-1), B from the node below
        a, b = A[:-1], B[1:]
        tau_new[1:-1] = (b - a) / (1.0 / Z_up + 1.0 / Z_dn)
        w_new[1:-1] = a + tau_new[1:-1] / Z_up
        # rig: w = W, the up-going invariant from cell 0
        w_new[0] = rig_speed
        tau_new[0] = Z[0] * (B[0] - rig_speed)
        # bit: the down-going invariant from the last cell
        a_bit, z_bit, w_old = A[-1], Z[-1], w[-1]
        hold = z_bit * a_bit + J * w_old / dt  # the torque that stops the bit in one step
        if abs(hold) <= t_limit:
            w_b, t_bit, stick = 0.0, hold, 1.0
        else:
            s = math.copysign(1.0, hold)
            # J (w+ - w) / dt = Z (A - w+) - s WOB R mu(w+), w+ on the side of s
            def f(v, w_old=w_old, z_bit=z_bit, a_bit=a_bit, s=s):
                return J * (v - w_old) / dt - z_bit * (a_bit - v) + s * wob * bit_radius * mu(v)
            w_b = bisect(f, 0.0, s * (abs(hold) / (J / dt + z_bit)) + s * 1e-12) \
                if s > 0 else bisect(f, s * (abs(hold) / (J / dt + z_bit)) - 1e-12, 0.0)
            t_bit, stick = s * wob * bit_radius * mu(w_b), 0.0
        w_new[-1] = w_b
        tau_new[-1] = z_bit * (w_b - a_bit)
        w, tau = w_new, tau_new
        if k % every == 0:
            out_t.append(k * dt)
            out_w.append(w_b)
            out_T.append(t_bit)
            out_s.append(stick)
            out_tb.append(-tau[i_bha])
    return {"t": np.array(out_t), "omega_bit": np.array(out_w),
            "torque_bit": np.array(out_T), "stick": np.array(out_s),
            "torque_bha_top": np.array(out_tb), "dt": dt}
