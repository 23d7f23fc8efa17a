"""Scenes with gel and substrate: the calculator's combined terms and what a scene evaluates."""
import numpy as np
import pytest

from asefilm import BiofilmCalculator, OverdampedDynamics, ParameterError, Parameters, scenes
from asefilm.agents import CELL, GEL, make_cells
from asefilm.gel import GelParameters, prepare_gel
from helpers import rotation_matrix


def small_confined(seed=0, substrate=True):
    """A small gel block with a few cells pushed into it and onto the substrate."""
    gp = GelParameters(E_gel=2e3)
    net = prepare_gel(gp, (9.0, 9.0, 7.0), seed=seed, vacate_radius=2.6, substrate=substrate,
                      shape="hemisphere" if substrate else "sphere")
    rng = np.random.default_rng(seed)
    # perturb the gel so bonds and angles are strained
    net.positions = net.positions + rng.normal(scale=0.05, size=net.positions.shape)
    z0 = 0.75 if substrate else 0.0
    x = np.array([[0.0, 0.0, z0], [1.2, 0.9, z0 + 0.3], [-0.9, -0.6, z0 + 0.9]])
    u = rng.normal(size=(3, 3))
    u[0] = [1, 0, 0.2]
    u[1] = [0.3, 1, 0.6]
    L = np.array([2.5, 2.0, 1.5])
    cells = make_cells(x, u, L)
    atoms = net.to_atoms() + cells
    terms = ["cell_cell", "cell_gel", "gel_bonds", "gel_angles"]
    if substrate:
        terms += ["cell_substrate", "gel_substrate"]
    atoms.calc = BiofilmCalculator(Parameters(), terms=terms, gel=net)
    return atoms


def test_all_terms_are_active_in_the_test_configuration():
    atoms = small_confined()
    atoms.get_forces()
    s = atoms.calc.stats
    assert s["contacts"] >= 1 and s["gel_contacts"] >= 3
    f = atoms.get_forces()
    G = atoms.calc.gel.n_particles
    assert np.abs(f[:G]).max() > 0


@pytest.mark.parametrize("substrate", [True, False])
def test_forces_and_torques_are_energy_derivatives_with_every_term(substrate):
    atoms = small_confined(substrate=substrate)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    G = atoms.calc.gel.n_particles
    x0 = atoms.positions.copy()
    h = 1e-6
    rng = np.random.default_rng(1)
    # all cells and a sample of gel spheres, including the most loaded ones
    idx = list(range(G, len(atoms))) + list(np.argsort(-np.abs(F[:G]).sum(1))[:8]) \
        + list(rng.choice(G, 8, replace=False))
    scale = np.abs(F).max()
    for i in idx:
        for a in range(3):
            x = x0.copy()
            x[i, a] += h
            atoms.positions = x
            ep = atoms.get_potential_energy()
            x[i, a] -= 2 * h
            atoms.positions = x
            em = atoms.get_potential_energy()
            assert -(ep - em) / (2 * h) == pytest.approx(F[i, a], abs=1e-5 * scale)
    atoms.positions = x0
    u0 = atoms.arrays["director"].copy()
    for i in range(G, len(atoms)):
        for a in range(3):
            es = []
            for sgn in (1, -1):
                u = u0.copy()
                u[i] = rotation_matrix(np.eye(3)[a], sgn * h) @ u0[i]
                atoms.arrays["director"] = u
                es.append(atoms.get_potential_energy())
            assert -(es[0] - es[1]) / (2 * h) == pytest.approx(T[i, a], abs=1e-5 * scale)
    atoms.arrays["director"] = u0


def test_newton_third_law_without_substrate():
    atoms = small_confined(substrate=False)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    scale = np.abs(F).max() * len(atoms)
    np.testing.assert_allclose(F.sum(0), 0, atol=1e-11 * scale)
    L = np.cross(atoms.positions, F).sum(0) + T.sum(0)
    np.testing.assert_allclose(L, 0, atol=1e-10 * scale)


def test_total_virial_is_minus_sum_x_f_without_substrate():
    atoms = small_confined(substrate=False)
    W = atoms.calc.get_property("virials", atoms)
    F = atoms.get_forces()
    np.testing.assert_allclose(W.sum(0), -np.einsum("ia,ib->ab", atoms.positions, F),
                               atol=1e-9 * np.abs(W).sum())


