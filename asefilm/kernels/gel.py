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
works on packs of 32 vertices side by side (:func:`pack_angles`, ranges of
packs per thread, :func:`pack_bounds`): each arm of a vertex is normalised,
and its force scattered, once, and the angles of the 32 vertices on the
same pair of arm slots are evaluated together in a vectorised loop;
only the particles in the angles are touched.
"""
import functools
import math

import numpy as np

from .._numba import JIT, dual, njit, prange
from .neighbors import counting_sort


def term_bounds(nterms: int, nchunks: int) -> np.ndarray:
    """Split ``nterms`` terms into ``nchunks`` contiguous ranges (int64, nchunks+1;
    cached, as it is asked for once per evaluation: not to be written to)."""
    return _term_bounds(int(nterms), max(1, int(nchunks)))


@functools.lru_cache(maxsize=64)
def _term_bounds(nterms, nchunks):
    return np.linspace(0, nterms, nchunks + 1).astype(np.int64)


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
    is inlined into the vectorised loop of :func:`_pack_pairs`, and every
    angle of this module goes through it, so the rest angles of a prepared
    network and the angles of :func:`packed_angle_forces` at the same
    positions agree bit for bit.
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
def ungroup_angles(vertex, arm_ptr, arms, angle_ptr, slots):
    """The (A, 3) int64 angles ``i, j, k`` of groups of :func:`group_angles`, in order."""
    A = slots.shape[0]
    angles = np.empty((A, 3), np.int64)
    for g in range(vertex.shape[0]):
        o = arm_ptr[g]
        for t in range(angle_ptr[g], angle_ptr[g + 1]):
            angles[t, 0] = arms[o + slots[t, 0]]
            angles[t, 1] = vertex[g]
            angles[t, 2] = arms[o + slots[t, 1]]
    return angles


#: groups side by side in a pack of :func:`pack_angles`: the lanes of the
#: vectorised loop of :func:`packed_angle_forces` (a loop of 16 or more
#: iterations is vectorised; 32 lanes are 8 four-wide vectors)
_LANES = 32


@njit(**JIT)
def _vertex_arms(angles, order, lo, hi, cid, slot, deg, rank, arms_out):
    """Distinct arms of the angles ``order[lo:hi]`` of one vertex, most angles first.

    Returns their number ``m`` and fills ``arms_out[:m]`` (compact ids, by
    number of angles, descending; stable), ``slot[a]`` (the order in which
    arm ``a`` was found) and ``rank[slot[a]]`` (its row in ``arms_out``).
    """
    m = 0
    for c in range(lo, hi):
        t = order[c]
        for e in (cid[angles[t, 0]], cid[angles[t, 2]]):
            if slot[e] < 0:
                slot[e] = m
                arms_out[m] = e
                deg[m] = 0
                m += 1
            deg[slot[e]] += 1
    # stable order by degree, descending: groups of a pack then share their pairs
    perm = np.argsort(-deg[:m], kind="mergesort")
    tmp = arms_out[:m].copy()
    for s in range(m):
        rank[perm[s]] = s
        arms_out[s] = tmp[perm[s]]
    return m


@njit(**JIT)
def pack_angles(angles):
    """Lay angles out in packs: the layout of :func:`packed_angle_forces`.

    The angles of a vertex form a group with the vertex's distinct arms
    (a second group takes the repeats when an arm pair appears twice).
    Groups sorted by number of angles and arms are packed ``_LANES`` (32)
    side by side: a pack has the arms of its groups as rows ``s`` with one
    lane per group, and a list of arm pairs ``(p, q)``, the union over its
    groups; lane ``L`` of pair slot ``r`` is the angle of group ``L`` on the
    arms ``p, q``, or no angle.  Every angle has one slot; positions refer
    to the compact ids of the particles in the angles.  The angles are never
    reordered: the rest angles and stiffnesses keep their indices.

    Parameters
    ----------
    angles : (A, 3) int64
        Atom indices ``i, j, k``; ``j`` is the vertex.  Any order.

    Returns
    -------
    members : (N,) int64
        The atoms in the angles, ascending; compact id ``c`` is atom ``members[c]``.
    vertex : (P, _LANES) int64
        Compact id of the vertex of each lane of each pack.
    arm_ptr : (P+1,) int64
        Pack ``b`` has the arm rows ``arm_ptr[b]:arm_ptr[b+1]``.
    arms : (R, _LANES) int64
        Compact id at the end of each arm; an empty lane or a row past a
        group's arms holds the lane's vertex (a zero arm).
    pair_ptr : (P+1,) int64
        Pack ``b`` has the pair slots ``pair_ptr[b]:pair_ptr[b+1]``.
    pairs : (S, 2) uint16
        Arm rows ``p <= q`` of each slot within its pack, ``p`` ascending.
    angle : (S, _LANES) int64
        Angle index in each slot and lane, -1 for none.
    """
    W = _LANES
    A = angles.shape[0]
    n = 0
    for t in range(A):
        for c in range(3):
            n = max(n, angles[t, c] + 1)
    # compact ids
    cid = np.full(n, -1, np.int64)
    for t in range(A):
        for c in range(3):
            cid[angles[t, c]] = 0
    nm = 0
    for i in range(n):
        if cid[i] == 0:
            cid[i] = nm
            nm += 1
    members = np.empty(nm, np.int64)
    for i in range(n):
        if cid[i] >= 0:
            members[cid[i]] = i
    # angles by vertex, stable
    vstart = np.zeros(nm + 1, np.int64)
    for t in range(A):
        vstart[cid[angles[t, 1]] + 1] += 1
    for c in range(nm):
        vstart[c + 1] += vstart[c]
    order = np.empty(A, np.int64)
    fill = vstart[:-1].copy()
    for t in range(A):
        j = cid[angles[t, 1]]
        order[fill[j]] = t
        fill[j] += 1
    # groups (a vertex and a layer of its repeated pairs) and each angle's arms
    slot = np.full(nm, -1, np.int64)
    deg = np.empty(nm, np.int64)
    rank = np.empty(nm, np.int64)
    varms = np.empty(nm, np.int64)
    arm_list = np.empty(2 * A, np.int64)  # the arms of each vertex
    g_vertex = np.empty(A, np.int64)
    g_arms = np.empty(A, np.int64)  # start in arm_list
    g_m = np.empty(A, np.int64)
    g_na = np.zeros(A, np.int64)
    t_group = np.empty(A, np.int64)
    t_p = np.empty(A, np.int64)
    t_q = np.empty(A, np.int64)
    ng = 0
    na = 0
    for j in range(nm):
        lo = vstart[j]
        hi = vstart[j + 1]
        if hi == lo:
            continue
        m = _vertex_arms(angles, order, lo, hi, cid, slot, deg, rank, varms)
        arm_list[na:na + m] = varms[:m]
        seen = np.zeros((m, m), np.int64)
        layers = 1
        for c in range(lo, hi):
            t = order[c]
            p = rank[slot[cid[angles[t, 0]]]]
            q = rank[slot[cid[angles[t, 2]]]]
            if p > q:
                p, q = q, p
            layer = seen[p, q]
            seen[p, q] += 1
            layers = max(layers, layer + 1)
            t_group[t] = ng + layer
            t_p[t] = p
            t_q[t] = q
            g_na[ng + layer] += 1
        for layer in range(layers):
            g_vertex[ng + layer] = j
            g_arms[ng + layer] = na
            g_m[ng + layer] = m
        ng += layers
        na += m
        for s in range(m):
            slot[varms[s]] = -1
    # the angles of each group
    gstart, perm = counting_sort(t_group[order], ng)
    g_angles = order[perm]
    # packs of groups with about equal angle counts, most angles (then arms)
    # first: arms ordered by degree make the angles of one count mostly the
    # same pairs, so the union of a pack's pairs stays close to each group's
    by_arms = np.argsort(-g_m[:ng], kind="mergesort")
    gorder = by_arms[np.argsort(-g_na[by_arms], kind="mergesort")]
    npk = (ng + W - 1) // W
    vertex = np.zeros((npk, W), np.int64)
    arm_ptr = np.zeros(npk + 1, np.int64)
    pair_ptr = np.zeros(npk + 1, np.int64)
    for b in range(npk):
        mm = 0
        for L in range(min(W, ng - b * W)):
            g = gorder[b * W + L]
            vertex[b, L] = g_vertex[g]
            mm = max(mm, g_m[g])
        arm_ptr[b + 1] = arm_ptr[b] + mm
    arms = np.empty((arm_ptr[npk], W), np.int64)
    for b in range(npk):
        mm = arm_ptr[b + 1] - arm_ptr[b]
        for L in range(W):
            g = gorder[b * W + L] if b * W + L < ng else -1
            for s in range(mm):
                if g >= 0 and s < g_m[g]:
                    arms[arm_ptr[b] + s, L] = arm_list[g_arms[g] + s]
                else:
                    arms[arm_ptr[b] + s, L] = vertex[b, L]
    # pair slots: the union over the lanes, p-major
    pmax = 0
    for b in range(npk):
        pmax = max(pmax, arm_ptr[b + 1] - arm_ptr[b])
    if pmax > 65535:
        raise ValueError("angles: a vertex has more than 65535 distinct arms "
                         "(pack_angles stores arm rows as uint16)")
    index = np.full((pmax, pmax), -1, np.int64)
    S = 0
    for b in range(npk):
        mm = arm_ptr[b + 1] - arm_ptr[b]
        for L in range(min(W, ng - b * W)):
            g = gorder[b * W + L]
            for c in range(gstart[g], gstart[g + 1]):
                t = g_angles[c]
                if index[t_p[t], t_q[t]] < 0:
                    index[t_p[t], t_q[t]] = 0
                    S += 1
        pair_ptr[b + 1] = S
        for p in range(mm):
            for q in range(mm):
                index[p, q] = -1
    pairs = np.empty((S, 2), np.uint16)
    angle = np.full((S, W), -1, np.int64)
    for b in range(npk):
        mm = arm_ptr[b + 1] - arm_ptr[b]
        for L in range(min(W, ng - b * W)):
            g = gorder[b * W + L]
            for c in range(gstart[g], gstart[g + 1]):
                t = g_angles[c]
                index[t_p[t], t_q[t]] = 0
        r = pair_ptr[b]
        for p in range(mm):
            for q in range(p, mm):
                if index[p, q] == 0:
                    index[p, q] = r
                    pairs[r, 0] = p
                    pairs[r, 1] = q
                    r += 1
        for L in range(min(W, ng - b * W)):
            g = gorder[b * W + L]
            for c in range(gstart[g], gstart[g + 1]):
                t = g_angles[c]
                angle[index[t_p[t], t_q[t]], L] = t
        for p in range(mm):
            for q in range(mm):
                index[p, q] = -1
    return members, vertex, arm_ptr, arms, pair_ptr, pairs, angle


def pack_bounds(pair_ptr, nchunks: int) -> np.ndarray:
    """Split packs into ``nchunks`` ranges of about equal numbers of pair slots.

    Returns (nchunks+1,) int64 pack indices, from 0 to the number of packs.
    """
    return group_bounds(pair_ptr, nchunks)


@njit(**JIT)
def pack_values(angle, rest, k):
    """Rest angle and stiffness of each pair slot and lane of :func:`pack_angles`.

    Parameters
    ----------
    angle : (S, _LANES) int64
        Angle in each slot and lane, -1 for none (:func:`pack_angles`).
    rest : (A,) float64, rad
    k : (A,) float64, pN um/rad^2

    Returns
    -------
    (S, 2, _LANES) float64: ``rest``, ``k`` of the slot's angle, 0 for none
    (a slot without an angle then adds exactly nothing).
    """
    W = _LANES
    S = angle.shape[0]
    out = np.empty((S, 2, W))
    for r in range(S):
        for L in range(W):
            t = angle[r, L]
            u = max(t, 0)
            a = rest[u] if t >= 0 else 0.0
            b = k[u] if t >= 0 else 0.0
            out[r, 0, L] = a
            out[r, 1, L] = b
    return out


# Scratch of one pack, flat: component ``c`` of the record of arm row ``s``,
# lane ``L`` is at ``(n s + c) W + L`` (``n`` = 3 for the arm vectors ``X``,
# 4 for the unit arms ``U`` and the sums ``Fs``, 9 for the virial sums ``Cs``).
# The lanes are contiguous and the components of a record lie at constant
# offsets, so the lane loops vectorise with a handful of run-time alias
# checks; the arm rows of the pairs are unsigned (uint16), so the compiler
# knows the offsets are not negative and keeps the loads contiguous (a
# possibly negative index is wrapped, which turns the loads into gathers).


@njit(**JIT)
def _pack_arms(xc, vertex, arms, b, a0, m, X):
    """Arm vectors of pack ``b`` into ``X[(3 s + d) W + L]`` (um)."""
    W = _LANES
    for s in range(m):
        for L in range(W):
            i = arms[a0 + s, L]
            j = vertex[b, L]
            o = 3 * s * W + L
            X[o] = xc[i, 0] - xc[j, 0]
            X[o + W] = xc[i, 1] - xc[j, 1]
            X[o + 2 * W] = xc[i, 2] - xc[j, 2]


@njit(**JIT)
def _pack_units(X, U, Fs, Cs, m, want_virial):
    """Unit arms and inverse lengths ``U[(4 s + d) W + L]`` from ``X`` (vectorised).

    ``U`` holds ``ux uy uz 1/|a|`` (zero for a zero arm, as :func:`_arm`);
    the sums ``Fs`` (``fx fy fz e``) and ``Cs`` (9 virial terms) are zeroed.
    """
    W = _LANES
    for s in range(m):
        for L in range(W):
            o = 3 * s * W + L
            ax = X[o]
            ay = X[o + W]
            az = X[o + 2 * W]
            r = math.sqrt(ax * ax + ay * ay + az * az)
            il = 1.0 / r if r > 0.0 else 0.0
            u = 4 * s * W + L
            U[u] = ax * il
            U[u + W] = ay * il
            U[u + 2 * W] = az * il
            U[u + 3 * W] = il
            Fs[u] = 0.0
            Fs[u + W] = 0.0
            Fs[u + 2 * W] = 0.0
            Fs[u + 3 * W] = 0.0
        if want_virial:
            for L in range(9 * W):
                Cs[9 * s * W + L] = 0.0


@njit(inline="always", **JIT)
def _slot_term(U, bp, bq, L, rest, kk):
    """One lane of a pair slot: the arm forces times lengths ``g_p = k s (v -
    cs u)/sin``, ``g_q = k s (u - cs v)/sin`` (``s = zeta - rest``), a third of
    the energy, and whether the angle is exactly collinear with ``k != 0``.
    An angle with a zero arm has the angle 0 and no force."""
    W = _LANES
    ux = U[bp + L]
    uy = U[bp + W + L]
    uz = U[bp + 2 * W + L]
    vx = U[bq + L]
    vy = U[bq + W + L]
    vz = U[bq + 2 * W + L]
    ok = (U[bp + 3 * W + L] > 0.0) & (U[bq + 3 * W + L] > 0.0)
    zeta, cs, isn = _zeta(ux, uy, uz, vx, vy, vz)
    zeta = zeta if ok else 0.0
    isn = isn if ok else 1.0
    s = zeta - rest
    e3 = (1.0 / 3.0) * (0.5 * kk * s * s)
    h = kk * s * isn
    h = h if ok else 0.0
    return (h * (vx - cs * ux), h * (vy - cs * uy), h * (vz - cs * uz),
            h * (ux - cs * vx), h * (uy - cs * vy), h * (uz - cs * vz),
            e3, (isn == 0.0) & (kk != 0.0))


@njit(**JIT)
def _pack_pairs(U, Fs, Acc, RK, pairs, s0, ns):
    """Energies and arm forces of the pair slots of a pack (vectorised over lanes).

    For the angle of slot ``r``, lane ``L`` on the unit arms ``u`` (row
    ``p``) and ``v`` (row ``q``): ``k s (v - cs u)/sin`` is added to the
    sums of arm ``p`` and ``k s (u - cs v)/sin`` to those of arm ``q`` (the
    forces on the two ends times their arm lengths, ``s = zeta - rest``),
    and a third of the energy to both.  An angle with a zero arm has the
    angle 0 and no force; an exactly collinear one (``1/sin = 0``) gets no
    force here and is counted: the return value, for :func:`_pack_collinear`.
    ``RK`` (ns, 2, W) holds the rest angles and stiffnesses of the pack's
    slots (:func:`pack_values`); the sums of arm ``p`` stay in ``Acc``
    along the run of slots on ``p``.
    """
    W = _LANES
    ncol = 0
    r = 0
    while r < ns:
        p = pairs[s0 + r, 0]
        r1 = r + 1
        while r1 < ns and pairs[s0 + r1, 0] == p:
            r1 += 1
        for L in range(4 * W):
            Acc[L] = 0.0
        bp = 4 * W * p
        for rr in range(r, r1):
            bq = 4 * W * pairs[s0 + rr, 1]
            for L in range(W):
                gpx, gpy, gpz, gqx, gqy, gqz, e3, col = _slot_term(U, bp, bq, L,
                                                                   RK[rr, 0, L], RK[rr, 1, L])
                Acc[L] += gpx
                Acc[W + L] += gpy
                Acc[2 * W + L] += gpz
                Acc[3 * W + L] += e3
                Fs[bq + L] += gqx
                Fs[bq + W + L] += gqy
                Fs[bq + 2 * W + L] += gqz
                Fs[bq + 3 * W + L] += e3
                ncol += col
        for L in range(4 * W):
            Fs[bp + L] += Acc[L]
        r = r1
    return ncol


@njit(**JIT)
def _pack_pairs_virial(U, X, Fs, Cs, Acc, RK, pairs, s0, ns):
    """:func:`_pack_pairs` (the same forces, bit for bit) and the virial sums.

    With the raw arms ``a`` (row ``p``) and ``b`` (row ``q``) and the arm
    forces times lengths ``g_p, g_q`` of a slot, ``b (x) g_p`` is added to
    ``Cs`` of arm ``p`` and ``a (x) g_q`` to that of arm ``q``
    (:func:`_pack_scatter` turns them into the centroid shares).
    """
    W = _LANES
    ncol = 0
    r = 0
    while r < ns:
        p = pairs[s0 + r, 0]
        r1 = r + 1
        while r1 < ns and pairs[s0 + r1, 0] == p:
            r1 += 1
        for L in range(13 * W):
            Acc[L] = 0.0
        bp = 4 * W * p
        xp = 3 * W * p
        cp = 9 * W * p
        for rr in range(r, r1):
            q = pairs[s0 + rr, 1]
            bq = 4 * W * q
            xq = 3 * W * q
            cq = 9 * W * q
            for L in range(W):
                gpx, gpy, gpz, gqx, gqy, gqz, e3, col = _slot_term(U, bp, bq, L,
                                                                   RK[rr, 0, L], RK[rr, 1, L])
                Acc[L] += gpx
                Acc[W + L] += gpy
                Acc[2 * W + L] += gpz
                Acc[3 * W + L] += e3
                Fs[bq + L] += gqx
                Fs[bq + W + L] += gqy
                Fs[bq + 2 * W + L] += gqz
                Fs[bq + 3 * W + L] += e3
                ncol += col
                ax = X[xp + L]
                ay = X[xp + W + L]
                az = X[xp + 2 * W + L]
                bx = X[xq + L]
                by = X[xq + W + L]
                bz = X[xq + 2 * W + L]
                Acc[4 * W + L] += bx * gpx
                Acc[5 * W + L] += bx * gpy
                Acc[6 * W + L] += bx * gpz
                Acc[7 * W + L] += by * gpx
                Acc[8 * W + L] += by * gpy
                Acc[9 * W + L] += by * gpz
                Acc[10 * W + L] += bz * gpx
                Acc[11 * W + L] += bz * gpy
                Acc[12 * W + L] += bz * gpz
                Cs[cq + L] += ax * gqx
                Cs[cq + W + L] += ax * gqy
                Cs[cq + 2 * W + L] += ax * gqz
                Cs[cq + 3 * W + L] += ay * gqx
                Cs[cq + 4 * W + L] += ay * gqy
                Cs[cq + 5 * W + L] += ay * gqz
                Cs[cq + 6 * W + L] += az * gqx
                Cs[cq + 7 * W + L] += az * gqy
                Cs[cq + 8 * W + L] += az * gqz
        for L in range(4 * W):
            Fs[bp + L] += Acc[L]
        for L in range(9 * W):
            Cs[cp + L] += Acc[4 * W + L]
        r = r1
    return ncol


@njit(**JIT)
def _pack_collinear(U, X, Fs, Cs, RK, pairs, s0, ns, want_virial):
    """Forces of the exactly collinear angles of a pack (``sin zeta <= 1e-14``).

    A fixed perpendicular ``n`` of ``u`` serves as the normal of both arms:
    ``k s (n x u)`` and ``k s (v x n)`` are added to the sums of arms ``p``
    and ``q`` (the one-sided derivative of :func:`angle_forces`).
    """
    W = _LANES
    for r in range(ns):
        p = np.int64(pairs[s0 + r, 0])
        q = np.int64(pairs[s0 + r, 1])
        for L in range(W):
            kk = RK[r, 1, L]
            ilp = U[(4 * p + 3) * W + L]
            ilq = U[(4 * q + 3) * W + L]
            if kk == 0.0 or ilp == 0.0 or ilq == 0.0:
                continue
            ux = U[4 * p * W + L]
            uy = U[(4 * p + 1) * W + L]
            uz = U[(4 * p + 2) * W + L]
            vx = U[4 * q * W + L]
            vy = U[(4 * q + 1) * W + L]
            vz = U[(4 * q + 2) * W + L]
            zeta, _, isn = _zeta(ux, uy, uz, vx, vy, vz)
            if isn != 0.0:
                continue
            hh = kk * (zeta - RK[r, 0, L])
            nx, ny, nz = _perp_unit(ux, uy, uz)
            g = (hh * (ny * uz - nz * uy), hh * (nz * ux - nx * uz), hh * (nx * uy - ny * ux))
            gq = (hh * (vy * nz - vz * ny), hh * (vz * nx - vx * nz), hh * (vx * ny - vy * nx))
            for d in range(3):
                Fs[(4 * p + d) * W + L] += g[d]
                Fs[(4 * q + d) * W + L] += gq[d]
            if want_virial:
                for a_ in range(3):
                    for b_ in range(3):
                        Cs[(9 * p + 3 * a_ + b_) * W + L] += X[(3 * q + a_) * W + L] * g[b_]
                        Cs[(9 * q + 3 * a_ + b_) * W + L] += X[(3 * p + a_) * W + L] * gq[b_]


@njit(**JIT)
def _pack_scatter(U, X, Fs, Cs, V, vertex, arms, b, a0, m, Ac, Wc, wv, want_virial):
    """Add the arm sums of pack ``b`` to the members and vertices: ``Ac`` (fx fy fz e), ``Wc``.

    Arm ``s`` of lane ``L`` gets the force ``f_s = Fs/|a_s|`` (left in
    ``Fs``) and the energy sum, the vertex minus the sum of the forces and
    half the energy sum (each angle adds a third of its energy to two arms;
    the sums per lane in ``V``).  With the virial sums ``C_s``
    (:func:`_pack_pairs_virial`, forces times lengths) the centroid shares
    ``(c - x_m) (x) f_m`` of all angles add up to
    ``C_s/(3 |a_s|) - 2 a_s (x) f_s / 3`` for the arm and
    ``-sum_s (a_s (x) f_s + C_s/|a_s|) / 3`` for the vertex.
    """
    W = _LANES
    third = 1.0 / 3.0
    for L in range(4 * W):
        V[L] = 0.0
    for s in range(m):
        u = 4 * W * s
        for L in range(W):
            il = U[u + 3 * W + L]
            fx = il * Fs[u + L]
            fy = il * Fs[u + W + L]
            fz = il * Fs[u + 2 * W + L]
            Fs[u + L] = fx
            Fs[u + W + L] = fy
            Fs[u + 2 * W + L] = fz
            V[L] += fx
            V[W + L] += fy
            V[2 * W + L] += fz
            V[3 * W + L] += Fs[u + 3 * W + L]
    for s in range(m):
        u = 4 * W * s
        for L in range(W):
            i = arms[a0 + s, L]
            Ac[i, 0] += Fs[u + L]
            Ac[i, 1] += Fs[u + W + L]
            Ac[i, 2] += Fs[u + 2 * W + L]
            Ac[i, 3] += Fs[u + 3 * W + L]
    for L in range(W):
        j = vertex[b, L]
        Ac[j, 0] -= V[L]
        Ac[j, 1] -= V[W + L]
        Ac[j, 2] -= V[2 * W + L]
        Ac[j, 3] += 0.5 * V[3 * W + L]
    if want_virial:
        for L in range(W):
            wv[:] = 0.0
            for s in range(m):
                i = arms[a0 + s, L]
                u = 4 * W * s + L
                il = U[u + 3 * W]
                f = (Fs[u], Fs[u + W], Fs[u + 2 * W])
                for a_ in range(3):
                    xa = X[(3 * s + a_) * W + L]
                    for b_ in range(3):
                        c = il * Cs[(9 * s + 3 * a_ + b_) * W + L]
                        xf = xa * f[b_]
                        Wc[i, 3 * a_ + b_] += third * c - 2.0 * third * xf
                        wv[3 * a_ + b_] -= third * (xf + c)
            j = vertex[b, L]
            for a_ in range(9):
                Wc[j, a_] += wv[a_]


@dual
def packed_angle_forces(x, values, members, vertex, arm_ptr, arms, pair_ptr, pairs, bounds,
                        want_virial):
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

    The angles come in packs (:func:`pack_angles`): the arms of 32 vertex
    groups are loaded and normalised once, side by side, and each pair slot
    is evaluated for the 32 groups at once in a loop the compiler
    vectorises, with contiguous loads and sums per arm (no gather or
    scatter per angle); each arm's force is scattered once.  Only the
    particles in the angles are touched (``members``).

    Parameters
    ----------
    x : (G, 3) float64, um
        Positions.
    values : (S, 2, _LANES) float64
        Rest angle (rad) and stiffness (pN um/rad^2) of each slot and lane,
        :func:`pack_values`.
    members, vertex, arm_ptr, arms, pair_ptr, pairs
        The packs of the angles, :func:`pack_angles`.
    bounds : (nchunks+1,) int64
        Pack ranges, one per thread (:func:`pack_bounds`).
    want_virial : bool
        Also compute the per-agent virials (centroid convention).

    Returns
    -------
    energies (G,) pN um (a third of each term to each member), forces
    (G, 3) pN, virials (G, 3, 3) pN um (shape (0, 3, 3) unless ``want_virial``).
    """
    W = _LANES
    n = x.shape[0]
    nm = members.shape[0]
    nch = bounds.shape[0] - 1
    npk = arm_ptr.shape[0] - 1
    mmax = 0
    for b in range(npk):
        mmax = max(mmax, arm_ptr[b + 1] - arm_ptr[b])
    xc = np.empty((nm, 3))
    for c in range(nm):
        i = members[c]
        xc[c, 0] = x[i, 0]
        xc[c, 1] = x[i, 1]
        xc[c, 2] = x[i, 2]
    acc = np.zeros((nch, nm, 4))  # fx fy fz e: one record per particle
    Wb = np.zeros((nch, nm if want_virial else 0, 9))
    for c in prange(nch):
        # per arm row and lane: X ax ay az (um); U ux uy uz 1/|a|; sums Fs, Cs
        X = np.empty(3 * mmax * W)
        U = np.empty(4 * mmax * W)
        Fs = np.empty(4 * mmax * W)
        Cs = np.empty(9 * mmax * W if want_virial else 0)
        Acc = np.empty(13 * W)
        wv = np.empty(9)
        for b in range(bounds[c], bounds[c + 1]):
            a0 = arm_ptr[b]
            m = arm_ptr[b + 1] - a0
            s0 = pair_ptr[b]
            ns = pair_ptr[b + 1] - s0
            _pack_arms(xc, vertex, arms, b, a0, m, X)
            _pack_units(X, U, Fs, Cs, m, want_virial)
            RKb = values[s0:s0 + ns]
            if want_virial:
                ncol = _pack_pairs_virial(U, X, Fs, Cs, Acc, RKb, pairs, s0, ns)
            else:
                ncol = _pack_pairs(U, Fs, Acc, RKb, pairs, s0, ns)
            if ncol > 0:
                _pack_collinear(U, X, Fs, Cs, RKb, pairs, s0, ns, want_virial)
            _pack_scatter(U, X, Fs, Cs, Acc, vertex, arms, b, a0, m, acc[c], Wb[c], wv,
                          want_virial)
    E = np.zeros(n)
    F = np.zeros((n, 3))
    Wt = np.zeros((n if want_virial else 0, 3, 3))
    for c in prange(nm):
        i = members[c]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        e = 0.0
        for h in range(nch):
            fx += acc[h, c, 0]
            fy += acc[h, c, 1]
            fz += acc[h, c, 2]
            e += acc[h, c, 3]
        F[i, 0] = fx
        F[i, 1] = fy
        F[i, 2] = fz
        E[i] = e
        if want_virial:
            for h in range(nch):
                for a in range(3):
                    for q in range(3):
                        Wt[i, a, q] += Wb[h, c, 3 * a + q]
    return E, F, Wt


