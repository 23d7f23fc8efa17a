"""Gel-gel kernels: harmonic bonds, harmonic bond angles, network building.

Energies (paper, supplementary text, "Gel-gel interactions")::

    E_2 = sum_b  k_b/2 (xi_b - xi0_b)^2          xi_b = |x_i - x_j|
    E_3 = sum_a  k_a/2 (zeta_a - zeta0_a)^2      zeta_a = angle i-j-k at vertex j

Forces are the exact negative gradients.  Per-agent virials follow the
convention of the whole engine (:mod:`asefilm.kernels.cellcell`): each term
``t`` with members ``m`` and centroid ``c_t`` (the bond midpoint, the
triangle centroid) gives member ``m`` the share ``(c_t - x_m) (x) f_m``.
Because the forces of a term sum to zero, the shares of one term sum to
``-sum_m x_m (x) f_m``, the exact virial of the term, independent of the
origin; ``W_i / V_i`` is then a stress positive in tension, as for the
calculator's ``virials``.

Kernels take arrays and return arrays.  Terms are split into ``bounds``
ranges, one per thread, each with a private accumulation buffer (one
record ``fx fy fz e`` per agent, a single cache line) that is summed in a
second pass, so the parallel variants are race-free.  The angle kernel
keeps the vertex's force in registers along a run of angles that share it.
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange


def term_bounds(nterms: int, nchunks: int) -> np.ndarray:
    """Split ``nterms`` terms into ``nchunks`` contiguous ranges (int64, nchunks+1)."""
    nchunks = max(1, int(nchunks))
    return np.linspace(0, int(nterms), nchunks + 1).astype(np.int64)


@dual
def bond_forces(x, bonds, rest, k, bounds, want_virial):
    """Harmonic bonds ``k/2 (|x_i - x_j| - rest)^2``.

    Parameters
    ----------
    x : (G, 3) float64, um
        Positions.
    bonds : (B, 2) int64
        Atom indices ``i, j`` of each bond.
    rest : (B,) float64, um
        Rest lengths.
    k : (B,) float64, pN/um
        Bond stiffnesses.
    bounds : (nchunks+1,) int64
        Bond ranges, one per thread (:func:`term_bounds`).
    want_virial : bool
        Also compute the per-agent virials.

    Returns
    -------
    energies (G,) pN um (half of each bond to each end), forces (G, 3) pN,
    virials (G, 3, 3) pN um (shape (0, 3, 3) unless ``want_virial``).
    """
    n = x.shape[0]
    nch = bounds.shape[0] - 1
    nv = n if want_virial else 0
    acc = np.zeros((nch, n, 4))  # fx fy fz e: one record per agent
    Wb = np.zeros((nch, nv, 3, 3))
    for c in prange(nch):
        Ac = acc[c]
        for b in range(bounds[c], bounds[c + 1]):
            i = bonds[b, 0]
            j = bonds[b, 1]
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            dz = x[i, 2] - x[j, 2]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            s = r - rest[b]
            e = 0.5 * k[b] * s * s
            if r > 0.0:
                g = -k[b] * s / r  # force on i = g * (x_i - x_j)
            else:  # coincident ends: no direction, the force is a subgradient 0
                g = 0.0
            fx = g * dx
            fy = g * dy
            fz = g * dz
            Ac[i, 0] += fx
            Ac[i, 1] += fy
            Ac[i, 2] += fz
            Ac[i, 3] += 0.5 * e
            Ac[j, 0] -= fx
            Ac[j, 1] -= fy
            Ac[j, 2] -= fz
            Ac[j, 3] += 0.5 * e
            if want_virial:
                # (c - x_i) (x) f_i = (-d/2) (x) f ; (c - x_j) (x) (-f) = same
                d = (dx, dy, dz)
                f = (fx, fy, fz)
                for a in range(3):
                    for q in range(3):
                        w = -0.5 * d[a] * f[q]
                        Wb[c, i, a, q] += w
                        Wb[c, j, a, q] += w
    E = np.empty(n)
    F = np.empty((n, 3))
    W = np.zeros((nv, 3, 3))
    for i in prange(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for c in range(nch):
            s0 += acc[c, i, 0]
            s1 += acc[c, i, 1]
            s2 += acc[c, i, 2]
            s3 += acc[c, i, 3]
        F[i, 0] = s0
        F[i, 1] = s1
        F[i, 2] = s2
        E[i] = s3
        if want_virial:
            for c in range(nch):
                for a in range(3):
                    for q in range(3):
                        W[i, a, q] += Wb[c, i, a, q]
    return E, F, W


@njit(**JIT)
def _perp_unit(ax, ay, az):
    """A unit vector perpendicular to (ax, ay, az) (any non-zero vector)."""
    # cross with the coordinate axis least aligned with a
    if abs(ax) <= abs(ay) and abs(ax) <= abs(az):
        px, py, pz = 0.0, az, -ay
    elif abs(ay) <= abs(az):
        px, py, pz = -az, 0.0, ax
    else:
        px, py, pz = ay, -ax, 0.0
    nn = math.sqrt(px * px + py * py + pz * pz)
    return px / nn, py / nn, pz / nn


#: arms of one vertex held at once by :func:`angle_forces`; a vertex with
#: more arms, or more than ``_MAX_RUN`` consecutive angles, is done in parts
_MAX_ARMS = 32
_MAX_RUN = 512

# atan on [0, inf): Cephes ``atan`` (S. L. Moshier), a rational approximation
# after reduction to |x| <= 0.66, peak relative error 1.8e-16 in float64
_T3P8 = 2.41421356237309504880  # tan(3 pi/8)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)
_PIO2 = 1.57079632679489661923
_PIO4 = 0.78539816339744830962


@njit(**JIT)
def _atan_nonneg(t):
    """``atan(t)`` for ``t >= 0`` (rad), Cephes' rational approximation."""
    if t > _T3P8:
        y = _PIO2
        t = -1.0 / t
        mb = _MOREBITS
    elif t <= 0.66:
        y = 0.0
        mb = 0.0
    else:
        y = _PIO4
        t = (t - 1.0) / (t + 1.0)
        mb = 0.5 * _MOREBITS
    z = t * t
    pz = ((((-8.750608600031904122785e-1 * z - 1.615753718733365076637e1) * z
            - 7.500855792314704667340e1) * z - 1.228866684490136173410e2) * z
          - 6.485021904942025371773e1)
    qz = (((((z + 2.485846490142306297962e1) * z + 1.650270098316988542046e2) * z
            + 4.328810604912902668951e2) * z + 4.853903996359136964868e2) * z
          + 1.945506571482613964425e2)
    return y + ((t * (z * pz / qz) + t) + mb)


