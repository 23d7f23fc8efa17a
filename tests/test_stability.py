"""Stability under stress: the paper's extreme moduli, overlaps up to the hard
core, steps far too large, divisions in a dense core, fuzzed degenerate
configurations through the kernels, and runs that go unstable.

Distances: two rods' cores touch when their centre segments come within
``2 Rc`` (overlap ``2 (R - Rc)`` = 0.6 um); the contact law switches from
shell to core at overlap ``R - Rc`` (0.3 um), for cell-gel contacts too.
The longer versions of these cases are in ``benchmarks/bench_stability.py``.
"""
import math
import re

import numpy as np
import pytest

from asefilm import (BiofilmCalculator, Growth, H5MDWriter, OverdampedDynamics, Parameters,
                     SimulationUnstable, make_cells, read_frame, scenes)
from asefilm.agents import CELL, GEL, cell_volumes
from asefilm.h5md import count_frames
from asefilm.integrators import EulerDynamics, HeunDynamics, ImplicitDynamics, ImplicitSolveError
from asefilm.kernels.cellgel import cell_gel
from asefilm.kernels.geometry import segment_distance2
from asefilm.reference import segment_distances_reference
from asefilm.kernels.substrate import cell_substrate
from asefilm.reference import cellcell_reference
from helpers import dense_rods, rotation_matrix

P = Parameters()
SHELL = P.R - P.Rc          # 0.3 um: the shell/core switch of the contact laws
CORE_GAP = 2 * P.Rc         # 1.0 um: segment distance at which two cores touch


# -------------------------------------------------------------------------------------- helpers
def segment_gaps(x, u, h):
    """Distances (um) between the centre segments of every pair ``i < j``:
    closest points as in :func:`asefilm.kernels.geometry.segment_closest`,
    vectorised (compared with it in :func:`test_gap_helper_matches_the_kernel_geometry`)."""
    i, j = np.triu_indices(len(x), 1)
    return i, j, segment_distances_reference(x[i], u[i], h[i], x[j], u[j], h[j])


def cell_gaps(atoms):
    cells = np.flatnonzero(atoms.arrays["species"] == CELL)
    return segment_gaps(atoms.positions[cells], atoms.arrays["director"][cells],
                        0.5 * atoms.arrays["length"][cells])


def min_cell_gap(atoms):
    g = cell_gaps(atoms)[2]
    return float(g.min()) if g.size else math.inf


def max_cell_gel_overlap(atoms):
    """Largest overlap ``R + R_gel - d`` (um) of a rod with a gel sphere."""
    sp = atoms.arrays["species"]
    c = np.flatnonzero(sp == CELL)
    g = np.flatnonzero(sp == GEL)
    x = atoms.positions
    u = atoms.arrays["director"][c]
    h = 0.5 * atoms.arrays["length"][c]
    d = x[g][None, :, :] - x[c][:, None, :]
    s = np.clip(np.einsum("cgk,ck->cg", d, u), -h[:, None], h[:, None])
    r = d - s[..., None] * u[:, None, :]
    dist = np.sqrt((r * r).sum(-1))
    rad = atoms.arrays["radius"]
    return float((rad[c][:, None] + rad[g][None, :] - dist).max())


def assert_sound(atoms):
    """Finite state, unit directors, unique ids."""
    assert np.all(np.isfinite(atoms.positions))
    cells = atoms.arrays["species"] == CELL
    u = atoms.arrays["director"][cells]
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    ids = atoms.arrays["cell_id"][cells]
    assert len(np.unique(ids)) == len(ids)
    assert np.all(np.isfinite(atoms.arrays["length"])) and np.all(atoms.arrays["length"] >= 0)


class Ledger:
    """Records every step's ``(t, dt)`` (a step callback) so that the growth
    of a run can be replayed without mechanics: a run that lost or duplicated
    a cell, or grew one wrongly, differs from the replay."""

    def __init__(self, atoms, growth_seed):
        self.initial = atoms.copy()
        self.seed = growth_seed
        self.steps = []

    def __call__(self, dyn, t, dt):
        self.steps.append((t, dt))

    def check(self, atoms, dyn):
        ref = self.initial.copy()
        g = Growth(dyn.params, np.random.default_rng(self.seed))
        for t, dt in self.steps:
            g(ref, t, dt)
        cells = atoms.arrays["species"] == CELL
        assert dyn.n_cells == int(np.sum(ref.arrays["species"] == CELL))
        assert dyn.ndivisions == g.ndivisions
        np.testing.assert_array_equal(atoms.arrays["cell_id"], ref.arrays["cell_id"])
        np.testing.assert_array_equal(atoms.arrays["parent_id"], ref.arrays["parent_id"])
        # the same operations on the same numbers: the same lengths bit for bit
        np.testing.assert_array_equal(atoms.arrays["length"], ref.arrays["length"])
        V = cell_volumes(atoms.arrays["length"][cells], atoms.arrays["radius"][cells]).sum()
        Vref = cell_volumes(ref.arrays["length"][cells], ref.arrays["radius"][cells]).sum()
        assert V == Vref


def run_with_ledger(atoms, make, growth_seed=11, until=None, steps=None, watch=None):
    """Build the dynamics with its own growth stream, record steps, run."""
    ledger = Ledger(atoms, growth_seed)
    dyn = make(atoms, Growth(atoms.calc.params, np.random.default_rng(growth_seed)))
    dyn.callbacks.append(ledger)
    if watch is not None:
        dyn.attach(watch, interval=1)
    if until is not None:
        dyn.run_until(time=until)
    else:
        dyn.run(steps)
    return dyn, ledger


def cluster(params=P, seed=3):
    """Eight rods close to division in a 2 x 2 x 2 block, side by side at
    1.5 um (shell overlap 0.1 um), tilted by about 0.01 rad, growing at
    gamma0: all divide within 146 s."""
    rng = np.random.default_rng(seed)
    x = np.array([[i * (params.Lmax + 2 * params.R + 0.05), j * 1.5, k * 1.5]
                  for i in range(2) for j in range(2) for k in range(2)], float)
    n = len(x)
    d = np.c_[np.ones(n), rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)]
    L = rng.uniform(params.Lmax - 0.2, params.Lmax - 0.01, n)
    atoms = make_cells(x, d, L, params, growth_rates=np.full(n, params.gamma0))
    atoms.calc = BiofilmCalculator(params)
    return atoms


