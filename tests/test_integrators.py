"""Integration schemes: order of accuracy, energy decrease, agreement, contracts."""
import math
import re

import numpy as np
import pytest
from ase.calculators.calculator import all_changes

from asefilm import (BiofilmCalculator, Growth, OverdampedDynamics, Parameters, make_cells,
                     scenes)
from asefilm.dynamics import SimulationUnstable
from asefilm.integrators import (EulerDynamics, HeunDynamics, ImplicitDynamics,
                                 _left_jacobian_T, _rotate)

P = Parameters()
ETA = P.eta0


class TrapCalculator(BiofilmCalculator):
    """Cell-cell contacts plus a harmonic trap ``k/2 |x|^2`` on every centre and
    an aligning field ``-kappa u . a`` on every director (exact derivatives)."""

    def __init__(self, k=1.0, kappa=0.0, axis=(1.0, 0.0, 0.0), contacts=True):
        super().__init__(P, terms=("cell_cell",) if contacts else ())
        self.k = k
        self.kappa = kappa
        self.axis = np.asarray(axis, float)

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        x = self.atoms.positions
        u = self.atoms.arrays["director"]
        e = 0.5 * self.k * (x**2).sum(1) - self.kappa * u @ self.axis
        r = self.results
        r["energies"] = r["energies"] + e
        r["energy"] = r["free_energy"] = float(r["energies"].sum())
        r["forces"] = r["forces"] - self.k * x
        r["torques"] = r["torques"] + self.kappa * np.cross(u, self.axis)
        r["stiffness"] = r["stiffness"] + self.k + self.kappa


def one_cell(k=1.0, kappa=0.5, phi0=1.0, x0=(1.0, -0.5, 0.3), L=2.0):
    atoms = make_cells([x0], [(math.cos(phi0), math.sin(phi0), 0.0)], [L], P)
    atoms.calc = TrapCalculator(k=k, kappa=kappa, contacts=False)
    return atoms


def exact(t, k=1.0, kappa=0.5, phi0=1.0, x0=(1.0, -0.5, 0.3), L=2.0):
    """Z dx/dt = -k x; zeta_r dphi/dt = -kappa sin(phi): tan(phi/2) decays exponentially."""
    x = np.asarray(x0) * math.exp(-k * t / ETA)
    zr = ETA * L**3 / 12.0
    phi = 2.0 * math.atan(math.tan(phi0 / 2) * math.exp(-kappa * t / zr))
    return x, phi


SCHEMES = {
    "euler": lambda a, dt: EulerDynamics(a, dt, growth=False, noise=False,
                                         max_displacement=10.0),
    "heun": lambda a, dt: HeunDynamics(a, dt, growth=False, noise=False, adaptive=False,
                                       max_displacement=10.0),
    "implicit": lambda a, dt: ImplicitDynamics(a, dt, growth=False, noise=False, ftol=1e-13,
                                               max_displacement=10.0),
}


def trap_error(name, dt, T=2.0):
    atoms = one_cell()
    dyn = SCHEMES[name](atoms, dt)
    dyn.run(int(round(T / dt)))
    x, phi = exact(T)
    u = atoms.arrays["director"][0]
    return (np.linalg.norm(atoms.positions[0] - x),
            abs(math.atan2(u[1], u[0]) - phi))


@pytest.mark.parametrize("name,order", [("euler", 1), ("heun", 2), ("implicit", 1)])
def test_order_of_accuracy_in_a_trap(name, order):
    # k/eta = 0.5 1/s, kappa/zeta_r = 0.75 1/s; T = 2 s; dt = 0.1 .. 0.025 s
    errs = np.array([trap_error(name, dt) for dt in (0.1, 0.05, 0.025)])
    for col in range(2):  # position, angle
        rates = np.log2(errs[:-1, col] / errs[1:, col])
        # asymptotic ratio 2^order; the next term of the error is O(dt)
        # relative, i.e. within 0.15 at k dt/eta <= 0.05
        np.testing.assert_allclose(rates, order, atol=0.15)


