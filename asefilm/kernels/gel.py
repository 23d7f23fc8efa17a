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
works vertex by vertex on angles grouped by :func:`group_angles` (ranges of
groups per thread, :func:`group_bounds`): each arm of a vertex is
normalised, and its force scattered, once.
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


#: most arms in one vertex group (slots are int8); a vertex with more arms,
#: or more than ``_MAX_GROUP`` angles, is split into several groups
_MAX_ARMS = 32
_MAX_GROUP = 256
#: angles and arms of the groups evaluated together by :func:`angle_forces`
_BATCH = 256
_BATCH_ARMS = 256

# atan(t) = t + t z P(z)/Q(z), z = t^2, for 0 <= t <= 0.66: Cephes ``atan``
# (S. L. Moshier), peak relative error 1.8e-16 in float64
_P4, _P3, _P2, _P1, _P0 = (-8.750608600031904122785e-1, -1.615753718733365076637e1,
                           -7.500855792314704667340e1, -1.228866684490136173410e2,
                           -6.485021904942025371773e1)
_Q4, _Q3, _Q2, _Q1, _Q0 = (2.485846490142306297962e1, 1.650270098316988542046e2,
                           4.328810604912902668951e2, 4.853903996359136964868e2,
                           1.945506571482613964425e2)
#: below this ``sin(zeta)`` an angle is treated as exactly collinear
_COLLINEAR = 1e-14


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
def _zeta(ux, uy, uz, vx, vy, vz):
    """Angle between unit vectors: ``zeta`` (rad), ``cos zeta``, ``1/sin zeta``.

    Kahan's half-angle form: ``|u - v| = 2 sin(zeta/2)`` and
    ``|u + v| = 2 cos(zeta/2)`` have full relative precision at every angle,
    and ``t = lo/(2 + hi) = tan(zeta_r/4)`` (``lo, hi`` the smaller and larger
    of the two, ``zeta_r = min(zeta, pi - zeta)``) lies in ``[0, tan(pi/8)]``,
    where one rational function gives ``atan`` to 1 ulp.  The rational
    function and ``1/sin zeta = 2/(|u - v| |u + v|)`` share one division;
    ``zeta`` is within a few ulp of the exact angle of ``u`` and ``v`` at
    every angle (relative to ``zeta`` near 0).
    ``1/sin zeta`` is 0 below :data:`_COLLINEAR`.  No branch: the function
    is inlined into the vectorised loop of :func:`_angle_batch`, and every
    angle of this module goes through it, so the rest angles of a prepared
    network and the angles of :func:`angle_forces` at the same positions
    agree bit for bit.
    """
    cs = ux * vx + uy * vy + uz * vz
    dx = ux - vx
    dy = uy - vy
    dz = uz - vz
    ex = ux + vx
    ey = uy + vy
    ez = uz + vz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    e = math.sqrt(ex * ex + ey * ey + ez * ez)
    sn = 0.5 * d * e
    lo = min(d, e)
    hi = max(d, e)
    # atan(lo/D) = (lo/D)(1 + z P(z)/Q(z)), z = lo^2/D^2: homogeneous in (lo^2, D^2)
    D = 2.0 + hi
    a = lo * lo
    b = D * D
    b2 = b * b
    b3 = b2 * b
    b4 = b2 * b2
    pt = (((_P4 * a + _P3 * b) * a + _P2 * b2) * a + _P1 * b3) * a + _P0 * b4
    qt = ((((a + _Q4 * b) * a + _Q3 * b2) * a + _Q2 * b3) * a + _Q1 * b4) * a + _Q0 * (b4 * b)
    regular = sn > _COLLINEAR
    sns = sn if regular else 1.0
    dq = D * qt
    r = 1.0 / (dq * sns)
    zr = 4.0 * (lo * (qt + a * pt) * sns * r)
    pzr = math.pi - zr
    zeta = zr if d < e else pzr
    isn = dq * r
    isn = isn if regular else 0.0
    return zeta, cs, isn


