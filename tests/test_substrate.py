"""Cell-substrate (eq. 7-12), substrate friction (eq. 15-16) and gel-substrate."""
import math

import numpy as np
import pytest
from scipy import integrate

from asefilm.kernels import substrate as S
from asefilm.parameters import ParameterError, Parameters
from asefilm.reference_confinement import (cell_substrate_reference, friction_reference,
                                           gel_substrate_reference, smooth_step_reference)

E0, R, SIG = 300.0, 0.8, 10.0
ETA1 = 2e5
#: the model's adhesion width (um) of the smoothed step of eq. (10)
EW = Parameters().adhesion_width


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def rot(axis, ang):
    a = unit(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


def one(x, n, L, Sigma0=SIG, E0=E0, R=R, width=EW):
    e, f, t, w, touch = S.cell_substrate([x], [n], [L], [R], E0=E0, Sigma0=Sigma0,
                                         adhesion_width=width)
    return e[0], f[0], t[0], w[0], touch[0]


def tilt(theta):
    """Director at angle theta above the substrate plane, in the x-z plane."""
    return np.array([math.cos(theta), 0.0, math.sin(theta)])


def z_upper(n, L, d):
    """Centre height at which the upper rod end overlaps the plane by ``d``."""
    return R - d - abs(n[2]) * L / 2


def z_lower(n, L, d):
    """Centre height at which the lower rod end overlaps the plane by ``d``."""
    return R - d + abs(n[2]) * L / 2


# geometries: (centre height z, director, L[, step, width]); the finite-difference
# step is 1e-6 um (rad) but at most 1e-3 of the smallest length scale of the
# contact; the width is the model's unless given
CASES = {
    "flat": (0.7, tilt(0.0), 2.0),
    "tilted_partial": (0.9, tilt(0.3), 2.4),
    "tilted_full": (0.62, tilt(0.05), 2.0),
    "vertical": (0.8 + 1.0 - 0.15, tilt(math.pi / 2), 2.0),
    "near_vertical": (1.6, unit([0.05, 0.02, 1.0]), 2.0),
    "partly_lifted": (0.8, unit([1.0, 0.5, -0.2]), 3.0),
    "nz_near_0_full": (0.7, unit([1.0, 0.3, 1e-9]), 2.0),
    "nz_near_0_partial": (0.8 - 0.5e-5, unit([1.0, 0.0, 1e-5]), 2.0, 1e-8),
    "nz_near_0_series_edge": (0.75, unit([1.0, 0.0, 0.0166]), 2.0),
    # printed step, e = 0
    "tilted_partial_printed": (0.9, tilt(0.3), 2.4, 1e-6, 0.0),
    "partly_lifted_printed": (0.8, unit([1.0, 0.5, -0.2]), 3.0, 1e-6, 0.0),
    "vertical_printed": (0.8 + 1.0 - 0.15, tilt(math.pi / 2), 2.0, 1e-6, 0.0),
    # overlaps inside the smoothing band 0 < delta < e
    "lower_end_in_band": (z_lower(tilt(0.3), 2.4, 0.5 * EW), tilt(0.3), 2.4),
    "lower_end_in_band_reversed": (z_lower(tilt(0.3), 2.4, 0.3 * EW), -tilt(0.3), 2.4),
    "both_ends_in_band": (R - 0.5 * EW, unit([1.0, 0.4, 1e-3]), 2.0),
    "detachment_inside_near_end": (z_upper(tilt(0.05), 2.0, -0.3 * EW), tilt(0.05), 2.0),
    # at the end itself the printed R^1/2 w delta^1/2 term makes F_z ~ const +
    # C d_end^1/2, a central difference error C eps^1/2: checked against the
    # quadrature there instead, and here at d_end = -+e/100
    "detachment_just_inside_end": (z_upper(tilt(0.05), 2.0, -0.01 * EW), tilt(0.05), 2.0),
    "detachment_just_beyond_end": (z_upper(tilt(0.05), 2.0, 0.01 * EW), tilt(0.05), 2.0),
    "detachment_beyond_end": (z_upper(tilt(0.05), 2.0, 0.5 * EW), tilt(0.05), 2.0),
    "detachment_beyond_end_wide": (z_upper(tilt(0.2), 2.0, 0.02), tilt(0.2), 2.0, 1e-6, 0.05),
    "vertical_tip_in_band": (z_lower(tilt(math.pi / 2), 2.0, 0.5 * EW), tilt(math.pi / 2), 2.0),
    "near_vertical_tip_in_band": (z_lower(unit([0.05, 0.02, 1.0]), 2.0, 0.7 * EW),
                                  unit([0.05, 0.02, 1.0]), 2.0),
    "nz_near_0_in_band": (R - 0.5 * EW, unit([1.0, 0.3, 1e-7]), 2.0, 1e-8),
    "nz_0_in_band": (R - 0.5 * EW, np.array([0.6, 0.8, 0.0]), 2.0, 1e-8),
    # the edge delta = e of the band at s = 0.3 um on a nearly flat rod
    "nz_near_0_band_edge_inside": (R - EW - 0.3e-5, unit([1.0, 0.0, 1e-5]), 2.0, 1e-8),
}


@pytest.mark.parametrize("name", list(CASES))
def test_finite_differences(name):
    """Force and torque are the exact derivatives of E(z, n).

    Central differences: truncation ~ (eps/delta)^2 and round-off
    ~ 1e-16 |E|/eps, both below 1e-6 of the force scale; in the band the
    third derivative of the step term is ~ Sigma0 pi R |n_z| 6/e^2, a
    truncation ~ 1e-7 pN.
    """
    z, n, L, *rest = CASES[name]
    eps = rest[0] if rest else 1e-6
    width = rest[1] if len(rest) > 1 else EW
    x = np.array([0.3, -0.2, z])
    e, f, t, w, touch = one(x, n, L, width=width)
    assert touch
    scale = np.abs(f).max() + np.abs(t).max()
    fd_f = np.zeros(3)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        ep = one(x + d, n, L, width=width)[0]
        em = one(x - d, n, L, width=width)[0]
        fd_f[k] = -(ep - em) / (2 * eps)
    fd_t = np.zeros(3)
    for k in range(3):
        ax = np.eye(3)[k]
        ep = one(x, rot(ax, eps) @ n, L, width=width)[0]
        em = one(x, rot(ax, -eps) @ n, L, width=width)[0]
        fd_t[k] = -(ep - em) / (2 * eps)
    np.testing.assert_allclose(f, fd_f, rtol=0, atol=2e-6 * scale)
    np.testing.assert_allclose(t, fd_t, rtol=0, atol=2e-6 * scale)
    assert f[0] == 0 and f[1] == 0 and t[2] == 0


def test_band_cases_exercise_the_smoothing():
    """The band cases above lie where the smoothed and the printed step differ
    (else their finite differences would test nothing new)."""
    for name, (z, n, L, *rest) in CASES.items():
        if "band" not in name and "detachment" not in name:
            continue
        width = rest[1] if len(rest) > 1 else EW
        if abs(n[2]) < 1e-4:   # the step term has the weight 1 - w = n_z^2
            continue
        x = [0.0, 0.0, z]
        a, b = one(x, n, L, width=width), one(x, n, L, width=0.0)
        diff = abs(a[0] - b[0]) + np.abs(a[1] - b[1]).max() + np.abs(a[2] - b[2]).max()
        # at least the energy shift Sigma0 pi R |n_z| e/2 of a detachment point
        assert diff > SIG * math.pi * R * abs(n[2]) * width, name


def _compare_with_reference(x, u, L, width, tol=1e-9):
    e, f, t, w, touch = S.cell_substrate(x, u, L, np.full(len(x), R), E0=E0, Sigma0=SIG,
                                         adhesion_width=width)
    for i in range(len(x)):
        er, fr, tr, wr = cell_substrate_reference(x[i], u[i], L[i], R, E0, SIG, width)
        sc = abs(er) + np.abs(fr).max() + 1e-3
        assert abs(e[i] - er) <= tol * sc
        np.testing.assert_allclose(f[i], fr, rtol=0, atol=tol * sc)
        np.testing.assert_allclose(t[i], tr, rtol=0, atol=tol * sc)
        np.testing.assert_allclose(w[i], wr, rtol=0, atol=tol * sc)
        assert touch[i] == (er != 0.0)
    return touch


@pytest.mark.parametrize("width", [0.0, EW, 0.1])
def test_against_quadrature_reference(width):
    """Closed forms equal the printed integrals by adaptive quadrature
    (relative accuracy 1e-12 requested) on random rods of every orientation."""
    rng = np.random.default_rng(7)
    n_rods = 60
    u = rng.normal(size=(n_rods, 3))
    u[:10, 2] *= 1e-4          # nearly flat
    u[10:15, :2] *= 1e-3       # nearly vertical
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(0.3, 3.6, n_rods)
    zmin = R - 0.3 - np.abs(u[:, 2]) * L / 2
    z = rng.uniform(zmin, R + 0.3 + np.abs(u[:, 2]) * L / 2)
    x = np.column_stack([rng.normal(size=n_rods), rng.normal(size=n_rods), z])
    touch = _compare_with_reference(x, u, L, width)
    assert 30 < touch.sum() < n_rods


def _end_exactly_on_plane(z, nz, L):
    """(z', L') near (z, L) with ``(R - z') - nz L'/2 == 0`` in floating point."""
    for _ in range(200):
        c = R - z
        h = c / nz
        for _ in range(8):
            if c - nz * h == 0.0:
                return z, 2 * h
            h = np.nextafter(h, -np.inf if c - nz * h < 0 else np.inf)
        z = np.nextafter(z, np.inf)
    raise AssertionError("no exact end contact found")


@pytest.mark.parametrize("width", [EW, 0.05])
def test_against_quadrature_reference_in_the_band(width):
    """Kernel = quadrature where end overlaps lie in the band 0 < delta < e:
    the lower end only (first contact), the upper end with the lower one deep
    (detachment point just inside, exactly at or beyond the rod end), both ends
    (nearly flat rods), for every orientation including n_z -> 0 and 1."""
    rng = np.random.default_rng(8)
    m = 90
    u = rng.normal(size=(m, 3))
    u[:15, 2] *= 1e-4
    u[15:25, 2] *= 3e-3
    u[25:30, :2] *= 1e-3
    u[30, :] = [0.0, 0.0, 1.0]
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(0.3, 3.6, m)
    nz = np.abs(u[:, 2])
    kind = np.arange(m) % 3
    d_low = np.where(kind == 0, rng.uniform(0, width, m), rng.uniform(width, 0.2, m))
    d_up = np.where(kind == 2, rng.uniform(-width, width, m), d_low - nz * L)
    d_low = np.where(kind == 2, d_up + nz * L, d_low)
    x = np.column_stack([rng.normal(size=m), rng.normal(size=m), R - d_low + nz * L / 2])
    # detachment point exactly at the upper rod end: c - n_z L/2 == 0 in floats
    for i in (29, 32, 47, 56, 74, 89):
        u[i] *= np.sign(u[i, 2])
        x[i, 2], L[i] = _end_exactly_on_plane(R - nz[i] * L[i] / 2, u[i, 2], L[i])
        d_up[i] = 0.0
    touch = _compare_with_reference(x, u, L, width)
    in_band = ((d_low > 0) & (d_low < width)) | ((d_up > 0) & (d_up < width))
    np.testing.assert_array_equal(touch, np.maximum(d_low, d_up) > 0)
    assert in_band.sum() > m // 3


@pytest.mark.parametrize("width", [0.0, EW])
def test_vertical_limit_is_hertz_sphere_on_plane(width):
    """w = 0 and tip overlap D: E = 8/15 E0 R^1/2 D^5/2 - Sigma0 pi R D,
    F_z = 4/3 E0 R^1/2 D^3/2 - Sigma0 pi R, no torque; the smoothed step
    (D >= e) shifts the energy by Sigma0 pi R e/2 (int_0^D H_e = D - e/2)
    and leaves the force as it is."""
    L, D = 2.0, 0.13
    x = np.array([0.0, 0.0, R + L / 2 - D])
    e, f, t, w, touch = one(x, [0, 0, 1.0], L, width=width)
    assert e == pytest.approx(8 / 15 * E0 * R**0.5 * D**2.5 - SIG * math.pi * R * (D - width / 2),
                              rel=1e-12)
    assert f[2] == pytest.approx(4 / 3 * E0 * R**0.5 * D**1.5 - SIG * math.pi * R, rel=1e-12)
    np.testing.assert_array_equal(t, 0.0)
    # without adhesion the force-weighted contact point W[:, 2]/F_z lies in
    # the overlap below the lower end: arms s - (R - delta(s)/2), s in [-h, -h + D]
    e, f, t, w, touch = one(x, [0, 0, 1.0], L, Sigma0=0.0)
    s_c, zc = w[0, 2] / f[2], w[2, 2] / f[2]
    assert s_c == 0.0
    assert -L / 2 - R + D / 2 < zc < -L / 2 - R + D


@pytest.mark.parametrize("width", [EW, 0.05])
def test_force_continuous_where_the_printed_step_jumps(width):
    """The printed step makes F_z jump by Sigma0 pi R |n_z| where the
    detachment point reaches the rod end and at first contact; smoothed, the
    force at end overlaps -1e-9 and +1e-9 um agrees to O(1e-9/e) relative.

    Tilted rod (upper end crossing the plane, lower end deep): the
    R^1/2 w delta^1/2 adhesion term is continuous but changes like
    delta^1/2 at the end, by Sigma0 R^1/2 w dl^1/2/n_z in the force and
    h times that in the moment about the centre; that is subtracted.
    """
    dl = 1e-9
    th = 0.3
    n, L = tilt(th), 2.4
    b, w, h = math.sin(th), math.cos(th) ** 2, L / 2
    root = SIG * R**0.5 * w * math.sqrt(dl) / b
    nxz = np.cross(n, [0.0, 0.0, 1.0])
    for wd, jumps in ((width, False), (0.0, True)):
        ep, fp, tp, _, _ = one([0, 0, z_upper(n, L, dl)], n, L, width=wd)
        em, fm, tm, _, _ = one([0, 0, z_upper(n, L, -dl)], n, L, width=wd)
        df = abs(fp[2] - fm[2] - root)
        dt = np.abs(tp - tm - h * root * nxz).max()
        if jumps:   # the printed step: the jump this removes (|n x z| = cos th)
            assert df == pytest.approx(SIG * math.pi * R * b, rel=1e-5)
            assert dt == pytest.approx(h * SIG * math.pi * R * b * math.cos(th), rel=1e-5)
        else:
            assert df <= dl / wd * abs(fp[2])
            assert dt <= dl / wd * np.abs(tp).max()
    # vertical rod, first contact of its tip
    nv = np.array([0.0, 0.0, 1.0])
    for wd, jumps in ((width, False), (0.0, True)):
        fp = one([0, 0, z_lower(nv, 2.0, dl)], nv, 2.0, width=wd)[1][2]
        fm = one([0, 0, z_lower(nv, 2.0, -dl)], nv, 2.0, width=wd)[1][2]
        assert fm == 0.0
        if jumps:
            assert fp == pytest.approx(-SIG * math.pi * R, rel=1e-6)
        else:
            assert abs(fp) <= dl / wd * SIG * math.pi * R


def test_smoothing_changes_nothing_where_every_overlap_exceeds_the_width():
    """Whole rod in contact with both end overlaps >= e: H_e = 1 along the
    rod, so energy, force, torque and virial are the printed step's."""
    rng = np.random.default_rng(9)
    m = 40
    u = rng.normal(size=(m, 3))
    u[:8, 2] *= 1e-6
    u[8, 2] = 0.0
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(0.3, 3.6, m)
    d_up = EW + rng.uniform(0.0, 0.1, m)
    d_up[:3] = EW
    x = np.column_stack([rng.normal(size=(m, 2)), z_upper(u.T, L, d_up)])
    a = S.cell_substrate(x, u, L, np.full(m, R), E0=E0, Sigma0=SIG, adhesion_width=EW)
    b = S.cell_substrate(x, u, L, np.full(m, R), E0=E0, Sigma0=SIG, adhesion_width=0.0)
    assert a[4].all()
    for p, q in zip(a[:4], b[:4]):
        np.testing.assert_array_equal(p, q)


def test_interior_detachment_point_force_unchanged_energy_shifted():
    """Tilted rod touching with its lower end only, tip overlap D >= e:
    int H_e(delta) ds = (D - e/2)/n_z, so the force is the printed one and the
    energy rises by Sigma0 pi R (1 - w) e/(2 n_z) = Sigma0 pi R n_z e/2."""
    for th in (0.1, 0.4, 1.2):
        n, L = tilt(th), 2.4
        for D in (EW, 0.05, 0.2):
            x = [0.0, 0.0, z_lower(n, L, D)]
            es, fs, ts, _, _ = one(x, n, L)
            e0, f0, t0, _, _ = one(x, n, L, width=0.0)
            assert fs[2] == pytest.approx(f0[2], rel=1e-13, abs=1e-13 * abs(fs[2]))
            assert es - e0 == pytest.approx(SIG * math.pi * R * math.sin(th) * EW / 2, rel=1e-9)


def test_substrate_stiffness_bounds_the_band_curvature():
    """The calculator's stiffness bound adds the curvature of the smoothed
    step, Sigma0 pi R n_z (H_e'(d_1) + H_e'(d_2)), d_k the end overlaps: for
    one end in the band it is the exact d^2E/dz^2 of the step term (the
    difference of the smoothed and the printed curvature, whose other terms
    are the same), e.g. Sigma0 pi R n_z 3/(2e) at d = e/2."""
    from asefilm.calculator import _substrate_stiffness
    p = Parameters()

    def curvature(x, n, L, width):   # d^2E/dz^2 = -dF_z/dz, central differences
        eps = 1e-6
        fz = [one(x + [0, 0, s], n, L, width=width)[1][2] for s in (-eps, eps)]
        return -(fz[1] - fz[0]) / (2 * eps)
    for th, end, frac in ((0.3, "up", 0.5), (0.05, "up", 0.3), (math.pi / 2, "low", 0.5),
                          (0.3, "low", 0.8), (1.0, "up", 0.1)):
        n, L = tilt(th), 2.4
        z = z_upper(n, L, frac * EW) if end == "up" else z_lower(n, L, frac * EW)
        x = np.array([0.0, 0.0, z])
        args = (x[None], n[None], np.array([L / 2]), np.array([R]), p.E0)
        k = _substrate_stiffness(*args, p.Sigma0, p.adhesion_width)[0]
        k0 = _substrate_stiffness(*args)[0]
        assert _substrate_stiffness(*args, p.Sigma0, 0.0)[0] == k0
        t = frac
        assert k - k0 == pytest.approx(SIG * math.pi * R * math.sin(th) * 6 * t * (1 - t) / EW,
                                       rel=1e-12)
        step = curvature(x, n, L, EW) - curvature(x, n, L, 0.0)
        # FD truncation eps^2/6 of the third derivatives, ~1e-6 of the curvature
        assert abs(step) == pytest.approx(k - k0, rel=1e-5)


def test_flat_closed_form():
    """w = 1: E = L (E0 R delta^2 - Sigma0 R^1/2 delta^1/2), as printed (the
    first term has one length more than an energy: lengths in um)."""
    L, d = 2.0, 0.05
    e, f, t, w, touch = one([0, 0, R - d], [1.0, 0, 0], L)
    assert e == pytest.approx(L * (E0 * R * d**2 - SIG * R**0.5 * d**0.5), rel=1e-13)
    assert f[2] == pytest.approx(L * (2 * E0 * R * d - 0.5 * SIG * R**0.5 * d**-0.5), rel=1e-13)
    np.testing.assert_allclose(t, 0.0, atol=1e-12 * abs(f[2]))


def test_printed_eq11_misses_detachment_factor():
    """For a tilted rod touching with one end, the Heaviside force is
    -Sigma0 pi R (1-w)/|n_z| (exact), the printed eq. (11) has no 1/|n_z|."""
    th = 0.4
    n = tilt(th)
    L = 2.4
    x = np.array([0, 0, R + math.sin(th) * L / 2 - 0.2])
    f_ad = one(x, n, L, width=0.0)[1][2] - one(x, n, L, Sigma0=0.0, width=0.0)[1][2]
    # the rest of eq. (11), by the reference quadrature with R^1/2 w term only
    er, fr, _, _ = cell_substrate_reference(x, n, L, R, E0, SIG, 0.0)
    e0, f0, _, _ = cell_substrate_reference(x, n, L, R, E0, 0.0, 0.0)
    assert f_ad == pytest.approx(fr[2] - f0[2], rel=1e-10)
    # the smoothed step (tip overlap 0.2 > e) gives the same force
    assert one(x, n, L)[1][2] == pytest.approx(one(x, n, L, width=0.0)[1][2], rel=1e-13)
    w = math.cos(th) ** 2
    D = 0.2
    # int 1/2 R^1/2 w delta^-1/2 ds = R^1/2 w D^1/2 / sin(th)
    first = -SIG * R**0.5 * w * D**0.5 / math.sin(th)
    exact = first - SIG * math.pi * R * (1 - w) / math.sin(th)
    printed = first - SIG * math.pi * R * (1 - w)
    assert f_ad == pytest.approx(exact, rel=1e-12)
    assert abs(f_ad - printed) > 0.5 * abs(SIG * math.pi * R * (1 - w))


def _relax(x, n, L, steps, dt, fixed_director=True, grow=0.0, Sigma0=SIG):
    """Overdamped relaxation dx/dt = F (drag 1 pN s/um), optionally rotating
    d n/dt = (T x n) (rotational drag 1 pN s um) and growing L about the
    lower end (the tip stays in place)."""
    x, n = np.array(x, float), unit(n)
    for _ in range(steps):
        e, f, t, w, touch = one(x, n, L, Sigma0=Sigma0)
        x = x + dt * f
        if not fixed_director:
            n = rot(t, dt * np.linalg.norm(t)) @ n if np.linalg.norm(t) > 0 else n
        if grow:
            x = x + 0.5 * grow * dt * n
            L = L + grow * dt
    return x, n, L, one(x, n, L, Sigma0=Sigma0)


def test_flat_rod_relaxes_to_adhesive_equilibrium():
    """dE/d delta = 0: delta_eq = (Sigma0/(4 E0 R^1/2))^(2/3), with free rotation
    (the flat rod feels no torque and stays flat)."""
    d_eq = (SIG / (4 * E0 * R**0.5)) ** (2 / 3)
    L = 2.0
    for d0 in (0.2, 0.01):
        x, n, _, (e, f, t, w, touch) = _relax([0, 0, R - d0], [1, 0, 0], L, 400, 1.5e-4,
                                              fixed_director=False)
        assert touch
        assert R - x[2] == pytest.approx(d_eq, rel=1e-10)
        np.testing.assert_array_equal(n, [1.0, 0, 0])


def test_tilted_rod_relaxes_to_quartic_root():
    """Director held at 20 degrees, one end in contact (tip overlap D):
    dE/dD = 0 is A R^1/2 w q^4 + 4/3 A (1-w) q^3 - Sigma0 R^1/2 w q
    - Sigma0 pi R (1-w) = 0 with q = D^1/2, A = E0 R^1/2."""
    th = math.radians(20)
    n, L = tilt(th), 2.4
    w, A = math.cos(th) ** 2, E0 * R**0.5
    q = np.roots([A * R**0.5 * w, 4 / 3 * A * (1 - w), 0.0, -SIG * R**0.5 * w,
                  -SIG * math.pi * R * (1 - w)])
    q = [r.real for r in q if abs(r.imag) < 1e-12 and r.real > 0]
    assert len(q) == 1
    D_eq = q[0] ** 2
    assert D_eq < math.sin(th) * L        # only the lower end touches
    x0 = [0, 0, R + math.sin(th) * L / 2 - 0.1]
    x, _, _, (e, f, t, w_, touch) = _relax(x0, n, L, 3000, 1e-3)
    D = R - (x[2] - math.sin(th) * L / 2)
    assert D == pytest.approx(D_eq, rel=1e-9)
    assert abs(f[2]) < 1e-9 * SIG


def test_vertical_rod_keeps_contact_while_growing():
    """A vertical cell that grows keeps its substrate contact and relaxes to
    D_eq = (3 pi R^1/2 Sigma0/(4 E0))^(2/3) (Hertz + adhesion balance)."""
    D_eq = (3 * math.pi * R**0.5 * SIG / (4 * E0)) ** (2 / 3)
    L = 1.0
    x0 = [0, 0, R + L / 2 - 0.05]
    x, n, L1, (e, f, t, w, touch) = _relax(x0, [0, 0, 1.0], L, 6000, 2e-3,
                                          fixed_director=False, grow=0.2)
    assert L1 > 3.0
    assert touch
    D = R - (x[2] - L1 / 2)
    # growth at 0.2 um/s against a contact stiffness ~ 2 E0 R^1/2 D^1/2 lags
    # D by ~ (0.1 um/s)/(k/drag); the steady lag is 1e-4 of D_eq here
    assert D == pytest.approx(D_eq, rel=1e-3)
    np.testing.assert_array_equal(n, [0, 0, 1.0])
    np.testing.assert_array_equal(t, 0.0)


def test_friction_matrix_symmetric_psd_and_equal_to_quadrature():
    rng = np.random.default_rng(3)
    m = 25
    u = rng.normal(size=(m, 3))
    u[:4, 2] *= 1e-6
    u[4:6, :2] = 0.0
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(0.5, 3.6, m)
    z = rng.uniform(R - 0.2 - np.abs(u[:, 2]) * L / 2, R + np.abs(u[:, 2]) * L / 2)
    x = np.column_stack([rng.normal(size=m), rng.normal(size=m), z])
    r = np.full(m, R)
    # the reference integrates the printed step (adhesion width 0)
    Zm = S.friction_matrices(x, u, L, r, eta1=ETA1, adhesion_width=0.0)
    vel = rng.normal(size=(m, 3))
    om = rng.normal(size=(m, 3))
    Wv = S.substrate_friction_virial(m, x, u, 0.5 * L, r, ETA1, vel, om, 0.0)
    touching = 0
    for i in range(m):
        Zi = Zm[i]
        sc = np.abs(Zi).max() + 1e-300
        np.testing.assert_allclose(Zi, Zi.T, rtol=0, atol=1e-14 * sc)
        assert np.linalg.eigvalsh(Zi).min() >= -1e-12 * sc
        F, M = -(Zi @ np.r_[vel[i], om[i]]).reshape(2, 3)
        Fr, Mr, Wr = friction_reference(x[i], u[i], L[i], R, ETA1, vel[i], om[i])
        s2 = np.abs(Fr).max() + np.abs(Mr).max() + 1e-300
        np.testing.assert_allclose(F, Fr, rtol=0, atol=1e-9 * s2)
        np.testing.assert_allclose(M, Mr, rtol=0, atol=1e-9 * s2)
        np.testing.assert_allclose(Wv[i], Wr, rtol=0, atol=1e-9 * s2)
        touching += np.abs(Fr).max() > 0
    assert touching > 10


def test_friction_flat_rod_closed_form():
    """Flat rod, overlap d: a(s) = R^1/2 d^1/2, so Z_uu = eta1 L (d/R)^1/2 P and
    the spin about z has Z_ww[z, z] = eta1 (d/R)^1/2 L^3/12."""
    L, d = 2.0, 0.05
    Zi = S.friction_matrices([[0, 0, R - d]], [[1.0, 0, 0]], [L], [R], eta1=ETA1)[0]
    k = ETA1 * (d / R) ** 0.5
    np.testing.assert_allclose(np.diag(Zi)[:3], [k * L, k * L, 0.0], rtol=1e-13)
    assert Zi[5, 5] == pytest.approx(k * L**3 / 12, rel=1e-12)
    assert Zi[3, 3] == 0.0   # spin about the axis: no sliding


# ------------------------------------------- friction with the smoothed step
def _cuts(c, b, h, e):
    """Axis points inside the rod where delta = c - b s is 0 or e."""
    if b == 0:
        return []
    return sorted(s for s in (c / b, (c - e) / b) if -h < s < h)


def _step_moments_quad(c, b, h, e):
    """``int s^k H_e(c - b s) ds`` on [-h, h], k = 0, 1, 2, by adaptive
    quadrature split where delta is 0 or e: every piece is a polynomial of
    degree <= 5, integrated by the 21-point Gauss-Kronrod rule to round-off."""
    pts = _cuts(c, b, h, e) or None
    return np.array([integrate.quad(lambda s, k=k: s**k * smooth_step_reference(c - b * s, e)[0],
                                    -h, h, points=pts, epsabs=1e-13 * h ** (k + 1),
                                    epsrel=1e-13, limit=200)[0]
                     for k in range(3)])


def _printed_step_moments(c, b, h):
    """``int s^k ds`` over the part of [-h, h] with delta > 0 (the printed step)."""
    if b == 0:
        lo, hi = (-h, h) if c > 0 else (0.0, 0.0)
    else:
        s0 = min(max(c / b, -h), h)
        lo, hi = (-h, s0) if b > 0 else (s0, h)
    return np.array([(hi**(k + 1) - lo**(k + 1)) / (k + 1) for k in range(3)])


#: (c = R - z, n_z, h) with the band 0 < delta < e of width e = EW placed
#: relative to the rod: flat, tilted (both signs of n_z), vertical
STEP_CASES = {
    "flat_in_band": (0.4 * EW, 0.0, 1.0),
    "flat_at_band_edge": (EW, 0.0, 1.0),
    "flat_above_band": (3 * EW, 0.0, 1.0),
    "flat_off": (-0.1, 0.0, 1.0),
    "nz_1e-12_in_band": (0.4 * EW, 1e-12, 1.0),
    "nz_1e-12_above_band": (2 * EW, -1e-12, 1.0),
    "band_covers_rod": (0.5 * EW, 2e-3, 1.2),        # both end overlaps in the band
    "band_covers_rod_reversed": (0.5 * EW, -2e-3, 1.2),
    "band_inside": (0.1, 0.3, 1.2),                 # detachment point inside
    "band_inside_reversed": (0.1, -0.3, 1.2),
    # first contact: the lower end overlap 0.4 e, the rest off
    "lower_end_in_band": (-0.3 * 1.2 + 0.4 * EW, 0.3, 1.2),
    "lower_end_in_band_reversed": (-0.3 * 1.2 + 0.4 * EW, -0.3, 1.2),
    # whole rod in contact, the upper end overlap 0.4 e
    "upper_end_in_band": (0.3 * 1.2 + 0.4 * EW, 0.3, 1.2),
    "upper_end_in_band_reversed": (0.3 * 1.2 + 0.4 * EW, -0.3, 1.2),
    "detachment_at_upper_end": (0.3 * 1.2, 0.3, 1.2),
    "whole_rod_above_band": (0.3 * 1.2 + 1.5 * EW, 0.3, 1.2),
    "vertical_tip_in_band": (1.0 + 0.7 * EW, 1.0, 1.0),
    "vertical_tip_above_band": (1.0 + 0.05, 1.0, 1.0),
    "vertical_down_tip_in_band": (1.0 + 0.7 * EW, -1.0, 1.0),
    "vertical_short_in_band": (0.6 * EW, 1.0, 0.2 * EW),       # band longer than the rod
}


@pytest.mark.parametrize("name", list(STEP_CASES))
def test_step_moments_against_quadrature(name):
    """``int s^k H_e ds`` in closed form (flat part) plus the three-point
    Gauss-Legendre band equals adaptive quadrature; ``k = 0`` equals the
    energy's ``int H_e ds`` (two-point rule).  Both are exact for the
    piecewise polynomials, so the tolerance is round-off: 1e-14 of
    ``int |s|^k ds``."""
    c, b, h = STEP_CASES[name]
    got = np.array(S._step_moments(c, b, h, EW))
    ref = _step_moments_quad(c, b, h, EW)
    size = np.array([2 * h, h * h, 2 * h**3 / 3])
    assert np.all(np.abs(got - ref) <= 1e-14 * size), (got, ref)
    assert got[0] == pytest.approx(S._step_integrals(c, b, h, EW)[0], rel=0, abs=1e-14 * 2 * h)
    # the case lies where the band matters (else the printed moments), or
    # where it does not (flat part or no contact): both are checked
    diff = np.abs(got - _printed_step_moments(c, b, h)).max()
    touches_band = any(0 < c - b * s < EW for s in np.linspace(-h, h, 1001))
    assert (diff > 1e-6 * EW * h) == touches_band, (diff, touches_band)


def test_step_moments_random_rods_against_quadrature():
    """Random rods of every orientation and widths 0.01 and 0.1 um, with the
    band at the lower end, inside or at the upper end."""
    rng = np.random.default_rng(21)
    for e in (EW, 0.1):
        for i in range(60):
            b = rng.uniform(-1, 1) * (1e-3 if i < 10 else 1.0)
            h = rng.uniform(0.05, 1.8)
            c = abs(b) * h + rng.uniform(-2 * e, 2 * e) if i % 2 else rng.uniform(-e, e + 2 * abs(b) * h)
            got = np.array(S._step_moments(c, b, h, e))
            ref = _step_moments_quad(c, b, h, e)
            size = np.array([2 * h, h * h, 2 * h**3 / 3])
            assert np.all(np.abs(got - ref) <= 1e-14 * size), (got, ref)


def test_step_moments_converge_to_the_printed_step():
    """Tilted rod with the detachment point s0 inside, band ``e/|n_z|`` long
    inside the rod: ``int s^k (H - H_e) ds = (e/b) int_0^1 (s0 - e t/b)^k
    (1 - H(t)) dt`` with ``int t^j (1 - t^2 (3 - 2t)) dt = 1/2, 3/20, 1/15``
    for j = 0, 1, 2: the error of the printed step is O(e), exactly
    ``-e/(2b) s0^k + O(e^2)``; at e = 0 the printed moments themselves."""
    for b in (0.3, -0.3, 0.05):
        h, c = 1.2, abs(b) * 0.35
        s0 = c / b
        printed = _printed_step_moments(c, b, h)
        for e in (1e-2, 1e-3, 1e-4, 1e-5):
            q = e / abs(b)
            sg = math.copysign(1.0, b)   # s = s0 - sg q t
            want = -q * np.array([0.5, s0 / 2 - sg * q * 3 / 20,
                                  s0**2 / 2 - 2 * s0 * sg * q * 3 / 20 + q * q / 15])
            got = np.array(S._step_moments(c, b, h, e)) - printed
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * 2 * h**3)
            assert np.abs(got).max() <= q * max(abs(s0), 1.0) ** 2
    # width 0: the kernel's moments are the printed ones (H = 1 on delta > 0)
    z, n, L = 0.9, tilt(0.3), 2.4
    t, m0, m1, m2 = S._area_moments(z, n[2], L / 2, R, 0.0)
    sq = S._moments(0.5, *S._interval(R - z, n[2], L / 2)[:4])
    w = 1 - n[2] ** 2
    np.testing.assert_allclose([m0, m1, m2],
                               R**0.5 * w * np.array(sq) + math.pi * R * (1 - w)
                               * _printed_step_moments(R - z, n[2], L / 2), rtol=1e-14)


