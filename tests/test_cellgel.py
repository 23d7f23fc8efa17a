"""Cell-gel contact and adhesion, eq. (3)-(6)."""
import math

import numpy as np
import pytest

from asefilm.kernels import cellgel as CG
from asefilm.kernels.neighbors import chunk_bounds
from asefilm.reference_confinement import cellgel_reference, hertz_gel_reference

E0, EC, R, RC, RG = 300.0, 3e4, 0.8, 0.5, 1.0
GAMMA = 80.0
REQ = 2 * RG * R / (R + RG)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def rot(axis, ang):
    a = unit(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


def run(xr, ur, Lr, xs, gamma=GAMMA, rr=None, rs=None, nchunks=1):
    xr, xs = np.atleast_2d(xr), np.atleast_2d(xs)
    rr = np.full(len(xr), R) if rr is None else rr
    rs = np.full(len(xs), RG) if rs is None else rs
    return CG.cell_gel(xr, np.atleast_2d(ur), np.atleast_1d(Lr), rr, xs, rs, E0=E0, Ec=EC,
                       Rc=RC, gamma_cg=gamma, nchunks=nchunks)


def energy(xr, ur, L, y):
    out = run(xr, ur, L, y)
    return out[0].sum() + out[1].sum()


L = 2.0
N0 = unit([1.0, 0.4, -0.3])
PERP = unit(np.cross(N0, [0, 0, 1.0]))
X0 = np.array([0.2, -0.1, 0.3])
DC = R - RC   # shell/core switch


def sphere_at(s, delta, side=PERP):
    """Sphere centre with overlap delta against the axis point s (|s| <= h) or
    beyond the cap (|s| > h: on the axis continuation)."""
    h = L / 2
    if abs(s) <= h:
        return X0 + s * N0 + (R + RG - delta) * side
    return X0 + math.copysign(h + R + RG - delta, s) * N0


CASES = {
    "side": sphere_at(0.3, 0.1),
    "cap_axis": sphere_at(2.0, 0.12),
    "cap_oblique": X0 + L / 2 * N0 + (R + RG - 0.1) * unit(N0 + 0.7 * PERP),
    "edge": sphere_at(-0.4, 1e-3),
    "below_switch": sphere_at(0.5, DC - 2e-4),
    "above_switch": sphere_at(0.5, DC + 2e-4),
    "core": sphere_at(0.1, DC + 0.15),
}


@pytest.mark.parametrize("name", list(CASES))
def test_finite_differences(name):
    """Forces on both agents and the rod torque are exact derivatives.

    Step 1e-6 um (rad); the switch cases sit 2e-4 um from the switch so the
    step never crosses it; truncation (eps/delta)^2 ~ 1e-6 at the edge case.
    """
    y = CASES[name]
    er, es, fr, fs, tr, wr, ws, nc = run(X0, N0, L, y)
    assert nc == 1
    eps = 1e-6
    scale = np.abs(fr).max() + np.abs(tr).max()
    for k in range(3):
        d = np.eye(3)[k] * eps
        fd_r = -(energy(X0 + d, N0, L, y) - energy(X0 - d, N0, L, y)) / (2 * eps)
        fd_s = -(energy(X0, N0, L, y + d) - energy(X0, N0, L, y - d)) / (2 * eps)
        fd_t = -(energy(X0, rot(np.eye(3)[k], eps) @ N0, L, y)
                 - energy(X0, rot(np.eye(3)[k], -eps) @ N0, L, y)) / (2 * eps)
        assert fr[0, k] == pytest.approx(fd_r, abs=2e-6 * scale)
        assert fs[0, k] == pytest.approx(fd_s, abs=2e-6 * scale)
        assert tr[0, k] == pytest.approx(fd_t, abs=2e-6 * scale)


def test_newton_third_law_and_angular_momentum():
    """Forces cancel pairwise; sum x_i x F_i + T_i over rods and spheres is 0;
    the total virial is sum over pairs (y - x) (x) F_rod."""
    rng = np.random.default_rng(11)
    nr, ns = 12, 150
    xr = rng.uniform(-3, 3, (nr, 3))
    ur = rng.normal(size=(nr, 3))
    ur /= np.linalg.norm(ur, axis=1)[:, None]
    Lr = rng.uniform(0.5, 3.6, nr)
    xs = rng.uniform(-4, 4, (ns, 3))
    rs = rng.uniform(0.8, 1.2, ns)
    er, es, fr, fs, tr, wr, ws, nc = run(xr, ur, Lr, xs, rs=rs, nchunks=3)
    assert nc > 20
    sc = np.abs(fr).max()
    np.testing.assert_allclose(fr.sum(0) + fs.sum(0), 0.0, atol=1e-12 * sc * nc)
    Ltot = np.cross(xr, fr).sum(0) + tr.sum(0) + np.cross(xs, fs).sum(0)
    np.testing.assert_allclose(Ltot, 0.0, atol=1e-12 * sc * nc * 10)
    # antisymmetric part of the rod virial is the torque about its centre
    for i in range(nr):
        A = wr[i] - wr[i].T
        np.testing.assert_allclose([A[1, 2], A[2, 0], A[0, 1]], tr[i], atol=1e-12 * sc * nc)
    assert er.sum() == pytest.approx(es.sum(), rel=1e-13)


def test_against_reference_random():
    """Kernel (cell list, threads' private buffers) equals brute force."""
    rng = np.random.default_rng(5)
    nr, ns = 20, 300
    xr = rng.uniform(-4, 4, (nr, 3))
    ur = rng.normal(size=(nr, 3))
    ur /= np.linalg.norm(ur, axis=1)[:, None]
    Lr = rng.uniform(0.3, 3.6, nr)
    rr = np.full(nr, R)
    xs = rng.uniform(-5, 5, (ns, 3))
    rs = rng.uniform(0.8, 1.2, ns)
    out = run(xr, ur, Lr, xs, rr=rr, rs=rs, nchunks=4)
    ref = cellgel_reference(xr, ur, Lr, rr, xs, rs, E0, EC, RC, GAMMA)
    assert out[7] > 30
    for a, b in zip(out[:7], ref):
        sc = np.abs(b).max()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * sc)


