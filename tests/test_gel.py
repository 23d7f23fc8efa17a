"""Gel network: kernels (finite differences, Newton, virial), preparation, errors."""
import dataclasses
import math
import re

import numpy as np
import pytest

from asefilm import ParameterError
from asefilm.agents import ARRAY_SPECS, GEL
from asefilm.gel import (ActiveRegion, Cylinder, GelParameters, biaxial_compression,
                         bond_stiffness_for, frozen_radius, prepare_gel)
from asefilm.kernels.gel import (angle_forces, angle_values, bond_forces, group_angles,
                                 group_bounds, pack_angles, pack_bounds, pack_values,
                                 packed_angle_forces, term_bounds)

RNG_SEED = 20240617


# ---------------------------------------------------------------- references
def bond_energy_ref(x, bonds, rest, k):
    d = np.linalg.norm(x[bonds[:, 0]] - x[bonds[:, 1]], axis=1)
    return float(np.sum(0.5 * k * (d - rest) ** 2))


def angle_energy_ref(x, angles, rest, k):
    a = x[angles[:, 0]] - x[angles[:, 1]]
    b = x[angles[:, 2]] - x[angles[:, 1]]
    c = np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    z = np.arccos(np.clip(c, -1, 1))
    return float(np.sum(0.5 * k * (z - rest) ** 2))


def angle_terms_ref(x, angles, rest, k):
    """Per-term angle energies, forces and centroid virials (readable numpy).

    ``zeta = atan2(|a x b|, a.b)``, ``f_i = k s (n x a)/|a|^2``,
    ``f_k = k s (b x n)/|b|^2``, ``n = a x b/|a x b|`` (no exactly collinear
    angle), and the arrays of the formulas for the error bound of
    :func:`assert_matches_ref`.
    """
    i, j, m = angles.T
    a = x[i] - x[j]
    b = x[m] - x[j]
    c = np.cross(a, b)
    cn = np.linalg.norm(c, axis=1)
    zeta = np.arctan2(cn, np.sum(a * b, axis=1))
    s = zeta - rest
    n = c / cn[:, None]
    fi = (k * s / np.sum(a * a, axis=1))[:, None] * np.cross(n, a)
    fk = (k * s / np.sum(b * b, axis=1))[:, None] * np.cross(b, n)
    fj = -(fi + fk)
    g = (a + b) / 3.0
    E = np.zeros(len(x))
    F = np.zeros((len(x), 3))
    W = np.zeros((len(x), 3, 3))
    for idx, f, r in ((i, fi, g - a), (j, fj, g), (m, fk, g - b)):
        np.add.at(E, idx, 0.5 * k * s * s / 3.0)
        np.add.at(F, idx, f)
        np.add.at(W, idx, r[:, :, None] * f[:, None, :])
    la = np.linalg.norm(a, axis=1)
    lb = np.linalg.norm(b, axis=1)
    return E, F, W, dict(s=s, sin=np.sin(zeta), lmin=np.minimum(la, lb),
                         lmax=np.maximum(la, lb))


def assert_matches_ref(got, x, angles, rest, k):
    """Energies, forces and virials against :func:`angle_terms_ref`, to round-off.

    Both angles are within c eps (absolute) of the exact angle and both force
    directions ``(v - cos u)/sin`` and ``n x u`` within c eps/sin; with c = 16
    (a few roundings in each, with margin) a term's force differs by at most
    ``c eps k (1 + |s|/sin)/|a|``, its energy share by ``c eps k |s| (1 + |s|)``
    and its virial share by ``|r| dF + c eps |r| |f|``; the bounds add up
    over the terms of each particle.
    """
    E0, F0, W0, q = angle_terms_ref(x, angles, rest, k)
    E, F, W = got
    c = 16 * np.finfo(float).eps
    df = c * k * (1 + np.abs(q["s"]) / q["sin"]) / q["lmin"]
    de = c * k * np.abs(q["s"]) * (1 + np.abs(q["s"]))
    f = k * np.abs(q["s"]) / (q["lmin"] * q["sin"])
    dw = q["lmax"] * (df + c * f)
    bounds = [np.zeros(len(x)) for _ in range(3)]
    for idx, mult in ((angles[:, 0], 1), (angles[:, 1], 2), (angles[:, 2], 1)):
        for bnd, d in zip(bounds, (de, df, dw)):
            np.add.at(bnd, idx, mult * d)
    assert np.all(np.abs(E - E0) <= bounds[0])
    assert np.all(np.linalg.norm(F - F0, axis=1) <= bounds[1])
    if len(W):
        assert np.all(np.abs(W - W0).max(axis=(1, 2)) <= bounds[2])


def run_bonds(x, bonds, rest, k, nch=1, virial=False):
    return bond_forces.serial(x, bonds, rest, k, term_bounds(len(bonds), nch), virial)


def run_angles(x, angles, rest, k, nch=1, virial=False, parallel=False):
    groups = group_angles(angles)
    kernel = angle_forces.parallel if parallel else angle_forces.serial
    return kernel(x, rest, k, *groups, group_bounds(groups[3], nch), virial)


def energy_fn(kind, topo, rest, k):
    run = run_bonds if kind == "bonds" else run_angles
    return lambda x: run(x, topo, rest, k)[0].sum()


def central_difference(fun, x, h):
    g = np.zeros_like(x)
    for i in range(x.shape[0]):
        for a in range(3):
            xp = x.copy()
            xm = x.copy()
            xp[i, a] += h
            xm[i, a] -= h
            g[i, a] = (fun(xp) - fun(xm)) / (2 * h)
    return g


def random_bonds(rng, n=12, nb=30):
    x = rng.uniform(-1.5, 1.5, size=(n, 3))
    bonds = np.array([rng.choice(n, 2, replace=False) for _ in range(nb)], np.int64)
    rest = rng.uniform(0.5, 1.5, nb)
    k = rng.uniform(0.5, 2.0, nb)
    return x, bonds, rest, k


