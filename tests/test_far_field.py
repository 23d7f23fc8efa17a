"""The frozen far field: ActiveRegion, the calculator's cached anchored terms,
and the confinement error of a gel held at a finite radius."""
import math

import numpy as np
import pytest

from asefilm import scenes
from asefilm.agents import CELL, GEL
from asefilm.gel import ActiveRegion, confinement_error, frozen_radius
from asefilm.integrators import ImplicitDynamics

from helpers import assert_columns_are_force_differences


@pytest.fixture(scope="module")
def gi():
    return scenes.embedded(seed=3, gel_extent=14.0, E_gel=1e4, far_field=0.1,
                           far_field_boundary="fixed")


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
    atoms = scenes.embedded(seed=2, gel_extent=16.0, E_gel=1e4, far_field=0.2,
                            far_field_boundary="fixed")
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
    atoms = scenes.embedded(seed=4, gel_extent=12.0, E_gel=1e4, far_field=0.2,
                            far_field_boundary="fixed")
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


@pytest.mark.parametrize("bad, exc", [(0.0, ValueError), (1.0, ValueError),
                                      (-0.1, ValueError), (float("nan"), ValueError),
                                      ("0.1", TypeError), (True, TypeError)])
def test_far_field_bad_input(bad, exc):
    with pytest.raises(exc, match="far_field"):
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


# ---------------------------------------------------------------- elastic boundary
def test_elastic_error_law_and_its_radius():
    for tol in (0.01, 0.05, 0.2):
        b = frozen_radius(2.0, tol, boundary="elastic")
        assert confinement_error(2.0, b, boundary="elastic") == pytest.approx(tol, rel=1e-12)
    assert frozen_radius(1.0, 0.05, boundary="elastic") == pytest.approx(5 ** (1 / 3), rel=1e-12)
    assert frozen_radius(1.0, 0.05, boundary="elastic") < 0.6 * frozen_radius(1.0, 0.05)
    with pytest.raises(ValueError, match="boundary"):
        frozen_radius(1.0, 0.05, boundary="free")
    with pytest.raises(ValueError, match="far_field_boundary"):
        scenes.embedded(seed=0, gel_extent=10.0, far_field=0.1, far_field_boundary="free")
    atoms = scenes.embedded(seed=0, gel_extent=10.0)
    with pytest.raises(ValueError, match="boundary"):
        ActiveRegion(atoms, 0.1, boundary="soft")
    with pytest.raises(ValueError, match="radius"):
        ActiveRegion(atoms, 0.1).update(atoms, radius=-1.0)


@pytest.fixture(scope="module")
def ge():
    return scenes.embedded(seed=3, gel_extent=18.0, E_gel=1e4, far_field=0.1)


def test_elastic_boundary_replaces_the_far_gel_by_springs(ge):
    """The terms with a member beyond b are not evaluated; each moving sphere
    bonded to them carries a spring, together 4 G/b per unit area of the
    cut (the exterior's stiffness under a uniform expansion)."""
    from asefilm.gel import POISSON_RATIO, ElasticBoundary
    calc = ge.calc
    reg = calc.active_region
    G = calc.gel.n_particles
    anch = ge.arrays["anchored"][:G]
    gb = calc.gel_boundary
    assert isinstance(gb, ElasticBoundary) and reg.boundary == "elastic"
    np.testing.assert_array_equal(gb.exterior, anch & ~reg.base)
    active = calc.network_parts(anch)["active"]
    assert not gb.exterior[active.bonds].any() and not gb.exterior[active.angles].any()
    assert not anch[gb.index].any()  # springs on moving spheres only
    bonded = gb.exterior[calc.gel.bonds].any(axis=1) & ~anch[calc.gel.bonds].all(axis=1)
    assert set(gb.index) == set(calc.gel.bonds[bonded][~anch[calc.gel.bonds[bonded]]])
    # the cut lies in the bulk: its area (from the cut bonds) is that of the
    # sphere of radius b, to O(spacing/b)
    assert reg.radius + calc.gel.params.anchor_width < 9.0
    area = gb.k.sum() * gb.radius / (4 * 1e4 / (2 * (1 + POISSON_RATIO)))
    assert area == pytest.approx(4 * np.pi * reg.radius**2, rel=0.1)
    # energy and forces of the springs through the calculator: central differences
    rng = np.random.default_rng(5)
    a = ge.copy()
    a.calc = calc
    x0 = a.positions.copy()
    x0[gb.index] += rng.normal(scale=0.05, size=(len(gb.index), 3))
    a.positions = x0
    F = a.get_forces()
    eps = 1e-5
    for i in rng.choice(gb.index, 5, replace=False):
        for c in range(3):
            e = []
            for sgn in (1, -1):
                x = x0.copy()
                x[i, c] += sgn * eps
                a.positions = x
                e.append(a.get_potential_energy())
            assert -(e[0] - e[1]) / (2 * eps) == pytest.approx(F[i, c], rel=1e-6, abs=1e-7)


