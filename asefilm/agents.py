"""Agents in ``ase.Atoms``: one atom per rod cell or gel sphere.

Per-agent arrays (``atoms.arrays``):

=================  ========  =====  =============================================
name               dtype     shape  meaning
=================  ========  =====  =============================================
``species``        int8      (N,)   :data:`CELL` (rod) or :data:`GEL` (sphere)
``director``       float64   (N,3)  unit rod axis; zero for spheres
``length``         float64   (N,)   cylinder length L (um); zero for spheres
``radius``         float64   (N,)   radius (um)
``growth_rate``    float64   (N,)   volume growth rate gamma (1/s); 0 for gel
``cell_id``        int64     (N,)   unique id, never reused; -1 for gel
``parent_id``      int64     (N,)   id of the mother; -1 for founders and gel
``birth_time``     float64   (N,)   time of birth (s)
``anchored``       bool      (N,)   gel particle held fixed
``angular_velocity`` float64 (N,3)  last angular velocity (1/s), written by dynamics
=================  ========  =====  =============================================

``atoms.info['next_cell_id']`` is the next unused id.  Cells are written as
chemical symbol ``C`` and gel spheres as ``O`` so that molecular viewers give
them distinct types; the truth is ``species``.
"""
from __future__ import annotations


import numpy as np
from ase import Atoms

from .parameters import Parameters, check_seed, is_real

__all__ = ["CELL", "GEL", "make_cells", "cell_mask", "validate_agents",
           "ARRAY_SPECS", "cell_volumes", "endpoints"]

CELL = 0
GEL = 1
SYMBOLS = {CELL: "C", GEL: "O"}

#: name -> (dtype, trailing shape, fill for a new agent)
ARRAY_SPECS = {
    "species": (np.int8, (), CELL),
    "director": (np.float64, (3,), 0.0),
    "length": (np.float64, (), 0.0),
    "radius": (np.float64, (), 0.0),
    "growth_rate": (np.float64, (), 0.0),
    "cell_id": (np.int64, (), -1),
    "parent_id": (np.int64, (), -1),
    "birth_time": (np.float64, (), 0.0),
    "anchored": (np.bool_, (), False),
    "angular_velocity": (np.float64, (3,), 0.0),
}


def _as_array(name, value, shape, n=None):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric, got {type(value).__name__}") from exc
    want = tuple(n if s is None else s for s in shape)
    if a.shape != want:
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name} must be finite; entry {tuple(int(b) for b in bad)} "
                         f"is {float(a[tuple(bad)])!r}")
    return a


def _as_ids(name, value, n):
    """``value`` as an (n,) int64 array; integral floats pass, 0.7 or a bool is an error."""
    a = np.asarray(value)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if a.size and a.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be integers, got dtype {a.dtype}")
    if a.dtype.kind == "f":
        bad = ~np.isfinite(a) | (a != np.round(a))
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{name} must be integers; entry {i} is {float(a[i])!r}")
    return a.astype(np.int64)


