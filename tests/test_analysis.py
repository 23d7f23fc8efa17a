"""Physics and contracts of the asefilm.analysis classes on synthetic frames."""
import re

import numpy as np
import pytest

from asefilm.analysis import (BipolarOrder, BoundaryLayer, CylindricalBins, Density,
                              Kymograph, Morphology, NematicOrder, RotationSpeed,
                              StressState, lagged_correlation, universe_from_frames)
from asefilm.analysis import _core


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def frame(x, n, **kw):
    d = dict(position=np.asarray(x, float), director=np.asarray(n, float),
             length=kw.pop("length", np.full(len(x), 2.0)))
    d.update(kw)
    return d


# ----------------------------------------------------------------------------
# nematic order against freud
@pytest.mark.parametrize("kappa", [0.0, 2.0, None])
def test_global_nematic_matches_freud(kappa):
    freud = pytest.importorskip("freud")
    rng = np.random.default_rng(11)
    n_cells = 400
    if kappa is None:  # fully aligned
        n = np.tile(unit(np.array([0.3, -0.2, 0.9])), (n_cells, 1))
    else:  # partly aligned about a random axis: n = unit(axis * kappa + noise)
        axis = unit(rng.normal(size=3))
        n = unit(kappa * axis + rng.normal(size=(n_cells, 3)))
        n *= rng.choice([-1.0, 1.0], size=(n_cells, 1))  # head-tail symmetry
    u = universe_from_frames([frame(rng.normal(size=(n_cells, 3)), n)])
    res = NematicOrder(u, bins=False).run().results
    ref = freud.order.Nematic()
    ref.compute(n.astype(np.float32))
    # freud works in float32: agreement to a few float32 epsilons
    assert res.S[0] == pytest.approx(ref.order, abs=1e-5)
    assert abs(res.director[0] @ np.asarray(ref.director, float)) == pytest.approx(1.0, abs=1e-5)


def test_q_tensor_is_traceless_and_head_tail_symmetric():
    rng = np.random.default_rng(3)
    n = unit(rng.normal(size=(20, 3)))
    q = _core.q_tensor(n)
    np.testing.assert_allclose(np.trace(q, axis1=1, axis2=2), 0.0, atol=1e-15)
    np.testing.assert_array_equal(q, _core.q_tensor(-n))
    s, d = _core.nematic_from_q(q)
    np.testing.assert_allclose(s, 1.0, atol=1e-14)
    np.testing.assert_allclose(np.abs(np.sum(d * n, axis=1)), 1.0, atol=1e-14)