def test_cell_gel_term_covers_the_spheres_a_cell_can_reach():
    """The cell-gel term is evaluated on the moving spheres and the fixed ones
    within b (a cell stays 2 R_gel inside b), not on the box's anchors beyond:
    a cell pressed against the box's anchors gets the forces of a list over
    every sphere outside the exterior."""
    import dataclasses
    atoms = scenes.embedded(seed=3, gel_extent=10.0, E_gel=1e4, far_field=0.1)
    calc = atoms.calc
    reg = calc.active_region
    G = calc.gel.n_particles
    base = reg.base
    cell = np.flatnonzero(atoms.arrays["species"] == CELL)[0]
    # the cell's tip against the nearest anchored sphere of the box
    d = np.linalg.norm(calc.gel.positions - reg.centre, axis=1)
    j = np.flatnonzero(base)[np.argmin(d[base])]
    u = calc.gel.positions[j] - reg.centre
    u /= np.linalg.norm(u)
    atoms.arrays["director"][cell] = u
    tip = 0.5 * atoms.arrays["length"][cell] + atoms.arrays["radius"][cell]
    atoms.positions[cell] = calc.gel.positions[j] - (tip + 0.9 * calc.gel.params.R_gel) * u
    reg.update(atoms)
    gb = calc.gel_boundary
    anch = atoms.arrays["anchored"][:G]
    reach = np.zeros(G, bool)
    reach[gb.reach] = True
    assert reach[~anch].all() and not reach[gb.exterior].any()
    np.testing.assert_array_equal(reach & anch, anch & ~gb.exterior & (d <= reg.radius))
    assert (reach & base).any() and not reach[base & (d > reg.radius)].any()
    assert reg.biofilm_radius(atoms) + 2 * calc.gel.params.R_gel <= reg.radius
    F = atoms.get_forces().copy()
    jac = calc.contact_jacobians(atoms)
    assert base[jac["cell_gel"][1]].any()  # the cell touches the box's anchors
    calc.gel_boundary = dataclasses.replace(gb, reach=None)  # every non-exterior sphere
    calc.results.clear()
    np.testing.assert_allclose(atoms.get_forces(), F, rtol=0, atol=1e-9 * np.abs(F).max())


def test_elastic_operator_is_the_hessian_with_springs(ge):
    """GelOperator with the springs equals central differences of the
    calculator's forces at the stress-free state, the boundary's columns included."""
    from asefilm import BiofilmCalculator
    from asefilm.gelsolve import GelOperator
    calc = ge.calc
    a = ge.copy()
    a.calc = BiofilmCalculator(calc.params, gel=calc.gel, terms=("gel_bonds", "gel_angles"))
    a.calc.gel_boundary = gb = calc.gel_boundary
    G = calc.gel.n_particles
    anch = a.arrays["anchored"][:G]
    moving = np.flatnonzero(~anch)
    op = GelOperator(a.calc.network_parts(anch)["active"], a.positions, moving, drag=1.0,
                     angles=True, springs=(gb.index, gb.k))
    H = op.G.toarray()
    loc = {int(i): 3 * n for n, i in enumerate(moving)}
    picked = list(gb.index[:6]) + list(np.random.default_rng(2).choice(moving, 4))
    assert_columns_are_force_differences(a, moving, H,
                                         [loc[int(i)] + c for i in picked for c in range(3)])