def _area_moments_quad(z, n, L, e):
    """``m_k = int s^k a(s) ds``, ``a = R^1/2 w delta^1/2 + pi R (1 - w) H_e``,
    by adaptive quadrature; the square root with the algebraic end-point
    weight where delta vanishes inside the rod."""
    h, c, b = L / 2, R - z, n[2]
    w = 1 - b * b
    if b == 0:
        lo, hi, zero = (-h, h, None) if c > 0 else (0, 0, None)
    else:
        s0 = c / b
        lo, hi = (-h, min(s0, h)) if b > 0 else (max(s0, -h), h)
        zero = None if -h >= s0 or s0 >= h else ("hi" if b > 0 else "lo")
    m = np.zeros(3)
    for k in range(3):
        if hi > lo:
            kw = dict(epsabs=1e-13 * h ** (k + 1) * max(c + abs(b) * h, 0.0) ** 0.5,
                      epsrel=1e-13, limit=200)
            if zero is None:
                sq = integrate.quad(lambda s: s**k * (c - b * s) ** 0.5, lo, hi, **kw)[0]
            else:   # delta = |b| |s - s0|
                sq = integrate.quad(lambda s: s**k * abs(b) ** 0.5, lo, hi, weight="alg",
                                    wvar=(0.0, 0.5) if zero == "hi" else (0.5, 0.0), **kw)[0]
            m[k] = R**0.5 * w * sq
        m[k] += math.pi * R * (1 - w) * (_step_moments_quad(c, b, h, e)[k] if e > 0
                                         else _printed_step_moments(c, b, h)[k])
    return m