@njit(**JIT)
def _angle_batch(P, rest, k, nr, out, zero_arms):
    """Energies and arm forces of ``nr`` angles from their unit arms (vectorised).

    ``P[0:3, r]``, ``P[3:6, r]``: unit arms ``u``, ``v`` of angle ``r``;
    ``rest``, ``k``: its rest angle and stiffness.  Fills ``out[0:3, r] =
    k s (v - cs u)/sin`` and ``out[3:6, r] = k s (u - cs v)/sin`` (``s = zeta
    - rest``; the forces on the two ends times their arm lengths),
    ``out[6, r]`` a third of the energy and ``out[7, r] = 1/sin zeta``, 0 for
    a collinear angle (the forces are then left to the caller).  With
    ``zero_arms`` an angle with a zero arm has the angle 0 and no force.
    """
    third = 1.0 / 3.0
    for r in range(nr):
        ux = P[0, r]
        uy = P[1, r]
        uz = P[2, r]
        vx = P[3, r]
        vy = P[4, r]
        vz = P[5, r]
        zeta, cs, isn = _zeta(ux, uy, uz, vx, vy, vz)
        if zero_arms:
            ok = (ux * ux + uy * uy + uz * uz > 0.0) & (vx * vx + vy * vy + vz * vz > 0.0)
            zeta = zeta if ok else 0.0
            isn = isn if ok else 1.0
        s = zeta - rest[r]
        kk = k[r]
        out[6, r] = third * (0.5 * kk * s * s)
        h = kk * s * isn
        if zero_arms:
            h = h if ok else 0.0
        out[0, r] = h * (vx - cs * ux)
        out[1, r] = h * (vy - cs * uy)
        out[2, r] = h * (vz - cs * uz)
        out[3, r] = h * (ux - cs * vx)
        out[4, r] = h * (uy - cs * vy)
        out[5, r] = h * (uz - cs * vz)
        out[7, r] = isn


@njit(**JIT)
def _next_group(angles, t, loc, slots):
    """The group of angles that starts at ``t``: its arms into ``loc``, ``slots`` filled.

    Returns the end of the group and its number of arms.
    """
    A = angles.shape[0]
    j = angles[t, 1]
    na = 0
    t0 = t
    while t < A and angles[t, 1] == j and t - t0 < _MAX_GROUP:
        i = angles[t, 0]
        m = angles[t, 2]
        p = 0
        while p < na and loc[p] != i:
            p += 1
        q = 0
        while q < na and loc[q] != m:
            q += 1
        new = 0
        if p == na:
            new += 1
        if q == na and m != i:
            new += 1
        if na + new > _MAX_ARMS:
            break
        if p == na:
            loc[na] = i
            na += 1
        q = 0
        while q < na and loc[q] != m:
            q += 1
        if q == na:
            loc[na] = m
            na += 1
        slots[t, 0] = p
        slots[t, 1] = q
        t += 1
    return t, na