def _cavity_compliance(boundary, b, extent=26.0):
    """``f . u`` of a unit radial load on the spheres lining the vacated ball
    (a = 2.5 um), the moving gel cut at ``b``: the linear response at rest."""
    from asefilm.calibration import far_field_compliance
    atoms = scenes.embedded(seed=1, gel_extent=extent, E_gel=1e4)
    return float(far_field_compliance(atoms, boundary, b, 2.5, loads=("isotropic",))[0][0])


def test_elastic_boundary_gives_the_infinite_gel_at_twice_the_radius():
    """A loaded cavity (a = 2.5 um): with the springs at b = 2 a the
    compliance is that of the gel cut at 4 a with springs, and of the gel
    held fixed at 4 a corrected by the Lame thick-shell factor, within
    3 %; held fixed at 2 a it is 20 % too stiff (Lame: 26 %)."""
    a = 2.5
    ref = _cavity_compliance("elastic", 4 * a)
    fixed4 = _cavity_compliance("fixed", 4 * a) * (1 + confinement_error(a, 4 * a))
    assert fixed4 == pytest.approx(ref, rel=0.03)
    el2 = _cavity_compliance("elastic", 2 * a)
    fx2 = _cavity_compliance("fixed", 2 * a)
    assert el2 == pytest.approx(ref, rel=0.03)
    assert fx2 < 0.85 * ref


def test_elastic_evaluation_equals_the_active_terms_plus_springs(ge):
    """The calculator evaluates the active terms renumbered onto their members
    and the cell-gel term on the spheres a cell can reach: the results are those
    of the active network evaluated in place, plus the springs."""
    from asefilm import BiofilmCalculator
    calc = ge.calc
    gb = calc.gel_boundary
    G = calc.gel.n_particles
    a = ge.copy()
    a.calc = BiofilmCalculator(calc.params, gel=calc.gel, terms=("gel_bonds", "gel_angles"))
    a.calc.gel_boundary = gb
    anch = a.arrays["anchored"][:G]
    rng = np.random.default_rng(11)
    a.positions[:G] += rng.normal(scale=0.03, size=(G, 3)) * ~anch[:, None]
    F = a.get_forces()[:G]
    parts = a.calc.network_parts(anch)
    assert len(parts["local"]) < 0.8 * G  # the exterior is not evaluated
    ref = parts["active"].compute(np.ascontiguousarray(a.positions[:G]))
    Fr = ref["forces"].copy()
    Fr[gb.index] += gb.energy_forces(a.positions[:G])[1]
    np.testing.assert_allclose(F, Fr, rtol=0, atol=1e-10 * np.abs(Fr).max())
    # the cell-gel list holds the contactable spheres; the Jacobians map them back
    full = ge.copy()
    full.calc = calc
    cell = np.flatnonzero(full.arrays["species"] == CELL)[0]
    full.positions[cell] += 0.9 * full.arrays["director"][cell]  # into the gel
    full.get_forces()
    jac = calc.contact_jacobians(full)
    gi_ = jac["cell_gel"][1]
    assert len(gi_) and np.all(ge.arrays["species"][gi_] == GEL)
    assert not gb.exterior[gi_].any()
    # the same contacts as a list over every sphere
    allc = full.copy()
    allc.calc = BiofilmCalculator(calc.params, gel=calc.gel, terms=calc.terms)
    allc.get_forces()
    assert sorted(allc.calc.contact_jacobians(allc)["cell_gel"][1]) == sorted(gi_)