def test_cross_list_complete_with_skin():
    """With a skin the list holds every pair closer than r + R_gel + skin and
    nothing farther (brute force), including rods far outside the sphere cloud."""
    rng = np.random.default_rng(2)
    nr, ns = 15, 400
    xr = rng.uniform(-6, 6, (nr, 3))
    ur = rng.normal(size=(nr, 3))
    ur /= np.linalg.norm(ur, axis=1)[:, None]
    hr = rng.uniform(0.2, 4.0, nr)
    rr = np.full(nr, R)
    xs = rng.uniform(-4, 4, (ns, 3))
    rs = np.full(ns, RG)
    skin = 0.4
    off, nbr = CG.build_cross_list(nr, xr, ur, hr, rr, xs, rs, skin)
    for i in range(nr):
        s = np.clip((xs - xr[i]) @ ur[i], -hr[i], hr[i])
        d = np.linalg.norm(xr[i] + s[:, None] * ur[i] - xs, axis=1)
        want = set(np.nonzero(d < R + RG + skin)[0])
        assert set(nbr[off[i]:off[i + 1]]) == want
    assert off[-1] > 0
    e = CG.build_cross_list(0, xr[:0], ur[:0], hr[:0], rr[:0], xs, rs, skin)
    assert len(e[0]) == 1 and len(e[1]) == 0


def test_cap_contact_is_hertz_eq3():
    """A sphere pressed on a rod cap along the axis gets eq. (3) (here without
    adhesion), in the shell and in the core, directed along the axis."""
    for delta in (0.05, 0.2, DC + 0.1):
        y = sphere_at(2.0, delta)
        er, es, fr, fs, tr, wr, ws, nc = run(X0, N0, L, y, gamma=0.0)
        if delta < DC:
            f3 = 2.5 * E0 * REQ**0.5 * delta**1.5
        else:
            f3 = 2.5 * (E0 * REQ**0.5 * DC**1.5 + EC * REQ**0.5 * (delta - DC) ** 1.5)
        np.testing.assert_allclose(fs[0], f3 * N0, rtol=1e-12)
        np.testing.assert_allclose(fr[0], -f3 * N0, rtol=1e-12)
        np.testing.assert_allclose(tr[0], 0.0, atol=1e-12 * f3)