@njit(**JIT)
def group_angles(angles):
    """Group angles by vertex: the vertex-major (CSR) form of :func:`angle_forces`.

    A group is a run of consecutive angles with the same vertex, at most
    ``_MAX_GROUP`` angles on at most ``_MAX_ARMS`` distinct arms; angles
    sorted by vertex (:func:`build_angles`) give one group per vertex.  Any
    order is valid; the angles are never reordered, so the rest angles and
    stiffnesses keep their indices.

    Parameters
    ----------
    angles : (A, 3) int64
        Atom indices ``i, j, k``; ``j`` is the vertex.

    Returns
    -------
    vertex : (R,) int64
        Vertex of each group.
    arm_ptr : (R+1,) int64
        Group ``g`` has the arms ``arms[arm_ptr[g]:arm_ptr[g+1]]``.
    arms : (M,) int64
        Atom at the end of each arm.
    angle_ptr : (R+1,) int64
        Group ``g`` has the angles ``angle_ptr[g]:angle_ptr[g+1]``.
    slots : (A, 2) int8
        Arms of angle ``t`` in its group: ``i = arms[arm_ptr[g] + slots[t, 0]]``,
        ``k = arms[arm_ptr[g] + slots[t, 1]]``.
    """
    A = angles.shape[0]
    slots = np.empty((A, 2), np.int8)
    loc = np.empty(_MAX_ARMS, np.int64)
    # count, then fill: no array larger than the result
    ng = 0
    na = 0
    t = 0
    while t < A:
        t, m = _next_group(angles, t, loc, slots)
        ng += 1
        na += m
    vertex = np.empty(ng, np.int64)
    arm_ptr = np.zeros(ng + 1, np.int64)
    angle_ptr = np.zeros(ng + 1, np.int64)
    arms = np.empty(na, np.int64)
    g = 0
    t = 0
    while t < A:
        vertex[g] = angles[t, 1]
        t, m = _next_group(angles, t, loc, slots)
        arms[arm_ptr[g]:arm_ptr[g] + m] = loc[:m]
        arm_ptr[g + 1] = arm_ptr[g] + m
        angle_ptr[g + 1] = t
        g += 1
    return vertex, arm_ptr, arms, angle_ptr, slots


def group_bounds(angle_ptr, nchunks: int) -> np.ndarray:
    """Split vertex groups into ``nchunks`` ranges of about equal angle counts.

    Returns (nchunks+1,) int64 group indices, from 0 to the number of groups.
    """
    nchunks = max(1, int(nchunks))
    ng = len(angle_ptr) - 1
    cuts = np.linspace(0, angle_ptr[-1], nchunks + 1)
    b = np.searchsorted(angle_ptr, cuts).astype(np.int64)
    b[0] = 0
    b[-1] = ng
    return np.minimum(b, ng)


@njit(**JIT)
def _unit_arms(U, Fa, na):
    """Unit vectors and inverse lengths of the arms ``U[4:7, :na]`` (vectorised).

    Fills ``U[0:3]`` (zero for a zero arm, as :func:`_arm`), ``U[3]`` (1/um, 0
    for a zero arm) and zeroes the sums ``Fa``; returns whether an arm is zero.
    """
    zero = False
    for s in range(na):
        ax = U[4, s]
        ay = U[5, s]
        az = U[6, s]
        r = math.sqrt(ax * ax + ay * ay + az * az)
        il = 1.0 / r if r > 0.0 else 0.0
        U[0, s] = ax * il
        U[1, s] = ay * il
        U[2, s] = az * il
        U[3, s] = il
        zero |= il == 0.0
        Fa[0, s] = 0.0
        Fa[1, s] = 0.0
        Fa[2, s] = 0.0
        Fa[3, s] = 0.0
    return zero