def _friction_from_moments(m, n, eta1):
    """``Z = eta1/R int a(s) B^T P B ds`` with ``B = [I, -s [n]x]``:
    ``B^T P B = C0 + s C1 + s^2 C2``."""
    P = np.diag([1.0, 1.0, 0.0])
    N = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    C0 = np.zeros((6, 6))
    C0[:3, :3] = P
    C1 = np.zeros((6, 6))
    C1[:3, 3:] = -P @ N
    C1[3:, :3] = -N.T @ P
    C2 = np.zeros((6, 6))
    C2[3:, 3:] = N.T @ P @ N
    return eta1 / R * (m[0] * C0 + m[1] * C1 + m[2] * C2)


@pytest.mark.parametrize("width", [EW, 0.05])
def test_smoothed_friction_matrix_and_virial_against_quadrature(width):
    """Friction matrix and virial with the smoothed area equal the quadrature
    of ``a(s) B^T P B`` (relative accuracy 1e-13 requested; 1e-10 of the
    matrix scale allows the end-point square root), on rods with end
    overlaps in the band, the detachment point inside and n_z -> 0; they stay
    symmetric positive semi-definite, and differ from the printed step's."""
    rng = np.random.default_rng(22)
    m = 36
    u = rng.normal(size=(m, 3))
    u[:6, 2] *= 1e-3
    u[6:9, :2] *= 1e-3
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(0.3, 3.6, m)
    nz = np.abs(u[:, 2])
    kind = np.arange(m) % 3
    # lower end in the band (first contact); upper end in or near the band; deep
    d_low = np.where(kind == 0, rng.uniform(0, width, m), 0.0)
    d_low = np.where(kind == 1, nz * L + rng.uniform(-width, width, m), d_low)
    d_low = np.where(kind == 2, rng.uniform(width, 0.2, m), d_low)
    x = np.column_stack([rng.normal(size=(m, 2)), R - d_low + nz * L / 2])
    r = np.full(m, R)
    Z = S.friction_matrices(x, u, L, r, eta1=ETA1, adhesion_width=width)
    Z0 = S.friction_matrices(x, u, L, r, eta1=ETA1, adhesion_width=0.0)
    vel = rng.normal(size=(m, 3))
    om = rng.normal(size=(m, 3))
    W = S.substrate_friction_virial(m, x, u, L / 2, r, ETA1, vel, om, width)
    P = np.diag([1.0, 1.0, 0.0])
    differ = touching = 0
    for i in range(m):
        mk = _area_moments_quad(x[i, 2], u[i], L[i], width)
        Zr = _friction_from_moments(mk, u[i], ETA1)
        sc = np.abs(Zr).max()
        if sc == 0:   # a nearly flat rod whose both ends are off
            assert not Z[i].any() and not W[i].any()
            continue
        touching += 1
        np.testing.assert_allclose(Z[i], Zr, rtol=0, atol=1e-10 * sc)
        np.testing.assert_allclose(Z[i], Z[i].T, rtol=0, atol=1e-14 * sc)
        assert np.linalg.eigvalsh(Z[i]).min() >= -1e-12 * sc
        Wr = -ETA1 / R * np.outer(u[i], P @ (mk[1] * vel[i] + mk[2] * np.cross(om[i], u[i])))
        np.testing.assert_allclose(W[i], Wr, rtol=0,
                                   atol=1e-10 * sc * (np.abs(vel[i]).max() + np.abs(om[i]).max()))
        differ += np.abs(Z[i] - Z0[i]).max() > 1e-6 * sc
    assert touching > m - 4 and differ > m // 2


