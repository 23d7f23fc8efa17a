"""Per-agent updates of the overdamped integrator and cheap state checks."""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange


@dual
def euler_velocities(u, L, F, M, zeta_t, c):
    """Velocities (um/s) and angular velocities (1/s), ``F/(c zeta_t)`` and
    ``M_perp / (c zeta_t L^3/12)``; zero spin for L = 0."""
    n = u.shape[0]
    v = np.empty((n, 3))
    w = np.empty((n, 3))
    for i in prange(n):
        mn = M[i, 0] * u[i, 0] + M[i, 1] * u[i, 1] + M[i, 2] * u[i, 2]
        zr = c * zeta_t[i] * L[i] ** 3 / 12.0
        for a in range(3):
            v[i, a] = F[i, a] / (c * zeta_t[i])
            w[i, a] = (M[i, a] - mn * u[i, a]) / zr if zr > 0.0 else 0.0
    return v, w


@dual
def step_displacements(v, w, L, dt):
    """Largest distance a point of each rod moves in one step, ``(|v| + |w| L/2) dt``."""
    n = v.shape[0]
    d = np.empty(n)
    for i in prange(n):
        vv = math.sqrt(v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
        ww = math.sqrt(w[i, 0] ** 2 + w[i, 1] ** 2 + w[i, 2] ** 2)
        d[i] = (vv + 0.5 * L[i] * ww) * dt
    return d


@dual
def advance(x, u, v, w, dt):
    """In place: ``x += v dt`` and rotate ``u`` by ``w dt`` exactly (Rodrigues),
    then renormalise."""
    n = x.shape[0]
    for i in prange(n):
        for a in range(3):
            x[i, a] += v[i, a] * dt
        tx = w[i, 0] * dt
        ty = w[i, 1] * dt
        tz = w[i, 2] * dt
        ang = math.sqrt(tx * tx + ty * ty + tz * tz)
        if ang > 0.0:
            kx = tx / ang
            ky = ty / ang
            kz = tz / ang
            ux, uy, uz = u[i, 0], u[i, 1], u[i, 2]
            ca = math.cos(ang)
            sa = math.sin(ang)
            kd = kx * ux + ky * uy + kz * uz
            cx = ky * uz - kz * uy
            cy = kz * ux - kx * uz
            cz = kx * uy - ky * ux
            ux2 = ux * ca + cx * sa + kx * kd * (1 - ca)
            uy2 = uy * ca + cy * sa + ky * kd * (1 - ca)
            uz2 = uz * ca + cz * sa + kz * kd * (1 - ca)
            nrm = math.sqrt(ux2 * ux2 + uy2 * uy2 + uz2 * uz2)
            u[i, 0] = ux2 / nrm
            u[i, 1] = uy2 / nrm
            u[i, 2] = uz2 / nrm


@njit(**JIT)
def first_invalid(x, u, L, is_cell):
    """Index of the first agent with a non-finite position or director, a
    cell director off unit length by more than 1e-6, or a negative or
    non-finite length; -1 if all are valid.  Second value: the reason code
    (0 position, 1 director, 2 length).  (The checks are written out here
    and in :func:`sync_validated`: a shared row function, even inlined,
    made this scan of 50,000 agents 8-9x slower, 1.3-1.5 against 0.16 ms.)"""
    n = x.shape[0]
    for i in range(n):
        for a in range(3):
            if not math.isfinite(x[i, a]):
                return i, 0
        s = 0.0
        for a in range(3):
            if not math.isfinite(u[i, a]):
                return i, 1
            s += u[i, a] * u[i, a]
        if is_cell[i] and abs(math.sqrt(s) - 1.0) > 1e-6:
            return i, 1
        if not (L[i] >= 0.0) or not math.isfinite(L[i]):
            return i, 2
    return -1, -1


@njit(**JIT)
def differs(a, b):
    """Whether two 1-D arrays of one length differ in any element (exactly,
    a NaN differing from everything, as ``not numpy.array_equal``).

    Compared in blocks of 512 elements without a branch inside a block, so
    that the compiler vectorises the comparison; stops after the first block
    with a difference.  An element-wise loop that returned at the first
    difference took 97 us on 1e5 equal float64 elements and 27 us on 3.5e4
    int8, against 40 and 2.5 us (a calculator compares six arrays of every
    agent per evaluation, most of them unchanged).
    """
    n = a.shape[0]
    for s in range(0, n, 512):
        d = False
        for i in range(s, min(s + 512, n)):
            d |= not (a[i] == b[i])
        if d:
            return True
    return False


@njit(**JIT)
def sync_validated(old_x, x, old_u, u, old_L, L, is_cell):
    """Copy the agents whose position, director or length changed into the
    ``old_*`` arrays, checking those agents as :func:`first_invalid` does.

    One pass over the agents: a calculator's snapshot is brought up to date
    and the changed agents (in a relaxation, the moving ones) are validated
    at the cost of a comparison, not of a check of every agent.  Returns
    ``(i, why)`` of the first invalid changed agent (the snapshot then holds
    it), or ``(-1, -1)``.
    """
    n = x.shape[0]
    for i in range(n):
        # one branch per agent (bitwise and: no short circuit)
        if ((old_x[i, 0] == x[i, 0]) & (old_x[i, 1] == x[i, 1]) & (old_x[i, 2] == x[i, 2])
                & (old_u[i, 0] == u[i, 0]) & (old_u[i, 1] == u[i, 1])
                & (old_u[i, 2] == u[i, 2]) & (old_L[i] == L[i])):
            continue
        for a in range(3):
            old_x[i, a] = x[i, a]
            old_u[i, a] = u[i, a]
        old_L[i] = L[i]
        # the checks of first_invalid, written out (see there)
        for a in range(3):
            if not math.isfinite(x[i, a]):
                return i, 0
        s = 0.0
        for a in range(3):
            if not math.isfinite(u[i, a]):
                return i, 1
            s += u[i, a] * u[i, a]
        if is_cell[i] and abs(math.sqrt(s) - 1.0) > 1e-6:
            return i, 1
        if not (L[i] >= 0.0) or not math.isfinite(L[i]):
            return i, 2
    return -1, -1


@njit(**JIT)
def left_jacobian_T(theta, m):
    """``J_l(theta)^T m`` per row of rotation vectors ``theta`` and vectors
    ``m`` (n, 3): ``m - b theta x m + c theta x (theta x m)`` with
    ``b = (1 - cos a)/a^2``, ``c = (a - sin a)/a^3``, ``a = |theta|`` (series
    below ``a = 1e-4``); see :func:`asefilm.integrators._left_jacobian_T`."""
    n = theta.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        t0, t1, t2 = theta[i, 0], theta[i, 1], theta[i, 2]
        m0, m1, m2 = m[i, 0], m[i, 1], m[i, 2]
        a2 = t0 * t0 + t1 * t1 + t2 * t2
        if a2 < 1e-8:
            b = 0.5 - a2 / 24.0
            c = 1.0 / 6.0 - a2 / 120.0
        else:
            a = math.sqrt(a2)
            b = (1.0 - math.cos(a)) / a2
            c = (a - math.sin(a)) / (a2 * a)
        x0 = t1 * m2 - t2 * m1
        x1 = t2 * m0 - t0 * m2
        x2 = t0 * m1 - t1 * m0
        y0 = t1 * x2 - t2 * x1
        y1 = t2 * x0 - t0 * x2
        y2 = t0 * x1 - t1 * x0
        out[i, 0] = m0 - b * x0 + c * y0
        out[i, 1] = m1 - b * x1 + c * y1
        out[i, 2] = m2 - b * x2 + c * y2
    return out


@njit(**dict(JIT, fastmath=True))
def dot(a, b):
    """``sum_i a_i b_i`` of two 1-D float64 arrays, serial.

    Used by the solvers instead of ``a @ b``: numpy hands that to a threaded
    BLAS, whose threads, competing with numba's and with other processes for
    two cores, made a dot of 2e4 numbers take milliseconds instead of
    microseconds (measured: 6.8 ms vs 14 us with ``OPENBLAS_NUM_THREADS=1``).
    """
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(**dict(JIT, fastmath=True))
def first_loop(S, Y, rho, head, count, g, d, alphas):
    """First loop of the L-BFGS two-loop recursion: ``d = -g`` projected
    through the stored pairs, newest first, in place (see :func:`two_loop`)."""
    m = S.shape[0]
    n = g.shape[0]
    for i in range(n):
        d[i] = -g[i]
    for k in range(count):
        r = (head - k) % m
        a = 0.0
        for i in range(n):
            a += S[r, i] * d[i]
        a *= rho[r]
        alphas[r] = a
        for i in range(n):
            d[i] -= a * Y[r, i]


@njit(**dict(JIT, fastmath=True))
def second_loop(S, Y, rho, head, count, d, alphas):
    """Second loop of the two-loop recursion, oldest pair first, in place,
    after ``d`` has been multiplied by the initial inverse Hessian."""
    m = S.shape[0]
    n = d.shape[0]
    for k in range(count - 1, -1, -1):
        r = (head - k) % m
        b = 0.0
        for i in range(n):
            b += Y[r, i] * d[i]
        b = alphas[r] - rho[r] * b
        for i in range(n):
            d[i] += b * S[r, i]


@njit(**dict(JIT, fastmath=True))
def two_loop(S, Y, rho, head, count, g, d, alphas):
    """L-BFGS direction ``d = -H g`` by the two-loop recursion, in place.

    ``S``, ``Y`` (m, n) hold the last ``count`` pairs in a ring ending at row
    ``head`` (the newest); ``rho = 1/(s.y)``; ``alphas`` (m,) is scratch.
    The initial inverse Hessian is ``gamma I`` with ``gamma = s.y / y.y`` of
    the newest pair (identity with no pairs).
    """
    n = g.shape[0]
    first_loop(S, Y, rho, head, count, g, d, alphas)
    if count:
        yy = 0.0
        for i in range(n):
            yy += Y[head, i] * Y[head, i]
        gamma = 1.0 / (rho[head] * yy)
        for i in range(n):
            d[i] *= gamma
    second_loop(S, Y, rho, head, count, d, alphas)


@njit(**JIT)
def scatter_add_rows(idx, A, a):
    """In place ``A[idx[k], :] += a[k, :]`` for every ``k`` (2-D ``A``, ``a``).

    With distinct indices this is numpy's ``A[idx] += a`` element for
    element (one addition each), at the cost of a loop: numpy's fancy
    indexing gathers, adds and scatters through temporaries, 0.35 ms for the
    4,000 moving gel spheres of a 30 um G-I box against 15-25 us per call.
    A repeated index adds every one of its rows (``numpy.add.at``).
    """
    m = A.shape[1]
    for k in range(idx.shape[0]):
        i = idx[k]
        for c in range(m):
            A[i, c] += a[k, c]


@njit(**JIT)
def rows_differ(x, idx, ref):
    """Whether ``x[idx]`` differs from ``ref`` in any element (exactly, as
    ``not numpy.array_equal(x[idx], ref)``), without gathering ``x[idx]``:
    the check that the anchored gel, whose constant terms a calculator
    caches, has not been moved.  Blocks of 256 rows without a branch."""
    n = idx.shape[0]
    m = x.shape[1]
    for s in range(0, n, 256):
        d = False
        for k in range(s, min(s + 256, n)):
            i = idx[k]
            for c in range(m):
                d |= not (x[i, c] == ref[k, c])
        if d:
            return True
    return False