def make_cells(positions, directors, lengths, params: Parameters | None = None, *,
               growth_rates=None, seed=0, cell_ids=None, parent_ids=None,
               birth_times=None, time=0.0) -> Atoms:
    """Build an ``ase.Atoms`` of rod cells.

    Parameters
    ----------
    positions : (N, 3) array_like, um
        Cell centres.
    directors : (N, 3) array_like
        Rod axes; normalised here, a zero vector is an error.
    lengths : (N,) array_like or float, um
        Cylinder lengths L >= 0 (the head-to-tail length is L + 2R).
    params : Parameters, optional
        Model parameters (radius, growth rates); the paper's defaults if omitted.
    growth_rates : (N,) array_like, 1/s, optional
        Volume growth rates (finite, >= 0; a scalar applies to every cell);
        drawn from ``N(gamma0, gamma_spread gamma0)`` (clipped positive) with
        ``numpy.random.default_rng(seed)`` if omitted.
    seed : int
        Non-negative integer (Python or numpy int, not a bool; None is not
        allowed, so that every call is reproducible): seed for the growth
        rates drawn here.
    cell_ids, parent_ids : (N,) array_like of int, optional
        Default ``0..N-1`` and ``-1``.  Cell ids are unique and >= 0; a
        parent id is >= -1 (-1: a founder) and differs from the cell's own id.
    birth_times : (N,) array_like, s, optional
        Default ``time``.
    time : float, s
        Current time (finite), stored as ``atoms.info['time']``.

    Returns
    -------
    ase.Atoms
        With the per-agent arrays of :mod:`asefilm.agents`.

    Examples
    --------
    >>> from asefilm import make_cells
    >>> atoms = make_cells([[0, 0, 0], [0, 1.5, 0]], [[1, 0, 0], [1, 0, 0]], 2.0)
    >>> len(atoms), atoms.arrays["length"].tolist()
    (2, [2.0, 2.0])
    """
    params = Parameters() if params is None else params
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be asefilm.Parameters, got {type(params).__name__}")
    check_seed(seed)
    if not is_real(time):
        raise TypeError(f"time must be a real number (s), got {time!r}")
    if not np.isfinite(time):
        raise ValueError(f"time must be finite (s), got {float(time)!r}")
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {pos.shape}")
    n = len(pos)
    pos = _as_array("positions", pos, (None, 3), n)
    dirs = _as_array("directors", directors, (None, 3), n)
    norms = np.linalg.norm(dirs, axis=1)
    if np.any(norms < 1e-12):
        i = int(np.argmin(norms))
        raise ValueError(f"directors must be non-zero vectors; director {i} is "
                         f"{dirs[i].tolist()} (norm {norms[i]:.3g})")
    dirs = dirs / norms[:, None]
    lens = np.broadcast_to(np.asarray(lengths, dtype=np.float64), (n,)).copy() \
        if np.ndim(lengths) == 0 else _as_array("lengths", lengths, (None,), n)
    if not np.all(np.isfinite(lens)) or np.any(lens < 0):
        i = int(np.argmax(~np.isfinite(lens) | (lens < 0)))
        raise ValueError(f"lengths must be finite and >= 0 um; length {i} is {float(lens[i])!r}")
    if growth_rates is None:
        rng = np.random.default_rng(seed)
        rates = draw_growth_rates(rng, n, params)
    else:
        rates = np.broadcast_to(np.asarray(growth_rates, dtype=np.float64), (n,)).copy() \
            if np.ndim(growth_rates) == 0 else np.asarray(growth_rates, dtype=np.float64)
        if rates.shape != (n,):
            raise ValueError(f"growth_rates must be a scalar or have shape ({n},), "
                             f"got {rates.shape}")
        if not np.all(np.isfinite(rates)) or np.any(rates < 0):
            raise ValueError(f"growth_rates must be finite and >= 0 1/s, got {rates.tolist()}")
    ids = np.arange(n, dtype=np.int64) if cell_ids is None else _as_ids("cell_ids", cell_ids, n)
    if len(np.unique(ids)) != n or np.any(ids < 0):
        raise ValueError(f"cell_ids must be {n} unique non-negative integers, got {ids}")
    pids = np.full(n, -1, np.int64) if parent_ids is None else \
        _as_ids("parent_ids", parent_ids, n)
    if np.any(pids < -1):
        i = int(np.argmax(pids < -1))
        raise ValueError(f"parent_ids must be >= -1 (-1: a founder); entry {i} is {int(pids[i])}")
    if np.any(pids == ids):
        i = int(np.argmax(pids == ids))
        raise ValueError(f"parent_ids must differ from the cell's own id; cell {i} "
                         f"(cell_id {int(ids[i])}) has parent_id {int(pids[i])}")
    births = np.full(n, float(time)) if birth_times is None else \
        _as_array("birth_times", birth_times, (None,), n)

    atoms = Atoms(SYMBOLS[CELL] * n if n else "", positions=pos)
    atoms.set_momenta(np.zeros((n, 3)))
    arrays = {
        "species": np.full(n, CELL, np.int8),
        "director": dirs,
        "length": lens,
        "radius": np.full(n, params.R),
        "growth_rate": rates,
        "cell_id": ids,
        "parent_id": pids,
        "birth_time": births,
        "anchored": np.zeros(n, bool),
        "angular_velocity": np.zeros((n, 3)),
    }
    for k, v in arrays.items():
        atoms.new_array(k, v)
    atoms.info["next_cell_id"] = int(ids.max()) + 1 if n else 0
    atoms.info["time"] = float(time)
    return atoms