def hard_core_packing(seed=0, n=80, box=6.0):
    """Random rods in a cube thinned until no two cores interpenetrate: the
    closest pair sits at the hard core (segment distance 2 Rc), many contacts
    are past the shell/core switch."""
    atoms = dense_rods(n=n, box=box, seed=seed)
    i, j, d = cell_gaps(atoms)
    keep = np.ones(len(atoms), bool)
    bad = d < CORE_GAP
    while True:
        m = bad & keep[i] & keep[j]
        if not m.any():
            break
        keep[np.argmax(np.bincount(np.r_[i[m], j[m]], minlength=len(atoms)))] = False
    out = make_cells(atoms.positions[keep], atoms.arrays["director"][keep],
                     atoms.arrays["length"][keep], P, seed=seed)
    out.calc = BiofilmCalculator(P)
    return out


def test_gap_helper_matches_the_kernel_geometry():
    atoms = dense_rods(n=40, box=5.0, seed=2)
    x, u, h = atoms.positions, atoms.arrays["director"], 0.5 * atoms.arrays["length"]
    x[1], u[1] = x[0] + 0.7 * u[0], u[0]          # a collinear pair
    x[3], u[3] = x[2] + [0, 0.5, 0], u[2]         # a parallel pair
    i, j, d = segment_gaps(x, u, h)
    ref = np.sqrt([segment_distance2(*x[a], *u[a], h[a], *x[b], *u[b], h[b])
                   for a, b in zip(i, j)])
    np.testing.assert_allclose(d, ref, rtol=0, atol=1e-13)


def test_hard_core_packing_is_what_it_claims():
    atoms = hard_core_packing()
    d = cell_gaps(atoms)[2]
    assert len(atoms) >= 20
    assert CORE_GAP <= d.min() < CORE_GAP + 0.02
    assert np.sum(d < 2 * P.R - SHELL) >= 10  # contacts past the switch


# --------------------------------------------------------------------------------------- moduli
MODULI = {"E0=100": dict(E0=100.0), "E0=5000": dict(E0=5000.0), "Ec=5e4": dict(Ec=5e4),
          "E0=5000,Ec=5e4": dict(E0=5000.0, Ec=5e4)}


def _scheme(name, c=1000.0):
    if name == "adaptive":
        return lambda a, g: OverdampedDynamics(a, 30.0, seed=1, growth=g, growth_speedup=c)
    if name == "heun":
        return lambda a, g: HeunDynamics(a, 30.0, seed=1, growth=g, growth_speedup=c)
    return lambda a, g: ImplicitDynamics(a, 10.0, seed=1, growth=g, growth_speedup=c)


@pytest.mark.parametrize("moduli,scheme", [(m, "adaptive") for m in MODULI]
                         + [("E0=5000,Ec=5e4", "heun"), ("E0=5000,Ec=5e4", "implicit")])
def test_extreme_cell_moduli_in_free_growth(moduli, scheme):
    params = P.replace(**MODULI[moduli])
    atoms = cluster(params)
    gaps = []
    dyn, ledger = run_with_ledger(atoms, _scheme(scheme), until=150.0,
                                  watch=lambda: gaps.append(min_cell_gap(atoms)))
    assert dyn.time == pytest.approx(150.0)
    assert dyn.n_cells == 16  # every cell divided once
    ledger.check(atoms, dyn)
    assert_sound(atoms)
    # the only forces are the drag of growth, c eta0 v ~ 2000 pN s/um x 3e-3 um/s
    # ~ 6 pN, below the 37 pN that takes a contact to the switch at E0 = 100 Pa:
    # no contact leaves the shell (the start has 0.17 um at most)
    assert 2 * P.R - min(gaps) < SHELL
    assert np.all(np.isfinite(dyn.get_stresses()))


def gel_founder(params, E_gel):
    """G-I in a 10 um gel block with the founder lengthened to L = 2 um, so
    that its caps overlap the nearest gel spheres by 0.18 um from the start."""
    atoms = scenes.embedded(params, seed=0, gel_extent=10.0, E_gel=E_gel)
    atoms.arrays["length"][-1] = 2.0
    return atoms


@pytest.mark.parametrize("E_gel,moduli,scheme", [
    (100.0, "paper", "adaptive"), (1e5, "paper", "adaptive"),
    (100.0, "E0=5000,Ec=5e4", "adaptive"), (1e5, "E0=5000,Ec=5e4", "adaptive"),
    (1e5, "E0=100", "adaptive"), (1e5, "E0=5000,Ec=5e4", "heun"),
    (100.0, "E0=100", "implicit")])
def test_extreme_gel_and_cell_moduli_in_gel(E_gel, moduli, scheme):
    params = P.replace(**MODULI.get(moduli, {}))
    atoms = gel_founder(params, E_gel)
    net = atoms.calc.gel
    G = net.n_particles
    x_anchor = atoms.positions[:G][net.anchored].copy()
    ov = []
    dyn, ledger = run_with_ledger(atoms, _scheme(scheme), steps=2 if scheme == "implicit" else 80,
                                  watch=lambda: ov.append(max_cell_gel_overlap(atoms)))
    ledger.check(atoms, dyn)
    assert_sound(atoms)
    assert ov[0] == pytest.approx(0.184, abs=1e-3)
    # the gel sphere may reach the cell's core: with E0 = 100 Pa the adhesion
    # (pi gamma_cg R_eq delta = 223 delta pN) beats the shell (236 delta^1.5
    # pN) and the contact settles in the core at 0.305 um.  Going 0.05 um into
    # the core takes 2.5 Ec R_eq^1/2 0.05^1.5 = 790 pN, far above any force here
    assert max(ov) < SHELL + 0.05
    np.testing.assert_array_equal(atoms.positions[:G][net.anchored], x_anchor)
    b = net.bonds
    xi = np.linalg.norm(atoms.positions[b[:, 0]] - atoms.positions[b[:, 1]], axis=1)
    # a single cell strains its neighbourhood by a fraction of its overlap
    assert np.max(np.abs(xi / net.rest_lengths - 1)) < 0.2
    assert np.all(np.isfinite(dyn.get_stresses()))


