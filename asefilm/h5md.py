"""H5MD 1.1 trajectories of asefilm runs: the writer (an observer of the
dynamics), frames read back as ``ase.Atoms``, and the layout checks shared
with :func:`asefilm.analysis.open_trajectory`.

Layout version 1 (``/h5md/modules/asefilm`` attribute ``layout_version``)::

    /h5md                       version = [1, 1]; author, creator, modules/asefilm
    /particles/cells            rod cells; slot k = k-th cell atom, stable for life
        box                     dimension = 3, boundary = none none none
        position/{step,time,value}   value (T, Nmax, 3) "um"
        director, length, id, parent_id, species, velocity,
        angular_velocity, stress, birth_time, growth_rate, radius
    /particles/gel              optional: position, id (atom index), stress
    /observables                n_cells, mean_pressure (Pa), mean_tau_eq (Pa)
    /parameters                 JSON of the model, scene, seed, dynamics settings

Within a particles group every element shares one ``step`` and one ``time``
dataset (HDF5 hard links).  The particle axis grows as cells divide; slots
not yet occupied read as NaN (floats) or -1 (integers).  Cells never die and
division keeps the first daughter in her mother's atom index, so a slot holds
one lineage for life; the ``id`` element says which cell is in it at each
frame.  The stress is the per-cell total Virial stress of
:meth:`asefilm.OverdampedDynamics.get_stresses` (interaction plus viscous
part, positive in tension).  Units: um, s, Pa.
"""
from __future__ import annotations

import getpass
import json
import math
import os
from contextlib import contextmanager

import h5py
import numpy as np
from ase import Atoms

from .agents import ARRAY_SPECS, CELL, GEL, SYMBOLS
from .parameters import Parameters

__all__ = ["H5MDWriter", "read_frame", "read_parameters", "count_frames",
           "TrajectoryError", "LAYOUT_VERSION", "CELL_ELEMENTS", "GEL_ELEMENTS",
           "check_layout", "open_checked", "pressure_and_tau_eq", "repair"]

#: version of the asefilm layout this module writes and reads
LAYOUT_VERSION = 1
#: version of the ``/h5md/modules/asefilm`` module
MODULE_VERSION = (1, 0)

#: cell elements: name -> (kind, trailing shape, unit or None, meaning).
#: kind "float" follows the writer's dtype; other kinds are fixed dtypes.
CELL_ELEMENTS = {
    "position": ("float", (3,), "um", "centre of the rod"),
    "director": ("float", (3,), None, "unit rod axis (dimensionless)"),
    "length": ("float", (), "um", "cylinder length L; head-to-tail length is L + 2 radius"),
    "id": ("int64", (), None, "cell id in this slot, -1 for an empty slot"),
    "parent_id": ("int64", (), None, "id of the mother, -1 for founders"),
    "species": ("int8", (), None, "0 rod cell, 1 gel sphere; -1 for an empty slot"),
    "velocity": ("float", (3,), "um s-1", "translational velocity of the last step"),
    "angular_velocity": ("float", (3,), "s-1", "angular velocity of the last step"),
    "stress": ("float", (3, 3), "Pa",
               "per-cell total Virial stress (interaction + viscous), positive in tension"),
    "birth_time": ("float64", (), "s", "time of birth (always float64)"),
    "growth_rate": ("float", (), "s-1", "volume growth rate gamma"),
    "radius": ("float", (), "um", "cell radius"),
}
#: gel elements (``id`` holds the atom index of the gel agent)
GEL_ELEMENTS = {
    "position": ("float", (3,), "um", "centre of the gel sphere"),
    "id": ("int64", (), None, "atom index of the gel agent, -1 for an empty slot"),
    "stress": ("float", (3, 3), "Pa", "per-agent total Virial stress, positive in tension"),
}
OBSERVABLES = {
    "n_cells": ("int64", "", "number of rod cells"),
    "mean_pressure": ("float64", "Pa", "mean over cells of p = -tr(sigma)/3"),
    "mean_tau_eq": ("float64", "Pa",
                    "mean over cells of tau_eq = sqrt(2 tau:tau/3), tau the deviatoric stress"),
}
#: elements every reader needs
REQUIRED_CELL_ELEMENTS = ("position", "director", "length", "id")

_FLOAT_DTYPES = {"float32": np.float32, "float64": np.float64}
_COMPRESSIONS = (None, "gzip", "lzf")


class TrajectoryError(ValueError):
    """A file is not a readable asefilm H5MD trajectory; the message says why."""


def pressure_and_tau_eq(stress):
    """Pressure and equivalent shear stress of stress tensors.

    Parameters
    ----------
    stress : (..., 3, 3) array_like, Pa
        Stress tensors, positive in tension.

    Returns
    -------
    p : (...) ndarray, Pa
        ``-tr(sigma)/3`` (compression gives p > 0).
    tau_eq : (...) ndarray, Pa
        ``sqrt(2 tau:tau / 3)`` with ``tau = sym(sigma) + p I`` (the paper's
        formula as printed; the symmetric part, as
        :class:`asefilm.analysis.StressState` takes it: with a substrate the
        per-cell stress keeps a small antisymmetric part, the friction's
        torque).
    """
    s = np.asarray(stress, dtype=np.float64)
    s = 0.5 * (s + np.swapaxes(s, -1, -2))
    p = -np.trace(s, axis1=-2, axis2=-1) / 3.0
    tau = s + p[..., None, None] * np.eye(3)
    return p, np.sqrt(2.0 * np.einsum("...ij,...ij->...", tau, tau) / 3.0)


