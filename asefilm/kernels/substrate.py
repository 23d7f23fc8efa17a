"""Cell-substrate contact, adhesion and friction, eq. (7)-(12), (15)-(16), and
gel-substrate contact and adhesion, in closed form.

The substrate is the rigid plane ``z = 0``, agents live above it.

Cell-substrate
--------------
A rod of centre ``x``, unit director ``n``, half length ``h = L/2`` and
radius ``R`` overlaps the plane by ``delta(s) = R - (x_z + s n_z) = c - b s``
at the axis coordinate ``-h <= s <= h`` (``c = R - x_z``, ``b = n_z``); the
weight of the printed formulas is ``w = |n_par|^2 = 1 - n_z^2``.  The energy
is eq. (7) and (10) as printed, over the overlapping part ``delta > 0``::

    E = E0 R^(1/2) int [R^(1/2) w delta^2 + 4/3 (1 - w) delta^(3/2)] ds
        - Sigma0 int [R^(1/2) w delta^(1/2) + pi R (1 - w) H_e(delta)] ds

(pN um with lengths in um).  ``H_e`` is the step ``H`` of eq. (10) smoothed
over the adhesion width ``e`` (``Parameters.adhesion_width``): 0 for
``delta <= 0``, 1 for ``delta >= e`` and the cubic smoothstep
``t^2 (3 - 2 t)``, ``t = delta/e``, in between (C1, antiderivative
``e (t^3 - t^4/2)``), so that force and torque are continuous.  With the
printed step (``e = 0``) the force jumps by ``Sigma0 pi R |n_z|`` where the
detachment point reaches a rod end or the rod first touches, and a minimum
of a backward-Euler objective can sit at that kink; ``e > 0`` turns the jump
into a ramp over ``e``.  Where every overlap is at least ``e`` nothing
changes (``H_e = 1``); at an interior detachment point the force is
unchanged for tip overlaps ``>= e``, the energy rises by
``Sigma0 pi R |n_z| e/2`` and the moment changes by ``O(Sigma0 pi R e)``.

As printed, the first elastic term has one more length than the second
(``E0 R delta^2 ds`` is pN um^2, ``E0 R^(1/2) delta^(3/2) ds`` is pN um); it
is implemented literally with lengths in um, so its weight against the
second term depends on the unit of length.  In the vertical limit (``w = 0``,
partial contact) with tip overlap ``D``::

    E = 8/15 E0 R^(1/2) D^(5/2) - Sigma0 pi R D,

Hertz's sphere on a plane with contact area ``pi R D`` (smoothed, ``D >= e``:
``- Sigma0 pi R (D - e/2)``).

Because ``delta(s)`` is linear in ``s``, every integral is a closed-form
function of the overlaps at the two ends of the contact interval
(:func:`_bernstein`, exact to round-off, with a convergent series when the two
overlaps are close, i.e. ``n_z -> 0``, so nothing is divided by ``n_z``).
The smoothed step is piecewise cubic in ``delta`` and so in ``s``: its
integrals (``int H_e ds``, ``int H_e' ds``, ``int s H_e' ds``,
``int delta H_e' ds``) are the length of the part with ``delta >= e`` plus the
two-point Gauss-Legendre rule on the part with ``0 < delta < e``, exact for
cubics (:func:`_step_integrals`); the end points of those parts are clipped
to the rod, so ``n_z -> 0`` divides nothing by ``n_z``.
Force and torque are the exact derivatives of ``E(c, b)``:
``F = (dE/dc) z`` and ``M = -(dE/db) n x z``, where ``dE/db`` includes

* the derivative of the weights ``w = 1 - b^2`` and ``1 - w`` (a torque that
  the printed moments (9) and (12) omit: ``M += 2 b (dE/dw) n x z``);
* the step term: the force density ``-Sigma0 pi R (1 - w) H_e'(delta(s))``
  on the band ``0 < delta < e``.  For ``e = 0`` it is the motion of the
  detachment point ``s0`` (``delta(s0) = 0``): the force
  ``-Sigma0 pi R (1 - w)/|n_z| z = -Sigma0 pi R |n_z| z`` and the moment
  ``-s0 n x z Sigma0 pi R |n_z|`` *only while ``s0`` lies inside the rod*;
  eq. (11) and (12) print the factor ``(1 - w)`` without the ``1/|n_z|`` and
  apply the force term also when the whole rod is in contact (then the exact
  derivative is zero).

The elastic force (8) and the first terms of (11), (12) agree with the exact
derivatives (up to the reversed integration limits printed in (8)-(9)).

Friction
--------
Eq. (15)-(16), ``f(s) = -eta1 a(s)/R P u(s)`` with ``P = I - z z``,
``u(s) = u + omega x (s n)`` and the contact area density of eq. (10)::

    a(s) = R^(1/2) w delta(s)^(1/2) + pi R (1 - w) H_e(delta(s)),

the same smoothed step ``H_e`` as the adhesion energy (width ``e``; ``e = 0``
is the printed step ``H``, ``a = R^(1/2) w delta^(1/2) + pi R (1 - w)`` on
the whole overlapping part), is linear in ``(u, omega)``:
``(F, M) = -Z (u, omega)`` with the symmetric positive semi-definite 6x6
matrix ``Z = eta1/R int a(s) B(s)^T P B(s) ds``, ``B(s) = [I, -s [n]x]``,
built from ``m_k = int s^k a(s) ds``, k = 0, 1, 2 (:func:`_area_moments`).
The step moments ``int s^k H_e ds`` are the moments of ``s^k`` over the part
with ``delta >= e`` plus the three-point Gauss-Legendre rule on the band
``0 < delta < e``, exact for the quintic ``s^2 H_e`` (:func:`_step_moments`).
With ``e > 0`` the moments are C1 functions of the pose, as the adhesion
force: with the printed step ``d m0/d delta`` jumps by ``pi R |n_z|`` where
the detachment point reaches a rod end and at first contact (``m0`` itself
is continuous there); the smoothed step turns the jump into a ramp over
``e``.  Where every overlap is at least ``e`` nothing changes.

Gel-substrate
-------------
``E = E1 R_gel^(1/2) delta^(5/2) - Sigma1 pi R_gel delta``,
``delta = R_gel - z > 0``; ``F_z = 5/2 E1 R_gel^(1/2) delta^(3/2) -
Sigma1 pi R_gel`` (the adhesion jumps to ``-Sigma1 pi R_gel`` on contact,
as the printed law implies).

Virials
-------
``W = int (x(s) - x_i) (x) dF(s)``, the Love-Weber virial of the distributed
contact force, with ``x(s) - x_i = s n - (R - delta(s)/2) z`` the middle of
the overlap below the axis point ``s``.  It equals ``(x_c - x_i) (x) F`` for
the force-weighted contact point ``x_c`` and stays defined when the net force
vanishes.  Its antisymmetric part is the moment of the force distribution,
not the weight-derivative torque above.
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange

__all__ = ["cell_substrate_forces", "substrate_friction_matrices",
           "substrate_friction_virial", "gel_substrate_forces",
           "cell_substrate", "friction_matrices", "gel_substrate"]

#: below this relative difference of the end overlaps the series is used
_SERIES_EPS = 0.5


@njit(**JIT)
def _bernstein(p, x, y):
    """``Q_k = int_0^1 t^k ((1-t) x + t y)^p dt`` for k = 0, 1, 2.

    ``x, y >= 0`` (not both zero), ``p > -1``.  Around the larger end point
    ``g`` with ``e = (small - g)/g`` in [-1, 0]: the binomial series
    ``g^p sum_m C(p, m) e^m/(k+m+1)`` for ``|e| <= 1/2`` (terms fall like
    ``2^-m``), else the antiderivative, whose cancellation is then bounded
    by a factor ``2^(k+1)``.
    """
    if x >= y:
        g = x
        sm = y
        swap = False
    else:
        g = y
        sm = x
        swap = True
    if g <= 0.0:
        return 0.0, 0.0, 0.0
    e = (sm - g) / g
    if e >= -_SERIES_EPS:
        gp = g ** p
        coef = 1.0
        q0 = 0.0
        q1 = 0.0
        q2 = 0.0
        for m in range(400):
            q0 += coef / (m + 1)
            q1 += coef / (m + 2)
            q2 += coef / (m + 3)
            coef *= (p - m) / (m + 1) * e
            if abs(coef) < 1e-18:
                break
        q0 *= gp
        q1 *= gp
        q2 *= gp
    else:
        d = sm - g
        a1 = p + 1.0
        a2 = p + 2.0
        a3 = p + 3.0
        i0 = (sm ** a1 - g ** a1) / a1
        i1 = (sm ** a2 - g ** a2) / a2
        i2 = (sm ** a3 - g ** a3) / a3
        # int (lam - g)^k lam^p dlam / d^(k+1)
        q0 = i0 / d
        q1 = (i1 - g * i0) / (d * d)
        q2 = (i2 - 2.0 * g * i1 + g * g * i0) / (d * d * d)
    if swap:
        return q0, q0 - q1, q0 - 2.0 * q1 + q2
    return q0, q1, q2


@njit(**JIT)
def _interval(c, b, h):
    """Contact interval of ``delta(s) = c - b s`` > 0 on ``[-h, h]``.

    Returns (sa, ell, da, db, kind): start, length, overlaps at both ends and
    kind 0 (no contact), 1 (whole rod), 2 (lower end s = -h in contact, the
    detachment point ``s0 = sa + ell`` inside), 3 (upper end in contact,
    ``s0 = sa``).
    """
    dm = c + b * h
    dp = c - b * h
    if dm > 0.0 and dp > 0.0:
        return -h, 2.0 * h, dm, dp, 1
    if dm <= 0.0 and dp <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0
    if dm > 0.0:  # b > 0
        ell = min(dm / b, 2.0 * h)
        return -h, ell, dm, 0.0, 2
    ell = min(dp / (-b), 2.0 * h)
    return h - ell, ell, 0.0, dp, 3


@njit(**JIT)
def _moments(p, sa, ell, da, db):
    """``int s^k delta^p ds`` over the interval, k = 0, 1, 2."""
    q0, q1, q2 = _bernstein(p, da, db)
    j = ell * q0
    k = ell * (sa * q0 + ell * q1)
    m = ell * (sa * sa * q0 + 2.0 * sa * ell * q1 + ell * ell * q2)
    return j, k, m


@njit(**JIT)
def _smooth_step(d, e):
    """``H_e(d)`` and ``H_e'(d)`` (1/um) of the cubic smoothstep, ``0 < d < e``."""
    t = d / e
    return t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) / e


