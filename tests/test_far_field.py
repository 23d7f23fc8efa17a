"""The frozen far field: ActiveRegion, the calculator's cached anchored terms,
and the confinement error of a gel held at a finite radius."""
import math

import numpy as np
import pytest

from asefilm import scenes
from asefilm.agents import CELL, GEL
from asefilm.gel import ActiveRegion, confinement_error, frozen_radius
from asefilm.integrators import ImplicitDynamics


@pytest.fixture(scope="module")
def gi():
    return scenes.embedded(seed=3, gel_extent=14.0, E_gel=1e4, far_field=0.1)


def _copy_with_calc(atoms, anchored=None):
    """The same agents with a fresh calculator on the same network."""
    from asefilm import BiofilmCalculator
    b = atoms.copy()
    b.calc = BiofilmCalculator(atoms.calc.params, terms=atoms.calc.terms, gel=atoms.calc.gel)
    if anchored is not None:
        b.arrays["anchored"][:] = anchored
    return b


def _lame_stiffness_ratio(a, b, nu, boundary):
    """p / u(a) of a thick shell over 4 G / a, from the 2x2 system for u = A r + B/r^2."""
    G = 1.0
    K = 2 * G * (1 + nu) / (3 * (1 - 2 * nu))
    # sigma_rr(r) = 3 K A - 4 G B / r^3 ; u(r) = A r + B / r^2 ; unit pressure at r = a
    row_a = [3 * K, -4 * G / a**3]          # sigma_rr(a) = -1
    row_b = [b, 1 / b**2] if boundary == "fixed" else [3 * K, -4 * G / b**3]
    A, B = np.linalg.solve([row_a, row_b], [-1.0, 0.0])
    u = A * a + B / a**2
    return (1.0 / u) / (4 * G / a)


@pytest.mark.parametrize("boundary", ["fixed", "free"])
@pytest.mark.parametrize("nu", [0.0, 0.22, 0.4])
def test_confinement_error_is_the_lame_thick_shell(boundary, nu):
    for ratio in (1.5, 3.0, 8.0):
        s = _lame_stiffness_ratio(1.0, ratio, nu, boundary)
        expected = s - 1 if boundary == "fixed" else 1 - s
        assert confinement_error(1.0, ratio, nu, boundary) == pytest.approx(expected, rel=1e-12)


def test_frozen_radius_inverts_the_error():
    for tol in (0.01, 0.05, 0.3):
        b = frozen_radius(2.0, tol)
        assert confinement_error(2.0, b) == pytest.approx(tol, rel=1e-12)
    assert frozen_radius(1.0, 0.05) == pytest.approx(3.4976, abs=1e-3)


def test_split_partitions_the_terms(gi):
    net = gi.calc.gel
    movable = ~gi.arrays["anchored"][:net.n_particles]
    active, frozen = net.split(movable)
    assert len(active.bonds) + len(frozen.bonds) == len(net.bonds)
    assert len(active.angles) + len(frozen.angles) == len(net.angles)
    assert movable[active.bonds].any(axis=1).all()
    assert not movable[frozen.bonds].any()
    assert movable[active.angles].any(axis=1).all()
    assert not movable[frozen.angles].any()
    assert np.all(np.diff(active.angles[:, 1]) >= 0)  # still sorted by vertex
    with pytest.raises(ValueError, match="movable must have shape"):
        net.split(movable[:-1])


def test_scene_freezes_the_far_gel(gi):
    reg = gi.calc.active_region
    assert isinstance(reg, ActiveRegion)
    G = gi.calc.gel.n_particles
    x = gi.positions[:G]
    d = np.sqrt(((x - reg.centre) ** 2).sum(1))
    anch = gi.arrays["anchored"][:G]
    a = reg.biofilm_radius(gi)
    assert reg.radius >= frozen_radius(a, 0.1) and reg.radius >= a + reg.margin
    assert np.all(anch[d > reg.radius])             # everything outside b is held
    assert np.all(~anch[(d <= reg.radius) & ~reg.base])  # inside: only the box's anchors
    assert 0 < reg.active_fraction(gi) < 0.5
    assert reg.error(gi) <= 0.1


