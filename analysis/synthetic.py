"""Trajectories from arrays: an asefilm H5MD file (layout version 1) or an
in-memory MDAnalysis Universe with the same per-frame data.

Useful for tests and for converting cells segmented from confocal images
(positions, directors, lengths per time point) into files that every
asefilm analysis reads.

A *frame* is a mapping with per-cell arrays in slot order (slot k holds the
same cell, or its first daughter, for life; a later frame may hold more
cells than an earlier one but never fewer):

=================  ==========  ======  =============================================
key                shape       unit    default when absent
=================  ==========  ======  =============================================
time               scalar      s       frame index
step               scalar      --      frame index
position           (N, 3)      um      required
director           (N, 3)      --      required (unit vectors)
length             (N,)        um      required (cylinder length, caps excluded)
id                 (N,)        --      0 .. N-1
parent_id          (N,)        --      -1
species            (N,)        --      0 (rod cell)
radius             (N,)        um      0.8
velocity           (N, 3)      um/s    absent
angular_velocity   (N, 3)      1/s     absent
stress             (N, 3, 3)   Pa      absent (total per-cell stress, + tension)
birth_time         (N,)        s       absent
growth_rate        (N,)        1/s     absent
=================  ==========  ======  =============================================
"""
import json

import numpy as np
from MDAnalysis.coordinates.memory import MemoryReader

#: layout element -> (trailing shape, dtype, fill, unit or None, meaning)
FIELDS = {
    "position": ((3,), np.float64, np.nan, "um", "cell centre"),
    "director": ((3,), np.float64, np.nan, None, "unit axis of the rod (head-tail symmetric)"),
    "length": ((), np.float64, np.nan, "um", "cylinder length L, caps excluded"),
    "id": ((), np.int64, -1, None, "cell id in the slot, -1 for an empty slot"),
    "parent_id": ((), np.int64, -1, None, "id of the mother cell, -1 for founders"),
    "species": ((), np.int8, -1, None, "0 rod cell, 1 gel particle"),
    "radius": ((), np.float64, np.nan, "um", "cell radius R"),
    "velocity": ((3,), np.float64, np.nan, "um s-1", "centre velocity"),
    "angular_velocity": ((3,), np.float64, np.nan, "s-1", "angular velocity"),
    "stress": ((3, 3), np.float64, np.nan, "Pa",
               "per-cell total Virial stress (interaction + viscous), positive in tension"),
    "birth_time": ((), np.float64, np.nan, "s", "growth time at the cell's birth"),
    "growth_rate": ((), np.float64, np.nan, "s-1", "volume growth rate gamma"),
}
REQUIRED = ("position", "director", "length")
DEFAULTS = {"parent_id": -1, "species": 0, "radius": 0.8}
#: layout element -> key in ``Timestep.data``
DATA_KEY = {"director": "director", "length": "length", "id": "cell_id",
            "parent_id": "parent_id", "species": "species", "velocity": "velocity",
            "angular_velocity": "angular_velocity", "stress": "stress",
            "birth_time": "birth_time", "growth_rate": "growth_rate", "radius": "radius"}


