"""Virtual mechanical tests: an exact lattice, the stored calibration, the Lame cavity."""
import math

import numpy as np
import pytest

from asefilm.calibration import (cavity_test, fit_isotropic, lame_cavity_displacement,
                                 measure_modulus, measure_modulus_per_kr, uniaxial_test)
from asefilm.gel import MODULUS_CALIBRATION, GelNetwork, GelParameters, prepare_gel
from asefilm.kernels.gel import bond_lengths


def fcc_block(n=8, a=1.4, k=3.0):
    """An fcc block of n^3 cubic cells with nearest-neighbour springs k (pN/um)."""
    from scipy.spatial import cKDTree

    g = np.arange(n) * a
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    basis = np.array([[0, 0, 0], [0, .5, .5], [.5, 0, .5], [.5, .5, 0]]) * a
    x = (base[:, None, :] + basis[None]).reshape(-1, 3)
    x -= x.mean(axis=0)
    bonds = cKDTree(x).query_pairs(0.75 * a, output_type="ndarray").astype(np.int64)
    # number density 4/a^3 = 2/spacing^3
    params = GelParameters(spacing=a / 2 ** (1 / 3), rc_bond=1.0, rc_angle=1.0)
    return GelNetwork(positions=x, bonds=bonds, rest_lengths=bond_lengths(x, bonds),
                      k_bond=np.full(len(bonds), k), angles=np.zeros((0, 3), np.int64),
                      rest_angles=np.zeros(0), k_angle=np.zeros(0),
                      anchored=np.zeros(len(x), bool), params=params,
                      extent=(n * a,) * 3)


def test_uniaxial_test_on_an_fcc_spring_lattice():
    # nearest-neighbour fcc: C11 = 2k/a, C12 = C44 = k/a, so along [100]
    # E = 4k/(3a), nu = 1/3; the affine state is an exact equilibrium away
    # from the block's edges (bonds missing on two sides), whose non-affine
    # relaxation reaches the interior: measured 0.8 % at 8 cells, 0.5 % at 12,
    # hence the 1.2 % tolerance; the cubic constants fitted to the measured
    # stress and strain take the residual lateral stress into account
    a, k = 1.4, 3.0
    net = fcc_block(8, a, k)
    t = uniaxial_test(net, 2, strain=1e-3, margin=2.0 * a)
    s, e = t["stress"], t["strain"]
    A = np.array([[e[2, 2], e[0, 0] + e[1, 1]], [e[0, 0], e[1, 1] + e[2, 2]],
                  [e[1, 1], e[0, 0] + e[2, 2]]])
    (c11, c12), *_ = np.linalg.lstsq(A, [s[2, 2], s[0, 0], s[1, 1]], rcond=None)
    assert c11 == pytest.approx(2 * k / a, rel=0.012)
    assert c12 == pytest.approx(k / a, rel=0.012)
    assert s[2, 2] / e[2, 2] == pytest.approx(4 * k / (3 * a), rel=0.012)
    assert -e[0, 0] / e[2, 2] == pytest.approx(1 / 3, rel=0.03)
    assert abs(s[0, 0]) < 0.02 * s[2, 2]


@pytest.mark.parametrize("E_target, seed", [(100.0, 11), (1e4, 12), (1e5, 13)])
def test_calibrated_modulus_within_five_percent(E_target, seed):
    # a block smaller than and prepared with seeds other than the calibration's
    p = GelParameters(E_gel=E_target)
    net = prepare_gel(p, (14.0, 14.0, 14.0), seed=seed, vacate_radius=0.0, anchor_width=0.0)
    m = measure_modulus(net)
    assert m["E"] == pytest.approx(E_target, rel=0.05)
    assert m["nu"] == pytest.approx(MODULUS_CALIBRATION["poisson_ratio"], abs=0.03)


def test_modulus_is_linear_in_the_bond_stiffness():
    p = GelParameters()
    n1 = prepare_gel(p, (10.0, 10.0, 10.0), seed=2, vacate_radius=0.0, k_r=1.0)
    n2 = prepare_gel(p, (10.0, 10.0, 10.0), seed=2, vacate_radius=0.0, k_r=1000.0)
    t1 = uniaxial_test(n1, 0, margin=2.0)
    t2 = uniaxial_test(n2, 0, margin=2.0)
    # same minimiser path in scaled units: equal up to its tolerance
    np.testing.assert_allclose(t2["stress"], 1000.0 * t1["stress"],
                               atol=1e-5 * 1000.0 * abs(t1["stress"][0, 0]))