def test_installing_a_boundary_refreshes_the_results():
    """The region changes the terms, not the positions: the calculator must
    evaluate again (and a fixed region removes an earlier elastic boundary)."""
    from asefilm import BiofilmCalculator
    atoms = scenes.embedded(seed=5, gel_extent=16.0, E_gel=1e4)
    G = atoms.calc.gel.n_particles
    rng = np.random.default_rng(3)
    atoms.positions[:G] += rng.normal(scale=0.02, size=(G, 3)) * ~atoms.arrays["anchored"][:G, None]
    E_all = atoms.get_potential_energy()
    reg = ActiveRegion(atoms, 0.05, boundary="elastic")
    reg.update(atoms)
    E_el = atoms.get_potential_energy()
    fresh = atoms.copy()
    fresh.calc = BiofilmCalculator(atoms.calc.params, gel=atoms.calc.gel, terms=atoms.calc.terms)
    fresh.calc.gel_boundary = atoms.calc.gel_boundary
    assert E_el == pytest.approx(fresh.get_potential_energy(), rel=1e-12)
    assert E_el != pytest.approx(E_all, rel=1e-6)
    ActiveRegion(atoms, 0.05, boundary="fixed").update(atoms)
    assert atoms.calc.gel_boundary is None
    assert atoms.get_potential_energy() != pytest.approx(E_el, rel=1e-6)


