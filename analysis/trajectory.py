"""Open asefilm H5MD trajectories as MDAnalysis Universes.

MDAnalysis' own ``H5MDReader`` refuses the unit "um", ignores custom
elements and reads only the first particles group.  This module registers a
reader and a topology parser under the format name ``"ASEFILM"`` that read
``/particles/cells`` of the asefilm layout (see :mod:`asefilm.h5md`).

Units are used as written, with no conversion: positions are in um,
velocities in um/s, times in s.  MDAnalysis treats the numbers as if they
were its own length unit (Angstrom) and time unit (ps) without scaling, so
distances and selections by distance work in um, while any MDAnalysis
function that assumes physical Angstrom or ps (unit conversion, mass
guessing, temperatures) does not apply.
"""
from __future__ import annotations

import os

import h5py
import numpy as np
import MDAnalysis as mda
from MDAnalysis.coordinates.base import ReaderBase
from MDAnalysis.core.topology import Topology
from MDAnalysis.core.topologyattrs import (Atomids, Atomnames, Atomtypes, Resids,
                                           Resnums, Segids)
from MDAnalysis.topology.base import TopologyReaderBase

from ..h5md import TrajectoryError, open_checked

__all__ = ["open_trajectory", "ASEFILMReader", "ASEFILMParser", "TrajectoryError"]

FORMAT = "ASEFILM"

#: ts.data key -> cell element
_DATA_KEYS = {
    "director": "director", "length": "length", "cell_id": "id",
    "parent_id": "parent_id", "species": "species", "velocity": "velocity",
    "angular_velocity": "angular_velocity", "stress": "stress",
    "birth_time": "birth_time", "growth_rate": "growth_rate", "radius": "radius",
}
_TYPE_NAMES = {0: "cell", 1: "gel"}


def _check_path(filename):
    """Validate the file and return its layout (raises TrajectoryError, also
    for a file without frames, which MDAnalysis cannot open)."""
    with open_checked(filename) as (_, layout):
        if layout["n_frames"] == 0:
            raise TrajectoryError(f"{filename}: the trajectory has no frames; write at "
                                  f"least one frame before opening it")
        return layout


class ASEFILMParser(TopologyReaderBase):
    """Topology of ``/particles/cells``: one atom per slot.

    Atom ids are the slot indices, names ``"C"``, types ``"cell"`` or
    ``"gel"`` from the ``species`` element at the last frame (a slot is
    occupied from its first cell on and never emptied), one residue and one
    segment ``"cells"``.
    """

    format = FORMAT

    def parse(self, **kwargs):
        with open_checked(self.filename) as (f, layout):
            N = layout["n_slots"]
            T = layout["n_frames"]
            if "species" in layout["elements"] and T:
                sp = f["particles/cells/species/value"][T - 1]
            else:
                sp = np.zeros(N, np.int8)
        types = np.array([_TYPE_NAMES.get(int(s), "cell") for s in sp], dtype=object)
        attrs = [Atomids(np.arange(N)), Atomnames(np.array(["C"] * N, dtype=object)),
                 Atomtypes(types), Resids(np.array([1])), Resnums(np.array([1])),
                 Segids(np.array(["cells"], dtype=object))]
        return Topology(N, 1, 1, attrs=attrs, atom_resindex=np.zeros(N, dtype=int),
                        residue_segindex=np.zeros(1, dtype=int))