def random_angles(rng, n=12, na=30):
    x = rng.uniform(-1.5, 1.5, size=(n, 3))
    angles = np.array([rng.choice(n, 3, replace=False) for _ in range(na)], np.int64)
    rest = rng.uniform(0.3, 3.0, na)
    k = rng.uniform(0.5, 2.0, na)
    return x, angles, rest, k


def near_collinear(rng, dev, n_each=4):
    """Triplets with angles within ``dev`` (rad) of pi and of 0."""
    xs, angs = [], []
    for m in range(2 * n_each):
        j = rng.normal(size=3)
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        p = np.cross(u, rng.normal(size=3))
        p /= np.linalg.norm(p)
        la, lb = rng.uniform(0.7, 1.3, 2)
        target = math.pi - dev if m < n_each else dev
        w = math.cos(target) * u + math.sin(target) * p
        xs += [j + la * u, j, j + lb * w]
        angs.append([3 * m, 3 * m + 1, 3 * m + 2])
    angles = np.array(angs, np.int64)
    rest = rng.uniform(0.5, 2.5, len(angles))
    return np.array(xs), angles, rest, rng.uniform(0.5, 2.0, len(angles))


# ------------------------------------------------------------------ kernels
@pytest.mark.parametrize("kind", ["bonds", "angles"])
def test_forces_are_central_differences_of_the_energy(kind):
    rng = np.random.default_rng(RNG_SEED)
    x, topo, rest, k = (random_bonds if kind == "bonds" else random_angles)(rng)
    run = run_bonds if kind == "bonds" else run_angles
    E, F, _ = run(x, topo, rest, k)
    ref = bond_energy_ref if kind == "bonds" else angle_energy_ref
    # the energy against a readable numpy reference: float64 round-off
    assert E.sum() == pytest.approx(ref(x, topo, rest, k), rel=1e-12)
    # h = 1e-5 um: truncation h^2 E''' ~ 1e-10, round-off eps E/h ~ 1e-11
    g = central_difference(energy_fn(kind, topo, rest, k), x, 1e-5)
    np.testing.assert_allclose(F, -g, atol=1e-8 * np.abs(F).max())


@pytest.mark.parametrize("dev", [1e-3, 1e-6])
def test_angle_forces_near_collinear(dev):
    rng = np.random.default_rng(RNG_SEED + 1)
    x, angles, rest, k = near_collinear(rng, dev)
    E, F, W = run_angles(x, angles, rest, k, virial=True)
    assert np.all(np.isfinite(F)) and np.all(np.isfinite(W))
    # the angles are exact: atan2 keeps full relative precision near 0 and pi
    z = angle_values(x, angles)
    np.testing.assert_allclose(np.minimum(z, math.pi - z), dev, rtol=1e-6)
    # zeta is smooth within the perpendicular distance |a| dev of the axis;
    # h = 1e-3 that distance bounds the truncation error by ~1e-6 relative
    h = 1e-3 * 0.7 * dev
    g = central_difference(energy_fn("angles", angles, rest, k), x, h)
    # round-off of the energy difference: eps * E / h
    tol = 1e-5 * np.abs(F).max() + 4 * 2.2e-16 * E.sum() / h
    np.testing.assert_allclose(F, -g, atol=tol)


def test_exactly_collinear_angles_give_finite_balanced_forces():
    x = np.array([[1.0, 0, 0], [0, 0, 0], [-2.0, 0, 0], [0, 1.0, 1.0], [0, 0, 0.0], [0, 2, 2.0]])
    x[3:] += 5.0
    angles = np.array([[0, 1, 2], [3, 4, 5]], np.int64)  # zeta = pi and zeta = 0
    rest = np.array([2.0, 1.0])
    k = np.array([1.0, 1.5])
    E, F, _ = run_angles(x, angles, rest, k)
    assert np.all(np.isfinite(F))
    # one-sided derivative: |f_i| = k |zeta - rest| / |a|
    assert np.linalg.norm(F[0]) == pytest.approx(1.0 * (math.pi - 2.0) / 1.0, rel=1e-12)
    assert np.linalg.norm(F[3]) == pytest.approx(1.5 * 1.0 / math.sqrt(2.0), rel=1e-12)
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-14)
    np.testing.assert_allclose(np.cross(x, F).sum(axis=0), 0.0, atol=1e-13)


@pytest.mark.parametrize("kind", ["bonds", "angles"])
def test_newton_third_law_and_virial(kind):
    rng = np.random.default_rng(RNG_SEED + 2)
    x, topo, rest, k = (random_bonds if kind == "bonds" else random_angles)(rng, 30, 80)
    x += 7.0  # away from the origin: torques and virials must not depend on it
    run = run_bonds if kind == "bonds" else run_angles
    E, F, W = run(x, topo, rest, k, virial=True)
    scale = np.abs(F).max()
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-13 * scale * len(x))
    np.testing.assert_allclose(np.cross(x, F).sum(axis=0), 0.0, atol=1e-12 * scale * len(x))
    # the per-agent shares sum to the exact virial -sum x (x) f
    np.testing.assert_allclose(W.sum(axis=0), -np.einsum("ia,ib->ab", x, F),
                               atol=1e-12 * scale * len(x) * 10)
    # and that is the strain derivative of the energy: dE/d eps = sym(sum W)
    fun = energy_fn(kind, topo, rest, k)
    h = 1e-6
    dE = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            e = np.zeros((3, 3))
            e[a, b] = h
            dE[a, b] = (fun(x @ (np.eye(3) + e).T) - fun(x @ (np.eye(3) - e).T)) / (2 * h)
    Wt = W.sum(axis=0)
    np.testing.assert_allclose(0.5 * (dE + dE.T), 0.5 * (Wt + Wt.T), atol=1e-6 * np.abs(Wt).max())
    # the energy shares sum to the energy
    assert E.sum() == pytest.approx((bond_energy_ref if kind == "bonds" else
                                     angle_energy_ref)(x, topo, rest, k), rel=1e-12)