def test_partial_refill_of_the_snapshot_matches_a_fresh_calculator(gi):
    """In a relaxation only the moving agents change; the calculator then
    copies and checks those rows alone.  After every in-place edit of a few
    rows (positions, a director, a length) its results equal those of a
    fresh calculator, and a NaN in one moved row is caught, again on a
    second call, until the row is fixed."""
    atoms = _copy_with_calc(gi)
    rng = np.random.default_rng(5)
    moving = np.flatnonzero(~atoms.arrays["anchored"])

    def there_and_back():
        # an edit and back, in place: the earlier state's energy again (a
        # snapshot left stale would call one of the two states unchanged)
        E1 = atoms.get_potential_energy()
        row = int(moving[0])
        keep = atoms.positions[row].copy()
        atoms.arrays["positions"][row, 0] += 0.03
        E2 = atoms.get_potential_energy()
        atoms.arrays["positions"][row] = keep
        assert E2 != E1
        assert atoms.get_potential_energy() == E1

    there_and_back()
    cell = int(np.flatnonzero(atoms.arrays["species"] == CELL)[0])
    for k in range(4):
        rows = rng.choice(moving, 7, replace=False)
        atoms.arrays["positions"][rows] += 0.02 * rng.standard_normal((7, 3))
        if k % 2:
            atoms.arrays["director"][cell] = atoms.arrays["director"][cell] + [0.0, 0.05, 0.0]
            atoms.arrays["director"][cell] /= np.linalg.norm(atoms.arrays["director"][cell])
        else:
            atoms.arrays["length"][cell] += 0.05
        F = atoms.get_forces()
        E = atoms.get_potential_energy()
        fresh = _copy_with_calc(atoms)
        assert E == pytest.approx(fresh.get_potential_energy(), rel=1e-13, abs=1e-12)
        np.testing.assert_allclose(F, fresh.get_forces(), rtol=0, atol=1e-12 * np.abs(F).max())
    there_and_back()
    bad = int(moving[len(moving) // 2])
    keep = atoms.positions[bad].copy()
    atoms.arrays["positions"][bad, 1] = np.nan
    for _ in range(2):
        with pytest.raises(ValueError, match="position"):
            atoms.get_potential_energy()
    atoms.arrays["positions"][bad] = keep
    assert atoms.get_potential_energy() == pytest.approx(
        _copy_with_calc(atoms).get_potential_energy(), rel=1e-13, abs=1e-12)
    # finite but invalid edits (a director off unit length, a negative
    # length) are caught on every call too, not only the first
    E = atoms.get_potential_energy()
    for name, value, what in (("director", [2.0, 0.0, 0.0], "director"),
                              ("length", -1.0, "length")):
        old = atoms.arrays[name][cell].copy()
        atoms.arrays[name][cell] = value
        for _ in range(3):
            with pytest.raises(ValueError, match=what):
                atoms.get_potential_energy()
        atoms.arrays[name][cell] = old
        assert atoms.get_potential_energy() == E


def test_a_direct_calculate_that_raises_leaves_no_stale_results(gi):
    """calc.calculate on an invalid state raises and drops the snapshot and
    the results: the next evaluation of the valid state computes it afresh."""
    atoms = _copy_with_calc(gi)
    E = atoms.get_potential_energy()
    bad = atoms.copy()
    cell = int(np.flatnonzero(bad.arrays["species"] == CELL)[0])
    bad.arrays["director"][cell] = [0.0, 0.0, 3.0]
    with pytest.raises(ValueError, match="director"):
        atoms.calc.calculate(bad)
    assert atoms.calc.results == {}
    atoms.positions = atoms.positions + 0.0  # the same state
    assert atoms.get_potential_energy() == E


def test_differ_is_not_array_equal():
    from asefilm.calculator import _differ
    a = np.arange(12.0).reshape(4, 3)
    last = a.copy()
    last[-1, -1] = np.nextafter(last[-1, -1], np.inf)  # only the last element, by one ulp
    cases = [(a, a.copy()), (a, last), (a, a[:3]), (a, a.T.copy().T),
             (np.array([np.nan]), np.array([np.nan])),
             (np.array([True, False]), np.array([True, False])),
             (np.array([True, False]), np.array([True, True])),
             (np.arange(5), np.arange(5)), (np.arange(5), np.arange(5.0)),
             (np.arange(5, dtype=np.float16), np.arange(5, dtype=np.float16)),
             (np.arange(5.0).astype(">f8"), np.arange(5.0).astype(">f8")),
             (np.arange(5.0).astype(">f8"), np.arange(1.0, 6.0).astype(">f8"))]
    for x, y in cases:
        assert _differ(x, y) == (not np.array_equal(x, y)), (x, y)


def test_properties_without_atoms_use_the_last_atoms(gi):
    """ASE's calc.get_property(name) without atoms evaluates the Atoms of the
    last calculation (in a gel scene the snapshot lacks arrays it needs)."""
    atoms = _copy_with_calc(gi)
    E = atoms.get_potential_energy()
    s = atoms.calc.get_stress()
    np.testing.assert_array_equal(s, atoms.get_stress())
    assert atoms.calc.get_potential_energy() == E
    # the Atoms moved on since: no silent evaluation of another state
    atoms.arrays["positions"][np.flatnonzero(~atoms.arrays["anchored"])[0], 0] += 0.01
    atoms.calc.results.pop("stress", None)
    with pytest.raises(ValueError, match="pass them"):
        atoms.calc.get_stress()


def test_glass_elastic_error_law_and_its_radius():
    """On the glass (G-II) the elastic boundary's constant is the measured
    table's, interpolated in the glass-to-gel stiffness ratio (largest for a
    bottom free of the glass, never below the bulk's), and the fixed
    surface's error is the thick-shell law's times glass_fixed_factor;
    frozen_radius inverts both; the free surface keeps the law."""
    from asefilm.gel import (ELASTIC_BOUNDARY_ERROR, GLASS_ERROR_TABLE, glass_error_constant,
                             glass_fixed_factor)
    for rho, C, F in GLASS_ERROR_TABLE:
        assert glass_error_constant(rho) == C and glass_fixed_factor(rho) == F
    rhos = [t[0] for t in GLASS_ERROR_TABLE]
    mid = 0.5 * (rhos[1] + rhos[2])
    assert glass_error_constant(mid) == pytest.approx(
        0.5 * (GLASS_ERROR_TABLE[1][1] + GLASS_ERROR_TABLE[2][1]))
    assert glass_error_constant(None) == GLASS_ERROR_TABLE[0][1]
    assert glass_error_constant(1e9) == GLASS_ERROR_TABLE[-1][1]
    Cs = [t[1] for t in GLASS_ERROR_TABLE]
    assert Cs == sorted(Cs, reverse=True) and Cs[-1] >= ELASTIC_BOUNDARY_ERROR
    Fs = [t[2] for t in GLASS_ERROR_TABLE]
    assert Fs == sorted(Fs, reverse=True) and Fs[-1] >= 1.0
    with pytest.raises(ValueError, match="rho"):
        glass_error_constant(-1.0)
    rho = 0.436  # the default glass under a 10 kPa gel
    C = glass_error_constant(rho)
    b = frozen_radius(1.0, 0.05, boundary="elastic", glass=True, rho=rho)
    assert b == pytest.approx((C / 0.05) ** (1 / 3), rel=1e-12)
    assert confinement_error(1.0, b, boundary="elastic", glass=True,
                             rho=rho) == pytest.approx(0.05)
    assert b > frozen_radius(1.0, 0.05, boundary="elastic")
    assert frozen_radius(1.0, 0.05, boundary="elastic", glass=True) > b  # free bottom
    bf = frozen_radius(1.0, 0.05, glass=True, rho=rho)
    assert confinement_error(1.0, bf, glass=True, rho=rho) == pytest.approx(0.05, rel=1e-12)
    assert bf > frozen_radius(1.0, 0.05)
    assert confinement_error(1.0, 3.0, glass=True, rho=rho) == pytest.approx(
        glass_fixed_factor(rho) * confinement_error(1.0, 3.0), rel=1e-12)
    assert confinement_error(1.0, 3.0, boundary="free", glass=True) == \
        confinement_error(1.0, 3.0, boundary="free")


def _slab_compliances(b, extent=(26.0, 26.0, 14.0), a=2.5):
    """Compliances (isotropic, axisymmetric, shear) of loads on the half ball
    (a = 2.5 um) vacated on the glass of a G-II slab, the moving gel cut at
    ``b`` (elastic and fixed), and with the whole slab moving."""
    from asefilm.calibration import far_field_compliance
    atoms = scenes.sandwiched(seed=1, gel_extent=extent, E_gel=1e4)
    whole = far_field_compliance(atoms, "fixed", 1e3, a)[0]
    el = far_field_compliance(atoms, "elastic", b, a)[0]
    fx = far_field_compliance(atoms, "fixed", b, a)[0]
    return el / whole - 1.0, fx / whole - 1.0


def test_glass_elastic_boundary_gives_the_whole_slab_at_twice_the_radius():
    """A loaded half ball on the glass (a = 2.5 um) in a 14 um slab of a
    10 kPa gel: with the springs at b = 2 a (h/b = 2.8) the compliances are
    those of the whole slab moving within 6.9 % = 0.55 (a/b)^3, the bound
    of glass_error_constant there (measured with the gel's bottom layer
    adhered to the glass: -3.0, -4.4, +5.6 % for the isotropic,
    axisymmetric and shear loads); held fixed at 2 a the gel is 11-24 % too
    stiff, beyond that bound in every load."""
    el, fx = _slab_compliances(5.0)
    assert np.all(np.abs(el) <= 0.069), el  # 0.55 (a/b)^3
    assert np.all(fx < -0.069), fx
    assert np.all(np.abs(el) < 0.5 * np.abs(fx))


def test_glass_region_centres_on_the_footprint_and_releases_a_thin_slab():
    """In G-II the region is the half ball around the founder's footprint on
    the glass, the elastic boundary is the default, and once b exceeds half
    the gel's height the whole gel moves (with a warning) and the error is
    that of the box itself."""
    thick = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 16.0), E_gel=1e4,
                              far_field=0.05)
    reg = thick.calc.active_region
    assert reg.glass and reg.boundary == "elastic"
    assert reg.rho == pytest.approx(0.436, rel=0.01)  # 4,360 pN/um over 10 kPa x 1 um
    np.testing.assert_array_equal(reg.centre, [0.0, 0.0, 0.0])
    assert not reg.released_all and reg.radius <= 0.5 * reg.height
    assert len(thick.calc.gel_boundary.index) > 0
    assert thick.info["far_field_boundary"] == "elastic"
    with pytest.warns(UserWarning, match="whole gel"):
        thin = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 6.0), E_gel=1e4,
                                 far_field=0.05)
    reg = thin.calc.active_region
    G = thin.calc.gel.n_particles
    assert reg.released_all and math.isinf(reg.radius)
    np.testing.assert_array_equal(thin.arrays["anchored"][:G], reg.base)
    assert len(thin.calc.gel_boundary.index) == 0
    assert reg.error(thin) == 0.0
    assert reg.update(thin) is False  # nothing left to release


