"""M0: finite-element assembly of the drill string (one path for every DOF set).

Coordinates are *relative to the reference motion*: the rig turns at the rig speed W
and the hook descends at the rate of penetration, so a node's absolute angle is
``theta_abs = W t + theta`` and its absolute axial position ``ROP t + u`` (u positive
downwards). Structural stiffness annihilates the rigid-body reference motion
(K 1 = 0), so the equations of motion in these coordinates are

    M q'' + C q' + K q = f0 + B_bit [T_bit, F_bit] (+ drive torque),

with ``f0`` holding gravity, constant loads and the drag ``-C_abs r'`` of dampers that
act on absolute velocity (see :mod:`hilmpc.sim.loads`).

DOF families are parameters of one assembly: each family names its per-node DOFs and
its two-node element matrices (over [node-1 DOFs, node-2 DOFs]). Torsion and axial are
bars:

    K_e = k/h [[1, -1], [-1, 1]],  M_e = m h / 6 [[2, 1], [1, 2]]  (consistent)

with k = G J_p, m = rho J_p (torsion) and k = E A, m = rho A (axial).

Lateral motion (family ``lateral``: per node y, ty = dy/dx, z, tz = dz/dx) uses
Euler-Bernoulli beams in the two planes, each (w1, w1', w2, w2'):

    K_b = EI/h^3 [[12, 6h, -12, 6h], [6h, 4h^2, -6h, 2h^2], [-12, -6h, 12, -6h],
                  [6h, 2h^2, -6h, 4h^2]],
    K_g = N/(30 h) [[36, 3h, -36, 3h], [3h, 4h^2, -3h, -h^2], [-36, -3h, 36, -3h],
                    [3h, -h^2, -3h, 4h^2]],
    M_e = m h/420 [[156, 22h, 54, -13h], [22h, 4h^2, 13h, -3h^2], [54, 13h, 156, -22h],
                   [-13h, -3h^2, -22h, 4h^2]],

with N the static axial force (tension positive) of the operating point,
N(x) = b g cos(i) m_below(x) - WOB (buoyed weight below x along the hole of inclination
i, less the WOB): the geometric stiffness stiffens the string in tension and softens the
BHA in compression (buckling at N = -pi^2 EI / L^2 on a pinned span). Why Euler-Bernoulli
and not Timoshenko: shear and rotary inertia change a beam frequency by about
(n pi r_g / L)^2 (1 + E / (kappa G)); for the collar (r_g = 55 mm) that is under 0.1 %
for every mode with a half wavelength above 5 m (below 150 Hz here), which is the range
a 5 m mesh resolves anyway.

The rolling plane (family ``rolling``: per node s, ts = ds/dx) is one such beam plane
for a string without lateral DOFs lying on the wall of a curved hole: s [m] is the pipe
centre's displacement along the wall, around the hole (the direction t x n of the
contact's tangent, t the hole's axis and n the wall's outward normal). Gravity and the
hole's curvature load it only through the normal force N of the static wall; a pipe
rolled by s around the hole of radial clearance c is pulled back by N sin(s / c), the
pendulum spring N / c per wall node (:func:`hilmpc.sim.loads.with_rolling_plane`). The
wall's friction then acts between s and the spin (:func:`hilmpc.sim.newmark.build_step`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from hilmpc.config.schema import ModelDescription, PipeSection, SpringSection
from hilmpc.config.survey import cached_survey
from hilmpc.errors import InputError
from hilmpc.physics.sections import buoyancy_factor, pipe_properties
from hilmpc.well.geometry import HoleGeometry, straight_hole, surveyed_hole

# Per-node DOF names of each family, in the order they appear in the global vector.
DOF_FAMILIES: dict[str, tuple[str, ...]] = {"torsion": ("theta",), "axial": ("u",),
                                            "lateral": ("y", "ty", "z", "tz"),
                                            "rolling": ("s", "ts")}
# lateral DOFs a support holds (``well.lateral_top`` / ``lateral_bottom``)
LATERAL_SUPPORT = {"fixed": ("y", "ty", "z", "tz"), "pinned": ("y", "z"), "free": ()}
# the rolling plane's DOF of each lateral one (its projection; held where they are)
ROLLING_NAMES = {"y": "s", "z": "s", "ty": "ts", "tz": "ts"}


@dataclass(frozen=True)
class Element:
    section: int
    node: int  # upper node; the lower node is node + 1
    length: float


@dataclass(frozen=True)
class Mesh:
    """Nodes from rig (index 0, x = 0) to bit (last index), x positive downwards [m]."""

    x: np.ndarray
    elements: tuple[Element, ...]
    cut_node: int

    @property
    def bit_node(self) -> int:
        return len(self.x) - 1

    def node_at(self, position: float) -> int:
        return int(np.argmin(np.abs(self.x - position)))


def build_mesh(model: ModelDescription, element_length: float | None = None) -> Mesh:
    """Split sections into elements no longer than ``element_length``.

    Nodes are forced at section boundaries, the cut, lumped elements and stabilisers.
    A spring section is always one (massless) element.
    """
    h_max = element_length or model.mesh.element_length
    breaks = {0.0, model.total_length, model.cut}
    breaks.update(lp.at for lp in model.lumped)
    breaks.update(st.at for st in model.stabilisers)
    edges = np.cumsum([0.0] + [s.length for s in model.sections])
    breaks.update(edges.tolist())
    points = np.array(sorted(breaks))
    # merge points closer than a micrometre
    keep = np.concatenate(([True], np.diff(points) > 1e-6))
    points = points[keep]

    xs: list[float] = [0.0]
    elements: list[Element] = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        mid = 0.5 * (a + b)
        sec = int(np.searchsorted(edges, mid) - 1)
        section = model.sections[sec]
        n = 1 if isinstance(section, SpringSection) else max(1, math.ceil((b - a) / h_max - 1e-9))
        if isinstance(section, SpringSection) and (a > edges[sec] + 1e-6 or
                                                   b < edges[sec + 1] - 1e-6):
            raise InputError(None, f"sections[{sec}]",
                             "a spring section cannot have nodes (lumped elements, "
                             "stabilisers or the cut) inside it")
        for k in range(n):
            x1 = a + (b - a) * (k + 1) / n
            elements.append(Element(sec, len(xs) - 1, x1 - xs[-1]))
            xs.append(x1)
    x = np.array(xs)
    return Mesh(x=x, elements=tuple(elements), cut_node=int(np.argmin(np.abs(x - model.cut))))


@dataclass
class Parts:
    """Sparse M, C, K of one component over all mesh DOFs."""

    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix


@dataclass
class FESystem:
    """Assembled M0 over its free DOFs.

    ``components`` splits the matrices into the string above the cut (``string``), the
    BHA below it (``bha``) and elements attached to the reference frame (``reference``:
    drive spring/damper, rock contact, springs to ground). ``labels[i] = (node, name)``.
    """

    mesh: Mesh
    dofs: tuple[str, ...]
    labels: list[tuple[int, str]]
    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    components: dict[str, Parts]
    model: ModelDescription
    constrained: list[tuple[int, str]] = field(default_factory=list)
    full_components: dict[str, Parts] = field(default_factory=dict)
    all_labels: list[tuple[int, str]] = field(default_factory=list)
    selection: sp.csr_matrix | None = None  # free DOFs = selection @ all DOFs
    geometry: HoleGeometry | None = None  # the hole's axis at the mesh
    axial_force: np.ndarray | None = None  # N per element behind K's geometric part [N]

    @property
    def n(self) -> int:
        return len(self.labels)

    def index(self, node: int, name: str) -> int | None:
        """Free-DOF index of (node, name), or None if constrained or absent."""
        return self._lookup.get((node, name))

    def __post_init__(self) -> None:
        self._lookup = {lab: i for i, lab in enumerate(self.labels)}

    def family_mask(self, family: str, full: bool = False) -> np.ndarray:
        """True at each DOF of ``family`` (:data:`DOF_FAMILIES`) among the free DOFs
        (``labels``), or with ``full`` among all of them (``all_labels``)."""
        names = DOF_FAMILIES[family]
        return np.array([nm in names for _, nm in (self.all_labels if full else self.labels)],
                        bool)

    def point_node(self, point: str) -> int:
        return {"rig": 0, "cut": self.mesh.cut_node, "bit": self.mesh.bit_node}[point]


class _Builder:
    """Triplet accumulator for one component's M, C, K over the full DOF set."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: dict[str, list] = {"M": [], "C": [], "K": []}
        self.cols: dict[str, list] = {"M": [], "C": [], "K": []}
        self.vals: dict[str, list] = {"M": [], "C": [], "K": []}

    def add(self, which: str, idx: Sequence[int], block: np.ndarray) -> None:
        for a, ia in enumerate(idx):
            for b, ib in enumerate(idx):
                if block[a, b] != 0.0:
                    self.rows[which].append(ia)
                    self.cols[which].append(ib)
                    self.vals[which].append(block[a, b])

    def parts(self) -> Parts:
        def mat(w: str) -> sp.csr_matrix:
            return sp.csr_matrix((self.vals[w], (self.rows[w], self.cols[w])),
                                 shape=(self.n, self.n))
        return Parts(mat("M"), mat("C"), mat("K"))