@njit(**JIT)
def _step_integrals(c, b, h, e):
    """Integrals over the rod ``-h <= s <= h`` of the smoothed step, ``e > 0``.

    Returns ``(int H_e ds, int H_e' ds, int s H_e' ds, int delta H_e' ds)`` of
    ``delta = c - b s`` (um, 1, um, um).  ``H_e = 1`` on the part with
    ``delta >= e`` (its length); on the band ``0 < delta < e`` the integrands
    are cubics in ``s``, integrated exactly by the two-point Gauss-Legendre
    rule.  The parts end where ``delta = 0`` or ``e``, clipped to the rod.
    """
    if b == 0.0:
        if c >= e:
            return 2.0 * h, 0.0, 0.0, 0.0
        if c <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        flat = 0.0
        s1 = -h
        s2 = h
    else:
        se = min(max((c - e) / b, -h), h)    # delta = e
        s0 = min(max(c / b, -h), h)          # delta = 0
        if b > 0.0:                          # delta >= e below se
            flat = se + h
            s1 = se
            s2 = s0
        else:
            flat = h - se
            s1 = s0
            s2 = se
    i0 = flat
    i1 = 0.0
    i2 = 0.0
    i3 = 0.0
    half = 0.5 * (s2 - s1)
    if half > 0.0:
        mid = 0.5 * (s1 + s2)
        off = half / math.sqrt(3.0)
        for k in range(2):
            s = mid - off if k == 0 else mid + off
            d = c - b * s
            if d <= 0.0:
                continue
            if d >= e:
                i0 += half
                continue
            H, dH = _smooth_step(d, e)
            i0 += half * H
            i1 += half * dH
            i2 += half * s * dH
            i3 += half * d * dH
    return i0, i1, i2, i3


