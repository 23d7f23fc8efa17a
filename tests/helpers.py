"""Shared builders for the engine tests."""
import numpy as np

from asefilm import BiofilmCalculator, Parameters, make_cells


def random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def dense_rods(n=40, box=6.0, seed=0, params=None, lmin=0.5, lmax=3.6):
    """Random rods packed into a cube: many overlaps, some into the hard core."""
    rng = np.random.default_rng(seed)
    params = params or Parameters()
    x = rng.uniform(-box / 2, box / 2, size=(n, 3))
    u = random_unit(rng, n)
    L = rng.uniform(lmin, lmax, size=n)
    atoms = make_cells(x, u, L, params, seed=seed)
    atoms.calc = BiofilmCalculator(params)
    return atoms


def pair(x2, u1, u2, L1, L2, x1=(0, 0, 0), params=None):
    params = params or Parameters()
    atoms = make_cells([x1, x2], [u1, u2], [L1, L2], params)
    atoms.calc = BiofilmCalculator(params)
    return atoms


def rotation_matrix(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def assert_columns_are_force_differences(atoms, moving, G, cols, eps=1e-5):
    """Columns ``cols`` of the operator ``G`` (over the moving spheres'
    coordinates) equal central differences of the forces on them."""
    x0 = atoms.positions.copy()
    for c in cols:
        i, a = moving[c // 3], c % 3
        F = []
        for sgn in (1.0, -1.0):
            x = x0.copy()
            x[i, a] += sgn * eps
            atoms.positions = x
            F.append(atoms.get_forces()[moving].ravel())
        fd = -(F[0] - F[1]) / (2 * eps)
        # the forces are smooth: O(eps^2) truncation and 1e-16 k x/eps round-off
        np.testing.assert_allclose(G[:, c], fd, rtol=0, atol=1e-6 * np.abs(G).max())
    atoms.positions = x0

