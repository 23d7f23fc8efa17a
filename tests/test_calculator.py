"""Physics of the cell-cell contacts: derivatives, conservation laws, geometry cases."""
import numpy as np
import pytest

from asefilm import BiofilmCalculator, Parameters, make_cells
from asefilm.reference import cellcell_reference, hertz_reference
from helpers import dense_rods, pair, rotation_matrix

P = Parameters()
#: the paper's closest points, unregularised: the analytic geometry cases
P0 = P.replace(closest_point_eps=0.0)
A = P.E0 * np.sqrt(P.R)
B = P.Ec * np.sqrt(P.R)
DC = P.R - P.Rc


def energy(atoms):
    return atoms.get_potential_energy()


def fd_force(atoms, i, a, h):
    """``-dE/dx_ia`` by central differences of step ``h`` (positions restored)."""
    x0 = atoms.positions.copy()
    x = x0.copy()
    x[i, a] += h
    atoms.positions = x
    ep = energy(atoms)
    x[i, a] -= 2 * h
    atoms.positions = x
    em = energy(atoms)
    atoms.positions = x0
    return -(ep - em) / (2 * h)


def fd_torque(atoms, i, a, h):
    """``-dE/dtheta_ia`` for a rotation of director ``i`` about axis ``a`` by
    central differences of angle ``h`` (directors restored)."""
    u0 = atoms.arrays["director"].copy()
    out = 0.0
    for sgn in (1, -1):
        u = u0.copy()
        u[i] = rotation_matrix(np.eye(3)[a], sgn * h) @ u0[i]
        atoms.arrays["director"] = u
        out -= sgn * energy(atoms) / (2 * h)
    atoms.arrays["director"] = u0
    return out


def test_dense_configuration_is_nontrivial():
    atoms = dense_rods()
    atoms.get_forces()
    calc = atoms.calc
    assert calc.stats["contacts"] > 40
    # some contacts reach the hard core
    _, F, _, _ = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                    atoms.arrays["length"], P)
    assert np.abs(F).max() > 2.5 * A * DC**1.5


@pytest.mark.parametrize("seed", [0, 1])
def test_forces_are_minus_energy_gradient(seed):
    atoms = dense_rods(seed=seed)
    F = atoms.get_forces()
    num = np.array([[fd_force(atoms, i, a, 1e-6) for a in range(3)]
                    for i in range(len(atoms))])
    # central differences: error ~ h^2 U''' with U''' ~ A delta^-1/2 at the
    # smallest overlaps, plus round-off eps*U/h; 1e-6 of the largest force covers both
    scale = np.abs(F).max()
    np.testing.assert_allclose(num, F, atol=1e-6 * scale)


@pytest.mark.parametrize("seed", [0, 1])
def test_torques_are_minus_energy_derivative_under_rotation(seed):
    atoms = dense_rods(seed=seed)
    T = atoms.calc.get_property("torques", atoms)
    u0 = atoms.arrays["director"].copy()
    num = np.array([[fd_torque(atoms, i, a, 1e-6) for a in range(3)]
                    for i in range(len(atoms))])
    scale = np.abs(T).max()
    np.testing.assert_allclose(num, T, atol=1e-6 * scale)
    # torques are normal to the directors
    np.testing.assert_allclose(np.einsum("ij,ij->i", T, u0), 0, atol=1e-12 * scale)


def test_newton_third_law_and_angular_momentum():
    atoms = dense_rods(n=80, box=8.0, seed=3)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    scale = np.abs(F).max()
    np.testing.assert_allclose(F.sum(axis=0), 0, atol=1e-12 * scale * len(atoms))
    L = np.cross(atoms.positions, F).sum(axis=0) + T.sum(axis=0)
    np.testing.assert_allclose(L, 0, atol=1e-12 * scale * len(atoms) * 10)