@dual
def angle_forces(x, rest, k, vertex, arm_ptr, arms, angle_ptr, slots, bounds, want_virial):
    """Harmonic bond angles ``k/2 (zeta - rest)^2``, zeta the angle i-j-k at j.

    With unit arms ``u = a/|a|``, ``v = b/|b|`` (``a = x_i - x_j``,
    ``b = x_k - x_j``) the angle is computed from ``|u - v|`` and ``|u + v|``
    (:func:`_zeta`), accurate at every angle.  The gradient is
    ``d zeta/d x_i = -(n x u)/|a|``, ``d zeta/d x_k = -(v x n)/|b|`` with the
    unit normal ``n`` of the plane of the angle; ``n x u = (v - cos u)/sin``
    and ``v x n = (u - cos v)/sin``, so near-collinear configurations (zeta
    near 0 or pi) give finite forces and no NaN.  Exactly collinear
    (``sin zeta <= 1e-14``), where zeta is not differentiable, a fixed
    perpendicular of ``u`` serves as ``n`` for both arms: the forces are
    then a one-sided derivative, still summing to zero with zero torque.
    An angle with a member on the vertex has the angle 0 and no force.

    The angles come grouped by vertex (:func:`group_angles`): the arms of a
    group are loaded and normalised once, its angles use only their unit
    vectors, in a loop the compiler vectorises over batches of groups, and
    each arm's force is scattered once.

    Parameters
    ----------
    x : (G, 3) float64, um
        Positions.
    rest : (A,) float64, rad
        Rest angles.
    k : (A,) float64, pN um/rad^2
        Angle stiffnesses.
    vertex, arm_ptr, arms, angle_ptr, slots
        The groups of the angles, :func:`group_angles`.
    bounds : (nchunks+1,) int64
        Group ranges, one per thread (:func:`group_bounds`).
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
        # per arm of a batch: ux uy uz 1/|a| ax ay az; force sums fx fy fz e
        U = np.empty((7, _BATCH_ARMS))
        Fa = np.empty((4, _BATCH_ARMS))
        Wa = np.empty((_BATCH_ARMS if want_virial else 0, 3, 3))
        Wv = np.empty((3, 3))
        P = np.empty((6, _BATCH))
        out = np.empty((8, _BATCH))
        g = bounds[c]
        gend = bounds[c + 1]
        while g < gend:
            # a batch: groups g..g1-1, angles tb.., arms ab..
            g1 = g + 1
            while (g1 < gend and arm_ptr[g1 + 1] - arm_ptr[g] <= _BATCH_ARMS
                   and angle_ptr[g1 + 1] - angle_ptr[g] <= _BATCH):
                g1 += 1
            tb = angle_ptr[g]
            ab = arm_ptr[g]
            for h in range(g, g1):
                j = vertex[h]
                for s in range(arm_ptr[h] - ab, arm_ptr[h + 1] - ab):
                    i = arms[ab + s]
                    U[4, s] = x[i, 0] - x[j, 0]
                    U[5, s] = x[i, 1] - x[j, 1]
                    U[6, s] = x[i, 2] - x[j, 2]
            na = arm_ptr[g1] - ab
            zero = _unit_arms(U, Fa, na)
            if want_virial:
                Wa[:na] = 0.0
            for h in range(g, g1):
                o = arm_ptr[h] - ab
                for t in range(angle_ptr[h], angle_ptr[h + 1]):
                    p = o + slots[t, 0]
                    q = o + slots[t, 1]
                    r = t - tb
                    P[0, r] = U[0, p]
                    P[1, r] = U[1, p]
                    P[2, r] = U[2, p]
                    P[3, r] = U[0, q]
                    P[4, r] = U[1, q]
                    P[5, r] = U[2, q]
            nr = angle_ptr[g1] - tb
            _angle_batch(P, rest[tb:tb + nr], k[tb:tb + nr], nr, out, zero)
            for h in range(g, g1):
                o = arm_ptr[h] - ab
                ve = 0.0
                if want_virial:
                    Wv[:] = 0.0
                # the first arm's sums stay in registers along a run of angles
                pc = o
                sx = 0.0
                sy = 0.0
                sz = 0.0
                se = 0.0
                for t in range(angle_ptr[h], angle_ptr[h + 1]):
                    p = o + slots[t, 0]
                    q = o + slots[t, 1]
                    r = t - tb
                    if p != pc:
                        Fa[0, pc] += sx
                        Fa[1, pc] += sy
                        Fa[2, pc] += sz
                        Fa[3, pc] += se
                        pc = p
                        sx = 0.0
                        sy = 0.0
                        sz = 0.0
                        se = 0.0
                    et = out[6, r]
                    se += et
                    Fa[3, q] += et
                    ve += et
                    if out[7, r] == 0.0:
                        # exactly collinear: a fixed normal n, f_i |a| = k s (n x u)
                        ux = P[0, r]
                        uy = P[1, r]
                        uz = P[2, r]
                        vx = P[3, r]
                        vy = P[4, r]
                        vz = P[5, r]
                        hh = k[t] * (_zeta(ux, uy, uz, vx, vy, vz)[0] - rest[t])
                        nx, ny, nz = _perp_unit(ux, uy, uz)
                        out[0, r] = hh * (ny * uz - nz * uy)
                        out[1, r] = hh * (nz * ux - nx * uz)
                        out[2, r] = hh * (nx * uy - ny * ux)
                        out[3, r] = hh * (vy * nz - vz * ny)
                        out[4, r] = hh * (vz * nx - vx * nz)
                        out[5, r] = hh * (vx * ny - vy * nx)
                    sx += out[0, r]
                    sy += out[1, r]
                    sz += out[2, r]
                    Fa[0, q] += out[3, r]
                    Fa[1, q] += out[4, r]
                    Fa[2, q] += out[5, r]
                    if want_virial:
                        # centroid relative to the vertex: g = (a + b)/3
                        ilp = U[3, p]
                        ilq = U[3, q]
                        fi = (ilp * out[0, r], ilp * out[1, r], ilp * out[2, r])
                        fk = (ilq * out[3, r], ilq * out[4, r], ilq * out[5, r])
                        fj = (-fi[0] - fk[0], -fi[1] - fk[1], -fi[2] - fk[2])
                        gx = (U[4, p] + U[4, q]) * third
                        gy = (U[5, p] + U[5, q]) * third
                        gz = (U[6, p] + U[6, q]) * third
                        ri = (gx - U[4, p], gy - U[5, p], gz - U[6, p])
                        rj = (gx, gy, gz)
                        rk = (gx - U[4, q], gy - U[5, q], gz - U[6, q])
                        for a_ in range(3):
                            for b_ in range(3):
                                Wa[p, a_, b_] += ri[a_] * fi[b_]
                                Wv[a_, b_] += rj[a_] * fj[b_]
                                Wa[q, a_, b_] += rk[a_] * fk[b_]
                Fa[0, pc] += sx
                Fa[1, pc] += sy
                Fa[2, pc] += sz
                Fa[3, pc] += se
                # scatter: each arm once, the vertex takes minus their sum
                vx = 0.0
                vy = 0.0
                vz = 0.0
                for s in range(arm_ptr[h] - ab, arm_ptr[h + 1] - ab):
                    i = arms[ab + s]
                    il = U[3, s]
                    fx = il * Fa[0, s]
                    fy = il * Fa[1, s]
                    fz = il * Fa[2, s]
                    Ac[i, 0] += fx
                    Ac[i, 1] += fy
                    Ac[i, 2] += fz
                    Ac[i, 3] += Fa[3, s]
                    vx += fx
                    vy += fy
                    vz += fz
                    if want_virial:
                        for a_ in range(3):
                            for b_ in range(3):
                                Wb[c, i, a_, b_] += Wa[s, a_, b_]
                j = vertex[h]
                Ac[j, 0] -= vx
                Ac[j, 1] -= vy
                Ac[j, 2] -= vz
                Ac[j, 3] += ve
                if want_virial:
                    for a_ in range(3):
                        for b_ in range(3):
                            Wb[c, j, a_, b_] += Wv[a_, b_]
            g = g1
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
    """Angles i-j-k at the vertex j (A,) (rad), bit for bit those of :func:`angle_forces`.

    0 when a member sits on the vertex.
    """
    na = angles.shape[0]
    out = np.empty(na)
    for t in range(na):
        _, _, _, ux, uy, uz, ilp = _arm(x, angles[t, 0], angles[t, 1])
        _, _, _, vx, vy, vz, ilq = _arm(x, angles[t, 2], angles[t, 1])
        if ilp == 0.0 or ilq == 0.0:
            out[t] = 0.0
        else:
            out[t] = _zeta(ux, uy, uz, vx, vy, vz)[0]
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
