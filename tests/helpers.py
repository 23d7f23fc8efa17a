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