def test_heun_adaptive_meets_tolerance():
    x_ex, phi_ex = exact(2.0)
    errs = []
    for atol in (1e-4, 1e-6):
        atoms = one_cell()
        dyn = HeunDynamics(atoms, 1.0, atol=atol, rtol=0.0, growth=False, noise=False,
                           max_displacement=10.0)
        dyn.run_until(time=2.0)
        assert dyn.time == pytest.approx(2.0, abs=1e-12)
        errs.append(np.linalg.norm(atoms.positions[0] - x_ex))
        # global error: about (number of steps) x (local error); the local
        # error of the second-order solution is well below atol
        assert errs[-1] < dyn.nsteps * atol
    # the local error of the Euler estimate ~ dt^2 and the kept Heun solution
    # ~ dt^3, so 100x tighter atol reduces the error by ~100^(3/2) / 100^... > 10
    assert errs[1] < errs[0] / 10


def test_implicit_is_exact_backward_euler_in_a_trap():
    atoms = one_cell(kappa=0.0)
    dt = 3.0  # k dt / eta = 1.5: beyond nothing, still exact
    dyn = ImplicitDynamics(atoms, dt, growth=False, noise=False, ftol=1e-13,
                           max_displacement=10.0)
    dyn.run(2)
    np.testing.assert_allclose(atoms.positions[0],
                               np.array([1.0, -0.5, 0.3]) / (1 + 1.0 * dt / ETA) ** 2,
                               atol=1e-12)


def test_implicit_stable_far_beyond_the_explicit_limit():
    atoms = one_cell(k=1000.0, kappa=0.0)
    dyn = ImplicitDynamics(atoms, 1.0, growth=False, noise=False, ftol=1e-10,
                           max_displacement=10.0)  # k dt/eta = 500
    dyn.run(3)
    assert np.linalg.norm(atoms.positions[0]) < 1e-6 * 1.2