# ----------------------------------------------------------------------------
# cylindrical bins and the azimuthal projection
def test_binning_counts_and_means_match_brute_force():
    rng = np.random.default_rng(5)
    n_cells = 300
    x = rng.uniform(-6, 6, size=(n_cells, 3))
    n = unit(rng.normal(size=(n_cells, 3)))
    sig = rng.normal(size=(n_cells, 3, 3))
    centre = np.array([0.3, -0.2, 0.1])
    bins = CylindricalBins(dr=1.0, dz=2.0, r_max=6.0, z_range=(-4.0, 6.0), centre=centre)
    u = universe_from_frames([frame(x, n, stress=sig)])
    res = StressState(u, bins=bins).run().results
    xs = u.trajectory.ts.positions.astype(float)  # what the analysis sees (float32 file)
    count = np.zeros((6, 5), int)
    psum = np.zeros((6, 5))
    outside = 0
    for k in range(n_cells):
        d = xs[k] - centre
        r = np.hypot(d[0], d[1])
        ir, iz = int(r // 1.0), int((d[2] + 4.0) // 2.0)
        if 0 <= ir < 6 and 0 <= iz < 5:
            count[ir, iz] += 1
            psum[ir, iz] += -np.trace(sig[k]) / 3
        else:
            outside += 1
    np.testing.assert_array_equal(res.binned.count[0], count)
    assert res.n_outside[0] == outside
    ref = np.where(count > 0, psum / np.maximum(count, 1), np.nan)
    np.testing.assert_allclose(res.binned.pressure[0], ref, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(res.binned_mean.pressure, ref, rtol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(res.r_edges, np.arange(7.0))
    np.testing.assert_array_equal(res.z_edges, [-4.0, -2.0, 0.0, 2.0, 4.0, 6.0])


def axisymmetric_frame(rng, angles):
    """Cells at radius/height in bins, director (cos b e_r + sin b e_z) with b
    a function of the (r, z) bin: an axisymmetric director field."""
    ir = rng.integers(0, 4, size=len(angles))
    iz = rng.integers(0, 3, size=len(angles))
    r = ir + rng.uniform(0.1, 0.9, size=len(angles))
    z = iz + rng.uniform(0.1, 0.9, size=len(angles))
    beta = 0.4 * ir - 0.7 * iz
    er = np.stack([np.cos(angles), np.sin(angles), 0 * angles], 1)
    ez = np.array([0.0, 0.0, 1.0])
    x = r[:, None] * er + z[:, None] * ez
    n = np.cos(beta)[:, None] * er + np.sin(beta)[:, None] * ez
    return x, n, ir, iz, beta


@pytest.mark.parametrize("projection", ["bin", "cell"])
def test_azimuthal_projection_of_axisymmetric_field_is_the_field(projection):
    rng = np.random.default_rng(8)
    m = 400
    if projection == "bin":  # the bin projection is exact at the bins' centre angles
        angles = (rng.integers(0, 8, size=m) + 0.5) * np.pi / 4
    else:
        angles = rng.uniform(0, 2 * np.pi, size=m)
    x, n, ir, iz, beta = axisymmetric_frame(rng, angles)
    bins = CylindricalBins(r_max=4.0, z_range=(0.0, 3.0), centre=np.zeros(3))
    u = universe_from_frames([frame(x, n)])
    res = NematicOrder(u, bins=bins, projection=projection).run().results
    for i in range(4):
        for k in range(3):
            sel = (ir == i) & (iz == k)
            if not sel.any():
                assert np.isnan(res.binned.S[0, i, k])
                continue
            b = beta[sel][0]
            nc = np.array([np.cos(b), 0.0, np.sin(b)])  # (e_r, e_theta, e_z)
            # positions pass through float32: the angles are exact to ~1e-7
            np.testing.assert_allclose(res.binned.Q[0, i, k], 1.5 * np.outer(nc, nc)
                                       - 0.5 * np.eye(3), atol=2e-6)
            assert res.binned.S[0, i, k] == pytest.approx(1.0, abs=2e-6)
            assert abs(res.binned.director[0, i, k] @ nc) == pytest.approx(1.0, abs=2e-6)


def test_bin_projection_smears_a_field_that_turns_within_a_bin():
    # n = e_r at random angles: the bin projection averages over a pi/4
    # wedge, <cos^2> = 1/2 + sin(pi/4)/(pi/2), while the cell projection is exact
    rng = np.random.default_rng(9)
    th = rng.uniform(0, 2 * np.pi, 20000)
    x = np.stack([2.5 * np.cos(th), 2.5 * np.sin(th), 0.5 + 0 * th], 1)
    n = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    u = universe_from_frames([frame(x, n)])
    bins = CylindricalBins(r_max=3.0, z_range=(0.0, 1.0), centre=np.zeros(3))
    q_bin = NematicOrder(u, bins=bins, projection="bin").run().results.binned.Q[0, 2, 0]
    q_cell = NematicOrder(u, bins=bins, projection="cell").run().results.binned.Q[0, 2, 0]
    assert q_cell[0, 0] == pytest.approx(1.0, abs=1e-5)
    cos2 = 0.5 + np.sin(np.pi / 4) / (np.pi / 2)
    # uniform angles within each wedge: sampling error ~ 0.1 / sqrt(20000)
    assert q_bin[0, 0] == pytest.approx(1.5 * cos2 - 0.5, abs=3e-3)


# ----------------------------------------------------------------------------
# stress states
def stress_universe(sigmas, directors):
    m = len(sigmas)
    return universe_from_frames([frame(np.zeros((m, 3)), directors, stress=np.asarray(sigmas))])


def test_uniaxial_biaxial_isotropic_stress_states():
    rng = np.random.default_rng(21)
    rot = random_rotation(rng)
    s = 250.0
    e = rot.T  # rows: rotated unit axes
    uni_c = -s * np.outer(e[0], e[0])          # uniaxial compression along e0
    uni_t = s * np.outer(e[1], e[1])           # uniaxial tension along e1
    tri = rot @ np.diag([-1.0, -2.0, -4.0]) @ rot.T * s   # triaxial compression
    iso = -s * np.eye(3)
    skew = np.array([[0, 1.0, 2], [-1, 0, 3], [-2, -3, 0]]) * 40.0  # removed by symmetrising
    sig = np.array([uni_c, uni_t, tri + skew, iso])
    nc = np.array([e[0], e[1], e[0], e[2]])
    r = StressState(stress_universe(sig, nc)).run().results
    p = r.pressure[0]
    np.testing.assert_allclose(p, [s / 3, -s / 3, 7 * s / 3, s], rtol=1e-13)
    # uniaxial: tau eigenvalues (1, 1, -2) s/3 -> tau_eq = 2 s/3, von Mises = s;
    # triaxial: tau eigenvalues (4, 1, -5) s/3 -> tau_eq = s sqrt(2/3 * 42/9)
    np.testing.assert_allclose(r.tau_eq[0], [2 * s / 3, 2 * s / 3,
                                             s * np.sqrt(2 / 3 * 42 / 9), 0.0],
                               rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(r.von_mises[0], 1.5 * r.tau_eq[0], rtol=1e-13)
    np.testing.assert_allclose(r.von_mises[0, :2], s, rtol=1e-13)
    np.testing.assert_allclose(r.principal[0, 0], [0.0, 0.0, -s], atol=1e-12)
    np.testing.assert_allclose(r.principal[0, 1], [s, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.principal[0, 2], [-s, -2 * s, -4 * s], rtol=1e-13)
    np.testing.assert_allclose(r.principal[0, 3], [-s, -s, -s], rtol=1e-13)
    # the first principal direction: e1 for tension along e1, e0 for the triaxial state
    assert abs(r.n1[0, 1] @ e[1]) == pytest.approx(1.0, abs=1e-13)
    assert abs(r.n1[0, 2] @ e[0]) == pytest.approx(1.0, abs=1e-13)
    np.testing.assert_allclose(r.alpha[0, 1:3], 1.0, atol=1e-13)
    # alpha_sigma: uniaxial compression sigma1 = sigma2 -> 0; tension -> 1;
    # (-1 + 2)/(-1 + 4) = 1/3; isotropic -> NaN
    np.testing.assert_allclose(r.alpha_sigma[0, :3], [0.0, 1.0, 1 / 3], atol=1e-13)
    assert np.isnan(r.alpha_sigma[0, 3])
    assert r.mean_alpha_sigma[0] == pytest.approx(4 / 9, abs=1e-13)
    np.testing.assert_allclose(r.deviatoric[0, 3], 0.0, atol=1e-12)


def test_tau_eq_is_the_paper_formula():
    rng = np.random.default_rng(2)
    sig = _core.symmetrise(rng.normal(size=(50, 3, 3)))
    p = -np.trace(sig, axis1=1, axis2=2) / 3
    tau = sig + p[:, None, None] * np.eye(3)
    ref = np.sqrt(2 * np.einsum("nij,nij->n", tau, tau) / 3)
    np.testing.assert_allclose(_core.tau_eq(sig), ref, rtol=1e-14)
    w, v = _core.principal(sig)
    assert np.all(w[:, 0] >= w[:, 1]) and np.all(w[:, 1] >= w[:, 2])
    np.testing.assert_allclose(np.einsum("nij,njk->nik", sig, v), v * w[:, None, :], atol=1e-12)


# ----------------------------------------------------------------------------
# bipolar order
def spheroid_surface(rng, m, a, c):
    """Points on the spheroid (x^2 + y^2)/a^2 + z^2/c^2 = 1, the unit meridian
    tangent and a random unit tangent at each."""
    s = unit(rng.normal(size=(m, 3)))
    x = s * np.array([a, a, c])
    t, p = np.arccos(s[:, 2]), np.arctan2(s[:, 1], s[:, 0])
    mer = unit(np.stack([a * np.cos(t) * np.cos(p), a * np.cos(t) * np.sin(p),
                         -c * np.sin(t)], 1))
    normal = unit(x / np.array([a * a, a * a, c * c]))
    az = np.cross(normal, mer)
    phi = rng.uniform(0, 2 * np.pi, m)
    rnd = np.cos(phi)[:, None] * mer + np.sin(phi)[:, None] * az
    return x, mer, rnd


def test_meridian_rods_give_bipolar_order_one():
    rng = np.random.default_rng(4)
    x, mer, _ = spheroid_surface(rng, 8000, 12.0, 7.0)
    tiny = np.full(len(x), 1e-3)
    u = universe_from_frames([frame(x, mer, length=tiny, radius=tiny)])
    r = BipolarOrder(u, smoothing=1.0).run().results
    assert r.n_outer[0] > 0.85 * len(x)
    # hull of 8000 surface points, normals smoothed over 1 um: the normal
    # error is ~0.3 degrees (max ~2), which costs ~1e-3 in S_b
    assert r.S_b[0] == pytest.approx(1.0, abs=5e-3)
    assert r.S_b_abs[0] == pytest.approx(1.0, abs=5e-3)


def test_random_tangent_rods_give_the_baselines():
    rng = np.random.default_rng(6)
    m = 8000
    x, _, rnd = spheroid_surface(rng, m, 12.0, 7.0)
    tiny = np.full(m, 1e-3)
    u = universe_from_frames([frame(x, rnd, length=tiny, radius=tiny)])
    r = BipolarOrder(u, smoothing=1.0).run().results
    n = r.n_outer[0]
    # standard errors: squared form 1.5 sqrt(1/8) / sqrt(n); abs form
    # 1.5 sqrt(1/2 - 4/pi^2) / sqrt(n); 4 of them
    assert r.S_b_squared[0] == pytest.approx(0.25, abs=4 * 1.5 * np.sqrt(1 / 8 / n))
    assert r.S_b_abs[0] == pytest.approx(3 / np.pi - 0.5,
                                         abs=4 * 1.5 * np.sqrt((0.5 - 4 / np.pi**2) / n))
    assert r.S_b[0] == r.S_b_squared[0]
    assert BipolarOrder(u, formula="abs", smoothing=1.0).run().results.S_b[0] == r.S_b_abs[0]


def test_bipolar_layers_select_the_outer_cells():
    rng = np.random.default_rng(7)
    x, mer, rnd = spheroid_surface(rng, 4000, 12.0, 7.0)
    inner = 0.2 * x  # deep cells, below three layers of 1.6 um (depth >= 0.8 * 7 um)
    pos = np.concatenate([x, inner])
    n = np.concatenate([mer, rnd])
    u = universe_from_frames([frame(pos, n, length=np.full(len(pos), 1e-3),
                                    radius=np.full(len(pos), 0.8))])
    r = BipolarOrder(u, smoothing=1.0).run().results
    assert np.all(r.depth[0, 4000:] > 3 * 1.6)
    assert np.all(r.depth[0, :4000] < 0.8)  # end caps of tangent rods poke out by <= R
    assert 0.85 * 4000 < r.n_outer[0] <= 4000
    assert r.S_b[0] == pytest.approx(1.0, abs=5e-3)


def test_boundary_layer_thickness():
    # uniform solid spheroid; cells within 1.0 um (long axis) of the surface
    # along meridians (S_b = 1), the inner ones along the azimuth (S_b = -1/2).
    # The running mean over the outer shell of depth d exceeds 0.4 while the
    # azimuthal volume is below 2/3 of the meridional one: with a = 10,
    # d* = 10 (1 - (0.9^3 - (2/3)(1 - 0.9^3))^(1/3)) = 1.81 um
    rng = np.random.default_rng(12)
    a, c = 10.0, 6.0
    s = unit(rng.normal(size=(60000, 3))) * rng.uniform(0, 1, (60000, 1)) ** (1 / 3)
    x = s * np.array([a, a, c])
    rho = np.linalg.norm(s, axis=1)
    t, p = np.arccos(s[:, 2] / rho), np.arctan2(s[:, 1], s[:, 0])
    mer = unit(np.stack([a * np.cos(t) * np.cos(p), a * np.cos(t) * np.sin(p),
                         -c * np.sin(t)], 1))
    az = np.stack([-np.sin(p), np.cos(p), 0 * p], 1)
    n = np.where((a * (1 - rho) < 1.0)[:, None], mer, az)
    u = universe_from_frames([frame(x, n)])
    r = BoundaryLayer(u, dL=0.2).run().results
    np.testing.assert_allclose(r.profile[0, :5], 1.0, atol=1e-2)
    # the fitted semi-axis carries a sampling error of ~0.3 %: one dL step
    assert r.thickness[0] == pytest.approx(1.8, abs=0.2 + 1e-9)
    np.testing.assert_allclose(r.semi_axes[0], [a, a, c], rtol=1e-2)
    # shell by shell the edge itself: 1.0 um, the shells beyond it at -1/2
    assert r.shell_thickness[0] == pytest.approx(1.0, abs=0.2 + 1e-9)
    np.testing.assert_allclose(r.shell_profile[0, :4], 1.0, atol=1e-2)
    np.testing.assert_allclose(r.shell_profile[0, 7:20], -0.5, atol=1e-2)


# ----------------------------------------------------------------------------
# rotation, density, kymograph, morphology
def rotating_frames(omega, dt, n_frames, m, rng):
    phi0 = rng.uniform(0, np.pi, m)
    x = rng.normal(size=(m, 3)) * 3
    frames = []
    for k in range(n_frames):
        phi = phi0 + omega * dt * k
        n = np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1)
        rot = np.array([[np.cos(omega * dt * k), -np.sin(omega * dt * k), 0],
                        [np.sin(omega * dt * k), np.cos(omega * dt * k), 0], [0, 0, 1]])
        frames.append(frame(x @ rot.T, n, time=k * dt,
                            angular_velocity=np.tile([0.0, 0.0, omega], (m, 1))))
    return frames


def test_rigid_rotation_gives_the_rotation_speed():
    rng = np.random.default_rng(13)
    omega, dt = 0.02, 30.0  # 0.6 rad per frame
    u = universe_from_frames(rotating_frames(omega, dt, 4, 50, rng))
    w_omega = RotationSpeed(u, source="angular_velocity").run().results
    w_dir = RotationSpeed(u, source="director").run().results
    np.testing.assert_allclose(w_omega.rotation_speed, omega, rtol=1e-14)
    assert np.all(np.isnan(w_dir.rotation_speed[0]))
    # arccos near cos = 0.825: relative round-off ~1e-15 / sin(0.6)
    np.testing.assert_allclose(w_dir.rotation_speed[1:], omega, rtol=1e-12)
    np.testing.assert_allclose(w_dir.mean_rotation_speed[1:], omega, rtol=1e-12)
    # spin about the rod axis does not turn it
    f = frame(np.zeros((1, 3)), [[1.0, 0, 0]], angular_velocity=np.array([[3.0, 0, 0]]))
    r = RotationSpeed(universe_from_frames([f])).run().results
    assert r.rotation_speed[0, 0] == 0.0


def test_director_rotation_skips_divided_slots():
    f0 = frame(np.zeros((2, 3)), [[1.0, 0, 0], [1.0, 0, 0]], time=0.0, id=np.array([0, 1]))
    f1 = frame(np.zeros((3, 3)), [[0, 1.0, 0], [0, 1.0, 0], [1.0, 0, 0]], time=2.0,
               id=np.array([0, 2, 3]))
    r = RotationSpeed(universe_from_frames([f0, f1]), source="director").run().results
    assert r.rotation_speed[1, 0] == pytest.approx(np.pi / 4)
    assert np.all(np.isnan(r.rotation_speed[1, 1:]))


def test_density_volume_fraction_matches_brute_force():
    rng = np.random.default_rng(14)
    m = 500
    x = rng.uniform(-4, 4, (m, 3))
    rad = rng.uniform(0.5, 0.9, m)
    length = rng.uniform(0.5, 3.0, m)
    u = universe_from_frames([frame(x, unit(rng.normal(size=(m, 3))), length=length,
                                    radius=rad)])
    bins = CylindricalBins(dr=2.0, dz=2.0, r_max=6.0, z_range=(-4.0, 4.0), centre=np.zeros(3))
    r = Density(u, bins=bins).run().results
    xs = u.trajectory.ts.positions.astype(float)
    vol = np.pi * rad**2 * (4 * rad / 3 + length)
    ref = np.zeros((3, 4))
    for k in range(m):
        ir, iz = int(np.hypot(*xs[k, :2]) // 2.0), int((xs[k, 2] + 4) // 2.0)
        if ir < 3 and 0 <= iz < 4:
            ref[ir, iz] += vol[k]
    re = np.array([0, 2.0, 4, 6])
    ref /= (np.pi * (re[1:] ** 2 - re[:-1] ** 2))[:, None] * 2.0
    np.testing.assert_allclose(r.binned.volume_fraction[0], ref, rtol=1e-12)
    np.testing.assert_allclose(r.volume[0], vol, rtol=1e-14)
    assert r.total_volume[0] == pytest.approx(vol.sum(), rel=1e-14)


def _minus_third_trace(cells):
    return -np.trace(cells["stress"], axis1=1, axis2=2) / 3


def test_kymograph_against_brute_force():
    rng = np.random.default_rng(15)
    m = 3000
    s = unit(rng.normal(size=(m, 3))) * rng.uniform(0, 1, (m, 1)) ** (1 / 3)
    x = s * np.array([9.0, 6.0, 4.0]) + np.array([1.0, 2.0, 3.0])
    sig = -np.eye(3) * rng.uniform(10, 20, (m, 1, 1))
    u = universe_from_frames([frame(x, unit(rng.normal(size=(m, 3))), stress=sig)])
    k = Kymograph(u, quantity="pressure", dr=1.0, r_max=12.0).run().results
    xs = u.trajectory.ts.positions.astype(float)
    c = xs.mean(0)
    w, v = np.linalg.eigh(np.cov((xs - c).T, bias=True))
    ax = np.sqrt(5 * w)
    rr = ax.max() * np.sqrt((((xs - c) @ v / ax) ** 2).sum(1))
    p = -np.trace(sig, axis1=1, axis2=2) / 3
    ref = np.array([p[(rr >= i) & (rr < i + 1)].mean() if np.any((rr >= i) & (rr < i + 1))
                    else np.nan for i in range(12)])
    np.testing.assert_allclose(k.kymograph[0], ref, rtol=1e-10, equal_nan=True)
    np.testing.assert_allclose(k.semi_axes[0], [9.0, 6.0, 4.0], rtol=0.03)  # sampling
    # any per-cell quantity as a function of the frame's cells
    fun = Kymograph(u, quantity=_minus_third_trace, dr=1.0, r_max=12.0).run().results
    np.testing.assert_allclose(fun.kymograph[0], ref, rtol=1e-10, equal_nan=True)
    cnt = Kymograph(u, quantity="count", dr=1.0, r_max=12.0).run().results
    assert cnt.kymograph[0].sum() + cnt.n_outside[0] == m
    # a uniform solid ellipsoid of point-like cells: volume fraction is the
    # same in every shell (Poisson error of the shell counts)
    vf = Kymograph(u, quantity="volume_fraction", dr=3.0, r_max=9.0).run().results
    vol = m * np.pi * 0.8**2 * (4 * 0.8 / 3 + 2.0) / (4 / 3 * np.pi * 9 * 6 * 4)
    np.testing.assert_allclose(vf.kymograph[0, 1:], vol, rtol=0.15)


def test_morphology_ellipsoid_and_contact_angle():
    rng = np.random.default_rng(16)
    m = 20000
    s = unit(rng.normal(size=(m, 3))) * rng.uniform(0, 1, (m, 1)) ** (1 / 3)
    x = s * np.array([8.0, 5.0, 3.0])
    r = Morphology(universe_from_frames([frame(x, unit(rng.normal(size=(m, 3))))])).run()
    # semi-axes from 20000 uniform points: ~1 % sampling error
    np.testing.assert_allclose(r.results.semi_axes[0], [8.0, 5.0, 3.0], rtol=0.02)
    assert r.results.aspect_ratio[0] == pytest.approx(8 / 3, rel=0.03)
    # spherical cap of contact angle 60 deg: sphere radius Rs, centre below z=0
    theta = np.radians(60.0)
    rs = 10.0
    zc = -rs * np.cos(theta)
    pts = unit(rng.normal(size=(40000, 3))) * rs + np.array([0, 0, zc])
    cap = pts[pts[:, 2] > 0]
    tiny = np.full(len(cap), 1e-4)
    f = frame(cap, np.tile([1.0, 0, 0], (len(cap), 1)), length=tiny, radius=tiny)
    g = Morphology(universe_from_frames([f]), substrate=True, base_band=0.05).run().results
    assert g.height[0] == pytest.approx(rs * (1 - np.cos(theta)), rel=1e-3)
    assert g.base_radius[0] == pytest.approx(rs * np.sin(theta), rel=2e-3)
    assert g.contact_angle[0] == pytest.approx(60.0, abs=0.3)


# ----------------------------------------------------------------------------
# lagged correlation
def test_lagged_correlation_finds_the_shift_and_its_sign():
    rng = np.random.default_rng(17)
    x = np.cumsum(rng.normal(size=120))
    y = np.empty_like(x)
    y[3:] = x[:-3]  # y follows x by 3 samples
    y[:3] = rng.normal(size=3)
    res = lagged_correlation(x, y, 10)
    assert res.best_lag == 3
    assert res.best_correlation == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(res.lags, np.arange(-10, 11))
    back = lagged_correlation(y, x, 10, dt=60.0)
    assert back.best_lag == -180.0
    assert back.best_correlation == pytest.approx(1.0, abs=1e-12)


def test_lagged_correlation_errors():
    with pytest.raises(ValueError, match=r"^x and y must have the same length, got 5 and 4$"):
        lagged_correlation(np.ones(5), np.ones(4), 1)
    with pytest.raises(ValueError, match=r"^max_lag=4 must be an integer in \[0, 2\] for "
                                         r"series of length 5$"):
        lagged_correlation(np.arange(5.0), np.arange(5.0), 4)
    with pytest.raises(ValueError, match=r"^y has non-finite values at indices \[1\]$"):
        lagged_correlation(np.arange(5.0), [0, np.nan, 1, 2, 3], 1)


# ----------------------------------------------------------------------------
# contracts and errors
def small_universe(stress=True):
    rng = np.random.default_rng(18)
    frames = []
    for t in range(4):
        m = 30 + 10 * t
        d = dict(time=100.0 * t, position=rng.normal(size=(m, 3)) * 4,
                 director=unit(rng.normal(size=(m, 3))), length=np.full(m, 1.5),
                 angular_velocity=rng.normal(size=(m, 3)) * 1e-3)
        if stress:
            d["stress"] = rng.normal(size=(m, 3, 3)) * 100
        frames.append(d)
    return universe_from_frames(frames)


def test_errors_are_clear():
    u = small_universe(stress=False)
    with pytest.raises(ValueError, match=r"^universe_or_atomgroup selects no atoms: give a "
                                         r"Universe or a non-empty AtomGroup$"):
        NematicOrder(u.atoms[[]])
    with pytest.raises(TypeError, match=r"^universe_or_atomgroup must be an MDAnalysis "
                                        r"Universe \(from asefilm.analysis.open_trajectory\) "
                                        r"or AtomGroup, got ndarray$"):
        StressState(np.zeros(3))
    with pytest.raises(ValueError, match=r"^StressState needs per-frame 'stress' data, which "
                                         r"this trajectory does not have \(ts.data keys: "):
        StressState(u)
    with pytest.raises(ValueError, match=r"^bins: r_max=5.5 um is not a positive whole number "
                                         r"of dr=1.0 um bins$"):
        CylindricalBins(r_max=5.5)
    with pytest.raises(ValueError, match=r"^bins: z_range=\(0.0, 2.5\) um does not span a "
                                         r"positive whole number of dz=1.0 um bins$"):
        CylindricalBins(z_range=(0, 2.5))
    with pytest.raises(ValueError, match=r"^bins: dtheta=1.0 rad does not divide 2 pi into a "
                                         r"whole number of bins$"):
        CylindricalBins(dtheta=1.0)
    with pytest.raises(ValueError, match=r"^bins: dr=-1.0 must be a positive finite number$"):
        CylindricalBins(dr=-1.0)
    with pytest.raises(TypeError, match=r"^bins must be a CylindricalBins or None, got dict$"):
        StressState(small_universe(), bins={"dr": 1.0})
    with pytest.raises(ValueError, match=r"^formula='cube' must be one of "
                                         r"\('squared', 'abs'\)$"):
        BipolarOrder(u, formula="cube")
    with pytest.raises(ValueError, match=r"^projection='wedge' must be one of "
                                         r"\('bin', 'cell'\)$"):
        NematicOrder(u, projection="wedge")
    with pytest.raises(ValueError, match=r"^quantity='temperature' must be one of \('count', "
                                         r"'pressure', 'tau_eq', 'von_mises', 'alpha', "
                                         r"'alpha_sigma', 'rotation_speed', 'S', "
                                         r"'volume_fraction'\) or a function of the frame's "
                                         r"cells$"):
        Kymograph(u, quantity="temperature")
    with pytest.raises(ValueError, match=r"^Kymograph needs per-frame 'stress' data"):
        Kymograph(u, quantity="pressure")
    with pytest.raises(ValueError, match=r"^dL=0 must be a positive finite number$"):
        BoundaryLayer(u, dL=0)


def test_running_twice_gives_the_same():
    u = small_universe()
    a = StressState(u, bins=CylindricalBins())
    first = {k: np.copy(v) for k, v in a.run().results.items() if isinstance(v, np.ndarray)}
    second = a.run().results
    for k, v in first.items():
        np.testing.assert_array_equal(second[k], v, err_msg=k)
    np.testing.assert_array_equal(a.results.time, [0.0, 100.0, 200.0, 300.0])


@pytest.mark.parametrize("module", ["stress", "correlation"])
def test_docstring_examples_run(module):
    import doctest
    import importlib

    mod = importlib.import_module(f"asefilm.analysis.{module}")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0


def test_substrate_scene_mirrors_the_dome():
    # a hemispherical dome on z = 0 with meridian rods on its surface: with the
    # substrate as a mirror plane the interface is the sphere's upper half,
    # so the basal facet does not count as interface
    rng = np.random.default_rng(19)
    x, mer, _ = spheroid_surface(rng, 8000, 12.0, 7.0)
    up = x[:, 2] > 0
    tiny = np.full(up.sum(), 1e-3)
    u = universe_from_frames([frame(x[up], mer[up], length=tiny, radius=tiny)])
    r = BipolarOrder(u, substrate=True, smoothing=1.0).run().results
    assert r.S_b[0] == pytest.approx(1.0, abs=5e-3)
    m = Morphology(u, substrate=True).run().results
    np.testing.assert_allclose(m.centre[0, 2], 0.0, atol=1e-12)


def test_first_principal_direction_map():
    # radial tension sigma = s e_r e_r - q I at each cell: n1 = e_r everywhere,
    # so the projected n1 map is e_r with order 1 in every bin
    rng = np.random.default_rng(20)
    m = 300
    th = rng.uniform(0, 2 * np.pi, m)
    r = rng.uniform(0.2, 3.8, m)
    x = np.stack([r * np.cos(th), r * np.sin(th), rng.uniform(0, 2, m)], 1)
    er = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    sig = 50.0 * er[:, :, None] * er[:, None, :] - 100.0 * np.eye(3)
    u = universe_from_frames([frame(x, er, stress=sig)])
    bins = CylindricalBins(r_max=4.0, z_range=(0.0, 2.0), centre=np.zeros(3))
    res = StressState(u, bins=bins).run().results
    filled = res.binned.count[0] > 0
    # positions pass through float32: angles exact to ~1e-7
    np.testing.assert_allclose(res.binned.n1_order[0][filled], 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(res.binned.n1_director[0][filled][:, 0]), 1.0, atol=1e-6)
    np.testing.assert_allclose(res.binned.alpha[0][filled], 1.0, atol=1e-12)


def test_binned_sum_of_no_cells_is_zero():
    from asefilm.analysis.base import binned_sum
    out = binned_sum(np.zeros(0, np.int64), 4, np.zeros((0, 3, 3)))
    assert out.shape == (4, 3, 3) and np.all(out == 0)
    assert binned_sum(np.zeros(0, np.int64), 3).tolist() == [0, 0, 0]


@pytest.mark.parametrize("make", [
    lambda u, b: Density(u, bins=b),
    lambda u, b: NematicOrder(u, bins=b),
    lambda u, b: StressState(u, bins=b),
    lambda u, b: RotationSpeed(u, source="angular_velocity", bins=b),
], ids=["Density", "NematicOrder", "StressState", "RotationSpeed"])
def test_frame_with_no_cell_in_the_bins_gives_empty_bins(make):
    # frame 0: both cells inside the grid; frame 1: both outside (r = 5 > r_max)
    n = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    kw = dict(radius=np.full(2, 0.5), stress=np.tile(-np.eye(3), (2, 1, 1)),
              angular_velocity=np.tile([0.0, 0.0, 0.01], (2, 1)))
    x0 = np.array([[0.5, 0, 0.5], [0, 0.5, 0.5]])
    x1 = np.array([[5.0, 0, 0.5], [0, 5.0, 0.5]])
    u = universe_from_frames([frame(x0, n, time=0.0, **kw), frame(x1, n, time=1.0, **kw)])
    bins = CylindricalBins(r_max=1.0, z_range=(0.0, 1.0), centre=np.zeros(3))
    res = make(u, bins).run().results
    assert res.n_outside.tolist() == [0, 2]
    assert res.bin_count.tolist() == [[[2]], [[0]]]
    q = next(k for k in res.binned if k != "count")
    assert np.all(np.isfinite(res.binned[q][0])) and np.all(np.isnan(res.binned[q][1]))
    np.testing.assert_array_equal(res.binned_mean[q], res.binned[q][0])


def test_fitted_bins_keep_one_empty_bin_around_cells_on_bin_edges():
    # points exactly on multiples of the bin widths, where float rounding of
    # floor(z / dz) * dz used to leave the outermost cell on or beyond the edge
    for d in (0.1, 0.3, 0.7, 1.0, 1 / 3):
        k = np.arange(-60, 61)
        x = np.c_[k * d, -np.abs(k[::-1]) * d, k[::-1] * d]
        for pts in [x, x[k >= 0], x[:1], np.array([[53.2, -35.0, 16.8]])]:
            b = CylindricalBins(dr=d, dz=d, centre=np.zeros(3)).fit(pts)
            ir, _, iz, inside, _ = b.index(pts)
            assert inside.all(), (d, pts[~inside])
            # one empty bin beyond the outermost cell in r and above and below in z
            assert ir.max() <= b.nr - 2 and 1 <= iz.min() and iz.max() <= b.nz - 2, d
            r, _, z = b.coordinates(pts)
            assert b.r_max - r.max() >= d * (1 - 1e-9)
            assert z.min() - b.z_range[0] >= d * (1 - 1e-9)
            assert b.z_range[1] - z.max() >= d * (1 - 1e-9)


@pytest.mark.parametrize("kw, exc, msg", [
    (dict(z_range=(0, 1, 2)), ValueError,
     "bins: z_range=(0, 1, 2) must be a pair (z_lo, z_hi) of numbers in um"),
    (dict(z_range=5), ValueError,
     "bins: z_range=5 must be a pair (z_lo, z_hi) of numbers in um"),
    (dict(z_range=("a", "b")), TypeError,
     "bins: z_range=('a', 'b') must be a pair (z_lo, z_hi) of numbers in um"),
    (dict(dr="1"), TypeError, "bins: dr='1' must be a positive finite number, got str"),
    (dict(dz=None), TypeError, "bins: dz=None must be a positive finite number, got NoneType"),
    (dict(dtheta=[1.0]), TypeError,
     "bins: dtheta=[1.0] must be a positive finite number, got list"),
    (dict(r_max="3"), TypeError, "bins: r_max='3' must be a positive number in um, got str"),
    (dict(r_max=True), TypeError, "bins: r_max=True must be a positive number in um, got bool"),
])
def test_bins_argument_errors_name_the_argument(kw, exc, msg):
    with pytest.raises(exc, match="^" + re.escape(msg) + "$"):
        CylindricalBins(**kw)


def test_alpha_and_n1_are_nan_where_n1_is_not_defined():
    """Zero stress and sigma1 = sigma2 have no n1 (any direction of the plane
    is one): alpha is NaN there and left out of the mean."""
    sig = np.array([np.zeros((3, 3)), np.diag([-1.0, -1.0, -3.0]), np.diag([-3.0, -1.0, -2.0])])
    n = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    r = StressState(universe_from_frames([frame(np.zeros((3, 3)), n, stress=sig)])).run().results
    assert np.isnan(r.alpha[0, :2]).all() and np.isnan(r.n1[0, :2]).all()
    assert r.alpha[0, 2] == 1.0  # sigma1 = -1 along y, the cell along y
    assert r.mean_alpha[0] == 1.0
    # turning the zero-stress cell changes nothing
    n[0] = [1.0, 0, 0]
    r2 = StressState(universe_from_frames([frame(np.zeros((3, 3)), n, stress=sig)])).run().results
    assert r2.mean_alpha[0] == 1.0


def test_principal_of_a_non_finite_stress_is_nan_and_kymographs_skip_it():
    rng = np.random.default_rng(3)
    m = 50
    x = rng.normal(size=(m, 3)) * np.array([4.0, 3.0, 2.0])
    sig = -np.eye(3) * rng.uniform(1, 2, (m, 1, 1)) + 0.1 * np.diag([1.0, 0.0, -1.0])
    sig[7] = np.nan
    w, v = _core.principal(sig)
    assert np.isnan(w[7]).all() and np.isnan(v[7]).all() and np.isfinite(w[:7]).all()
    u = universe_from_frames([frame(x, unit(rng.normal(size=(m, 3))), stress=sig)])
    for q in ("pressure", "tau_eq", "alpha", "alpha_sigma"):
        k = Kymograph(u, quantity=q, dr=2.0, r_max=12.0).run().results
        assert k.count[0].sum() + k.n_outside[0] == m - 1, q  # the NaN cell is dropped


def test_degenerate_frames_have_no_shape():
    """Two cells (centres on a line) and four in a plane: the fitted
    ellipsoid's short axes are round-off, so aspect ratio, shell volume
    fractions and the ellipsoid interface are NaN, not 1e14."""
    two = frame([[0, 0, 0], [4.02, 1e-15, 0]], [[1.0, 0, 0]] * 2)
    four = frame([[0, 0, 0], [4.0, 0, 0], [0, 3.5, 0], [4.0, 3.5, 1e-8]], [[1.0, 0, 0]] * 4)
    rng = np.random.default_rng(0)
    ball = frame(rng.normal(size=(200, 3)) * 3.0, unit(rng.normal(size=(200, 3))))
    u = universe_from_frames([two, four, ball])
    ar = Morphology(u).run().results.aspect_ratio
    assert np.isnan(ar[:2]).all() and 1.0 < ar[2] < 2.0
    vf = Kymograph(u, quantity="volume_fraction", dr=1.0, r_max=12.0).run().results.kymograph
    assert np.isnan(vf[:2]).all() and np.isfinite(vf[2]).any()
    sb = BipolarOrder(u, interface="ellipsoid").run().results.S_b
    assert np.isnan(sb[:2]).all() and np.isfinite(sb[2])


def test_kymograph_S_is_the_local_order():
    """Cells along the meridians of a spheroid: every shell is perfectly
    ordered in the cells' own frames (S = 1), though its lab-frame mean Q
    averages to about 0.5; random directors give a small S."""
    rng = np.random.default_rng(4)
    a, c = 10.0, 6.0
    m = 20000
    s = unit(rng.normal(size=(m, 3))) * rng.uniform(0.3, 1, (m, 1)) ** (1 / 3)
    x = s * np.array([a, a, c])
    rho = np.linalg.norm(s, axis=1)
    t, p = np.arccos(s[:, 2] / rho), np.arctan2(s[:, 1], s[:, 0])
    mer = unit(np.stack([a * np.cos(t) * np.cos(p), a * np.cos(t) * np.sin(p),
                         -c * np.sin(t)], 1))
    k = Kymograph(universe_from_frames([frame(x, mer)]), quantity="S", dr=2.0,
                  r_max=10.0).run().results.kymograph[0]
    assert np.isnan(k[:3]).all()  # no cells inside 0.67 of the semi-axes
    # 1 to the fitted ellipsoid's sampling error (its axes within ~1 %)
    np.testing.assert_allclose(k[3:], 1.0, atol=0.02)
    lab = _core.nematic_from_q(_core.q_tensor(mer).mean(axis=0))[0]
    assert lab < 0.6
    kr = Kymograph(universe_from_frames([frame(x, unit(rng.normal(size=(m, 3))))]),
                   quantity="S", dr=2.0, r_max=10.0).run().results.kymograph[0]
    assert np.all(kr[3:] < 0.1)


def test_lagged_correlation_of_trends_needs_detrending():
    """Identical exponentials correlate at every lag; detrended, at lag 0.
    A lagged copy of a trend plus fluctuations is found once detrended."""
    t = np.arange(60.0)
    raw = lagged_correlation(np.exp(t / 15), np.exp(t / 15), 8)
    np.testing.assert_allclose(raw.correlation, 1.0, atol=1e-9)  # the best lag is arbitrary
    x = np.exp(t / 15) * (1 + 0.05 * np.sin(t / 3))  # growth with a fluctuation
    assert lagged_correlation(x, x, 8).correlation.min() > 0.99
    for how in ("linear", "difference"):
        res = lagged_correlation(np.log(x), np.log(x), 8, detrend=how)
        assert res.best_lag == 0 and res.best_correlation == pytest.approx(1.0)
        assert np.nanmax(np.delete(res.correlation, 8)) < 0.95
    rng = np.random.default_rng(5)
    base = 0.05 * t + np.cumsum(rng.normal(size=70))[:60] * 0.3
    y = np.concatenate([np.full(3, base[0]), base[:-3]])  # y follows x by 3 samples
    for how in ("linear", "difference"):
        assert lagged_correlation(base, y, 8, detrend=how).best_lag == 3
    with pytest.raises(ValueError, match=r"detrend='log' must be one of \[None, 'linear', "):
        lagged_correlation(x, x, 3, detrend="log")