# -------------------------------------------------------------------- overlaps at the hard core
@pytest.mark.parametrize("geometry", ["side", "crossing", "caps"])
def test_adaptive_step_follows_a_hard_core_contact(geometry):
    """Two rods whose cores touch (segment distance exactly 2 Rc): the
    adaptive step falls to the core's stability limit, then grows back as
    the contact relaxes; the flow lowers the energy at every step."""
    x2, u2 = {"side": ([0, CORE_GAP, 0], [1, 0, 0]), "crossing": ([0, 0, CORE_GAP], [0, 1, 0]),
              "caps": ([2.0 + CORE_GAP, 0, 0], [1, 0, 0])}[geometry]
    atoms = make_cells([[0, 0, 0], x2], [[1, 0, 0], u2], [2.0, 2.0], P)
    atoms.calc = BiofilmCalculator(P)
    assert min_cell_gap(atoms) == pytest.approx(CORE_GAP, abs=1e-14)
    dyn = OverdampedDynamics(atoms, 1.0, growth=False, noise=False)
    K = atoms.calc.get_property("stiffness", atoms)
    lam = 2 * K * (1 + 3 / 2.0) / P.eta0
    dts, E = [], [atoms.get_potential_energy()]

    def watch():
        dts.append(dyn.last_dt)
        E.append(atoms.get_potential_energy())
    dyn.attach(watch, interval=1)
    dyn.run(1)
    # Gershgorin bound 1/lambda_max or the displacement cap, whichever is smaller
    assert dts[-1] <= 1.0 / lam.max() * (1 + 1e-12)
    assert dts[-1] < 1e-4
    dyn.run(199)
    assert np.all(np.diff(E) <= 0)
    assert dts[-1] == 1.0  # relaxed: the step is back at the timestep
    assert min_cell_gap(atoms) > 2 * P.R - 1e-3
    assert_sound(atoms)


def test_adaptive_step_relaxes_a_hard_core_packing():
    atoms = hard_core_packing()
    dyn = OverdampedDynamics(atoms, 30.0, growth=False, noise=False, growth_speedup=1000)
    dts, E = [], [atoms.get_potential_energy()]
    dyn.attach(lambda: (dts.append(dyn.last_dt), E.append(atoms.get_potential_energy())),
               interval=1)
    dyn.run(300)
    assert dts[1] < 1e-3 * 30.0     # the step fell (dts[0]: the state before any step)
    assert dts[-1] > 100 * dts[1]   # and recovered
    assert np.all(np.diff(E) <= 1e-12 * E[0])
    assert E[-1] < 1e-6 * E[0]
    assert min_cell_gap(atoms) > 2 * P.R - 1e-3
    assert_sound(atoms)


def euler_expected_message(atoms, dyn, dt):
    """The message of a fixed step that moves a point too far, computed here
    from the forces (no noise): agents ranked by ``(|v| + |omega| L/2) dt``."""
    F = atoms.get_forces()
    M = atoms.calc.get_property("torques", atoms)
    u = atoms.arrays["director"]
    L = atoms.arrays["length"]
    c = dyn.growth_speedup
    v = F / (c * P.eta0)
    Mp = M - np.einsum("ij,ij->i", M, u)[:, None] * u
    w = Mp / (c * P.eta0 * L[:, None] ** 3 / 12)
    disp = (np.linalg.norm(v, axis=1) + 0.5 * L * np.linalg.norm(w, axis=1)) * dt
    i = int(np.argmax(disp))
    order = np.argsort(-disp)[:5].tolist()
    return (f"step {dyn.nsteps} (t = {dyn.time:.6g} s, dt = {dt:.3g} s): agent {i} (cell id "
            f"{int(atoms.arrays['cell_id'][i])}) has a move of {disp[i]:.3g} um in one step, "
            f"above max_displacement = {dyn.max_displacement:.3g} um; |F| = "
            f"{np.linalg.norm(F[i]):.3g} pN, |M| = {np.linalg.norm(M[i]):.3g} pN um. Agents "
            f"most affected: {order}. The step is too large for the contact stiffness "
            f"(explicit limit dt < 2 c eta0/k): reduce timestep or raise growth_speedup.")


def test_fixed_step_far_too_large_at_the_hard_core_stops_with_the_agent_and_cause():
    atoms = hard_core_packing()
    x0 = atoms.positions.copy()
    dyn = EulerDynamics(atoms, 1.0, growth=False, noise=False)
    expect = euler_expected_message(atoms, dyn, 1.0)
    with pytest.raises(SimulationUnstable) as exc:
        dyn.run(3)
    assert str(exc.value) == expect
    assert dyn.nsteps == 0
    np.testing.assert_array_equal(atoms.positions, x0)


def test_implicit_step_converges_out_of_the_hard_core():
    """Backward Euler at 1000x the core's stability limit: the step is halved
    until it moves no point farther than the shell, then converges."""
    atoms = hard_core_packing()
    E0 = atoms.get_potential_energy()
    dyn = ImplicitDynamics(atoms, 30.0, growth=False, noise=False, growth_speedup=1000,
                           explicit_below=0.0)
    dyn.run(1)
    assert dyn.last_residual <= dyn.ftol
    assert dyn.last_dt < 30.0  # halved
    assert dyn.nexplicit == 0
    assert atoms.get_potential_energy() < 0.5 * E0
    assert min_cell_gap(atoms) > CORE_GAP
    assert_sound(atoms)