def _forbid(monkeypatch, module, names):
    import importlib
    mod = importlib.import_module(module)
    for name in names:
        def boom(*a, _n=name, **k):
            raise AssertionError(f"{module}.{_n} was evaluated")
        monkeypatch.setattr(mod, name, boom)


def test_scenes_evaluate_only_their_terms(monkeypatch):
    # G-I: no substrate kernel at all
    atoms = scenes.embedded(seed=0, gel_extent=14.0)
    assert atoms.calc.terms == ("cell_cell", "cell_gel", "gel_bonds", "gel_angles")
    _forbid(monkeypatch, "asefilm.kernels.substrate",
            ["cell_substrate_forces", "gel_substrate_forces", "substrate_friction_matrices",
             "substrate_friction_virial"])
    dyn = OverdampedDynamics(atoms, 10.0, seed=0, growth_speedup=1000)
    dyn.run(3)
    dyn.get_stresses()
    # free growth: no gel kernel, no substrate kernel
    _forbid(monkeypatch, "asefilm.kernels.cellgel", ["cellgel_forces", "build_cross_list"])
    _forbid(monkeypatch, "asefilm.kernels.gel", ["bond_forces", "angle_forces",
                                               "packed_angle_forces"])
    atoms = scenes.free_growth(seed=0)
    dyn = OverdampedDynamics(atoms, 10.0, seed=0, growth_speedup=1000)
    dyn.run(3)
    dyn.get_stresses()
    # forces alone never compute the virial
    calls = []
    orig = BiofilmCalculator.calculate

    def spy(self, atoms=None, properties=("energy",), system_changes=()):
        calls.append(tuple(properties))
        return orig(self, atoms, properties, system_changes)
    monkeypatch.setattr(BiofilmCalculator, "calculate", spy)
    dyn.run(3)
    assert all(p in (("forces",),) for p in calls)
    assert "virials" not in atoms.calc.results


def test_sandwiched_and_on_substrate_scenes():
    atoms = scenes.sandwiched(seed=2, gel_extent=(16.0, 16.0, 8.0))
    calc = atoms.calc
    assert set(calc.terms) == {"cell_cell", "cell_gel", "gel_bonds", "gel_angles",
                               "cell_substrate", "gel_substrate"}
    G = calc.gel.n_particles
    sp = atoms.arrays["species"]
    assert np.all(sp[:G] == GEL) and np.all(sp[G:] == CELL)
    # the gel is adhered to the glass: its bottom layer flat at the adhesive
    # equilibrium overlap, every other sphere clear of the glass
    from asefilm.gel import BOTTOM_LAYER, glass_equilibrium_overlap
    gp = calc.gel.params
    dstar = glass_equilibrium_overlap(calc.params, gp.R_gel)
    assert 0.05 < dstar < 0.06  # (pi Sigma1 R_gel / (2.5 E1 R_gel^1/2))^(2/3) = 0.054 um
    z = atoms.positions[:G, 2]
    bottom = z < gp.R_gel
    assert np.allclose(z[bottom], gp.R_gel - dstar, rtol=0, atol=1e-12)
    assert np.all(z[~bottom] >= gp.R_gel + BOTTOM_LAYER * gp.spacing)
    assert bottom.sum() > 0.2 * 16.0 * 16.0  # about 1/3 per um^2 of glass
    # at rest: no force on the gel (no sphere touches the founder, though
    # the vacated half ball is centred on the footprint, R below the
    # founder), and the gel's energy is that of its adhesive contacts (the
    # network is stress-free), E1 R^1/2 d*^5/2 - pi Sigma1 R (d* - e/2)
    # each, e the adhesion width
    onglass = BiofilmCalculator(calc.params, terms=["gel_bonds", "gel_angles",
                                                    "gel_substrate"], gel=calc.gel)
    gel_only = atoms.copy()
    gel_only.calc = onglass
    f = gel_only.get_forces()[:G]
    assert np.abs(f).max() < 1e-9
    assert np.abs(atoms.get_forces()[:G]).max() < 1e-9
    p = calc.params
    e_contact = p.E1 * np.sqrt(gp.R_gel) * dstar**2.5 - np.pi * p.Sigma1 * gp.R_gel * (
        dstar - 0.5 * p.adhesion_width)
    assert onglass.results["energies"][:G].sum() == pytest.approx(bottom.sum() * e_contact,
                                                                  rel=1e-9)
    cell = atoms.positions[G]
    assert cell[2] == pytest.approx(calc.params.R)
    d = np.linalg.norm(atoms.positions[:G] - cell, axis=1)
    assert d.min() > calc.params.R + calc.gel.params.R_gel
    a2 = scenes.sandwiched(seed=2, gel_extent=(16.0, 16.0, 8.0))
    assert np.array_equal(a2.positions, atoms.positions)
    ko = scenes.sandwiched(seed=2, gel_extent=(16.0, 16.0, 8.0), knockout="both")
    assert ko.calc.params.Sigma0 == 0 and ko.calc.params.gamma_cg == 0
    soft = scenes.sandwiched(seed=2, gel_extent=(16.0, 16.0, 8.0), E_gel=2e4,
                             soft_cylinder=(10.0, 4.0))
    k = soft.calc.gel.k_bond
    assert k.max() / k.min() == pytest.approx(10.0, rel=1e-12)
    sub = scenes.on_substrate(seed=0)
    assert sub.calc.terms == ("cell_cell", "cell_substrate")
    dyn = OverdampedDynamics(sub, 30.0, seed=0, growth_speedup=1e4)
    dyn.run_until(n_cells=2, max_steps=20000)
    dyn.run_until(time=dyn.time + 600.0)
    z = sub.positions[:, 2]
    assert dyn.n_cells == 2
    # the founder's daughters lie adhered, within the shell of the substrate
    assert np.all(np.abs(z - sub.calc.params.R) < sub.calc.params.shell)
    assert np.all(np.abs(sub.arrays["director"][:, 2]) < 0.2)


