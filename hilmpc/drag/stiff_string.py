"""The stiff string's static state in a surveyed (curved) hole, and its torque and drag.

The FE string of :mod:`hilmpc.physics.fe` (Euler-Bernoulli beams in two planes, their
geometric stiffness from the axial force) is laid along the well path
(:class:`hilmpc.well.path.WellPath`), its top section lengthened so that the bit sits at
``bit_depth``. Its lateral DOFs (y, z and the tilts at every node, the tilt being dv/ds)
are displacements from the hole's axis in the frame of :mod:`hilmpc.well.geometry`
(carried along the path by parallel transport). In that frame the string's curvature is
the hole's, kappa = (t' . e1, t' . e2), plus v'', and its bending energy
1/2 EI int (kappa + v'')^2 ds gives, element by element (kappa at its middle), the nodal
moments EI kappa (+1 at its upper node, -1 at its lower one) of the hole's curvature
forcing a straight string into it; the element's own bending and geometric stiffness
act on v. The distributed lateral load is the soft string's (Johancsik et al.;
docs/physics.md): the buoyed weight's component across the hole, w e_z . e_i, and the
axial force pulling the string to the centre of the bend, F t' . e_i, lumped at the nodes by their
tributary lengths (the curvature's loads are the dynamics':
:func:`hilmpc.sim.loads.hole_curvature_loads`). The wall is the dynamics' penalty spring
at every node (:func:`hilmpc.physics.contact.wall_contacts`); the static state against it
is :func:`hilmpc.sim.wall_static.wall_equilibrium`. The frame is exact for a planar well
and neglects the coupling of the two planes through the path's torsion in a 3-D one.

The axial force and torque follow from the normal forces N_i at the nodes, from the bit
up as in the soft string: across each element F grows by w h t_z, across a node in
contact by sigma mu N_i, and the torque by rho mu N_i r_i (sigma, rho and mu per
operation and hole section as in :mod:`hilmpc.drag.torque_drag`; r_i the contact
radius). As the lateral state depends on F (its load F t' and its geometric stiffness),
lateral state and axial force are iterated to a fixed point, starting from the soft
string's F.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilmpc.config.schema import ModelDescription, PipeSection
from hilmpc.drag.torque_drag import ON_BOTTOM, OPERATIONS, StringLoads, torque_drag
from hilmpc.errors import InputError, RunFailure
from hilmpc.physics.contact import wall_contacts
from hilmpc.physics.fe import assemble
from hilmpc.physics.sections import buoyed_weight_per_length, pipe_properties
from hilmpc.sim.loads import hole_curvature_loads
from hilmpc.sim.wall_static import resting_normal_forces, wall_equilibrium
from hilmpc.well.geometry import HoleGeometry, surveyed_hole
from hilmpc.well.path import WellPath

NEWTON_STEPS = 2000  # the most Newton steps of one lateral static state


@dataclass(frozen=True)
class StiffStringState:
    """The static state along the string, nodes from the rig (first) to the bit (last):
    measured depth [m], effective axial force [N, tension positive] and torque [N*m]
    just above each node, the wall's normal force at each node [N], the lateral
    displacement from the hole's axis (e1, e2) [m]; per element its middle's measured
    depth [m] and bending moment (e1, e2) [N*m], EI (kappa + v'') there (v'' of the cubic
    element at its middle, (tilt_2 - tilt_1) / h); the fixed-point iterations taken."""

    md: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    element_md: np.ndarray
    bending_moment: np.ndarray
    iterations: int

    @property
    def hook_load(self) -> float:
        return float(self.force[0])

    @property
    def surface_torque(self) -> float:
        return float(self.torque[0])


def extended_model(model: ModelDescription, bit_depth: float) -> ModelDescription:
    """The model with its top section lengthened (or shortened) so that the string
    reaches from the surface to ``bit_depth`` [m MD]."""
    extra = bit_depth - model.total_length
    if model.sections[0].length + extra <= 0:
        below = model.total_length - model.sections[0].length
        raise InputError(None, "bit_depth", f"{bit_depth:g} m is shorter than the string "
                         f"below its top section ({below:g} m)")
    out = model.model_copy(deep=True)
    out.sections[0].length += extra
    if out.cut_position is not None:
        out.cut_position += extra
    return out


def stiff_string(well: WellPath, model: ModelDescription, bit_depth: float, operation: str,
                 mu_cased: float = 0.2, mu_open: float = 0.3, shoe: float = 0.0,
                 wob: float = 0.0, torque_on_bit: float = 0.0,
                 element_length: float | None = None, tolerance: float = 1e-7,
                 max_iterations: int = 60) -> StiffStringState:
    """The stiff string's static state of ``operation`` (one of
    :data:`hilmpc.drag.torque_drag.OPERATIONS`) with the bit at ``bit_depth`` (module
    docstring); arguments as :func:`hilmpc.drag.torque_drag.torque_drag`. Converged when
    the axial force changes by less than ``tolerance`` times its largest magnitude."""
    if operation not in OPERATIONS:
        raise ValueError(f"unknown operation {operation!r} ({', '.join(OPERATIONS)})")
    sigma, rho = OPERATIONS[operation]
    on_bottom = operation in ON_BOTTOM
    ext = extended_model(model, bit_depth)
    fe = assemble(ext, ("lateral",), element_length, top="drive", bottom="free")
    mesh = fe.mesh
    wc = wall_contacts(fe)
    x = mesh.x
    n_nodes = len(x)
    els = mesh.elements
    mid = np.array([mesh.x[e.node] + 0.5 * e.length for e in els])
    geo = surveyed_hole(well, x, mid)  # the path at the nodes and the elements' middles
    kappa, tz_mid = geo.mid_curvature, geo.mid_tz
    # per element: buoyed weight per length and bending stiffness; tributary lengths
    w_el = np.array([buoyed_weight_per_length(ext.sections[e.section], ext) for e in els])
    ei_el = np.array([_bending_stiffness(ext, e.section) for e in els])
    trib_w = np.zeros(n_nodes)  # tributary weight [N]
    for k, e in enumerate(els):
        for node in (e.node, e.node + 1):
            trib_w[node] += 0.5 * e.length * w_el[k]
    mu_node = np.where(x < shoe, mu_cased, mu_open)
    radius = np.zeros(n_nodes)
    radius[wc.nodes] = wc.radius
    # the start: the soft string's axial force
    soft = torque_drag(well, StringLoads.from_model(ext), bit_depth, operation,
                       mu_cased=mu_cased, mu_open=mu_open, shoe=shoe, wob=wob,
                       torque_on_bit=torque_on_bit)
    F_node = np.interp(x, soft.md[::-1], soft.force[::-1])
    start = np.zeros(fe.n)
    for it in range(1, max_iterations + 1):
        F_el = np.array([0.5 * (F_node[e.node] + F_node[e.node + 1]) for e in els])
        K = assemble(ext, ("lateral",), element_length, top="drive", bottom="free",
                     axial_force=F_el).K
        f = hole_curvature_loads(fe, F_node, geo) + _weight_loads(fe, geo, trib_w)
        # (to 1e-6 of the load: at 2.5 m elements rounding holds the residual near 1e-7;
        # a long string compressed near its buckling load takes Newton several hundred
        # shifted steps: the horizontal well's sliding case)
        q = wall_equilibrium(K, f, np.zeros(fe.n), fe.labels, wc, tolerance=1e-6,
                             start=start, max_iterations=NEWTON_STEPS)
        start = q
        y, z = _node_values(fe, q, "y"), _node_values(fe, q, "z")
        N = np.zeros(n_nodes)
        N[wc.nodes] = resting_normal_forces(fe, q, wc)
        # axial force and torque from the bit up
        F_new, T = np.zeros(n_nodes), np.zeros(n_nodes)
        F = -wob if on_bottom else 0.0
        Tq = torque_on_bit if (on_bottom and rho) else 0.0
        F += sigma * mu_node[-1] * N[-1]
        Tq += rho * mu_node[-1] * N[-1] * radius[-1]
        F_new[-1], T[-1] = F, Tq
        for k in range(len(els) - 1, -1, -1):
            e = els[k]
            F += w_el[k] * e.length * tz_mid[k]
            a = e.node
            F += sigma * mu_node[a] * N[a]
            Tq += rho * mu_node[a] * N[a] * radius[a]
            F_new[a], T[a] = F, Tq
        change = np.max(np.abs(F_new - F_node))
        F_node = F_new
        if change <= tolerance * max(np.max(np.abs(F_node)), 1.0):
            offset = np.column_stack([y, z])
            tilt = np.column_stack([_node_values(fe, q, "ty"), _node_values(fe, q, "tz")])
            a = np.array([e.node for e in els])
            h = np.array([e.length for e in els])[:, None]
            moment = ei_el[:, None] * (kappa + (tilt[a + 1] - tilt[a]) / h)
            return StiffStringState(x.copy(), F_node, T, N, offset, mid, moment, it)
    raise RunFailure(f"the stiff string's static state in the well did not converge in "
                     f"{max_iterations} iterations (axial force change {change:.3g} N)")


def _bending_stiffness(model: ModelDescription, section: int) -> float:
    """EI [N*m^2] of a pipe section; 0 for a spring section (no curvature moment)."""
    sec = model.sections[section]
    return pipe_properties(sec, model).bending_stiffness if isinstance(sec, PipeSection) \
        else 0.0


def _node_values(fe, q: np.ndarray, name: str) -> np.ndarray:
    out = np.zeros(len(fe.mesh.x))
    for node in range(len(out)):
        i = fe.index(node, name)
        if i is not None:
            out[node] = q[i]
    return out


def _weight_loads(fe, geo: HoleGeometry, trib_w: np.ndarray) -> np.ndarray:
    """The tributary buoyed weight across the hole, w (e_down . e_i), on y and z."""
    f = np.zeros(fe.n)
    for node in range(len(fe.mesh.x)):
        for plane, name in ((0, "y"), (1, "z")):
            i = fe.index(node, name)
            if i is not None:
                f[i] += trib_w[node] * geo.node_gravity[node, plane]
    return f