#: node of the three-point Gauss-Legendre rule on [-1, 1] (the others are 0 and -node)
_GL3_NODE = math.sqrt(0.6)


@njit(**JIT)
def _step_moments(c, b, h, e):
    """Moments ``int s^k H_e(delta(s)) ds`` over the rod ``-h <= s <= h``,
    k = 0, 1, 2 (um, um^2, um^3), of the smoothed step, ``e > 0``.

    ``delta = c - b s``.  On the part with ``delta >= e`` (``H_e = 1``) the
    moments of ``s^k`` in closed form; on the band ``0 < delta < e`` the
    integrands are polynomials of degree 3 + k <= 5 in ``s``, integrated
    exactly by the three-point Gauss-Legendre rule.  The parts end where
    ``delta = 0`` or ``e``, clipped to the rod, so ``b -> 0`` divides nothing
    by ``b``.
    """
    if b == 0.0:
        if c >= e:
            return 2.0 * h, 0.0, 2.0 * h * h * h / 3.0
        if c <= 0.0:
            return 0.0, 0.0, 0.0
        fa = 0.0
        fb = 0.0
        s1 = -h
        s2 = h
    else:
        se = min(max((c - e) / b, -h), h)    # delta = e
        s0 = min(max(c / b, -h), h)          # delta = 0
        if b > 0.0:                          # delta >= e below se
            fa = -h
            fb = se
            s1 = se
            s2 = s0
        else:
            fa = se
            fb = h
            s1 = s0
            s2 = se
    g0 = fb - fa
    g1 = 0.5 * (fb * fb - fa * fa)
    g2 = (fb * fb * fb - fa * fa * fa) / 3.0
    half = 0.5 * (s2 - s1)
    if half > 0.0:
        mid = 0.5 * (s1 + s2)
        off = half * _GL3_NODE
        for k in range(3):
            if k == 0:
                s = mid - off
                wk = half * (5.0 / 9.0)
            elif k == 1:
                s = mid
                wk = half * (8.0 / 9.0)
            else:
                s = mid + off
                wk = half * (5.0 / 9.0)
            d = c - b * s
            if d <= 0.0:
                continue
            H = 1.0
            if d < e:
                H = _smooth_step(d, e)[0]
            g0 += wk * H
            g1 += wk * s * H
            g2 += wk * s * s * H
    return g0, g1, g2