def test_thick_shell_lame_solution():
    E, nu, a, b, D = 1e3, 0.3, 2.0, 10.0, 5.0
    G = E / (2 * (1 + nu))
    lam = 2 * G * nu / (1 - 2 * nu)
    p = D / (4 * math.pi * a**3)

    def srr(r, h=1e-6):
        u = lame_cavity_displacement(r, D, E, nu, a, b)
        du = (lame_cavity_displacement(r + h, D, E, nu, a, b) -
              lame_cavity_displacement(r - h, D, E, nu, a, b)) / (2 * h)
        return (lam + 2 * G) * du + 2 * lam * u / r

    assert srr(a) == pytest.approx(-p, rel=1e-7)
    assert abs(srr(b)) < 1e-7 * p
    far = lame_cavity_displacement(3.0, D, E, nu, a, 1e6)
    assert far == pytest.approx(p * a**3 / (4 * G * 9.0), rel=1e-9)


def test_pressurised_cavity_matches_lame():
    p = GelParameters(E_gel=1e3)
    r = cavity_test(p, a=2.5, b=12.5, seed=0)
    assert r["info"]["success"]
    assert np.all(np.abs(r["rel_error"]) < 0.10), r["rel_error"]


def _forbid(monkeypatch, *names):
    import asefilm.calibration as cal
    for name in names:
        def boom(*a, _n=name, **k):
            raise AssertionError(f"{_n} was called before the arguments were checked")
        monkeypatch.setattr(cal, name, boom)


@pytest.mark.parametrize("kwargs, match", [
    # the shells reach 4 a: b in (3 a, 4 a) gave NaN rows
    (dict(a=2.3, b=7.0), r"^cavity_test needs a >= 2 spacing = 2.3 um and b >= 4 a \(the shells "
                         r"reach 4 a\); got a = 2.3, b = 7.0$"),
    (dict(a=2.3, b=float("nan")), r"got a = 2.3, b = nan$"),
    (dict(a=2.0, b=12.5), r"got a = 2.0, b = 12.5$"),
    (dict(a=2.5, b=12.5, nbins=0), r"^nbins must be an int >= 1, got 0$"),
    (dict(a=2.5, b=12.5, nbins=2.5), r"^nbins must be an int >= 1, got 2.5$"),
    (dict(a=2.5, b=12.5, nbins=True), r"^nbins must be an int >= 1, got True$"),
])
def test_cavity_test_refuses_bad_radii_and_bins_before_preparing(monkeypatch, kwargs, match):
    _forbid(monkeypatch, "prepare_gel", "minimize_network")
    with pytest.raises(ValueError, match=match):
        cavity_test(**kwargs)


def test_cavity_test_refuses_empty_shells_before_minimising(monkeypatch):
    _forbid(monkeypatch, "minimize_network")
    with pytest.raises(ValueError, match=r"^nbins = 400 leaves shells \[.*\] between 1.5 a and "
                                         r"4 a without particles; use fewer$"):
        cavity_test(a=2.3, b=9.2, nbins=400)


def test_cavity_test_at_the_smallest_ball_has_every_shell():
    r = cavity_test(GelParameters(E_gel=1e3), a=2.3, b=9.2, seed=0, nbins=6)
    for key in ("r", "u", "u_lame", "u_infinite", "rel_error"):
        assert r[key].shape == (6,) and np.all(np.isfinite(r[key])), key
    assert np.all(np.diff(r["r"]) > 0) and r["r"][-1] < 9.2


def test_modulus_fits_need_a_seed_and_a_test(monkeypatch):
    _forbid(monkeypatch, "prepare_gel")
    with pytest.raises(ValueError, match=r"^seeds must hold at least one seed, got \(\)$"):
        measure_modulus_per_kr(seeds=())
    with pytest.raises(ValueError, match=r"^fit_isotropic needs at least one test"):
        fit_isotropic([])
