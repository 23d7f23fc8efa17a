"""Closest points between rod centre segments."""
import math

from .._numba import JIT, njit


@njit(**JIT)
def _clamp(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(**JIT)
def axis_products(cix, ciy, ciz, nix, niy, niz, cjx, cjy, cjz, njx, njy, njz):
    """``(n_i . n_j, n_i . r, n_j . r)`` with ``r = c_i - c_j``: the
    coefficients of the squared distance of two segments' points."""
    rx = cix - cjx
    ry = ciy - cjy
    rz = ciz - cjz
    b = nix * njx + niy * njy + niz * njz
    c = nix * rx + niy * ry + niz * rz
    f = njx * rx + njy * ry + njz * rz
    return b, c, f


@njit(**JIT)
def segment_closest(cix, ciy, ciz, nix, niy, niz, hi,
                    cjx, cjy, cjz, njx, njy, njz, hj):
    """Parametric coordinates (s, t) of the closest points of two segments.

    Segment i is ``c_i + s n_i`` with ``|s| <= hi``, segment j is
    ``c_j + t n_j`` with ``|t| <= hj`` (unit directors, half-lengths).
    For (anti)parallel segments whose projections overlap, the closest
    points are not unique; the middle of the overlap is returned, which makes
    the contact of exactly parallel rods torque-free by symmetry.
    """
    b, c, f = axis_products(cix, ciy, ciz, nix, niy, niz, cjx, cjy, cjz, njx, njy, njz)
    den = 1.0 - b * b
    if den > 1e-10:
        s = _clamp((b * f - c) / den, -hi, hi)
        t = f + b * s
        if t < -hj or t > hj:
            t = _clamp(t, -hj, hj)
            s = _clamp(b * t - c, -hi, hi)
        return s, t
    # parallel: the projection of segment j onto i's axis is [-c - hj, -c + hj]
    lo = max(-hi, -c - hj)
    up = min(hi, -c + hj)
    if lo <= up:
        s = 0.5 * (lo + up)
    elif -c - hj > hi:
        s = hi
    else:
        s = -hi
    t = _clamp(f + b * s, -hj, hj)
    return s, t


@njit(**JIT)
def segment_distance2(cix, ciy, ciz, nix, niy, niz, hi,
                      cjx, cjy, cjz, njx, njy, njz, hj):
    """Squared distance between two centre segments (um^2)."""
    s, t = segment_closest(cix, ciy, ciz, nix, niy, niz, hi,
                           cjx, cjy, cjz, njx, njy, njz, hj)
    dx = cix + s * nix - cjx - t * njx
    dy = ciy + s * niy - cjy - t * njy
    dz = ciz + s * niz - cjz - t * njz
    return dx * dx + dy * dy + dz * dz


@njit(**JIT)
def fallback_normal(nix, niy, niz, njx, njy, njz):
    """A unit normal for intersecting centre lines (distance exactly zero):
    ``n_i x n_j`` normalised, or any vector perpendicular to ``n_i``."""
    ex = niy * njz - niz * njy
    ey = niz * njx - nix * njz
    ez = nix * njy - niy * njx
    nrm = math.sqrt(ex * ex + ey * ey + ez * ez)
    if nrm > 1e-12:
        return ex / nrm, ey / nrm, ez / nrm
    # perpendicular to n_i (or to x if n_i is zero, a sphere)
    if abs(nix) < 0.9:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = 0.0, 1.0, 0.0
    ex = niy * az - niz * ay
    ey = niz * ax - nix * az
    ez = nix * ay - niy * ax
    nrm = math.sqrt(ex * ex + ey * ey + ez * ez)
    if nrm < 1e-12:
        return 0.0, 0.0, 1.0
    return ex / nrm, ey / nrm, ez / nrm
