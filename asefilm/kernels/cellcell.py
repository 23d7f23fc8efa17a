"""Sum of cell-cell Hertz contacts, eq. (1)-(2), over a half neighbour list.

Each thread works on a range of agents (``bounds``) and accumulates into its
own buffer, one interleaved record of eight numbers per agent (force,
torque, energy, stiffness: one cache line, where four separate arrays cost
four), and the buffers are summed into the results.  The Hertz law, its
stiffness and the shared square roots are evaluated once per contact
(:func:`_hertz_efk`, the same expressions as :mod:`.hertz`), the closest
points without unpredictable branches (:func:`segment_closest_minmax`),
regularised (:func:`segment_closest_regularised`, which matters where rods
are nearly parallel).
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange
from .geometry import axis_products, fallback_normal


@njit(**JIT)
def segment_closest_minmax(cix, ciy, ciz, nix, niy, niz, hi,
                           cjx, cjy, cjz, njx, njy, njz, hj):
    """:func:`.geometry.segment_closest` with the clamps of the general case
    written as ``min``/``max`` and the choice as a select: the same numbers
    bit for bit, without the branches that random orientations make
    unpredictable (twice as fast on dense colonies)."""
    b, c, f = axis_products(cix, ciy, ciz, nix, niy, niz, cjx, cjy, cjz, njx, njy, njz)
    den = 1.0 - b * b
    if den > 1e-10:
        s = min(max((b * f - c) / den, -hi), hi)
        t = f + b * s
        tc = min(max(t, -hj), hj)
        s2 = min(max(b * tc - c, -hi), hi)
        out = (t < -hj) | (t > hj)
        return (s2 if out else s), tc
    # parallel: the middle of the overlap of the projections (rare)
    lo = max(-hi, -c - hj)
    up = min(hi, -c + hj)
    if lo <= up:
        s = 0.5 * (lo + up)
    elif -c - hj > hi:
        s = hi
    else:
        s = -hi
    t = min(max(f + b * s, -hj), hj)
    return s, t


@njit(**JIT)
def segment_closest_regularised(cix, ciy, ciz, nix, niy, niz, hi,
                                cjx, cjy, cjz, njx, njy, njz, hj, eps):
    """The minimiser ``(s, t)`` over ``|s| <= hi, |t| <= hj`` of

        G(s, t) = |c_i + s n_i - c_j - t n_j|^2 + eps (s^2 + t^2)

    (the contact distance of two rods is ``sqrt(G)``, evaluated by the
    caller from the vector ``p_i - p_j``: ``|c_i - c_j|^2 + ...`` would cancel).

    Without ``eps`` the closest points of two nearly parallel segments are
    ill-conditioned: their position along the rods goes like
    ``1/(1 - (n_i.n_j)^2) ~ 1/theta^2``, so at a relative angle of 5e-5 rad
    (daughters inherit the mother's director and stay that parallel in a
    stiff gel) a displacement of 1e-4 um sweeps the contact point from one
    end of a rod to the other and its torque by the force times the rod
    length.  ``eps`` bounds that sensitivity by ``1/eps``; ``G`` is a strictly
    convex quadratic, so the minimiser is unique and continuous and, by the
    envelope theorem, ``grad sqrt(G)`` is ``(p_i - p_j)/sqrt(G)`` at fixed
    ``(s, t)``: forces and torques stay exact derivatives of the energy.
    ``sqrt(G)`` exceeds the true distance by at most ``eps (hi^2 + hj^2) /
    (2 d)``.  ``eps = 0`` (or a determinant below 1e-10) is the unregularised
    :func:`segment_closest_minmax`.

    The minimiser, as there: ``s`` of the unconstrained minimum clamped,
    the best ``t`` for it clamped, and if that clamp acted the best ``s`` for
    that ``t`` clamped.  Exact for any strictly convex quadratic on a box:
    ``(s0, t(s0))`` minimises ``G`` over the strip ``|s| <= hi``; if ``t(s0)``
    is outside ``|t| <= hj``, the segment from any point of the box to it
    crosses the violated edge, where ``G`` is no larger (convexity), so the
    minimum lies on that edge.
    """
    b, c, f = axis_products(cix, ciy, ciz, nix, niy, niz, cjx, cjy, cjz, njx, njy, njz)
    a = 1.0 + eps
    det = a * a - b * b
    if eps <= 0.0 or det <= 1e-10:
        return segment_closest_minmax(cix, ciy, ciz, nix, niy, niz, hi,
                                      cjx, cjy, cjz, njx, njy, njz, hj)
    ia = 1.0 / a
    s = min(max((b * f - a * c) / det, -hi), hi)
    t = (f + b * s) * ia
    tc = min(max(t, -hj), hj)
    s2 = min(max((b * tc - c) * ia, -hi), hi)
    out = (t < -hj) | (t > hj)
    return (s2 if out else s), tc


@njit(**JIT)
def _hertz_efk(delta, A, B, delta_c, sqrt_dc):
    """Energy (pN um), force (pN) and stiffness ``dF/d delta`` (pN/um) of the
    shell/core law of :func:`.hertz.hertz_shell_core` at ``delta > 0``, the
    same expressions, with the square roots shared."""
    if delta <= delta_c:
        sq = math.sqrt(delta)
        return A * delta * delta * sq, 2.5 * A * delta * sq, 3.75 * A * sq
    x = delta - delta_c
    sx = math.sqrt(x)
    u = A * delta_c * delta_c * sqrt_dc + 2.5 * A * delta_c * sqrt_dc * x + B * x * x * sx
    f = 2.5 * (A * delta_c * sqrt_dc + B * x * sx)
    return u, f, 3.75 * B * sx


@dual
def cellcell_forces(x, u, h, r, A, B, delta_c, eps, offsets, nbr, bounds, want_virial):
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
    eps : float
        Regularisation of the closest points
        (:func:`segment_closest_regularised`): the contact distance is
        ``d = sqrt(G)``, the force ``F(delta) (p_i - p_j)/d`` at the
        regularised closest points ``p_i, p_j``.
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
    sqrt_dc = math.sqrt(delta_c)
    # per chunk and agent: fx fy fz tx ty tz e k
    acc = np.zeros((nch, n, 8))
    Wb = np.zeros((nch, nv, 3, 3))
    ncont = np.zeros(nch, np.int64)
    for c in prange(nch):
        Ac = acc[c]
        nc = 0
        for i in range(bounds[c], bounds[c + 1]):
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2]
            ui0 = u[i, 0]
            ui1 = u[i, 1]
            ui2 = u[i, 2]
            hi = h[i]
            ri = r[i]
            for k in range(offsets[i], offsets[i + 1]):
                j = nbr[k]
                s, t = segment_closest_regularised(xi0, xi1, xi2, ui0, ui1, ui2, hi,
                                              x[j, 0], x[j, 1], x[j, 2], u[j, 0], u[j, 1], u[j, 2],
                                              h[j], eps)
                aix = s * ui0
                aiy = s * ui1
                aiz = s * ui2
                ajx = t * u[j, 0]
                ajy = t * u[j, 1]
                ajz = t * u[j, 2]
                dx = (xi0 + aix) - (x[j, 0] + ajx)
                dy = (xi1 + aiy) - (x[j, 1] + ajy)
                dz = (xi2 + aiz) - (x[j, 2] + ajz)
                d2 = dx * dx + dy * dy + dz * dz
                dist = math.sqrt(d2 + eps * (s * s + t * t))
                delta = ri + r[j] - dist
                if delta <= 0.0:
                    continue
                e, f, kn = _hertz_efk(delta, A, B, delta_c, sqrt_dc)
                nc += 1
                inv = 1.0 / max(dist, 1e-3)  # for the geometric stiffness
                if d2 > 1e-24:
                    inv_d = 1.0 / dist
                    ex = dx * inv_d
                    ey = dy * inv_d
                    ez = dz * inv_d
                else:
                    ex, ey, ez = fallback_normal(ui0, ui1, ui2, u[j, 0], u[j, 1], u[j, 2])
                fx = f * ex
                fy = f * ey
                fz = f * ez
                kc = kn + f * inv
                Ac[i, 0] += fx
                Ac[i, 1] += fy
                Ac[i, 2] += fz
                Ac[i, 3] += aiy * fz - aiz * fy
                Ac[i, 4] += aiz * fx - aix * fz
                Ac[i, 5] += aix * fy - aiy * fx
                Ac[i, 6] += 0.5 * e
                Ac[i, 7] += kc
                Ac[j, 0] -= fx
                Ac[j, 1] -= fy
                Ac[j, 2] -= fz
                Ac[j, 3] -= ajy * fz - ajz * fy
                Ac[j, 4] -= ajz * fx - ajx * fz
                Ac[j, 5] -= ajx * fy - ajy * fx
                Ac[j, 6] += 0.5 * e
                Ac[j, 7] += kc
                if want_virial:
                    # contact point midway between the closest points
                    bi = (aix - 0.5 * dx, aiy - 0.5 * dy, aiz - 0.5 * dz)
                    bj = (ajx + 0.5 * dx, ajy + 0.5 * dy, ajz + 0.5 * dz)
                    ff = (fx, fy, fz)
                    for a in range(3):
                        for b in range(3):
                            Wb[c, i, a, b] += bi[a] * ff[b]
                            Wb[c, j, a, b] -= bj[a] * ff[b]
        ncont[c] = nc
    E = np.empty(n)
    K = np.empty(n)
    F = np.empty((n, 3))
    T = np.empty((n, 3))
    W = np.zeros((nv, 3, 3))
    for i in prange(n):
        # no allocation inside the parallel loop (heap allocation serialises threads)
        for a in range(3):
            fa = 0.0
            ta = 0.0
            for c in range(nch):
                fa += acc[c, i, a]
                ta += acc[c, i, 3 + a]
            F[i, a] = fa
            T[i, a] = ta
        ei = 0.0
        ki = 0.0
        for c in range(nch):
            ei += acc[c, i, 6]
            ki += acc[c, i, 7]
        E[i] = ei
        K[i] = ki
        if want_virial:
            for c in range(nch):
                for a in range(3):
                    for b in range(3):
                        W[i, a, b] += Wb[c, i, a, b]
    return E, F, T, W, K, ncont.sum()