@pytest.mark.parametrize("kind", ["bonds", "angles"])
def test_thread_chunks_give_the_same_sums(kind):
    rng = np.random.default_rng(RNG_SEED + 3)
    x, topo, rest, k = (random_bonds if kind == "bonds" else random_angles)(rng, 40, 200)
    run = run_bonds if kind == "bonds" else run_angles
    one = run(x, topo, rest, k, 1, True)
    four = run(x, topo, rest, k, 4, True)
    for p, q in zip(one, four):
        np.testing.assert_allclose(p, q, rtol=1e-12, atol=1e-14)


def test_angle_groups_cover_every_angle_once():
    rng = np.random.default_rng(RNG_SEED + 4)
    # a vertex with 40 arms (780 angles: more arms and angles than one group
    # holds), then random angles in random order, with repeated members
    star = np.array([[p, 0, q] for p in range(1, 41) for q in range(p + 1, 41)], np.int64)
    other = np.array([rng.choice(60, 3, replace=False) for _ in range(300)], np.int64)
    other[:20, 2] = other[:20, 0]  # i == k
    angles = np.concatenate([star, other])
    vertex, arm_ptr, arms, angle_ptr, slots = group_angles(angles)
    assert angle_ptr[0] == 0 and angle_ptr[-1] == len(angles) and arm_ptr[-1] == len(arms)
    assert np.all(np.diff(angle_ptr) >= 1) and np.all(np.diff(angle_ptr) <= 256)
    assert np.all(np.diff(arm_ptr) >= 1) and np.all(np.diff(arm_ptr) <= 32)
    assert np.searchsorted(angle_ptr, len(star)) >= 4  # the star is split
    g = np.repeat(np.arange(len(vertex)), np.diff(angle_ptr))
    np.testing.assert_array_equal(vertex[g], angles[:, 1])
    np.testing.assert_array_equal(arms[arm_ptr[g] + slots[:, 0]], angles[:, 0])
    np.testing.assert_array_equal(arms[arm_ptr[g] + slots[:, 1]], angles[:, 2])
    # arms are distinct within a group
    for h in range(len(vertex)):
        a = arms[arm_ptr[h]:arm_ptr[h + 1]]
        assert len(np.unique(a)) == len(a)


def test_angle_kernel_equals_the_per_term_reference():
    rng = np.random.default_rng(RNG_SEED + 5)
    star = np.array([[p, 0, q] for p in range(1, 41) for q in range(p + 1, 41)], np.int64)
    x = rng.normal(size=(60, 3))
    angles = np.concatenate([star, np.array([rng.choice(60, 3, replace=False)
                                             for _ in range(300)], np.int64)])
    rest = rng.uniform(0.3, 3.0, len(angles))
    k = rng.uniform(0.5, 2.0, len(angles))
    for nch, parallel in ((1, False), (3, False), (2, True)):
        got = run_angles(x, angles, rest, k, nch, True, parallel)
        assert_matches_ref(got, x, angles, rest, k)
        # the forces do not depend on whether the virials are asked for
        np.testing.assert_array_equal(run_angles(x, angles, rest, k, nch, False, parallel)[1],
                                      got[1])


def run_packed(x, angles, rest, k, nch=1, virial=False, parallel=False):
    packs = pack_angles(angles)
    kernel = packed_angle_forces.parallel if parallel else packed_angle_forces.serial
    return kernel(x, pack_values(packs[6], rest, k), *packs[:6], pack_bounds(packs[4], nch),
                  virial)


def repeated_angles(rng, n=50, na=400):
    """A 40-arm star, random angles, exact repeats, reversed repeats and ``i == k``."""
    star = np.array([[p, 0, q] for p in range(1, 41) for q in range(p + 1, 41)], np.int64)
    other = np.array([rng.choice(n, 3, replace=False) for _ in range(na)], np.int64)
    angles = np.concatenate([star, other, other[:30], other[30:60, ::-1], star[:5]])
    angles[-10:, 2] = angles[-10:, 0]  # i == k
    return angles[rng.permutation(len(angles))]


def test_angle_packs_cover_every_angle_once():
    rng = np.random.default_rng(RNG_SEED + 9)
    angles = repeated_angles(rng) + 7  # atoms 0..6 in no angle
    members, vertex, arm_ptr, arms, pair_ptr, pairs, angle = pack_angles(angles)
    W = vertex.shape[1]
    np.testing.assert_array_equal(members, np.unique(angles))
    assert angle.shape == (len(pairs), W) and arms.shape == (arm_ptr[-1], W)
    assert len(vertex) == len(arm_ptr) - 1 == len(pair_ptr) - 1
    assert pairs.dtype == np.uint16 and np.all(pairs[:, 0] <= pairs[:, 1])
    # every angle in exactly one slot and lane, on its vertex and arms
    t = angle[angle >= 0]
    np.testing.assert_array_equal(np.sort(t), np.arange(len(angles)))
    b = np.repeat(np.arange(len(vertex)), np.diff(pair_ptr))
    r, L = np.nonzero(angle >= 0)
    t = angle[r, L]
    np.testing.assert_array_equal(members[vertex[b[r], L]], angles[t, 1])
    ends = members[np.stack([arms[arm_ptr[b[r]] + pairs[r, 0], L],
                             arms[arm_ptr[b[r]] + pairs[r, 1], L]], 1)]
    np.testing.assert_array_equal(np.sort(ends, 1), np.sort(angles[t][:, [0, 2]], 1))
    for h in range(len(vertex)):
        # slots p-major and distinct; a lane's arms distinct, then the vertex (a zero arm)
        pq = pairs[pair_ptr[h]:pair_ptr[h + 1]].astype(np.int64)
        assert np.all(np.diff(pq[:, 0]) >= 0)
        assert len(np.unique(pq[:, 0] * 65536 + pq[:, 1])) == len(pq)
        for lane in range(W):
            a = arms[arm_ptr[h]:arm_ptr[h + 1], lane]
            real = a[a != vertex[h, lane]]
            assert len(np.unique(real)) == len(real)
            assert np.all(a[len(real):] == vertex[h, lane])
    # repeats of an arm pair at one vertex go to other groups: the star's
    # vertex has two lanes, and so has each repeated angle's
    assert np.count_nonzero(members[vertex] == 7 + 0) >= 2