def test_lateral_compression_moves_the_anchors():
    atoms = scenes.embedded(seed=0, gel_extent=14.0)
    G = atoms.calc.gel.n_particles
    anchored = atoms.calc.gel.anchored
    x0 = atoms.positions[:G][anchored].copy()
    dyn = OverdampedDynamics(atoms, 5.0, seed=0, growth_speedup=1000, growth=False)
    dyn.callbacks.append(scenes.LateralCompression(atoms, strain=0.1, time=0.0, ramp=0.0))
    dyn.run(2)
    x = atoms.positions[:G][anchored]
    np.testing.assert_allclose(x[:, :2], 0.9 * x0[:, :2], rtol=1e-12)
    np.testing.assert_allclose(x[:, 2], x0[:, 2])


def test_bad_scene_input():
    with pytest.raises(ValueError, match=r"is too small: the vacated region"):
        scenes.embedded(seed=0, gel_extent=8.0)
    with pytest.raises(ValueError, match=r"^gel_extent must be a positive side in um or three "
                                         r"sides \(Lx, Ly, Lz\), got -5.0$"):
        scenes.embedded(seed=0, gel_extent=-5.0)
    with pytest.raises(ValueError, match=r"^knockout must be one of \[None, 'gel'\], got "
                                         r"'substrate'$"):
        scenes.embedded(seed=0, gel_extent=14.0, knockout="substrate")
    with pytest.raises(ValueError, match=r"^on_substrate has no gel; gel_extent must be None, "
                                         r"got 20.0$"):
        scenes.on_substrate(seed=0, gel_extent=20.0)
    with pytest.raises(ParameterError, match=r"^GelParameters.E_gel"):
        scenes.embedded(seed=0, gel_extent=14.0, E_gel=1e8)
    with pytest.raises(ParameterError, match=r"^Parameters.gamma_cg \(cell-gel adhesion energy, "
                                             r"pN/um\) = -1.0 is outside the allowed range "
                                             r"\[0.0, inf\)$"):
        Parameters(gamma_cg=-1.0)
    with pytest.raises(TypeError, match=r"^seed must be a non-negative int, got 1.5$"):
        scenes.sandwiched(seed=1.5)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("scene", ["embedded", "sandwiched"])