# ---------------------------------------------------------------------------
# layout checks, shared by read_frame and asefilm.analysis.open_trajectory
# ---------------------------------------------------------------------------
def _unit_of(ds):
    u = ds.attrs.get("unit")
    if isinstance(u, bytes):
        u = u.decode()
    return None if u is None else str(u)


def _check_element(f, path, gname, name, spec):
    where = f"/particles/{gname}/{name}"
    g = f[f"particles/{gname}"]
    if name not in g or not isinstance(g[name], h5py.Group):
        raise TrajectoryError(f"{path}: the element {where} is missing")
    el = g[name]
    for part in ("step", "time", "value"):
        if part not in el:
            raise TrajectoryError(f"{path}: the element {where} has no '{part}' dataset "
                                  f"(an H5MD time-dependent element needs step, time and value)")
    step, time, value = el["step"], el["time"], el["value"]
    kind, trailing, unit, _ = spec
    if value.ndim != 2 + len(trailing) or value.shape[2:] != trailing:
        raise TrajectoryError(f"{path}: {where}/value has shape {value.shape}; expected "
                              f"(T, N{''.join(', ' + str(t) for t in trailing)})")
    if time.shape[0] < step.shape[0]:  # longer: a frame cut before its step (skipped)
        raise TrajectoryError(f"{path}: {where} has {step.shape[0]} steps but "
                              f"{time.shape[0]} times")
    if value.shape[0] < step.shape[0]:
        raise TrajectoryError(
            f"{path}: truncated frame: {where}/value has {value.shape[0]} frames but its "
            f"step has {step.shape[0]}; the file was cut while a frame was written")
    if unit is not None:
        got = _unit_of(value)
        if got is None:
            raise TrajectoryError(f"{path}: {where}/value has no unit attribute; "
                                  f"expected unit {unit!r}")
        if got != unit:
            raise TrajectoryError(f"{path}: unknown unit {got!r} of {where}/value; "
                                  f"asefilm reads {name} in {unit!r} only")
    tu = _unit_of(time)
    if tu != "s":
        raise TrajectoryError(f"{path}: unknown unit {tu!r} of {where}/time; "
                              f"asefilm reads times in 's' only")
    return int(step.shape[0]), int(value.shape[1])


def check_layout(f: h5py.File, path) -> dict:
    """Check that an open file follows the asefilm H5MD layout; raise
    :class:`TrajectoryError` naming the first problem.

    Returns a dict with ``n_frames`` (cells), ``n_slots``, ``elements`` (cell
    element names present), ``gel`` (gel element names present, or ``()``).
    """
    if "h5md" not in f:
        raise TrajectoryError(f"{path}: not an H5MD file: the group /h5md is missing")
    version = f["h5md"].attrs.get("version")
    if version is None or len(np.atleast_1d(version)) != 2 or int(np.atleast_1d(version)[0]) != 1:
        raise TrajectoryError(f"{path}: /h5md attribute 'version' is {version!r}; "
                              f"asefilm reads H5MD 1.x")
    if "modules/asefilm" not in f["h5md"]:
        raise TrajectoryError(f"{path}: not an asefilm trajectory: the group "
                              f"/h5md/modules/asefilm is missing")
    lv = f["h5md/modules/asefilm"].attrs.get("layout_version")
    if lv is None:
        raise TrajectoryError(f"{path}: /h5md/modules/asefilm has no 'layout_version' "
                              f"attribute")
    if int(lv) > LAYOUT_VERSION:
        raise TrajectoryError(f"{path}: layout_version {int(lv)} is newer than the layout "
                              f"this asefilm reads ({LAYOUT_VERSION}); upgrade asefilm")
    if "particles" not in f or "cells" not in f["particles"]:
        raise TrajectoryError(f"{path}: the group /particles/cells is missing")
    names = [n for n in CELL_ELEMENTS if n in f["particles/cells"]]
    for n in REQUIRED_CELL_ELEMENTS:
        if n not in names:
            raise TrajectoryError(f"{path}: the element /particles/cells/{n} is missing")
    shapes = {n: _check_element(f, path, "cells", n, CELL_ELEMENTS[n]) for n in names}
    T, N = shapes["position"]
    for n, (t, w) in shapes.items():
        if t != T:
            raise TrajectoryError(f"{path}: /particles/cells/{n} has {t} frames but "
                                  f"/particles/cells/position has {T}; all cell elements "
                                  f"must be written at the same steps")
        if w != N:
            raise TrajectoryError(f"{path}: /particles/cells/{n} has {w} slots but "
                                  f"/particles/cells/position has {N} (a frame cut while "
                                  f"the particle axis was widened: "
                                  f"asefilm.h5md.repair(path) drops it)")
    gel = ()
    if "gel" in f["particles"]:
        gel = tuple(n for n in GEL_ELEMENTS if n in f["particles/gel"])
        for n in ("position", "id"):
            if n not in gel:
                raise TrajectoryError(f"{path}: the element /particles/gel/{n} is missing")
        for n in gel:
            _check_element(f, path, "gel", n, GEL_ELEMENTS[n])
    return {"n_frames": T, "n_slots": N, "elements": tuple(names), "gel": gel}