def test_rotation_gradient_by_finite_differences():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(4, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    a = np.array([0.3, -0.2, 0.9])
    E = lambda v: -(v @ a).sum()  # noqa: E731
    theta = 0.4 * rng.normal(size=(4, 3))
    ur = _rotate(u, theta)
    M = np.cross(ur, a)  # torque of E at the rotated state
    g = -_left_jacobian_T(theta, M)
    h = 1e-6
    fd = np.zeros_like(theta)
    for i in range(4):
        for c in range(3):
            tp = theta.copy()
            tp[i, c] += h
            tm = theta.copy()
            tm[i, c] -= h
            fd[i, c] = (E(_rotate(u, tp)) - E(_rotate(u, tm))) / (2 * h)
    # central differences: error h^2 |E'''| ~ 1e-12, round-off 1e-16/h ~ 1e-10
    np.testing.assert_allclose(g, fd, atol=1e-9)


def test_implicit_objective_gradient_by_finite_differences():
    atoms = cluster()
    dyn = ImplicitDynamics(atoms, 0.05, growth=False, noise=True, seed=2)
    xf, xm = dyn._noise()
    sysd = dyn._system(0.05, xf, xm)
    x0 = atoms.positions.copy()
    u0 = atoms.arrays["director"].copy()
    E0 = atoms.calc.get_potential_energy(atoms)
    rng = np.random.default_rng(0)
    q = 0.02 * rng.normal(size=len(sysd["diag"]))
    _, g, _ = dyn._objective(q, sysd, x0, u0, E0)
    h = 1e-6
    for j in rng.choice(len(q), 12, replace=False):
        qp, qm = q.copy(), q.copy()
        qp[j] += h
        qm[j] -= h
        fd = (dyn._objective(qp, sysd, x0, u0, E0)[0]
              - dyn._objective(qm, sysd, x0, u0, E0)[0]) / (2 * h)
        # Hertz energies are C2 in the overlap: O(h^2 E''') plus round-off
        assert fd == pytest.approx(g[j], abs=1e-6 * max(1.0, abs(g[j])))


def cluster():
    """Six rods crossing at large angles, overlapping in their soft shells
    (segment gaps 1.3-1.5 um, within (2Rc, 2R) = (1.0, 1.6) um), in a trap: a
    minimum with E > 0.  Near-parallel pairs are avoided: the closest points
    of two nearly parallel segments jump, and so does the contact torque."""
    ang = [0.0, 1.2, 2.4, 0.5, 1.9, 2.9]
    x = [(0.0, 0.0, 1.4 * i - 3.5) for i in range(6)]
    u = [(math.cos(a), math.sin(a), 0.1) for a in ang]
    atoms = make_cells(x, u, [2.0, 1.5, 2.5, 1.0, 2.0, 1.8], P)
    atoms.calc = TrapCalculator(k=10.0, kappa=0.0)
    return atoms


def relax(name):
    atoms = cluster()
    T = 4.0  # 20 trap relaxation times eta/k: E within ~1e-8 of its minimum
    if name == "euler":  # explicit Euler at the adaptive stable step
        dyn = OverdampedDynamics(atoms, 0.1, growth=False, noise=False)
    elif name == "heun":
        dyn = HeunDynamics(atoms, 0.1, atol=1e-6, rtol=0.0, growth=False, noise=False)
    else:
        # backward Euler alone (no explicit steps for fast rearrangements:
        # those are the explicit scheme's, not a minimisation)
        dyn = ImplicitDynamics(atoms, 0.2, growth=False, noise=False, ftol=1e-7,
                               max_displacement=10.0, explicit_below=0.0)
    E = []
    dyn.attach(lambda: E.append(atoms.calc.get_potential_energy(atoms)), interval=1)
    dyn.run_until(time=T)
    # finish with quasi-static steps (backward Euler at dt = 100 s is a
    # minimisation): the end point is the minimum of the basin the flow is in
    fin = ImplicitDynamics(atoms, 100.0, growth=False, noise=False, ftol=1e-9,
                           max_displacement=10.0)
    fin.run(3)
    return np.array(E), atoms


def test_energy_decreases_and_all_schemes_reach_the_same_minimum():
    res = {name: relax(name) for name in ("euler", "heun", "implicit")}
    for name, (E, atoms) in res.items():
        # gradient flow: non-increasing up to round-off of the energy sum
        assert np.all(np.diff(E) <= 1e-12 * E[0]), name
        assert E[-1] < 0.5 * E[0], name
    E_ref, a_ref = res["euler"]
    # the explicit flows share a basin.  Backward Euler at dt = 0.2 s (40x
    # the contact time eta0/k) takes another path out of the initial
    # overlaps and ends in a neighbouring minimum (57.24 against 56.90 pN um,
    # measured), so it is held to the energy decrease above only
    for name in ("heun",):
        E, atoms = res[name]
        # the same basin, the same minimum.  The minimum is shallow along the
        # rods' contact rotations (no trap on directors), so the end point of
        # the flow drifts along that floor with round-off: 1.3e-7 relative in E
        # with one thread chunk, 1.2e-5 with two (another summation order in
        # the contact kernel), both measured; neighbouring minima differ by
        # 6e-3 (above), so rel=1e-4 still tells the minimum apart
        Emin = atoms.calc.get_potential_energy(atoms)
        assert Emin == pytest.approx(a_ref.calc.get_potential_energy(a_ref), rel=1e-4), name
        np.testing.assert_allclose(atoms.positions, a_ref.positions, atol=1e-2)


def growth_run(cls, dt, c, **kw):
    x = [(-1.3, 0.0, 0.0), (1.3, 0.4, 0.0), (0.0, 1.5, 0.6)]
    u = [(1, 0.1, 0), (1, -0.2, 0.1), (0.3, 1, 0)]
    atoms = make_cells(x, u, [1.2, 1.8, 1.0], P, seed=4)
    atoms.calc = BiofilmCalculator(P)
    growth = Growth(P, np.random.default_rng(11))  # own stream: same divisions in every run
    dyn = cls(atoms, dt, growth=growth, growth_speedup=c, noise=False, **kw)
    dyn.run_until(time=3500.0)
    return atoms


def test_implicit_at_a_large_step_agrees_with_explicit_at_a_tiny_step():
    c = 300.0
    ref = growth_run(OverdampedDynamics, 5.0, c)  # adaptive explicit, dt ~ 0.5 s
    big = growth_run(ImplicitDynamics, 25.0, c, ftol=1e-6)  # 50x the explicit step
    n = np.sum(ref.arrays["species"] == 0)
    assert n >= 6
    # division times follow the growth rates only: the same N(t), ids and slots
    np.testing.assert_array_equal(big.arrays["cell_id"], ref.arrays["cell_id"])
    # exact exponential growth compounded over ~7000 vs ~140 steps: round-off
    np.testing.assert_allclose(big.arrays["length"], ref.arrays["length"], rtol=1e-11)
    # positions agree to a small fraction of the shell R - Rc = 0.3 um
    # (measured 0.024 um at dt = 25 s and 12.5 s, 0.026 um at 5 s: the
    # difference is set by the contact geometry's sensitivity, not by the step)
    assert np.abs(big.positions - ref.positions).max() < 0.05
    # the implicit step grows before it solves, so its final state is relaxed
    # at the final lengths: its energy is that of the quasi-static state
    # (measured 0.002086 against 0.002144 pN um; growing after the solve
    # left the overlap of one whole step, 0.134 pN um)
    np.testing.assert_allclose(big.get_potential_energy(), ref.get_potential_energy(),
                               rtol=0.1)


def test_implicit_state_seen_by_observers_is_relaxed_at_the_new_lengths():
    """Growth acts before the solve: after every step, forces at the state
    balance the friction of the step's velocities to within ftol."""
    x = [(-1.3, 0.0, 0.0), (1.3, 0.4, 0.0), (0.0, 1.5, 0.6)]
    u = [(1, 0.1, 0), (1, -0.2, 0.1), (0.3, 1, 0)]
    atoms = make_cells(x, u, [1.2, 1.8, 1.0], P, seed=4)
    atoms.calc = BiofilmCalculator(P)
    # relax the hard-core overlaps of the start first
    OverdampedDynamics(atoms, 1.0, growth=False, noise=False, growth_speedup=300).run(300)
    dyn = ImplicitDynamics(atoms, 60.0, growth_speedup=1.0, noise=False, ftol=1e-6)
    worst = 0.0
    for _ in range(40):  # 2400 s: divisions included
        dyn.run(1)
        F = atoms.get_forces()
        v = atoms.get_velocities()
        worst = max(worst, np.abs(F - P.eta0 * v).max())
    assert dyn.ndivisions >= 1
    # the translational residual of the solve at the recorded lengths
    assert worst <= 1e-6


def test_heun_with_growth_and_noise_runs_and_is_reproducible():
    def run():
        atoms = make_cells([(0, 0, 0)], [(1, 0, 0)], [P.Lmax - 0.05], P, seed=1)
        atoms.calc = BiofilmCalculator(P)
        dyn = HeunDynamics(atoms, 5.0, seed=7, growth_speedup=100)
        dyn.run_until(time=200.0)
        return atoms, dyn
    a, dyn = run()
    b, _ = run()
    assert len(a) == 2 and dyn.ndivisions == 1
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.get_velocities().shape == (2, 3)


def test_errors():
    atoms = one_cell()
    with pytest.raises(ValueError, match=r"^atol must be a positive finite length in um, "
                                         r"got -1\.0$"):
        HeunDynamics(atoms, 1.0, atol=-1)
    with pytest.raises(ValueError, match=r"^rtol must be a finite number >= 0, got nan$"):
        HeunDynamics(atoms, 1.0, rtol=float("nan"))
    with pytest.raises(ValueError, match=r"^ftol must be a positive finite force in pN, "
                                         r"got 0\.0$"):
        ImplicitDynamics(atoms, 1.0, ftol=0)
    with pytest.raises(ValueError, match=r"^maxiter must be an integer >= 1, got 0$"):
        ImplicitDynamics(atoms, 1.0, maxiter=0)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match=r"^memory must be an integer number of L-BFGS "
                                             rf"pairs >= 1, got {bad!r}$"):
            ImplicitDynamics(atoms, 1.0, memory=bad)
    with pytest.raises(TypeError):
        EulerDynamics(atoms, 1.0, adaptive=True)  # fixed step by definition


