"""How far M1 is from M0: natural frequencies and the interface transfer function.

The interface transfer function is the driving-point admittance at the cut,
Y(jw) = w_cut / T_cut = jw e^T (K - w^2 M + jw C)^-1 e, the quantity the HIL actuator
has to reproduce (torsional, and with lateral DOFs also lateral: y speed per y force,
up to half the lateral cut-off; the wall contact, being nonlinear, is not in it).
A small M1 is evaluated as a python-control ``StateSpace``, a larger one (lateral
modes) by dense solves of its second-order form; M0 (hundreds of DOFs) by sparse solves
at each frequency, wrapped as a ``FrequencyResponseData``.
"""

from __future__ import annotations

import control
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hilmpc.analysis.modes import mode_families, natural_modes, reduced_frequencies
from hilmpc.physics.structure import StructuralModel


def state_space(model: StructuralModel, input_row: np.ndarray,
                output_row: np.ndarray) -> control.StateSpace:
    """x' = A x + B T, y = speed: A = [[0, I], [-M^-1 K, -M^-1 C]] of a (small) model."""
    M, C, K = (model.M.toarray(), model.C.toarray(), model.K.toarray())
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    B = np.concatenate([np.zeros(n), Minv @ input_row])[:, None]
    Cm = np.concatenate([np.zeros(n), output_row])[None, :]
    return control.ss(A, B, Cm, np.zeros((1, 1)))


def frd_sparse(model: StructuralModel, row: np.ndarray, omega: np.ndarray
               ) -> control.FrequencyResponseData:
    M, C, K = (sp.csc_matrix(X) for X in (model.M, model.C, model.K))
    resp = np.empty(len(omega), dtype=complex)
    for i, w in enumerate(omega):
        Z = (K - w * w * M + 1j * w * C).tocsc()
        resp[i] = 1j * w * (row @ spla.spsolve(Z, row.astype(complex)))
    return control.frd(resp, omega)


def frd_dense(model: StructuralModel, row: np.ndarray, omega: np.ndarray
              ) -> control.FrequencyResponseData:
    """jw r^T (K - w^2 M + jw C)^-1 r of a reduced model, by dense solves."""
    M, C, K = (model.M.toarray(), model.C.toarray(), model.K.toarray())
    resp = np.array([1j * w * (row @ np.linalg.solve(K - w * w * M + 1j * w * C,
                                                     row.astype(complex)))
                     for w in omega])
    return control.frd(resp, omega)


def interface_admittance(m0: StructuralModel, m1: StructuralModel, f_min: float,
                         f_max: float, points: int = 300, name: str = "theta"):
    """Driving-point admittance at the cut of DOF ``name`` (theta: rad/s per N*m; y:
    m/s per N, the lateral channel) of both models."""
    omega = 2 * np.pi * np.logspace(np.log10(f_min), np.log10(f_max), points)
    r0, r1 = m0.row("cut", name), m1.row("cut", name)
    y0 = frd_sparse(m0, r0, omega)
    # python-control's state-space evaluation costs O((2n)^3) per point: large M1 directly
    y1 = control.frd(state_space(m1, r1, r1), omega) if m1.n <= 60 else \
        frd_dense(m1, r1, omega)
    return omega, y0, y1


def reduction_error(m0: StructuralModel, m1: StructuralModel, count: int = 5,
                    f_min: float = 0.05, f_max: float | None = None) -> dict:
    """Frequencies of both models and the admittance error at the cut.

    admittance error: ||Y1 - Y0||_2 / ||Y0||_2 over log-spaced frequencies in
    [f_min, f_max] (default: up to half the cut-off), and the largest pointwise
    |Y1 - Y0| / max |Y0|.
    """
    modes0 = natural_modes(m0.fe, count)
    f1_all = reduced_frequencies(m1.M.toarray(), m1.K.toarray())
    report: dict = {"model": m1.info, "frequencies": {}}
    fam_of = _families_reduced(m1)
    for fam in m0.fe.dofs:
        f0 = modes0.of_family(fam, count)
        f1 = np.array([f for f, fm in zip(f1_all, fam_of, strict=True) if fm == fam])[:count]
        k = min(len(f0), len(f1))
        stable = f0[:k] > 0  # 0: a mode with negative stiffness (buckled, held by the wall)
        rel = np.where(stable, (f1[:k] - f0[:k]) / np.where(stable, f0[:k], 1.0), 0.0)
        report["frequencies"][fam] = {
            "m0_hz": f0[:k].tolist(), "m1_hz": f1[:k].tolist(),
            "relative_error": [float(r) if s else None for r, s in zip(rel, stable,
                                                                      strict=True)],
            "max_abs_relative_error": float(np.abs(rel[stable]).max()) if stable.any()
            else None,
            "unstable_in_m0": int(np.sum(~stable)),
        }
    f_max = f_max or 0.5 * m1.info.get("cutoff_hz", 50.0)
    omega, y0, y1 = interface_admittance(m0, m1, f_min, f_max)
    a0, a1 = y0.complex.ravel(), y1.complex.ravel()
    report["interface_admittance"] = _admittance_error(f_min, f_max, omega, a0, a1)
    if "lateral" in m0.fe.dofs and m1.row("cut", "y") is not None:
        f_lat = 0.5 * m1.info.get("lateral_cutoff_hz", f_max)
        om, l0, l1 = interface_admittance(m0, m1, f_min, f_lat, name="y")
        report["interface_admittance_lateral"] = _admittance_error(
            f_min, f_lat, om, l0.complex.ravel(), l1.complex.ravel())
    report["_frd"] = (omega, a0, a1)
    return report


def _admittance_error(f_min: float, f_max: float, omega, a0, a1) -> dict:
    return {"f_min_hz": f_min, "f_max_hz": f_max, "points": len(omega),
            "relative_l2_error": float(np.linalg.norm(a1 - a0) / np.linalg.norm(a0)),
            "max_error_over_peak": float(np.abs(a1 - a0).max() / np.abs(a0).max())}


def _families_reduced(m1: StructuralModel) -> list[str]:
    """Family of each M1 mode, from the physical shape T phi (as for M0's modes)."""
    _, V = sla.eigh(m1.K.toarray(), m1.M.toarray())
    return mode_families(m1.fe, np.asarray(m1.T @ V))