class _GroupedAngleForces:
    """:func:`packed_angle_forces` on angles grouped by :func:`group_angles`.

    ``angle_forces(n, x, rest, k, vertex, arm_ptr, arms, angle_ptr, slots,
    bounds, want_virial)``: the groups are packed on each call
    (:func:`pack_angles`) into as many thread ranges as ``bounds`` has
    (:func:`pack_bounds`), so the results are those of
    :func:`packed_angle_forces`.  Callers that evaluate the same angles
    repeatedly pack them once (:attr:`asefilm.gel.GelNetwork.angle_packs`).
    ``angle_forces.serial`` and ``angle_forces.parallel`` run the two
    compiled variants, calling picks by size as :class:`asefilm._numba.Dual`.
    """

    __name__ = "angle_forces"

    def _packed(self, x, rest, k, vertex, arm_ptr, arms, angle_ptr, slots, bounds, want_virial):
        packs = pack_angles(ungroup_angles(vertex, arm_ptr, arms, angle_ptr, slots))
        return (x, pack_values(packs[6], rest, k), *packs[:6],
                pack_bounds(packs[4], len(bounds) - 1), want_virial)

    def serial(self, *args):
        return packed_angle_forces.serial(*self._packed(*args))

    def parallel(self, *args):
        return packed_angle_forces.parallel(*self._packed(*args))

    def __call__(self, n, *args):
        return packed_angle_forces(n, *self._packed(*args))