def test_implicit_hands_a_fast_rearrangement_to_explicit_steps_and_resumes():
    """Halved below explicit_below, the step is taken by the explicit scheme
    (a gradient flow: the energy falls at every step), and the implicit steps
    resume from 2 explicit_below once every point is slow."""
    atoms = hard_core_packing()
    assert ImplicitDynamics(atoms, 30.0).explicit_below == 0.0  # off by default
    dyn = ImplicitDynamics(atoms, 30.0, growth=False, noise=False, growth_speedup=1000,
                           explicit_below=30.0 / 64)
    energies = [atoms.get_potential_energy()]
    resumed = None
    for k in range(400):
        dyn.run(1)
        energies.append(atoms.get_potential_energy())
        if dyn.nexplicit and not dyn._explicit:
            resumed = k
            break
    assert dyn.nexplicit > 0
    assert resumed is not None, "never went back to implicit steps"
    assert np.all(np.diff(energies) <= 1e-9 * energies[0])
    dyn.run(1)  # the first implicit step after the explicit ones
    assert dyn.last_dt == pytest.approx(2 * dyn.explicit_below)
    assert dyn.last_residual <= dyn.ftol
    assert min_cell_gap(atoms) > CORE_GAP
    assert_sound(atoms)
    with pytest.raises(ValueError, match="explicit_below"):
        ImplicitDynamics(atoms, 30.0, explicit_below=30.0)


def _packing_state():
    a = hard_core_packing()
    return a, a.positions.copy(), a.arrays["director"].copy()


FAILING = {
    "adaptive-floor": lambda a: OverdampedDynamics(a, 1.0, growth=False, noise=False,
                                                   min_timestep=0.5),
    "euler": lambda a: EulerDynamics(a, 1.0, growth=False, noise=False),
    "implicit": lambda a: ImplicitDynamics(a, 1.0, growth=False, noise=False, maxiter=2,
                                           min_timestep=0.5),
    "heun": lambda a: HeunDynamics(a, 1.0, growth=False, noise=False, adaptive=False),
}


@pytest.mark.parametrize("scheme", [
    "adaptive-floor", "euler", "implicit", "heun"])
def test_a_failed_step_leaves_the_last_good_state(scheme):
    atoms, x0, u0 = _packing_state()
    dyn = FAILING[scheme](atoms)
    with pytest.raises(ImplicitSolveError if scheme == "implicit" else SimulationUnstable,
                       match=r"^step 0 \(t = 0 s"):
        dyn.run(1)
    np.testing.assert_array_equal(atoms.positions, x0)
    np.testing.assert_array_equal(atoms.arrays["director"], u0)


def test_stable_step_below_the_floor_names_the_stiffest_agent():
    atoms = hard_core_packing()
    dyn = OverdampedDynamics(atoms, 1.0, growth=False, noise=False, min_timestep=0.5)
    K = atoms.calc.get_property("stiffness", atoms)
    L = atoms.arrays["length"]
    lam = 2 * K * (1 + 3 / L) / P.eta0
    i = int(np.argmax(lam))
    v, w = dyn.velocities(atoms.get_forces(), atoms.calc.get_property("torques", atoms))
    speed = np.linalg.norm(v, axis=1) + 0.5 * L * np.linalg.norm(w, axis=1)
    dt = min(1.0, 1.0 / lam.max(), 0.5 * dyn.max_displacement / speed.max())
    assert dt == 1.0 / lam.max()  # the stiffness bound is the one that binds here
    with pytest.raises(SimulationUnstable) as exc:
        dyn.run(1)
    assert str(exc.value) == (
        f"step 0 (t = 0 s): the stable step {dt:.3g} s fell below min_timestep = 0.5 s, set by "
        f"agent {i} (cell id {i}): it has contact stiffness {K[i]:.3g} pN/um: overlaps deep in "
        f"the hard core.")


def test_stable_step_below_the_floor_names_the_agent_of_the_bound_that_binds():
    """The speed bound, then the growth bound, each named with its agent."""
    atoms = make_cells([[0, 0, 0], [0, 5.0, 0], [0, 10.0, 0]], [[1, 0, 0]] * 3, 2.0, P,
                       growth_rates=[P.gamma0] * 3)
    atoms.calc = BiofilmCalculator(P)
    dyn = OverdampedDynamics(atoms, 1.0, noise=False, min_timestep=0.5)
    speed = np.array([0.0, 10.0, 1.0])  # agent 1 at 10 um/s: dt = 0.075 s
    with pytest.raises(SimulationUnstable, match=re.escape(
            "set by agent 1 (cell id 1): its fastest point moves at 10 um/s (contact "
            "stiffness 0 pN/um): forces out of bounds.")):
        dyn.stable_timestep(speed=speed)
    atoms.arrays["growth_rate"][2] = 1.0  # tips at 1 * (L + 4R/3) um/s
    tip = 2.0 + 4 * P.R / 3
    with pytest.raises(SimulationUnstable, match=re.escape(
            f"set by agent 2 (cell id 2): its length grows at {tip:.3g} um/s (growth rate 1 "
            f"1/s): a growth rate out of bounds.")):
        dyn.stable_timestep(speed=np.zeros(3))


def test_public_stable_timestep_without_speed_reports_the_floor():
    atoms = hard_core_packing()
    dyn = OverdampedDynamics(atoms, 1.0, growth=False, noise=False, min_timestep=0.5)
    with pytest.raises(SimulationUnstable, match=r"^step 0 \(t = 0 s\): the stable step "):
        dyn.stable_timestep()


# -------------------------------------------------------------------------- steps far too large
@pytest.mark.parametrize("scheme", ["adaptive", "heun", "implicit", "euler"])
def test_a_step_far_too_large_never_gives_nan_or_loses_cells(scheme):
    """A timestep of 1e4 s, 3.7 doubling times: every scheme either runs or
    stops with a SimulationUnstable naming the step; nothing is NaN and the
    cells are exactly those of the growth law (count, ids, lengths, volume)."""
    make = {"adaptive": lambda a, g: OverdampedDynamics(a, 1e4, seed=1, growth=g,
                                                         growth_speedup=1000),
            "heun": lambda a, g: HeunDynamics(a, 1e4, seed=1, growth=g, growth_speedup=1000),
            "implicit": lambda a, g: ImplicitDynamics(a, 1e4, seed=1, growth=g,
                                                      growth_speedup=1000, maxiter=50,
                                                      min_timestep=1.0),
            "euler": lambda a, g: EulerDynamics(a, 1e4, seed=1, growth=g,
                                                growth_speedup=1000)}[scheme]
    atoms = scenes.free_growth(seed=2)
    ledger = Ledger(atoms, 11)
    dyn = make(atoms, Growth(P, np.random.default_rng(11)))
    dyn.callbacks.append(ledger)
    try:
        dyn.run(4)
    except SimulationUnstable as exc:
        assert re.match(rf"^step {dyn.nsteps} \(t = {dyn.time:.6g} s", str(exc))
    assert dyn.nsteps >= 1
    ledger.check(atoms, dyn)
    assert_sound(atoms)