def test_packed_kernel_on_repeated_angles_equals_the_reference():
    rng = np.random.default_rng(RNG_SEED + 10)
    angles = repeated_angles(rng)
    x = rng.normal(size=(50, 3))
    keep = angles[:, 0] != angles[:, 2]  # i == k: no angle for the reference
    rest = rng.uniform(0.3, 3.0, len(angles))
    k = rng.uniform(0.5, 2.0, len(angles))
    got = run_packed(x, angles[keep], rest[keep], k[keep], 2, True)
    assert_matches_ref(got, x, angles[keep], rest[keep], k[keep])
    # an angle i-j-i has zeta = 0: the energy k rest^2/2, no net force on i
    E, F, W = run_packed(x, angles, rest, k, 3, True)
    ii = ~keep
    assert E.sum() == pytest.approx(got[0].sum() + np.sum(0.5 * k[ii] * rest[ii] ** 2),
                                    rel=1e-13)
    np.testing.assert_allclose(F, got[1], rtol=0, atol=1e-13 * np.abs(got[1]).max())
    for nch, parallel in ((1, False), (4, False), (3, True)):
        for p, q in zip(run_packed(x, angles, rest, k, nch, True, parallel), (E, F, W)):
            np.testing.assert_allclose(p, q, rtol=1e-12, atol=1e-14)


def test_packed_kernel_touches_only_the_particles_in_angles():
    rng = np.random.default_rng(RNG_SEED + 11)
    sub = rng.permutation(90)[:40]  # the particles in angles, among 90
    _, local, rest, k = random_angles(rng, 40, 150)
    x = rng.normal(size=(90, 3))
    angles = sub[local]
    full = run_packed(x, angles, rest, k, 1, True)
    # the same angles on the particles alone, numbered 0..39
    order = np.argsort(sub)
    compact = np.empty(90, np.int64)
    compact[sub[order]] = np.arange(40)
    alone = run_packed(x[sub[order]], compact[angles], rest, k, 1, True)
    for p, q in zip(full, alone):
        np.testing.assert_array_equal(p[sub[order]], q)
    others = np.setdiff1d(np.arange(90), sub)
    assert all(np.all(p[others] == 0.0) for p in full)
    # positions of the other particles are never read
    y = x.copy()
    y[others] = np.nan
    for p, q in zip(run_packed(y, angles, rest, k, 1, True), full):
        np.testing.assert_array_equal(p, q)


def test_member_on_the_vertex_gives_angle_zero_and_no_force():
    rng = np.random.default_rng(RNG_SEED + 6)
    x = rng.normal(size=(6, 3))
    x[1] = x[0]  # atom 1 sits on the vertex 0
    angles = np.array([[1, 0, 2], [2, 0, 3], [3, 0, 4], [1, 0, 1]], np.int64)
    rest = np.array([1.0, 1.2, 2.0, 0.5])
    k = np.array([2.0, 1.0, 1.5, 1.0])
    E, F, _ = run_angles(x, angles, rest, k)
    np.testing.assert_array_equal(angle_values(x, angles)[[0, 3]], 0.0)
    # the two angles with atom 1 count with zeta = 0 and push on nobody
    E1, F1, _ = run_angles(x, angles[1:3], rest[1:3], k[1:3])
    assert E.sum() == pytest.approx(E1.sum() + 0.5 * 2.0 * 1.0 + 0.5 * 1.0 * 0.25, rel=1e-14)
    np.testing.assert_allclose(F, F1, rtol=0, atol=1e-15 * np.abs(F1).max())
    assert np.all(F[1] == 0.0)