def draw_growth_rates(rng: np.random.Generator, n: int, params: Parameters) -> np.ndarray:
    """``n`` growth rates ``N(gamma0, gamma_spread*gamma0)`` clipped positive (1/s).

    Clipping replaces draws below ``1e-3 gamma0`` by ``1e-3 gamma0`` (a
    5-sigma event at the paper's spread).
    """
    g = rng.normal(params.gamma0, params.gamma_spread * params.gamma0, size=n)
    return np.maximum(g, 1e-3 * params.gamma0)


def cell_mask(atoms: Atoms) -> np.ndarray:
    """Boolean mask of rod cells."""
    return atoms.arrays["species"] == CELL


def cell_volumes(lengths, radii) -> np.ndarray:
    """Spherocylinder volumes ``4/3 pi R^3 + pi R^2 L`` (um^3)."""
    lengths = np.asarray(lengths, float)
    radii = np.asarray(radii, float)
    return np.pi * radii**2 * (4.0 / 3.0 * radii + lengths)


def endpoints(atoms: Atoms):
    """The two ends of each centre segment, ``x +- L/2 n``, (N, 3) each (um)."""
    x = atoms.positions
    h = 0.5 * atoms.arrays["length"][:, None] * atoms.arrays["director"]
    return x - h, x + h


def validate_agents(atoms: Atoms) -> None:
    """Check that ``atoms`` carries valid agent arrays; raise naming the first problem.

    Checks presence, shapes, finite values, unit directors for cells,
    non-negative lengths and positive radii.  Called by the calculator and
    the dynamics before any work.
    """
    if not isinstance(atoms, Atoms):
        raise TypeError(f"atoms must be ase.Atoms, got {type(atoms).__name__}")
    n = len(atoms)
    for name, (dtype, shape, _) in ARRAY_SPECS.items():
        if name == "angular_velocity":
            continue
        if name not in atoms.arrays:
            raise ValueError(f"atoms lacks the per-agent array {name!r}; build agents "
                             f"with asefilm.make_cells")
        a = atoms.arrays[name]
        if a.shape != (n,) + shape:
            raise ValueError(f"atoms.arrays[{name!r}] must have shape {(n,) + shape}, "
                             f"got {a.shape}")
    pos = atoms.positions
    if not np.all(np.isfinite(pos)):
        i = int(np.argwhere(~np.isfinite(pos))[0][0])
        raise ValueError(f"positions must be finite; agent {i} is at {pos[i].tolist()}")
    d = atoms.arrays["director"]
    L = atoms.arrays["length"]
    r = atoms.arrays["radius"]
    cells = atoms.arrays["species"] == CELL
    if not np.all(np.isfinite(d)):
        i = int(np.argwhere(~np.isfinite(d))[0][0])
        raise ValueError(f"directors must be finite; agent {i} has {d[i].tolist()}")
    nrm = np.linalg.norm(d[cells], axis=1)
    if nrm.size and np.any(np.abs(nrm - 1.0) > 1e-6):
        i = int(np.flatnonzero(cells)[np.argmax(np.abs(nrm - 1.0))])
        raise ValueError(f"cell directors must be unit vectors; agent {i} has "
                         f"{d[i].tolist()} (norm {np.linalg.norm(d[i]):.6g})")
    if not np.all(np.isfinite(L)) or np.any(L < 0):
        i = int(np.argmax(~np.isfinite(L) | (L < 0)))
        raise ValueError(f"lengths must be finite and >= 0 um; agent {i} has {float(L[i])!r}")
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        i = int(np.argmax(~np.isfinite(r) | (r <= 0)))
        raise ValueError(f"radii must be finite and > 0 um; agent {i} has {float(r[i])!r}")