def test_adaptive_step_bounds_growth_per_step():
    atoms = scenes.free_growth(seed=2)
    dyn = OverdampedDynamics(atoms, 1e4, seed=1, growth_speedup=1000)
    dyn.run(1)
    assert min_cell_gap(atoms) >= CORE_GAP


def test_large_timestep_in_a_growing_cluster_adapts():
    atoms = cluster()
    gaps = []
    dyn, ledger = run_with_ledger(
        atoms, lambda a, g: OverdampedDynamics(a, 1e3, seed=1, growth=g, growth_speedup=1000),
        until=150.0, watch=lambda: gaps.append(min_cell_gap(atoms)))
    ledger.check(atoms, dyn)
    assert dyn.n_cells == 16
    assert 2 * P.R - min(gaps) < SHELL
    assert_sound(atoms)


# -------------------------------------------------------------------- divisions in a dense core
def dense_block(seed=0, shape=(3, 3, 4), L=P.Lmax - 1e-6):
    """36 aligned rods of length L (default Lmax - 1e-6 um) packed side by side at 1.45 um
    (shell overlap 0.15 um) and cap to cap with 0.1 um overlap, tilted by
    about 0.02 rad: a dense core where every cell divides in the same step."""
    rng = np.random.default_rng(seed)
    ax = L + 2 * P.R - 0.1
    g = np.array([(i, j, k) for i in range(shape[0]) for j in range(shape[1])
                  for k in range(shape[2])], float)
    x = np.c_[g[:, 0] * ax + (g[:, 1] % 2) * 0.5 * ax, 1.45 * g[:, 1], 1.45 * g[:, 2]]
    x -= x.mean(0)
    n = len(x)
    u = np.c_[np.ones(n), rng.normal(0, 0.02, n), rng.normal(0, 0.02, n)]
    atoms = make_cells(x, u, np.full(n, L), P, seed=seed)
    atoms.calc = BiofilmCalculator(P)
    return atoms


def test_simultaneous_divisions_never_deepen_an_overlap():
    """Daughters lie inside their mother's spherocylinder: after 36 divisions
    at once no pair is closer than its mothers were, sisters just touch."""
    atoms = dense_block(L=P.Lmax)  # all due now: a step of length 0 divides them
    n0 = len(atoms)
    mi, mj, mgap = cell_gaps(atoms)
    before = dict(zip(zip(mi, mj), mgap))
    ids0 = atoms.arrays["cell_id"].copy()
    g = Growth(P, np.random.default_rng(0))
    assert g(atoms, 0.0, 0.0) == n0
    assert len(atoms) == 2 * n0
    assert_sound(atoms)
    slot = {int(k): s for s, k in enumerate(ids0)}
    mother = np.array([slot[int(p)] for p in atoms.arrays["parent_id"]])
    i, j, d = cell_gaps(atoms)
    for a, b, dist in zip(i, j, d):
        ma, mb = sorted((mother[a], mother[b]))
        if ma == mb:
            assert dist == pytest.approx(2 * P.R, abs=1e-9)
        else:
            assert dist >= before[(ma, mb)] - 1e-12
    # (L0 + 4R/3) e^0 - 4R/3: round-off of two operations on numbers ~2
    np.testing.assert_allclose(atoms.arrays["length"], P.L0, rtol=0, atol=1e-15)


def test_divisions_in_a_dense_core_stay_out_of_the_hard_core():
    atoms = dense_block()
    start = 2 * P.R - min_cell_gap(atoms)
    assert 0.15 < start < SHELL
    gaps = []
    dyn, ledger = run_with_ledger(
        atoms, lambda a, g: OverdampedDynamics(a, 30.0, seed=1, growth=g, growth_speedup=1000),
        steps=1, watch=lambda: gaps.append(min_cell_gap(atoms)))
    assert dyn.ndivisions == 36  # all at once, in the first step
    dyn.run_until(time=150.0)
    ledger.check(atoms, dyn)
    assert dyn.n_cells == 72
    assert_sound(atoms)
    # relaxation (eta0 c/k ~ 10 s at c = 1000) is faster than growth pushes, so
    # no overlap ever exceeds the start's
    assert 2 * P.R - min(gaps) <= start + 1e-9
    assert np.all(np.isfinite(dyn.get_stresses()))


# -------------------------------------------------------------------------- fuzzing the kernels
def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def degenerate_rods(seed, n=12):
    """Random rods (lengths 0, 1e-9, 0.5..3.6 and 12 um) and, for each, a
    degenerate partner: an identical or antiparallel twin, a coaxial shifted
    one, one crossing it at its centre or 1e-13 um off, a nearly parallel one
    (1e-7 rad), a sphere deep inside it, a collinear one cap to cap, or its
    centre moved by 1e-11 um."""
    rng = np.random.default_rng(seed)
    X, U, L = [], [], []

    def add(x, u, l):
        X.append(np.asarray(x, float))
        U.append(_unit(u))
        L.append(float(l))
    for _ in range(n):
        add(rng.uniform(-2.5, 2.5, 3), rng.normal(size=3),
            rng.choice([0.0, 1e-9, rng.uniform(0.5, 3.6), 12.0]))
    for k in range(n):
        x, u, l = X[k], U[k], L[k]
        perp = _unit(np.cross(u, [0.3, 0.1, 1.0]))
        kind = k % 9
        if kind == 0:
            add(x, u, l)
        elif kind == 1:
            add(x, -u, l)
        elif kind == 2:
            add(x + 0.3 * u, u, l + 0.5)
        elif kind == 3:
            add(x, np.cross(u, rng.normal(size=3)), rng.uniform(0, 3))
        elif kind == 4:
            add(x + 1e-13 * perp, perp, 2.0)
        elif kind == 5:
            add(x + 0.5 * l * u + rng.uniform(0, 0.05) * perp, u + 1e-7 * rng.normal(size=3),
                rng.uniform(0, 3))
        elif kind == 6:
            add(x + rng.uniform(0, 0.01, 3), rng.normal(size=3), 0.0)
        elif kind == 7:
            add(x + (l + 2 * P.R) * u, u, l)
        else:
            add(x + 1e-11 * _unit(rng.normal(size=3)), rng.normal(size=3), l)
    return np.array(X), np.array(U), np.array(L)