def test_angle_values_are_exact_to_a_few_ulp():
    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.skip("needs an extended-precision long double for the reference")
    rng = np.random.default_rng(RNG_SEED + 7)
    n = 20000
    z = np.concatenate([rng.uniform(0, math.pi, n), 10 ** rng.uniform(-12, -1, n),
                        math.pi - 10 ** rng.uniform(-12, -1, n),
                        math.pi / 2 + rng.uniform(-1e-3, 1e-3, n)])
    u = rng.normal(size=(len(z), 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    p = np.cross(u, rng.normal(size=(len(z), 3)))
    p /= np.linalg.norm(p, axis=1)[:, None]
    lengths = rng.uniform(0.5, 2.0, (len(z), 2))
    j = rng.normal(size=(len(z), 3))
    x = np.concatenate([j, j + lengths[:, :1] * u,
                        j + lengths[:, 1:] * (np.cos(z)[:, None] * u + np.sin(z)[:, None] * p)])
    N = len(z)
    angles = np.stack([np.arange(N) + N, np.arange(N), np.arange(N) + 2 * N], 1)
    got = angle_values(x, angles)
    # reference: the exact angle of the arms as rounded, 2 atan2(|a^ - b^|, |a^ + b^|)
    # in extended precision (the arms and their unit vectors are formed as in the kernel)
    def unit(arm):  # as the kernel rounds it: arm * (1/|arm|)
        r = np.sqrt(arm[:, 0] * arm[:, 0] + arm[:, 1] * arm[:, 1] + arm[:, 2] * arm[:, 2])
        return (arm * (1.0 / r)[:, None]).astype(np.longdouble)
    ua = unit(x[N:2 * N] - x[:N])
    ub = unit(x[2 * N:] - x[:N])
    ref = 2 * np.arctan2(np.sqrt(((ua - ub) ** 2).sum(1)), np.sqrt(((ua + ub) ** 2).sum(1)))
    ulp = np.abs(got.astype(np.longdouble) - ref) / np.spacing(ref.astype(float))
    # sqrt and the rational function (1 ulp) and some ten roundings: 8 ulp
    assert float(ulp.max()) <= 8.0


# -------------------------------------------------------------- preparation
@pytest.fixture(scope="module")
def block():
    return prepare_gel(GelParameters(), (11.5, 11.5, 11.5), seed=3, vacate_radius=2.5)


def structure_factor_max(x, L, qmin=2.0, qmax=12.0):
    """max over the box's reciprocal grid of |sum exp(i q.x)|^2 / N, qmin < |q| < qmax."""
    nmax = int(qmax * L / (2 * math.pi)) + 1
    n = np.arange(-nmax, nmax + 1)
    q = 2 * math.pi / L * np.stack(np.meshgrid(n, n, n, indexing="ij"), -1).reshape(-1, 3)
    qn = np.linalg.norm(q, axis=1)
    q = q[(qn > qmin) & (qn < qmax) & ((q[:, 0] > 0) | ((q[:, 0] == 0) & (q[:, 1] > 0)) |
                                        ((q[:, 0] == 0) & (q[:, 1] == 0) & (q[:, 2] > 0)))]
    best = 0.0
    for chunk in np.array_split(q, max(1, len(q) // 500)):
        ph = x @ chunk.T
        s = (np.cos(ph).sum(0) ** 2 + np.sin(ph).sum(0) ** 2) / len(x)
        best = max(best, float(s.max()))
    return best


def test_preparation_is_stress_free(block):
    r = block.compute(want_virial=True)
    assert r["energy"] == 0.0
    assert np.abs(r["forces"]).max() == 0.0
    assert np.abs(r["virials"]).max() == 0.0
    # the network is connected in the bulk: about 12 bonds per particle
    z = 2 * len(block.bonds) / block.n_particles
    assert 10.0 < z < 14.0
    assert len(block.angles) > 0
    assert np.all(block.rest_lengths < block.params.bond_cutoff)
    assert block.rest_lengths.min() > 0.7 * block.params.packing_diameter


def test_network_angles_match_the_reference_at_strained_positions(block):
    rng = np.random.default_rng(RNG_SEED + 8)
    x = block.positions + rng.normal(scale=0.05, size=block.positions.shape)
    r = block.compute(x, want_virial=True, terms=("angles",))
    assert_matches_ref((r["energies"], r["forces"], r["virials"]), x, block.angles,
                       block.rest_angles, block.k_angle)
    # the vertex groups and packs are derived once, and again when the angles are replaced
    assert block.angle_groups is block.angle_groups
    packs = block.angle_packs
    assert all(p is q for p, q in zip(packs, block.angle_packs))
    order = rng.permutation(len(block.angles))
    shuffled = dataclasses.replace(block, angles=block.angles[order],
                                   rest_angles=block.rest_angles[order],
                                   k_angle=block.k_angle[order])
    assert len(shuffled.angle_groups[0]) > len(block.angle_groups[0])
    s = shuffled.compute(x, want_virial=True, terms=("angles",))
    assert_matches_ref((s["energies"], s["forces"], s["virials"]), x, block.angles,
                       block.rest_angles, block.k_angle)


def test_network_angle_values_follow_replaced_stiffnesses(block):
    rng = np.random.default_rng(RNG_SEED + 12)
    x = block.positions + rng.normal(scale=0.05, size=block.positions.shape)
    net = dataclasses.replace(block)
    one = net.compute(x, terms=("angles",))
    packs = net.angle_packs
    net.k_angle = 2.0 * block.k_angle  # doubling is exact in every term
    two = net.compute(x, terms=("angles",))
    np.testing.assert_array_equal(two["forces"], 2.0 * one["forces"])
    np.testing.assert_array_equal(two["energies"], 2.0 * one["energies"])
    # the packs are kept, their values are not
    assert all(p is q for p, q in zip(packs[1:], net.angle_packs[1:]))
    assert net.angle_packs[0] is not packs[0]
    net.rest_angles = block.rest_angles + 0.1
    shifted = net.compute(x, terms=("angles",))
    assert_matches_ref((shifted["energies"], shifted["forces"], np.zeros((0, 3, 3))), x,
                       block.angles, block.rest_angles + 0.1, 2.0 * block.k_angle)


def test_preparation_is_deterministic_for_a_seed(block):
    again = prepare_gel(GelParameters(), (11.5, 11.5, 11.5), seed=3, vacate_radius=2.5)
    other = prepare_gel(GelParameters(), (11.5, 11.5, 11.5), seed=4, vacate_radius=2.5)
    assert np.array_equal(block.positions, again.positions)
    assert np.array_equal(block.bonds, again.bonds)
    assert np.array_equal(block.angles, again.angles)
    assert np.array_equal(block.rest_angles, again.rest_angles)
    assert other.positions.shape != block.positions.shape or \
        not np.allclose(other.positions, block.positions)


def test_preparation_is_amorphous_and_uniform():
    L = 11.5
    p = GelParameters()
    net = prepare_gel(p, (L, L, L), seed=5, vacate_radius=0.0)
    # control: the paper's bcc lattice (a = 1.15) in the same box has Bragg peaks of height N
    g = np.arange(10) * p.spacing - L / 2
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    bcc = np.concatenate([base, base + p.spacing / 2])
    assert structure_factor_max(bcc, L) > 0.9 * len(bcc)
    # the prepared network: no peak above 2 % of N (exponential statistics over
    # ~1e4 wave vectors give max S ~ S(q) ln(1e4) ~ 20, 0.7 % of N)
    s = structure_factor_max(net.positions, L)
    assert s < 0.02 * net.n_particles, s
    # density: the particle count matches 2/spacing^3 and is uniform over octants
    assert net.n_particles == pytest.approx(p.number_density * L**3, rel=1e-3)
    counts = np.bincount(((net.positions > 0) * [1, 2, 4]).sum(1), minlength=8)
    assert counts.std() / counts.mean() < 0.03  # Poisson would give 0.05


def test_vacated_regions_and_anchors():
    p = GelParameters()
    e = (12.0, 13.0, 10.0)
    c = (1.0, -0.5, 0.5)
    net = prepare_gel(p, e, seed=1, vacate_center=c, vacate_radius=3.0, anchor_width=1.5)
    d = np.linalg.norm(net.positions - c, axis=1)
    assert d.min() >= 3.0
    assert d.min() < 3.0 + p.spacing  # the hole is only as large as asked
    x = net.positions
    near = (np.abs(x[:, 0]) > 6.0 - 1.5) | (np.abs(x[:, 1]) > 6.5 - 1.5)
    assert np.array_equal(net.anchored, near)
    assert 0 < net.anchored.sum() < net.n_particles
    # hemisphere on a substrate: empty only above the centre's height
    sub = prepare_gel(p, (12.0, 12.0, 10.0), seed=1, substrate=True, shape="hemisphere",
                      vacate_center=(0.0, 0.0, 2.5), vacate_radius=3.0)
    x = sub.positions
    d = np.linalg.norm(x - (0.0, 0.0, 2.5), axis=1)
    assert np.all((d >= 3.0) | (x[:, 2] < 2.5))
    assert np.any((d < 3.0) & (x[:, 2] < 2.5))
    assert x[:, 2].min() >= p.R_gel and x[:, 2].max() <= 10.0
    assert np.all(np.abs(x[:, :2]) <= 6.0)


def test_to_atoms_follows_the_agent_arrays(block):
    atoms = block.to_atoms()
    G = block.n_particles
    assert len(atoms) == G
    for name, (dtype, shape, _) in ARRAY_SPECS.items():
        assert atoms.arrays[name].dtype == dtype, name
        assert atoms.arrays[name].shape == (G,) + shape, name
    assert np.all(atoms.arrays["species"] == GEL)
    assert np.all(atoms.arrays["radius"] == block.params.R_gel)
    assert np.all(atoms.arrays["cell_id"] == -1) and np.all(atoms.arrays["parent_id"] == -1)
    assert np.all(atoms.arrays["director"] == 0) and np.all(atoms.arrays["length"] == 0)
    assert np.array_equal(atoms.arrays["anchored"], block.anchored)
    assert np.array_equal(atoms.positions, block.positions)
    assert set(atoms.get_chemical_symbols()) == {"O"}


def test_soften_a_cylinder(block):
    cyl = Cylinder(center=(1.0, 0.0), radius=3.0)
    soft = block.soften(12.5, cyl)
    x = block.positions
    mid = 0.5 * (x[block.bonds[:, 0]] + x[block.bonds[:, 1]])
    inside = (mid[:, 0] - 1.0) ** 2 + mid[:, 1] ** 2 < 9.0
    assert inside.any() and not inside.all()
    np.testing.assert_array_equal(soft.k_bond[inside], block.k_bond[inside] / 12.5)
    np.testing.assert_array_equal(soft.k_bond[~inside], block.k_bond[~inside])
    v = x[block.angles[:, 1]]
    ain = (v[:, 0] - 1.0) ** 2 + v[:, 1] ** 2 < 9.0
    np.testing.assert_array_equal(soft.k_angle[ain], block.k_angle[ain] / 12.5)
    np.testing.assert_array_equal(soft.k_angle[~ain], block.k_angle[~ain])
    assert soft.compute()["energy"] == 0.0  # still stress-free
    assert block.k_bond.min() == block.k_bond.max()  # the original is untouched


def test_biaxial_compression_moves_only_anchors(block):
    y = biaxial_compression(block, 0.2)
    a = block.anchored
    x = block.positions
    np.testing.assert_allclose(y[a, :2], 0.8 * x[a, :2], rtol=1e-15)
    np.testing.assert_array_equal(y[a, 2], x[a, 2])
    np.testing.assert_array_equal(y[~a], x[~a])
    # compressing the boundary loads the network
    assert block.compute(y)["energy"] > 0


def test_bond_stiffness_is_linear_in_the_modulus():
    p = GelParameters()
    k1 = bond_stiffness_for(100.0, p)
    k2 = bond_stiffness_for(1e5, p)
    assert k2 / k1 == pytest.approx(1000.0, rel=1e-12)
    assert p.replace(E_gel=100.0).k_r == k1
    assert p.k_zeta == pytest.approx(p.k_zeta_ratio * p.k_r * p.spacing**2, rel=1e-15)


def test_parameters_round_trip():
    p = GelParameters(E_gel=2e4, anchor_width=3.0)
    assert GelParameters.from_dict(p.to_dict()) == p


# ------------------------------------------------------------------- errors
ERRORS = [
    (lambda: GelParameters(E_gel=5.0), ParameterError,
     "GelParameters.E_gel (target Young's modulus, Pa) = 5.0 is outside the allowed "
     "range [10.0, 1000000.0]"),
    (lambda: GelParameters(spacing=-1.0), ParameterError,
     "GelParameters.spacing (particle spacing, um) = -1.0 is outside the allowed range (0.0, inf)"),
    (lambda: GelParameters(rc_bond=1.1, rc_angle=1.2), ParameterError,
     "GelParameters.rc_angle = 1.2 must not exceed GelParameters.rc_bond = 1.1 "
     "(angle arms are bonds)"),
    (lambda: GelParameters(eta_gel="a"), ParameterError,
     "GelParameters.eta_gel must be a real number, got 'a' of type str"),
    (lambda: GelParameters.from_dict({"E": 1.0}), ParameterError,
     "unknown gel parameter name(s) ['E']; allowed: ['E_gel', 'R_gel', 'anchor_width', "
     "'eta_gel', 'k_zeta_ratio', 'rc_angle', 'rc_bond', 'spacing', 'vacate_radius']"),
    (lambda: bond_stiffness_for(2e6), ParameterError,
     "E_target (Young's modulus, Pa) = 2000000.0 is outside the allowed range "
     "[10.0, 1000000.0]"),
    (lambda: bond_stiffness_for(1e3, GelParameters(rc_bond=1.3)), ParameterError,
     "the stored modulus calibration holds for rc_bond=1.2, rc_angle=1.0, "
     "k_zeta_ratio=0.01; got rc_bond=1.3, rc_angle=1.0, k_zeta_ratio=0.01: measure it "
     "with asefilm.calibration.measure_modulus_per_kr(params) and pass modulus_per_kr"),
    (lambda: prepare_gel(GelParameters(), (3.0, 10.0, 10.0), seed=0), ValueError,
     "extent = (3.0, 10.0, 10.0) um: every side must be at least 4 spacing = 4.6 um"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0), seed=0), ValueError,
     "extent must be three finite lengths (Lx, Ly, Lz) in um, got (10.0, 10.0)"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 8.0), seed=0, vacate_radius=4.0),
     ValueError,
     "vacate_radius = 4.0 um must be in [0, 4) um (half the smallest side of the box "
     "(10.0, 10.0, 8.0))"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, shape="cube"),
     ValueError, "shape must be 'sphere' or 'hemisphere', got 'cube'"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0,
                         vacate_center=(0, 0, 6.0)), ValueError,
     "vacate_center = (0, 0, 6.0) um must be a point inside the box [-5.0, -5.0, -5.0] .. "
     "[5.0, 5.0, 5.0]"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, anchor_width=5.0),
     ValueError, "anchor_width = 5.0 um must be in [0, 5) um (half the smaller lateral side)"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=1.5), TypeError,
     "seed must be an int, got 1.5"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, k_r=-1.0), ValueError,
     "k_r (bond stiffness, pN/um) must be finite and > 0, got -1.0"),
    # the value used, not the argument None, when the default is out of range
    (lambda: prepare_gel(GelParameters(), (4.6, 10.0, 10.0), seed=0), ValueError,
     "vacate_radius = 2.5 um must be in [0, 2.3) um (half the smallest side of the box "
     "(4.6, 10.0, 10.0))"),
    (lambda: prepare_gel(GelParameters(anchor_width=4.0), (6.0, 6.0, 10.0), seed=0,
                         vacate_radius=2.0), ValueError,
     "anchor_width = 4.0 um must be in [0, 3) um (half the smaller lateral side)"),
    # bools and strings are not numbers
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, k_r=True), TypeError,
     "k_r (bond stiffness, pN/um) must be a real number, got True of type bool"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, vacate_radius=True),
     TypeError, "vacate_radius must be a real number, got True of type bool"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, anchor_width=True),
     TypeError, "anchor_width must be a real number, got True of type bool"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0, vacate_radius="2.0"),
     TypeError, "vacate_radius must be a real number, got '2.0' of type str"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 8.0), seed=0, substrate=True,
                         glass_overlap="0.05"), TypeError,
     "glass_overlap must be a real number, got '0.05' of type str"),
    (lambda: prepare_gel(GelParameters(), ("10", "10", "10"), seed=0), TypeError,
     "extent must be real numbers, got ('10', '10', '10')"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=0,
                         vacate_center=(True, False, False)), TypeError,
     "vacate_center must be real numbers, got (True, False, False)"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=-1), ValueError,
     "seed must be a non-negative int, got -1"),
    (lambda: prepare_gel(GelParameters(), (10.0, 10.0, 10.0), seed=np.bool_(True)), TypeError,
     "seed must be an int, got np.True_"),
    (lambda: GelParameters.from_dict({"E_gel": True}), ParameterError,
     "GelParameters.E_gel must be a real number, got True of type bool"),
    (lambda: GelParameters.from_dict({"spacing": "1.15"}), ParameterError,
     "GelParameters.spacing must be a real number, got '1.15' of type str"),
    # frozen_radius checks a and nu whatever the boundary
    (lambda: frozen_radius(-1.0, 0.05), ValueError,
     "a (biofilm radius) must be finite and >= 0 um, got -1.0"),
    (lambda: frozen_radius(float("nan"), 0.05), ValueError,
     "a (biofilm radius) must be finite and >= 0 um, got nan"),
    (lambda: frozen_radius(3.0, 0.05, nu=float("nan"), boundary="elastic"), ValueError,
     "nu (Poisson's ratio) must be in (-1, 0.5) (an isotropic elastic solid), got nan"),
    (lambda: frozen_radius(3.0, "0.05"), TypeError,
     "tolerance must be a real number, got '0.05' of type str"),
]


