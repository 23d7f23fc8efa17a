"""Cell packing (volume fraction) and cell rotation speed."""
import numpy as np

from . import _core
from .base import CellAnalysis, CylindricalBins, _Binned

SOURCES = ("auto", "angular_velocity", "director")


class Density(_Binned, CellAnalysis):
    r"""Volume fraction of cells in cylindrical r-z bins.

    Cell volume :math:`v = \pi R^2 (4R/3 + L)` (spherocylinder, um^3); each
    cell's whole volume counts in the bin of its centre, and a bin's volume
    fraction is the summed cell volume over the bin volume
    :math:`\pi (r_2^2 - r_1^2)\,\Delta z` (all angles). With bins a few cell
    sizes wide this is the coarse-grained packing of the paper's Fig. 3.

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    bins : CylindricalBins, optional
        Default ``CylindricalBins()`` fitted to the last frame.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.n_cells : (T,)
    results.total_volume : (T,) um^3
    results.volume : (T, N) um^3
        Per slot cell volume.
    results.volume_fraction : (T, N)
        Per slot: the volume fraction of the cell's bin (NaN outside the
        grid).
    results.binned.volume_fraction : (T, nr, nz)
    results.binned_mean.volume_fraction : (nr, nz)
        Over all analysed frames.
    results.r_edges, results.z_edges : um
    """

    _required = ("length", "radius")

    def __init__(self, universe_or_atomgroup, bins=None, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        self._bins_setup(CylindricalBins() if bins is None else bins, {"volume": ()})

    def _prepare(self):
        n = len(self._sel)
        self._alloc("n_cells", (), np.int64, 0)
        self._alloc("total_volume")
        self._alloc("volume", (n,))
        self._alloc("volume_fraction", (n,))
        self._bins_prepare()

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        v = _core.cell_volume(np.asarray(self._field(data, "radius", slots), dtype=float),
                              np.asarray(self._field(data, "length", slots), dtype=float))
        self.results.n_cells[i] = len(slots)
        self.results.total_volume[i] = v.sum()
        self._per_slot("volume", slots, v)
        idx = self._bins_frame(x, {"volume": v})
        if idx is None:
            self._per_slot("volume_fraction", slots, np.nan)
            return
        ir, _, iz, inside, _ = idx
        phi = self.results.bin_sum_volume[i] / self._bins.volumes()
        self._per_slot("volume_fraction", slots, np.where(inside, phi[ir, iz], np.nan))

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
        self._bins_conclude()
        vol = self._bins.volumes()
        s = self.results.bin_sum_volume
        self.results.binned.volume_fraction = s / vol
        self.results.binned_mean.volume_fraction = s.sum(axis=0) / (len(s) * vol) \
            if len(s) else np.full(vol.shape, np.nan)


def rotation_speed_from_omega(omega, director):
    r"""``|omega_perp| = |omega - (omega . n) n|``, s^-1, per cell (N,)."""
    par = np.einsum("ni,ni->n", omega, director)[:, None] * director
    return np.linalg.norm(omega - par, axis=1)


def rotation_speed_from_directors(n_prev, n_now, dt):
    r"""Head-tail symmetric turning rate ``arccos(|n_prev . n_now|) / dt``,
    s^-1 (the rotation about axes normal to the rod)."""
    c = np.clip(np.abs(np.einsum("ni,ni->n", n_prev, n_now)), 0.0, 1.0)
    return np.arccos(c) / dt


class RotationSpeed(_Binned, CellAnalysis):
    r"""Rotation speed of the cells' axes, per cell and binned.

    :math:`|\omega_\perp| = |\omega - (\omega\cdot\hat n)\hat n|` (s^-1),
    the part of the angular velocity that turns the rod axis (spin about the
    axis does not). Source 'angular_velocity' reads ``ts.data
    ['angular_velocity']``; 'director' estimates it from the director
    change since the previous frame of the trajectory,
    :math:`\arccos|\hat n(t-\Delta t)\cdot\hat n(t)|/\Delta t` (exact for a
    steady rotation by less than pi/2 per frame; NaN in the first frame and
    for slots whose cell id changed, i.e. divisions); 'auto' picks the first
    available. The 'director' source reads the previous file frame inside
    each frame, so it is parallel-safe and independent of ``step``.

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    source : {'auto', 'angular_velocity', 'director'}
    bins : CylindricalBins, optional
        r-z map of the mean rotation speed; None: no map.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.rotation_speed : (T, N) s^-1
    results.mean_rotation_speed : (T,) s^-1
    results.binned.rotation_speed, results.binned_mean.rotation_speed
    """

    _required = ("director",)

    def __init__(self, universe_or_atomgroup, source="auto", bins=None, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        if source not in SOURCES:
            raise ValueError(f"source={source!r} must be one of {SOURCES}")
        has_omega = "angular_velocity" in self._trajectory.ts.data
        if source == "auto":
            source = "angular_velocity" if has_omega else "director"
        if source == "angular_velocity":
            self._check_data(("angular_velocity",))
        else:
            self._check_data(("cell_id",))
        self._source = source
        self._bins_setup(bins, {"rotation_speed": ()})

    def _prepare(self):
        self._alloc("rotation_speed", (len(self._sel),))
        self._alloc("mean_rotation_speed")
        self._bins_prepare()

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        n = np.asarray(self._field(data, "director", slots), dtype=float)
        if self._source == "angular_velocity":
            w = rotation_speed_from_omega(
                np.asarray(self._field(data, "angular_velocity", slots), dtype=float), n)
        else:
            w = self._from_previous(slots, n, data)
        self._per_slot("rotation_speed", slots, w)
        if np.any(np.isfinite(w)):
            self.results.mean_rotation_speed[i] = np.nanmean(w)
        self._bins_frame(x, {"rotation_speed": w})

    def _from_previous(self, slots, n, data):
        frame = self._ts.frame
        w = np.full(len(slots), np.nan)
        if frame == 0:
            return w
        t_now = self._ts.time
        ids = np.asarray(self._field(data, "cell_id", slots)).copy()
        traj = self._trajectory
        ts = traj[frame - 1]
        prev_ids = np.asarray(ts.data["cell_id"])[self._sel[slots]].copy()
        prev_n = np.asarray(ts.data["director"])[self._sel[slots]].astype(float)
        dt = t_now - ts.time
        traj[frame]  # back to the current frame (self._ts is the same object)
        same = (prev_ids == ids) & (ids >= 0)
        if dt > 0 and np.any(same):
            w[same] = rotation_speed_from_directors(prev_n[same], n[same], dt)
        return w

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
        self._bins_conclude()