def _existing_hdf5(path):
    """``os.fspath(path)`` of an existing HDF5 file, else FileNotFoundError or
    TrajectoryError."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such trajectory file: {path!r}")
    if not h5py.is_hdf5(path):
        raise TrajectoryError(f"{path}: not an HDF5 file (no HDF5 signature); expected an "
                              f"asefilm H5MD trajectory")
    return path


@contextmanager
def open_checked(path):
    """Open ``path`` read-only after checking it is an asefilm H5MD file.

    Yields ``(h5py.File, layout)`` with ``layout`` from :func:`check_layout`.
    Raises :class:`FileNotFoundError` or :class:`TrajectoryError`.
    """
    path = _existing_hdf5(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise TrajectoryError(f"{path}: HDF5 could not open the file ({exc})") from exc
    try:
        yield f, check_layout(f, path)
    finally:
        f.close()


def _json_attr(g, key, default=None):
    v = g.attrs.get(key, default)
    if isinstance(v, bytes):
        v = v.decode()
    return v


def _repair_frames(f):
    """Drop what a frame cut while it was written left in ``f`` (open r+):
    values and times beyond their element's step, and a widening of the
    particle axis that reached only some elements of a group (all widened
    to the largest; slots beyond a frame's agents hold the fill values)."""
    groups = []
    if "particles" in f:
        groups += [f[f"particles/{g}"] for g in f["particles"]]
    if "observables" in f:
        groups.append(f["observables"])
    for g in groups:
        width = 0
        for name in g:
            el = g[name]
            if not isinstance(el, h5py.Group) or "step" not in el or "value" not in el:
                continue
            T = el["step"].shape[0]
            if el["time"].shape[0] > T:
                el["time"].resize(T, axis=0)
            if el["value"].shape[0] > T:
                el["value"].resize(T, axis=0)
            if el["value"].ndim >= 2:
                width = max(width, el["value"].shape[1])
        for name in g:
            el = g[name]
            if isinstance(el, h5py.Group) and "value" in el and el["value"].ndim >= 2 \
                    and el["value"].shape[1] < width:
                el["value"].resize(width, axis=1)


def _trim_to_cells(f):
    """Drop frames of ``/observables`` and ``/particles/gel`` beyond the last
    complete cell frame (they are written before the cells' step)."""
    steps = f["particles/cells/position/step"]
    last = int(steps[-1]) if steps.shape[0] else -1
    for g in [f["observables"]] + ([f["particles/gel"]] if "gel" in f["particles"] else []):
        # an element's step and time (members are listed by name: "box"
        # of a particle group comes first and has none)
        first = next(n for n in g if isinstance(g[n], h5py.Group) and "step" in g[n])
        st = g[f"{first}/step"]
        keep = int(np.searchsorted(st[:], last, side="right"))
        if keep < st.shape[0]:
            for name in g:
                if isinstance(g[name], h5py.Group) and "value" in g[name]:
                    g[f"{name}/value"].resize(keep, axis=0)
            g[f"{first}/time"].resize(keep, axis=0)
            st.resize(keep, axis=0)


def repair(path) -> int:
    """Remove a frame cut while it was written (a run killed mid-frame) from
    the asefilm H5MD file ``path``, in place; the complete frames are kept.
    Returns the number of complete frames.  (A writer that resumes the file,
    ``H5MDWriter(path, dyn, mode="a")``, does the same; the readers already
    skip a frame whose step was not written.)"""
    path = _existing_hdf5(path)
    with h5py.File(path, "r+") as f:
        _repair_frames(f)
        layout = check_layout(f, path)
        _trim_to_cells(f)
    return layout["n_frames"]


# ---------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------
class H5MDWriter:
    """Write a run as an H5MD 1.1 file, one frame per call: an observer.

    ``writer()`` appends the current state of ``dyn.atoms`` (its rod cells,
    ``species == 0``) at ``step = dyn.nsteps``, ``time = dyn.time`` (s): every
    element of ``/particles/cells`` (see :data:`CELL_ELEMENTS`), the per-cell
    stress from ``dyn.get_stresses()`` (computed only on write steps), and the
    observables ``n_cells``, ``mean_pressure`` and ``mean_tau_eq`` (Pa).  After
    each frame the file is flushed, so a run that is killed leaves a readable
    file holding every frame written before.  Attach it the ASE way::

        with H5MDWriter("run.h5", dyn) as writer:
            dyn.attach(writer, interval=100)
            dyn.run_until(n_cells=1000)

    Parameters
    ----------
    path : str or os.PathLike
        Output file.
    dyn : OverdampedDynamics or compatible
        Anything with ``atoms``, ``nsteps``, ``time`` (s), ``dt`` (s),
        ``params``, ``growth_speedup``, ``noise`` and ``get_stresses()``
        ((N, 3, 3) Pa).
    mode : {"w", "a"}
        ``"w"`` creates (or truncates) the file.  ``"a"`` resumes: an existing
        file is checked (layout, model parameters and dynamics settings must
        match ``dyn``), a frame cut by a crash is dropped, and new frames are
        appended; a call whose step is not beyond the last written step writes
        nothing, so a resumed run never duplicates frames.  A missing file is
        created.
    gel_interval : int, optional
        Write ``/particles/gel`` on calls where ``dyn.nsteps`` is a multiple of
        this many steps (choose a multiple of the writer's interval).  None:
        never.
    gel_within : float, um, optional
        Only write gel agents whose centre lies within this distance of the
        surface of some cell (distance to the centre segment minus the cell
        radius).  The gel particle axis then holds the selected agents; their
        atom indices are in the ``id`` element.
    compression : {None, "gzip", "lzf"}
        HDF5 filter of every ``value`` dataset.
    dtype : {"float32", "float64"}
        Floating type of the per-particle elements (``birth_time`` is always
        float64; step int64, time float64).  When resuming, the file's types
        are kept.
    author : str, optional
        ``/h5md/author`` name; default the login name.
    flush : bool
        Flush the file after each frame (crash safety); False is faster.
    chunk_cells : int
        Chunk length along the particle axis (one frame per chunk).

    Raises
    ------
    TypeError, ValueError
        For an invalid argument (the message names it and the allowed values).
    TrajectoryError
        When resuming a file that is not an asefilm trajectory or belongs to a
        run with other parameters.
    """

    def __init__(self, path, dyn, *, mode="w", gel_interval=None, gel_within=None,
                 compression=None, dtype="float32", author=None, flush=True,
                 chunk_cells=1024):
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
        self.path = os.fspath(path)
        for attr in ("atoms", "nsteps", "time", "dt", "params", "get_stresses"):
            if not hasattr(dyn, attr):
                raise TypeError(f"dyn must be an asefilm.OverdampedDynamics or expose the same "
                                f"attributes; {type(dyn).__name__} has no {attr!r}")
        if not isinstance(dyn.params, Parameters):
            raise TypeError(f"dyn.params must be asefilm.Parameters, got "
                            f"{type(dyn.params).__name__}")
        self.dyn = dyn
        if mode not in ("w", "a"):
            raise ValueError(f"mode must be one of ['w', 'a'], got {mode!r}")
        if gel_interval is not None:
            if isinstance(gel_interval, bool) or not isinstance(gel_interval, (int, np.integer)) \
                    or gel_interval < 1:
                raise ValueError(f"gel_interval must be None or an integer >= 1 (steps), "
                                 f"got {gel_interval!r}")
            gel_interval = int(gel_interval)
        self.gel_interval = gel_interval
        if gel_within is not None:
            if isinstance(gel_within, (bool, np.bool_)):
                raise ValueError(f"gel_within must be None or a finite distance > 0 um, "
                                 f"got {gel_within!r}")
            try:
                gw = float(gel_within)
            except (TypeError, ValueError):
                gw = math.nan
            if not (math.isfinite(gw) and gw > 0):
                raise ValueError(f"gel_within must be None or a finite distance > 0 um, "
                                 f"got {gel_within!r}")
            gel_within = gw
        self.gel_within = gel_within
        if compression not in _COMPRESSIONS:
            raise ValueError(f"compression must be one of [None, 'gzip', 'lzf'], "
                             f"got {compression!r}")
        self.compression = compression
        key = np.dtype(dtype).name if isinstance(dtype, type) or isinstance(dtype, np.dtype) \
            else dtype
        if key not in _FLOAT_DTYPES:
            raise ValueError(f"dtype must be one of ['float32', 'float64'], got {dtype!r}")
        self.dtype = np.dtype(_FLOAT_DTYPES[key])
        if author is None:
            try:
                author = getpass.getuser()
            except Exception:  # no login name (containers)
                author = "unknown"
        if not isinstance(author, str):
            raise TypeError(f"author must be a str, got {type(author).__name__}")
        self.author = author
        if not isinstance(flush, bool):
            raise TypeError(f"flush must be True or False, got {flush!r}")
        self.flush = flush
        if isinstance(chunk_cells, bool) or not isinstance(chunk_cells, (int, np.integer)) \
                or chunk_cells < 1:
            raise ValueError(f"chunk_cells must be an integer >= 1, got {chunk_cells!r}")
        self.chunk_cells = int(chunk_cells)
        #: number of frames written by this writer (skipped calls not counted)
        self.nframes_written = 0
        self._last_step = None
        self._last_gel_step = None
        self._cache = {}
        if mode == "a" and os.path.exists(self.path):
            self._open_append()
        else:
            self._create()

    # -- file set-up -----------------------------------------------------
    def _settings(self):
        """Dynamics settings: ``dyn.todict()`` (if any) plus timestep (s),
        growth_speedup and noise, JSON-safe."""
        d = self.dyn
        out = {}
        if hasattr(d, "todict"):
            for k, v in d.todict().items():
                if isinstance(v, (bool, np.bool_)):
                    out[k] = bool(v)
                elif isinstance(v, (int, float, np.integer, np.floating)):
                    out[k] = float(v) if isinstance(v, (float, np.floating)) else int(v)
                elif isinstance(v, str) or v is None:
                    out[k] = v
        out.update({"timestep": float(d.dt),
                    "growth_speedup": float(getattr(d, "growth_speedup", 1.0)),
                    "noise": bool(getattr(d, "noise", True))})
        return out

    def _create(self):
        from . import __version__
        f = self.file = h5py.File(self.path, "w")
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1], dtype=np.int32)
        h.create_group("author").attrs["name"] = self.author
        c = h.create_group("creator")
        c.attrs["name"] = "asefilm"
        c.attrs["version"] = __version__
        m = h.create_group("modules/asefilm")
        m.attrs["version"] = np.array(MODULE_VERSION, dtype=np.int32)
        m.attrs["layout_version"] = np.int32(LAYOUT_VERSION)
        m.attrs["fields"] = json.dumps(self._fields_doc(), indent=1)
        atoms = self.dyn.atoms
        par = f.create_group("parameters")
        par.attrs["model"] = json.dumps(self.dyn.params.to_dict(), sort_keys=True)
        par.attrs["scene"] = str(atoms.info.get("scene", ""))
        seed = atoms.info.get("seed")
        par.attrs["seed"] = json.dumps(None if seed is None else int(seed))
        par.attrs["asefilm_version"] = __version__
        par.attrs["dynamics"] = type(self.dyn).__name__
        for k in ("timestep", "growth_speedup", "noise"):
            par.attrs[k] = self._settings()[k]
        par.attrs["settings"] = json.dumps(self._settings(), sort_keys=True)
        calc = getattr(atoms, "calc", None)
        terms = getattr(calc, "terms", None)
        if terms is not None:
            par.attrs["terms"] = json.dumps(list(terms))
        gel = getattr(calc, "gel", None)
        if gel is not None and hasattr(getattr(gel, "params", None), "to_dict"):
            # the gel's parameters (E_gel, R_gel, spacing, ...) and extent (um)
            par.attrs["gel"] = json.dumps(dict(gel.params.to_dict(),
                                               extent=[float(e) for e in gel.extent]),
                                          sort_keys=True)
        self._make_group("cells", CELL_ELEMENTS)
        self._make_observables()
        self._flush()

    @staticmethod
    def _fields_doc():
        doc = []
        for g, spec in (("cells", CELL_ELEMENTS), ("gel", GEL_ELEMENTS)):
            for name, (kind, trailing, unit, meaning) in spec.items():
                doc.append({"name": f"/particles/{g}/{name}", "shape": ["T", "N", *trailing],
                            "unit": unit, "meaning": meaning})
        for name, (kind, unit, meaning) in OBSERVABLES.items():
            doc.append({"name": f"/observables/{name}", "shape": ["T"], "unit": unit or None,
                        "meaning": meaning})
        doc.append({"name": "/parameters", "meaning": "attrs: model (JSON of "
                    "asefilm.Parameters.to_dict()), scene, seed (JSON), asefilm_version, "
                    "dynamics, timestep (s), growth_speedup, noise, settings (JSON), terms, gel (JSON "
                    "of asefilm.gel.GelParameters.to_dict() and the extent in um; gel scenes)"})
        return doc

    def _dtype_of(self, kind):
        return self.dtype if kind == "float" else np.dtype(kind)

    def _make_group(self, gname, spec):
        g = self.file.create_group(f"particles/{gname}")
        box = g.create_group("box")
        box.attrs["dimension"] = np.int32(3)
        box.attrs["boundary"] = np.array([b"none"] * 3, dtype="S4")
        step = time = None
        for name, (kind, trailing, unit, _) in spec.items():
            el = g.create_group(name)
            if step is None:
                step = el.create_dataset("step", shape=(0,), maxshape=(None,),
                                         dtype=np.int64, chunks=(1024,))
                time = el.create_dataset("time", shape=(0,), maxshape=(None,),
                                         dtype=np.float64, chunks=(1024,))
                time.attrs["unit"] = "s"
            else:  # hard links: one step/time for the whole group
                el["step"] = step
                el["time"] = time
            dt = self._dtype_of(kind)
            fill = np.nan if dt.kind == "f" else -1
            v = el.create_dataset("value", shape=(0, 0, *trailing),
                                  maxshape=(None, None, *trailing), dtype=dt,
                                  chunks=(1, self.chunk_cells, *trailing),
                                  fillvalue=fill, compression=self.compression)
            if unit is not None:
                v.attrs["unit"] = unit
        return g

    def _make_observables(self):
        g = self.file.require_group("observables")
        step = time = None
        for name, (kind, unit, _) in OBSERVABLES.items():
            el = g.create_group(name)
            if step is None:
                step = el.create_dataset("step", shape=(0,), maxshape=(None,),
                                         dtype=np.int64, chunks=(1024,))
                time = el.create_dataset("time", shape=(0,), maxshape=(None,),
                                         dtype=np.float64, chunks=(1024,))
                time.attrs["unit"] = "s"
            else:
                el["step"] = step
                el["time"] = time
            v = el.create_dataset("value", shape=(0,), maxshape=(None,), dtype=kind,
                                  chunks=(1024,))
            if unit:
                v.attrs["unit"] = unit

    def _open_append(self):
        path = self.path
        if not h5py.is_hdf5(path):
            raise TrajectoryError(f"{path}: not an HDF5 file (no HDF5 signature); expected an "
                                  f"asefilm H5MD trajectory")
        f = self.file = h5py.File(path, "r+")
        try:
            # drop a frame cut by a crash (values written, step not yet extended)
            _repair_frames(f)
            check_layout(f, path)
            stored = _stored_model(f)
            mine = self.dyn.params.to_dict()
            diff = sorted(k for k in set(stored) | set(mine) if stored.get(k) != mine.get(k))
            if diff:
                raise TrajectoryError(f"{path}: cannot resume: model parameters {diff} differ "
                                      f"from the run that wrote the file")
            sset = json.loads(_json_attr(f["parameters"], "settings", "{}"))
            mset = self._settings()
            diff = sorted(k for k in mset if k in sset and sset[k] != mset[k])
            if diff:
                raise TrajectoryError(
                    f"{path}: cannot resume: dynamics settings differ: "
                    + ", ".join(f"{k} file {sset[k]!r} vs run {mset[k]!r}" for k in diff))
            stored_terms = _json_attr(f["parameters"], "terms")
            calc = getattr(self.dyn.atoms, "calc", None)
            my_terms = getattr(calc, "terms", None)
            if stored_terms is not None and my_terms is not None \
                    and list(json.loads(stored_terms)) != list(my_terms):
                raise TrajectoryError(
                    f"{path}: cannot resume: the calculator's terms {list(my_terms)} differ "
                    f"from the file's {json.loads(stored_terms)} (read_frame puts them in "
                    f"atoms.info['terms']: BiofilmCalculator(params, terms=...))")
            scene = _json_attr(f["parameters"], "scene", "")
            mine_scene = str(self.dyn.atoms.info.get("scene", ""))
            if scene and mine_scene and scene != mine_scene:
                raise TrajectoryError(f"{path}: cannot resume: the scene {mine_scene!r} "
                                      f"differs from the file's {scene!r}")
            for name in CELL_ELEMENTS:
                if name not in f["particles/cells"]:
                    raise TrajectoryError(f"{path}: cannot resume: the element "
                                          f"/particles/cells/{name} is missing")
            if "observables" not in f or any(n not in f["observables"] for n in OBSERVABLES):
                raise TrajectoryError(f"{path}: cannot resume: /observables is incomplete")
        except BaseException:
            f.close()
            raise
        steps = f["particles/cells/position/step"]
        self._last_step = int(steps[-1]) if steps.shape[0] else None
        _trim_to_cells(f)
        if "gel" in f["particles"]:
            gs = f["particles/gel/position/step"]
            self._last_gel_step = int(gs[-1]) if gs.shape[0] else None


    # -- writing -----------------------------------------------------------
    def _flush(self):
        if self.flush:
            self.file.flush()

    def _handles(self, gpath, names):
        """Cached (value datasets, step, time) of a group (path look-ups are slow)."""
        h = self._cache.get(gpath)
        if h is None:
            g = self.file[gpath]
            h = self._cache[gpath] = ({n: g[f"{n}/value"] for n in names},
                                      g[f"{names[0]}/step"], g[f"{names[0]}/time"])
        return h

    def _append(self, gpath, names, values, n, step, time):
        vals, st, tm = self._handles(gpath, names)
        T = st.shape[0]
        for name in names:
            v = vals[name]
            if v.shape[1] < n:
                v.resize(n, axis=1)
            v.resize(T + 1, axis=0)
            if n:
                v[T, :n] = values[name]
        # step and time last: a frame exists once its step is written
        tm.resize(T + 1, axis=0)
        tm[T] = time
        st.resize(T + 1, axis=0)
        st[T] = step

    def _extended(self):
        """``(dataset, shape)`` of every dataset that a frame extends, and
        whether the gel group exists (what :meth:`_rollback` restores)."""
        groups = [("particles/cells", CELL_ELEMENTS), ("observables", OBSERVABLES)]
        had_gel = "gel" in self.file["particles"]
        if had_gel:
            groups.append(("particles/gel", GEL_ELEMENTS))
        out = []
        for gpath, names in groups:
            vals, st, tm = self._handles(gpath, list(names))
            out += [(d, d.shape) for d in (*vals.values(), st, tm)]
        return out, had_gel

    def _rollback(self, saved):
        """Undo a frame cut by an exception (Ctrl-C, a full disk, a failed
        stress): every dataset back to its length and width before it, a
        gel group it created removed, so the file and this writer hold the
        complete frames only and stay aligned."""
        shapes, had_gel = saved
        for d, shape in shapes:
            if d.shape != shape:
                d.resize(shape)
        if not had_gel and "gel" in self.file["particles"]:
            del self.file["particles/gel"]
            self._cache.pop("particles/gel", None)
        self.file.flush()

    def __call__(self):
        """Write one frame of the current state of ``dyn.atoms``.

        A frame is written whole or not at all: an exception while it is
        written (an interrupt included) restores the file to the frames
        before it and is raised again."""
        if self.file is None or not self.file.id.valid:
            raise ValueError(f"H5MDWriter for {self.path!r} is closed")
        dyn = self.dyn
        step = int(dyn.nsteps)
        if self._last_step is not None and step <= self._last_step:
            return
        saved = self._extended()
        try:
            self._write(dyn, step)
        except BaseException as exc:
            try:
                self._rollback(saved)
            except Exception as err:  # noqa: BLE001 - the first exception is what matters
                exc.add_note(f"H5MDWriter: undoing the cut frame of step {step} in "
                             f"{self.path} failed too ({err!r}); "
                             f"asefilm.h5md.repair(path) drops it")
            raise
        self._last_step = step
        self.nframes_written += 1
        self._flush()

    def _write(self, dyn, step):
        t = float(dyn.time)
        atoms = dyn.atoms
        a = atoms.arrays
        species = a["species"]
        cells = species == CELL
        sig = np.asarray(dyn.get_stresses())
        n = int(cells.sum())
        vel = atoms.get_velocities()
        vals = {
            "position": atoms.positions[cells],
            "director": a["director"][cells],
            "length": a["length"][cells],
            "id": a["cell_id"][cells],
            "parent_id": a["parent_id"][cells],
            "species": species[cells],
            "velocity": vel[cells],
            "angular_velocity": a["angular_velocity"][cells],
            "stress": sig[cells],
            "birth_time": a["birth_time"][cells],
            "growth_rate": a["growth_rate"][cells],
            "radius": a["radius"][cells],
        }
        # observables first, cells last: the cells' step marks a complete frame
        p, teq = pressure_and_tau_eq(vals["stress"])
        obs = {"n_cells": n, "mean_pressure": float(p.mean()) if n else math.nan,
               "mean_tau_eq": float(teq.mean()) if n else math.nan}
        ov, ost, otm = self._handles("observables", list(OBSERVABLES))
        To = ost.shape[0]
        for name, v in obs.items():
            ov[name].resize(To + 1, axis=0)
            ov[name][To] = v
        otm.resize(To + 1, axis=0)
        otm[To] = t
        ost.resize(To + 1, axis=0)
        ost[To] = step
        if self.gel_interval is not None and step % self.gel_interval == 0 \
                and (self._last_gel_step is None or step > self._last_gel_step):
            self._write_gel(atoms, sig, cells, step, t)
        self._append("particles/cells", list(CELL_ELEMENTS), vals, n, step, t)

    def _write_gel(self, atoms, sig, cells, step, t):
        gel = np.flatnonzero(atoms.arrays["species"] == GEL)
        if gel.size == 0:
            return
        if self.gel_within is not None:
            gel = gel[_near_cells(atoms, gel, np.flatnonzero(cells), self.gel_within)]
        f = self.file
        if "gel" not in f["particles"]:
            self._make_group("gel", GEL_ELEMENTS)
        vals = {"position": atoms.positions[gel], "id": gel.astype(np.int64),
                "stress": sig[gel]}
        self._append("particles/gel", list(GEL_ELEMENTS), vals, len(gel), step, t)
        self._last_gel_step = step

    # -- life cycle ----------------------------------------------------------
    def close(self):
        """Flush and close the file (idempotent)."""
        if self.file is not None and self.file.id.valid:
            self.file.flush()
            self.file.close()
        self.file = None
        self._cache = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _near_cells(atoms, gel, cells, within):
    """Mask over ``gel`` of agents within ``within`` um of a cell surface."""
    from scipy.spatial import cKDTree

    keep = np.zeros(len(gel), bool)
    if len(cells) == 0 or len(gel) == 0:
        return keep
    x = atoms.positions
    L = atoms.arrays["length"][cells]
    R = atoms.arrays["radius"][cells]
    n = atoms.arrays["director"][cells]
    c = x[cells]
    tree = cKDTree(x[gel])
    hits = tree.query_ball_point(c, r=within + 0.5 * L + R)
    cnt = np.fromiter((len(h) for h in hits), np.int64, len(hits))
    if cnt.sum() == 0:
        return keep
    ci = np.repeat(np.arange(len(cells)), cnt)
    gi = np.concatenate([np.asarray(h, np.int64) for h in hits if len(h)])
    d = x[gel][gi] - c[ci]
    s = np.clip(np.einsum("ij,ij->i", d, n[ci]), -0.5 * L[ci], 0.5 * L[ci])
    dist = np.linalg.norm(d - s[:, None] * n[ci], axis=1) - R[ci]
    keep[gi[dist <= within]] = True
    return keep


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------
def count_frames(path) -> int:
    """Number of cell frames in an asefilm H5MD file."""
    with open_checked(path) as (_, layout):
        return layout["n_frames"]