class ASEFILMReader(ReaderBase):
    """MDAnalysis reader of ``/particles/cells`` of an asefilm H5MD file.

    Every frame fills ``ts.positions`` (um, NaN for empty slots),
    ``ts.velocities`` (um/s, if stored), ``ts.dimensions = None``,
    ``ts.time`` (s) and ``ts.data``: ``'director'`` (N, 3), ``'length'`` (N,)
    um, ``'cell_id'`` (N,) (-1 empty), ``'parent_id'``, ``'species'``,
    ``'velocity'`` (N, 3) um/s, ``'angular_velocity'`` (N, 3) 1/s,
    ``'stress'`` (N, 3, 3) Pa (absent if the file has none), ``'birth_time'``
    s, ``'growth_rate'`` 1/s, ``'radius'`` um, ``'valid'`` (N,) bool
    (``cell_id >= 0``) and ``'step'``.  Floating data are float64.  Units are
    not converted (``convert_units`` is ignored).  The reader pickles by
    path and frame, so MDAnalysis' multiprocessing and dask backends work.
    """

    format = FORMAT
    units = {"time": None, "length": None, "velocity": None, "force": None}

    def __init__(self, filename, convert_units=True, **kwargs):
        super().__init__(filename, convert_units=convert_units, **kwargs)
        self._layout = _check_path(self.filename)
        self.n_atoms = self._layout["n_slots"]
        self._has_velocity = "velocity" in self._layout["elements"]
        self._open()
        self.ts = self._Timestep(self.n_atoms, positions=True,
                                 velocities=self._has_velocity, forces=False,
                                 reader=self, **self._ts_kwargs)
        self._read_frame(0)

    def _open(self):
        self._file = h5py.File(self.filename, "r")
        g = self._file["particles/cells"]
        self._steps = g["position/step"][:]
        self._times = g["position/time"][:]
        self._values = {name: g[f"{name}/value"] for name in self._layout["elements"]}
        self._frame = -1

    @staticmethod
    def _format_hint(thing):
        return False

    @staticmethod
    def parse_n_atoms(filename, **kwargs):
        return _check_path(filename)["n_slots"]

    @property
    def n_frames(self):
        return self._layout["n_frames"]

    def _get_dt(self):
        if len(self._times) < 2:
            return 0.0
        return float(self._times[1] - self._times[0])

    def _read_frame(self, frame):
        if not 0 <= frame < self.n_frames:
            raise IOError(f"frame {frame} is outside the {self.n_frames} frames of "
                          f"{self.filename}")
        self._frame = frame
        ts = self.ts
        ts.frame = frame
        v = self._values
        ts.positions = v["position"][frame]
        if self._has_velocity:
            ts.velocities = v["velocity"][frame]
        ts.dimensions = None
        data = ts.data
        data["time"] = float(self._times[frame])
        data["step"] = int(self._steps[frame])
        for key, name in _DATA_KEYS.items():
            if name in v:
                a = v[name][frame]
                data[key] = a.astype(np.float64) if a.dtype.kind == "f" else a
            else:
                data.pop(key, None)
        data["valid"] = data["cell_id"] >= 0
        return ts

    def _read_next_timestep(self, ts=None):
        if self._frame + 1 >= self.n_frames:
            raise IOError("end of trajectory")
        return self._read_frame(self._frame + 1)

    def _reopen(self):
        self._frame = -1

    def close(self):
        f = getattr(self, "_file", None)
        if f is not None and f.id.valid:
            f.close()
        self._file = None

    def __getstate__(self):
        state = self.__dict__.copy()
        for k in ("_file", "_values"):
            state.pop(k, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        frame = self._frame
        self._open()
        self._frame = frame


def open_trajectory(path) -> "mda.Universe":
    """Open an asefilm H5MD file as an MDAnalysis Universe.

    The atoms are the slots of ``/particles/cells`` (fixed width over the
    file); select the occupied ones per frame with ``ts.data['valid']``.
    Per-frame data are in ``universe.trajectory.ts.data`` (see
    :class:`ASEFILMReader`); numbers are in um and s, unconverted.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    MDAnalysis.Universe

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    TrajectoryError
        If the file is not an asefilm H5MD trajectory or has no frames (the
        message says why).

    Examples
    --------
    >>> u = open_trajectory("run.h5")                 # doctest: +SKIP
    >>> for ts in u.trajectory:                       # doctest: +SKIP
    ...     x = ts.positions[ts.data["valid"]]
    """
    path = os.fspath(path)
    _check_path(path)
    return mda.Universe(path, path, topology_format=FORMAT, format=FORMAT, to_guess=())
