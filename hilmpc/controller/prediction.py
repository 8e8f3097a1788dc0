"""O1: the prediction across the loop delay, the virtual string's step on it, and the
MPC's free response.

The estimate at the observer time j Tc (:class:`hilmpc.controller.observer.StandObserver`) is
propagated along the nominal stand (:class:`hilmpc.stand.nominal.NominalStand`) with the
commands already sent, across the whole loop delay tau_s + tau_a, to the time
t_k + tau_a at which the command computed now lands. From the predicted state, with the
commands held at the last one sent (T_prev), the free response over the MPC horizon gives
the coupling efforts e_free (channel-major) that O2 corrects
(:class:`hilmpc.control.stand_mpc.StandCompensator`); the virtual string (M1), its cut
following the specimen-top motion that free response predicts at the end of the landing
period, gives the efforts T_des the specimen must feel then. On the lateral channels the
string's cut speed is corrected towards the predicted top position,
v = v_hat + (q_top - q_cut) / tau (``hil.lateral_position_time``): the string's lateral
cut is so stiff that speed errors integrated into a position mismatch become large
forces. The prediction across the delay steps the block (``hm_advance``) once per
period; the free response and the string's step are one function (:attr:`DelayPredictor.
tail`, ``hm_tail`` in the C step).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.sim.newmark import ROCK_INPUTS
from hilmpc.stand.channels import LATERAL_CHANNELS
from hilmpc.stand.nominal import NominalStand


class DelayPredictor:
    """O1 (module docstring) for the virtual string ``software_step`` (its step function
    ``fn(x_sw, cut speeds) -> (x_sw+, outputs)``) and an MPC horizon of ``horizon``
    periods."""

    def __init__(self, scenario: Scenario, nominal: NominalStand, software_step,
                 horizon: int, rock_prior: np.ndarray):
        self.nominal, self.sw, self.horizon = nominal, software_step, horizon
        n_nl = scenario.hil.free_response_nonlinear
        self.nonlinear_periods = horizon if n_nl is None else min(n_nl, horizon)
        self.rock_prior = np.asarray(rock_prior, float)
        nc, dofs = nominal.nc, nominal.dofs
        # position-correction rows: q_top / tau of the observer's state and q_cut / tau of
        # the virtual string's, on the lateral channels
        tau = scenario.hil.lateral_position_time
        lateral = [d in LATERAL_CHANNELS and tau > 0 for d in dofs]
        pos_hw = np.array([nominal.state_row("cut", "q", d) / tau if lat
                           else np.zeros(nominal.nx) for d, lat in zip(dofs, lateral, strict=True)])
        pos_sw = np.array([software_step.read_row(software_step.model, "cut", "q", d) / tau
                           if lat else np.zeros(software_step.nx)
                           for d, lat in zip(dofs, lateral, strict=True)])
        xp, x_sw, w_hat = (ca.SX.sym(n, k) for n, k in (("xp", nominal.nx),
                                                        ("x_sw", software_step.nx),
                                                        ("w_hat", nc)))
        self.string_input = ca.Function(
            "string_input", [xp, x_sw, w_hat],
            [w_hat + ca.mtimes(ca.DM(pos_hw), xp) - ca.mtimes(ca.DM(pos_sw), x_sw)])
        self.tail = self._tail_function()

    def _tail_function(self) -> ca.Function:
        """(xp, xap, wp, x_sw, T_prev, rock) -> (x_sw+, T_des, free): with the bit law's
        inputs ``rock``, from the state predicted to the landing time of the command, the
        MPC's free response (the coupling efforts over the horizon with the commands held
        at T_prev, channel-major: the nonlinear block over its first
        ``hil.free_response_nonlinear`` periods, its linearisation at the initial steady
        state with the prior law over the rest) and the virtual string's step over the
        landing period,
        its cut following the top motion of that free response at the end of the period
        (T_des: the string's efforts on the specimen). The string's speed port imposes the
        cut speed at the end of its step: fed the top speed at the start of the period
        instead, the string lags the specimen by one period, an explicit exchange that the
        stiff lateral cut turns unstable unless the lateral move weight is high (measured
        on hil_lateral_phases at 20 ms, J2 at the cut over the shock / whole run with move
        weight 30: 0.38 / 0.58 with the lag, 0.025 / 0.10 without)."""
        nominal = self.nominal
        nc, N = nominal.nc, self.horizon
        xp, w, t_prev = ca.SX.sym("xp", nominal.nx), ca.SX.sym("wp", nc), ca.SX.sym("T_prev", nc)
        xap, x_sw = ca.SX.sym("xap", 2 * nc), ca.SX.sym("x_sw", self.sw.nx)
        rock = ca.SX.sym("rock", len(ROCK_INPUTS))
        n1 = max(self.nonlinear_periods, 1)  # the string's step needs the first period
        X, XA, WW, Y = nominal.rollout(xp, xap, w, [t_prev] * n1, [rock] * n1)
        x_sw1, ys = self.sw.fn(x_sw, self.string_input(X[0], x_sw, Y[0][nc:2 * nc]))
        n0 = self.nonlinear_periods
        head = ca.horzcat(*[y[:nc] for y in Y[:n0]]) if n0 else ca.SX(nc, 0)
        if n0 < N:  # the rest of the horizon linearised, from the state after n0 periods
            c, J = nominal.free_response_map(N - n0, self.rock_prior)
            z = ca.vertcat(X[n0 - 1], XA[n0 - 1], WW[n0 - 1], t_prev) if n0 else \
                ca.vertcat(xp, xap, w, t_prev)
            rest = ca.reshape(ca.DM(c) + ca.mtimes(ca.DM(J), z), N - n0, nc).T
            head = ca.horzcat(head, rest)
        free = ca.vec(head.T)
        return ca.Function("tail", [xp, xap, w, x_sw, t_prev, rock],
                           [x_sw1, -ys[ys.size1() - nc:], free],
                           ["xp", "xap", "wp", "x_sw", "T_prev", "rock"],
                           ["x_sw_next", "T_des", "free"])
