"""The static state of a string against the borehole wall.

The linear static state K q = f solves the string as if the hole had no wall: in an
inclined hole its lateral weight then bends it through the wall (the reference string at
1 deg: 4.7 m through 44 mm of clearance). With the wall's penalty springs of
:mod:`hilmpc.physics.contact` (per contact node the stiffness k, the clearance c, the gap
g = r - c, r = |(y, z)|) the static state minimises the potential

    P(q) = 1/2 q^T K q - f^T q + sum_i 1/2 k_i max(0, g_i)^2,

whose gradient K q - f + sum_i k_i max(0, g_i) n_i (n_i = (y_i, z_i) / r_i) is the force
balance with the wall's normal forces -k_i g_i n_i. It is found by Newton's method on the
gradient with the Hessian K + sum_i k_i [n_i n_i^T + (g_i / r_i)(I - n_i n_i^T)] (over the
nodes in contact), shifted by mu I where it is not a way down (the geometric stiffness of
a BHA compressed by the WOB makes K indefinite: the straight string would buckle, the
wall holds it, P stays bounded below but is not convex, and the minimum found is a local
one, the string on the side gravity pulls it to), and a backtracking line search on P;
the wall's friction does not act in a static state. Only the lateral DOFs (y, z and the
tilts) take part: the wall acts on them alone, and K does not couple them to the others.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hilmpc.errors import RunFailure
from hilmpc.physics.contact import WallContacts, normal_forces
from hilmpc.physics.fe import DOF_FAMILIES

LATERAL = DOF_FAMILIES["lateral"]
MAX_ITERATIONS = 100


def _contact_terms(wc: WallContacts, y: np.ndarray, z: np.ndarray):
    """(energy, force on (y, z), the 2x2 Hessians) of the wall's springs per node at
    rest: the normal force N = k max(0, g) of :func:`hilmpc.physics.contact.
    normal_forces` (the dynamics' own law), its energy N^2 / 2k and its derivative."""
    zero = ca.DM.zeros(len(y))
    N, ny, nz = (np.asarray(v, float).ravel()
                 for v in normal_forces(wc, ca.DM(y), ca.DM(z), zero, zero))
    k = wc.stiffness
    gap = N / k
    energy = 0.5 * float(np.sum(N * gap))
    r = np.hypot(y, z) + 1e-300
    a = gap / r  # the tangential stiffness share (0 out of contact)
    kt = np.where(N > 0, k, 0.0)
    hyy = kt * (ny * ny + a * (1 - ny * ny))
    hzz = kt * (nz * nz + a * (1 - nz * nz))
    hyz = kt * (ny * nz - a * ny * nz)
    return energy, N * ny, N * nz, (hyy, hzz, hyz)


def resting_normal_forces(fe, q: np.ndarray, wc: WallContacts) -> np.ndarray:
    """The wall's normal force [N] at each of ``wc.nodes`` in the state ``q`` of ``fe``
    at rest: the dynamics' law (:func:`hilmpc.physics.contact.normal_forces`,
    k max(0, r - c)) without velocity."""
    y = q[[fe.index(int(n), "y") for n in wc.nodes]]
    z = q[[fe.index(int(n), "z") for n in wc.nodes]]
    zero = ca.DM.zeros(len(y))
    return np.asarray(normal_forces(wc, ca.DM(y), ca.DM(z), zero, zero)[0], float).ravel()


def passes_wall(q: np.ndarray, labels: list[tuple[int, str]], wc: WallContacts) -> bool:
    """Whether a state ``q`` (entries named by ``labels``) puts a contact node beyond the
    wall's clearance."""
    index = {lab: i for i, lab in enumerate(labels)}
    y = np.array([q[index[(int(n), "y")]] for n in wc.nodes])
    z = np.array([q[index[(int(n), "z")]] for n in wc.nodes])
    return bool(np.any(np.hypot(y, z) > wc.clearance))


def wall_equilibrium(K: sp.spmatrix, f: np.ndarray, q_linear: np.ndarray,
                     labels: list[tuple[int, str]], wc: WallContacts,
                     tolerance: float = 1e-8,
                     start: np.ndarray | None = None,
                     max_iterations: int = MAX_ITERATIONS) -> np.ndarray:
    """The static state against the wall (module docstring) of the lateral DOFs of
    ``q_linear`` (K q = f; its other entries kept); ``labels`` the (node, DOF name) of
    each entry of q. Returns q_linear itself where no node passes the wall, unless a
    ``start`` (a full state whose lateral entries begin Newton's method: a structure
    whose K is singular, held laterally by the wall and its loads alone) is given; raises
    :class:`RunFailure` if Newton's method has not converged in ``max_iterations``."""
    index = {lab: i for i, lab in enumerate(labels)}
    lat = np.array([i for i, (_, nm) in enumerate(labels) if nm in LATERAL], int)
    iy = np.array([index[(int(n), "y")] for n in wc.nodes], int)
    iz = np.array([index[(int(n), "z")] for n in wc.nodes], int)
    q = np.asarray(q_linear, float).copy()
    if lat.size == 0 or (start is None and not passes_wall(q, labels, wc)):
        return q
    pos = {g: k for k, g in enumerate(lat)}
    ly, lz = np.array([pos[i] for i in iy]), np.array([pos[i] for i in iz])
    K_ll = sp.csr_matrix(K)[lat][:, lat].tocsc()
    f_l = np.asarray(f, float)[lat]  # K does not couple the lateral DOFs to the others
    # from the wall's centre (the linear state is far outside it), or the given start
    x = np.zeros(lat.size) if start is None else np.asarray(start, float)[lat].copy()

    def potential(x):
        e, fy, fz, hess = _contact_terms(wc, x[ly], x[lz])
        grad = K_ll @ x - f_l
        grad[ly] += fy
        grad[lz] += fz
        return 0.5 * float(x @ (K_ll @ x)) - float(f_l @ x) + e, grad, hess

    scale = max(float(np.abs(f_l).max()), 1.0)
    eye = sp.identity(lat.size, format="csc")
    mu = 0.0  # Levenberg's shift: K is indefinite where the WOB compresses the BHA
    p_old, grad, hess = potential(x)
    for _ in range(max_iterations):
        if np.abs(grad).max() <= tolerance * scale:
            break
        hyy, hzz, hyz = hess
        H = (K_ll + sp.csc_matrix(
            (np.concatenate([hyy, hzz, hyz, hyz]),
             (np.concatenate([ly, lz, ly, lz]), np.concatenate([ly, lz, lz, ly]))),
            shape=K_ll.shape)).tocsc()
        while True:
            step = -spla.spsolve((H + mu * eye).tocsc(), grad)
            slope = float(grad @ step)
            t = 1.0
            while slope < 0:  # backtracking (Armijo) on the potential
                p_new, g_new, h_new = potential(x + t * step)
                if p_new <= p_old + 1e-4 * t * slope:
                    break
                t *= 0.5
                if t < 1e-10:
                    slope = 0.0  # not a way down: shift the Hessian
            if slope < 0:
                break
            mu = max(10.0 * mu, 1.0)
        x, p_old, grad, hess = x + t * step, p_new, g_new, h_new
        mu *= 0.1
    else:
        raise RunFailure("the static state against the borehole wall did not converge in "
                         f"{max_iterations} Newton steps (residual "
                         f"{np.abs(grad).max() / scale:.1e} of the load)")
    q[lat] = x
    return q