def test_no_gel_sphere_overlaps_the_founder(scene, seed):
    # G-II's vacated half ball is centred on the footprint, R below the
    # founder's centre: spheres by the founder's ends overlapped it by up to
    # 0.18 um (15 pN at t = 0, seed 2) before they were removed
    if scene == "embedded":
        atoms = scenes.embedded(seed=seed, gel_extent=12.0)
    else:
        atoms = scenes.sandwiched(seed=seed, gel_extent=(12.0, 12.0, 8.0))
    calc = atoms.calc
    G = calc.gel.n_particles
    assert len(atoms) == G + 1
    c = atoms.positions[G]
    u = atoms.arrays["director"][G]
    h = 0.5 * atoms.arrays["length"][G]
    q = atoms.positions[:G] - c
    s = np.clip(q @ u, -h, h)
    surface = np.linalg.norm(q - s[:, None] * u, axis=1) - atoms.arrays["radius"][G] \
        - atoms.arrays["radius"][:G]
    assert surface.min() >= 0, surface.min()
    gel_only = atoms.copy()
    gel_only.calc = BiofilmCalculator(calc.params, terms=["cell_gel"], gel=calc.gel)
    assert np.all(gel_only.get_forces()[G] == 0)
    assert np.all(gel_only.calc.get_property("torques", gel_only)[G] == 0)
    # the network is still stress-free and every sphere keeps a bond
    net = calc.gel
    assert np.all(np.bincount(net.bonds.ravel(), minlength=G) > 0)
    assert np.abs(net.compute(net.positions)["forces"]).max() < 1e-9


def _no_gel(monkeypatch):
    import asefilm.gel

    def boom(*a, **k):
        raise AssertionError("the gel was prepared before the arguments were checked")
    monkeypatch.setattr(asefilm.gel, "prepare_gel", boom)


E, S = scenes.embedded, scenes.sandwiched


@pytest.mark.parametrize("scene, kwargs, error, match", [
    (E, dict(far_field=2), ValueError, r"^far_field must be None or a confinement-error bound "
                                       r"in \(0, 1\), got 2$"),
    (E, dict(far_field=float("nan")), ValueError, r"^far_field .* got nan$"),
    (E, dict(far_field="0.05"), TypeError, r"^far_field .* got '0.05'$"),
    (E, dict(far_field=True), TypeError, r"^far_field .* got True$"),
    (S, dict(far_field=1.0), ValueError, r"^far_field .* got 1.0$"),
    (E, dict(skin=-1), ValueError, r"^skin must be a real number in \(0, 2R\] = \(0, 1.6\] "
                                   r"um, got -1$"),
    (S, dict(skin=float("nan")), ValueError, r"^skin .* got nan$"),
    (E, dict(skin=True), TypeError, r"^skin .* got True$"),
    (S, dict(skin="0.4"), TypeError, r"^skin .* got '0.4'$"),
    (S, dict(soft_cylinder=0.5), ValueError, r"^soft_cylinder must be None, a softening factor "
                                             r">= 1 \(radius 20 um\) or a pair \(factor >= 1, "
                                             r"radius > 0 um\), got 0.5$"),
    (S, dict(soft_cylinder=(10,)), ValueError, r"^soft_cylinder .* got \(10,\)$"),
    (S, dict(soft_cylinder=(10, 4, 99)), ValueError, r"^soft_cylinder .* got \(10, 4, 99\)$"),
    (S, dict(soft_cylinder=(10, -3)), ValueError, r"^soft_cylinder .* got \(10, -3\)$"),
    (S, dict(soft_cylinder=(10, float("nan"))), ValueError, r"^soft_cylinder .* got \(10, nan\)$"),
    (S, dict(soft_cylinder=True), TypeError, r"^soft_cylinder .* got True$"),
    (S, dict(soft_cylinder="10"), TypeError, r"^soft_cylinder .* got '10'$"),
    (S, dict(soft_cylinder=(10, "4")), TypeError, r"^soft_cylinder .* got \(10, '4'\)$"),
    (E, dict(E_gel="abc"), TypeError, r"^E_gel must be None or a real number \(Pa\), "
                                      r"got 'abc'$"),
    (S, dict(E_gel="2e4"), TypeError, r"^E_gel .* got '2e4'$"),
    (E, dict(E_gel=True), TypeError, r"^E_gel .* got True$"),
    (E, dict(E_gel=float("nan")), ParameterError, r"^GelParameters.E_gel"),
    (E, dict(gel_extent="abc"), TypeError, r"^gel_extent must be a positive side in um or three "
                                           r"sides \(Lx, Ly, Lz\), got 'abc'$"),
    (E, dict(gel_extent=True), TypeError, r"^gel_extent .* got True$"),
    (S, dict(gel_extent=(12, 12)), ValueError, r"^gel_extent .* got \(12, 12\)$"),
    (S, dict(gel_extent=(12, 12, "8")), TypeError, r"^gel_extent .* got \(12, 12, '8'\)$"),
    (E, dict(knockout=["gel"]), ValueError, r"^knockout must be one of \[None, 'gel'\], "
                                            r"got \['gel'\]$"),
    (S, dict(knockout={"gel": 1}), ValueError, r"^knockout must be one of \[None, 'substrate', "
                                               r"'gel', 'both'\], got \{'gel': 1\}$"),
    (E, dict(seed=-1), ValueError, r"^seed must be a non-negative int, got -1$"),
    (S, dict(seed=1.5), TypeError, r"^seed must be a non-negative int, got 1.5$"),
    (E, dict(seed=True), TypeError, r"^seed must be a non-negative int, got True$"),
    (E, dict(far_field_boundary=["fixed"]), ValueError, r"^far_field_boundary must be"),
    (S, dict(soft_cylinder=10.0), ValueError,
     r"^soft_cylinder radius 20 um does not fit gel_extent \(12.0, 12.0, 8.0\) um: .*; "
     r"allowed: radius < min\(Lx, Ly\)/2 - anchor_width = 4 um"),
])
def test_bad_gel_scene_arguments_are_refused_before_the_gel_is_prepared(
        monkeypatch, scene, kwargs, error, match):
    _no_gel(monkeypatch)
    ext = 12.0 if scene is E else (12.0, 12.0, 8.0)
    kw = dict(gel_extent=ext, **kwargs) if "gel_extent" not in kwargs else kwargs
    with pytest.raises(error, match=match):
        scene(**kw)


