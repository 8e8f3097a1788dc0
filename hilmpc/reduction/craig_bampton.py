"""Craig-Bampton reduction of M0 with the rig, cut and bit kept as physical DOFs.

Partition the free DOFs into boundary B (every DOF at the rig node if it is free, at the
cut node and at the bit node) and interior I. With the boundary fixed, the interior
splits into the string above the cut and the BHA below it, so one global reduction is
exactly the component-wise Craig-Bampton synthesis of the two components:

    x = T [x_B; eta],   T = [[I, 0], [Psi, Phi]],
    Psi = -K_II^{-1} K_IB        (static constraint modes)
    K_II Phi = M_II Phi Omega^2  (fixed-interface modes with f < cutoff)

and M1 = T^T M0 T (mass, damping, stiffness). Craig & Bampton, AIAA J. 6 (1968).

The fixed-interface modes represent the interior's static response to distributed loads
(weight, mud drag) only up to the truncation, which shows as an error in the static
interface force (4 % of the axial cut force on the reference string at 50 Hz). Static
load vectors close the gap (the "residual vectors" of modal truncation): the interior
responses K_II^{-1} (M 1_f)_I and K_II^{-1} (C 1_f)_I to the uniform acceleration and
uniform speed of each DOF family f, M-orthogonalised against Phi and each other, are
appended to Phi. With them the static state of M1 under weight and drag is that of M0.
They are added for the axial DOFs only (``LOAD_VECTOR_DOFS``): the torsional ones (drag
twist, statically negligible) put pseudo-modes near 100 Hz into the cut impedance and
moved the simulated critical delay of the speed-command coupling (1.96 -> 1.57 ms against
2.30 ms from M0).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hilmpc.physics.fe import FESystem
from hilmpc.physics.structure import StructuralModel


def boundary_dofs(fe: FESystem, physical_below_cut: bool = False) -> list[int]:
    """Free DOF indices at the rig, the cut and the bit (kept physical in M1); with
    ``physical_below_cut`` every DOF of the BHA below the cut as well."""
    nodes = {0, fe.mesh.cut_node, fe.mesh.bit_node}
    if physical_below_cut:
        nodes.update(range(fe.mesh.cut_node, fe.mesh.bit_node + 1))
    return [i for i, (node, _) in enumerate(fe.labels) if node in nodes]


LOAD_VECTOR_DOFS = ("u",)  # the weight matters statically; see the module docstring


def _load_vectors(fe: FESystem, I: list[int], lu, M_II, Phi: np.ndarray) -> np.ndarray:
    """Interior static responses to uniform weight and drag loads per DOF family,
    M-orthonormal to ``Phi`` (M-normalised) and to each other; negligible ones dropped."""
    out: list[np.ndarray] = []
    basis = [Phi[:, i] for i in range(Phi.shape[1])]
    for name in sorted({nm for _, nm in fe.labels} & set(LOAD_VECTOR_DOFS)):
        ones = np.array([1.0 if nm == name else 0.0 for _, nm in fe.labels])
        for A in (fe.M, fe.C):
            v = lu.solve(np.asarray(A @ ones)[I])
            norm0 = np.sqrt(v @ (M_II @ v))
            for b in basis + out:  # modified Gram-Schmidt, twice for round-off
                v = v - b * (b @ (M_II @ v))
            for b in basis + out:
                v = v - b * (b @ (M_II @ v))
            norm = np.sqrt(max(v @ (M_II @ v), 0.0))
            if norm0 > 0 and norm > 1e-8 * norm0:
                out.append(v / norm)
    return np.column_stack(out) if out else np.zeros((len(I), 0))


def craig_bampton(fe: FESystem, cutoff_hz: float,
                  physical_below_cut: bool = False) -> StructuralModel:
    """Reduce ``fe`` keeping fixed-interface modes below ``cutoff_hz`` [Hz].

    ``physical_below_cut`` reduces only the string above the cut and keeps the BHA as it
    is in M0: the HIL reference, "the virtual string coupled directly to the true BHA".
    """
    n = fe.n
    B = boundary_dofs(fe, physical_below_cut)
    I = [i for i in range(n) if i not in set(B)]
    K, M = fe.K.tocsr(), fe.M.tocsr()
    K_II = K[I][:, I].tocsc()
    K_IB = K[I][:, B]
    M_II = M[I][:, I]
    lu = spla.splu(K_II)
    Psi = -lu.solve(K_IB.toarray())
    w_max = (2.0 * np.pi * cutoff_hz) ** 2
    if len(I) <= 3000:
        evals, Phi = sla.eigh(K_II.toarray(), M_II.toarray(), subset_by_value=(0.0, w_max))
    else:  # large meshes: shift-invert Lanczos on the lowest modes
        k = min(len(I) - 2, 200)
        evals, Phi = spla.eigsh(K_II, k=k, M=M_II, sigma=0.0)
        keep = evals <= w_max
        evals, Phi = evals[keep], Phi[:, keep]
    Phi = np.column_stack([Phi, _load_vectors(fe, I, lu, M_II, Phi)])
    nb, nm = len(B), Phi.shape[1]
    T = np.zeros((n, nb + nm))
    T[B, :nb] = np.eye(nb)
    T[np.ix_(I, range(nb))] = Psi
    T[np.ix_(I, range(nb, nb + nm))] = Phi
    Ts = sp.csr_matrix(T)

    def proj(A: sp.spmatrix) -> sp.csr_matrix:
        return sp.csr_matrix(Ts.T @ A @ Ts)

    info = {
        "method": "craig-bampton",
        "cutoff_hz": cutoff_hz,
        "boundary_dofs": [f"{fe.labels[i][1]}@{fe.mesh.x[fe.labels[i][0]]:g}m" for i in B],
        "interior_modes": int(nm),  # fixed-interface modes and static load vectors
        "order": int(nb + nm),
        "m0_order": int(n),
        "highest_interior_mode_hz": float(np.sqrt(evals.max()) / 2 / np.pi) if nm else 0.0,
    }
    return StructuralModel("m1", fe, Ts, proj(fe.M), proj(fe.C), proj(fe.K), info)