def _rods(X, U, L, params=P):
    a = make_cells(X, U, L, params)
    a.calc = BiofilmCalculator(params)
    c = a.calc
    return (c.get_property("energies", a), c.get_property("forces", a),
            c.get_property("torques", a), c.get_property("virials", a),
            c.get_property("stiffness", a))


def _axial(W):
    return np.stack([W[..., 1, 2] - W[..., 2, 1], W[..., 2, 0] - W[..., 0, 2],
                     W[..., 0, 1] - W[..., 1, 0]], -1)


@pytest.mark.parametrize("eps", [0.0, P.closest_point_eps])
@pytest.mark.parametrize("seed", range(6))
def test_fuzz_cell_cell_degenerate_configurations(seed, eps):
    """With the paper's closest points (eps = 0) and the regularised ones."""
    X, U, L = degenerate_rods(seed)
    prm = P.replace(closest_point_eps=eps)
    E, F, T, W, K = _rods(X, U, L, prm)
    for a in (E, F, T, W, K):
        assert np.all(np.isfinite(a))
    assert np.all(E >= 0) and np.all(K >= 0)
    sc = np.abs(F).max()
    assert sc > 1e4  # contacts deep inside the core are present
    n = len(X)
    # Newton's third law and angular momentum: round-off of n sums of sc
    np.testing.assert_allclose(F.sum(0), 0, atol=1e-14 * sc * n)
    np.testing.assert_allclose(np.cross(X, F).sum(0) + T.sum(0), 0, atol=1e-13 * sc * n)
    # each agent's virial: antisymmetric part = its torque, torque normal to the rod
    np.testing.assert_allclose(_axial(W), T, atol=1e-14 * sc * n)
    np.testing.assert_allclose(np.einsum("ij,ij->i", T, U), 0, atol=1e-14 * sc * n)
    np.testing.assert_allclose(T[L == 0], 0, atol=0)
    # the brute-force reference (its own closest points, the same fallback normal)
    Er, Fr, Tr, Wr = cellcell_reference(X, U, L, prm)
    assert E.sum() == pytest.approx(Er, rel=1e-13)
    np.testing.assert_allclose(F, Fr, atol=1e-11 * sc)
    np.testing.assert_allclose(T, Tr, atol=1e-11 * sc)
    np.testing.assert_allclose(W, Wr, atol=1e-11 * sc)
    # energies do not depend on the agents' order or on the sign of a director
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    flip = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
    E2 = _rods(X[perm], U[perm] * flip[perm], L[perm], prm)[0]
    np.testing.assert_allclose(E2, E[perm], rtol=1e-12, atol=1e-12 * E.max())


@pytest.mark.parametrize("seed", range(4))
def test_fuzz_cell_cell_symmetries_without_singular_contacts(seed):
    """Away from intersecting axes (where any normal is valid) the results
    are equivariant under a permutation of the agents and invariant under
    n -> -n of any rod, with deep core overlaps and extreme aspect ratios."""
    rng = np.random.default_rng(100 + seed)
    n = 30
    X = rng.uniform(-2.5, 2.5, (n, 3))
    U = rng.normal(size=(n, 3))
    U /= np.linalg.norm(U, axis=1)[:, None]
    L = rng.choice([0.0, 1e-6, 0.05, 1.0, 3.6, 15.0], n)
    assert segment_gaps(X, U, 0.5 * L)[2].min() > 1e-6
    E, F, T, W, K = _rods(X, U, L)
    assert (2 * P.R - segment_gaps(X, U, 0.5 * L)[2]).max() > 1.0  # deep in the core
    perm = rng.permutation(n)
    flip = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
    E2, F2, T2, W2, K2 = _rods(X[perm], U[perm] * flip[perm], L[perm])
    sc = np.abs(F).max()
    np.testing.assert_allclose(E2, E[perm], rtol=1e-12, atol=1e-14 * E.max())
    np.testing.assert_allclose(F2, F[perm], atol=1e-11 * sc)
    np.testing.assert_allclose(T2, T[perm], atol=1e-11 * sc)
    np.testing.assert_allclose(W2, W[perm], atol=1e-11 * sc)
    np.testing.assert_allclose(K2, K[perm], rtol=1e-9)


def degenerate_gel(seed):
    """Rods of lengths 0 .. 12 um with spheres on their centre, on an end
    point, 1e-13 um from the other end, on the axis beyond a cap, 0.01 um
    off the centre (deep in the core), and at random."""
    rng = np.random.default_rng(seed)
    n = 8
    xr = rng.uniform(-2, 2, (n, 3))
    ur = rng.normal(size=(n, 3))
    ur /= np.linalg.norm(ur, axis=1)[:, None]
    Lr = np.array([0.0, 1e-9, 1.0, 3.6, 12.0, 2.0, 0.0, 2.5])
    ys = []
    for i in range(n):
        h = Lr[i] / 2
        ys += [xr[i], xr[i] + h * ur[i], xr[i] - (h + 1e-13) * ur[i], xr[i] + (h + 0.5) * ur[i],
               xr[i] + 0.01 * _unit(np.cross(ur[i], [1.0, 0, 0])), xr[i] + rng.normal(size=3)]
    ys = np.array(ys)
    return xr, ur, Lr, ys, rng.uniform(0.5, 1.2, len(ys))