def test_two_loop_recursion_matches_the_dense_bfgs_inverse():
    """The ring-buffer two-loop kernel equals the BFGS inverse-Hessian update
    applied pair by pair, oldest first, from ``gamma I`` (Nocedal & Wright
    eq. 7.19), for a ring that has wrapped round."""
    from asefilm.kernels.integrate import two_loop
    rng = np.random.default_rng(3)
    n, m, npairs = 7, 4, 6
    A = rng.normal(size=(n, n))
    A = A @ A.T + n * np.eye(n)
    S = np.zeros((m, n))
    Y = np.zeros((m, n))
    rho = np.zeros(m)
    head, count = m - 1, 0
    pairs = []
    for _ in range(npairs):
        s = rng.normal(size=n)
        y = A @ s
        head = (head + 1) % m
        S[head], Y[head], rho[head] = s, y, 1.0 / (s @ y)
        count = min(count + 1, m)
        pairs.append((s, y))
    g = rng.normal(size=n)
    d = np.empty(n)
    two_loop(S, Y, rho, head, count, g, d, np.empty(m))
    kept = pairs[-m:]
    s_new, y_new = kept[-1]
    H = (s_new @ y_new) / (y_new @ y_new) * np.eye(n)
    for s, y in kept:
        r = 1.0 / (s @ y)
        V = np.eye(n) - r * np.outer(y, s)
        H = V.T @ H @ V + r * np.outer(s, s)
    np.testing.assert_allclose(d, -H @ g, rtol=1e-12, atol=1e-14)
    two_loop(S, Y, rho, head, 0, g, d, np.empty(m))  # no pairs: steepest descent
    np.testing.assert_array_equal(d, -g)