def test_cached_anchored_terms_give_the_full_evaluation(gi):
    """Skipping terms among anchored spheres changes no result, and the cache
    follows anchored spheres that move (LateralCompression) and a new mask."""
    rng = np.random.default_rng(7)
    a = _copy_with_calc(gi)
    G = a.calc.gel.n_particles
    a.positions[:G] += rng.normal(scale=0.03, size=(G, 3)) * ~a.arrays["anchored"][:G, None]
    full = _copy_with_calc(a, anchored=False)
    props = ("forces", "energies", "virials")

    def compare():
        for q in props:
            x = a.calc.get_property(q, a)
            y = full.calc.get_property(q, full)
            assert np.allclose(x, y, rtol=0, atol=1e-10 * max(1.0, np.abs(y).max())), q
        assert a.get_potential_energy() == pytest.approx(full.get_potential_energy(), rel=1e-12)

    compare()
    assert a.calc._gel_parts is not None
    assert len(a.calc._gel_parts["active"].bonds) < len(a.calc.gel.bonds)
    # anchored spheres moved: the cached part must be recomputed
    anch = np.flatnonzero(a.arrays["anchored"][:G])
    shift = np.zeros((len(a), 3))
    shift[anch[: len(anch) // 2]] = rng.normal(scale=0.05, size=(len(anch) // 2, 3))
    a.positions = a.positions + shift
    full.positions = full.positions + shift
    compare()
    # a new mask (more released)
    a.arrays["anchored"][anch[::3]] = False
    compare()


def test_region_releases_as_the_biofilm_grows_and_never_refreezes():
    atoms = scenes.embedded(seed=2, gel_extent=16.0, E_gel=1e4, far_field=0.2)
    reg = atoms.calc.active_region
    G = atoms.calc.gel.n_particles
    before = atoms.arrays["anchored"][:G].copy()
    b0 = reg.radius
    cell = np.flatnonzero(atoms.arrays["species"] == CELL)[0]
    atoms.positions[cell, 0] += 2.0  # the biofilm reaches farther
    assert reg.update(atoms)
    assert reg.radius > b0
    after = atoms.arrays["anchored"][:G]
    assert not np.any(after & ~before)               # nothing frozen again
    assert np.any(before & ~after)                   # something released
    atoms.positions[cell, 0] -= 2.0                  # shrinking keeps the released gel
    assert not reg.update(atoms)
    assert np.array_equal(atoms.arrays["anchored"][:G], after)


def test_dynamics_call_the_region_and_forces_stay_exact():
    atoms = scenes.embedded(seed=4, gel_extent=12.0, E_gel=1e4, far_field=0.2)
    reg = atoms.calc.active_region
    dyn = ImplicitDynamics(atoms, 60.0, seed=4, ftol=1e-2, growth_speedup=1e3)
    dyn.run(8)
    assert reg.ncalls == 8
    full = _copy_with_calc(atoms, anchored=False)
    F = atoms.get_forces()
    Ff = full.get_forces()
    assert np.allclose(F, Ff, rtol=0, atol=1e-9 * np.abs(Ff).max())
    # anchored gel did not move
    G = atoms.calc.gel.n_particles
    anch = atoms.arrays["anchored"][:G]
    assert np.array_equal(atoms.positions[:G][anch], atoms.calc.gel.positions[anch])


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, float("nan"), "0.1", True])
def test_far_field_bad_input(bad):
    with pytest.raises(ValueError, match="far_field"):
        scenes.embedded(seed=0, gel_extent=10.0, far_field=bad)


def test_active_region_bad_input():
    free = scenes.free_growth(seed=0)
    with pytest.raises(ValueError, match="gel scene"):
        ActiveRegion(free)
    atoms = scenes.embedded(seed=0, gel_extent=10.0)
    with pytest.raises(ValueError, match="tolerance"):
        ActiveRegion(atoms, 0.0)
    with pytest.raises(ValueError, match="ratio"):
        ActiveRegion(atoms, 0.1, ratio=1.0)
    with pytest.raises(ValueError, match="margin"):
        ActiveRegion(atoms, 0.1, margin=-1.0)
    with pytest.raises(ValueError, match="a < b"):
        confinement_error(2.0, 1.0)
    assert math.isfinite(frozen_radius(1.0, 0.5))


def test_lateral_compression_refuses_a_frozen_far_field(gi):
    with pytest.raises(ValueError, match="far_field=None"):
        scenes.LateralCompression(gi, 0.2, 100.0)
