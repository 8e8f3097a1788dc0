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
from scipy.interpolate import CubicSpline
from scipy.sparse.csgraph import connected_components

from hilmpc.physics.fe import DOF_FAMILIES, FESystem
from hilmpc.physics.structure import StructuralModel


def boundary_dofs(fe: FESystem, physical_below_cut: bool = False,
                  lateral_nodes=()) -> list[int]:
    """Free DOF indices at the rig, the cut and the bit (kept physical in M1); with
    ``physical_below_cut`` every DOF of the BHA below the cut as well; the lateral DOFs
    of ``lateral_nodes`` (M1's wall-contact nodes)."""
    nodes = {0, fe.mesh.cut_node, fe.mesh.bit_node}
    if physical_below_cut:
        nodes.update(range(fe.mesh.cut_node, fe.mesh.bit_node + 1))
    lateral = set(int(n) for n in lateral_nodes)
    return [i for i, (node, nm) in enumerate(fe.labels)
            if nm not in DOF_FAMILIES["rolling"]
            and (node in nodes or (node in lateral and nm in DOF_FAMILIES["lateral"]))]


def rolling_basis(fe: FESystem, nodes) -> np.ndarray:
    """M1's basis of the rolling plane (family ``rolling``, :mod:`hilmpc.physics.fe`) on
    ``fe``'s free DOFs (n x k; no columns without the family): s along the string the
    natural cubic spline through its values at the wall-contact ``nodes`` (the
    coordinates: s there), held at 0 at an end whose s is held (the rig, a pinned bit),
    ts its slope. Each span between two contact nodes then rolls with them: where M1
    lumps the wall's friction onto them, a span's own modes would be left undriven by
    it, and a compressed span, which the wall's pendulum springs hold in M0, would
    buckle between them."""
    rolling = np.flatnonzero(fe.family_mask("rolling"))
    if not rolling.size:
        return np.zeros((fe.n, 0))
    x = fe.mesh.x
    free = sorted({int(n) for n in nodes if fe.index(int(n), "s") is not None})
    held = [end for end in (0, len(x) - 1) if fe.index(end, "s") is None
            and end not in free]
    knots = sorted(free + held)
    values = np.zeros((len(knots), len(free)))
    for k, node in enumerate(free):
        values[knots.index(node), k] = 1.0
    spline = CubicSpline(x[knots], values, bc_type="natural")
    T = np.zeros((fe.n, len(free)))
    for i in rolling:
        node, name = fe.labels[i]
        T[i] = spline(x[node]) if name == "s" else spline(x[node], 1)
    return T


def contact_nodes(fe: FESystem, spacing: float) -> np.ndarray:
    """M1's wall-contact nodes: the stabilisers, the cut, and mesh nodes about every
    ``spacing`` metres (ends included), among the nodes with free lateral DOFs (without
    lateral DOFs, in a curved hole, free torsional ones: where the wall's friction on its
    static normal forces acts, :class:`hilmpc.physics.contact.PrescribedWall`)."""
    mesh = fe.mesh
    name = "y" if "lateral" in fe.dofs else "theta"
    free = [i for i in range(len(mesh.x)) if fe.index(i, name) is not None]
    chosen = {mesh.node_at(st.at) for st in fe.model.stabilisers} | {mesh.cut_node}
    for target in np.arange(0.0, mesh.x[-1] + spacing, spacing):
        chosen.add(min(free, key=lambda i: abs(mesh.x[i] - target)))
    return np.array(sorted(chosen & set(free)))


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