def test_friction_area_is_c1_where_the_printed_step_kinks():
    """``m0 = R Z_uu[x, x]/eta1`` is continuous with either step, but the
    printed step makes its slope jump: by ``pi R`` at the first contact of a
    vertical tip (``m0 = pi R D``) and by ``pi R n_z`` where the detachment
    point of a tilted rod reaches its upper end (the contact length
    ``delta_low/n_z`` stops growing), as the adhesion force jumps.  With the
    smoothed step the one-sided slopes agree to O(dl/e).

    Vertical: ``m0 = pi R e (t^3 - t^4/2)`` (t = D/e < 1), ``pi R (D - e/2)``
    beyond.  Tilted: the square-root term ``R^1/2 w 2/3 (d_low^3/2 -
    d_up^3/2)/n_z`` (``d_up >= 0``) has a slope that changes like
    ``d_up^1/2``; it is subtracted in closed form."""
    def m0(x, n, L, e):
        return S.friction_matrices([x], [n], [L], [R], eta1=ETA1,
                                   adhesion_width=e)[0, 0, 0] * R / ETA1
    dl = 1e-7
    nv = np.array([0.0, 0.0, 1.0])
    for D in (0.3 * EW, 0.8 * EW, 2 * EW):
        t = min(D / EW, 1.0)
        want = EW * (t**3 - t**4 / 2) if D < EW else D - EW / 2
        assert m0([0, 0, z_lower(nv, 2.0, D)], nv, 2.0, EW) == pytest.approx(
            math.pi * R * want, rel=1e-13)
    th = 0.3
    n, L = tilt(th), 2.4
    b, w = math.sin(th), math.cos(th) ** 2
    for e, jumps in ((EW, False), (0.05, False), (0.0, True)):
        # first contact of a vertical tip: D = 0 + k dl
        v = [m0([0, 0, z_lower(nv, 2.0, k * dl)], nv, 2.0, e) for k in (-2, -1, 0, 1, 2)]
        assert v[0] == v[1] == v[2] == 0.0
        kink = (v[4] - v[3]) / dl - (v[1] - v[0]) / dl
        if jumps:
            assert kink == pytest.approx(math.pi * R, rel=1e-6)
        else:
            # the slope pi R H_e(D) changes by at most pi R max|H_e'| 3 dl
            assert abs(kink) <= math.pi * R * 1.5 / e * 3 * dl
        # the upper end of the tilted rod at overlaps k dl, lower end deep
        step = []
        for k in (-2, -1, 0, 1, 2):
            d_up = k * dl
            d_low = d_up + b * L
            sq = R**0.5 * w * 2 / 3 * (d_low**1.5 - max(d_up, 0.0) ** 1.5) / b
            step.append(m0([0, 0, z_upper(n, L, d_up)], n, L, e) - sq)
        # slopes in d_up (= d(delta)), on either side of the crossing
        # continuous: the slope is at most pi R n_z
        assert abs(step[2] - step[1]) <= 1.01 * math.pi * R * b * dl
        kink = (step[4] - step[3]) / dl - (step[1] - step[0]) / dl
        if jumps:
            assert kink == pytest.approx(-math.pi * R * b, rel=1e-6)
        else:
            # the slope pi R n_z (1 - H_e(d_up)) changes by <= pi R n_z max|H_e'| 3 dl
            assert abs(kink) <= math.pi * R * b * 1.5 / e * 3 * dl