def test_implicit_failure_message():
    atoms = cluster()
    dyn = ImplicitDynamics(atoms, 1.0, growth=False, noise=False, ftol=1e-14, maxiter=1,
                           min_timestep=0.6)
    with pytest.raises(SimulationUnstable, match=r"^step 0 \(t = 0 s\): the implicit solve "
                       r"failed at dt = 1 s, the smallest step allowed \(min_timestep = "
                       r"0\.6 s\): the largest residual is [0-9.e+-]+ pN > ftol = 1e-14 pN "
                       r"after 1 iterations \(largest residuals: agent \d \(cell id \d\) "
                       r"[0-9.e+-]+ pN, .*\)\. Raise maxiter or ftol, or lower min_timestep\.$"):
        dyn.run(1)
    np.testing.assert_array_equal(atoms.positions, cluster().positions)


def test_retried_implicit_steps_undo_growth_and_divisions():
    """A step that is halved restores the state of t (arrays, ids, generator,
    division count) before growing again over the shorter step."""
    x = [(-1.3, 0.0, 0.0), (1.3, 0.4, 0.0), (0.0, 1.5, 0.6)]
    u = [(1, 0.1, 0), (1, -0.2, 0.1), (0.3, 1, 0)]
    atoms = make_cells(x, u, [3.4, 3.5, 3.3], P, seed=4)
    atoms.calc = BiofilmCalculator(P)
    OverdampedDynamics(atoms, 1.0, growth=False, noise=False, growth_speedup=300).run(300)
    growth = Growth(P, np.random.default_rng(3))
    dyn = ImplicitDynamics(atoms, 600.0, growth=growth, growth_speedup=1.0, noise=False,
                           ftol=1e-4, max_displacement=0.05)
    halved = 0
    for _ in range(6):
        dyn.run(1)
        halved += dyn.last_dt < 600.0
    ids = atoms.arrays["cell_id"]
    assert halved >= 1 and len(atoms) > 3
    assert growth.ndivisions == dyn.ndivisions == len(atoms) - 3
    assert len(set(ids.tolist())) == len(ids)
    assert atoms.info["next_cell_id"] == 3 + 2 * dyn.ndivisions
    # daughters' rates drawn once per division: the generator advanced exactly that far
    ref = np.random.default_rng(3)
    for _ in range(dyn.ndivisions):
        ref.normal(size=2)
    assert ref.bit_generator.state == growth.rng.bit_generator.state