@njit(**JIT)
def substrate_one(z, nz, h, R, E0, Sigma0, width):
    """Closed-form contact integrals of one rod; ``width`` (um) is the
    adhesion width ``e`` of the smoothed step (0: the printed step).

    Returns ``(touch, E, dEdc, dEdb, sf, df)``: whether it touches, the
    energy (pN um), ``dE/dc = F_z`` (pN), the total ``dE/db`` (pN um;
    torque ``-dEdb n x z``), and ``sf = int s f ds`` and
    ``df = int delta f ds`` of the force density ``f`` (pN um).  The
    friction moments are :func:`_area_moments`.
    """
    c = R - z
    b = nz
    w = 1.0 - b * b
    if w < 0.0:
        w = 0.0
    v = 1.0 - w
    sa, ell, da, db, kind = _interval(c, b, h)
    if kind == 0 or ell <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    sR = math.sqrt(R)
    A = E0 * sR
    piR = math.pi * R
    J2, K2, M2 = _moments(2.0, sa, ell, da, db)
    J32, K32, M32 = _moments(1.5, sa, ell, da, db)
    J1, K1, M1 = _moments(1.0, sa, ell, da, db)
    J12, K12, M12 = _moments(0.5, sa, ell, da, db)
    Jm, Km, Mm = _moments(-0.5, sa, ell, da, db)
    sb = sa + ell
    # the step term: g0 = int H ds, its derivatives times (1 - w), vc = (1 - w)
    # d g0/dc and vb = (1 - w) d g0/db, and gd = int delta H' ds
    if width > 0.0:
        g0, i1, i2, gd = _step_integrals(c, b, h, width)
        vc = v * i1
        vb = -v * i2
    else:
        # printed step: the motion of the detachment point, without dividing by b
        g0 = ell
        gd = 0.0
        if kind == 1:
            vc = 0.0
            vb = 0.0
        else:
            s0 = sb if kind == 2 else sa
            vc = abs(b)          # (1 - w)/|b|
            vb = -s0 * abs(b)    # -(1 - w) s0/|b|
    E = A * (sR * w * J2 + 4.0 / 3.0 * v * J32) - Sigma0 * (sR * w * J12 + piR * v * g0)
    dEdc = A * (2.0 * sR * w * J1 + 2.0 * v * J12) - Sigma0 * (0.5 * sR * w * Jm + piR * vc)
    dEdb_w = -A * (2.0 * sR * w * K1 + 2.0 * v * K12) + Sigma0 * 0.5 * sR * w * Km \
        - Sigma0 * piR * vb
    dEdw = A * (sR * J2 - 4.0 / 3.0 * J32) - Sigma0 * (sR * J12 - piR * g0)
    dEdb = dEdb_w - 2.0 * b * dEdw
    sf = -dEdb_w
    df = A * (2.0 * sR * w * J2 + 2.0 * v * J32) - 0.5 * Sigma0 * sR * w * J12 \
        - Sigma0 * piR * v * gd
    return True, E, dEdc, dEdb, sf, df