def test_glass_region_outgrowing_half_the_height_releases_everything_once():
    """A region on the glass that held part of the gel (with springs, the
    cells in contact moving) releases all of it, once, when the biofilm
    outgrows half the gel's height; the released shell starts on the far
    field of the old surface and the forces stay finite."""
    atoms = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 16.0), E_gel=1e4,
                              far_field=0.05)
    reg = atoms.calc.active_region
    G = atoms.calc.gel.n_particles
    b0 = reg.radius
    assert b0 < 8.0 and not reg.released_all and len(atoms.calc.gel_boundary.index)
    dyn = ImplicitDynamics(atoms, 30.0, seed=0, ftol=1.0, maxiter=200, growth_speedup=1e3)
    # the springs' spheres move once the founder has grown into the gel (its
    # cavity is cleared of every sphere at t = 0: about 15 steps)
    dyn.run(20)
    moved = atoms.positions[atoms.calc.gel_boundary.index] - atoms.calc.gel_boundary.rest
    assert np.abs(moved).max() > 0
    true_radius = reg.biofilm_radius
    reg.biofilm_radius = lambda a: 4.0  # b >= a + 4.6 um > 8 um, half the height
    try:
        with pytest.warns(UserWarning, match="whole gel"):
            assert reg.update(atoms) is True
        assert reg.released_all and math.isinf(reg.radius)
        np.testing.assert_array_equal(atoms.arrays["anchored"][:G], reg.base)
        assert len(atoms.calc.gel_boundary.index) == 0
        F = atoms.get_forces()
        assert np.all(np.isfinite(F))
        assert reg.update(atoms) is False  # nothing left to release
    finally:
        reg.biofilm_radius = true_radius
    dyn.run(1)
    assert np.all(np.isfinite(atoms.positions))