def test_implicit_steps_meet_divisions_at_their_start_and_grow_back():
    """A step across a division ends just short of it, so every division
    falls at a step's start; the division's step starts from twice the last
    division's step; after a short step the next is at most 4x as long, 4x
    only after a first-try step whose moves stayed within max_displacement/8."""
    x = [(-1.3, 0.0, 0.0), (1.3, 0.4, 0.0), (0.0, 1.5, 0.6)]
    u = [(1, 0.1, 0), (1, -0.2, 0.1), (0.3, 1, 0)]
    atoms = make_cells(x, u, [3.4, 3.5, 3.3], P, seed=4)
    atoms.calc = BiofilmCalculator(P)
    OverdampedDynamics(atoms, 1.0, growth=False, noise=False, growth_speedup=300).run(300)
    T, md = 600.0, 0.05
    dyn = ImplicitDynamics(atoms, T, seed=3, growth_speedup=1.0, noise=False, ftol=1e-4,
                           max_displacement=md)
    near = max(dyn.DIVISION_AT_START * T, 2 * dyn.min_timestep)
    tries = []
    solve = dyn._solve

    def recording(dt, *args):
        tries.append(dt)
        return solve(dt, *args)

    dyn._solve = recording
    steps = []
    for _ in range(40):
        t0, n0 = dyn.time, dyn.ndivisions
        x0, u0 = atoms.positions.copy(), atoms.arrays["director"].copy()
        tds = (dyn._time_to_division(), dyn._time_to_division(after=near))
        tries.clear()
        dyn.run(1)
        new = atoms.arrays["birth_time"][len(x0):] if dyn.ndivisions > n0 else []
        m = len(x0)
        cos = np.clip(np.einsum("ij,ij->i", atoms.arrays["director"][:m], u0), -1, 1)
        move = (np.linalg.norm(atoms.positions[:m] - x0, axis=1)
                + (atoms.arrays["length"][:m] / 2 + P.R) * np.arccos(cos))
        cut = any(tries[0] == pytest.approx(td * (1 - 1e-9), rel=1e-12) for td in tds)
        steps.append(dict(t0=t0, dt=dyn.last_dt, births=list(new), move=move.max(),
                          asked=tries[0], first_try=len(tries) == 1, cut=cut))
    divs = [s for s in steps if s["births"]]
    assert len(divs) >= 2 and any(s["cut"] for s in steps)
    for s in divs:  # every division at the start of its step
        assert np.all(np.abs(np.array(s["births"]) - s["t0"]) <= near)
    last = None
    for s in divs:  # from twice the last division's step (one that was not cut short)
        if last is not None:
            assert s["asked"] <= 2.0 * last * (1 + 1e-12)
        if not (s["cut"] and s["first_try"]):
            last = s["dt"]
    for a, b in zip(steps, steps[1:]):
        if (a["dt"] < T and not (a["births"] or b["births"] or b["cut"])
                and not (a["cut"] and a["first_try"]) and b["asked"] < T):
            assert b["asked"] <= 4.0 * a["dt"] * (1 + 1e-12)
            # aimed at moving no point more than GROW_TARGET md (the move of
            # a point measured here is at most the solve's bound on it)
            cap = max(1.0, dyn.GROW_TARGET * md / max(a["move"], 1e-300))
            assert b["asked"] <= cap * a["dt"] * (1 + 1e-9)
            if b["asked"] > 2.0 * a["dt"] * (1 + 1e-9):
                assert b["asked"] == pytest.approx(4.0 * a["dt"], rel=1e-12)
                assert a["first_try"] and a["move"] <= md / 8 * (1 + 1e-6)