def _pad(frames):
    """Validate frames, return (times, steps, {element: (T, Nmax, ...) array})."""
    if len(frames) == 0:
        raise ValueError("frames is empty: give at least one frame")
    counts = []
    for t, fr in enumerate(frames):
        for k in REQUIRED:
            if k not in fr:
                raise ValueError(f"frames[{t}] has no {k!r}: every frame needs "
                                 f"{', '.join(REQUIRED)}")
        unknown = set(fr) - set(FIELDS) - {"time", "step"}
        if unknown:
            raise ValueError(f"frames[{t}] has unknown keys {sorted(unknown)}; allowed: "
                             f"time, step, {', '.join(FIELDS)}")
        counts.append(len(np.asarray(fr["position"])))
    nmax = max(counts)
    present = [k for k in FIELDS if k in REQUIRED or k in DEFAULTS or k == "id"
               or all(k in fr for fr in frames)]
    partial = [k for k in FIELDS if k not in present and any(k in fr for fr in frames)]
    if partial:
        raise ValueError(f"fields {partial} are in some frames but not all")
    out = {}
    for k in present:
        shape, dtype, fill, _, _ = FIELDS[k]
        out[k] = np.full((len(frames), nmax) + shape, fill, dtype=dtype)
    times = np.empty(len(frames))
    steps = np.empty(len(frames), dtype=np.int64)
    for t, fr in enumerate(frames):
        n = counts[t]
        times[t] = float(fr.get("time", t))
        steps[t] = int(fr.get("step", t))
        for k in present:
            shape = FIELDS[k][0]
            if k in fr:
                v = np.asarray(fr[k])
            elif k == "id":
                v = np.arange(n)
            else:
                v = np.full((n,) + shape, DEFAULTS[k])
            if v.shape != (n,) + shape:
                raise ValueError(f"frames[{t}][{k!r}] has shape {v.shape}, expected "
                                 f"{(n,) + shape} (N = {n} cells in this frame)")
            out[k][t, :n] = v
    return times, steps, out


def write_synthetic(path, frames, *, gel=None, parameters=None, scene="synthetic", seed=None,
                    author="asefilm"):
    """Write frames as an asefilm H5MD file (layout version 1).

    Parameters
    ----------
    path : str or path-like
        File to create (overwritten).
    frames : sequence of dict
        Per-frame cell arrays, see the module docstring.
    gel : sequence of dict, optional
        Per-frame gel data with ``position`` (M, 3) um and optional ``time``,
        ``step``, ``stress``; written to ``/particles/gel``.
    parameters : dict, optional
        ``Parameters.to_dict()`` of the model, stored as JSON in
        ``/parameters`` attribute ``model``.
    scene, seed, author
        Stored in ``/parameters`` and ``/h5md/author``.

    Returns
    -------
    str
        ``path``.
    """
    import h5py

    from asefilm import __version__
    from . import _core

    times, steps, data = _pad(frames)
    with h5py.File(path, "w") as f:
        h5 = f.create_group("h5md")
        h5.attrs["version"] = np.array([1, 1])
        h5.create_group("author").attrs["name"] = author
        cr = h5.create_group("creator")
        cr.attrs["name"] = "asefilm"
        cr.attrs["version"] = __version__
        mod = h5.create_group("modules").create_group("asefilm")
        mod.attrs["version"] = np.array([1, 0])
        mod.attrs["layout_version"] = 1
        mod.attrs["fields"] = json.dumps([
            {"name": k, "shape": ["T", "N", *FIELDS[k][0]], "unit": FIELDS[k][3],
             "meaning": FIELDS[k][4]} for k in FIELDS])
        cells = f.create_group("particles/cells")
        _write_group(cells, times, steps, data)
        if gel is not None:
            gt, gs, gd = _pad_gel(gel)
            _write_group(f.create_group("particles/gel"), gt, gs, gd)
        obs = f.create_group("observables")
        n = (data["id"] >= 0).sum(axis=1)
        obs_values = {"n_cells": n.astype(np.int64)}
        if "stress" in data:
            valid = data["id"] >= 0
            p = np.where(valid, _core.pressure(np.nan_to_num(data["stress"])), np.nan)
            te = np.where(valid, _core.tau_eq(np.nan_to_num(data["stress"])), np.nan)
            with np.errstate(invalid="ignore"):
                obs_values["mean_pressure"] = np.nanmean(p, axis=1)
                obs_values["mean_tau_eq"] = np.nanmean(te, axis=1)
        for k, v in obs_values.items():
            g = obs.create_group(k)
            g["step"] = steps
            g["time"] = times
            g["time"].attrs["unit"] = "s"
            g["value"] = v
            if k != "n_cells":
                g["value"].attrs["unit"] = "Pa"
        par = f.create_group("parameters")
        par.attrs["model"] = json.dumps(parameters or {})
        par.attrs["scene"] = json.dumps(scene)
        par.attrs["seed"] = json.dumps(seed)
        par.attrs["version"] = __version__
    return path


