"""Growth, division and the overdamped integrator."""
import math

import numpy as np
import pytest

from asefilm import (BiofilmCalculator, Growth, OverdampedDynamics, Parameters,
                     SimulationUnstable, make_cells, scenes)
from asefilm.kernels.geometry import segment_distance2
from asefilm.reference import cellcell_reference

P = Parameters()


def single(L=None, rate=None, params=P):
    atoms = make_cells([[0, 0, 0]], [[1, 0, 0]], [params.L0 if L is None else L], params,
                       growth_rates=[rate or params.gamma0])
    atoms.calc = BiofilmCalculator(params)
    return atoms


@pytest.mark.parametrize("dt", [7.0, 60.0, 333.0])
def test_doubling_time_is_exact_for_any_step(dt):
    rate = 1.1 * P.gamma0
    atoms = single(rate=rate)
    dyn = OverdampedDynamics(atoms, dt, seed=0, noise=False, growth_speedup=1e6,
                             max_displacement=1.0)
    dyn.run_until(n_cells=2)
    expect = math.log((10 * P.R + 6 * P.L0) / (4 * P.R + 3 * P.L0)) / rate
    births = atoms.arrays["birth_time"]
    np.testing.assert_allclose(births, expect, rtol=1e-12)
    assert list(atoms.arrays["parent_id"]) == [0, 0]
    assert list(atoms.arrays["cell_id"]) == [1, 2]
    # daughters have grown exponentially since birth
    k = 4 * P.R / 3
    grown = (P.L0 + k) * np.exp(atoms.arrays["growth_rate"] * (dyn.time - expect)) - k
    np.testing.assert_allclose(atoms.arrays["length"], grown, rtol=1e-12)


def test_time_to_division_is_the_first_cell_to_reach_lmax():
    rates = [1.3 * P.gamma0, 0.9 * P.gamma0, 0.0]
    lengths = [P.L0, 0.5 * (P.L0 + P.Lmax), P.Lmax - 0.01]
    atoms = make_cells([[0, 0, 0], [5, 0, 0], [10, 0, 0]], [[1, 0, 0]] * 3, lengths, P,
                       growth_rates=rates)
    g = Growth(P, np.random.default_rng(0))
    k = 4 * P.R / 3
    each = [math.log((P.Lmax + k) / (L + k)) / r for L, r in zip(lengths[:2], rates[:2])]
    td = g.time_to_division(atoms)
    assert td == pytest.approx(min(each), rel=1e-12)  # the non-growing cell never divides
    assert g.time_to_division(atoms, after=td) == pytest.approx(max(each), rel=1e-12)
    assert g.time_to_division(atoms, after=max(each)) == math.inf
    # the division falls exactly there: none just before, one just after
    before = atoms.copy()
    assert g(before, 0.0, td * (1 - 1e-9)) == 0
    assert g(atoms, 0.0, td * (1 + 1e-9)) == 1
    assert Growth(P, np.random.default_rng(0), division=False).time_to_division(atoms) \
        == math.inf
    at_max = make_cells([[0, 0, 0]], [[1, 0, 0]], [P.Lmax + 0.1], P, growth_rates=[P.gamma0])
    assert g.time_to_division(at_max) == 0.0


def test_volume_grows_exponentially_when_division_is_blocked():
    atoms = single()
    g = atoms.arrays["growth_rate"][0]
    dyn = OverdampedDynamics(atoms, 100.0, seed=0, growth=Growth(P, np.random.default_rng(0),
                             division=False), noise=False, growth_speedup=1e6)
    dyn.run_until(time=6000.0)  # steps of up to 100 s, shortened by the growth bound
    V0 = np.pi * P.R**2 * (4 * P.R / 3 + P.L0)
    V = np.pi * P.R**2 * (4 * P.R / 3 + atoms.arrays["length"][0])
    assert len(atoms) == 1
    assert V == pytest.approx(V0 * math.exp(g * 6000.0), rel=1e-12)
    assert atoms.arrays["length"][0] > P.Lmax


def test_blocked_elongation_freezes_lengths():
    atoms = single()
    dyn = OverdampedDynamics(atoms, 100.0, seed=0, growth=Growth(P, np.random.default_rng(0),
                             elongation=False), noise=False)
    dyn.run(100)
    assert atoms.arrays["length"][0] == P.L0 and len(atoms) == 1