@pytest.mark.parametrize("call, exc, message", ERRORS)
def test_errors_name_argument_value_and_range(call, exc, message):
    with pytest.raises(exc, match="^" + re.escape(message) + "$"):
        call()


def test_gel_parameters_accept_numpy_numbers():
    p = GelParameters(E_gel=np.int64(20000), spacing=np.float32(1.25))
    assert (p.E_gel, p.spacing) == (2e4, 1.25)
    assert GelParameters.from_dict({"E_gel": np.float64(2e4), "spacing": 1.25}) == p


def test_prepare_gel_accepts_numpy_numbers_bit_identically():
    kw = dict(vacate_center=(0.5, 0.0, 0.0), vacate_radius=2.0, anchor_width=1.5, k_r=100.0)
    ref = prepare_gel(GelParameters(), (8.0, 8.0, 8.0), seed=2, **kw)
    net = prepare_gel(GelParameters(), np.array([8, 8, 8]), seed=np.int64(2),
                      **{k: np.float32(v) if k != "vacate_center" else np.asarray(v)
                         for k, v in kw.items()})
    assert np.array_equal(net.positions, ref.positions)
    assert np.array_equal(net.bonds, ref.bonds) and np.array_equal(net.anchored, ref.anchored)
    assert np.array_equal(net.k_bond, ref.k_bond) and net.seed == 2