@pytest.mark.parametrize("width", [0.0, 0.01])
def test_gel_substrate(width):
    """Energy, force (FD and the printed law, or its adhesion smoothed over
    the adhesion width), virial, and the equilibrium
    delta_eq = (Sigma1 pi R_gel^1/2/(5/2 E1))^(2/3), which the smoothing
    (delta_eq > width) leaves unchanged."""
    E1, S1, Rg = 5e3, 50.0, 1.0
    z = np.array([0.95, 0.7, 0.2, 1.2, 0.996, 0.9999])
    x = np.column_stack([np.zeros(6), np.zeros(6), z])
    kw = dict(E1=E1, Sigma1=S1, adhesion_width=width)
    e, f, w, touch = S.gel_substrate(x, np.full(6, Rg), **kw)
    np.testing.assert_array_equal(touch, [True, True, True, False, True, True])
    for i in range(6):
        er, fr = gel_substrate_reference(z[i], Rg, E1, S1, width)
        assert e[i] == pytest.approx(er, rel=1e-12, abs=0)
        assert f[i, 2] == pytest.approx(fr, rel=1e-12, abs=0)
        if touch[i]:
            eps = 1e-7
            ep = S.gel_substrate(x[i:i + 1] + [0, 0, eps], [Rg], **kw)[0][0]
            em = S.gel_substrate(x[i:i + 1] - [0, 0, eps], [Rg], **kw)[0][0]
            assert f[i, 2] == pytest.approx(-(ep - em) / (2 * eps), rel=1e-6)
            assert w[i, 2, 2] == pytest.approx(-(Rg - (Rg - z[i]) / 2) * f[i, 2], rel=1e-14)
    # at first touch (delta = 1e-4 um) the printed law pulls with the full
    # Sigma1 pi R; smoothed, the pull starts from zero (continuous force)
    pull = -f[5, 2] / (S1 * math.pi * Rg)
    assert pull == pytest.approx(1.0, abs=1e-3) if width == 0 else pull < 1e-3
    d_eq = (S1 * math.pi * Rg**0.5 / (2.5 * E1)) ** (2 / 3)
    zz = np.array([[0, 0, Rg - 0.3]])
    for _ in range(300):
        zz = zz + 2e-5 * S.gel_substrate(zz, [Rg], **kw)[1]
    assert Rg - zz[0, 2] == pytest.approx(d_eq, rel=1e-10)