@njit(**JIT)
def _angle_of(cs, sn):
    """``atan2(sn, cs)`` in ``[0, pi]`` for ``sn >= 0`` (rad), within 2 ulp.

    Near 0 and pi the result keeps the relative precision of ``sn``.
    """
    if cs > 0.0:
        return _atan_nonneg(sn / cs)
    if cs < 0.0:
        return (math.pi - _atan_nonneg(sn / -cs)) + 2.0 * _MOREBITS
    return _PIO2 if sn > 0.0 else 0.0


@njit(**JIT)
def _arm(x, i, j):
    """The arm ``x_i - x_j`` (um), its unit vector and inverse length (1/um).

    A zero arm has a zero unit vector and inverse length 0.
    """
    ax = x[i, 0] - x[j, 0]
    ay = x[i, 1] - x[j, 1]
    az = x[i, 2] - x[j, 2]
    r = math.sqrt(ax * ax + ay * ay + az * az)
    il = 1.0 / r if r > 0.0 else 0.0
    return ax, ay, az, ax * il, ay * il, az * il, il


@njit(**JIT)
def _angle_between(ux, uy, uz, vx, vy, vz):
    """Angle of unit vectors ``u``, ``v``: ``zeta``, ``cos zeta``, ``|v - cos u|``.

    ``zeta = atan2(|v - (u.v) u|, u.v)``: the perpendicular part of ``v``
    keeps full relative precision near 0 and pi, like ``|u x v|``.  Every
    angle of this module goes through here, so the rest angles of a
    prepared network and the angles of :func:`angle_forces` at the same
    positions agree bit for bit (stress-free networks give exactly zero).
    """
    cs = ux * vx + uy * vy + uz * vz
    wx = vx - cs * ux
    wy = vy - cs * uy
    wz = vz - cs * uz
    sn = math.sqrt(wx * wx + wy * wy + wz * wz)
    return _angle_of(cs, sn), cs, sn, wx, wy, wz


