"""Shared machinery of the asefilm analysis classes: input validation, valid
slots per frame, parallel aggregation, cylindrical r-z bins.

Every result that an analysis computes in ``_single_frame`` has a leading
frame axis, so the results of the frame blocks that MDAnalysis' parallel
backends hand to workers are joined by concatenation along that axis, and
``_conclude`` (run once, on the joined results) derives the rest. Serial and
parallel runs therefore give identical numbers.
"""
import numpy as np
from MDAnalysis.analysis.base import AnalysisBase
from MDAnalysis.analysis.results import Results, ResultsGroup

from . import _core


def _concat(arrays):
    return np.concatenate([np.asarray(a) for a in arrays], axis=0)


class _ConcatLookup(dict):
    """Aggregator lookup that joins every result along the frame axis."""

    def get(self, key, default=None):
        return _concat


def _as_atomgroup(obj, argname="universe_or_atomgroup"):
    import MDAnalysis as mda

    if isinstance(obj, mda.Universe):
        ag = obj.atoms
    elif isinstance(obj, mda.core.groups.AtomGroup):
        ag = obj
    else:
        raise TypeError(f"{argname} must be an MDAnalysis Universe (from "
                        f"asefilm.analysis.open_trajectory) or AtomGroup, got "
                        f"{type(obj).__name__}")
    if ag.n_atoms == 0:
        raise ValueError(f"{argname} selects no atoms: give a Universe or a non-empty "
                         f"AtomGroup")
    return ag


class CellAnalysis(AnalysisBase):
    """Base of the per-frame cell analyses.

    Parameters
    ----------
    universe_or_atomgroup : MDAnalysis.Universe or AtomGroup
        From :func:`asefilm.analysis.open_trajectory`; each frame's cells are
        the selected slots with ``ts.data['valid']``.
    verbose : bool
        Progress bar (serial backend only).
    """

    _analysis_algorithm_is_parallelizable = True
    #: ``ts.data`` keys the analysis needs besides 'valid'
    _required = ("director",)

    @classmethod
    def get_supported_backends(cls):
        return ("serial", "multiprocessing", "dask")

    def __init__(self, universe_or_atomgroup, verbose=False):
        self._ag = _as_atomgroup(universe_or_atomgroup)
        super().__init__(self._ag.universe.trajectory, verbose=verbose)
        self._sel = self._ag.indices
        self._check_data(self._required)

    def _check_data(self, keys):
        data = self._trajectory.ts.data
        missing = [k for k in ("valid", *keys) if k not in data]
        if missing:
            raise ValueError(
                f"{type(self).__name__} needs per-frame {', '.join(map(repr, missing))} "
                f"data, which this trajectory does not have (ts.data keys: "
                f"{sorted(data)}); open asefilm H5MD files with "
                f"asefilm.analysis.open_trajectory")

    def _get_aggregator(self):
        return ResultsGroup(lookup=_ConcatLookup())

    # ------------------------------------------------------------------ frames
    def _frame_cells(self):
        """Valid slots of the selection in this frame: (slot indices into the
        selection, positions (n, 3) um float64, ts.data)."""
        data = self._ts.data
        valid = np.asarray(data["valid"])[self._sel]
        slots = np.flatnonzero(valid)
        x = np.asarray(self._ts.positions[self._sel[slots]], dtype=np.float64)
        return slots, x, data

    def _field(self, data, key, slots):
        return np.asarray(data[key])[self._sel[slots]]

    def _per_slot(self, name, slots, values, fill=np.nan):
        """Scatter per-cell values into the (T, n_sel, ...) result ``name``."""
        arr = self.results[name]
        arr[self._frame_index] = fill
        arr[self._frame_index, slots] = values

    def _alloc(self, name, shape=(), dtype=float, fill=np.nan):
        self.results[name] = np.full((self.n_frames, *shape), fill, dtype=dtype)

    def _last_frame_cells(self):
        """Positions and data of the valid cells in the last frame (cells never
        die, so the biofilm is largest there); the trajectory is put back."""
        traj = self._trajectory
        current = traj.ts.frame
        ts = traj[len(traj) - 1]
        valid = np.asarray(ts.data["valid"])[self._sel]
        slots = np.flatnonzero(valid)
        x = np.asarray(ts.positions[self._sel[slots]], dtype=np.float64)
        data = {k: np.asarray(v)[self._sel[slots]] for k, v in ts.data.items()
                if isinstance(v, np.ndarray) and v.shape[:1] == (traj.n_atoms,)}
        traj[current]
        if len(slots) == 0:
            raise ValueError("the last frame has no valid cells in the selection")
        return x, data