@pytest.mark.parametrize("scene, kwargs, error, match", [
    (scenes.free_growth, dict(seed=-1), ValueError, r"^seed must be a non-negative int, got -1$"),
    (scenes.free_growth, dict(seed=1.5), TypeError, r"^seed must be a non-negative int, got 1.5$"),
    (scenes.free_growth, dict(seed=True), TypeError,
     r"^seed must be a non-negative int, got True$"),
    (scenes.free_growth, dict(skin=True), TypeError, r"^skin must be a real number in"),
    (scenes.free_growth, dict(skin="0.4"), TypeError, r"^skin .* got '0.4'$"),
    (scenes.on_substrate, dict(seed=-1), ValueError, r"^seed must be a non-negative int"),
    (scenes.on_substrate, dict(skin=2.0), ValueError, r"^skin .* got 2.0$"),
    (scenes.on_substrate, dict(knockout=["substrate"]), ValueError,
     r"^knockout must be one of \[None, 'substrate'\], got \['substrate'\]$"),
])
def test_bad_scene_arguments_name_themselves(scene, kwargs, error, match):
    with pytest.raises(error, match=match):
        scene(**kwargs)


def test_the_default_soft_cylinder_needs_a_box_wider_than_44_um(monkeypatch):
    # the paper's 20 um cylinder covered 91 % of the bonds of the default
    # 36 um box, its anchored boundary layer included
    _no_gel(monkeypatch)
    with pytest.raises(ValueError, match=r"^soft_cylinder radius 20 um does not fit gel_extent "
                                         r"\(36.0, 36.0, 36.0\) um: it would soften the "
                                         r"anchored boundary layer \(width 2 um\); allowed: "
                                         r"radius < min\(Lx, Ly\)/2 - anchor_width = 16 um, or "
                                         r"lateral sides > 2 \(radius \+ anchor_width\) = 44 um$"):
        scenes.sandwiched(seed=0, soft_cylinder=10.0)
    with pytest.raises(ValueError, match=r"radius 6 um does not fit gel_extent \(16.0, 16.0"):
        scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 8.0), soft_cylinder=(10.0, 6.0))


def test_far_field_and_moduli_take_numpy_scalars():
    atoms = scenes.embedded(seed=np.int64(0), gel_extent=np.array([12.0, 12.0, 12.0]),
                            far_field=np.float32(0.05), E_gel=np.float64(2e3),
                            skin=np.float32(0.4))
    assert atoms.calc.active_region is not None
    assert atoms.info["far_field"] == pytest.approx(0.05, rel=1e-6)
    assert atoms.info["E_gel"] == 2e3
    soft = scenes.sandwiched(seed=0, gel_extent=(16.0, 16.0, 8.0),
                             soft_cylinder=np.array([10.0, 4.0]))
    assert soft.info["soft_cylinder"] == [10.0, 4.0]
