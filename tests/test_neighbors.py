"""The neighbour list against brute force; the fast closest points against
the readable ones."""
import numpy as np
import pytest

from asefilm.kernels.cellcell import segment_closest_minmax
from asefilm.kernels.geometry import segment_closest, segment_distance2
from asefilm.kernels.neighbors import SLOTS, build_half_list


def rods(n, box, seed, sphere_fraction=0.1):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, box, (n, 3))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    h = rng.uniform(0.0, 1.8, n)
    h[: int(sphere_fraction * n)] = 0.0
    r = rng.uniform(0.5, 1.0, n)
    if n < 4:
        return x, u, h, r
    # exactly parallel and collinear neighbours
    x[1] = x[0] + [0.3, 0, 0]
    u[1] = u[0]
    x[3] = x[2] + 2.5 * u[2]
    u[3] = -u[2]
    return x, u, h, r


def brute(x, u, h, r, skin):
    n = len(x)
    rows = [[] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            cut = r[i] + r[j] + skin
            if segment_distance2(*x[i], *u[i], h[i], *x[j], *u[j], h[j]) < cut * cut:
                rows[i].append(j)
    off = np.zeros(n + 1, np.int64)
    off[1:] = np.cumsum([len(q) for q in rows])
    return off, np.array([j for q in rows for j in q], np.int64)


@pytest.mark.parametrize("variant", ["serial", "parallel"])
@pytest.mark.parametrize("n,box", [(1, 1.0), (2, 1.0), (300, 14.0), (200, 4.0)])
def test_list_is_brute_force(variant, n, box):
    # (200, 4.0): most agents have more than SLOTS neighbours (second pass)
    x, u, h, r = rods(n, box, seed=n)
    off, nbr = getattr(build_half_list, variant)(x, u, h, r, 0.4)
    off_b, nbr_b = brute(x, u, h, r, 0.4)
    np.testing.assert_array_equal(off, off_b)
    np.testing.assert_array_equal(nbr, nbr_b)
    if box == 4.0:
        assert np.diff(off).max() > SLOTS


def test_list_is_canonical_under_renumbering():
    x, u, h, r = rods(400, 15.0, seed=5)
    off, nbr = build_half_list.serial(x, u, h, r, 0.4)
    perm = np.random.default_rng(6).permutation(len(x))
    o2, n2 = build_half_list.serial(x[perm], u[perm], h[perm], r[perm], 0.4)
    pairs = {(min(perm[i], perm[j]), max(perm[i], perm[j]))
             for i in range(len(x)) for j in n2[o2[i]:o2[i + 1]]}
    ref = {(i, j) for i in range(len(x)) for j in nbr[off[i]:off[i + 1]]}
    assert pairs == ref


def test_minmax_closest_points_are_bitwise_the_readable_ones():
    rng = np.random.default_rng(11)
    for _ in range(20000):
        ci, cj = rng.normal(0, 2, (2, 3))
        ni, nj = rng.normal(size=(2, 3))
        ni /= np.linalg.norm(ni)
        nj /= np.linalg.norm(nj)
        kind = rng.integers(4)
        if kind == 1:
            nj = ni.copy()  # parallel
        elif kind == 2:
            nj = -ni
            cj = ci + rng.normal() * ni  # collinear
        hi, hj = rng.uniform(0, 2, 2) * (rng.random(2) > 0.1)  # some spheres
        a = segment_closest(*ci, *ni, hi, *cj, *nj, hj)
        b = segment_closest_minmax(*ci, *ni, hi, *cj, *nj, hj)
        assert a == b