def test_sandwiched_far_field_boundary_choices():
    """Elastic by default, fixed with a soft cylinder (whose softened gel the
    springs' uniform modulus would misstate); elastic with a soft cylinder and
    unknown boundaries are refused before the gel is prepared."""
    ext = (16.0, 16.0, 16.0)
    soft = scenes.sandwiched(seed=0, gel_extent=ext, E_gel=2e4, soft_cylinder=(10.0, 4.0),
                             far_field=0.05)
    assert soft.calc.active_region.boundary == "fixed"
    fixed = scenes.sandwiched(seed=0, gel_extent=ext, far_field=0.05,
                              far_field_boundary="fixed")
    assert fixed.calc.active_region.boundary == "fixed" and fixed.calc.gel_boundary is None
    with pytest.raises(ValueError, match="soft_cylinder"):
        scenes.sandwiched(seed=0, gel_extent=ext, soft_cylinder=10.0, far_field=0.05,
                          far_field_boundary="elastic")
    with pytest.raises(ValueError, match="far_field_boundary"):
        scenes.sandwiched(seed=0, gel_extent=ext, far_field=0.05, far_field_boundary="free")


def test_glass_region_takes_its_radius_from_the_glass_to_gel_ratio():
    """On the glass the required b is frozen_radius with the region's rho
    (on the grid ratio^k, never past the slab cap): larger in a stiff gel,
    whose bottom the glass holds less firmly, than in a soft one; a region
    without the gel-substrate term takes rho = 0 (a free bottom)."""
    from asefilm.gel import glass_error_constant
    b = {}
    for E in (300.0, 1e5):
        atoms = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 40.0), E_gel=E,
                                  far_field=0.05)
        reg = atoms.calc.active_region
        reg.biofilm_radius = lambda a: 5.0  # past the margin's least b
        want = frozen_radius(5.0, 0.05, boundary="elastic", glass=True, rho=reg.rho)
        assert want > 5.0 + reg.margin
        k = math.ceil(math.log(want) / math.log(reg.ratio) - 1e-12)
        b[E] = reg.required_radius(atoms)
        assert b[E] == pytest.approx(min(reg.ratio ** k, 0.5 * reg.height), rel=1e-12)
    assert b[1e5] > 1.2 * b[300.0]
    assert glass_error_constant(0.0) > glass_error_constant(14.5)
    atoms = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 40.0), E_gel=300.0)
    atoms.calc.terms = tuple(t for t in atoms.calc.terms if t != "gel_substrate")
    assert ActiveRegion(atoms, 0.05, boundary="elastic").rho == 0.0


