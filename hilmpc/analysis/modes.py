"""Natural frequencies and mode shapes of M0 (or of a reduced model).

Undamped generalised eigenproblem K phi = w^2 M phi. Each mode is labelled by the DOF
family holding most of its kinetic energy (phi_f^T M_ff phi_f); torsion and axial are
uncoupled in the current element set, so the labels are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from hilmpc.physics.fe import DOF_FAMILIES, FESystem

DENSE_LIMIT = 1500


@dataclass
class Modes:
    frequency_hz: np.ndarray
    family: list[str]
    shapes: np.ndarray  # (free DOFs, modes), mass-normalised
    labels: list[tuple[int, str]]
    node_x: np.ndarray

    def of_family(self, family: str, count: int | None = None) -> np.ndarray:
        f = np.array([fr for fr, fam in zip(self.frequency_hz, self.family, strict=True)
                      if fam == family])
        return f[:count] if count is not None else f


def _eig(K, M, k: int) -> tuple[np.ndarray, np.ndarray]:
    n = K.shape[0]
    if n <= DENSE_LIMIT or k >= n - 1:
        w2, V = sla.eigh(K.toarray(), M.toarray())
        return w2[:k], V[:, :k]
    # shift below zero so that a rigid-body mode (free top) does not break the factorisation
    w2, V = spla.eigsh(K.tocsc(), k=k, M=M.tocsc(), sigma=-1.0, which="LM")
    order = np.argsort(w2)
    return w2[order], V[:, order]


def natural_modes(fe: FESystem, count: int = 5) -> Modes:
    """The lowest ``count`` modes of each DOF family of ``fe``."""
    k = fe.n if fe.n <= DENSE_LIMIT else min(fe.n, count * len(fe.dofs) + 4)
    w2, V = _eig(fe.K, fe.M, k)  # dense: every mode at once
    while True:
        fams = mode_families(fe, V)
        if all(fams.count(f) >= count for f in fe.dofs) or k >= fe.n:
            break
        k = min(fe.n, 2 * k)
        w2, V = _eig(fe.K, fe.M, k)
    freq = np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)
    keep = []
    seen = {f: 0 for f in fe.dofs}
    for i, fam in enumerate(fams):
        if seen[fam] < count:
            keep.append(i)
            seen[fam] += 1
    return Modes(freq[keep], [fams[i] for i in keep], V[:, keep], fe.labels, fe.mesh.x)


def mode_families(fe: FESystem, V: np.ndarray) -> list[str]:
    """Family of each physical mode shape (column of V): the DOF family holding most of
    its kinetic energy phi_f^T M_ff phi_f."""
    name_to_family = {n: fam for fam in fe.dofs for n in DOF_FAMILIES[fam]}
    fam_of_dof = np.array([name_to_family[name] for _, name in fe.labels])
    out = []
    Mv = fe.M @ V
    for j in range(V.shape[1]):
        energy = {f: float(V[fam_of_dof == f, j] @ Mv[fam_of_dof == f, j]) for f in fe.dofs}
        out.append(max(energy, key=energy.get))
    return out


def reduced_frequencies(M: np.ndarray, K: np.ndarray) -> np.ndarray:
    """All natural frequencies [Hz] of a small dense model (e.g. M1)."""
    w2 = sla.eigh(K, M, eigvals_only=True)
    return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)


def torsional_frequencies(model, count: int) -> np.ndarray:
    """The string's first ``count`` torsional natural frequencies [Hz], rig clamped and
    bit free (M0): the stick-slip cycle's candidates."""
    from hilmpc.physics.fe import assemble

    fe = assemble(model, ("torsion",), top="clamped", bottom="free")
    return natural_modes(fe, count).of_family("torsion", count)


def bha_span_frequencies(model, weight_on_bit: float, count: int = 2,
                         shortest: float = 2.0) -> list[tuple[str, np.ndarray]]:
    """The lateral natural frequencies of the BHA's spans between its lateral supports
    (the stabilisers and the bit), each a pinned-pinned beam of the section at its middle
    under the compression of the WOB
    (:func:`hilmpc.physics.closed_forms.pinned_pinned_lateral` with T = -WOB): what the
    wall contact at the stabilisers makes of the string's lateral modes near the bit.
    Spans shorter than ``shortest`` [m] are left out; a buckled span (no real frequency)
    gives none. Returns (label, the first ``count`` frequencies [Hz]) per span."""
    from hilmpc.physics.closed_forms import pinned_pinned_lateral
    from hilmpc.physics.sections import pipe_properties

    supports = sorted({s.at for s in model.stabilisers} | {model.total_length})
    out = []
    for top, bottom in zip(supports[:-1], supports[1:], strict=True):
        length = bottom - top
        if length < shortest:
            continue
        middle, pos, section = 0.5 * (top + bottom), 0.0, model.sections[-1]
        for s in model.sections:
            if pos <= middle < pos + s.length:
                section = s
                break
            pos += s.length
        if not hasattr(section, "outer_diameter"):
            continue
        p = pipe_properties(section, model)
        with np.errstate(invalid="ignore"):
            f = pinned_pinned_lateral(length, p.bending_stiffness, p.mass_per_length,
                                      -weight_on_bit, count)
        f = f[np.isfinite(f)]
        if f.size:
            out.append((f"{top:.0f}-{bottom:.0f} m", f))
    return out