def test_adhesion_eq4_and_equilibrium():
    """Adhesion force is pi a^2 gamma with a^2 = delta R_eq; the pair is at rest
    where 5/2 E0 R_eq^1/2 delta^3/2 = pi gamma R_eq delta, i.e.
    delta_eq = (pi gamma R_eq^1/2/(5/2 E0))^2, and an overdamped relaxation
    of the sphere reaches it."""
    d = 0.07
    y = sphere_at(0.2, d)
    f_with = run(X0, N0, L, y)[3][0] @ PERP
    f_without = run(X0, N0, L, y, gamma=0.0)[3][0] @ PERP
    assert f_with - f_without == pytest.approx(-math.pi * d * REQ * GAMMA, rel=1e-13)
    d_eq = (math.pi * GAMMA * REQ**0.5 / (2.5 * E0)) ** 2
    assert d_eq < DC
    y = sphere_at(0.2, 0.01)
    # linear rate at rest 0.5 pi gamma R_eq * dt = 0.11 per step: 400 steps
    # converge to e^-44
    for _ in range(400):
        y = y + 1e-3 * run(X0, N0, L, y)[3][0]
    dist = np.linalg.norm(X0 + 0.2 * N0 - y)
    assert R + RG - dist == pytest.approx(d_eq, rel=1e-10)
    # the reference law agrees on energy and force at a few overlaps
    for dd in (0.01, d_eq, DC + 0.05):
        y = sphere_at(-0.3, dd)
        er, es, fr, fs, *_ = run(X0, N0, L, y)
        ue, fe = hertz_gel_reference(dd, E0, EC, R, RC, RG, GAMMA)
        assert er[0] + es[0] == pytest.approx(ue, rel=1e-12)
        assert fs[0] @ PERP == pytest.approx(fe, rel=1e-10)


def test_sphere_centre_on_axis_no_nan():
    """d = 0: every output finite, the force along the fallback normal
    (perpendicular to the axis) and cancelling between the two agents."""
    y = X0 + 0.3 * N0
    er, es, fr, fs, tr, wr, ws, nc = run(X0, N0, L, y)
    assert nc == 1
    for a in (er, es, fr, fs, tr, wr, ws):
        assert np.all(np.isfinite(a))
    assert np.linalg.norm(fr[0]) > 0
    assert abs(fr[0] @ N0) < 1e-12 * np.linalg.norm(fr[0])
    np.testing.assert_allclose(fr[0] + fs[0], 0.0, atol=1e-12)


def test_error_messages():
    with pytest.raises(ValueError) as ei:
        CG.cell_gel([[0, 0, 0]], [[1.0, 0, 0]], [2.0], [0.8], [[0, 0, 1.0]], [1.0],
                    E0=E0, Ec=EC, Rc=0.9, gamma_cg=1.0)
    assert str(ei.value) == ("Rc = 0.9 um is outside the allowed range (0, 0.8) "
                             "(0 < Rc < rod radius)")
    with pytest.raises(ValueError) as ei:
        CG.cell_gel([[0, 0, 0]], [[1.0, 0, 0]], [2.0], [0.8], [[0, 0, 1.0]], [1.0],
                    E0=E0, Ec=EC, Rc=0.5, gamma_cg=-2)
    assert str(ei.value) == "gamma_cg = -2.0 pN/um is outside the allowed range [0, inf)"
    with pytest.raises(ValueError) as ei:
        CG.cell_gel([[0, 0, 0]], [[1.0, 0, 0]], [2.0], [0.8], [[0, 0, 1.0]], [1.0, 2.0],
                    E0=E0, Ec=EC, Rc=0.5, gamma_cg=1)
    assert str(ei.value) == "gel_radii must have shape (1), got (2,)"


def test_parallel_variant_equals_serial():
    """The prange variant (used from PARALLEL_MIN agents on) gives the serial
    result; sphere sums differ only by the order of the chunk buffers."""
    rng = np.random.default_rng(9)
    nr, ns = 30, 300
    xr = rng.uniform(-4, 4, (nr, 3))
    ur = rng.normal(size=(nr, 3))
    ur /= np.linalg.norm(ur, axis=1)[:, None]
    hr = rng.uniform(0.2, 1.8, nr)
    rr = np.full(nr, R)
    xs = rng.uniform(-5, 5, (ns, 3))
    rs = np.full(ns, RG)
    o1 = CG.build_cross_list.serial(xr, ur, hr, rr, xs, rs, 0.3)
    o2 = CG.build_cross_list.parallel(xr, ur, hr, rr, xs, rs, 0.3)
    np.testing.assert_array_equal(o1[0], o2[0])
    np.testing.assert_array_equal(o1[1], o2[1])
    b = chunk_bounds(o1[0], 3)
    args = (xr, ur, hr, rr, xs, rs, E0, EC, RC, GAMMA, o1[0], o1[1], b, True)
    for a, c in zip(CG.cellgel_forces.serial(*args), CG.cellgel_forces.parallel(*args)):
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-12 * (np.abs(a).max() + 1))