def test_gel_substrate_stiffness_bounds_the_onset_curvature():
    """The calculator's stiffness of the gel-substrate contact is the
    contact's (15/4) E1 R^1/2 delta^1/2 plus, inside the adhesion's onset,
    the magnitude 6 pi Sigma1 R t (1 - t)/e of its (negative) curvature, so it
    bounds |d^2E/dz^2| there, where the contact's term alone falls 17x short
    at delta = e/2; beyond the onset the two are the exact curvature."""
    p = Parameters()
    E1, S1, e, Rg = p.E1, p.Sigma1, p.adhesion_width, 1.0
    kw = dict(E1=E1, Sigma1=S1, adhesion_width=e)
    for frac in (0.2, 0.5, 0.8, 2.0, 5.4):
        d = frac * e
        x = np.array([[0.0, 0.0, Rg - d]])
        k = S.gel_substrate_stiffness(Rg - x[:, 2], np.array([Rg]), E1, S1, e)[0]
        eps = 1e-7 * e
        fz = [S.gel_substrate(x + [0, 0, s], [Rg], **kw)[1][0, 2] for s in (-eps, eps)]
        curv = -(fz[1] - fz[0]) / (2 * eps)  # d^2E/dz^2
        hertz = 3.75 * E1 * math.sqrt(Rg * d)
        t = min(frac, 1.0)
        assert k == pytest.approx(hertz + 6 * math.pi * S1 * Rg * t * (1 - t) / e, rel=1e-12)
        # FD truncation eps^2 of the third derivative over the curvature, < 1e-8
        assert curv == pytest.approx(hertz - 6 * math.pi * S1 * Rg * t * (1 - t) / e,
                                     rel=1e-6)
        assert k >= abs(curv) * (1 - 1e-6)
        if frac == 0.5:
            assert abs(curv) > 10 * hertz