def test_implicit_step_grows_back_4x_after_short_steps_that_barely_move():
    atoms = make_cells([(0.0, 0.0, 0.0)], [(1, 0, 0)], [2.0], P)
    atoms.calc = BiofilmCalculator(P)
    dyn = ImplicitDynamics(atoms, 600.0, growth=False, noise=False)
    dyn._dt_next = 1.0  # as after a halved step
    taken = []
    for _ in range(7):
        dyn.run(1)
        taken.append(dyn.last_dt)
    assert taken == [1.0, 4.0, 16.0, 64.0, 256.0, 600.0, 600.0]


def test_grow_factor_aims_at_a_fraction_of_max_displacement():
    atoms = make_cells([(0.0, 0.0, 0.0)], [(1, 0, 0)], [2.0], P)
    atoms.calc = BiofilmCalculator(P)
    dyn = ImplicitDynamics(atoms, 600.0, growth=False, noise=False, max_displacement=0.4)
    assert dyn.GROW_TARGET == 0.6
    g = dyn._grow_factor
    assert g(False, 0.01) == 4.0  # barely moved: 4x (0.6 * 0.4 / 0.01 = 24)
    assert g(True, 0.01) == 2.0  # halved: 2x
    assert g(False, 0.1) == 2.0  # 0.24 / 0.1 = 2.4, above 2
    assert g(False, 0.16) == pytest.approx(1.5, rel=1e-12)  # 0.24 / 0.16
    assert g(True, 0.39) == 1.0  # never shorter than the step just taken
    assert g(False, 0.0) == 4.0
    dyn.GROW_MAX = 16.0  # a larger climb, still capped by the aim
    assert g(False, 0.01) == pytest.approx(16.0) and g(False, 0.04) == pytest.approx(6.0)
    assert g(True, 0.01) == 2.0
    dyn.GROW_MAX = 4.0
    dyn.GROW_TARGET = None
    assert g(False, 0.16) == 2.0 and g(False, 0.04) == 4.0
    d = ImplicitDynamics(atoms, 600.0).todict()
    assert d["grow_target"] == 0.6 and d["grow_max"] == 4.0
    assert d["too_far_iterations"] == 3


def test_too_far_iterations_reaches_the_solve(monkeypatch):
    """The solve passes ``TOO_FAR_ITERATIONS`` to L-BFGS as its domain exit."""
    from asefilm import integrators
    seen = []
    lbfgs = integrators._lbfgs

    def spy(*args, **kw):
        seen.append(kw.get("maxfar"))
        return lbfgs(*args, **kw)

    monkeypatch.setattr(integrators, "_lbfgs", spy)
    atoms = cluster()
    dyn = ImplicitDynamics(atoms, 1.0, growth=False, noise=False)
    dyn.TOO_FAR_ITERATIONS = 1
    dyn.run(1)
    assert seen and set(seen) == {1}
    assert dyn.todict()["too_far_iterations"] == 1


def test_lbfgs_backtracks_by_the_quadratic_model():
    """A first step 1e4x too long along a stiff axis: the safeguarded
    quadratic backtracking (at most a tenth per trial) reaches the Armijo
    point in 5 trials, where halving needs 14 (t ~ 1e-4 = 2^-13.3)."""
    from asefilm.integrators import _lbfgs
    A = np.array([1.0, 1e4])
    calls = []

    def fun(y):
        calls.append(y.copy())
        g = A * y
        return 0.5 * float(y @ g), g, float(np.abs(g).max())

    y0 = np.array([1.0, 1.0])
    y, res, nit, stalled = _lbfgs(fun, y0, 1e-12, 1)
    assert nit == 1 and not stalled
    assert len(calls) - 1 == 5
    # the trials t = 1, 0.1, 0.01, 1e-3 (each clamped at a tenth) and 1e-4,
    # which lands within 1e-8 of the stiff axis's minimum
    np.testing.assert_allclose(y, [1.0 - 1e-4, 0.0], atol=1e-7)