@njit(**JIT)
def _area_moments(z, nz, h, R, width):
    """Friction moments ``m_k = int s^k a(s) ds`` (um^(k+2)), k = 0, 1, 2, of
    one rod, with the contact area density ``a(s)`` of the module docstring;
    ``width`` (um) is the adhesion width ``e`` of the smoothed step (0: the
    printed step, ``H = 1`` on the whole overlapping part).

    Returns ``(touch, m0, m1, m2)``.
    """
    c = R - z
    b = nz
    w = 1.0 - b * b
    if w < 0.0:
        w = 0.0
    v = 1.0 - w
    sa, ell, da, db, kind = _interval(c, b, h)
    if kind == 0 or ell <= 0.0:
        return False, 0.0, 0.0, 0.0
    sR = math.sqrt(R)
    piR = math.pi * R
    J12, K12, M12 = _moments(0.5, sa, ell, da, db)
    if width > 0.0:
        H0, H1, H2 = _step_moments(c, b, h, width)
    else:
        sb = sa + ell
        H0 = ell
        H1 = 0.5 * (sb * sb - sa * sa)
        H2 = (sb * sb * sb - sa * sa * sa) / 3.0
    m0 = sR * w * J12 + piR * v * H0
    m1 = sR * w * K12 + piR * v * H1
    m2 = sR * w * M12 + piR * v * H2
    return True, m0, m1, m2


@dual
def cell_substrate_forces(x, u, h, r, E0, Sigma0, width, Ec, Rc, want_virial):
    """Cell-substrate energies, forces, torques and virials, eq. (7)-(12).

    With ``Ec > 0`` the hard core of radius ``Rc`` adds the elastic part of
    eq. (7) with ``Ec`` in place of ``E0`` over its own overlap
    ``delta_c = Rc - (x_z + s n_z) = delta - (R - Rc)`` (the core of the
    cell-cell law, eq. (1), against the glass; eq. (7) as printed has none,
    and a rod pressed by the gel sinks into the glass through its shell).

    Parameters
    ----------
    x, u : (N, 3) float64
        Centres (um) and unit directors of the rods.
    h, r : (N,) float64, um
        Half lengths ``L/2`` and radii.
    E0 : float, Pa
        Contact stiffness of eq. (7).
    Sigma0 : float, pN/um
        Adhesion energy density of eq. (10).
    width : float, um
        Adhesion width ``e >= 0`` of the smoothed step ``H_e`` (module
        docstring); 0 is the printed step.
    Ec : float, Pa
        Hard-core stiffness (0: no core term).
    Rc : float, um
        Hard-core radius.
    want_virial : bool
        Compute the (N, 3, 3) virial (module docstring).

    Returns
    -------
    energy (N,) pN um, forces (N, 3) pN, torques (N, 3) pN um,
    virial (N, 3, 3) pN um (shape (0, 3, 3) unless ``want_virial``),
    touching (N,) bool.
    """
    n = x.shape[0]
    nv = n if want_virial else 0
    E = np.zeros(n)
    F = np.zeros((n, 3))
    T = np.zeros((n, 3))
    W = np.zeros((nv, 3, 3))
    touch = np.zeros(n, np.bool_)
    for i in prange(n):
        t, e, fz, dEdb, sf, df = substrate_one(
            x[i, 2], u[i, 2], h[i], r[i], E0, Sigma0, width)
        if not t:
            continue
        touch[i] = True
        lever = r[i]
        if Ec > 0.0:  # the core: the same integrals with the overlap shifted by the shell
            tc, ec, fzc, dEdbc, sfc, dfc = substrate_one(
                x[i, 2] + (r[i] - Rc), u[i, 2], h[i], r[i], Ec, 0.0, 0.0)
            if tc:
                e += ec
                fz += fzc
                dEdb += dEdbc
                sf += sfc
                # lever of the core's force: -(Rc - delta_c/2) instead of -(R - delta/2)
                df += dfc + 2.0 * (r[i] - Rc) * fzc
        E[i] = e
        F[i, 2] = fz
        # M = -dE/db (n x z), n x z = (n_y, -n_x, 0)
        T[i, 0] = -dEdb * u[i, 1]
        T[i, 1] = dEdb * u[i, 0]
        if want_virial:
            for a in range(3):
                W[i, a, 2] = sf * u[i, a]
            W[i, 2, 2] += -lever * fz + 0.5 * df
    return E, F, T, W, touch