def test_division_fills_the_mother_extent_without_overlap():
    rng = np.random.default_rng(3)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    c = np.array([1.0, -2.0, 0.5])
    atoms = make_cells([c], [u], [P.Lmax], P, growth_rates=[P.gamma0])
    atoms.calc = BiofilmCalculator(P)
    g = Growth(P, np.random.default_rng(0))
    g(atoms, 0.0, 0.0)  # divide now, no growth after
    assert len(atoms) == 2
    x = atoms.positions
    L = atoms.arrays["length"]
    np.testing.assert_allclose(L, P.L0, rtol=1e-12)
    assert list(atoms.arrays["birth_time"]) == [0.0, 0.0]
    tips = [x[0] - (L[0] / 2 + P.R) * u, x[1] + (L[1] / 2 + P.R) * u]
    np.testing.assert_allclose(tips[0], c - (P.Lmax / 2 + P.R) * u, atol=1e-9)
    np.testing.assert_allclose(tips[1], c + (P.Lmax / 2 + P.R) * u, atol=1e-9)
    d = math.sqrt(segment_distance2(*x[0], *u, L[0] / 2, *x[1], *u, L[1] / 2))
    assert d == pytest.approx(2 * P.R, abs=1e-9)
    assert atoms.get_potential_energy() == pytest.approx(0.0, abs=1e-12)
    # every per-agent array of the appended daughter was set
    assert atoms.arrays["species"][1] == 0 and atoms.arrays["radius"][1] == P.R
    np.testing.assert_allclose(atoms.arrays["director"][1], u)
    assert atoms.info["next_cell_id"] == 3


def grow_colony(seed, n=40, **kw):
    atoms = scenes.free_growth(seed=seed)
    dyn = OverdampedDynamics(atoms, 20.0, seed=seed, growth_speedup=2000, **kw)
    dyn.run_until(n_cells=n)
    return atoms, dyn


def test_same_seed_same_trajectory_bit_for_bit():
    a, da = grow_colony(5)
    b, db = grow_colony(5)
    c, dc = grow_colony(6)
    assert da.nsteps == db.nsteps
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.arrays["director"], b.arrays["director"])
    assert np.array_equal(a.arrays["growth_rate"], b.arrays["growth_rate"])
    assert not (dc.nsteps == da.nsteps and np.array_equal(a.positions[:20], c.positions[:20]))


def test_divisions_in_a_dense_colony_never_reach_the_hard_core():
    atoms, dyn = grow_colony(2, n=80)
    ids = atoms.arrays["cell_id"]
    assert len(np.unique(ids)) == len(ids)
    assert len(atoms) >= 80
    # record the largest overlap right after each division for a while
    worst = []

    def watch():
        x, u, L = atoms.positions, atoms.arrays["director"], atoms.arrays["length"]
        dmin = np.inf
        for i in range(len(x)):
            for j in range(i + 1, len(x)):
                d2 = segment_distance2(*x[i], *u[i], L[i] / 2, *x[j], *u[j], L[j] / 2)
                dmin = min(dmin, d2)
        worst.append(2 * P.R - math.sqrt(dmin))
    n0 = dyn.ndivisions
    dyn.attach(watch, interval=10)
    dyn.run_until(time=dyn.time + 900.0)
    assert dyn.ndivisions > n0
    assert max(worst) < 2 * (P.R - P.Rc)


def test_overdamped_relaxation_of_a_pair_is_exact_euler():
    # two overlapping parallel rods, no growth, no noise: one Euler step by hand
    atoms = make_cells([[0, 0, 0], [0, 1.4, 0]], [[1, 0, 0], [1, 0, 0]], [2.0, 2.0])
    atoms.calc = BiofilmCalculator()
    F = atoms.get_forces()
    dyn = OverdampedDynamics(atoms, 1e-3, growth=False, noise=False, adaptive=False)
    x0 = atoms.positions.copy()
    dyn.run(1)
    np.testing.assert_allclose(atoms.positions, x0 + F * 1e-3 / P.eta0, rtol=1e-13)
    np.testing.assert_allclose(atoms.get_velocities(), F / P.eta0, rtol=1e-12)
    # energy decreases monotonically to zero (a gradient flow)
    E = [atoms.get_potential_energy()]
    for _ in range(200):
        dyn.run(1)
        E.append(atoms.get_potential_energy())
    assert np.all(np.diff(E) <= 0)
    assert E[-1] < 1e-3 * E[0]


def test_rotational_drag_is_eta0_L3_over_12():
    atoms = make_cells([[0, 0, 0]], [[1, 0, 0]], [2.0])
    atoms.calc = BiofilmCalculator()
    dyn = OverdampedDynamics(atoms, 1.0, growth=False, noise=False)
    v, w = dyn.velocities(np.array([[0.0, 0, 0]]), np.array([[0.0, 0, 3.0]]))
    assert w[0, 2] == pytest.approx(3.0 / (P.eta0 * 8.0 / 12.0), rel=1e-14)
    dyn2 = OverdampedDynamics(atoms, 1.0, growth=False, noise=False, growth_speedup=10)
    v, w = dyn2.velocities(np.array([[4.0, 0, 0]]), np.array([[0.0, 0, 3.0]]))
    assert w[0, 2] == pytest.approx(3.0 / (10 * P.eta0 * 8.0 / 12.0), rel=1e-14)
    assert v[0, 0] == pytest.approx(4.0 / (10 * P.eta0), rel=1e-14)