@pytest.fixture(scope="module")
def region_atoms(block):
    """The block's gel spheres, then one cell in its vacated centre."""
    from asefilm import BiofilmCalculator, make_cells
    atoms = block.to_atoms() + make_cells([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], 1.0)
    atoms.calc = BiofilmCalculator(gel=block)
    return atoms


@pytest.mark.parametrize("boundary", ["fixed", "elastic"])
@pytest.mark.parametrize("kw, exc, message", [
    ({"nu": float("nan")}, ValueError,
     "nu (Poisson's ratio) must be in (-1, 0.5) (an isotropic elastic solid), got nan"),
    ({"nu": 0.6}, ValueError,
     "nu (Poisson's ratio) must be in (-1, 0.5) (an isotropic elastic solid), got 0.6"),
    ({"nu": -1.0}, ValueError,
     "nu (Poisson's ratio) must be in (-1, 0.5) (an isotropic elastic solid), got -1.0"),
    ({"nu": "0.2"}, TypeError, "nu (Poisson's ratio) must be a real number, got '0.2' of type str"),
    ({"tolerance": "0.05"}, TypeError, "tolerance must be a real number, got '0.05' of type str"),
    ({"tolerance": True}, TypeError, "tolerance must be a real number, got True of type bool"),
    ({"margin": True}, TypeError, "margin must be a real number, got True of type bool"),
    ({"ratio": "1.1"}, TypeError, "ratio must be a real number, got '1.1' of type str"),
    ({"centre": (np.nan, 0.0, 0.0)}, ValueError,
     "centre must be three finite coordinates (x, y, z) in um, got [nan, 0.0, 0.0]"),
    ({"centre": ("0", "0", "0")}, TypeError, "centre must be real numbers, got ('0', '0', '0')"),
])
def test_active_region_rejects_bad_numbers(region_atoms, boundary, kw, exc, message):
    kw = {"tolerance": 0.05, **kw}
    with pytest.raises(exc, match="^" + re.escape(message) + "$"):
        ActiveRegion(region_atoms, boundary=boundary, **kw)