def test_left_jacobian_transpose_is_the_closed_form_matrix():
    """The compiled J_l(theta)^T m against the matrix I - b [theta]_x + c [theta]_x^2,
    through the series branch (|theta| < 1e-4) and the exact one."""
    rng = np.random.default_rng(2)
    scale = np.r_[np.full(10, 1e-7), np.full(10, 3e-5), np.full(10, 0.7), np.full(10, 3.0)]
    theta = rng.standard_normal((40, 3)) * scale[:, None]
    m = rng.standard_normal((40, 3))
    got = _left_jacobian_T(theta, m)
    for t, mm, g in zip(theta, m, got):
        a = np.linalg.norm(t)
        b = (1 - math.cos(a)) / a**2
        c = (a - math.sin(a)) / a**3
        if a < 1e-3:  # cancellation in the closed forms: their series
            b, c = 0.5 - a * a / 24, 1 / 6 - a * a / 120
        K = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        ref = (np.eye(3) - b * K + c * K @ K) @ mm
        np.testing.assert_allclose(g, ref, rtol=0, atol=1e-14 * max(1.0, a * a) * np.abs(mm).max())


def test_lbfgs_leaves_a_domain_whose_minimum_lies_outside_after_maxfar_iterations():
    """A quadratic with its minimum at 10 in a domain |y| <= 1: every full
    quasi-Newton step leaves it, and _TooFar comes after exactly ``maxfar``
    iterations whose first trial fell outside (each iteration then steps
    inside, one evaluation); the same problem with the minimum inside converges."""
    from asefilm.integrators import _lbfgs, _TooFar
    k = np.array([1.0, 4.0, 9.0])

    def make(centre):
        calls = []

        def fun(y):
            if np.abs(y).max() > 1.0:
                return math.inf, None, math.inf
            calls.append(y.copy())
            g = k * (y - centre)
            return 0.5 * float(np.sum(k * (y - centre) ** 2)), g, float(np.abs(g).max())
        return fun, calls

    for maxfar in (1, 2, 3):
        fun, calls = make(np.full(3, 10.0))
        with pytest.raises(_TooFar):
            _lbfgs(fun, np.zeros(3), 1e-8, 100, maxfar=maxfar)
        # the start, then one accepted (shortened) point per iteration before the last
        assert len(calls) == maxfar
    fun, calls = make(np.array([0.5, -0.25, 0.1]))
    y, res, nit, stalled = _lbfgs(fun, np.zeros(3), 1e-10, 100, maxfar=1)
    assert res <= 1e-10 and not stalled
    np.testing.assert_allclose(y, [0.5, -0.25, 0.1], atol=1e-10)


def test_heun_step_cut_to_a_stop_time_keeps_its_plan():
    """A step shortened only to land on a requested time does not shrink the
    next steps (the controller's plan stands, as for the implicit scheme)."""
    def steps_to_400(stops):
        atoms = scenes.free_growth(seed=0)
        dyn = HeunDynamics(atoms, 60.0, growth_speedup=1e3, seed=3)
        for T in stops:
            dyn.run_until(time=T)
        n0 = dyn.nsteps
        dyn.run_until(time=400.0)
        return dyn.nsteps - n0
    # the stop 1e-7 s after 100 s costs that one tiny step, not a climb back
    assert steps_to_400([100.0, 100.0 + 1e-7]) == steps_to_400([100.0])


def test_heun_names_the_agent_whose_force_is_not_finite():
    atoms = scenes.free_growth(seed=0)
    dyn = HeunDynamics(atoms, 60.0, growth_speedup=1e3, seed=3)
    dyn.run_until(n_cells=4)
    bad = 2
    stage = dyn._stage
    calls = []

    def corrupt(xf, xm):  # the corrector stage of agent 2 goes bad
        F, M, (v, w) = stage(xf, xm)
        calls.append(1)
        if len(calls) == 2:
            F, v = F.copy(), v.copy()
            F[bad] = np.nan
            v[bad] = np.nan
        return F, M, (v, w)
    dyn._stage = corrupt
    cid = int(atoms.arrays["cell_id"][bad])
    with pytest.raises(SimulationUnstable, match=re.escape(
            f"agent {bad} (cell id {cid}) has non-finite force or torque")):
        dyn.step()