def read_parameters(path) -> Parameters:
    """The model parameters stored in an asefilm H5MD file.

    Raises
    ------
    TrajectoryError
        If the file is not an asefilm trajectory or has no ``/parameters``
        attribute ``model``.
    """
    with open_checked(path) as (f, _):
        return _parameters(f, os.fspath(path))


def _parameters(f, path):
    if "parameters" not in f or "model" not in f["parameters"].attrs:
        raise TrajectoryError(f"{path}: /parameters has no 'model' attribute "
                              f"(JSON of asefilm.Parameters.to_dict())")
    return Parameters.from_dict(_stored_model(f))


def _stored_model(f) -> dict:
    """The model parameters a file stores (``Parameters.to_dict()``); files
    written before the regularised closest points ran the paper's (0)."""
    model = json.loads(_json_attr(f["parameters"], "model"))
    model.setdefault("closest_point_eps", 0.0)
    return model


def read_frame(path, k=-1, *, stress=False) -> Atoms:
    """Frame ``k`` of an asefilm H5MD file as ``ase.Atoms`` of rod cells.

    The atoms are the occupied slots of ``/particles/cells`` in slot order,
    with every per-agent array of :mod:`asefilm.agents` (``anchored`` False,
    directors renormalised to unit length after float32 storage), velocities
    (um/s) and ``info`` ``time`` (s), ``step``, ``next_cell_id`` (largest id +
    1), ``scene``, ``seed`` and ``terms`` (the calculator's interaction terms,
    when the file has them).  A run of cells (and substrate) restarts from it
    (the gel's network is not in the file; a gel scene is rebuilt from its
    scene function)::

        atoms = read_frame("run.h5", -1)
        atoms.calc = BiofilmCalculator(read_parameters("run.h5"),
                                       terms=atoms.info.get("terms"))
        dyn = OverdampedDynamics(atoms, timestep=0.5, seed=2)
        dyn.nsteps = atoms.info["step"]      # continue the step numbering
        writer = H5MDWriter("run.h5", dyn, mode="a")

    (``OverdampedDynamics`` takes its time from ``atoms.info['time']``; the
    random stream restarts from the new seed, so the continuation is a valid
    run but not the bit-identical continuation of the old one.)

    Parameters
    ----------
    path : str or os.PathLike
    k : int
        Frame index; negative counts from the end.
    stress : bool
        Also set ``atoms.arrays['stress']`` (N, 3, 3) Pa from the file (for
        export; the dynamics does not update it).

    Returns
    -------
    ase.Atoms

    Raises
    ------
    TrajectoryError
        If the file is not an asefilm H5MD trajectory (see :func:`check_layout`).
    IndexError
        If ``k`` is outside the file's frames.
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"k must be an integer frame index, got {k!r}")
    path = os.fspath(path)
    with open_checked(path) as (f, layout):
        T = layout["n_frames"]
        if not -T <= k < T:
            raise IndexError(f"frame {k} is outside the {T} frames of {path}")
        k = int(k) % T
        g = f["particles/cells"]
        ids = g["id/value"][k]
        valid = ids >= 0
        n = int(valid.sum())

        def get(name, default=None):
            if name in layout["elements"]:
                v = g[f"{name}/value"][k][valid]
                if v.dtype.kind == "f":
                    v = v.astype(np.float64)
                return v
            return default

        params = None
        if "parameters" in f and "model" in f["parameters"].attrs:
            params = _parameters(f, path)
        pos = get("position")
        d = get("director")
        norms = np.linalg.norm(d, axis=1)
        if np.any(~np.isfinite(norms) | (norms == 0)):
            i = int(np.argmax(~np.isfinite(norms) | (norms == 0)))
            raise TrajectoryError(f"{path}: frame {k}: the director of occupied slot "
                                  f"{int(np.flatnonzero(valid)[i])} is {d[i].tolist()}")
        d = d / norms[:, None]
        spec = get("species", np.full(n, CELL, np.int8)).astype(np.int8)
        radius = get("radius")
        if radius is None:
            if params is None:
                raise TrajectoryError(f"{path}: neither /particles/cells/radius nor "
                                      f"/parameters model is present")
            radius = np.full(n, params.R)
        arrays = {
            "species": spec,
            "director": d,
            "length": get("length"),
            "radius": radius,
            "growth_rate": get("growth_rate", np.zeros(n)),
            "cell_id": ids[valid].astype(np.int64),
            "parent_id": get("parent_id", np.full(n, -1, np.int64)).astype(np.int64),
            "birth_time": get("birth_time", np.zeros(n)),
            "anchored": np.zeros(n, bool),
            "angular_velocity": get("angular_velocity", np.zeros((n, 3))),
        }
        assert set(arrays) == set(ARRAY_SPECS)
        atoms = Atoms([SYMBOLS.get(int(s), "C") for s in spec], positions=pos)
        for name, v in arrays.items():
            atoms.new_array(name, np.ascontiguousarray(v, dtype=ARRAY_SPECS[name][0]))
        vel = get("velocity")
        if vel is not None:
            atoms.set_velocities(vel)
        if stress and "stress" in layout["elements"]:
            atoms.new_array("stress", get("stress"))
        par = f["parameters"].attrs if "parameters" in f else {}
        atoms.info["time"] = float(g["position/time"][k])
        atoms.info["step"] = int(g["position/step"][k])
        atoms.info["next_cell_id"] = int(arrays["cell_id"].max()) + 1 if n else 0
        scene = par.get("scene")
        if scene is not None:
            atoms.info["scene"] = scene.decode() if isinstance(scene, bytes) else str(scene)
        terms = par.get("terms")
        if terms is not None:
            atoms.info["terms"] = list(json.loads(terms.decode() if isinstance(terms, bytes)
                                                  else terms))
        seed = par.get("seed")
        if seed is not None:
            seed = json.loads(seed.decode() if isinstance(seed, bytes) else seed)
            if seed is not None:
                atoms.info["seed"] = int(seed)
    return atoms