@pytest.mark.parametrize("gamma", [0.0, 80.0])
@pytest.mark.parametrize("seed", range(3))
def test_fuzz_cell_gel_degenerate_configurations(seed, gamma):
    xr, ur, Lr, ys, rs = degenerate_gel(seed)
    er, es, fr, fs, tr, wr, ws, nc = cell_gel(xr, ur, Lr, np.full(len(xr), P.R), ys, rs,
                                              E0=P.E0, Ec=P.Ec, Rc=P.Rc, gamma_cg=gamma)
    for a in (er, es, fr, fs, tr, wr, ws):
        assert np.all(np.isfinite(a))
    assert nc >= 5 * len(xr)
    sc = np.abs(fr).max()
    m = nc
    np.testing.assert_allclose(fr.sum(0) + fs.sum(0), 0, atol=1e-14 * sc * m)
    np.testing.assert_allclose(np.cross(xr, fr).sum(0) + tr.sum(0) + np.cross(ys, fs).sum(0), 0,
                               atol=1e-13 * sc * m)
    # a sphere takes no torque: its virial is symmetric; a rod's antisymmetric part is its torque
    np.testing.assert_allclose(ws, ws.transpose(0, 2, 1), atol=1e-14 * sc * m)
    np.testing.assert_allclose(_axial(wr), tr, atol=1e-14 * sc * m)
    np.testing.assert_allclose(tr[Lr == 0], 0, atol=0)
    assert er.sum() == pytest.approx(es.sum(), rel=1e-13)
    if gamma == 0:  # repulsive only
        assert np.all(er >= 0) and np.all(es >= 0)


def degenerate_substrate():
    """Rods vertical (both ways), flat, tilted by 1e-9 and 1e-7 rad from flat
    or vertical, sunk below the plane, of lengths 1e-9 .. 12 um."""
    x = np.array([[0.1, 0.2, 0.8], [0.0, 0.0, 0.5], [1.0, -1.0, 0.0], [0.3, 0.0, -0.5],
                  [0.0, 0.4, -3.0], [2.0, 2.0, 0.79999], [0.0, 0.0, 1e-9], [-1.0, 0.5, 0.3],
                  [0.5, 0.5, 1.5]])
    u = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], _unit([1, 0, 1e-9]),
                  _unit([1, 1, 1]), _unit([0, 1e-7, 1]), _unit([1, 0, 1e-7]), [0, 0, 1]], float)
    L = np.array([2.0, 1.0, 1e-9, 3.6, 12.0, 2.0, 2.0, 0.5, 2.0])
    return x, u, L


@pytest.mark.parametrize("Sigma0", [0.0, 10.0])
def test_fuzz_substrate_degenerate_configurations(Sigma0):
    x, u, L = degenerate_substrate()
    r = np.full(len(x), P.R)

    def sub(x, u):
        return cell_substrate(x, u, L, r, E0=P.E0, Sigma0=Sigma0)
    e, f, t, w, touch = sub(x, u)
    for a in (e, f, t, w):
        assert np.all(np.isfinite(a))
    below = x[:, 2] - 0.5 * L * np.abs(u[:, 2]) < P.R
    np.testing.assert_array_equal(touch, below)
    np.testing.assert_array_equal(f[:, :2], 0)
    np.testing.assert_allclose(t[:, 2], 0, atol=0)
    if Sigma0 == 0:  # pure contact: repulsive, energy >= 0
        assert np.all(e >= 0) and np.all(f[touch, 2] > 0)
    # a rod is the same rod with its director reversed
    e2, f2, t2, w2, _ = sub(x, -u)
    np.testing.assert_allclose(e2, e, rtol=1e-12, atol=0)
    np.testing.assert_allclose(f2, f, rtol=1e-12, atol=0)
    np.testing.assert_allclose(t2, t, rtol=1e-9, atol=1e-12 * np.abs(t).max())
    # exact derivatives at the degenerate orientations (central differences,
    # step 1e-6 um or rad: error ~ h^2 E''' plus round-off 1e-16 E/h)
    h = 1e-6
    sc = np.abs(f).max() + np.abs(t).max()
    for k in np.flatnonzero(touch):
        dz = np.zeros_like(x)
        dz[k, 2] = h
        fd = -(sub(x + dz, u)[0][k] - sub(x - dz, u)[0][k]) / (2 * h)
        assert fd == pytest.approx(f[k, 2], abs=1e-6 * sc)
        for a in range(2):
            up, um = u.copy(), u.copy()
            up[k] = rotation_matrix(np.eye(3)[a], h) @ u[k]
            um[k] = rotation_matrix(np.eye(3)[a], -h) @ u[k]
            fd = -(sub(x, up)[0][k] - sub(x, um)[0][k]) / (2 * h)
            assert fd == pytest.approx(t[k, a], abs=1e-6 * sc)


@pytest.mark.xfail(strict=True, reason=(
    "eq. (7) is integrated along the centre segment, so a cell of length 0 (a "
    "sphere) overlapping the substrate gets no contact at all: touch False, no force"))
def test_substrate_pushes_a_zero_length_cell_out():
    e, f, t, w, touch = cell_substrate([[0.0, 0.0, 0.5]], [[0.0, 0.0, 1.0]], [0.0], [P.R],
                                       E0=P.E0, Sigma0=0.0)
    assert touch[0] and f[0, 2] > 0