def test_total_stress_is_symmetric_in_overdamped_balance():
    atoms, dyn = grow_colony(1, n=30)
    W = dyn.get_virials()
    Wi = atoms.calc.get_property("virials", atoms)
    assert np.abs(Wi - Wi.transpose(0, 2, 1)).max() > 1e-6 * np.abs(Wi).max()
    np.testing.assert_allclose(W, W.transpose(0, 2, 1), atol=1e-12 * np.abs(W).max())
    S = dyn.get_stresses()
    V = BiofilmCalculator.agent_volumes(atoms)
    np.testing.assert_allclose(S * V[:, None, None], W)


def test_directors_stay_unit_and_kernels_match_reference_after_growth():
    atoms, dyn = grow_colony(3, n=50)
    np.testing.assert_allclose(np.linalg.norm(atoms.arrays["director"], axis=1), 1, atol=1e-14)
    E, F, T, W = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                    atoms.arrays["length"], P)
    np.testing.assert_allclose(atoms.get_forces(), F, rtol=1e-9, atol=1e-12)


def test_unstable_step_stops_with_a_clear_message():
    atoms = make_cells([[0, 0, 0], [0, 0.9, 0]], [[1, 0, 0], [1, 0, 0]], [2.0, 2.0])
    atoms.calc = BiofilmCalculator()
    dyn = OverdampedDynamics(atoms, 1.0, growth=False, noise=False, adaptive=False)
    with pytest.raises(SimulationUnstable) as exc:
        dyn.run(5)
    msg = str(exc.value)
    assert msg.startswith("step 0 (t = 0 s, dt = 1 s): agent ")
    assert "above max_displacement = 0.15 um" in msg
    assert "reduce timestep or raise growth_speedup" in msg
    assert np.all(np.isfinite(atoms.positions))


def test_bad_dynamics_arguments():
    atoms = single()
    with pytest.raises(ValueError, match=r"^timestep must be a positive finite time in s, got -1.0$"):
        OverdampedDynamics(atoms, -1)
    with pytest.raises(ValueError, match=r"^growth_speedup must be a finite number >= 1, got 0.5$"):
        OverdampedDynamics(atoms, 1.0, growth_speedup=0.5)
    with pytest.raises(ValueError, match=r"^run_until needs n_cells, time or max_steps$"):
        OverdampedDynamics(atoms, 1.0).run_until()
    atoms.calc = None
    with pytest.raises(TypeError, match=r"^atoms.calc must be an asefilm.BiofilmCalculator"):
        OverdampedDynamics(atoms, 1.0)


def test_run_until_stops_when_the_callback_returns_true():
    atoms = scenes.free_growth(seed=0)
    dyn = OverdampedDynamics(atoms, 60.0, seed=0, growth_speedup=1e3)
    seen = []

    def cb(d):
        seen.append((d.nsteps, d.time))
        return True if d.nsteps == 3 else None  # a progress callback returns None
    assert dyn.run_until(n_cells=100, callback=cb) == "callback"
    assert dyn.nsteps == 3 and [s for s, _ in seen] == [1, 2, 3]
    assert dyn.time == seen[-1][1]
    # anything but True (a truthy return of a progress function) does not stop
    assert dyn.run_until(max_steps=2, callback=lambda d: 1) == "steps"
    assert dyn.nsteps == 5


def test_daughters_born_past_lmax_divide_at_birth_and_grow_over_the_step():
    """A mother held back beyond 2 Lmax + 2R: her daughters are born past
    Lmax and divide at once; the granddaughters are born at the step's start
    and grow over the whole step (no time before the step, none lost)."""
    k = 4 * P.R / 3
    L = 2 * P.Lmax + 3 * P.R  # daughters of 0.5 L - R = Lmax + R/2
    atoms = make_cells([[0, 0, 0]], [[1, 0, 0]], [L], P, growth_rates=[P.gamma0])
    g = Growth(P, np.random.default_rng(0))
    t, dt = 1000.0, 10.0
    assert g(atoms, t, dt) == 3
    np.testing.assert_array_equal(atoms.arrays["birth_time"], t)
    L0 = 0.5 * (0.5 * L - P.R) - P.R
    grown = np.log((atoms.arrays["length"] + k) / (L0 + k)) / atoms.arrays["growth_rate"]
    np.testing.assert_allclose(grown, dt, rtol=1e-9)
    # a zero rate at exactly Lmax divides at once too (no 0/0)
    b = make_cells([[0, 0, 0]], [[1, 0, 0]], [P.Lmax], P, growth_rates=[0.0])
    with np.errstate(all="raise"):
        assert Growth(P, np.random.default_rng(0))(b, 0.0, 5.0) == 1
    np.testing.assert_array_equal(b.arrays["birth_time"], 0.0)
    assert np.all(np.isfinite(b.arrays["length"]))