def test_active_region_elastic_springs_follow_a_valid_nu(region_atoms):
    atoms = region_atoms.copy()
    atoms.calc = region_atoms.calc
    reg = ActiveRegion(atoms, np.float64(0.05), boundary="elastic", nu=np.float32(0.25))
    assert reg.nu == 0.25
    reg.update(atoms)
    k = atoms.calc.gel_boundary.k
    assert len(k) and np.all(np.isfinite(k)) and np.all(k > 0)
    with pytest.raises(TypeError, match=r"^radius must be a real number, got True of type bool$"):
        reg.update(atoms, radius=True)


def test_network_argument_errors(block):
    with pytest.raises(ValueError, match="^" + re.escape(
            "factor (softening factor) must be finite and >= 1, got 0.5") + "$"):
        block.soften(0.5, Cylinder())
    with pytest.raises(ValueError, match="^" + re.escape(
            "strain = 1.5 must be in (-1, 1) (compression positive)") + "$"):
        biaxial_compression(block, 1.5)
    with pytest.raises(ValueError, match="^" + re.escape(
            f"positions must have shape ({block.n_particles}, 3), got (2, 3)") + "$"):
        block.compute(np.zeros((2, 3)))


def test_prepare_gel_glass_overlap_places_the_bottom_layer_on_the_glass():
    from asefilm.gel import BOTTOM_LAYER
    gp = GelParameters()
    free = prepare_gel(gp, (10.0, 10.0, 8.0), seed=3, vacate_radius=0.0, substrate=True)
    on = prepare_gel(gp, (10.0, 10.0, 8.0), seed=3, vacate_radius=0.0, substrate=True,
                     glass_overlap=0.05)
    zf, zo = free.positions[:, 2], on.positions[:, 2]
    layer = zf < gp.R_gel + BOTTOM_LAYER * gp.spacing
    assert zf.min() >= gp.R_gel and layer.any()
    # the same packing; only the bottom layer moves, onto z = R_gel - overlap
    assert np.array_equal(on.positions[~layer], free.positions[~layer])
    assert np.allclose(zo[layer], gp.R_gel - 0.05, rtol=0, atol=1e-12)
    # bonds made after the move: stress-free there too
    assert abs(on.compute()["energy"]) < 1e-20
    with pytest.raises(ValueError, match="glass_overlap.*substrate=True"):
        prepare_gel(gp, (10.0, 10.0, 8.0), seed=3, glass_overlap=0.05)
    for bad in (-0.01, gp.R_gel, float("nan")):
        with pytest.raises(ValueError, match=r"glass_overlap = .* must be in \[0, R_gel"):
            prepare_gel(gp, (10.0, 10.0, 8.0), seed=3, substrate=True, glass_overlap=bad)