def _interior_modes(fe: FESystem, I: list[int], K_II, M_II, cutoff_hz: float,
                    lateral_cutoff_hz: float):
    """Fixed-interface modes below the cut-off of their family, found part by part: the
    uncoupled parts of (K_II, M_II) (the DOF families, the two lateral planes) are solved
    separately, so that each mode is pure (the planes' modes are degenerate in pairs and
    a joint solve would mix them) and the reduced model keeps the parts uncoupled."""
    pattern = (abs(K_II) + abs(M_II)).tocsr()
    count, part = connected_components(pattern, directed=False)
    lateral_dof = np.array([fe.labels[i][1] in DOF_FAMILIES["lateral"] for i in I])
    evals, columns, lateral = [], [], []
    for c in range(count):
        idx = np.flatnonzero(part == c)
        is_lat = bool(lateral_dof[idx[0]])
        w_max = (2.0 * np.pi * (lateral_cutoff_hz if is_lat else cutoff_hz)) ** 2
        K_c, M_c = K_II[idx][:, idx], M_II[idx][:, idx]
        if len(idx) <= 3000:
            w2, V = sla.eigh(K_c.toarray(), M_c.toarray(), subset_by_value=(-np.inf, w_max))
        else:  # large meshes: shift-invert Lanczos on the lowest modes
            w2, V = spla.eigsh(K_c.tocsc(), k=min(len(idx) - 2, 200), M=M_c.tocsc(),
                               sigma=-1.0)
            keep = w2 <= w_max
            w2, V = w2[keep], V[:, keep]
        full = np.zeros((len(I), V.shape[1]))
        full[idx] = V
        evals.append(w2)
        columns.append(full)
        lateral += [is_lat] * V.shape[1]
    order = np.argsort(np.concatenate(evals)) if evals else np.zeros(0, dtype=int)
    evals = np.concatenate(evals)[order] if evals else np.zeros(0)
    Phi = np.hstack(columns)[:, order] if columns else np.zeros((len(I), 0))
    return evals, Phi, np.array(lateral, dtype=bool)[order]


def craig_bampton(fe: FESystem, cutoff_hz: float,
                  physical_below_cut: bool = False,
                  lateral_cutoff_hz: float | None = None,
                  contact_spacing: float | None = None) -> StructuralModel:
    """Reduce ``fe`` keeping fixed-interface modes below ``cutoff_hz`` [Hz] (lateral
    modes below ``lateral_cutoff_hz``, by default the same). The families do not couple
    in M and K, so each fixed-interface mode belongs to one of them (the one holding its
    kinetic energy). Modes with negative K (a compressed span beyond buckling, held by
    the wall contact) are kept: they are the slowest motion of the structure.

    ``physical_below_cut`` reduces only the string above the cut and keeps the BHA as it
    is in M0: the HIL reference, "the virtual string coupled directly to the true BHA".
    With lateral DOFs, M1 meets the wall at :func:`contact_nodes` only (every
    ``contact_spacing`` metres and the stabilisers), whose lateral DOFs stay physical:
    reading them and applying their contact forces then costs one entry each, where a
    modal coordinate would cost a row over all modes at every step. Without lateral DOFs
    in a curved hole the wall's friction on its static normal forces is lumped onto
    those nodes (their torsional and axial DOFs stay modal).
    """
    n = fe.n
    curved = fe.geometry is not None and fe.geometry.curved
    wall = contact_nodes(fe, contact_spacing) \
        if contact_spacing and ("lateral" in fe.dofs or curved) else np.zeros(0, dtype=int)
    B = boundary_dofs(fe, physical_below_cut, wall)
    excluded = set(B) | set(np.flatnonzero(fe.family_mask("rolling")).tolist())
    I = [i for i in range(n) if i not in excluded]
    K, M = fe.K.tocsr(), fe.M.tocsr()
    K_II = K[I][:, I].tocsc()
    K_IB = K[I][:, B]
    M_II = M[I][:, I]
    lu = spla.splu(K_II)
    Psi = -lu.solve(K_IB.toarray())
    lateral_cutoff_hz = cutoff_hz if lateral_cutoff_hz is None else lateral_cutoff_hz
    evals, Phi, is_lateral = _interior_modes(fe, I, K_II, M_II, cutoff_hz, lateral_cutoff_hz)
    Phi = np.column_stack([Phi, _load_vectors(fe, I, lu, M_II, Phi)])
    nb, nm = len(B), Phi.shape[1]
    spline = rolling_basis(fe, wall)  # the rolling plane's own basis, beside the modes
    T = np.zeros((n, nb + nm + spline.shape[1]))
    T[B, :nb] = np.eye(nb)
    T[np.ix_(I, range(nb))] = Psi
    T[np.ix_(I, range(nb, nb + nm))] = Phi
    T[:, nb + nm:] = spline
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
        "highest_interior_mode_hz": float(np.sqrt(max(evals.max(), 0.0)) / 2 / np.pi)
        if nm else 0.0,
        "lateral_cutoff_hz": lateral_cutoff_hz,
        "lateral_modes": int(np.sum(is_lateral)),
        "unstable_modes": int(np.sum(evals < 0)),
        "rolling_coordinates": int(spline.shape[1]),
    }
    info["contact_nodes"] = int(len(wall))
    return StructuralModel("m1", fe, Ts, proj(fe.M), proj(fe.C), proj(fe.K), info,
                           contact_nodes=wall if len(wall) else None)