def _bar(k: float, m: float, h: float, lumped: bool) -> tuple[np.ndarray, np.ndarray]:
    K = (k / h) * np.array([[1.0, -1.0], [-1.0, 1.0]])
    consistent = (m * h / 6.0) * np.array([[2.0, 1.0], [1.0, 2.0]])
    return K, (m * h / 2.0) * np.eye(2) if lumped else consistent


# family -> (K, M, C) of an element over [node-1 DOFs, node-2 DOFs], from its section,
# the model, its length, lumped mass or not, and its static axial force [N]
ElementFn = Callable[[PipeSection | SpringSection, ModelDescription, float, bool, float],
                     tuple[np.ndarray, np.ndarray, np.ndarray]]


def _torsion_element(sec, model, h, lumped, axial_force=0.0):
    if isinstance(sec, SpringSection):
        return (sec.torsional_stiffness * np.array([[1.0, -1.0], [-1.0, 1.0]]),
                np.zeros((2, 2)),
                sec.torsional_damping * np.array([[1.0, -1.0], [-1.0, 1.0]]))
    p = pipe_properties(sec, model)
    K, M = _bar(p.torsional_stiffness, p.rotary_inertia_per_length, h, lumped)
    return K, M, np.zeros((2, 2))


def _axial_element(sec, model, h, lumped, axial_force=0.0):
    if isinstance(sec, SpringSection):
        return (sec.axial_stiffness * np.array([[1.0, -1.0], [-1.0, 1.0]]),
                np.zeros((2, 2)),
                sec.axial_damping * np.array([[1.0, -1.0], [-1.0, 1.0]]))
    p = pipe_properties(sec, model)
    K, M = _bar(p.axial_stiffness, p.mass_per_length, h, lumped)
    return K, M, np.zeros((2, 2))


