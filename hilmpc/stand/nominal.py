"""The controller's nominal copy of the stand.

:class:`NominalStand` is the emulator's fused block of substeps built with the nominal
stand parameters and the controller's belief of the rock (:func:`hilmpc.hil.cosim.
emulator` with ``nominal=True``: the same FE model and step function as the emulator, so
nothing is modelled twice), over the observer's state

    x = (x_s, d, b): the structure's state x_s, the effort offsets d at the actuator (one
    per channel, constant, estimated: offset-free estimation) and, when the stand's rock
    load cell measures them, the bit loads b (held between their readings).

One control period, ``block(x, xa, cmd, w0, rock) -> (x+, xa+, y)``, with xa the drives'
state, cmd the commands held over the period, w0 the actuator speeds at its start and
rock the bit law's run-time inputs (:data:`hilmpc.sim.newmark.ROCK_INPUTS`); y = (the
coupling efforts, the specimen-top speeds, the actuator speeds) at its end. O3, O1 and O2
all run this block (the generated ``hm_advance`` in the step): the estimator advances
along it, the prediction crosses the loop delay with it, the MPC's free response and its
linearisation come from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.sim.newmark import ROCK_INPUTS, Port, cut_rows
from hilmpc.stand.channels import CUT_SIGNALS, reference_speeds


@dataclass(frozen=True)
class Linearisation:
    """Jacobians of one period of :attr:`NominalStand.block` at a state:
    x+ = A_xx x + A_xa xa + B_x cmd, xa+ = A_aa xa + B_a cmd, and the coupling efforts at
    its end, e = C_e (x, xa, cmd)."""

    A_xx: np.ndarray
    A_xa: np.ndarray
    A_aa: np.ndarray
    B_x: np.ndarray
    B_a: np.ndarray
    C_e: np.ndarray


class NominalStand:
    """The controller's copy of the hardware (module docstring): the period block, its
    rollout over n periods (symbolic), its linearisation and the measured outputs of a
    state."""

    def __init__(self, scenario: Scenario, emulator_builder):
        hil = scenario.hil
        self.Tc = 1.0 / hil.controller_rate
        emu = emulator_builder(scenario, nominal=True)
        step, names, m, model = emu.step, emu.names, emu.substeps, emu.model
        self.step, self.model, self.substeps = step, model, m
        self.dofs = emu.dofs
        nc = self.nc = len(self.dofs)
        self.ref_speed = reference_speeds(scenario, self.dofs)
        self.effort0 = np.asarray(emu.xa0[0::2], float).copy()  # drives' initial efforts
        self.held = emu.held
        self.n_structure = step.nx
        self.nd = nc + len(emu.held)  # offsets and held loads
        self.nx = step.nx + self.nd
        self.i_held = np.arange(step.nx + nc, self.nx)
        self.x0 = np.concatenate([step.x0, np.zeros(self.nd)])
        self.xa0 = emu.xa0.copy()
        i_e = [names.index(CUT_SIGNALS[d][0]) for d in self.dofs]
        i_top = [names.index(CUT_SIGNALS[d][1]) for d in self.dofs]
        i_act = [names.index(Port("rig", "torque", d).output_name) for d in self.dofs]
        x = ca.SX.sym("x", self.nx)
        xa = ca.SX.sym("xa", 2 * nc)
        cmd = ca.SX.sym("cmd", nc)
        w0 = ca.SX.sym("w0", nc)
        rock = ca.SX.sym("rock", len(ROCK_INPUTS))
        xs, xas, Y = emu.fn(x[:step.nx], xa, ca.repmat(cmd, 1, m), w0, x[step.nx:], rock)
        xs = ca.vertcat(xs, x[step.nx:])
        y_end = ca.vertcat(*[Y[i, -1] for i in i_e + i_top + i_act])  # efforts, tops, acts
        self.block = ca.Function("model_block", [x, xa, cmd, w0, rock], [xs, xas, y_end])
        # one period and its Jacobian in z = (x, xa, w0, cmd): the linearisation and the
        # free-response map both come from it
        z = ca.vertcat(x, xa, w0, cmd)
        out = ca.vertcat(xs, xas, y_end)
        self._period = ca.Function("period_jacobian", [x, xa, cmd, w0, rock],
                                   [xs, xas, y_end, ca.jacobian(out, z)])
        # measurement rows: instantaneous coupling efforts (the string component's cut
        # rows: elastic + damping forces of the massless coupling), then top speeds
        rows, offsets = [], []
        for d in self.dofs:
            _, rC, rK, f_cut = cut_rows(model, step.loads, d)
            rows.append(-(step.linear.rows(rC, "v") + step.linear.rows(rK, "q")))
            offsets.append(f_cut)
        rows += [step.read_row(model, "cut", "v", d) for d in self.dofs]
        self.C = np.hstack([np.vstack(rows), np.zeros((2 * nc, self.nd))])
        self.y_offset = np.concatenate([offsets, self.ref_speed])

    def linearise(self, rock: np.ndarray) -> Linearisation:
        """The block's Jacobians at the initial steady state (the drives at their initial
        efforts, the actuators at the reference speeds) with the bit law's inputs
        ``rock``."""
        J = np.asarray(self._period(self.x0, self.xa0, self.effort0, self.ref_speed,
                                    rock)[3])
        nx, na, nc = self.nx, 2 * self.nc, self.nc
        # rows: x+, xa+, y = (efforts, ...); columns: x, xa, w0, cmd
        ix, ia, ic = np.arange(nx), nx + np.arange(na), nx + na + nc + np.arange(nc)
        i_e = nx + na + np.arange(nc)
        return Linearisation(J[np.ix_(ix, ix)], J[np.ix_(ix, ia)], J[np.ix_(ia, ia)],
                             J[np.ix_(ix, ic)], J[np.ix_(ia, ic)],
                             J[np.ix_(i_e, np.concatenate([ix, ia, ic]))])

    def free_response_map(self, n: int, rock: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(c, J): the coupling efforts over n periods with the commands held (channel-
        major, as the MPC's free response) linearised at the initial steady state z0 =
        (x0, xa0, the reference speeds, the initial efforts) with the bit law's inputs
        ``rock``: e ~ c + J z for z = (x, xa, w, T_prev), c = e(z0) - J z0.

        By the chain rule along the rollout from z0 (forward sensitivities, exact to
        rounding): with z_k = (x_k, xa_k, w_k, T_prev) and M_k = dz_{k+1}/dz_k from the
        period's Jacobian at z_k (T_prev held: its rows the identity),
        de_k/dz0 = (de_k/dz_k) M_{k-1} ... M_0."""
        nx, na, nc = self.nx, 2 * self.nc, self.nc
        nz = nx + na + 2 * nc
        x, xa, w, t_prev = self.x0, self.xa0, self.ref_speed, self.effort0
        P = np.eye(nz)
        E, J = np.empty((nc, n)), np.empty((nc, n, nz))
        held = np.hstack([np.zeros((nc, nz - nc)), np.eye(nc)])
        for k in range(n):
            xs, xas, y, Jk = (np.asarray(v) for v in self._period(x, xa, t_prev, w, rock))
            y = y.ravel()
            E[:, k], J[:, k, :] = y[:nc], Jk[nx + na:nx + na + nc] @ P
            M = np.vstack([Jk[:nx + na], Jk[nx + na + 2 * nc:], held])  # x+, xa+, w+, T
            P = M @ P
            x, xa, w = xs.ravel(), xas.ravel(), y[2 * nc:]
        J = J.reshape(nc * n, nz)
        z0 = np.concatenate([self.x0, self.xa0, self.ref_speed, self.effort0])
        return E.ravel() - J @ z0, J

    def state_row(self, where: str, what: str, dof: str | None = None) -> np.ndarray:
        """A row of the structure's read-out (:meth:`read_row` of the step) over the whole
        observer state (zero on the offsets and held loads)."""
        args = (self.model, where, what) + ((dof,) if dof is not None else ())
        return np.concatenate([self.step.read_row(*args), np.zeros(self.nd)])

    def disturbance_columns(self, forces: list[str]) -> np.ndarray:
        """Columns of the observer state's response to a unit impulse of each named
        structural force (held over the period's substeps): the process-noise inputs."""
        m = self.substeps
        cols = np.column_stack([m * self.step.linear.delta(self.step.force_index[f])
                                for f in forces])
        return np.vstack([cols, np.zeros((self.nd, len(forces)))])

    def output(self, x: np.ndarray) -> np.ndarray:
        """Measured outputs of a state: coupling efforts, then absolute top speeds,
        y = C x + offset."""
        return self.C @ x + self.y_offset

    def rollout(self, x, xa, w, cmds: list, rocks: list):
        """The block over len(cmds) periods (symbolic), with the bit law's inputs
        ``rocks`` per period: the states, drive states, actuator speeds and outputs after
        each period."""
        X, XA, WW, Y = [], [], [], []
        for c, r in zip(cmds, rocks, strict=True):
            x, xa, y = self.block(x, xa, c, w, r)
            w = y[2 * self.nc:]
            X.append(x)
            XA.append(xa)
            WW.append(w)
            Y.append(y)
        return X, XA, WW, Y