#: harmonic bond angles on grouped angles (:class:`_GroupedAngleForces`)
angle_forces = _GroupedAngleForces()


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


@njit(**JIT)
def _gn_block(k, la, ja, lb, jb, rows, cols, vals, pos):
    for a in range(3):
        for b in range(3):
            rows[pos] = la + a
            cols[pos] = lb + b
            vals[pos] = k * ja[a] * jb[b]
            pos += 1
    return pos


@njit(**JIT)
def gel_gn_coo(bonds, k_bond, angles, k_angle, x, loc, near, do_bonds, do_angles):
    """COO entries ``(rows, cols, vals)`` of the Gauss-Newton Hessian of the
    gel's bonds (``k_r n n^T``) and angles (``k_zeta grad(zeta) grad(zeta)^T``)
    over the members where ``near`` is True, at the local unknowns ``loc``
    (first of three per sphere; every near sphere must have one,
    ``loc >= 0``); members not ``near`` enter as fixed.
    Straight angles are bounded (``sin zeta >= 1e-3``).  The numpy original
    is :func:`asefilm.reference_confinement.gel_gn_reference`."""
    n = 0
    if do_bonds:
        for t in range(bonds.shape[0]):
            m = int(near[bonds[t, 0]]) + int(near[bonds[t, 1]])
            n += 9 * m * m
    if do_angles:
        for t in range(angles.shape[0]):
            m = int(near[angles[t, 0]]) + int(near[angles[t, 1]]) + int(near[angles[t, 2]])
            n += 9 * m * m
    rows = np.empty(n, np.int64)
    cols = np.empty(n, np.int64)
    vals = np.empty(n)
    pos = 0
    J = np.empty((3, 3))
    mem = np.empty(3, np.int64)
    if do_bonds:
        for t in range(bonds.shape[0]):
            i = bonds[t, 0]
            j = bonds[t, 1]
            if not (near[i] or near[j]):
                continue
            d0 = x[j, 0] - x[i, 0]
            d1 = x[j, 1] - x[i, 1]
            d2 = x[j, 2] - x[i, 2]
            r = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
            J[0, 0] = -d0 / r
            J[0, 1] = -d1 / r
            J[0, 2] = -d2 / r
            J[1, 0] = d0 / r
            J[1, 1] = d1 / r
            J[1, 2] = d2 / r
            mem[0] = i
            mem[1] = j
            # the member loops written out for bonds and angles: a shared
            # function made the assembly 10-35 % slower
            for p in range(2):
                if not near[mem[p]]:
                    continue
                for q in range(2):
                    if near[mem[q]]:
                        pos = _gn_block(k_bond[t], loc[mem[p]], J[p], loc[mem[q]], J[q],
                                        rows, cols, vals, pos)
    if do_angles:
        for t in range(angles.shape[0]):
            ia = angles[t, 0]
            iv = angles[t, 1]
            ic = angles[t, 2]
            if not (near[ia] or near[iv] or near[ic]):
                continue
            u0 = x[ia, 0] - x[iv, 0]
            u1 = x[ia, 1] - x[iv, 1]
            u2 = x[ia, 2] - x[iv, 2]
            w0 = x[ic, 0] - x[iv, 0]
            w1 = x[ic, 1] - x[iv, 1]
            w2 = x[ic, 2] - x[iv, 2]
            lu = max(math.sqrt(u0 * u0 + u1 * u1 + u2 * u2), 1e-12)
            lw = max(math.sqrt(w0 * w0 + w1 * w1 + w2 * w2), 1e-12)
            u0 /= lu
            u1 /= lu
            u2 /= lu
            w0 /= lw
            w1 /= lw
            w2 /= lw
            cz = u0 * w0 + u1 * w1 + u2 * w2
            sz = math.sqrt(max(1.0 - cz * cz, 1e-6))
            J[0, 0] = (cz * u0 - w0) / (lu * sz)
            J[0, 1] = (cz * u1 - w1) / (lu * sz)
            J[0, 2] = (cz * u2 - w2) / (lu * sz)
            J[2, 0] = (cz * w0 - u0) / (lw * sz)
            J[2, 1] = (cz * w1 - u1) / (lw * sz)
            J[2, 2] = (cz * w2 - u2) / (lw * sz)
            for a in range(3):
                J[1, a] = -(J[0, a] + J[2, a])
            mem[0] = ia
            mem[1] = iv
            mem[2] = ic
            for p in range(3):
                if not near[mem[p]]:
                    continue
                for q in range(3):
                    if near[mem[q]]:
                        pos = _gn_block(k_angle[t], loc[mem[p]], J[p], loc[mem[q]], J[q],
                                        rows, cols, vals, pos)
    return rows, cols, vals
