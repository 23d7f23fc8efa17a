"""Sum of cell-cell Hertz contacts, eq. (1)-(2), over a half neighbour list."""
import math

import numpy as np

from .._numba import dual, njit, prange
from .geometry import fallback_normal, segment_closest
from .hertz import hertz_shell_core, hertz_stiffness


@dual
def cellcell_forces(x, u, h, r, A, B, delta_c, offsets, nbr, bounds, want_virial):
    """Forces, torques, per-agent energies and virials of rod-rod contacts.

    Parameters
    ----------
    x, u : (N, 3) float64
        Centres (um) and unit directors.
    h, r : (N,) float64, um
        Half lengths and radii; overlap ``delta = r_i + r_j - |d|``.
    A, B : float
        ``E0 sqrt(R)`` and ``Ec sqrt(R)`` (pN um^-5/2 ... see :mod:`.hertz`).
    delta_c : float, um
        Shell thickness ``R - Rc`` where the law switches.
    offsets, nbr : CSR half list (:func:`.neighbors.build_half_list`).
    bounds : (nchunks+1,) int64
        Agent ranges worked on by one thread each, with private buffers.
    want_virial : bool
        Compute the (N, 3, 3) virial ``W_i = sum_c (x_c - x_i) (x) F_ic``
        (x_c the contact point, midway between the closest points).

    Returns
    -------
    energy (N,) pN um, forces (N, 3) pN, torques (N, 3) pN um,
    virial (N, 3, 3) pN um (zeros of shape (0, 3, 3) unless ``want_virial``),
    stiffness (N,) pN/um, the sum over an agent's contacts of ``dF/d delta + F/|d|``
    (normal plus geometric stiffness; the integrator's stability bound),
    ncontacts (int).
    """
    n = x.shape[0]
    nch = bounds.shape[0] - 1
    nv = n if want_virial else 0
    Fb = np.zeros((nch, n, 3))
    Tb = np.zeros((nch, n, 3))
    Eb = np.zeros((nch, n))
    Kb = np.zeros((nch, n))
    Wb = np.zeros((nch, nv, 3, 3))
    ncont = np.zeros(nch, np.int64)
    for c in prange(nch):
        for i in range(bounds[c], bounds[c + 1]):
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                s, t = segment_closest(x[i, 0], x[i, 1], x[i, 2], u[i, 0], u[i, 1], u[i, 2], h[i],
                                       x[j, 0], x[j, 1], x[j, 2], u[j, 0], u[j, 1], u[j, 2], h[j])
                pix = x[i, 0] + s * u[i, 0]
                piy = x[i, 1] + s * u[i, 1]
                piz = x[i, 2] + s * u[i, 2]
                pjx = x[j, 0] + t * u[j, 0]
                pjy = x[j, 1] + t * u[j, 1]
                pjz = x[j, 2] + t * u[j, 2]
                dx = pix - pjx
                dy = piy - pjy
                dz = piz - pjz
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                delta = r[i] + r[j] - dist
                if delta <= 0.0:
                    continue
                e, f = hertz_shell_core(delta, A, B, delta_c)
                if dist > 1e-12:
                    ex = dx / dist
                    ey = dy / dist
                    ez = dz / dist
                else:
                    ex, ey, ez = fallback_normal(u[i, 0], u[i, 1], u[i, 2], u[j, 0], u[j, 1], u[j, 2])
                fx = f * ex
                fy = f * ey
                fz = f * ez
                ncont[c] += 1
                kc = hertz_stiffness(delta, A, B, delta_c) + f / max(dist, 1e-3)
                Kb[c, i] += kc
                Kb[c, j] += kc
                Eb[c, i] += 0.5 * e
                Eb[c, j] += 0.5 * e
                Fb[c, i, 0] += fx
                Fb[c, i, 1] += fy
                Fb[c, i, 2] += fz
                Fb[c, j, 0] -= fx
                Fb[c, j, 1] -= fy
                Fb[c, j, 2] -= fz
                # arms from the centres to the closest points
                aix = s * u[i, 0]
                aiy = s * u[i, 1]
                aiz = s * u[i, 2]
                ajx = t * u[j, 0]
                ajy = t * u[j, 1]
                ajz = t * u[j, 2]
                Tb[c, i, 0] += aiy * fz - aiz * fy
                Tb[c, i, 1] += aiz * fx - aix * fz
                Tb[c, i, 2] += aix * fy - aiy * fx
                Tb[c, j, 0] -= ajy * fz - ajz * fy
                Tb[c, j, 1] -= ajz * fx - ajx * fz
                Tb[c, j, 2] -= ajx * fy - ajy * fx
                if want_virial:
                    # contact point midway between the closest points
                    bix = aix - 0.5 * dx
                    biy = aiy - 0.5 * dy
                    biz = aiz - 0.5 * dz
                    bjx = ajx + 0.5 * dx
                    bjy = ajy + 0.5 * dy
                    bjz = ajz + 0.5 * dz
                    bi = (bix, biy, biz)
                    bj = (bjx, bjy, bjz)
                    ff = (fx, fy, fz)
                    for a in range(3):
                        for b in range(3):
                            Wb[c, i, a, b] += bi[a] * ff[b]
                            Wb[c, j, a, b] -= bj[a] * ff[b]
    E = np.zeros(n)
    K = np.zeros(n)
    F = np.zeros((n, 3))
    T = np.zeros((n, 3))
    W = np.zeros((nv, 3, 3))
    for i in prange(n):
        for c in range(nch):
            E[i] += Eb[c, i]
            K[i] += Kb[c, i]
            for a in range(3):
                F[i, a] += Fb[c, i, a]
                T[i, a] += Tb[c, i, a]
            if want_virial:
                for a in range(3):
                    for b in range(3):
                        W[i, a, b] += Wb[c, i, a, b]
    return E, F, T, W, K, ncont.sum()