@njit(**JIT)
def _fill_friction(Z, i, scale, m0, m1, m2, nx, ny, nz):
    # P = diag(1, 1, 0); N = [n]x
    N = ((0.0, -nz, ny), (nz, 0.0, -nx), (-ny, nx, 0.0))
    for a in range(3):
        Z[i, a, a] = scale * m0 if a < 2 else 0.0
    for a in range(3):
        for k in range(3):
            # Z_uw = -m1 P N, Z_wu = m1 N P
            puw = -m1 * N[a][k] if a < 2 else 0.0
            Z[i, a, 3 + k] = scale * puw
            Z[i, 3 + k, a] = scale * puw
            # Z_ww = -m2 N P N = m2 sum_{q<2} N[q][a] N[q][k]
            acc = 0.0
            for q in range(2):
                acc += N[q][a] * N[q][k]
            Z[i, 3 + a, 3 + k] = scale * m2 * acc


@dual
def substrate_friction_matrices(x, u, h, r, eta1, width=0.0):
    """Substrate friction matrices of eq. (15)-(16).

    Parameters
    ----------
    x, u : (N, 3) float64
        Centres (um) and unit directors.
    h, r : (N,) float64, um
        Half lengths and radii.
    eta1 : float, Pa s
        Substrate friction coefficient.
    width : float, um
        Adhesion width ``e >= 0`` of the smoothed step ``H_e`` in the contact
        area ``a(s)`` (module docstring), that of the adhesion energy
        (:func:`cell_substrate_forces`); 0 is the printed step.

    Returns
    -------
    Z : (N, 6, 6) float64
        ``[[Z_uu, Z_uw], [Z_wu, Z_ww]]`` with ``F = -Z_uu u - Z_uw omega``
        (pN), ``M = -Z_wu u - Z_ww omega`` (pN um); blocks in pN s/um,
        pN s, pN s, pN s um.  Symmetric positive semi-definite; zero for
        cells off the substrate.
    """
    n = x.shape[0]
    Z = np.zeros((n, 6, 6))
    for i in prange(n):
        t, m0, m1, m2 = _area_moments(x[i, 2], u[i, 2], h[i], r[i], width)
        if t:
            _fill_friction(Z, i, eta1 / r[i], m0, m1, m2, u[i, 0], u[i, 1], u[i, 2])
    return Z


@dual
def substrate_friction_virial(x, u, h, r, eta1, vel, omega, width=0.0):
    """Viscous virial ``int (s n) (x) f(s) ds`` of the friction of eq. (15).

    ``vel`` (N, 3) um/s and ``omega`` (N, 3) 1/s are the centre velocities
    and angular velocities, ``width`` (um) the adhesion width ``e >= 0`` of
    the smoothed step in ``a(s)`` (as in :func:`substrate_friction_matrices`;
    0 is the printed step); returns (N, 3, 3) pN um,
    ``-eta1/R n (x) P [m1 u + m2 (omega x n)]`` with ``m_k = int s^k a ds``.
    """
    n = x.shape[0]
    W = np.zeros((n, 3, 3))
    for i in prange(n):
        t, m0, m1, m2 = _area_moments(x[i, 2], u[i, 2], h[i], r[i], width)
        if not t:
            continue
        sc = eta1 / r[i]
        # omega x n
        ox = omega[i, 1] * u[i, 2] - omega[i, 2] * u[i, 1]
        oy = omega[i, 2] * u[i, 0] - omega[i, 0] * u[i, 2]
        gx = -sc * (m1 * vel[i, 0] + m2 * ox)
        gy = -sc * (m1 * vel[i, 1] + m2 * oy)
        for a in range(3):
            W[i, a, 0] = u[i, a] * gx
            W[i, a, 1] = u[i, a] * gy
    return W