def test_fuzz_gel_network_with_collapsed_and_crossing_agents():
    """A small network with spheres collapsed onto their neighbours (zero-length
    bonds, collinear and folded angles), rods through it (one along a bond,
    one of length 0 on a sphere): every term finite, Newton's third law, zero
    total moment, and a total virial whose antisymmetric part is the rods' torque."""
    from asefilm.gel import GelParameters, prepare_gel
    net = prepare_gel(GelParameters(E_gel=1e5), (9.0, 9.0, 9.0), seed=4, vacate_radius=0.0)
    rng = np.random.default_rng(4)
    x = net.positions + rng.normal(scale=0.2, size=net.positions.shape)
    b = net.bonds[rng.choice(len(net.bonds), 20, replace=False)]
    x[b[:10, 1]] = x[b[:10, 0]]                           # zero-length bonds
    a3 = net.angles[rng.choice(len(net.angles), 10, replace=False)]
    x[a3[:5, 2]] = 2 * x[a3[:5, 1]] - x[a3[:5, 0]]        # straight angles
    x[a3[5:, 2]] = x[a3[5:, 0]]                           # folded angles
    net.positions = x
    k = b[12]
    cx = [0.5 * (x[k[0]] + x[k[1]]), x[b[13, 0]], [0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]
    cu = [x[k[1]] - x[k[0]] + 1e-3, [0, 0, 1.0], [1.0, 1, 0], [0.0, 1, 0]]
    cells = make_cells(cx, cu, [2.0, 0.0, 12.0, 1e-9], P)
    atoms = net.to_atoms() + cells
    atoms.calc = BiofilmCalculator(P, gel=net)
    calc = atoms.calc
    F = atoms.get_forces()
    T = calc.get_property("torques", atoms)
    W = calc.get_property("virials", atoms)
    E = calc.get_property("energies", atoms)
    for arr in (F, T, W, E, calc.get_property("stiffness", atoms)):
        assert np.all(np.isfinite(arr))
    assert calc.stats["gel_contacts"] >= 10
    X = atoms.positions
    sc = np.abs(F).max()
    n = len(atoms)
    np.testing.assert_allclose(F.sum(0), 0, atol=1e-14 * sc * n)
    np.testing.assert_allclose(np.cross(X, F).sum(0) + T.sum(0), 0, atol=1e-13 * sc * n)
    Wt = W.sum(0)
    np.testing.assert_allclose(Wt, -np.einsum("ia,ib->ab", X, F), atol=1e-13 * sc * n)
    np.testing.assert_allclose(_axial(Wt), T.sum(0), atol=1e-13 * sc * n)


# --------------------------------------------------------------------- a run that goes unstable
def _near_division():
    # one cell that divides after about 10 steps of 5 s
    k = 4 * P.R / 3
    L = (P.Lmax + k) * math.exp(-P.gamma0 * 52.0) - k
    atoms = make_cells([[0, 0, 0]], [[1, 0, 0]], [L], P, growth_rates=[P.gamma0])
    atoms.calc = BiofilmCalculator(P)
    atoms.info["scene"] = "near-division"
    atoms.info["seed"] = 0
    return atoms


@pytest.mark.parametrize("scheme", ["euler", "adaptive-floor"])
def test_unstable_run_names_step_agent_and_cause_and_leaves_a_readable_file(tmp_path,
                                                                           scheme):
    """After the division the daughters' contact stiffens past what a 5 s step
    allows at c = 1: the run stops, and every frame written before is intact."""
    from asefilm.analysis import open_trajectory
    atoms = _near_division()
    if scheme == "euler":
        dyn = EulerDynamics(atoms, 5.0, seed=0)
        cause = (r"agent [01] \(cell id [12]\) has a move of [0-9.e+-]+ um in one step, above "
                 r"max_displacement = 0\.15 um; \|F\| = [0-9.e+-]+ pN, \|M\| = [0-9.e+-]+ pN "
                 r"um\. Agents most affected: \[[0-9, ]+\]\. The step is too large")
    else:
        dyn = OverdampedDynamics(atoms, 5.0, seed=0, min_timestep=0.05)
        cause = (r"the stable step [0-9.e+-]+ s fell below min_timestep = 0\.05 s, set by "
                 r"agent [01] \(cell id [12]\): it has contact stiffness [0-9.e+-]+ pN/um: "
                 r"overlaps deep in the hard core")
    p = tmp_path / "unstable.h5"
    seen = []
    with H5MDWriter(p, dyn) as writer:
        dyn.attach(writer, interval=1)
        dyn.attach(lambda: seen.append((dyn.nsteps, len(atoms), atoms.positions.copy())),
                   interval=1)
        with pytest.raises(SimulationUnstable) as exc:
            dyn.run(100)
    k = dyn.nsteps
    assert re.match(rf"^step {k} \(t = {dyn.time:.6g} s[,)].*{cause}", str(exc.value)), \
        str(exc.value)
    assert dyn.ndivisions == 1 and 5 <= k < 100
    assert count_frames(p) == k + 1 == len(seen)
    u = open_trajectory(p)
    assert len(u.trajectory) == k + 1
    for f, ts in enumerate(u.trajectory):
        step, n, x = seen[f]
        assert ts.data["step"] == step == f
        valid = ts.data["valid"]
        assert int(valid.sum()) == n
        np.testing.assert_allclose(ts.positions[valid], x, rtol=2.0 ** -24, atol=1e-6)
    last = read_frame(p, -1)
    assert last.info["step"] == k and len(last) == 2
    np.testing.assert_allclose(last.positions, atoms.positions, rtol=2.0 ** -24, atol=1e-6)


def test_a_failed_implicit_solve_names_its_agents():
    """The message names the agents of the largest residuals (a solve that
    does not converge) or of the largest moves (a try beyond max_displacement)."""
    atoms = scenes.free_growth(seed=0)
    dyn = ImplicitDynamics(atoms, 30.0, ftol=1.0, growth_speedup=1000, seed=1)
    dyn.run_until(n_cells=3)
    dyn.ftol, dyn.maxiter, dyn.min_timestep = 1e-12, 1, 10.0
    with pytest.raises(ImplicitSolveError, match=r"after 1 iterations \(largest residuals: "
                       r"agent \d \(cell id \d+\) [0-9.e+-]+ pN, agent \d \(cell id \d+\) "
                       r"[0-9.e+-]+ pN, agent \d \(cell id \d+\) [0-9.e+-]+ pN\)"):
        dyn.step()
    dyn.ftol, dyn.maxiter, dyn.max_displacement = 1.0, 200, 1e-9
    with pytest.raises(ImplicitSolveError, match=r"max_displacement = 1e-09 um \(largest "
                       r"moves: agent \d \(cell id \d+\) [0-9.e+-]+ um"):
        dyn.step()


def test_a_gel_without_cells_steps_with_the_substrate_term():
    """G-II's gel alone (before a cell is seeded): the substrate friction of
    no cells is empty, not an error."""
    atoms = scenes.sandwiched(seed=0, gel_extent=(10.0, 10.0, 6.5))
    assert "cell_substrate" in atoms.calc.terms
    gel = atoms[atoms.arrays["species"] == GEL]
    gel.calc = atoms.calc
    dyn = OverdampedDynamics(gel, timestep=1.0, growth=False, growth_speedup=1e3)
    dyn.run(1)
    assert dyn.time > 0 and np.all(np.isfinite(gel.positions))
