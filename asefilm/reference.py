"""Slow, readable references of the fast kernels, for tests.

Brute force over all pairs, closest points found by a different algorithm
(the interior stationary point if it lies inside both segments, else the best
of the four end-point projections), in plain Python and numpy.
"""
from __future__ import annotations

import numpy as np


def closest_points_reference(ci, ni, hi, cj, nj, hj):
    """(s, t) minimising ``|ci + s ni - cj - t nj|`` over ``|s|<=hi, |t|<=hj``."""
    ci, ni, cj, nj = (np.asarray(a, float) for a in (ci, ni, cj, nj))

    def dist(s, t):
        return np.linalg.norm(ci + s * ni - cj - t * nj)

    def proj(p, c, n, h):
        return float(np.clip(np.dot(p - c, n), -h, h))

    b = float(np.dot(ni, nj))
    r = ci - cj
    cands = []
    if 1 - b * b > 1e-10:
        s = (b * np.dot(nj, r) - np.dot(ni, r)) / (1 - b * b)
        t = np.dot(nj, r) + b * s
        if abs(s) <= hi and abs(t) <= hj:
            cands.append((s, t))
    else:
        # parallel: the middle of the overlap of the projections, if any
        lo = max(-hi, -np.dot(ni, r) - hj)
        up = min(hi, -np.dot(ni, r) + hj)
        if lo <= up:  # overlapping projections: every pair is closest
            s = 0.5 * (lo + up)
            return float(s), proj(ci + s * ni, cj, nj, hj)
    for s in (-hi, hi):
        t = proj(ci + s * ni, cj, nj, hj)
        cands.append((s, t))
    for t in (-hj, hj):
        s = proj(cj + t * nj, ci, ni, hi)
        cands.append((s, t))
    best = min(cands, key=lambda st: dist(*st))
    return float(best[0]), float(best[1])


def regularised_closest_points_reference(ci, ni, hi, cj, nj, hj, eps):
    """(s, t, G) minimising ``G = |ci + s ni - cj - t nj|^2 + eps (s^2 + t^2)``
    over ``|s|<=hi, |t|<=hj`` (``eps > 0``), by the conditions of a convex
    quadratic on a box: the stationary point if it lies inside, else the
    best of the one-dimensional minima along the four edges and the four
    corners."""
    ci, ni, cj, nj = (np.asarray(a, float) for a in (ci, ni, cj, nj))
    r = ci - cj

    def G(s, t):
        d = r + s * ni - t * nj
        return float(d @ d + eps * (s * s + t * t))

    # G = |r|^2 + z^T H z / 2 + g^T z with z = (s, t)
    H = 2.0 * np.array([[1.0 + eps, -ni @ nj], [-ni @ nj, 1.0 + eps]])
    g = 2.0 * np.array([ni @ r, -(nj @ r)])
    z = np.linalg.solve(H, -g)
    if abs(z[0]) <= hi and abs(z[1]) <= hj:
        return float(z[0]), float(z[1]), G(*z)
    cands = [(a, b) for a in (-hi, hi) for b in (-hj, hj)]
    for a in (-hi, hi):  # s fixed: minimise over t
        cands.append((a, float(np.clip(-(g[1] + H[1, 0] * a) / H[1, 1], -hj, hj))))
    for b in (-hj, hj):
        cands.append((float(np.clip(-(g[0] + H[0, 1] * b) / H[0, 0], -hi, hi)), b))
    s, t = min(cands, key=lambda st: G(*st))
    return float(s), float(t), G(s, t)


def hertz_reference(delta, E0, Ec, R, Rc):
    """Energy and force magnitude of eq. (1) written out literally."""
    if delta <= 0:
        return 0.0, 0.0
    dc = R - Rc
    if delta < dc:
        return E0 * R**0.5 * delta**2.5, 2.5 * E0 * R**0.5 * delta**1.5
    f = 2.5 * (E0 * R**0.5 * dc**1.5 + Ec * R**0.5 * (delta - dc) ** 1.5)
    u = E0 * R**0.5 * dc**2.5 + 2.5 * E0 * R**0.5 * dc**1.5 * (delta - dc) \
        + Ec * R**0.5 * (delta - dc) ** 2.5
    return u, f


def cellcell_reference(x, u, L, params):
    """Energy, forces, torques and virials of all cell pairs, brute force,
    at the regularised closest points of ``params.closest_point_eps``.

    Returns (energy, forces (N,3), torques (N,3), virials (N,3,3)).
    """
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    L = np.asarray(L, float)
    n = len(x)
    F = np.zeros((n, 3))
    T = np.zeros((n, 3))
    W = np.zeros((n, 3, 3))
    E = 0.0
    R = params.R
    eps = params.closest_point_eps
    for i in range(n):
        for j in range(i + 1, n):
            if eps > 0:
                s, t, _ = regularised_closest_points_reference(
                    x[i], u[i], L[i] / 2, x[j], u[j], L[j] / 2, eps)
            else:
                s, t = closest_points_reference(x[i], u[i], L[i] / 2, x[j], u[j], L[j] / 2)
            pi = x[i] + s * u[i]
            pj = x[j] + t * u[j]
            d = pi - pj
            dist = np.sqrt(d @ d + eps * (s * s + t * t))  # sqrt(G), from p_i - p_j
            delta = 2 * R - dist
            if delta <= 0:
                continue
            e, f = hertz_reference(delta, params.E0, params.Ec, R, params.Rc)
            E += e
            if np.linalg.norm(d) > 1e-12:
                e_hat = d / dist  # of norm <= 1 with eps: the gradient of sqrt(G)
            else:  # intersecting axes: the common normal, as the kernel does
                c = np.cross(u[i], u[j])
                if np.linalg.norm(c) < 1e-12:
                    a = np.array([1.0, 0, 0]) if abs(u[i][0]) < 0.9 else np.array([0, 1.0, 0])
                    c = np.cross(u[i], a)
                e_hat = c / np.linalg.norm(c)
            fi = f * e_hat
            F[i] += fi
            F[j] -= fi
            T[i] += np.cross(pi - x[i], fi)
            T[j] -= np.cross(pj - x[j], fi)
            xc = 0.5 * (pi + pj)
            W[i] += np.outer(xc - x[i], fi)
            W[j] -= np.outer(xc - x[j], fi)
    return E, F, T, W


def segment_distances_reference(xi, ni, hi, xj, nj, hj):
    """Distances (um) between centre segments, pair by pair, vectorised over
    pairs: ``xi, ni`` (P, 3) centres and unit directors, ``hi`` (P,) half
    lengths, likewise ``j``.  Closest points as in
    :func:`asefilm.kernels.geometry.segment_closest` (parallel segments take
    the middle of their overlap)."""
    r = xi - xj
    b = np.einsum("ij,ij->i", ni, nj)
    c = np.einsum("ij,ij->i", ni, r)
    f = np.einsum("ij,ij->i", nj, r)
    den = 1.0 - b * b
    par = den <= 1e-10
    s = np.clip((b * f - c) / np.where(par, 1.0, den), -hi, hi)
    lo = np.maximum(-hi, -c - hj)
    up = np.minimum(hi, -c + hj)
    s = np.where(par, np.where(lo <= up, 0.5 * (lo + up), np.where(-c - hj > hi, hi, -hi)), s)
    t = np.clip(f + b * s, -hj, hj)
    s = np.clip(b * t - c, -hi, hi)
    t = np.clip(f + b * s, -hj, hj)
    d = r + s[:, None] * ni - t[:, None] * nj
    return np.sqrt((d * d).sum(1))