@njit(**JIT)
def _find(arms, na, i):
    """Slot of atom ``i`` among ``arms[:na]``, or ``na`` when absent."""
    for s in range(na):
        if arms[s] == i:
            return s
    return na


@dual
def angle_forces(x, angles, rest, k, bounds, want_virial):
    """Harmonic bond angles ``k/2 (zeta - rest)^2``, zeta the angle i-j-k at j.

    With unit arms ``u = a/|a|``, ``v = b/|b|`` (``a = x_i - x_j``,
    ``b = x_k - x_j``) and ``w = v - (u.v) u``, ``zeta = atan2(|w|, u.v)``
    is accurate at every angle (:func:`_angle_between`).  The gradient is
    ``d zeta/d x_i = -(n x u)/|a|``, ``d zeta/d x_k = -(v x n)/|b|`` with the
    unit normal ``n`` of the plane of the angle; ``n x u = w/|w|`` and
    ``v x n = (u - (u.v) v)/|w|``, so near-collinear configurations (zeta
    near 0 or pi) give finite forces and no NaN.  Exactly collinear
    (``|w| <= 1e-14``), where zeta is not differentiable, a fixed
    perpendicular of ``u`` serves as ``n`` for both arms: the forces are then
    a one-sided derivative, still summing to zero with zero torque.  An
    angle with a member on the vertex has the angle 0 and no force.

    The angles are taken in runs of consecutive terms with the same vertex
    (:func:`build_angles` sorts by vertex; any order is correct, sorted is
    fast): the arms of a run are loaded, normalised and scattered once,
    the angles of the run use only their unit vectors.

    Parameters
    ----------
    x : (G, 3) float64, um
        Positions.
    angles : (A, 3) int64
        Atom indices ``i, j, k``; ``j`` is the vertex.
    rest : (A,) float64, rad
        Rest angles.
    k : (A,) float64, pN um/rad^2
        Angle stiffnesses.
    bounds : (nchunks+1,) int64
        Angle ranges, one per thread (:func:`term_bounds`).
    want_virial : bool
        Also compute the per-agent virials (centroid convention).

    Returns
    -------
    energies (G,) pN um (a third of each term to each member), forces
    (G, 3) pN, virials (G, 3, 3) pN um (shape (0, 3, 3) unless ``want_virial``).
    """
    n = x.shape[0]
    nch = bounds.shape[0] - 1
    nv = n if want_virial else 0
    acc = np.zeros((nch, n, 4))  # fx fy fz e: one record per agent
    Wb = np.zeros((nch, nv, 3, 3))
    third = 1.0 / 3.0
    for c in prange(nch):
        Ac = acc[c]
        arms = np.empty(_MAX_ARMS, np.int64)
        U = np.empty((_MAX_ARMS, 8))  # ax ay az ux uy uz 1/|a|, per arm of the run
        Fa = np.empty((_MAX_ARMS, 4))  # fx fy fz e of the arms' ends
        Wa = np.empty((_MAX_ARMS if want_virial else 0, 3, 3))
        Wv = np.empty((3, 3))
        slots = np.empty((_MAX_RUN, 2), np.int64)
        t0 = bounds[c]
        end = bounds[c + 1]
        while t0 < end:
            # a run of angles at the vertex j, their arms in slots 0..na-1
            j = angles[t0, 1]
            na = 0
            t1 = t0
            while t1 < end and t1 - t0 < _MAX_RUN and angles[t1, 1] == j:
                p = _find(arms, na, angles[t1, 0])
                if p == na:
                    if na == _MAX_ARMS:
                        break
                    arms[na] = angles[t1, 0]
                    na += 1
                q = _find(arms, na, angles[t1, 2])
                if q == na:
                    if na == _MAX_ARMS:
                        break
                    arms[na] = angles[t1, 2]
                    na += 1
                slots[t1 - t0, 0] = p
                slots[t1 - t0, 1] = q
                t1 += 1
            for s in range(na):
                ax, ay, az, ux, uy, uz, il = _arm(x, arms[s], j)
                U[s, 0] = ax
                U[s, 1] = ay
                U[s, 2] = az
                U[s, 3] = ux
                U[s, 4] = uy
                U[s, 5] = uz
                U[s, 6] = il
                Fa[s, 0] = 0.0
                Fa[s, 1] = 0.0
                Fa[s, 2] = 0.0
                Fa[s, 3] = 0.0
                if want_virial:
                    Wa[s] = 0.0
            vx = 0.0
            vy = 0.0
            vz = 0.0
            ve = 0.0
            if want_virial:
                Wv[:] = 0.0
            for t in range(t0, t1):
                p = slots[t - t0, 0]
                q = slots[t - t0, 1]
                ilp = U[p, 6]
                ilq = U[q, 6]
                ux = U[p, 3]
                uy = U[p, 4]
                uz = U[p, 5]
                wx = U[q, 3]
                wy = U[q, 4]
                wz = U[q, 5]
                if ilp == 0.0 or ilq == 0.0:
                    # a member on the vertex: the angle is undefined, taken as 0
                    s_ = 0.0 - rest[t]
                    et = third * (0.5 * k[t] * s_ * s_)
                    Fa[p, 3] += et
                    Fa[q, 3] += et
                    ve += et
                    continue
                zeta, cs, sn, px, py, pz = _angle_between(ux, uy, uz, wx, wy, wz)
                s_ = zeta - rest[t]
                et = third * (0.5 * k[t] * s_ * s_)
                Fa[p, 3] += et
                Fa[q, 3] += et
                ve += et
                h = k[t] * s_
                if sn > 1e-14:
                    # f_i = k s (n x u)/|a| = k s w/(|w| |a|); f_k = k s (u - cs v)/(|w| |b|)
                    h /= sn
                    gi = h * ilp
                    gk = h * ilq
                    fix = gi * px
                    fiy = gi * py
                    fiz = gi * pz
                    fkx = gk * (ux - cs * wx)
                    fky = gk * (uy - cs * wy)
                    fkz = gk * (uz - cs * wz)
                else:
                    nx, ny, nz = _perp_unit(ux, uy, uz)
                    gi = h * ilp
                    gk = h * ilq
                    fix = gi * (ny * uz - nz * uy)
                    fiy = gi * (nz * ux - nx * uz)
                    fiz = gi * (nx * uy - ny * ux)
                    fkx = gk * (wy * nz - wz * ny)
                    fky = gk * (wz * nx - wx * nz)
                    fkz = gk * (wx * ny - wy * nx)
                Fa[p, 0] += fix
                Fa[p, 1] += fiy
                Fa[p, 2] += fiz
                Fa[q, 0] += fkx
                Fa[q, 1] += fky
                Fa[q, 2] += fkz
                vx -= fix + fkx
                vy -= fiy + fky
                vz -= fiz + fkz
                if want_virial:
                    # centroid relative to the vertex: g = (a + b)/3
                    gx = (U[p, 0] + U[q, 0]) * third
                    gy = (U[p, 1] + U[q, 1]) * third
                    gz = (U[p, 2] + U[q, 2]) * third
                    ri = (gx - U[p, 0], gy - U[p, 1], gz - U[p, 2])
                    rj = (gx, gy, gz)
                    rk = (gx - U[q, 0], gy - U[q, 1], gz - U[q, 2])
                    fi = (fix, fiy, fiz)
                    fk = (fkx, fky, fkz)
                    fj = (-fix - fkx, -fiy - fky, -fiz - fkz)
                    for a in range(3):
                        for b in range(3):
                            Wa[p, a, b] += ri[a] * fi[b]
                            Wv[a, b] += rj[a] * fj[b]
                            Wa[q, a, b] += rk[a] * fk[b]
            for s in range(na):
                i = arms[s]
                Ac[i, 0] += Fa[s, 0]
                Ac[i, 1] += Fa[s, 1]
                Ac[i, 2] += Fa[s, 2]
                Ac[i, 3] += Fa[s, 3]
                if want_virial:
                    for a in range(3):
                        for b in range(3):
                            Wb[c, i, a, b] += Wa[s, a, b]
            Ac[j, 0] += vx
            Ac[j, 1] += vy
            Ac[j, 2] += vz
            Ac[j, 3] += ve
            if want_virial:
                for a in range(3):
                    for b in range(3):
                        Wb[c, j, a, b] += Wv[a, b]
            t0 = t1
    E = np.empty(n)
    F = np.empty((n, 3))
    W = np.zeros((nv, 3, 3))
    for i in prange(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for c in range(nch):
            s0 += acc[c, i, 0]
            s1 += acc[c, i, 1]
            s2 += acc[c, i, 2]
            s3 += acc[c, i, 3]
        F[i, 0] = s0
        F[i, 1] = s1
        F[i, 2] = s2
        E[i] = s3
        if want_virial:
            for c in range(nch):
                for a in range(3):
                    for q in range(3):
                        W[i, a, q] += Wb[c, i, a, q]
    return E, F, W


@njit(**JIT)
def bond_lengths(x, bonds):
    """Lengths ``|x_i - x_j|`` of bonds (B,) (um)."""
    nb = bonds.shape[0]
    out = np.empty(nb)
    for b in range(nb):
        i = bonds[b, 0]
        j = bonds[b, 1]
        s = 0.0
        for d in range(3):
            t = x[i, d] - x[j, d]
            s += t * t
        out[b] = math.sqrt(s)
    return out


@njit(**JIT)
def angle_values(x, angles):
    """Angles i-j-k at the vertex j (A,) (rad), exactly as :func:`angle_forces`.

    ``atan2(|w|, u.v)`` of the unit arms (:func:`_angle_between`); 0 when a
    member sits on the vertex.
    """
    na = angles.shape[0]
    out = np.empty(na)
    for t in range(na):
        _, _, _, ux, uy, uz, ilp = _arm(x, angles[t, 0], angles[t, 1])
        _, _, _, vx, vy, vz, ilq = _arm(x, angles[t, 2], angles[t, 1])
        if ilp == 0.0 or ilq == 0.0:
            out[t] = 0.0
        else:
            out[t] = _angle_between(ux, uy, uz, vx, vy, vz)[0]
    return out


@njit(**JIT)
def build_angles(n, bonds, lengths, cutoff):
    """All angles i-j-k whose two arms are bonds shorter than ``cutoff``.

    Parameters
    ----------
    n : int
        Number of particles.
    bonds : (B, 2) int64
        Bonds (each pair once).
    lengths : (B,) float64, um
        Bond lengths.
    cutoff : float, um
        Arms of an angle are bonds with length below ``cutoff``.

    Returns
    -------
    (A, 3) int64 angles, ``i < k``, vertex ``j`` in the middle, sorted by vertex.
    """
    deg = np.zeros(n + 1, np.int64)
    for b in range(bonds.shape[0]):
        if lengths[b] < cutoff:
            deg[bonds[b, 0] + 1] += 1
            deg[bonds[b, 1] + 1] += 1
    for i in range(n):
        deg[i + 1] += deg[i]
    nbr = np.empty(deg[n], np.int64)
    fill = deg[:-1].copy()
    for b in range(bonds.shape[0]):
        if lengths[b] < cutoff:
            i = bonds[b, 0]
            j = bonds[b, 1]
            nbr[fill[i]] = j
            fill[i] += 1
            nbr[fill[j]] = i
            fill[j] += 1
    total = 0
    for j in range(n):
        d = deg[j + 1] - deg[j]
        total += d * (d - 1) // 2
    out = np.empty((total, 3), np.int64)
    t = 0
    for j in range(n):
        lo = deg[j]
        hi = deg[j + 1]
        row = np.sort(nbr[lo:hi])
        for p in range(row.shape[0]):
            for q in range(p + 1, row.shape[0]):
                out[t, 0] = row[p]
                out[t, 1] = j
                out[t, 2] = row[q]
                t += 1
    return out


@njit(**JIT)
def _min_image(d, L):
    if d > 0.5 * L:
        return d - L
    if d < -0.5 * L:
        return d + L
    return d


@njit(**JIT)
def soft_repulsion_periodic(x, pairs, d0, box, F):
    """Soft spheres ``(1 - r/d0)^2 / 2`` in a periodic box; fills ``F``, returns E.

    Used only to prepare amorphous packings.  ``pairs`` (P, 2) is a Verlet
    list (a pair farther than ``d0`` contributes nothing), ``box`` (3,) the
    periodic lengths (um), positions within one box length of ``[0, box)``;
    energies are in units of the (unit) stiffness.
    """
    n = x.shape[0]
    for i in range(n):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        F[i, 2] = 0.0
    E = 0.0
    Lx, Ly, Lz = box[0], box[1], box[2]
    d02 = d0 * d0
    for p in range(pairs.shape[0]):
        i = pairs[p, 0]
        j = pairs[p, 1]
        dx = _min_image(x[i, 0] - x[j, 0], Lx)
        dy = _min_image(x[i, 1] - x[j, 1], Ly)
        dz = _min_image(x[i, 2] - x[j, 2], Lz)
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= d02 or r2 == 0.0:
            continue
        r = math.sqrt(r2)
        s = 1.0 - r / d0
        E += 0.5 * s * s
        g = s / (d0 * r)
        F[i, 0] += g * dx
        F[i, 1] += g * dy
        F[i, 2] += g * dz
        F[j, 0] -= g * dx
        F[j, 1] -= g * dy
        F[j, 2] -= g * dz
    return E


@njit(**JIT)
def periodic_pairs(x, box, rc):
    """Half list (P, 2) int64 of pairs closer than ``rc`` (minimum image).

    A periodic cell list with at least three cells per direction; every
    ``box`` length must exceed ``3 rc``.  Positions are wrapped here.
    """
    n = x.shape[0]
    nb = np.empty(3, np.int64)
    for a in range(3):
        nb[a] = max(3, int(box[a] / rc))
    nbt = nb[0] * nb[1] * nb[2]
    xs = np.empty((n, 3))
    cell = np.empty(n, np.int64)
    for i in range(n):
        ci = np.empty(3, np.int64)
        for a in range(3):
            v = x[i, a] - box[a] * math.floor(x[i, a] / box[a])
            ci[a] = min(int(v / box[a] * nb[a]), nb[a] - 1)
        cell[i] = (ci[0] * nb[1] + ci[1]) * nb[2] + ci[2]
    start = np.zeros(nbt + 1, np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(nbt):
        start[c + 1] += start[c]
    order = np.empty(n, np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    for q in range(n):
        i = order[q]
        for a in range(3):
            xs[q, a] = x[i, a] - box[a] * math.floor(x[i, a] / box[a])
    rc2 = rc * rc
    out = np.empty((n * 16 + 16, 2), np.int64)
    m = 0
    for cx in range(nb[0]):
        for cy in range(nb[1]):
            for cz in range(nb[2]):
                c = (cx * nb[1] + cy) * nb[2] + cz
                for ox in range(-1, 2):
                    gx = cx + ox
                    sx = 0.0
                    if gx < 0:
                        gx += nb[0]
                        sx = -box[0]
                    elif gx >= nb[0]:
                        gx -= nb[0]
                        sx = box[0]
                    for oy in range(-1, 2):
                        gy = cy + oy
                        sy = 0.0
                        if gy < 0:
                            gy += nb[1]
                            sy = -box[1]
                        elif gy >= nb[1]:
                            gy -= nb[1]
                            sy = box[1]
                        for oz in range(-1, 2):
                            gz = cz + oz
                            sz = 0.0
                            if gz < 0:
                                gz += nb[2]
                                sz = -box[2]
                            elif gz >= nb[2]:
                                gz -= nb[2]
                                sz = box[2]
                            c2 = (gx * nb[1] + gy) * nb[2] + gz
                            for p in range(start[c], start[c + 1]):
                                for q in range(start[c2], start[c2 + 1]):
                                    if q <= p:
                                        continue
                                    dx = xs[p, 0] - xs[q, 0] - sx
                                    dy = xs[p, 1] - xs[q, 1] - sy
                                    dz = xs[p, 2] - xs[q, 2] - sz
                                    if dx * dx + dy * dy + dz * dz < rc2:
                                        if m == out.shape[0]:
                                            bigger = np.empty((2 * m, 2), np.int64)
                                            bigger[:m] = out[:m]
                                            out = bigger
                                        out[m, 0] = order[p]
                                        out[m, 1] = order[q]
                                        m += 1
    return out[:m].copy()


@njit(**JIT)
def relax_soft_spheres(x, box, d0, skin, nsteps):
    """FIRE minimisation of soft spheres of diameter ``d0`` in a periodic box.

    Parameters
    ----------
    x : (G, 3) float64, um
        Start positions, modified in place and wrapped into ``[0, box)``.
    box : (3,) float64, um
        Periodic lengths, each above ``3 (d0 + skin)``.
    d0 : float, um
        Sphere diameter (range of the repulsion).
    skin : float, um
        Verlet skin; the pair list is rebuilt when a particle has moved by
        more than ``skin/2``.
    nsteps : int
        FIRE steps (Bitzek et al., PRL 97, 170201 (2006), standard constants).

    Returns
    -------
    energy per particle at the end (units of the unit stiffness), number of
    list builds.
    """
    n = x.shape[0]
    v = np.zeros((n, 3))
    F = np.zeros((n, 3))
    ref = x.copy()
    pairs = periodic_pairs(x, box, d0 + skin)
    nbuild = 1
    dt = 0.1 * d0
    dtmax = 0.3 * d0
    alpha = 0.1
    npos = 0
    lim2 = (0.5 * skin) ** 2
    E = 0.0
    for step in range(nsteps):
        dmax2 = 0.0
        for i in range(n):
            s = 0.0
            for a in range(3):
                t = _min_image(x[i, a] - ref[i, a], box[a])
                s += t * t
            if s > dmax2:
                dmax2 = s
        if dmax2 > lim2:
            for i in range(n):
                for a in range(3):
                    x[i, a] -= box[a] * math.floor(x[i, a] / box[a])
                    ref[i, a] = x[i, a]
            pairs = periodic_pairs(x, box, d0 + skin)
            nbuild += 1
        E = soft_repulsion_periodic(x, pairs, d0, box, F)
        P = 0.0
        fn2 = 0.0
        vn2 = 0.0
        for i in range(n):
            for a in range(3):
                P += F[i, a] * v[i, a]
                fn2 += F[i, a] * F[i, a]
                vn2 += v[i, a] * v[i, a]
        if P > 0.0:
            mix = alpha * math.sqrt(vn2) / max(math.sqrt(fn2), 1e-300)
            for i in range(n):
                for a in range(3):
                    v[i, a] = (1.0 - alpha) * v[i, a] + mix * F[i, a]
            npos += 1
            if npos > 5:
                dt = min(dt * 1.1, dtmax)
                alpha *= 0.99
        else:
            v[:] = 0.0
            dt *= 0.5
            alpha = 0.1
            npos = 0
        for i in range(n):
            for a in range(3):
                v[i, a] += dt * F[i, a]
                x[i, a] += dt * v[i, a]
    for i in range(n):
        for a in range(3):
            x[i, a] -= box[a] * math.floor(x[i, a] / box[a])
    return E / max(n, 1), nbuild