def test_glass_region_takes_the_free_bottom_once_the_gel_peels_off_near_b():
    """The far field's constants on the glass assume the glass holds the gel's
    bottom layer; once a sphere of that layer has left the glass within
    DELAMINATION_MARGIN spacings of b, b takes the free bottom's constant (the
    largest); one that leaves it farther inside does not switch it."""
    from asefilm.gel import ActiveRegion
    atoms = scenes.sandwiched(seed=0, gel_extent=(24.0, 24.0, 20.0), far_field=0.05)
    region = atoms.calc.active_region
    G = atoms.calc.gel.n_particles
    gp = atoms.calc.gel.params
    b = region.radius
    assert region.glass and np.isfinite(b) and not region.delaminated
    x = atoms.positions
    r = np.hypot(x[:G, 0] - region.centre[0], x[:G, 1] - region.centre[1])
    moving_bottom = (x[:G, 2] < gp.R_gel) & ~atoms.arrays["anchored"][:G]
    edge = b - ActiveRegion.DELAMINATION_MARGIN * gp.spacing
    inner = np.flatnonzero(moving_bottom & (r < edge - 0.5))
    outer = np.flatnonzero(moving_bottom & (r > edge + 0.1) & (r < b))
    assert len(inner) and len(outer)
    held = region._least_radius(5.0)
    pos = atoms.positions.copy()
    pos[inner[0], 2] = gp.R_gel + 0.01  # off the glass, well inside b
    atoms.positions = pos
    region.update(atoms)
    assert not region.delaminated and region._least_radius(5.0) == held
    pos[outer[0], 2] = gp.R_gel + 0.01  # off the glass next to b
    atoms.positions = pos
    region.update(atoms)
    assert region.delaminated
    free = frozen_radius(5.0, 0.05, boundary="elastic", glass=True, rho=0.0)
    assert region._least_radius(5.0) == pytest.approx(free, rel=1e-12)
    assert free > held * 1.2  # C 1.6 against 0.55 at 10 kPa: (1.6/0.55)^(1/3) = 1.43
    assert region.held_rho == 0.0 and region.rho > 0.4
    a = region.biofilm_radius(atoms)
    assert region.error(atoms) == confinement_error(a, region.radius, boundary="elastic",
                                                    glass=True, rho=0.0)
    # sticky: back on the glass, the region keeps the free bottom's constant
    pos[outer[0], 2] = gp.R_gel - 0.05
    atoms.positions = pos
    region.update(atoms)
    assert region.delaminated
    # a gel that does not touch the glass at all is held by nothing
    pos[:G, 2] = np.maximum(pos[:G, 2], gp.R_gel)
    atoms.positions = pos
    loose = ActiveRegion(atoms, 0.05, boundary="elastic")
    assert loose.delaminated and loose.held_rho == 0.0