@dual
def gel_substrate_forces(x, r, E1, Sigma1, width, want_virial):
    """Gel-substrate contact and adhesion.

    ``E = E1 R^(1/2) delta^(5/2) - Sigma1 pi R A_e(delta)``, ``A_e`` the
    contact area's overlap ``delta`` with its onset smoothed as the cells'
    adhesion is (module docstring): ``A_e' = H_e``, so ``A_e = delta - e/2``
    for ``delta >= e`` and ``e (t^3 - t^4/2)``, ``t = delta/e``, below.  The
    printed law (``e = 0``) pulls a sphere that touches the glass with the
    full ``Sigma1 pi R`` at once, and a gel peeled off the glass then meets
    a force jump at every sphere that leaves it; ``e > 0`` turns each jump
    into a ramp over ``e``.  The force for ``delta >= e``, so the adhesive
    equilibrium ``delta*`` (0.054 um at the defaults, above ``e`` = 0.01),
    is unchanged; the energy there is higher by ``Sigma1 pi R e/2``.

    Parameters
    ----------
    x : (N, 3) float64, um
        Sphere centres.
    r : (N,) float64, um
        Sphere radii ``R_gel``; overlap ``delta = R_gel - z``.
    E1 : float, Pa
        Contact stiffness.
    Sigma1 : float, pN/um
        Adhesion energy density.
    width : float, um
        Adhesion width ``e >= 0`` (``Parameters.adhesion_width``; 0: the
        printed step).
    want_virial : bool
        Virial ``-(R_gel - delta/2) F_z`` in the zz slot.

    Returns
    -------
    energy (N,) pN um, forces (N, 3) pN, virial (N, 3, 3) pN um
    (shape (0, 3, 3) unless ``want_virial``), touching (N,) bool.
    """
    n = x.shape[0]
    nv = n if want_virial else 0
    E = np.zeros(n)
    F = np.zeros((n, 3))
    W = np.zeros((nv, 3, 3))
    touch = np.zeros(n, np.bool_)
    for i in prange(n):
        d = r[i] - x[i, 2]
        if d <= 0.0:
            continue
        touch[i] = True
        sr = math.sqrt(r[i])
        sd = math.sqrt(d)
        if d >= width:
            area, step = d - 0.5 * width, 1.0
        else:
            t = d / width
            area, step = width * t * t * t * (1.0 - 0.5 * t), t * t * (3.0 - 2.0 * t)
        E[i] = E1 * sr * d * d * sd - Sigma1 * math.pi * r[i] * area
        fz = 2.5 * E1 * sr * d * sd - Sigma1 * math.pi * r[i] * step
        F[i, 2] = fz
        if want_virial:
            W[i, 2, 2] = -(r[i] - 0.5 * d) * fz
    return E, F, W, touch