def test_glass_equilibrium_overlap_inside_the_adhesion_onset():
    """Where the printed equilibrium overlap lies inside adhesion_width (a
    weak Sigma1), the adhered gel's overlap is the stable root of the
    smoothed law: no force, the energy a minimum, and glass_normal_stiffness
    its curvature; where the contact's repulsion wins at every overlap there
    is none (0). At the defaults it is the printed (5/2 E1 ...)^(2/3)."""
    from asefilm.gel import glass_equilibrium_overlap, glass_normal_stiffness
    Rg = 1.0
    p = Parameters()
    printed = (math.pi * p.Sigma1 * Rg / (2.5 * p.E1 * math.sqrt(Rg))) ** (2 / 3)
    assert glass_equilibrium_overlap(p, Rg) == pytest.approx(printed, rel=1e-14)
    weak = Parameters(Sigma1=3.5)
    d_print = (math.pi * 3.5 * Rg / (2.5 * weak.E1 * math.sqrt(Rg))) ** (2 / 3)
    assert d_print < weak.adhesion_width  # 0.0092 < 0.01 um
    d = glass_equilibrium_overlap(weak, Rg)
    assert 0 < d < weak.adhesion_width and abs(d - d_print) > 1e-4
    kw = dict(E1=weak.E1, Sigma1=weak.Sigma1, adhesion_width=weak.adhesion_width)
    x = np.array([[0.0, 0.0, Rg - d]])
    scale = math.pi * weak.Sigma1 * Rg
    assert abs(S.gel_substrate(x, [Rg], **kw)[1][0, 2]) < 1e-12 * scale
    eps = 1e-8
    fz = [S.gel_substrate(x + [0, 0, s], [Rg], **kw)[1][0, 2] for s in (-eps, eps)]
    k = glass_normal_stiffness(weak, Rg)
    assert k > 0 and k == pytest.approx(-(fz[1] - fz[0]) / (2 * eps), rel=1e-5)
    # Sigma1 = 2: printed 0.0063 um, but the smoothed pull never beats the
    # contact (the repulsion is >= 0 over the whole onset)
    none = Parameters(Sigma1=2.0)
    assert glass_equilibrium_overlap(none, Rg) == 0.0
    assert glass_normal_stiffness(none, Rg) == 0.0


def test_off_substrate_is_zero():
    e, f, t, w, touch = one([0, 0, 5.0], tilt(0.3), 2.0)
    assert not touch and e == 0 and not f.any() and not t.any() and not w.any()
    Zi = S.friction_matrices([[0, 0, 5.0]], [tilt(0.3)], [2.0], [R], eta1=ETA1)
    assert not Zi.any()


def test_bernstein_branches_agree():
    """Series and antiderivative agree where they meet (|e| = 1/2)."""
    for p in (-0.5, 0.5, 1.0, 1.5, 2.0):
        a = np.array(S._bernstein(p, 1.0, 0.5 + 1e-13))
        b = np.array(S._bernstein(p, 1.0, 0.5 - 1e-13))
        np.testing.assert_allclose(a, b, rtol=1e-12)
        # swapped end points: int t^k ((1-t)x + t y)^p with t -> 1-t
        c = np.array(S._bernstein(p, 0.3, 1.7))
        d = np.array(S._bernstein(p, 1.7, 0.3))
        np.testing.assert_allclose(c, [d[0], d[0] - d[1], d[0] - 2 * d[1] + d[2]], rtol=1e-13)


def test_error_messages():
    with pytest.raises(ValueError) as ei:
        S.cell_substrate([[0, 0, 1.0]], [[1.0, 0, 0.1]], [2.0], [R], E0=E0, Sigma0=SIG)
    assert str(ei.value) == ("directors must be unit vectors (|n| - 1 within 1e-9), "
                             f"got |n| = {np.linalg.norm([1, 0, 0.1])!r} at index 0")
    with pytest.raises(ValueError) as ei:
        S.cell_substrate([[0, 0, 1.0]], [[1.0, 0, 0]], [2.0], [R], E0=E0, Sigma0=-1)
    assert str(ei.value) == "Sigma0 = -1.0 pN/um is outside the allowed range [0, inf)"
    with pytest.raises(ValueError) as ei:
        S.cell_substrate([[0, 0, 1.0]], [[1.0, 0, 0]], [2.0, 1.0], [R], E0=E0, Sigma0=1)
    assert str(ei.value) == "lengths must have shape (1), got (2,)"
    with pytest.raises(ValueError) as ei:
        S.cell_substrate([[0, 0, 1.0]], [[1.0, 0, 0]], [2.0], [R], E0=E0, Sigma0=1,
                         adhesion_width=-0.01)
    assert str(ei.value) == "adhesion_width = -0.01 um is outside the allowed range [0, inf)"
    with pytest.raises(ValueError) as ei:
        S.friction_matrices([[0, 0, 1.0]], [[1.0, 0, 0]], [2.0], [R], eta1=ETA1,
                            adhesion_width=-0.01)
    assert str(ei.value) == "adhesion_width = -0.01 um is outside the allowed range [0, inf)"
    with pytest.raises(ParameterError) as ei:
        Parameters(adhesion_width=-0.01)
    assert str(ei.value) == ("Parameters.adhesion_width (cell-substrate adhesion width, um) "
                             "= -0.01 is outside the allowed range [0.0, inf)")
    with pytest.raises(ParameterError, match=r"^Parameters\.adhesion_width must be finite"):
        Parameters(adhesion_width=math.inf)
    with pytest.raises(ValueError) as ei:
        S.gel_substrate([[0, 0, 1.0]], [1.0], E1=0.0, Sigma1=1)
    assert str(ei.value) == "E1 = 0.0 Pa is outside the allowed range (0, inf)"


