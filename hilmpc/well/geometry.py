"""The hole's axis where a string's mesh lies in it: tangent, curvature and gravity in the
frame the lateral DOFs are measured in.

A string's lateral DOFs (y, z and the tilts dy/ds, dz/ds) are displacements from the
hole's axis. In a straight hole of inclination i they are taken in a fixed frame whose
e2 (the z direction) points to the high side: gravity across the hole is -g sin i along
z. In a surveyed hole (:class:`hilmpc.well.path.WellPath`) the frame is carried along
the path by parallel transport (no twist about the tangent t): e1 starts north (east
where the path starts horizontal towards north), e2 = t x e1. There the hole's curvature
in the frame is kappa = (t' . e1, t' . e2), gravity across the hole (e_down . e1,
e_down . e2) g and along it t_z g (t_z = t . e_down, the cosine of the inclination).
The frame is exact for a planar well; in a 3-D one it neglects the coupling of the two
planes through the path's torsion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilmpc.well.path import WellPath


@dataclass(frozen=True)
class HoleGeometry:
    """The hole's axis at a mesh's nodes and element middles (module docstring): t_z at
    the nodes and the middles, gravity's direction across the hole (e_down . e1,
    e_down . e2) at the nodes, the curvature (t' . e1, t' . e2) [1/m] at the nodes and
    the middles. ``curved`` is False for a straight hole (no curvature anywhere)."""

    node_tz: np.ndarray
    mid_tz: np.ndarray
    node_gravity: np.ndarray  # (nodes, 2)
    node_curvature: np.ndarray  # (nodes, 2)
    mid_curvature: np.ndarray  # (elements, 2)
    curved: bool


def straight_hole(inclination: float, n_nodes: int, n_elements: int) -> HoleGeometry:
    """A straight hole of ``inclination`` [rad] (module docstring)."""
    c, s = np.cos(inclination), np.sin(inclination)
    return HoleGeometry(node_tz=np.full(n_nodes, c), mid_tz=np.full(n_elements, c),
                        node_gravity=np.tile([0.0, -s], (n_nodes, 1)),
                        node_curvature=np.zeros((n_nodes, 2)),
                        mid_curvature=np.zeros((n_elements, 2)), curved=False)


def transported_frames(tangents: np.ndarray) -> np.ndarray:
    """(e1, e2) per row of unit ``tangents`` along a path, e1 carried by parallel
    transport (module docstring); shape (rows, 2, 3)."""
    t0 = tangents[0]
    e1 = np.array([1.0, 0.0, 0.0]) if abs(t0[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    out = np.zeros((len(tangents), 2, 3))
    for k, t in enumerate(tangents):
        e1 = e1 - (e1 @ t) * t
        e1 /= np.linalg.norm(e1)
        out[k] = e1, np.cross(t, e1)
    return out


def surveyed_hole(path: WellPath, node_md: np.ndarray, mid_md: np.ndarray) -> HoleGeometry:
    """The hole of ``path`` at the nodes and element middles of a mesh, at measured depths
    ``node_md`` and ``mid_md`` [m]; the frame is transported through both in depth order."""
    s_all = np.sort(np.concatenate([node_md, mid_md]))
    _, t_all = path.at(s_all)
    frames = transported_frames(t_all)
    curvature = np.einsum("kij,kj->ki", frames, path.curvature_vector_at(s_all))
    at_node = np.searchsorted(s_all, node_md)
    at_mid = np.searchsorted(s_all, mid_md)
    return HoleGeometry(node_tz=t_all[at_node, 2], mid_tz=t_all[at_mid, 2],
                        node_gravity=frames[at_node, :, 2],
                        node_curvature=curvature[at_node], mid_curvature=curvature[at_mid],
                        curved=True)