def _real(name, v, allowed):
    """``v`` as a float if it is a real number (not bool), else TypeError."""
    a = None if isinstance(v, (str, bytes)) else np.asarray(v)
    if a is None or a.ndim != 0 or a.dtype.kind not in "iuf":
        raise TypeError(f"bins: {name}={v!r} must be {allowed}, got {type(v).__name__}")
    return float(a)


class CylindricalBins:
    """Cylindrical (r, theta, z) bins about an axis through a centre.

    Parameters
    ----------
    dr, dz : float, um
        Bin widths in r and z (paper: 1 um).
    dtheta : float, rad
        Azimuthal bin width; must divide 2 pi (paper: pi/4).
    r_max : float, um, optional
        Outer radius, a whole number of ``dr``; None: from the last frame.
    z_range : (float, float), um, optional
        Lower and upper z (relative to the centre), a whole number of ``dz``
        apart; None: from the last frame.
    centre : {'centroid', 'centroid_xy'} or (3,) array, um
        'centroid': each frame's centroid of the cells; 'centroid_xy': the
        centroid projected on the plane through the origin normal to the axis
        (z measured from the substrate z = 0 when axis is z); or a fixed
        point.
    axis : (3,) array
        Axis direction, normalised here (default z).

    Cells outside the grid are not binned; analyses report their number per
    frame in ``results.n_outside``.
    """

    def __init__(self, dr=1.0, dz=1.0, dtheta=np.pi / 4, r_max=None, z_range=None,
                 centre="centroid", axis=(0.0, 0.0, 1.0)):
        for name, v in (("dr", dr), ("dz", dz), ("dtheta", dtheta)):
            v = _real(name, v, "a positive finite number")
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"bins: {name}={v!r} must be a positive finite number")
        nt = 2 * np.pi / dtheta
        if abs(nt - round(nt)) > 1e-9 * nt:
            raise ValueError(f"bins: dtheta={dtheta!r} rad does not divide 2 pi into a "
                             f"whole number of bins")
        self.dr, self.dz, self.dtheta = float(dr), float(dz), float(dtheta)
        self.ntheta = int(round(nt))
        axis = np.asarray(axis, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
            raise ValueError(f"bins: axis={axis.tolist()!r} must be a non-zero finite 3-vector")
        self.axis = axis / np.linalg.norm(axis)
        self.basis = _core.axis_basis(self.axis)
        if isinstance(centre, str):
            if centre not in ("centroid", "centroid_xy"):
                raise ValueError(f"bins: centre={centre!r} must be 'centroid', "
                                 f"'centroid_xy' or a 3-vector in um")
            self.centre = centre
        else:
            c = np.asarray(centre, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise ValueError(f"bins: centre={centre!r} must be 'centroid', "
                                 f"'centroid_xy' or a finite 3-vector in um")
            self.centre = c
        self.r_max = None
        self.z_range = None
        if r_max is not None:
            self._set_r(r_max)
        if z_range is not None:
            self._set_z(z_range)

    def _set_r(self, r_max):
        r_max = _real("r_max", r_max, "a positive number in um")
        n = r_max / self.dr
        if not (np.isfinite(r_max) and r_max > 0) or abs(n - round(n)) > 1e-9 * max(n, 1):
            raise ValueError(f"bins: r_max={r_max!r} um is not a positive whole number of "
                             f"dr={self.dr!r} um bins")
        self.r_max = float(r_max)
        self.nr = int(round(n))

    def _set_z(self, z_range):
        try:
            z = np.asarray(z_range)
        except ValueError:
            z = np.asarray(None)
        if z.shape != (2,) or z.dtype.kind not in "iuf":
            exc = ValueError if z.dtype.kind in "iuf" else TypeError
            raise exc(f"bins: z_range={z_range!r} must be a pair (z_lo, z_hi) of numbers "
                      f"in um")
        z0, z1 = (float(v) for v in z)
        n = (z1 - z0) / self.dz
        if not (np.isfinite(z0) and np.isfinite(z1) and z1 > z0) or \
                abs(n - round(n)) > 1e-9 * max(n, 1):
            raise ValueError(f"bins: z_range=({z0!r}, {z1!r}) um does not span a positive "
                             f"whole number of dz={self.dz!r} um bins")
        self.z_range = (z0, z1)
        self.nz = int(round(n))

    def fit(self, x):
        """Fill ``r_max`` and ``z_range`` left None from cells at ``x`` (N, 3)
        with one bin of margin: an empty bin beyond the bin of the outermost
        cell (above and below in z), so every cell lies at least one bin
        width inside the grid."""
        r, _, z = self.coordinates(x)
        if self.r_max is None:
            self._set_r(self.dr * (np.floor(r.max() / self.dr) + 2))
        if self.z_range is None:
            z0 = self.dz * (np.floor(z.min() / self.dz) - 1)
            if np.floor((z.min() - z0) / self.dz) < 1:  # rounding put it in the first bin
                z0 -= self.dz
            top = np.floor((z.max() - z0) / self.dz)  # the highest cell's bin, as in index
            self._set_z((z0, z0 + self.dz * (top + 2)))
        return self

    @property
    def r_edges(self):
        """(nr + 1,) um."""
        return np.linspace(0.0, self.r_max, self.nr + 1)

    @property
    def z_edges(self):
        """(nz + 1,) um."""
        return np.linspace(self.z_range[0], self.z_range[1], self.nz + 1)

    @property
    def theta_centres(self):
        """(ntheta,) rad."""
        return (np.arange(self.ntheta) + 0.5) * self.dtheta

    @property
    def shape(self):
        return (self.nr, self.nz)

    def centre_of(self, x):
        """The centre (3,) um for cells at ``x``."""
        if isinstance(self.centre, np.ndarray):
            return self.centre
        c = x.mean(axis=0)
        if self.centre == "centroid_xy":
            c = c - self.axis * (c @ self.axis)
        return c

    def coordinates(self, x):
        """r, theta, z (um, rad, um) of points (N, 3)."""
        return _core.cylindrical(x, self.centre_of(x), self.basis)

    def index(self, x):
        """Bin indices of points (N, 3).

        Returns
        -------
        ir, itheta, iz : (N,) int
        inside : (N,) bool
            Points inside the grid (the indices of the others are clipped).
        theta : (N,) rad
        """
        r, theta, z = self.coordinates(x)
        ir = np.floor(r / self.dr).astype(np.int64)
        iz = np.floor((z - self.z_range[0]) / self.dz).astype(np.int64)
        it = np.minimum(np.floor(theta / self.dtheta).astype(np.int64), self.ntheta - 1)
        inside = (ir >= 0) & (ir < self.nr) & (iz >= 0) & (iz < self.nz)
        return np.clip(ir, 0, self.nr - 1), it, np.clip(iz, 0, self.nz - 1), inside, theta

    def volumes(self):
        """(nr, nz) bin volumes over the full turn, um^3."""
        re = self.r_edges
        return (np.pi * (re[1:] ** 2 - re[:-1] ** 2))[:, None] * np.full(self.nz, self.dz)


def binned_sum(flat_index, n_bins, values=None):
    """Sum ``values`` (N, ...) per bin (counts if None) -> (n_bins, ...)."""
    if values is None:
        return np.bincount(flat_index, minlength=n_bins).astype(np.int64)
    v = np.asarray(values, dtype=float)
    tail = v.shape[1:]
    v2 = v.reshape(len(v), int(np.prod(tail, dtype=np.int64)))  # also for zero cells
    out = np.empty((n_bins, v2.shape[1]))
    for j in range(v2.shape[1]):
        out[:, j] = np.bincount(flat_index, weights=v2[:, j], minlength=n_bins)
    return out.reshape((n_bins,) + tail)


def safe_divide(num, den):
    """num / den broadcasting over trailing axes of num; NaN where den == 0."""
    den = np.asarray(den, dtype=float)
    shape = den.shape + (1,) * (np.ndim(num) - den.ndim)
    d = den.reshape(shape)
    out = np.full(np.broadcast(num, d).shape, np.nan)
    np.divide(num, d, out=out, where=d > 0)
    return out


class _Binned:
    """Per-frame binned sums in ``results`` (mixin of :class:`CellAnalysis`).

    For each quantity ``q`` the results hold ``bin_sum_q`` (T, nr, nz, ...)
    and ``bin_n_q`` (T, nr, nz), the sum and number of the finite per-cell
    values of the cells whose centre lies in each (r, z) bin (all angles).
    """

    def _bins_setup(self, bins, names):
        """In ``__init__``: copy and fit the bins; ``names`` {quantity:
        trailing shape} are the binned quantities."""
        import copy

        self._bin_names = dict(names)
        if bins is None:
            self._bins = None
            return
        if not isinstance(bins, CylindricalBins):
            raise TypeError(f"bins must be a CylindricalBins or None, got "
                            f"{type(bins).__name__}")
        self._bins = copy.deepcopy(bins)
        if self._bins.r_max is None or self._bins.z_range is None:
            x, _ = self._last_frame_cells()
            self._bins.fit(x)

    def _bins_prepare(self):
        if self._bins is None:
            return
        shape = self._bins.shape
        self._alloc("bin_count", shape, np.int64, 0)
        self._alloc("n_outside", (), np.int64, 0)
        for q, tail in self._bin_names.items():
            self._alloc(f"bin_sum_{q}", shape + tail, float, 0.0)
            self._alloc(f"bin_n_{q}", shape, np.int64, 0)

    def _bins_frame(self, x, values):
        """Accumulate per-cell ``values`` {name: (n, ...)} of cells at x."""
        b = self._bins
        if b is None or len(x) == 0:
            return None
        ir, it, iz, inside, theta = b.index(x)
        flat = (ir * b.nz + iz)[inside]
        nb = b.nr * b.nz
        i = self._frame_index
        self.results.bin_count[i] = binned_sum(flat, nb).reshape(b.shape)
        self.results.n_outside[i] = np.count_nonzero(~inside)
        for q, v in values.items():
            v = np.asarray(v, dtype=float)[inside]
            ok = np.all(np.isfinite(v), axis=tuple(range(1, v.ndim)))  # also for no cell
            self.results[f"bin_sum_{q}"][i] = binned_sum(flat[ok], nb, v[ok]).reshape(
                b.shape + v.shape[1:])
            self.results[f"bin_n_{q}"][i] = binned_sum(flat[ok], nb).reshape(b.shape)
        return ir, it, iz, inside, theta

    def _bins_conclude(self):
        if self._bins is None:
            return
        b = self._bins
        self.results.r_edges = b.r_edges
        self.results.z_edges = b.z_edges
        per_frame = Results(count=self.results.bin_count)
        mean = Results(count=self.results.bin_count.sum(axis=0))
        for q in self._bin_names:
            s = self.results[f"bin_sum_{q}"]
            n = self.results[f"bin_n_{q}"]
            per_frame[q] = safe_divide(s, n)
            mean[q] = safe_divide(s.sum(axis=0), n.sum(axis=0))
        self.results.binned = per_frame
        self.results.binned_mean = mean
