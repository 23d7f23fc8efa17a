"""Cell-gel contact and adhesion, eq. (3)-(6), over a rod-sphere cross list.

A gel sphere j (centre ``y``, radius ``R_gel``) meets rod i (centre ``x``,
unit director ``n``, half length ``h``, radius ``R``) at the point of the
centre segment closest to ``y``, ``p = x + s n`` with
``s = clamp(n . (y - x), -h, h)`` (so spheres touching a cap are included).
With ``d = |p - y|`` and overlap ``delta = R + R_gel - d``:

* repulsion, eq. (3): :func:`.hertz.hertz_shell_core` with
  ``R_eq = 2 R_gel R/(R + R_gel)``, ``A = E0 R_eq^(1/2)``,
  ``B = Ec R_eq^(1/2)`` and the switch at ``delta = R - Rc``;
* adhesion, eq. (4): attractive force ``pi a^2 gamma_cg`` with
  ``a^2 = delta R_eq``, the derivative of the energy
  ``U_adh = -pi gamma_cg R_eq delta^2 / 2`` (pN um; ``gamma_cg`` in pN/um).

The force on the rod is ``f e`` with ``e = (p - y)/d`` and
``f = U_rep'(delta) - pi gamma_cg R_eq delta`` (positive: repulsive), on the
sphere ``-f e``; the moment about the rod centre, eq. (5)-(6), is
``s n x f e``.  Since ``d`` is the minimum over ``s`` of the distance, these
are the exact derivatives of the energy.  A sphere centre on the axis
(``d = 0``) gets the fallback normal of :func:`.geometry.fallback_normal`.

Virials (Love-Weber, as in :mod:`.cellcell`): the contact point lies on the
line of the closest points, in the middle of the overlap,
``x_c = p - (R - delta/2) e``; ``W_rod = (x_c - x) (x) F``,
``W_sphere = (x_c - y) (x) (-F)``.
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange
from .geometry import fallback_normal
from .hertz import hertz_shell_core, hertz_stiffness
from .neighbors import _grid

__all__ = ["build_cross_list", "cellgel_forces", "cellgel_pair", "cell_gel"]


@njit(**JIT)
def cellgel_pair(cx, cy, cz, nx, ny, nz, h, R, yx, yy, yz, Rg, E0, Ec, Rc, gamma):
    """One rod-sphere contact.

    Returns ``(touch, e, f, ex, ey, ez, s, delta)``: energy (pN um), force
    magnitude on the rod along ``e`` (pN, positive repulsive), the unit
    normal from the sphere to the axis, the axis coordinate of the contact
    (um) and the overlap (um).
    """
    s = nx * (yx - cx) + ny * (yy - cy) + nz * (yz - cz)
    if s < -h:
        s = -h
    elif s > h:
        s = h
    dx = cx + s * nx - yx
    dy = cy + s * ny - yy
    dz = cz + s * nz - yz
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    delta = R + Rg - dist
    if delta <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, s, delta
    Req = 2.0 * Rg * R / (R + Rg)
    sq = math.sqrt(Req)
    e, f = hertz_shell_core(delta, E0 * sq, Ec * sq, R - Rc)
    e -= 0.5 * math.pi * gamma * Req * delta * delta
    f -= math.pi * gamma * Req * delta
    if dist > 1e-12:
        ex = dx / dist
        ey = dy / dist
        ez = dz / dist
    else:
        ex, ey, ez = fallback_normal(nx, ny, nz, 0.0, 0.0, 0.0)
    return True, e, f, ex, ey, ez, s, delta


@njit(**JIT)
def _scan_cross(i, xr, ur, hr, rr, xs, rs, skin, maxrs, lo, bsize, nb, start, order, out, pos):
    """Count (pos < 0) or write the spheres within reach of rod i."""
    reach = rr[i] + maxrs + skin
    imin = np.empty(3, np.int64)
    imax = np.empty(3, np.int64)
    for d in range(3):
        a = xr[i, d] - hr[i] * ur[i, d]
        b = xr[i, d] + hr[i] * ur[i, d]
        mn = min(a, b) - reach
        mx = max(a, b) + reach
        imin[d] = max(0, int(math.floor((mn - lo[d]) / bsize)))
        imax[d] = min(nb[d] - 1, int(math.floor((mx - lo[d]) / bsize)))
    cnt = 0
    for ix in range(imin[0], imax[0] + 1):
        for iy in range(imin[1], imax[1] + 1):
            for iz in range(imin[2], imax[2] + 1):
                bb = (ix * nb[1] + iy) * nb[2] + iz
                for q in range(start[bb], start[bb + 1]):
                    j = order[q]
                    s = (ur[i, 0] * (xs[j, 0] - xr[i, 0]) + ur[i, 1] * (xs[j, 1] - xr[i, 1])
                         + ur[i, 2] * (xs[j, 2] - xr[i, 2]))
                    s = min(max(s, -hr[i]), hr[i])
                    dx = xr[i, 0] + s * ur[i, 0] - xs[j, 0]
                    dy = xr[i, 1] + s * ur[i, 1] - xs[j, 1]
                    dz = xr[i, 2] + s * ur[i, 2] - xs[j, 2]
                    cut = rr[i] + rs[j] + skin
                    if dx * dx + dy * dy + dz * dz < cut * cut:
                        if pos >= 0:
                            out[pos + cnt] = j
                        cnt += 1
    return cnt


@dual
def build_cross_list(xr, ur, hr, rr, xs, rs, skin):
    """Rod-sphere neighbour list in CSR form, from a cell list on the spheres.

    Sphere j enters the list of rod i when the distance from its centre to
    the rod's centre segment is below ``r_i + R_gel,j + skin``.  The list is
    complete until a segment end point or a sphere has moved by more than
    ``skin/2`` (:func:`.neighbors.max_endpoint_displacement` with ``h = 0``
    for the spheres).

    Parameters
    ----------
    xr, ur : (Nr, 3) float64
        Rod centres (um) and unit directors.
    hr, rr : (Nr,) float64, um
        Rod half lengths and radii.
    xs : (Ns, 3) float64, um
        Sphere centres.
    rs : (Ns,) float64, um
        Sphere radii.
    skin : float, um

    Returns
    -------
    offsets : (Nr+1,) int64
    neighbors : (M,) int64
        Spheres of rod i are ``neighbors[offsets[i]:offsets[i+1]]``, ascending
        within a cell-list bin.
    """
    nr = xr.shape[0]
    ns = xs.shape[0]
    offsets = np.zeros(nr + 1, np.int64)
    if nr == 0 or ns == 0:
        return offsets, np.empty(0, np.int64)
    maxrs = 0.0
    for j in range(ns):
        maxrs = max(maxrs, rs[j])
    maxrr = 0.0
    for i in range(nr):
        maxrr = max(maxrr, rr[i])
    bsize = maxrr + maxrs + skin
    nb, binof, start, order = _grid(xs, bsize, 4 * ns + 64)
    lo = np.empty(3)
    for d in range(3):
        lo[d] = np.inf
    for j in range(ns):
        for d in range(3):
            lo[d] = min(lo[d], xs[j, d])
    # _grid may have enlarged the bin size to bound the grid: recover it
    hi = np.empty(3)
    for d in range(3):
        hi[d] = -np.inf
    for j in range(ns):
        for d in range(3):
            hi[d] = max(hi[d], xs[j, d])
    bs = bsize
    while True:
        tot = 1
        for d in range(3):
            tot *= max(1, int((hi[d] - lo[d]) / bs) + 1)
        if tot <= 4 * ns + 64:
            break
        bs *= 1.26
    counts = np.zeros(nr, np.int64)
    dummy = np.empty(0, np.int64)
    for i in prange(nr):
        counts[i] = _scan_cross(i, xr, ur, hr, rr, xs, rs, skin, maxrs, lo, bs, nb, start,
                                order, dummy, -1)
    for i in range(nr):
        offsets[i + 1] = offsets[i] + counts[i]
    nbr = np.empty(offsets[nr], np.int64)
    for i in prange(nr):
        _scan_cross(i, xr, ur, hr, rr, xs, rs, skin, maxrs, lo, bs, nb, start, order, nbr,
                    offsets[i])
    return offsets, nbr


@dual
def cellgel_forces(xr, ur, hr, rr, xs, rs, E0, Ec, Rc, gamma, offsets, nbr, bounds,
                   want_virial):
    """Energies, forces, torques and virials of rod-sphere contacts.

    Parameters
    ----------
    xr, ur : (Nr, 3) float64
        Rod centres (um) and unit directors.
    hr, rr : (Nr,) float64, um
        Rod half lengths and radii.
    xs : (Ns, 3) float64, um
        Gel sphere centres.
    rs : (Ns,) float64, um
        Gel sphere radii.
    E0, Ec : float, Pa
        Shell and core stiffness of eq. (3).
    Rc : float, um
        Hard-core radius; the law switches at ``delta = R - Rc``.
    gamma : float, pN/um
        Cell-gel adhesion energy ``gamma_cg`` of eq. (4).
    offsets, nbr : CSR cross list (:func:`build_cross_list`).
    bounds : (nchunks+1,) int64
        Rod ranges worked on by one thread each; spheres get thread-private
        buffers (:func:`.neighbors.chunk_bounds`).
    want_virial : bool

    Returns
    -------
    energy_rods (Nr,), energy_spheres (Ns,) pN um (half of each contact each),
    forces_rods (Nr, 3), forces_spheres (Ns, 3) pN, torques_rods (Nr, 3) pN um,
    virial_rods (Nr, 3, 3), virial_spheres (Ns, 3, 3) pN um (shape (0, 3, 3)
    unless ``want_virial``), ncontacts (int), stiffness_rods (Nr,),
    stiffness_spheres (Ns,) pN/um (sum over contacts of the repulsive
    ``dF/d delta + |F|/d``, the integrator's stability bound).
    """
    nr = xr.shape[0]
    ns = xs.shape[0]
    nch = bounds.shape[0] - 1
    nvr = nr if want_virial else 0
    nvs = ns if want_virial else 0
    Er = np.zeros(nr)
    Fr = np.zeros((nr, 3))
    Tr = np.zeros((nr, 3))
    Wr = np.zeros((nvr, 3, 3))
    Eb = np.zeros((nch, ns))
    Kr = np.zeros(nr)
    Kb = np.zeros((nch, ns))
    Fb = np.zeros((nch, ns, 3))
    Wb = np.zeros((nch, nvs, 3, 3))
    ncont = np.zeros(nch, np.int64)
    for c in prange(nch):
        for i in range(bounds[c], bounds[c + 1]):
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                t, e, f, ex, ey, ez, s, delta = cellgel_pair(
                    xr[i, 0], xr[i, 1], xr[i, 2], ur[i, 0], ur[i, 1], ur[i, 2], hr[i], rr[i],
                    xs[j, 0], xs[j, 1], xs[j, 2], rs[j], E0, Ec, Rc, gamma)
                if not t:
                    continue
                ncont[c] += 1
                Req = 2.0 * rs[j] * rr[i] / (rr[i] + rs[j])
                sq = math.sqrt(Req)
                kc = hertz_stiffness(delta, E0 * sq, Ec * sq, rr[i] - Rc) + \
                    abs(f) / max(rr[i] + rs[j] - delta, 1e-3)
                Kr[i] += kc
                Kb[c, j] += kc
                fx = f * ex
                fy = f * ey
                fz = f * ez
                Er[i] += 0.5 * e
                Eb[c, j] += 0.5 * e
                Fr[i, 0] += fx
                Fr[i, 1] += fy
                Fr[i, 2] += fz
                Fb[c, j, 0] -= fx
                Fb[c, j, 1] -= fy
                Fb[c, j, 2] -= fz
                ax = s * ur[i, 0]
                ay = s * ur[i, 1]
                az = s * ur[i, 2]
                Tr[i, 0] += ay * fz - az * fy
                Tr[i, 1] += az * fx - ax * fz
                Tr[i, 2] += ax * fy - ay * fx
                if want_virial:
                    back = rr[i] - 0.5 * delta
                    # contact point relative to the rod centre and to the sphere
                    bi = (ax - back * ex, ay - back * ey, az - back * ez)
                    bj = (xr[i, 0] + bi[0] - xs[j, 0], xr[i, 1] + bi[1] - xs[j, 1],
                          xr[i, 2] + bi[2] - xs[j, 2])
                    ff = (fx, fy, fz)
                    for a in range(3):
                        for b in range(3):
                            Wr[i, a, b] += bi[a] * ff[b]
                            Wb[c, j, a, b] -= bj[a] * ff[b]
    Es = np.zeros(ns)
    Ks = np.zeros(ns)
    Fs = np.zeros((ns, 3))
    Ws = np.zeros((nvs, 3, 3))
    for j in prange(ns):
        for c in range(nch):
            Es[j] += Eb[c, j]
            Ks[j] += Kb[c, j]
            for a in range(3):
                Fs[j, a] += Fb[c, j, a]
            if want_virial:
                for a in range(3):
                    for b in range(3):
                        Ws[j, a, b] += Wb[c, j, a, b]
    return Er, Es, Fr, Fs, Tr, Wr, Ws, ncont.sum(), Kr, Ks


# ---------------------------------------------------------------- wrapper
def cell_gel(rod_positions, directors, lengths, rod_radii, gel_positions, gel_radii, *,
             E0, Ec, Rc, gamma_cg, want_virial=True, nchunks=1):
    """Validated one-shot evaluation: builds the cross list (no skin) and
    calls :func:`cellgel_forces`; returns its outputs.

    ``lengths`` are cylinder lengths L (um), ``0 < Rc < min(rod_radii)``,
    ``E0, Ec > 0`` (Pa), ``gamma_cg >= 0`` (pN/um).

    Examples
    --------
    >>> er, es, fr, fs, tr, wr, ws, nc = cell_gel(
    ...     [[0, 0, 0]], [[1, 0, 0]], [2.0], [0.8], [[0, 0, 1.7]], [1.0],
    ...     E0=300.0, Ec=3e4, Rc=0.5, gamma_cg=0.0)
    >>> nc, bool(fr[0, 2] < 0), bool(fs[0, 2] > 0)
    (1, True, True)
    """
    from .neighbors import chunk_bounds
    from .substrate import _as_array, _positive, _rods
    xr, ur, hr, rr = _rods(rod_positions, directors, lengths, rod_radii)
    xs = _as_array("gel_positions", gel_positions, (3,))
    rs = _as_array("gel_radii", gel_radii, (), len(xs))
    if len(rs) and np.min(rs) <= 0:
        raise ValueError("gel_radii must be > 0 (um)")
    E0 = _positive("E0", E0, "Pa")
    Ec = _positive("Ec", Ec, "Pa")
    gamma_cg = _positive("gamma_cg", gamma_cg, "pN/um", allow_zero=True)
    Rc = float(Rc)
    rmin = float(np.min(rr)) if len(rr) else math.inf
    if not (0.0 < Rc < rmin):
        raise ValueError(f"Rc = {Rc!r} um is outside the allowed range (0, {rmin!r}) "
                         f"(0 < Rc < rod radius)")
    offsets, nbr = build_cross_list(len(xr), xr, ur, hr, rr, xs, rs, 0.0)
    bounds = chunk_bounds(offsets, int(nchunks))
    return cellgel_forces(len(xr) + len(xs), xr, ur, hr, rr, xs, rs, E0, Ec, Rc, gamma_cg,
                          offsets, nbr, bounds, bool(want_virial))[:8]
