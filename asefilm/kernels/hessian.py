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
from .cellcell import _hertz_efk, segment_closest_regularised
from .cellgel import cellgel_pair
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


# ----------------------------------------------------------------------
# The exact Hessian of each contact, for the preconditioner of the solve.
#
# The Gauss-Newton part above misses ``U'(delta) Hess(delta)``, which in a
# stiff gel is not small: contacts carry 1e3-1e4 pN, and for two nearly
# parallel rods the closest points run along the rods as the relative angle
# changes (their place goes like 1/theta^2), so that the curvature of the
# overlap with respect to the rotations is of order ``h^2/(d theta^2)`` and
# the rotational curvature of the pair 10-100x its drag over the step
# (measured on a 36 um G-I box at 100 kPa, 15 cells: a preconditioned
# Hessian with eigenvalues up to 160 at dt = 0.03 s, on the rotations of a
# pair 1.4 deg apart).  These kernels return, contact by contact, the
# Hessian of the contact's energy with respect to the members' ``(x,
# theta)`` (``x`` only for a sphere), by central differences of its exact
# gradient (the closest points re-solved at each displaced state, so the
# motion of the contact point is in it), symmetrised and projected on the
# positive semi-definite cone (negative eigenvalues set to zero), so that
# their sum with the friction is positive definite.

@njit(**JIT)
def _rotated(u0, u1, u2, axis, ang):
    """``u`` rotated by ``ang`` about the coordinate axis ``axis`` (Rodrigues)."""
    c = math.cos(ang)
    s = math.sin(ang)
    if axis == 0:
        return u0, c * u1 - s * u2, s * u1 + c * u2
    if axis == 1:
        return c * u0 + s * u2, u1, -s * u0 + c * u2
    return c * u0 - s * u1, s * u0 + c * u1, u2


@njit(**JIT)
def _cc_gradient(xi, ui, hi, ri, xj, uj, hj, rj, A, B, delta_c, sqrt_dc, eps, g):
    """Gradient (12,) of one rod-rod contact's energy with respect to
    ``(x_i, theta_i, x_j, theta_j)`` (the same expressions as
    :func:`.cellcell.cellcell_forces`); zero out of contact."""
    for a in range(12):
        g[a] = 0.0
    s, t = segment_closest_regularised(xi[0], xi[1], xi[2], ui[0], ui[1], ui[2], hi,
                                       xj[0], xj[1], xj[2], uj[0], uj[1], uj[2], hj, eps)
    ax, ay, az = s * ui[0], s * ui[1], s * ui[2]
    bx, by, bz = t * uj[0], t * uj[1], t * uj[2]
    dx = xi[0] + ax - xj[0] - bx
    dy = xi[1] + ay - xj[1] - by
    dz = xi[2] + az - xj[2] - bz
    d2 = dx * dx + dy * dy + dz * dz
    dist = math.sqrt(d2 + eps * (s * s + t * t))
    delta = ri + rj - dist
    if delta <= 0.0:
        return
    _, f, _ = _hertz_efk(delta, A, B, delta_c, sqrt_dc)
    if d2 > 1e-24:
        ex, ey, ez = dx / dist, dy / dist, dz / dist
    else:
        ex, ey, ez = fallback_normal(ui[0], ui[1], ui[2], uj[0], uj[1], uj[2])
    fx, fy, fz = f * ex, f * ey, f * ez
    g[0], g[1], g[2] = -fx, -fy, -fz
    g[3] = -(ay * fz - az * fy)
    g[4] = -(az * fx - ax * fz)
    g[5] = -(ax * fy - ay * fx)
    g[6], g[7], g[8] = fx, fy, fz
    g[9] = by * fz - bz * fy
    g[10] = bz * fx - bx * fz
    g[11] = bx * fy - by * fx


@njit(**JIT)
def _psd_sym(H):
    """``H`` symmetrised and its negative eigenvalues set to zero, in place."""
    n = H.shape[0]
    S = 0.5 * (H + H.T)
    w, V = np.linalg.eigh(S)
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for m in range(n):
                if w[m] > 0.0:
                    acc += V[a, m] * w[m] * V[b, m]
            H[a, b] = acc