def test_parallel_variants_equal_serial():
    rng = np.random.default_rng(4)
    m = 50
    u = rng.normal(size=(m, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    h = rng.uniform(0.2, 1.8, m)
    x = np.column_stack([rng.normal(size=(m, 2)), rng.uniform(0, 2, m)])
    r = np.full(m, R)
    for k, args in ((S.cell_substrate_forces, (x, u, h, r, E0, SIG, EW, 3e4, 0.5, True)),
                    (S.cell_substrate_forces, (x, u, h, r, E0, SIG, 0.0, 0.0, 0.0, True)),
                    (S.substrate_friction_matrices, (x, u, h, r, ETA1)),
                    (S.substrate_friction_matrices, (x, u, h, r, ETA1, EW)),
                    (S.substrate_friction_virial, (x, u, h, r, ETA1, x, u, EW)),
                    (S.gel_substrate_forces, (x, r, 5e3, 50.0, 0.01, True))):
        a, b = k.serial(*args), k.parallel(*args)
        for p, q in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
            np.testing.assert_array_equal(p, q)


def test_adhesion_width_defaults_agree():
    """The wrapper's and the reference's default width are the model's."""
    import inspect
    assert S.ADHESION_WIDTH == EW == 0.01
    sig = inspect.signature(cell_substrate_reference)
    assert sig.parameters["adhesion_width"].default == EW
    sig = inspect.signature(S.friction_matrices)
    assert sig.parameters["adhesion_width"].default == EW
    assert Parameters(adhesion_width=0.0).adhesion_width == 0.0


# ---------------------------------------------------------------- hard core
EC, RC = 3e4, 0.5


def core(x, n, L, Ec=EC, Rc=RC, Sigma0=SIG, width=EW):
    e, f, t, w, touch = S.cell_substrate([x], [n], [L], [R], E0=E0, Sigma0=Sigma0,
                                         adhesion_width=width, Ec=Ec, Rc=Rc)
    return e[0], f[0], t[0], w[0], touch[0]


CORE_CASES = {
    "flat_core_in": (0.42, tilt(0.0), 2.0),
    "tilted_core_partial": (0.55, tilt(0.25), 2.4),
    "vertical_core_in": (0.35 + 1.0, tilt(math.pi / 2), 2.0),
    "oblique": (0.6, unit([1.0, 0.5, -0.3]), 3.0),
}


@pytest.mark.parametrize("name", list(CORE_CASES))
def test_hard_core_finite_differences_and_reference(name):
    """With the core (Ec, Rc) force and torque are the exact derivatives of
    the energy, and the core adds the elastic part of eq. (7) with Ec over
    the core's overlap (the printed integrals at the height shifted by the
    shell, by quadrature), its virial lever measured from the core's surface."""
    z, n, L = CORE_CASES[name]
    x = np.array([0.1, 0.2, z])
    e, f, t, w, touch = core(x, n, L)
    assert touch
    # the core overlaps the plane somewhere on the rod
    assert z - abs(n[2]) * L / 2 < RC
    scale = np.abs(f).max() + np.abs(t).max()
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        fd = -(core(x + d, n, L)[0] - core(x - d, n, L)[0]) / (2 * eps)
        assert fd == pytest.approx(f[k], abs=2e-6 * scale)
        ax = np.eye(3)[k]
        fdt = -(core(x, rot(ax, eps) @ n, L)[0] - core(x, rot(ax, -eps) @ n, L)[0]) / (2 * eps)
        assert fdt == pytest.approx(t[k], abs=2e-6 * scale)
    es, fs, ts, ws = cell_substrate_reference(x, n, L, R, E0, SIG, EW)
    xc = x + np.array([0.0, 0.0, R - RC])
    ec, fc, tc, wc = cell_substrate_reference(xc, n, L, R, EC, 0.0, 0.0)
    assert ec > 0
    sc = abs(es) + abs(ec) + np.abs(fs).max() + np.abs(fc).max()
    assert e == pytest.approx(es + ec, abs=1e-9 * sc)
    np.testing.assert_allclose(f, fs + fc, rtol=0, atol=1e-9 * sc)
    np.testing.assert_allclose(t, ts + tc, rtol=0, atol=1e-9 * sc)
    wexp = ws + wc
    wexp[2, 2] += (R - RC) * fc[2]
    np.testing.assert_allclose(w, wexp, rtol=0, atol=1e-9 * sc)


def test_hard_core_stops_a_pressed_rod_at_the_shell():
    """A flat rod under a downward load F: eq. (7) alone lets it sink by
    F/(2 E0 R L), through its shell into the glass; with the core the
    overlap solves F = 2 R L (E0 d + Ec (d - (R - Rc))), hand-computed."""
    L, F = 2.0, 500.0
    shell = R - RC

    def height(Ec):
        lo, hi = -1.0, R
        for _ in range(200):  # bisection on the upward force
            mid = 0.5 * (lo + hi)
            if core([0, 0, mid], tilt(0.0), L, Ec=Ec, Sigma0=0.0)[1][2] > F:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    d_soft = R - height(0.0)
    assert d_soft == pytest.approx(F / (2 * E0 * R * L), rel=1e-9)
    assert d_soft > shell                       # through the shell: the core would touch
    d = R - height(EC)
    assert d == pytest.approx((F / (2 * R * L) + EC * shell) / (E0 + EC), rel=1e-9)
    assert shell < d < shell + 0.01


def test_hard_core_bad_input():
    with pytest.raises(ValueError, match="Rc"):
        core([0, 0, 0.5], tilt(0.0), 2.0, Rc=R)
    with pytest.raises(ValueError, match="Ec"):
        core([0, 0, 0.5], tilt(0.0), 2.0, Ec=-1.0)


def test_calculator_evaluates_gel_substrate_on_the_spheres_that_reach_the_glass():
    """The calculator runs the gel-substrate kernel on the spheres with z <
    R_gel only; its energies, forces, stiffness and virial stresses equal the
    kernel over every sphere of a G-II box (some lifted into contact, some
    pressed, the rest above the glass), exactly."""
    from asefilm import BiofilmCalculator, scenes
    atoms = scenes.sandwiched(seed=2, gel_extent=(10.0, 10.0, 7.0))
    calc = atoms.calc
    G = calc.gel.n_particles
    rng = np.random.default_rng(0)
    atoms.positions[:G, 2] += rng.uniform(-0.05, 0.05, G)  # overlaps of either sign
    c = BiofilmCalculator(calc.params, terms=("gel_substrate",), gel=calc.gel)
    atoms.calc = c
    F = atoms.get_forces()
    E = c.get_property("energies", atoms)
    K = c.get_property("stiffness", atoms)
    W = c.get_property("stresses", atoms)
    x = np.ascontiguousarray(atoms.positions[:G])
    r = np.ascontiguousarray(atoms.arrays["radius"][:G])
    p = calc.params
    e, f, w, touch = S.gel_substrate_forces.serial(x, r, p.E1, p.Sigma1, p.adhesion_width, True)
    assert 0 < touch.sum() < G  # the test has spheres in and out of contact
    assert np.array_equal(E[:G], e) and np.array_equal(F[:G], f)
    # the stiffness also holds the gel bonds' estimate, added before the term
    gk = np.zeros(G) + (0.0 if c._gel_k is None else c._gel_k)
    assert np.array_equal(K[:G], gk + S.gel_substrate_stiffness(r - x[:, 2], r, p.E1, p.Sigma1,
                                                                p.adhesion_width))
    V = c.agent_volumes(atoms)[:G]
    from asefilm.calculator import voigt_from_tensor
    np.testing.assert_array_equal(W[:G], voigt_from_tensor(w) / V[:, None])
    assert not E[G:].any() and not F[G:].any()
