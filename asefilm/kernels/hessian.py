"""Pieces of the contact Hessian, for the implicit solve's preconditioner.

A contact of overlap ``delta(q)`` with energy ``U(delta)`` has the Hessian
``U''(delta) grad(delta) grad(delta)^T + U'(delta) Hess(delta)``.

:func:`cellcell_jacobians` and :func:`cellgel_jacobians` return the first
(Gauss-Newton) part, positive semi-definite when ``U'' >= 0``, contact by
contact: the stiffness ``k = U''`` (clamped at zero where the adhesion of a
cell-gel contact makes it negative) and the gradient of the overlap with
respect to the agents' translations and rotation vectors, at fixed closest
points (the closest points are stationary, so that is the exact gradient)::

    rod i, rod j:   d delta = -e . (dx_i + dtheta_i x a_i) + e . (dx_j + dtheta_j x a_j)
    rod i, sphere:  d delta = -e . (dx_i + dtheta_i x a_i) + e . dy

with ``e`` the unit normal from the partner's closest point to the rod's
and ``a`` the lever arm from a centre to its closest point; so
``J_rod = -(e, a x e)``, ``J_partner = (e, a_j x e)``.

:func:`cellcell_hessians` and :func:`cellgel_hessians` return the whole
Hessian of each contact (both parts), its negative eigenvalues set to zero:
what the implicit solve uses by default (below).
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
# the rotational curvature of the pair up to 150x its drag over the step
# (measured on a 36 um G-I box at 100 kPa, 15 cells: a preconditioned
# Hessian with eigenvalues up to 160-460 at dt = 0.03 s, the largest on the
# rotations of a pair 1.4 deg apart; benchmarks/bench_solver.py).  These
# kernels return, contact by contact, the
# Hessian of the contact's energy with respect to the members' ``(x,
# theta)`` (``x`` only for a sphere), by central differences of its exact
# gradient (the closest points re-solved at each displaced state, so the
# motion of the contact point is in it), symmetrised and projected on the
# positive semi-definite cone (negative eigenvalues set to zero), so that
# their sum with the friction is positive definite.  Where the contact
# distance is below 1e3 steps (centre lines nearly crossing, far inside the
# hard core) the step shrinks to 1e-3 of it, so that the differences do not
# straddle the cone point of the distance (tested at 1e-4 and 1e-6 um).
# Below about 1e-7 um the round-off of the normal, 1e-16 / dist, spoils
# the differences (measured: the normal stiffness 2x too large at 1e-8 um,
# 340x at 1e-9 um);
# centre lines that close (an overlap of 2R - 1e-7 um) do not occur in a
# growth run.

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
def _displace(S, S0, col, d):
    """``S = S0`` with unknown ``col`` displaced by ``d``: the rows of ``S``
    alternate a centre (even rows, shifted along axis ``col % 3``) and a
    director (odd rows, rotated about that axis)."""
    S[:, :] = S0
    row = col // 3
    ax = col % 3
    if row % 2 == 0:
        S[row, ax] += d
    else:
        S[row, 0], S[row, 1], S[row, 2] = _rotated(S0[row, 0], S0[row, 1], S0[row, 2], ax, d)


#: the distance the rod-sphere gradient reports out of contact
R_NONE = math.inf


@njit(**JIT)
def _safe_step(step, dist):
    """The difference step at contact distance ``dist``: ``step``, or 1e-3
    ``dist`` where that is smaller (floored at 1e-12)."""
    return max(min(step, 1e-3 * dist), 1e-12)


@njit(**JIT)
def _nonzero(g):
    for a in range(g.shape[0]):
        if g[a] != 0.0:
            return True
    return False


@njit(**JIT)
def _cc_gradient(S, hi, ri, hj, rj, A, B, delta_c, sqrt_dc, eps, g):
    """Gradient (12,) of one rod-rod contact's energy with respect to
    ``(x_i, theta_i, x_j, theta_j)`` at the state ``S = (x_i, u_i, x_j, u_j)``
    (the same expressions as :func:`.cellcell.cellcell_forces`); zero out
    of contact.  Returns the contact distance."""
    g[:] = 0.0
    s, t = segment_closest_regularised(S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1], S[1, 2], hi,
                                       S[2, 0], S[2, 1], S[2, 2], S[3, 0], S[3, 1], S[3, 2], hj,
                                       eps)
    ax, ay, az = s * S[1, 0], s * S[1, 1], s * S[1, 2]
    bx, by, bz = t * S[3, 0], t * S[3, 1], t * S[3, 2]
    dx = S[0, 0] + ax - S[2, 0] - bx
    dy = S[0, 1] + ay - S[2, 1] - by
    dz = S[0, 2] + az - S[2, 2] - bz
    d2 = dx * dx + dy * dy + dz * dz
    dist = math.sqrt(d2 + eps * (s * s + t * t))
    delta = ri + rj - dist
    if delta <= 0.0:
        return dist
    _, f, _ = _hertz_efk(delta, A, B, delta_c, sqrt_dc)
    if d2 > 1e-24:
        ex, ey, ez = dx / dist, dy / dist, dz / dist
    else:
        ex, ey, ez = fallback_normal(S[1, 0], S[1, 1], S[1, 2], S[3, 0], S[3, 1], S[3, 2])
    fx, fy, fz = f * ex, f * ey, f * ez
    g[0], g[1], g[2] = -fx, -fy, -fz
    g[3] = -(ay * fz - az * fy)
    g[4] = -(az * fx - ax * fz)
    g[5] = -(ax * fy - ay * fx)
    g[6], g[7], g[8] = fx, fy, fz
    g[9] = by * fz - bz * fy
    g[10] = bz * fx - bx * fz
    g[11] = bx * fy - by * fx
    return dist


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
    S0 = np.empty((4, 3))
    S = np.empty((4, 3))
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            S0[0], S0[1], S0[2], S0[3] = x[i], u[i], x[j], u[j]
            dist = _cc_gradient(S0, h[i], r[i], h[j], r[j], A, B, delta_c, sqrt_dc, eps, gp)
            if not _nonzero(gp):
                continue
            hstep = _safe_step(step, dist)
            for col in range(12):
                _displace(S, S0, col, hstep)
                _cc_gradient(S, h[i], r[i], h[j], r[j], A, B, delta_c, sqrt_dc, eps, gp)
                _displace(S, S0, col, -hstep)
                _cc_gradient(S, h[i], r[i], h[j], r[j], A, B, delta_c, sqrt_dc, eps, gm)
                H[c, :, col] = (gp - gm) / (2.0 * hstep)
            _psd_sym(H[c])
            ii[c] = i
            jj[c] = j
            c += 1
    return ii[:c], jj[:c], H[:c]


@njit(**JIT)
def _cg_gradient(S, hi, ri, rs, E0, Ec, Rc, gamma, g):
    """Gradient (9,) of one rod-sphere contact's energy with respect to
    ``(x_i, theta_i, y)`` at the state ``S = (x_i, u_i, y)``
    (:func:`.cellgel.cellgel_pair`); zero out of contact.  Returns the
    distance from the sphere's centre to the axis segment (inf out of
    contact)."""
    g[:] = 0.0
    t, e, f, ex, ey, ez, s, delta = cellgel_pair(S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1],
                                                 S[1, 2], hi, ri, S[2, 0], S[2, 1], S[2, 2], rs,
                                                 E0, Ec, Rc, gamma)
    if not t:
        return R_NONE
    ax, ay, az = s * S[1, 0], s * S[1, 1], s * S[1, 2]
    fx, fy, fz = f * ex, f * ey, f * ez
    g[0], g[1], g[2] = -fx, -fy, -fz
    g[3] = -(ay * fz - az * fy)
    g[4] = -(az * fx - ax * fz)
    g[5] = -(ax * fy - ay * fx)
    g[6], g[7], g[8] = fx, fy, fz
    return ri + rs - delta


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
    S0 = np.empty((3, 3))
    S = np.empty((3, 3))
    c = 0
    for i in range(x.shape[0]):
        for q in range(offsets[i], offsets[i + 1]):
            j = nbr[q]
            S0[0], S0[1], S0[2] = x[i], u[i], xs[j]
            dist = _cg_gradient(S0, h[i], r[i], rs[j], E0, Ec, Rc, gamma, gp)
            if not _nonzero(gp):
                continue
            hstep = _safe_step(step, dist)
            for col in range(9):
                _displace(S, S0, col, hstep)
                _cg_gradient(S, h[i], r[i], rs[j], E0, Ec, Rc, gamma, gp)
                _displace(S, S0, col, -hstep)
                _cg_gradient(S, h[i], r[i], rs[j], E0, Ec, Rc, gamma, gm)
                H[c, :, col] = (gp - gm) / (2.0 * hstep)
            _psd_sym(H[c])
            ii[c] = i
            jj[c] = j
            c += 1
    return ii[:c], jj[:c], H[:c]