@njit(**JIT)
def cellcell_hessians(x, u, h, r, A, B, delta_c, eps, offsets, nbr, step):
    """Rod-rod contacts of a half list: ``(i, j, H)``, ``H`` (M, 12, 12) the
    positive semi-definite part of the Hessian of each contact's energy with
    respect to ``(x_i, theta_i, x_j, theta_j)`` (central differences of
    :func:`_cc_gradient` with ``step`` um and rad; rotations of the
    directors about the coordinate axes)."""
    m = nbr.shape[0]
    ii = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    H = np.zeros((m, 12, 12))
    sqrt_dc = math.sqrt(delta_c)
    gp = np.empty(12)
    gm = np.empty(12)
    xi = np.empty(3)
    ui = np.empty(3)
    xj = np.empty(3)
    uj = np.empty(3)
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            for a in range(3):
                xi[a], ui[a], xj[a], uj[a] = x[i, a], u[i, a], x[j, a], u[j, a]
            _cc_gradient(xi, ui, h[i], r[i], xj, uj, h[j], r[j], A, B, delta_c, sqrt_dc,
                         eps, gp)
            touching = False
            for a in range(12):
                if gp[a] != 0.0:
                    touching = True
            if not touching:
                continue
            for col in range(12):
                for sgn in (1.0, -1.0):
                    g = gp if sgn > 0 else gm
                    for a in range(3):
                        xi[a], ui[a], xj[a], uj[a] = x[i, a], u[i, a], x[j, a], u[j, a]
                    blk = col // 3
                    ax = col % 3
                    if blk == 0:
                        xi[ax] += sgn * step
                    elif blk == 1:
                        ui[0], ui[1], ui[2] = _rotated(u[i, 0], u[i, 1], u[i, 2], ax, sgn * step)
                    elif blk == 2:
                        xj[ax] += sgn * step
                    else:
                        uj[0], uj[1], uj[2] = _rotated(u[j, 0], u[j, 1], u[j, 2], ax, sgn * step)
                    _cc_gradient(xi, ui, h[i], r[i], xj, uj, h[j], r[j], A, B, delta_c,
                                 sqrt_dc, eps, g)
                for a in range(12):
                    H[c, a, col] = (gp[a] - gm[a]) / (2.0 * step)
            _psd_sym(H[c])
            ii[c] = i
            jj[c] = j
            c += 1
    return ii[:c], jj[:c], H[:c]


@njit(**JIT)
def _cg_gradient(xi, ui, hi, ri, y, rs, E0, Ec, Rc, gamma, g):
    """Gradient (9,) of one rod-sphere contact's energy with respect to
    ``(x_i, theta_i, y)`` (:func:`.cellgel.cellgel_pair`); zero out of contact."""
    for a in range(9):
        g[a] = 0.0
    t, e, f, ex, ey, ez, s, delta = cellgel_pair(xi[0], xi[1], xi[2], ui[0], ui[1], ui[2],
                                                 hi, ri, y[0], y[1], y[2], rs, E0, Ec, Rc,
                                                 gamma)
    if not t:
        return
    ax, ay, az = s * ui[0], s * ui[1], s * ui[2]
    fx, fy, fz = f * ex, f * ey, f * ez
    g[0], g[1], g[2] = -fx, -fy, -fz
    g[3] = -(ay * fz - az * fy)
    g[4] = -(az * fx - ax * fz)
    g[5] = -(ax * fy - ay * fx)
    g[6], g[7], g[8] = fx, fy, fz


@njit(**JIT)
def cellgel_hessians(x, u, h, r, xs, rs, E0, Ec, Rc, gamma, offsets, nbr, step):
    """Rod-sphere contacts of a cross list: ``(i, j, H)``, ``H`` (M, 9, 9) the
    positive semi-definite part of the Hessian of each contact's energy
    (repulsion and adhesion) with respect to ``(x_i, theta_i, y_j)``, as
    :func:`cellcell_hessians`."""
    m = nbr.shape[0]
    ii = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    H = np.zeros((m, 9, 9))
    gp = np.empty(9)
    gm = np.empty(9)
    xi = np.empty(3)
    ui = np.empty(3)
    y = np.empty(3)
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            for a in range(3):
                xi[a], ui[a], y[a] = x[i, a], u[i, a], xs[j, a]
            _cg_gradient(xi, ui, h[i], r[i], y, rs[j], E0, Ec, Rc, gamma, gp)
            touching = False
            for a in range(9):
                if gp[a] != 0.0:
                    touching = True
            if not touching:
                continue
            for col in range(9):
                for sgn in (1.0, -1.0):
                    g = gp if sgn > 0 else gm
                    for a in range(3):
                        xi[a], ui[a], y[a] = x[i, a], u[i, a], xs[j, a]
                    blk = col // 3
                    ax = col % 3
                    if blk == 0:
                        xi[ax] += sgn * step
                    elif blk == 1:
                        ui[0], ui[1], ui[2] = _rotated(u[i, 0], u[i, 1], u[i, 2], ax, sgn * step)
                    else:
                        y[ax] += sgn * step
                    _cg_gradient(xi, ui, h[i], r[i], y, rs[j], E0, Ec, Rc, gamma, g)
                for a in range(9):
                    H[c, a, col] = (gp[a] - gm[a]) / (2.0 * step)
            _psd_sym(H[c])
            ii[c] = i
            jj[c] = j
            c += 1
    return ii[:c], jj[:c], H[:c]
