"""A linear structure in generalised coordinates, shared by M0 and M1.

Physical (M0 free) DOFs are ``x_phys = T q``: for M0 ``T`` is the identity, for M1
the Craig-Bampton basis. Everything the simulator and the analyses need (matrices,
loads, output rows, interface forces) is expressed through ``T`` so that one code
path serves both models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hilmpc.physics.fe import FESystem


@dataclass
class StructuralModel:
    name: str  # "m0" or "m1"
    fe: FESystem  # the M0 it is derived from (mesh, labels, components)
    T: sp.csr_matrix  # physical free DOFs x reduced coordinates
    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    info: dict
    contact_nodes: np.ndarray | None = None  # wall-contact nodes (None: every node)

    @property
    def n(self) -> int:
        return self.M.shape[0]

    @classmethod
    def full(cls, fe: FESystem) -> StructuralModel:
        """M0 itself: T = I."""
        return cls("m0", fe, sp.identity(fe.n, format="csr"), fe.M, fe.C, fe.K,
                   {"order": fe.n})

    def row(self, point: str, name: str) -> np.ndarray | None:
        """Row of T for the DOF ``name`` at ``point`` (rig, cut, bit); None if constrained."""
        i = self.fe.index(self.fe.point_node(point), name)
        if i is None:
            return None
        return np.asarray(self.T[i, :].todense()).ravel()

    def node_rows(self, nodes, name: str) -> np.ndarray:
        """Rows of T for DOF ``name`` at mesh ``nodes`` (zero rows where it is
        constrained), shape (len(nodes), n)."""
        out = np.zeros((len(nodes), self.n))
        for k, node in enumerate(nodes):
            i = self.fe.index(int(node), name)
            if i is not None:
                out[k] = self.T[i, :].toarray().ravel()
        return out

    def project_matrix(self, A: sp.spmatrix) -> sp.csr_matrix:
        return sp.csr_matrix(self.T.T @ A @ self.T)

    def project_force(self, f_phys: np.ndarray) -> np.ndarray:
        return np.asarray(self.T.T @ f_phys).ravel()

    def to_physical(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self.T @ q)

    def from_physical(self, x_phys: np.ndarray) -> np.ndarray:
        """M-orthogonal projection of a physical vector onto the reduced basis."""
        if self.name == "m0":
            return np.asarray(x_phys, dtype=float).copy()
        TM = self.T.T @ self.fe.M
        lhs = (TM @ self.T).toarray()
        return np.linalg.solve(lhs, TM @ x_phys)