def beam_matrices(ei: float, m: float, h: float, axial_force: float,
                  lumped: bool) -> tuple[np.ndarray, np.ndarray]:
    """(K_b + K_g, M_e) of one Euler-Bernoulli plane (see the module docstring); the
    lumped mass is the HRZ diagonal (m h / 2 and m h^3 / 78)."""
    K = (ei / h**3) * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    K = K + (axial_force / (30 * h)) * np.array(
        [[36, 3 * h, -36, 3 * h], [3 * h, 4 * h * h, -3 * h, -h * h],
         [-36, -3 * h, 36, -3 * h], [3 * h, -h * h, -3 * h, 4 * h * h]])
    if lumped:
        M = np.diag([m * h / 2, m * h**3 / 78, m * h / 2, m * h**3 / 78])
    else:
        M = (m * h / 420) * np.array(
            [[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
             [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    return K, M


def _lateral_element(sec, model, h, lumped, axial_force=0.0):
    K, M, C = np.zeros((8, 8)), np.zeros((8, 8)), np.zeros((8, 8))
    if isinstance(sec, SpringSection):  # a shear and a bending spring in each plane
        if sec.lateral_stiffness <= 0:
            raise InputError(None, "simulation.dofs",
                             f"lateral DOFs need a lateral_stiffness of the spring section "
                             f"{sec.name!r}")
        pairs = (((0, 4), sec.lateral_stiffness, sec.lateral_damping),
                 ((2, 6), sec.lateral_stiffness, sec.lateral_damping),
                 ((1, 5), sec.bending_stiffness, sec.bending_damping),
                 ((3, 7), sec.bending_stiffness, sec.bending_damping))
        for idx, k, c in pairs:
            for mat, v in ((K, k), (C, c)):
                mat[np.ix_(idx, idx)] = v * np.array([[1.0, -1.0], [-1.0, 1.0]])
        return K, M, C
    p = pipe_properties(sec, model)
    Kp, Mp = beam_matrices(p.bending_stiffness, p.mass_per_length, h, axial_force, lumped)
    for plane in ((0, 1, 4, 5), (2, 3, 6, 7)):  # [y1 ty1 z1 tz1 y2 ty2 z2 tz2]
        K[np.ix_(plane, plane)] = Kp
        M[np.ix_(plane, plane)] = Mp
    return K, M, C


def _rolling_element(sec, model, h, lumped, axial_force=0.0):
    """One plane of :func:`_lateral_element`: [s1 ts1 s2 ts2]."""
    K, M, C = _lateral_element(sec, model, h, lumped, axial_force)
    plane = [0, 1, 4, 5]
    return K[np.ix_(plane, plane)], M[np.ix_(plane, plane)], C[np.ix_(plane, plane)]


ELEMENTS: dict[str, ElementFn] = {"torsion": _torsion_element, "axial": _axial_element,
                                  "lateral": _lateral_element, "rolling": _rolling_element}


def _masses(model: ModelDescription, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(point masses at the nodes, mass of each element) [kg] (lumped, stabilisers, bit;
    pipe elements, springs massless)."""
    point = np.zeros(len(mesh.x))
    for lp in model.lumped:
        point[mesh.node_at(lp.at)] += lp.mass
    for st in model.stabilisers:
        point[mesh.node_at(st.at)] += st.mass
    point[mesh.bit_node] += model.bit.mass
    m_el = np.array([0.0 if isinstance(model.sections[el.section], SpringSection) else
                     pipe_properties(model.sections[el.section], model).mass_per_length
                     * el.length for el in mesh.elements])
    return point, m_el


def hole_geometry(model: ModelDescription, mesh: Mesh) -> HoleGeometry:
    """The hole's axis at ``mesh``: the straight hole of ``well.inclination``, or the
    path of ``well.survey`` (:mod:`hilmpc.well.geometry`), which must reach the bit."""
    if model.well.survey is None:
        return straight_hole(model.well.inclination, len(mesh.x), len(mesh.elements))
    path = cached_survey(model.well.survey)
    if mesh.x[-1] > path.md[-1] + 1e-6:
        raise InputError(model.well.survey, "well.survey",
                         f"the string reaches {mesh.x[-1]:g} m, below the survey's last "
                         f"station at {path.md[-1]:g} m MD")
    mid = np.array([mesh.x[el.node] + 0.5 * el.length for el in mesh.elements])
    return surveyed_hole(path, mesh.x, mid)


def buoyed_weight(model: ModelDescription) -> float:
    """The buoyed weight of the whole structure along the hole [N]:
    b g sum(m t_z) over pipe masses, lumped and stabiliser masses and the bit (t_z the
    cosine of the hole's inclination where each mass is)."""
    mesh = build_mesh(model)
    point, m_el = _masses(model, mesh)
    geo = hole_geometry(model, mesh)
    return float(buoyancy_factor(model) * model.gravity
                 * (point @ geo.node_tz + m_el @ geo.mid_tz))


def static_axial_force(model: ModelDescription, mesh: Mesh, weight_on_bit: float,
                       geometry: HoleGeometry | None = None) -> np.ndarray:
    """N at the middle of every element [N], tension positive: the buoyed weight of all
    that hangs below, along the hole (each mass times the cosine t_z of the hole's
    inclination where it is), less the WOB; the axial force of a string rotating in the
    hole, where the wall's friction acts on the spin, not along the string."""
    geo = geometry or hole_geometry(model, mesh)
    point, m_el = _masses(model, mesh)
    point, w_el = point * geo.node_tz, m_el * geo.mid_tz
    point_below = np.cumsum(point[::-1])[::-1]  # at node i and below
    el_below = np.concatenate([np.cumsum(w_el[::-1])[::-1][1:], [0.0]])  # below element k
    nodes = np.array([el.node for el in mesh.elements])
    return buoyancy_factor(model) * model.gravity \
        * (point_below[nodes + 1] + el_below + 0.5 * w_el) - weight_on_bit


def rayleigh_coefficients(ratio: float, f1: float, f2: float) -> tuple[float, float]:
    """(a, b) with zeta(w) = a / (2 w) + b w / 2 equal to ``ratio`` at f1 and f2 [Hz]."""
    w1, w2 = 2 * math.pi * f1, 2 * math.pi * f2
    return 2 * ratio * w1 * w2 / (w1 + w2), 2 * ratio / (w1 + w2)


def assemble(
    model: ModelDescription,
    dofs: Sequence[str] = ("torsion", "axial"),
    element_length: float | None = None,
    top: str = "drive",
    bottom: str = "free",
    rock_contact: bool = False,
    weight_on_bit: float = 0.0,
    axial_force: np.ndarray | None = None,
) -> FESystem:
    """Assemble M0 for a DOF set.

    top: ``drive`` (the model's top drive: constant speed constrains the rig angle, the
    others add drive inertia and, for ``pi_speed``, the PI law as spring ki and damper kp
    to the reference), ``clamped`` or ``free`` (modal analysis). The hook (axial DOF at the
    rig) follows the rate of penetration unless ``top == "free"``.
    bottom: ``free`` or ``clamped``; ``rock_contact`` adds the bit-rock axial contact
    spring and damper (WOB from axial dynamics). Lateral DOFs: the supports of
    ``model.well`` at the rig (unless ``top == "free"``) and at the bit (unless
    ``bottom == "clamped"``); ``weight_on_bit`` [N] sets their geometric stiffness
    (:func:`static_axial_force`), unless ``axial_force`` gives the force [N, tension
    positive] at the middle of every element (a string in a curved hole).
    """
    dofs = tuple(dofs)
    for d in dofs:
        if d not in DOF_FAMILIES:
            raise InputError(None, "dofs", f"unknown DOF family {d!r}")
    mesh = build_mesh(model, element_length)
    names = [n for fam in dofs for n in DOF_FAMILIES[fam]]
    per_node = len(names)
    n_all = per_node * len(mesh.x)

    def gidx(node: int, name: str) -> int:
        return node * per_node + names.index(name)

    string, bha, ref = _Builder(n_all), _Builder(n_all), _Builder(n_all)

    def comp(node: int) -> _Builder:
        return string if node < mesh.cut_node else bha

    lumped_mass = model.mesh.mass == "lumped"
    geometry = hole_geometry(model, mesh)
    if axial_force is None:  # recorded with any DOFs: a curved hole's wall needs it
        axial_force = static_axial_force(model, mesh, weight_on_bit, geometry)
    for el, n_ax in zip(mesh.elements, axial_force, strict=True):
        sec = model.sections[el.section]
        target = string if el.node < mesh.cut_node else bha
        for fam in dofs:
            K, M, C = ELEMENTS[fam](sec, model, el.length, lumped_mass, float(n_ax))
            fam_names = DOF_FAMILIES[fam]
            idx = [gidx(el.node, nm) for nm in fam_names] + \
                [gidx(el.node + 1, nm) for nm in fam_names]
            target.add("K", idx, K)
            target.add("M", idx, M)
            target.add("C", idx, C)

    def point(node: int, name: str, which: str, value: float, builder: _Builder) -> None:
        if name in names and value:
            builder.add(which, [gidx(node, name)], np.array([[value]]))

    def mass(node: int, value: float, builder: _Builder, lateral: float | None = None
             ) -> None:
        point(node, "u", "M", value, builder)
        for name in ("y", "z", "s"):
            point(node, name, "M", value if lateral is None else lateral, builder)

    for lp in model.lumped:
        node = mesh.node_at(lp.at)
        point(node, "theta", "M", lp.inertia, comp(node))
        mass(node, lp.mass, comp(node), lp.lateral_mass)
        point(node, "ty", "M", lp.tilt_inertia, comp(node))
        point(node, "tz", "M", lp.tilt_inertia, comp(node))
        point(node, "ts", "M", lp.tilt_inertia, comp(node))
        point(node, "theta", "C", lp.torsional_damping_to_ground, comp(node))
        point(node, "u", "C", lp.axial_damping_to_ground, comp(node))
        point(node, "theta", "K", lp.torsional_stiffness_to_ground, ref)
        point(node, "u", "K", lp.axial_stiffness_to_ground, ref)
    for st in model.stabilisers:
        node = mesh.node_at(st.at)
        point(node, "theta", "M", st.inertia, comp(node))
        mass(node, st.mass, comp(node))
    bit = mesh.bit_node
    point(bit, "theta", "M", model.bit.inertia, bha)
    mass(bit, model.bit.mass, bha)

    td = model.top_drive
    constrained: set[tuple[int, str]] = set()
    if top == "drive":
        if td.kind == "constant_speed":
            constrained.add((0, "theta"))
        else:
            point(0, "theta", "M", td.inertia, string if mesh.cut_node > 0 else bha)
            point(0, "theta", "C", td.damping, string if mesh.cut_node > 0 else bha)
            if td.kind == "pi_speed":
                point(0, "theta", "C", td.kp, ref)
                point(0, "theta", "K", td.ki, ref)
        constrained.add((0, "u"))
        constrained.update((0, n) for n in _supported(model.well.lateral_top)
                           if n in names)
    elif top == "clamped":
        constrained.update((0, n) for n in names)
    elif top == "free":
        if td.kind != "constant_speed":
            point(0, "theta", "M", td.inertia, string if mesh.cut_node > 0 else bha)
    else:
        raise ValueError(f"unknown top boundary {top!r}")
    if bottom == "clamped":
        constrained.update((bit, n) for n in names)
    elif bottom == "free":
        constrained.update((bit, n) for n in _supported(model.well.lateral_bottom)
                           if n in names)
    else:
        raise ValueError(f"unknown bottom boundary {bottom!r}")
    if rock_contact:
        point(bit, "u", "K", model.bit.rock_stiffness, ref)
        point(bit, "u", "C", model.bit.rock_damping, ref)

    components = {"string": string.parts(), "bha": bha.parts(), "reference": ref.parts()}
    a, b = rayleigh_coefficients(model.damping.rayleigh_ratio, *model.damping.rayleigh_frequencies)
    for key in ("string", "bha"):
        c = components[key]
        c.C = (c.C + a * c.M + b * c.K).tocsr()
    _add_viscous(model, mesh, names, gidx, components)

    all_labels = [(node, nm) for node in range(len(mesh.x)) for nm in names]
    # a slope that nothing touches (a spring section without bending stiffness ends in a
    # pin) is no DOF
    touched = np.zeros(n_all, dtype=bool)
    for p in components.values():
        for A in (p.M, p.C, p.K):
            touched |= np.asarray(abs(A).sum(axis=1)).ravel() > 0
    constrained.update(lab for i, lab in enumerate(all_labels)
                       if lab[1] in ("ty", "tz", "ts") and not touched[i])
    free = [i for i, lab in enumerate(all_labels) if lab not in constrained]
    sel = sp.csr_matrix((np.ones(len(free)), (np.arange(len(free)), free)),
                        shape=(len(free), n_all))

    def restrict(A: sp.csr_matrix) -> sp.csr_matrix:
        return (sel @ A @ sel.T).tocsr()

    comps_free = {k: Parts(restrict(p.M), restrict(p.C), restrict(p.K))
                  for k, p in components.items()}
    M = sum((p.M for p in comps_free.values()), sp.csr_matrix((len(free), len(free))))
    C = sum((p.C for p in comps_free.values()), sp.csr_matrix((len(free), len(free))))
    K = sum((p.K for p in comps_free.values()), sp.csr_matrix((len(free), len(free))))
    labels = [all_labels[i] for i in free]
    massless = [labels[i] for i in np.flatnonzero(M.diagonal() <= 0.0)]
    if massless:
        node, name = massless[0]
        raise InputError(None, "lumped",
                         f"the node at {mesh.x[node]:g} m has no {name} inertia/mass: "
                         "add a lumped inertia or mass there")
    if model.damping.modal_ratio > 0:  # on the relative motion, like the reference's parts
        Cm = sp.csr_matrix(modal_damping(M, K, model.damping.modal_ratio))
        comps_free["reference"].C = (comps_free["reference"].C + Cm).tocsr()
        components["reference"].C = (components["reference"].C + sel.T @ Cm @ sel).tocsr()
        C = (C + Cm).tocsr()
    return FESystem(mesh=mesh, dofs=dofs, labels=labels, M=M.tocsr(), C=C.tocsr(),
                    K=K.tocsr(), components=comps_free, model=model,
                    constrained=sorted(constrained), full_components=components,
                    all_labels=all_labels, selection=sel, geometry=geometry,
                    axial_force=np.asarray(axial_force, float))


def _supported(kind: str) -> tuple[str, ...]:
    """The lateral DOF names a support of ``kind`` holds, the rolling plane's with them."""
    held = LATERAL_SUPPORT[kind]
    return held + tuple(dict.fromkeys(ROLLING_NAMES[n] for n in held))


def modal_damping(M: sp.spmatrix, K: sp.spmatrix, ratio: float) -> np.ndarray:
    """C = M Phi diag(2 zeta w_i) Phi^T M: every undamped mode (K phi = w^2 M phi, Phi^T M
    Phi = I) damped by the ratio zeta alone (Phi^T C Phi = diag(2 zeta w_i)); modes of
    zero or negative stiffness (a rigid rotation, a span beyond buckling) get none. Dense,
    and non-local: it couples every DOF to every other, so no force through a cut holds
    its share."""
    Md, Kd = M.toarray(), K.toarray()
    w2, Phi = sla.eigh(Kd, Md)
    w = np.sqrt(np.clip(w2, 0.0, None))
    MPhi = Md @ Phi
    return (MPhi * (2.0 * ratio * w)) @ MPhi.T


def _add_viscous(model, mesh, names, gidx, components) -> None:
    """Distributed viscous drag (mud) on absolute velocity, lumped to the nodes."""
    dmp = model.damping
    n = components["string"].C.shape[0]
    diag = {"string": np.zeros(n), "bha": np.zeros(n)}
    for el in mesh.elements:
        key = "string" if el.node < mesh.cut_node else "bha"
        for name, c in (("theta", dmp.torsional_viscous), ("u", dmp.axial_viscous)):
            if name in names and c > 0:
                for node in (el.node, el.node + 1):
                    diag[key][gidx(node, name)] += 0.5 * c * el.length
    for key, d in diag.items():
        if d.any():
            components[key].C = (components[key].C + sp.diags(d)).tocsr()
