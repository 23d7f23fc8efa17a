"""Slow, readable references of the confinement laws, for tests.

* cell-gel, eq. (3)-(6): brute force over all rod-sphere pairs, vector
  algebra in numpy;
* cell-substrate, eq. (7)-(12), and substrate friction, eq. (15)-(16): the
  printed integrals evaluated by adaptive quadrature (``scipy.integrate.quad``,
  with the algebraic end-point weight where ``delta(s)`` vanishes; the step of
  eq. (10) smoothed over ``adhesion_width``, split where ``delta`` reaches it), and the
  exact derivatives written as integrals of the force density plus the
  boundary and weight terms (see :mod:`asefilm.kernels.substrate`);
* gel-substrate: the printed formula.

Units: um, pN, Pa (pN/um^2), pN/um for adhesion energies.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import integrate

__all__ = ["hertz_gel_reference", "cellgel_reference", "cell_substrate_reference",
           "smooth_step_reference",
           "friction_reference", "gel_substrate_reference"]

Z = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------ cell-gel
def hertz_gel_reference(delta, E0, Ec, R, Rc, Rgel, gamma):
    """Energy and repulsive-minus-adhesive force magnitude of eq. (3)-(4).

    ``U = U_rep(delta) - pi gamma R_eq delta^2/2``; ``f = dU/d delta``.
    """
    if delta <= 0:
        return 0.0, 0.0
    Req = 2 * Rgel * R / (R + Rgel)
    dc = R - Rc
    if delta < dc:
        u = E0 * Req**0.5 * delta**2.5
        f = 2.5 * E0 * Req**0.5 * delta**1.5
    else:
        x = delta - dc
        u = E0 * Req**0.5 * dc**2.5 + 2.5 * E0 * Req**0.5 * dc**1.5 * x \
            + Ec * Req**0.5 * x**2.5
        f = 2.5 * (E0 * Req**0.5 * dc**1.5 + Ec * Req**0.5 * x**1.5)
    a2 = delta * Req                    # contact radius squared
    u -= 0.5 * math.pi * gamma * Req * delta**2
    f -= math.pi * a2 * gamma           # eq. (4), attractive
    return u, f


def cellgel_reference(xr, ur, Lr, rr, xs, rs, E0, Ec, Rc, gamma):
    """All rod-sphere pairs by brute force.

    Returns (E_rods (Nr,), E_spheres (Ns,), F_rods, F_spheres, T_rods,
    W_rods, W_spheres); each contact energy is shared half and half.
    """
    xr, ur, xs = (np.asarray(a, float) for a in (xr, ur, xs))
    nr, ns = len(xr), len(xs)
    Er, Es = np.zeros(nr), np.zeros(ns)
    Fr, Fs, Tr = np.zeros((nr, 3)), np.zeros((ns, 3)), np.zeros((nr, 3))
    Wr, Ws = np.zeros((nr, 3, 3)), np.zeros((ns, 3, 3))
    for i in range(nr):
        for j in range(ns):
            s = float(np.clip(np.dot(xs[j] - xr[i], ur[i]), -Lr[i] / 2, Lr[i] / 2))
            p = xr[i] + s * ur[i]
            d = p - xs[j]
            dist = np.linalg.norm(d)
            delta = rr[i] + rs[j] - dist
            if delta <= 0:
                continue
            e, f = hertz_gel_reference(delta, E0, Ec, rr[i], Rc, rs[j], gamma)
            if dist > 1e-12:
                nhat = d / dist
            else:  # sphere centre on the axis: any direction normal to it
                a = np.array([1.0, 0, 0]) if abs(ur[i][0]) < 0.9 else np.array([0, 1.0, 0])
                nhat = np.cross(ur[i], a)
                nhat /= np.linalg.norm(nhat)
            F = f * nhat
            Er[i] += e / 2
            Es[j] += e / 2
            Fr[i] += F
            Fs[j] -= F
            Tr[i] += np.cross(s * ur[i], F)
            xc = p - (rr[i] - delta / 2) * nhat     # middle of the overlap
            Wr[i] += np.outer(xc - xr[i], F)
            Ws[j] += np.outer(xc - xs[j], -F)
    return Er, Es, Fr, Fs, Tr, Wr, Ws


# ------------------------------------------------------------- cell-substrate
def _contact_interval(c, b, h):
    """(sa, sb, zero_end) with delta = c - b s > 0 inside; zero_end is
    'a', 'b' or None (the end where delta vanishes)."""
    dm, dp = c + b * h, c - b * h
    if dm > 0 and dp > 0:
        return -h, h, None
    if dm <= 0 and dp <= 0:
        return None
    s0 = c / b
    if dm > 0:
        return -h, min(s0, h), "b"
    return max(s0, -h), h, "a"


def _int_delta_pow(phi, p, c, b, interval):
    """``int phi(s) delta(s)^p ds`` over the contact interval by quadrature."""
    sa, sb, zero = interval
    if sb <= sa:
        return 0.0
    def quad(f, eps_abs, eps_rel):
        kw = dict(epsabs=eps_abs, epsrel=eps_rel, limit=200)
        if zero is None or p == int(p) and p >= 0:
            return integrate.quad(lambda s: f(s) * (c - b * s) ** p, sa, sb, **kw)[0]
        if zero == "b":   # delta = b (sb - s)
            return integrate.quad(lambda s: f(s) * b**p, sa, sb, weight="alg",
                                  wvar=(0.0, p), **kw)[0]
        return integrate.quad(lambda s: f(s) * (-b) ** p, sa, sb, weight="alg",
                              wvar=(p, 0.0), **kw)[0]
    # absolute tolerance relative to int |phi| delta^p (odd moments cancel)
    size = quad(lambda s: abs(phi(s)), 0.0, 1e-6)
    return quad(phi, 1e-13 * size, 1e-12)


def smooth_step_reference(d, e):
    """``(H_e(d), H_e'(d))`` of the smoothed step of eq. (10), ``e > 0``:
    0 below 0, 1 above ``e``, ``t^2 (3 - 2t)`` with ``t = d/e`` between."""
    if d <= 0:
        return 0.0, 0.0
    if d >= e:
        return 1.0, 0.0
    t = d / e
    return t * t * (3 - 2 * t), 6 * t * (1 - t) / e


def cell_substrate_reference(x, n, L, R, E0, Sigma0, adhesion_width=0.01):
    """One rod against the plane z = 0; ``adhesion_width`` (um) smooths the
    step of eq. (10) (0: the printed step, a point force at the detachment point).

    Returns (energy pN um, force (3,) pN, torque (3,) pN um, virial (3, 3) pN um).
    """
    x, n = np.asarray(x, float), np.asarray(n, float)
    h = L / 2
    c, b = R - x[2], n[2]
    w = n[0] ** 2 + n[1] ** 2                 # |n_par|^2
    iv = _contact_interval(c, b, h)
    if iv is None:
        return 0.0, np.zeros(3), np.zeros(3), np.zeros((3, 3))
    sa, sb, zero = iv
    one = lambda s: 1.0
    lin = lambda s: s
    I = lambda phi, p: _int_delta_pow(phi, p, c, b, iv)
    sR = math.sqrt(R)
    e = adhesion_width
    if e > 0:
        # the step and its force density, by quadrature split where delta = e
        cut = [s for s in (((c - e) / b,) if b != 0 else ()) if sa < s < sb]

        def Hq(f):
            kw = dict(points=cut or None, limit=200)
            size = integrate.quad(lambda s: abs(f(s)), sa, sb, epsabs=0.0, epsrel=1e-6, **kw)[0]
            return integrate.quad(f, sa, sb, epsabs=1e-13 * size, epsrel=1e-12, **kw)[0]
        step = Hq(lambda s: smooth_step_reference(c - b * s, e)[0])
        dstep = [Hq(lambda s, f=f: f(s) * smooth_step_reference(c - b * s, e)[1])
                 for f in (one, lin, lambda s: c - b * s)]
    else:
        step = sb - sa
        dstep = [0.0, 0.0, 0.0]
    # eq. (7) and (10)
    E_el = E0 * sR * (sR * w * I(one, 2) + 4 / 3 * (1 - w) * I(one, 1.5))
    E_ad = -Sigma0 * (sR * w * I(one, 0.5) + math.pi * R * (1 - w) * step)
    # force density along the axis, dF_z/ds = g'(delta(s)), and its integral
    Fz = E0 * sR * (2 * sR * w * I(one, 1) + 2 * (1 - w) * I(one, 0.5)) \
        - Sigma0 * 0.5 * sR * w * I(one, -0.5)
    Ms = E0 * sR * (2 * sR * w * I(lin, 1) + 2 * (1 - w) * I(lin, 0.5)) \
        - Sigma0 * 0.5 * sR * w * I(lin, -0.5)          # int s dF
    Md = E0 * sR * (2 * sR * w * I(one, 2) + 2 * (1 - w) * I(one, 1.5)) \
        - Sigma0 * 0.5 * sR * w * I(one, 0.5)            # int delta dF
    # the step's force density -Sigma0 pi R (1-w) H_e'(delta)
    fH = -Sigma0 * math.pi * R * (1 - w)
    Fz += fH * dstep[0]
    Ms += fH * dstep[1]
    Md += fH * dstep[2]
    if zero is not None and e == 0:
        # the printed step's jump -Sigma0 pi R (1-w) at the detachment
        # point s0, where |d delta/ds| = |b|: a point force
        s0 = sb if zero == "b" else sa
        fpt = fH / abs(b)
        Fz += fpt
        Ms += s0 * fpt
    # torque: moment of the force distribution + derivative of the weights
    dEdw = E0 * sR * (sR * I(one, 2) - 4 / 3 * I(one, 1.5)) \
        - Sigma0 * (sR * I(one, 0.5) - math.pi * R * step)
    dw = -2 * b * np.cross(n, Z)        # d w / d theta for a rotation theta
    T = Ms * np.cross(n, Z) - dEdw * dw
    F = Fz * Z
    W = Ms * np.outer(n, Z) + (-R * Fz + 0.5 * Md) * np.outer(Z, Z)
    return E_el + E_ad, F, T, W


def friction_reference(x, n, L, R, eta1, u, omega):
    """Force, moment and viscous virial ``int (s n) (x) f(s) ds`` of
    eq. (15)-(16) by quadrature, for one rod."""
    x, n, u, omega = (np.asarray(a, float) for a in (x, n, u, omega))
    h = L / 2
    c, b = R - x[2], n[2]
    w = n[0] ** 2 + n[1] ** 2
    iv = _contact_interval(c, b, h)
    F, M, G = np.zeros(3), np.zeros(3), np.zeros(3)
    if iv is None:
        return F, M, np.zeros((3, 3))
    P = np.diag([1.0, 1.0, 0.0])
    sa, sb, _ = iv
    for k in range(3):
        def fk(s, k=k):
            return (P @ (u + np.cross(omega, s * n)))[k]

        def mk(s, k=k):
            return np.cross(s * n, P @ (u + np.cross(omega, s * n)))[k]
        def gk(s, k=k):
            return s * (P @ (u + np.cross(omega, s * n)))[k]
        for out, fun in ((F, fk), (M, mk), (G, gk)):
            sq = _int_delta_pow(fun, 0.5, c, b, iv)
            hv = integrate.quad(fun, sa, sb, epsabs=0.0, epsrel=1e-12)[0]
            a_int = math.sqrt(R) * w * sq + math.pi * R * (1 - w) * hv
            out[k] = -eta1 / R * a_int
    return F, M, np.outer(n, G)


# -------------------------------------------------------------- gel-substrate
def gel_substrate_reference(z, Rgel, E1, Sigma1, width=0.0):
    """(energy pN um, F_z pN) of one gel sphere at height z; the adhesion's
    contact area ``pi Rgel delta`` with its onset smoothed over ``width``
    (``int_0^delta H_e``, numerically: the cubic smoothstep)."""
    d = Rgel - z
    if d <= 0:
        return 0.0, 0.0
    if width > 0 and d < width:
        from scipy.integrate import quad
        H = lambda s: (s / width) ** 2 * (3 - 2 * s / width)
        area, step = quad(H, 0.0, d, epsabs=0, epsrel=1e-13)[0], H(d)
    else:
        area, step = d - 0.5 * width, 1.0
    E = E1 * Rgel**0.5 * d**2.5 - Sigma1 * math.pi * Rgel * area
    return E, 2.5 * E1 * Rgel**0.5 * d**1.5 - Sigma1 * math.pi * Rgel * step


def gel_gn_reference(net, x, loc, near, rows, cols, vals, *, bonds=True, angles=True):
    """Gauss-Newton entries of the gel's bonds and angles with a member in
    ``near`` (numpy, per term group): the reference of
    :func:`asefilm.gelsolve.gel_gn_terms`.  ``loc`` maps a particle to its
    first local unknown; members outside ``near`` enter as fixed."""
    from .gelsolve import outer_coo
    bd = net.bonds
    sel = (near[bd[:, 0]] | near[bd[:, 1]]) if bonds and len(bd) else np.zeros(0, bool)
    if sel.any():
        b0, b1 = bd[sel, 0], bd[sel, 1]
        n = x[b1] - x[b0]
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
        outer_coo([(np.where(near[b0], loc[b0], -1), -n),
                   (np.where(near[b1], loc[b1], -1), n)], net.k_bond[sel], rows, cols, vals)
    an = net.angles
    sel = (near[an[:, 0]] | near[an[:, 1]] | near[an[:, 2]]) if angles and len(an) \
        else np.zeros(0, bool)
    if sel.any():
        ia, iv, ic = an[sel, 0], an[sel, 1], an[sel, 2]
        uu = x[ia] - x[iv]
        ww = x[ic] - x[iv]
        lu = np.maximum(np.linalg.norm(uu, axis=1), 1e-12)
        lw = np.maximum(np.linalg.norm(ww, axis=1), 1e-12)
        uu /= lu[:, None]
        ww /= lw[:, None]
        cz = np.einsum("ij,ij->i", uu, ww)
        sz = np.sqrt(np.maximum(1.0 - cz * cz, 1e-6))
        ga = (cz[:, None] * uu - ww) / (lu * sz)[:, None]
        gc = (cz[:, None] * ww - uu) / (lw * sz)[:, None]
        k = np.broadcast_to(net.k_angle, (len(an),))[sel]
        outer_coo([(np.where(near[ia], loc[ia], -1), ga),
                   (np.where(near[iv], loc[iv], -1), -(ga + gc)),
                   (np.where(near[ic], loc[ic], -1), gc)], k, rows, cols, vals)