def _pad_gel(gel):
    times = np.array([float(g.get("time", t)) for t, g in enumerate(gel)])
    steps = np.array([int(g.get("step", t)) for t, g in enumerate(gel)], dtype=np.int64)
    mmax = max(len(g["position"]) for g in gel)
    d = {"position": np.full((len(gel), mmax, 3), np.nan),
         "id": np.full((len(gel), mmax), -1, dtype=np.int64)}
    has_stress = all("stress" in g for g in gel)
    if has_stress:
        d["stress"] = np.full((len(gel), mmax, 3, 3), np.nan)
    for t, g in enumerate(gel):
        m = len(g["position"])
        d["position"][t, :m] = g["position"]
        d["id"][t, :m] = g.get("id", np.arange(m))
        if has_stress:
            d["stress"][t, :m] = g["stress"]
    return times, steps, d


def _write_group(group, times, steps, data):
    box = group.create_group("box")
    box.attrs["dimension"] = 3
    box.attrs["boundary"] = np.array([b"none", b"none", b"none"])
    step_ds = time_ds = None
    for k, v in data.items():
        g = group.create_group(k)
        if step_ds is None:
            step_ds = g.create_dataset("step", data=steps, maxshape=(None,))
            time_ds = g.create_dataset("time", data=times, maxshape=(None,))
            time_ds.attrs["unit"] = "s"
        else:  # shared hard links
            g["step"] = step_ds
            g["time"] = time_ds
        ds = g.create_dataset("value", data=v, maxshape=(None, None) + v.shape[2:],
                              chunks=True)
        unit = FIELDS[k][3] if k in FIELDS else None
        if unit is not None:
            ds.attrs["unit"] = unit


def universe_from_frames(frames):
    """An in-memory Universe with the per-frame data of ``open_trajectory``.

    Atoms are the slots (fixed width Nmax), types ``"cell"``/``"gel"`` from
    the species, names ``"C"``, dimensions None, positions NaN for empty
    slots; ``ts.data`` holds ``director``, ``length``, ``cell_id``,
    ``parent_id``, ``species``, ``radius``, ``valid`` and any of
    ``velocity``, ``angular_velocity``, ``stress``, ``birth_time``,
    ``growth_rate`` that the frames give; ``ts.time`` in s.

    Parameters
    ----------
    frames : sequence of dict
        See the module docstring.

    Returns
    -------
    MDAnalysis.Universe
    """
    import MDAnalysis as mda

    times, _, data = _pad(frames)
    nmax = data["position"].shape[1]
    u = mda.Universe.empty(nmax, trajectory=False)
    last = data["species"][-1]
    u.add_TopologyAttr("types", np.where(last == 1, "gel", "cell").astype(object))
    u.add_TopologyAttr("names", ["C"] * nmax)
    extra = {DATA_KEY[k]: v for k, v in data.items() if k in DATA_KEY}
    u.load_new(data["position"].astype(np.float32), format=FrameDataMemoryReader,
               order="fac", frame_data=extra, times=times)
    return u


class FrameDataMemoryReader(MemoryReader):
    """MemoryReader that also serves per-frame arrays in ``ts.data`` and
    per-frame times (s), as :func:`asefilm.analysis.open_trajectory` does."""

    format = "ASEFILM_MEMORY"

    def __init__(self, coordinate_array, frame_data=None, times=None, **kwargs):
        self._frame_data = dict(frame_data or {})
        self._times = None if times is None else np.asarray(times, dtype=float)
        super().__init__(coordinate_array, **kwargs)

    def _read_next_timestep(self, ts=None):
        ts = super()._read_next_timestep(ts)
        i = ts.frame
        for k, v in self._frame_data.items():
            ts.data[k] = v[i]
        ts.data["valid"] = self._frame_data["cell_id"][i] >= 0
        if self._times is not None:
            ts.data["time"] = self._times[i]
        ts.dimensions = None
        return ts

    def copy(self):
        new = FrameDataMemoryReader(self.coordinate_array.copy(), order=self.stored_order,
                                    frame_data=self._frame_data, times=self._times)
        new[self.ts.frame]
        return new