# ---------------------------------------------------------------- wrappers
def _as_array(name, a, shape_tail, n=None):
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or \
            (n is not None and a.shape[0] != n):
        want = ", ".join(["N" if n is None else str(n)] + [str(s) for s in shape_tail])
        raise ValueError(f"{name} must have shape ({want}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _positive(name, v, unit, allow_zero=False):
    v = float(v)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{name} = {v!r} {unit} is outside the allowed range {rng}")
    return v


def _rods(positions, directors, lengths, radii):
    x = _as_array("positions", positions, (3,))
    n = len(x)
    u = _as_array("directors", directors, (3,), n)
    L = _as_array("lengths", lengths, (), n)
    r = _as_array("radii", radii, (), n)
    nrm = np.linalg.norm(u, axis=1)
    if n and np.max(np.abs(nrm - 1.0)) > 1e-9:
        k = int(np.argmax(np.abs(nrm - 1.0)))
        raise ValueError(f"directors must be unit vectors (|n| - 1 within 1e-9), "
                         f"got |n| = {nrm[k]!r} at index {k}")
    if n and (np.min(L) < 0 or np.min(r) <= 0):
        raise ValueError("lengths must be >= 0 and radii > 0 (um)")
    return x, u, 0.5 * L, r


#: default adhesion width (um), that of :class:`asefilm.parameters.Parameters`
ADHESION_WIDTH = 0.01


def cell_substrate(positions, directors, lengths, radii, *, E0, Sigma0,
                   adhesion_width=ADHESION_WIDTH, Ec=0.0, Rc=0.0, want_virial=True):
    """Validated wrapper of :func:`cell_substrate_forces` (lengths ``L``, not ``L/2``).

    ``adhesion_width`` (um) is the width ``e`` of the smoothed step of
    eq. (10) (module docstring); 0 is the printed step.  ``Ec`` (Pa) and
    ``Rc`` (um) add the hard core (0, the default: eq. (7) as printed).

    Examples
    --------
    >>> import numpy as np
    >>> e, f, t, w, touch = cell_substrate([[0, 0, 0.7]], [[1, 0, 0]], [2.0], [0.8],
    ...                                    E0=300.0, Sigma0=0.0)
    >>> round(float(f[0, 2]), 6)   # 2 E0 R (R - z) L
    96.0
    """
    x, u, h, r = _rods(positions, directors, lengths, radii)
    E0 = _positive("E0", E0, "Pa")
    Sigma0 = _positive("Sigma0", Sigma0, "pN/um", allow_zero=True)
    width = _positive("adhesion_width", adhesion_width, "um", allow_zero=True)
    Ec = _positive("Ec", Ec, "Pa", allow_zero=True)
    Rc = _positive("Rc", Rc, "um", allow_zero=True)
    if Ec > 0 and not np.all((0 < Rc) & (Rc < r)):
        raise ValueError(f"Rc must lie in (0, R) with a hard core (Ec > 0), got Rc = {Rc!r}")
    return cell_substrate_forces(len(x), x, u, h, r, E0, Sigma0, width, Ec, Rc,
                                 bool(want_virial))


def friction_matrices(positions, directors, lengths, radii, *, eta1,
                      adhesion_width=ADHESION_WIDTH):
    """Validated wrapper of :func:`substrate_friction_matrices` (lengths ``L``,
    not ``L/2``).

    ``adhesion_width`` (um) is the width ``e`` of the smoothed step in the
    contact area, that of :func:`cell_substrate`; 0 is the printed step.

    Examples
    --------
    >>> Z = friction_matrices([[0, 0, 1.8 - 0.1]], [[0, 0, 1]], [2.0], [0.8],
    ...                       eta1=1.0, adhesion_width=0.0)
    >>> round(float(Z[0, 0, 0]), 12)   # vertical, tip overlap D: eta1 pi D
    0.314159265359
    """
    x, u, h, r = _rods(positions, directors, lengths, radii)
    eta1 = _positive("eta1", eta1, "Pa s", allow_zero=True)
    width = _positive("adhesion_width", adhesion_width, "um", allow_zero=True)
    return substrate_friction_matrices(len(x), x, u, h, r, eta1, width)


def gel_substrate_stiffness(delta, r, E1, Sigma1=0.0, width=0.0, signed=False):
    """Normal stiffness (pN/um) of the gel-substrate contact at overlaps
    ``delta`` (um) of spheres of radii ``r`` (:func:`gel_substrate_forces`'
    energy): the contact's ``(15/4) E1 R^(1/2) delta^(1/2)`` and, while
    ``delta`` lies in the adhesion's onset (``width`` e > 0), its curvature
    ``-6 pi Sigma1 R t (1 - t)/e`` (``t = delta/e``): subtracted with
    ``signed`` (the exact ``d^2E/d delta^2``), else added (a bound on its
    magnitude); ``Sigma1 = 0``: the contact alone.  0 out of contact."""
    d = np.maximum(np.asarray(delta, float), 0.0)
    k = 3.75 * E1 * np.sqrt(r * d)
    if width > 0.0 and Sigma1 > 0.0:
        t = np.clip(d / width, 0.0, 1.0)
        onset = 6.0 * np.pi * Sigma1 * r * t * (1.0 - t) / width
        k = k - onset if signed else k + onset
    return k


def gel_substrate(positions, radii, *, E1, Sigma1, adhesion_width=ADHESION_WIDTH,
                  want_virial=True):
    """Validated wrapper of :func:`gel_substrate_forces`."""
    x = _as_array("positions", positions, (3,))
    r = _as_array("radii", radii, (), len(x))
    if len(r) and np.min(r) <= 0:
        raise ValueError("radii must be > 0 (um)")
    E1 = _positive("E1", E1, "Pa")
    Sigma1 = _positive("Sigma1", Sigma1, "pN/um", allow_zero=True)
    width = _positive("adhesion_width", adhesion_width, "um", allow_zero=True)
    return gel_substrate_forces(len(x), x, r, E1, Sigma1, width, bool(want_virial))