@pytest.mark.parametrize("seed", [0, 5, 7])
def test_fast_kernel_matches_brute_force_reference(seed):
    atoms = dense_rods(n=60, box=7.0, seed=seed)
    E, F, T, W = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                    atoms.arrays["length"], P)
    calc = atoms.calc
    assert calc.get_potential_energy(atoms) == pytest.approx(E, rel=1e-12)
    np.testing.assert_allclose(calc.get_forces(atoms), F, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(calc.get_property("torques", atoms), T, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(calc.get_property("virials", atoms), W, rtol=1e-10, atol=1e-10)


def test_hertz_law_both_regimes_and_switch():
    # two parallel rods side by side, aligned: a pure normal contact at overlap delta
    for delta in [0.01, 0.1, DC - 1e-9, DC, DC + 1e-9, 0.35, 0.5]:
        atoms = pair([0, 2 * P.R - delta, 0], [1, 0, 0], [1, 0, 0], 2.0, 2.0)
        F = atoms.get_forces()
        if delta <= DC:
            expect = 2.5 * P.E0 * P.R**0.5 * delta**1.5
        else:
            expect = 2.5 * (P.E0 * P.R**0.5 * DC**1.5 + P.Ec * P.R**0.5 * (delta - DC) ** 1.5)
        assert F[1, 1] == pytest.approx(expect, rel=1e-9)
        assert F[0, 1] == pytest.approx(-expect, rel=1e-9)
        assert hertz_reference(delta, P.E0, P.Ec, P.R, P.Rc)[1] == pytest.approx(expect, rel=1e-9)
    # continuity at the switch: force and energy
    lo = hertz_reference(DC * (1 - 1e-9), P.E0, P.Ec, P.R, P.Rc)
    hi = hertz_reference(DC * (1 + 1e-9), P.E0, P.Ec, P.R, P.Rc)
    assert lo[0] == pytest.approx(hi[0], rel=1e-7)
    assert lo[1] == pytest.approx(hi[1], rel=1e-7)


def f_of(delta):
    return hertz_reference(delta, P.E0, P.Ec, P.R, P.Rc)[1]


def test_collinear_cap_to_cap():
    L = 2.0
    delta = 0.2
    atoms = pair([L + 2 * P.R - delta, 0, 0], [1, 0, 0], [1, 0, 0], L, L, params=P0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    np.testing.assert_allclose(F[0], [-f_of(delta), 0, 0], rtol=1e-12)
    np.testing.assert_allclose(F[1], [f_of(delta), 0, 0], rtol=1e-12)
    np.testing.assert_allclose(T, 0, atol=1e-14)
    # antiparallel directors give the same contact
    atoms = pair([L + 2 * P.R - delta, 0, 0], [1, 0, 0], [-1, 0, 0], L, L, params=P0)
    np.testing.assert_allclose(atoms.get_forces()[1], [f_of(delta), 0, 0], rtol=1e-12)


def test_short_daughters_and_spheres():
    # two very short rods (L = 0.05 and 0) touching end-on at an angle
    delta = 0.15
    atoms = pair([0, 0, 0.025 + 2 * P.R - delta], [0, 0, 1], [1, 0, 0], 0.05, 0.0,
                 x1=(0, 0, 0), params=P0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    np.testing.assert_allclose(F[1], [0, 0, f_of(delta)], rtol=1e-10)
    np.testing.assert_allclose(T, 0, atol=1e-12)
    # a short rod touching the side of a long one off centre: torque on the long one only
    atoms = pair([1.0, 2 * P.R - delta, 0], [0, 1, 0], [1, 0, 0], 0.0 + 1e-3, 3.0, params=P0)
    atoms.positions[1] = [0.7, 0, 0]
    atoms.positions[0] = [0, 0, 0]
    atoms = make_cells([[0.7, 0, 0], [0, 2 * P.R - delta, 0]], [[1, 0, 0], [0, 1, 0]],
                       [3.0, 0.0], P0)
    atoms.calc = BiofilmCalculator(P0)
    T = atoms.calc.get_property("torques", atoms)
    F = atoms.get_forces()
    np.testing.assert_allclose(F[1], [0, f_of(delta), 0], rtol=1e-10)
    # arm of the long rod: from its centre (0.7) to x = 0 -> -0.7 x; torque = arm x F
    np.testing.assert_allclose(T[0], np.cross([-0.7, 0, 0], F[0]), rtol=1e-10)
    np.testing.assert_allclose(T[1], 0, atol=1e-14)


def test_exactly_parallel_rods_have_no_spurious_torque():
    delta = 0.1
    # side by side and aligned: no torque at all
    atoms = pair([0, 2 * P.R - delta, 0], [1, 0, 0], [1, 0, 0], 3.0, 3.0, params=P0)
    T = atoms.calc.get_property("torques", atoms)
    np.testing.assert_allclose(T, 0, atol=1e-14)
    # offset by 1.0 along the axis: contact at the middle of the overlap
    atoms = pair([1.0, 2 * P.R - delta, 0], [1, 0, 0], [-1, 0, 0], 3.0, 3.0, params=P0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    # overlap of [-1.5, 1.5] and [-0.5, 2.5] is [-0.5, 1.5], middle 0.5
    np.testing.assert_allclose(T[0], np.cross([0.5, 0, 0], F[0]), rtol=1e-12)
    np.testing.assert_allclose(T[1], np.cross([-0.5, 0, 0], F[1]), rtol=1e-12)
    np.testing.assert_allclose(F[1], [0, f_of(delta), 0], rtol=1e-12)


def test_crossing_rods():
    delta = 0.25
    # crossing at both centres
    atoms = pair([0, 0, 2 * P.R - delta], [1, 0, 0], [0, 1, 0], 3.0, 3.0, params=P0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    np.testing.assert_allclose(F[1], [0, 0, f_of(delta)], rtol=1e-12)
    np.testing.assert_allclose(T, 0, atol=1e-14)
    # crossing 0.8 from the centre of rod 0 and 0.3 from that of rod 1
    atoms = pair([0.8, -0.3, 2 * P.R - delta], [1, 0, 0], [0, 1, 0], 3.0, 3.0, params=P0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    np.testing.assert_allclose(F[1], [0, 0, f_of(delta)], rtol=1e-12)
    np.testing.assert_allclose(T[0], np.cross([0.8, 0, 0], [0, 0, -f_of(delta)]), rtol=1e-12)
    np.testing.assert_allclose(T[1], np.cross([0, 0.3, 0], [0, 0, f_of(delta)]), rtol=1e-12)


def test_intersecting_axes_give_finite_forces():
    atoms = pair([0, 0, 0], [1, 0, 0], [0, 1, 0], 2.0, 2.0)
    F = atoms.get_forces()
    assert np.all(np.isfinite(F))
    assert np.linalg.norm(F[0]) == pytest.approx(f_of(2 * P.R), rel=1e-12)
    np.testing.assert_allclose(F.sum(axis=0), 0, atol=1e-12)


def test_rigid_motion_invariance():
    atoms = dense_rods(n=50, seed=11)
    e0 = atoms.get_potential_energy()
    F0 = atoms.get_forces()
    T0 = atoms.calc.get_property("torques", atoms)
    W0 = atoms.calc.get_property("virials", atoms)
    S0 = atoms.get_stress()
    Q = rotation_matrix([0.3, -0.5, 0.8], 1.1)
    shift = np.array([12.3, -4.0, 7.7])
    b = make_cells(atoms.positions @ Q.T + shift, atoms.arrays["director"] @ Q.T,
                   atoms.arrays["length"])
    b.calc = BiofilmCalculator()
    assert b.get_potential_energy() == pytest.approx(e0, rel=1e-12)
    scale = np.abs(F0).max()
    np.testing.assert_allclose(b.get_forces(), F0 @ Q.T, atol=1e-10 * scale)
    np.testing.assert_allclose(b.calc.get_property("torques", b), T0 @ Q.T, atol=1e-10 * scale)
    W1 = b.calc.get_property("virials", b)
    np.testing.assert_allclose(W1, Q @ W0 @ Q.T, atol=1e-10 * np.abs(W0).max())
    # the mean stress tensor rotates as a tensor
    from asefilm.calculator import voigt_from_tensor

    def full(v):
        return np.array([[v[0], v[5], v[4]], [v[5], v[1], v[3]], [v[4], v[3], v[2]]])
    np.testing.assert_allclose(b.get_stress(), voigt_from_tensor(Q @ full(S0) @ Q.T),
                               atol=1e-10 * np.abs(S0).max())


def test_virial_and_stress_conventions():
    atoms = dense_rods(n=40, seed=2)
    calc = atoms.calc
    W = calc.get_property("virials", atoms)
    F = atoms.get_forces()
    T = calc.get_property("torques", atoms)
    # sum of per-agent virials is the total virial -sum x_i (x) F_i
    np.testing.assert_allclose(W.sum(axis=0), -np.einsum("ia,ib->ab", atoms.positions, F),
                               atol=1e-9 * np.abs(W).max())
    # the antisymmetric part of each W_i is its contact torque
    vec = np.stack([W[:, 1, 2] - W[:, 2, 1], W[:, 2, 0] - W[:, 0, 2], W[:, 0, 1] - W[:, 1, 0]], 1)
    np.testing.assert_allclose(vec, T, atol=1e-10 * np.abs(T).max())
    # repulsive contacts: compressive (negative trace) stress
    assert np.trace(W.sum(axis=0)) < 0
    V = calc.agent_volumes(atoms)
    s = calc.get_property("stresses", atoms)
    np.testing.assert_allclose(s[:, 0], W[:, 0, 0] / V)
    np.testing.assert_allclose(s[:, 3], 0.5 * (W[:, 1, 2] + W[:, 2, 1]) / V)
    np.testing.assert_allclose(atoms.get_stress(), (s * V[:, None]).sum(0) / V.sum())


def test_cache_sees_director_and_length_changes():
    atoms = pair([0, 1.5, 0], [1, 0, 0], [1, 0, 0], 2.0, 2.0)
    f0 = atoms.get_forces().copy()
    u = atoms.arrays["director"].copy()
    u[1] = [0, 1, 0]  # now pointing at rod 0: overlap 2R - 0.5
    atoms.arrays["director"] = u
    f1 = atoms.get_forces()
    assert not np.allclose(f0, f1)
    E1 = atoms.get_potential_energy()
    atoms.arrays["length"][1] = 3.0  # in-place change of a custom array
    E2 = atoms.get_potential_energy()
    ref = cellcell_reference(atoms.positions, atoms.arrays["director"], atoms.arrays["length"], P)[0]
    assert E2 == pytest.approx(ref, rel=1e-12)
    assert E1 != E2


def test_in_place_position_changes_are_seen_every_time():
    """The calculator refills one snapshot of the compared arrays in place:
    it must hold copies, so that edits of the Atoms' own arrays (as the
    implicit solve makes them) are seen at every evaluation, one array at a
    time, and a return to an earlier state gives that state's energy again."""
    from asefilm.calculator import WATCHED_ARRAYS
    atoms = pair([0, 1.5, 0], [1, 0, 0], [1, 0, 0], 2.0, 2.0)

    def check():
        E = atoms.get_potential_energy()
        ref = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                 atoms.arrays["length"], P)[0]
        assert E == pytest.approx(ref, rel=1e-12)
        return E

    E0 = check()
    seen = [E0]
    for step in range(1, 3):
        atoms.arrays["positions"][1, 1] -= 0.05  # positions alone, in place
        seen.append(check())
        atoms.arrays["director"][0] = [np.cos(0.1 * step), np.sin(0.1 * step), 0.0]
        seen.append(check())  # directors alone, in place
        atoms.arrays["length"][0] += 0.4  # a watched array alone, in place
        seen.append(check())
    # every edit changes the energy: a stale result would repeat the last one
    assert all(a != b for a, b in zip(seen, seen[1:]))
    # back to the start, in place: the first state's energy again
    atoms.arrays["positions"][1, 1] += 0.10
    atoms.arrays["director"][0] = [1.0, 0.0, 0.0]
    atoms.arrays["length"][0] -= 0.8
    assert check() == pytest.approx(E0, rel=1e-12)
    snap = atoms.calc.atoms
    for name in ("positions", "numbers") + WATCHED_ARRAYS:
        assert not np.shares_memory(snap.arrays[name], atoms.arrays[name]), name


def test_neighbour_list_skin_and_rebuild():
    atoms = dense_rods(n=60, seed=4)
    calc = atoms.calc
    atoms.get_forces()
    assert calc.stats["builds"] == 1
    rng = np.random.default_rng(0)
    # small moves (end points < skin/2): no rebuild, still exact
    for _ in range(3):
        atoms.positions = atoms.positions + rng.uniform(-1, 1, (len(atoms), 3)) * 0.02
        F = atoms.get_forces()
        _, Fr, _, _ = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                         atoms.arrays["length"], P)
        np.testing.assert_allclose(F, Fr, rtol=1e-10, atol=1e-10)
    assert calc.stats["builds"] == 1
    # a move beyond skin/2 rebuilds
    p = atoms.positions.copy()
    p[0] += [calc.skin, 0, 0]
    atoms.positions = p
    F = atoms.get_forces()
    assert calc.stats["builds"] == 2
    _, Fr, _, _ = cellcell_reference(atoms.positions, atoms.arrays["director"],
                                     atoms.arrays["length"], P)
    np.testing.assert_allclose(F, Fr, rtol=1e-10, atol=1e-10)
    # a change of N rebuilds whatever depends on N
    b = atoms[:30]
    b.calc = calc
    F = b.get_forces()
    _, Fr, _, _ = cellcell_reference(b.positions, b.arrays["director"], b.arrays["length"], P)
    np.testing.assert_allclose(F, Fr, rtol=1e-10, atol=1e-10)
    assert calc.stats["builds"] == 3


def test_parallel_kernel_matches_serial():
    from asefilm.kernels.cellcell import cellcell_forces
    from asefilm.kernels.neighbors import build_half_list, chunk_bounds
    atoms = dense_rods(n=200, box=11.0, seed=9)
    x = atoms.positions
    u = atoms.arrays["director"]
    h = 0.5 * atoms.arrays["length"]
    r = atoms.arrays["radius"]
    o1, n1 = build_half_list.serial(x, u, h, r, 0.4)
    o2, n2 = build_half_list.parallel(x, u, h, r, 0.4)
    assert np.array_equal(o1, o2) and np.array_equal(n1, n2)
    res1 = cellcell_forces.serial(x, u, h, r, A, B, DC, P.closest_point_eps, o1, n1,
                                  chunk_bounds(o1, 1), True)
    res2 = cellcell_forces.parallel(x, u, h, r, A, B, DC, P.closest_point_eps, o1, n1,
                                    chunk_bounds(o1, 4), True)
    for a, b in zip(res1[:5], res2[:5]):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert res1[5] == res2[5]


def _tilted(theta, axis):
    return rotation_matrix(axis, theta) @ np.array([1.0, 0.0, 0.0])


def test_regularised_closest_points_analytic():
    """The contact distance is ``sqrt(G)``, ``G = min |p_i - p_j|^2 + eps (s^2
    + t^2)``, and the force ``F(2R - sqrt(G)) (p_i - p_j)/sqrt(G)``."""
    eps = P.closest_point_eps
    assert eps > 0
    L, delta = 2.0, 0.2
    # collinear cap to cap: the corner s = L/2, t = -L/2
    D = L + 2 * P.R - delta
    atoms = pair([D, 0, 0], [1, 0, 0], [1, 0, 0], L, L)
    F = atoms.get_forces()
    gap = D - L
    dist = np.sqrt(gap**2 + eps * 2 * (L / 2) ** 2)
    np.testing.assert_allclose(F[1], [f_of(2 * P.R - dist) * gap / dist, 0, 0], rtol=1e-12)
    np.testing.assert_allclose(atoms.calc.get_property("torques", atoms), 0, atol=1e-14)
    # antiparallel, offset by 1.0 along the axis: G = (s + t - 1)^2 + d^2 +
    # eps (s^2 + t^2) is least at s = t = 1/(2 + eps), near the middle (0.5)
    # of the overlap that the unregularised contact takes
    d = 2 * P.R - 0.1
    atoms = pair([1.0, d, 0], [1, 0, 0], [-1, 0, 0], 3.0, 3.0)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    s = 1.0 / (2.0 + eps)
    gvec = np.array([2 * s - 1, -d, 0.0])  # p_i - p_j
    dist = np.sqrt(gvec @ gvec + 2 * eps * s**2)
    # the axial part 2s - 1 ~ -eps/2 comes from a 2x2 solve of condition
    # ~2/eps: round-off f (2/eps) eps_mach ~ 1e-9 pN
    np.testing.assert_allclose(F[0], f_of(2 * P.R - dist) * gvec / dist, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(F[1], -F[0], rtol=1e-15)
    np.testing.assert_allclose(T[0], np.cross([s, 0, 0], F[0]), rtol=1e-12)
    np.testing.assert_allclose(T[1], np.cross([-s, 0, 0], F[1]), rtol=1e-12)


def test_regularisation_bounds_the_sweep_of_near_parallel_contacts():
    """Two rods side by side, 5e-5 rad apart out of their plane: without the
    regularisation a 1e-4 um move sweeps the closest point along the rods and
    the torque by the force times the half length; with it the torque moves
    by less than 1e-3 of that, and is still minus the energy's derivative."""
    u2 = _tilted(5e-5, [0, 1, 0])

    def torque(params, dz):
        atoms = pair([0.2, 1.3, dz], [1, 0, 0], u2, 3.0, 2.6, params=params)
        return atoms.calc.get_property("torques", atoms)[0, 2], atoms

    T0, atoms = torque(P0, 0.0)
    scale = np.linalg.norm(atoms.get_forces()[0]) * 1.3  # force x shorter half length
    swing0 = abs(torque(P0, 1e-4)[0] - torque(P0, -1e-4)[0])
    swing = abs(torque(P, 1e-4)[0] - torque(P, -1e-4)[0])
    assert swing0 > 1.5 * scale
    assert swing < 1e-3 * scale


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-7, 5e-5, 1e-3, 3e-2])
def test_near_parallel_forces_and_torques_are_energy_derivatives(theta):
    """Central differences of the energy against forces and torques for
    nearly parallel rods in contact, tilted in and out of their plane, offset
    along their axes (the regularised closest points)."""
    rng = np.random.default_rng(int(theta * 1e9) % 1000)
    for axis in ([0, 0, 1], [0, 1, 0], [0.3, 0.5, 0.8]):
        atoms = pair([rng.uniform(-1, 1), 1.25, rng.uniform(-0.1, 0.1)], [1, 0, 0],
                     _tilted(theta, axis), 2.0, 2.5)
        F = atoms.get_forces()
        T = atoms.calc.get_property("torques", atoms)
        tol = 1e-6 * abs(F).max()  # O(h^2 U''') + round-off U eps_mach / h ~ 1e-7 pN
        for a in range(2):
            for c in range(3):
                assert fd_force(atoms, a, c, 1e-7) == pytest.approx(F[a, c], abs=tol)
                assert fd_torque(atoms, a, c, 1e-7) == pytest.approx(T[a, c], abs=tol)


def test_properties_without_atoms_are_those_of_the_last_state():
    """As ASE's calculators: calc.get_property(name) without atoms is the
    value at the state of the last calculation, also after the Atoms moved on."""
    atoms = pair([0, 1.5, 0], [1, 0, 0], [1, 0, 0], 2.0, 2.0)
    E = atoms.get_potential_energy()
    F = atoms.get_forces()
    calc = atoms.calc
    np.testing.assert_array_equal(calc.get_forces(), F)
    atoms.arrays["positions"][1, 1] -= 0.1  # moved, not evaluated
    calc.results.pop("stress", None)
    s = calc.get_stress()  # of the last state
    ref = atoms.copy()
    ref.positions[1, 1] += 0.1
    ref.calc = BiofilmCalculator(P)
    np.testing.assert_allclose(s, ref.get_stress(), rtol=1e-13, atol=1e-15)
    assert calc.get_potential_energy() == E


def test_scatter_add_rows_is_numpys_indexed_add():
    """The calculator's scatter of a term's per-agent results: with distinct
    indices exactly numpy's A[idx] += a; a repeated index adds every row
    (numpy.add.at), where fancy indexing would keep only one."""
    from asefilm.kernels.integrate import scatter_add_rows
    rng = np.random.default_rng(3)
    A = rng.standard_normal((50, 3))
    a = rng.standard_normal((20, 3))
    idx = rng.choice(50, 20, replace=False)
    ref = A.copy()
    ref[idx] += a
    out = A.copy()
    scatter_add_rows(idx, out, a)
    assert np.array_equal(out, ref)  # one addition per element: bitwise equal
    rep = np.array([4, 7, 4, 4, 0])
    ref = A.copy()
    np.add.at(ref, rep, a[:5])
    out = A.copy()
    scatter_add_rows(rep, out, a[:5])
    np.testing.assert_allclose(out, ref, rtol=1e-15, atol=1e-15)
    assert not np.allclose(out[4], A[4] + a[2])  # all three rows of index 4 added


def test_differs_is_not_array_equal():
    """The calculator's compiled state comparison against numpy's: any
    element (in any block of its blocked loop), NaN differing from itself,
    -0.0 equal to 0.0, every dtype it takes."""
    from asefilm.kernels.integrate import differs
    rng = np.random.default_rng(5)
    for n in (0, 1, 511, 512, 513, 5000):
        a = rng.standard_normal(n)
        assert not differs(a, a.copy())
        for k in {0, n // 2, n - 1} if n else ():
            b = a.copy()
            b[k] = np.nextafter(b[k], np.inf)  # one ulp, in the first, a middle or the last block
            assert differs(a, b) and not np.array_equal(a, b)
    z = np.array([0.0, np.nan])
    assert differs(z, z.copy()) == (not np.array_equal(z, z.copy()))
    assert not differs(np.array([0.0]), np.array([-0.0]))
    for dt in (np.int8, np.int64, np.bool_, np.float32):
        a = np.zeros(1500, dt)
        b = a.copy()
        assert not differs(a, b)
        b[1200] = 1
        assert differs(a, b)


def test_rows_differ_is_not_array_equal_of_the_gathered_rows():
    """The anchored-gel check compares x[idx] with a stored copy in place:
    the same answer as gathering them, for a change in any block of rows,
    NaN and -0.0 included, and a change outside idx ignored."""
    from asefilm.kernels.integrate import rows_differ
    rng = np.random.default_rng(7)
    x = rng.standard_normal((2000, 3))
    idx = np.sort(rng.choice(2000, 700, replace=False))
    ref = x[idx].copy()
    assert not rows_differ(x, idx, ref)
    for k in (0, 255, 256, 699):
        y = x.copy()
        y[idx[k], k % 3] = np.nextafter(y[idx[k], k % 3], -np.inf)
        assert rows_differ(y, idx, ref) and not np.array_equal(y[idx], ref)
    outside = np.setdiff1d(np.arange(2000), idx)[0]
    y = x.copy()
    y[outside] += 1.0
    assert not rows_differ(y, idx, ref)
    y = x.copy()
    y[idx[3], 0] = np.nan
    r2 = y[idx].copy()
    assert rows_differ(y, idx, r2) == (not np.array_equal(y[idx], r2))  # NaN differs
    y = x.copy()
    y[idx[5], 1] = 0.0
    r3 = y[idx].copy()
    r3[5, 1] = -0.0
    assert not rows_differ(y, idx, r3)
    assert not rows_differ(x, idx[:0], ref[:0])
