"""Gauss-Newton pieces of the contact Hessian, for the implicit solve.

A contact of overlap ``delta(q)`` with energy ``U(delta)`` has the Hessian
``U''(delta) grad(delta) grad(delta)^T + U'(delta) Hess(delta)``.  The first
(Gauss-Newton) part is positive semi-definite when ``U'' >= 0`` and is what
these kernels return, contact by contact: the stiffness ``k = U''`` (clamped
at zero where the adhesion of a cell-gel contact makes it negative) and the
gradient of the overlap with respect to the agents' translations and
rotation vectors, at fixed closest points (the closest points are stationary,
so that is the exact gradient)::

    rod i, rod j:   d delta = -e . (dx_i + dtheta_i x a_i) + e . (dx_j + dtheta_j x a_j)
    rod i, sphere:  d delta = -e . (dx_i + dtheta_i x a_i) + e . dy

with ``e`` the unit normal from the partner's closest point to the rod's
and ``a`` the lever arm from a centre to its closest point; so
``J_rod = -(e, a x e)``, ``J_partner = (e, a_j x e)``.
"""
import math

import numpy as np

from .._numba import JIT, njit
from .cellcell import segment_closest_regularised
from .geometry import fallback_normal
from .hertz import hertz_stiffness


@njit(**JIT)
def _rod_jacobian(J, c, sign, a, ex, ey, ez):
    """Row ``c`` of ``J``: ``sign (e, a x e)``, the gradient of the overlap
    with respect to ``(x, theta)`` of a rod with lever arm ``a``."""
    J[c, 0] = sign * ex
    J[c, 1] = sign * ey
    J[c, 2] = sign * ez
    J[c, 3] = sign * (a[1] * ez - a[2] * ey)
    J[c, 4] = sign * (a[2] * ex - a[0] * ez)
    J[c, 5] = sign * (a[0] * ey - a[1] * ex)


@njit(**JIT)
def cellcell_jacobians(x, u, h, r, A, B, delta_c, eps, offsets, nbr):
    """Rod-rod contacts of a half list: ``(i, j, k, Ji, Jj)``.

    ``i, j`` (M,) int64 the rods, ``k`` (M,) pN/um the stiffness
    ``dF/d delta`` of eq. (1), ``Ji, Jj`` (M, 6) the gradients of the
    overlap with respect to ``(x, theta)`` of each rod, at the regularised
    closest points of :func:`.cellcell.cellcell_forces` (``e = (p_i -
    p_j)/sqrt(G)``, as there).
    """
    m = nbr.shape[0]
    ii = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    kk = np.empty(m)
    Ji = np.empty((m, 6))
    Jj = np.empty((m, 6))
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            s, t = segment_closest_regularised(x[i, 0], x[i, 1], x[i, 2],
                                                  u[i, 0], u[i, 1], u[i, 2], h[i],
                                                  x[j, 0], x[j, 1], x[j, 2],
                                                  u[j, 0], u[j, 1], u[j, 2], h[j], eps)
            a = (s * u[i, 0], s * u[i, 1], s * u[i, 2])
            b = (t * u[j, 0], t * u[j, 1], t * u[j, 2])
            dx = x[i, 0] + a[0] - x[j, 0] - b[0]
            dy = x[i, 1] + a[1] - x[j, 1] - b[1]
            dz = x[i, 2] + a[2] - x[j, 2] - b[2]
            d2 = dx * dx + dy * dy + dz * dz
            dist = math.sqrt(d2 + eps * (s * s + t * t))
            delta = r[i] + r[j] - dist
            if delta <= 0.0:
                continue
            if d2 > 1e-24:
                ex, ey, ez = dx / dist, dy / dist, dz / dist
            else:
                ex, ey, ez = fallback_normal(u[i, 0], u[i, 1], u[i, 2],
                                             u[j, 0], u[j, 1], u[j, 2])
            ii[c] = i
            jj[c] = j
            kk[c] = hertz_stiffness(delta, A, B, delta_c)
            _rod_jacobian(Ji, c, -1.0, a, ex, ey, ez)
            _rod_jacobian(Jj, c, 1.0, b, ex, ey, ez)
            c += 1
    return ii[:c], jj[:c], kk[:c], Ji[:c], Jj[:c]


@njit(**JIT)
def cellgel_jacobians(x, u, h, r, xs, rs, E0, Ec, Rc, gamma, offsets, nbr):
    """Rod-sphere contacts of a cross list: ``(i, j, k, Jr, e)``.

    ``i`` the rods, ``j`` the spheres, ``k`` the stiffness of eq. (3)-(4)
    (Hertz minus ``pi gamma_cg R_eq``, clamped at zero), ``Jr`` (M, 6) the
    gradient of the overlap with respect to the rod's ``(x, theta)``, ``e``
    (M, 3) that with respect to the sphere's centre.
    """
    m = nbr.shape[0]
    ii = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    kk = np.empty(m)
    Jr = np.empty((m, 6))
    E = np.empty((m, 3))
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            s = (u[i, 0] * (xs[j, 0] - x[i, 0]) + u[i, 1] * (xs[j, 1] - x[i, 1])
                 + u[i, 2] * (xs[j, 2] - x[i, 2]))
            s = min(max(s, -h[i]), h[i])
            a = (s * u[i, 0], s * u[i, 1], s * u[i, 2])
            dx = x[i, 0] + a[0] - xs[j, 0]
            dy = x[i, 1] + a[1] - xs[j, 1]
            dz = x[i, 2] + a[2] - xs[j, 2]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            delta = r[i] + rs[j] - dist
            if delta <= 0.0:
                continue
            if dist > 1e-12:
                ex, ey, ez = dx / dist, dy / dist, dz / dist
            else:
                ex, ey, ez = fallback_normal(u[i, 0], u[i, 1], u[i, 2], 0.0, 0.0, 0.0)
            Req = 2.0 * rs[j] * r[i] / (r[i] + rs[j])
            sq = math.sqrt(Req)
            k = hertz_stiffness(delta, E0 * sq, Ec * sq, r[i] - Rc) - math.pi * gamma * Req
            ii[c] = i
            jj[c] = j
            kk[c] = max(k, 0.0)
            _rod_jacobian(Jr, c, -1.0, a, ex, ey, ez)
            E[c, 0] = ex
            E[c, 1] = ey
            E[c, 2] = ez
            c += 1
    return ii[:c], jj[:c], kk[:c], Jr[:c], E[:c]
