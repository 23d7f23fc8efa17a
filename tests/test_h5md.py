"""H5MD trajectories: writer, read_frame, the MDAnalysis reader, bad files."""
import json
import os
import pickle
import re
import subprocess
import sys
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from asefilm import BiofilmCalculator, H5MDWriter, OverdampedDynamics, Parameters, make_cells, read_frame
from asefilm.analysis import open_trajectory
from asefilm.h5md import (CELL_ELEMENTS, LAYOUT_VERSION, TrajectoryError, count_frames,
                          pressure_and_tau_eq, read_parameters)

# float32 storage rounds to nearest: relative error <= 2**-24
F32 = 2.0 ** -24

CLUSTER = """
import numpy as np
from asefilm import make_cells, BiofilmCalculator, Parameters

def cluster(seed=3):
    # 16 touching cells close to division: ~30 cells after 400 steps of 0.5 s
    p = Parameters()
    rng = np.random.default_rng(seed)
    x = np.array([[i * (p.Lmax + 2 * p.R + 0.1), j * 1.5, k * 1.5]
                  for i in range(4) for j in range(2) for k in range(2)])
    n = len(x)
    d = np.c_[np.ones(n), rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)]
    L = rng.uniform(p.Lmax - 0.2, p.Lmax - 0.01, n)
    atoms = make_cells(x, d, L, p, seed=seed)
    atoms.calc = BiofilmCalculator(p)
    atoms.info["scene"] = "cluster"
    atoms.info["seed"] = seed
    return atoms
"""
_ns = {}
exec(CLUSTER, _ns)
cluster = _ns["cluster"]


def make_dyn(seed=3):
    return OverdampedDynamics(cluster(seed), timestep=0.5, seed=seed, growth_speedup=100)


class Recorder:
    """Second observer: copies of what the dynamics had at each call."""

    def __init__(self, dyn):
        self.dyn = dyn
        self.frames = []

    def __call__(self):
        d, a = self.dyn, self.dyn.atoms
        self.frames.append(dict(
            step=d.nsteps, time=d.time, position=a.positions.copy(),
            director=a.arrays["director"].copy(), length=a.arrays["length"].copy(),
            id=a.arrays["cell_id"].copy(), parent_id=a.arrays["parent_id"].copy(),
            velocity=a.get_velocities().copy(), stress=d.get_stresses().copy(),
            angular_velocity=a.arrays["angular_velocity"].copy(),
            birth_time=a.arrays["birth_time"].copy(),
            growth_rate=a.arrays["growth_rate"].copy(), radius=a.arrays["radius"].copy(),
            next_cell_id=a.info["next_cell_id"]))


def run(path, steps=400, interval=20, **kw):
    dyn = make_dyn()
    rec = Recorder(dyn)
    with H5MDWriter(path, dyn, **kw) as w:
        dyn.attach(w, interval=interval)
        dyn.attach(rec, interval=interval)
        dyn.run(steps)
    return dyn, rec


@pytest.fixture(scope="module")
def traj(tmp_path_factory):
    d = tmp_path_factory.mktemp("h5md")
    p32 = str(d / "run32.h5")
    dyn, rec = run(p32)
    p64 = str(d / "run64.h5")
    dyn64, rec64 = run(p64, dtype="float64")
    return SimpleNamespace(p32=p32, p64=p64, dyn=dyn, rec=rec, dyn64=dyn64, rec64=rec64,
                           dir=d)


# ---------------------------------------------------------------------------
def test_run_grows_and_divides(traj):
    n = [len(f["id"]) for f in traj.rec.frames]
    assert n[0] == 16 and n[-1] >= 25, n
    assert len(traj.rec.frames) == 21


@pytest.mark.parametrize("which", ["p32", "p64"])
def test_h5py_values_match_dynamics(traj, which):
    rec = traj.rec if which == "p32" else traj.rec64
    rtol = F32 if which == "p32" else 0.0
    with h5py.File(getattr(traj, which), "r") as f:
        g = f["particles/cells"]
        assert g["position/step"][:].tolist() == [r["step"] for r in rec.frames]
        np.testing.assert_array_equal(g["position/time"][:], [r["time"] for r in rec.frames])
        N = g["position/value"].shape[1]
        assert N == len(rec.frames[-1]["id"])
        for t, r in enumerate(rec.frames):
            n = len(r["id"])
            for name in CELL_ELEMENTS:
                v = g[f"{name}/value"][t]
                if name in ("id", "parent_id", "species"):
                    want = r[name] if name != "species" else np.zeros(n, np.int8)
                    np.testing.assert_array_equal(v[:n], want)
                    assert np.all(v[n:] == -1)
                else:
                    tol = 0.0 if name == "birth_time" else rtol
                    np.testing.assert_allclose(v[:n], r[name], rtol=tol, atol=0)
                    assert np.all(np.isnan(v[n:]))


def test_mdanalysis_reader_matches_dynamics(traj):
    u = open_trajectory(traj.p32)
    frames = traj.rec.frames
    assert len(u.trajectory) == len(frames)
    assert len(u.atoms) == len(frames[-1]["id"])
    assert set(u.atoms.types) == {"cell"} and set(u.atoms.names) == {"C"}
    for ts, r in zip(u.trajectory, frames):
        n = len(r["id"])
        assert ts.time == r["time"] and ts.data["step"] == r["step"]
        assert ts.dimensions is None
        valid = ts.data["valid"]
        assert valid[:n].all() and not valid[n:].any()
        np.testing.assert_allclose(ts.positions[:n], r["position"], rtol=F32, atol=0)
        assert np.isnan(ts.positions[n:]).all()
        np.testing.assert_allclose(ts.velocities[:n], r["velocity"], rtol=F32, atol=0)
        for key, name in [("director", "director"), ("length", "length"),
                          ("stress", "stress"), ("velocity", "velocity"),
                          ("angular_velocity", "angular_velocity"), ("radius", "radius"),
                          ("growth_rate", "growth_rate"), ("birth_time", "birth_time")]:
            assert ts.data[key].dtype == np.float64
            np.testing.assert_allclose(ts.data[key][:n], r[name], rtol=F32, atol=0)
        np.testing.assert_array_equal(ts.data["cell_id"][:n], r["id"])
        np.testing.assert_array_equal(ts.data["parent_id"][:n], r["parent_id"])
        np.testing.assert_array_equal(ts.data["species"][:n], 0)
    dts = np.diff([f["time"] for f in frames])
    assert u.trajectory.dt == pytest.approx(dts[0], rel=1e-12)


def test_slots_keep_lineage(traj):
    """A slot is occupied for life; its id changes only at a division, to a
    daughter of the cell it held before."""
    with h5py.File(traj.p32, "r") as f:
        ids = f["particles/cells/id/value"][:]
        par = f["particles/cells/parent_id/value"][:]
    ndiv = 0
    for t in range(1, len(ids)):
        was = ids[t - 1] >= 0
        assert np.all(ids[t][was] >= 0)
        changed = was & (ids[t] != ids[t - 1])
        ndiv += changed.sum()
        # within one frame interval a slot may divide more than once: the new
        # id descends from the old one through parent_id
        for s in np.flatnonzero(changed):
            anc, cur = ids[t - 1, s], ids[t, s]
            assert par[t, s] != -1 and cur > anc
    assert ndiv > 5
    last = ids[-1]
    assert len(np.unique(last)) == len(last)


def test_h5md_structure(traj):
    import asefilm
    with h5py.File(traj.p32, "r") as f:
        assert f["h5md"].attrs["version"].tolist() == [1, 1]
        assert isinstance(f["h5md/author"].attrs["name"], str)
        assert f["h5md/creator"].attrs["name"] == "asefilm"
        assert f["h5md/creator"].attrs["version"] == asefilm.__version__
        m = f["h5md/modules/asefilm"]
        assert m.attrs["version"].tolist() == [1, 0]
        assert m.attrs["layout_version"] == LAYOUT_VERSION
        fields = {d["name"]: d for d in json.loads(m.attrs["fields"])}
        g = f["particles/cells"]
        assert g["box"].attrs["dimension"] == 3
        assert [b.decode() for b in g["box"].attrs["boundary"]] == ["none"] * 3
        step, time = g["position/step"], g["position/time"]
        assert step.dtype == np.int64 and time.dtype == np.float64
        assert time.attrs["unit"] == "s"
        for name, (kind, trailing, unit, _) in CELL_ELEMENTS.items():
            el = g[name]
            assert el["step"].id == step.id and el["time"].id == time.id, name
            v = el["value"]
            assert v.shape[0] == step.shape[0] and v.shape[2:] == trailing
            assert v.maxshape[:2] == (None, None) and v.chunks is not None
            assert v.attrs.get("unit") == unit, name
            assert fields[f"/particles/cells/{name}"]["unit"] == unit
            want = {"float": np.float32, "int64": np.int64, "int8": np.int8,
                    "float64": np.float64}[kind]
            assert v.dtype == want, name
        obs = f["observables"]
        ost = obs["n_cells/step"]
        for name in ("n_cells", "mean_pressure", "mean_tau_eq"):
            assert obs[name]["step"].id == ost.id
            assert f"/observables/{name}" in fields
        assert obs["mean_pressure/value"].attrs["unit"] == "Pa"
        par = f["parameters"]
        assert json.loads(par.attrs["model"]) == Parameters().to_dict()
        assert par.attrs["scene"] == "cluster" and json.loads(par.attrs["seed"]) == 3
        assert par.attrs["timestep"] == 0.5 and par.attrs["growth_speedup"] == 100.0
        assert bool(par.attrs["noise"]) is True
        assert json.loads(par.attrs["settings"])["growth_speedup"] == 100.0
    assert read_parameters(traj.p32) == Parameters()


def test_files_without_the_closest_point_regularisation_read_with_zero(traj, tmp_path):
    """Trajectories written before ``closest_point_eps`` existed ran the
    paper's closest points: they read back with 0, not the new default."""
    import shutil
    old = tmp_path / "old.h5"
    shutil.copy(traj.p32, old)
    with h5py.File(old, "r+") as f:
        model = json.loads(f["parameters"].attrs["model"])
        del model["closest_point_eps"]
        f["parameters"].attrs["model"] = json.dumps(model)
    assert read_parameters(old) == Parameters(closest_point_eps=0.0)
    assert read_parameters(traj.p32).closest_point_eps == Parameters().closest_point_eps


def test_observables_match_stress(traj):
    with h5py.File(traj.p64, "r") as f:
        o = f["observables"]
        n = o["n_cells/value"][:]
        p = o["mean_pressure/value"][:]
        tq = o["mean_tau_eq/value"][:]
        assert o["n_cells/step"][:].tolist() == [r["step"] for r in traj.rec64.frames]
    for t, r in enumerate(traj.rec64.frames):
        s = r["stress"]
        assert n[t] == len(s)
        tr = np.trace(s, axis1=1, axis2=2)
        dev = s - tr[:, None, None] / 3 * np.eye(3)
        assert p[t] == pytest.approx(np.mean(-tr / 3), rel=1e-12, abs=1e-300)
        assert tq[t] == pytest.approx(np.mean(np.sqrt(2 / 3 * np.sum(dev * dev, (1, 2)))),
                                      rel=1e-12)
    assert np.any(p != 0)


def test_pressure_and_tau_eq_analytic():
    p, t = pressure_and_tau_eq(-7.0 * np.eye(3))  # hydrostatic compression
    assert p == pytest.approx(7.0) and t == pytest.approx(0.0, abs=1e-15)
    s = np.zeros((3, 3))
    s[0, 1] = s[1, 0] = 3.0  # pure shear: tau:tau = 2 s^2
    p, t = pressure_and_tau_eq(s)
    assert p == 0.0 and t == pytest.approx(np.sqrt(4 * 9.0 / 3))
    # an antisymmetric part (a torque) is no shear: tau_eq of the symmetric
    # part, as StressState takes it
    w = np.zeros((3, 3))
    w[0, 2], w[2, 0] = 5.0, -5.0
    p2, t2 = pressure_and_tau_eq(s + w)
    assert p2 == 0.0 and t2 == t
    from asefilm.analysis import _core
    assert t2 == pytest.approx(_core.tau_eq(_core.symmetrise(s + w)), rel=1e-15)


def test_read_frame_restarts_the_run(traj):
    dyn = traj.dyn64
    atoms = read_frame(traj.p64, -1)
    ref = dyn.atoms
    assert len(atoms) == len(ref)
    np.testing.assert_array_equal(atoms.positions, ref.positions)
    np.testing.assert_allclose(atoms.arrays["director"], ref.arrays["director"], rtol=0,
                               atol=4e-16)
    for name in ("length", "radius", "growth_rate", "cell_id", "parent_id", "birth_time",
                 "species", "angular_velocity", "anchored"):
        np.testing.assert_array_equal(atoms.arrays[name], ref.arrays[name], err_msg=name)
        assert atoms.arrays[name].dtype == ref.arrays[name].dtype
    np.testing.assert_allclose(atoms.get_velocities(), ref.get_velocities(), rtol=1e-15)
    assert atoms.info["time"] == dyn.time and atoms.info["step"] == dyn.nsteps
    assert atoms.info["next_cell_id"] == ref.info["next_cell_id"]
    assert atoms.info["scene"] == "cluster" and atoms.info["seed"] == 3
    assert atoms.info["terms"] == ["cell_cell"]
    params = read_parameters(traj.p64)
    atoms.calc = BiofilmCalculator(params, terms=atoms.info["terms"])
    np.testing.assert_allclose(atoms.get_forces(), ref.calc.get_forces(ref), rtol=1e-12,
                               atol=1e-12 * np.abs(ref.calc.get_forces(ref)).max())
    new = OverdampedDynamics(atoms, timestep=0.5, seed=9, growth_speedup=100)
    new.run(20)
    ids = atoms.arrays["cell_id"]
    assert len(np.unique(ids)) == len(ids)
    # first frame, negative index, out of range
    a0 = read_frame(traj.p64, 0)
    assert len(a0) == 16 and a0.info["step"] == 0
    assert read_frame(traj.p64, -21).info["step"] == 0
    with pytest.raises(IndexError, match=re.escape(f"frame 21 is outside the 21 frames of "
                                                   f"{traj.p64}")):
        read_frame(traj.p64, 21)
    with pytest.raises(TypeError, match=re.escape("k must be an integer frame index, "
                                                  "got 1.0")):
        read_frame(traj.p64, 1.0)
    s = read_frame(traj.p64, -1, stress=True).arrays["stress"]
    np.testing.assert_array_equal(s, traj.rec64.frames[-1]["stress"])


def test_compression_keeps_values(traj):
    with h5py.File(traj.p32, "r") as f:
        ref = {n: f[f"particles/cells/{n}/value"][:] for n in CELL_ELEMENTS}
    for comp in ("gzip", "lzf"):
        p = str(traj.dir / f"{comp}.h5")
        run(p, compression=comp)
        with h5py.File(p, "r") as f:
            for n in CELL_ELEMENTS:
                v = f[f"particles/cells/{n}/value"]
                assert v.compression == comp
                np.testing.assert_array_equal(v[:], ref[n])


from MDAnalysis.analysis.base import AnalysisBase, ResultsGroup


class CountCells(AnalysisBase):
    """Trivial parallelisable analysis: occupied slots and summed length per frame."""
    _analysis_algorithm_is_parallelizable = True

    @classmethod
    def get_supported_backends(cls):
        return ("serial", "multiprocessing", "dask")

    def _prepare(self):
        self.results.n = np.zeros(self.n_frames, int)
        self.results.x = np.zeros(self.n_frames)

    def _single_frame(self):
        v = self._ts.data["valid"]
        self.results.n[self._frame_index] = v.sum()
        self.results.x[self._frame_index] = self._ts.data["length"][v].sum()

    def _get_aggregator(self):
        return ResultsGroup(lookup={"n": ResultsGroup.ndarray_hstack,
                                    "x": ResultsGroup.ndarray_hstack})


def test_pickle_and_multiprocessing_backend(traj):
    u = open_trajectory(traj.p32)
    u.trajectory[7]
    u2 = pickle.loads(pickle.dumps(u))
    assert u2.trajectory.ts.frame == 7
    np.testing.assert_array_equal(u2.trajectory.ts.positions, u.trajectory.ts.positions)
    u2.trajectory[3]
    np.testing.assert_array_equal(u2.trajectory.ts.data["cell_id"],
                                  u.trajectory[3].data["cell_id"])
    serial = CountCells(u.trajectory).run()
    want = [len(r["id"]) for r in traj.rec.frames]
    assert serial.results.n.tolist() == want
    par = CountCells(u.trajectory).run(backend="multiprocessing", n_workers=2)
    assert par.results.n.tolist() == want
    np.testing.assert_array_equal(par.results.x, serial.results.x)
    try:
        import dask  # noqa: F401
    except ImportError:
        return
    dk = CountCells(u.trajectory).run(backend="dask", n_workers=2)
    assert dk.results.n.tolist() == want


# ---------------------------------------------------------------------------
KILL = CLUSTER + """
import os, signal, sys
from asefilm import OverdampedDynamics, H5MDWriter
atoms = cluster()
dyn = OverdampedDynamics(atoms, timestep=0.5, seed=3, growth_speedup=100)
w = H5MDWriter(sys.argv[1], dyn)
dyn.attach(w, interval=10)
def kill():
    if w.nframes_written == int(sys.argv[2]):
        print(dyn.nsteps, len(dyn.atoms), flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
dyn.attach(kill, interval=10)
dyn.run(10000)
"""


def test_killed_run_leaves_readable_file(tmp_path):
    p = str(tmp_path / "killed.h5")
    script = tmp_path / "kill.py"
    script.write_text(KILL)
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    r = subprocess.run([sys.executable, str(script), p, "13"], capture_output=True,
                       text=True, env=env, timeout=300)
    assert r.returncode == -9, r.stderr
    step, n = map(int, r.stdout.split())
    assert step == 120
    assert count_frames(p) == 13
    atoms = read_frame(p, -1)
    assert len(atoms) == n and atoms.info["step"] == 120
    u = open_trajectory(p)
    assert len(u.trajectory) == 13
    assert u.trajectory[-1].data["step"] == 120
    with h5py.File(p, "r") as f:
        assert f["observables/n_cells/value"].shape == (13,)


def test_partial_frame_is_ignored_and_dropped_on_resume(tmp_path):
    """A frame cut after its values were written but before its step: the
    readers ignore it, a resuming writer removes it."""
    dyn = make_dyn()
    p = str(tmp_path / "cut.h5")
    with H5MDWriter(p, dyn) as w:
        dyn.attach(w, interval=20)
        dyn.run(100)
    with h5py.File(p, "r+") as f:
        for name in CELL_ELEMENTS:
            v = f[f"particles/cells/{name}/value"]
            v.resize(v.shape[0] + 1, axis=0)
        f["observables/n_cells/value"].resize(7, axis=0)
    u = open_trajectory(p)
    assert count_frames(p) == 6 and len(u.trajectory) == 6
    u.trajectory.close()  # HDF5 refuses r+ while the file is open read-only
    w = H5MDWriter(p, dyn, mode="a")
    w.close()
    with h5py.File(p, "r") as f:
        assert all(f[f"particles/cells/{n}/value"].shape[0] == 6 for n in CELL_ELEMENTS)
        assert f["observables/n_cells/value"].shape == (6,)


def test_resume_appends_without_duplicates(tmp_path):
    p = str(tmp_path / "resume.h5")
    dyn = make_dyn()
    with H5MDWriter(p, dyn) as w:
        dyn.attach(w, interval=20)
        dyn.run(200)
    dyn.observers.clear()
    # restart from the file, as after a crash
    atoms = read_frame(p, -1)
    atoms.calc = BiofilmCalculator(read_parameters(p))
    new = OverdampedDynamics(atoms, timestep=0.5, seed=4, growth_speedup=100)
    new.nsteps = atoms.info["step"]
    new.time = atoms.info["time"]
    with H5MDWriter(p, new, mode="a") as w:
        w()  # step 200 is in the file: skipped
        assert w.nframes_written == 0
        new.attach(w, interval=20)
        new.run(100)
        assert w.nframes_written == 5
    with h5py.File(p, "r") as f:
        steps = f["particles/cells/position/step"][:]
        assert steps.tolist() == list(range(0, 301, 20))
        assert f["observables/n_cells/step"][:].tolist() == steps.tolist()
        assert np.all(np.diff(f["particles/cells/position/time"][:]) > 0)
    last = read_frame(p, -1)
    np.testing.assert_allclose(last.positions, atoms.positions, rtol=F32)
    np.testing.assert_array_equal(last.arrays["cell_id"], atoms.arrays["cell_id"])


def test_resume_refuses_other_parameters(tmp_path):
    p = str(tmp_path / "other.h5")
    dyn = make_dyn()
    H5MDWriter(p, dyn).close()
    atoms = cluster()
    atoms.calc = BiofilmCalculator(Parameters(E0=500.0))
    other = OverdampedDynamics(atoms, timestep=0.5, seed=3, growth_speedup=100)
    with pytest.raises(TrajectoryError, match=re.escape(
            f"{p}: cannot resume: model parameters ['E0'] differ from the run that wrote "
            f"the file")):
        H5MDWriter(p, other, mode="a")
    slow = OverdampedDynamics(cluster(), timestep=0.5, seed=3, growth_speedup=50)
    with pytest.raises(TrajectoryError, match=re.escape(
            f"{p}: cannot resume: dynamics settings differ: gel_speedup file 100.0 vs run "
            f"50.0, growth_speedup file 100.0 vs run 50.0")):
        H5MDWriter(p, slow, mode="a")


# ---------------------------------------------------------------------------
def gel_scene():
    """One cell along x (L = 2, R = 0.8) and four gel spheres at known
    distances from its surface: 0.7, 1.2, 0.7 (beyond the cap), 1.2 um."""
    p = Parameters()
    cells = make_cells([[0, 0, 0], [0, 0, 8.0]], [[1, 0, 0], [0, 0, 1]], 2.0, p)
    gx = np.array([[0, 1.5, 0], [0, 2.0, 0], [2.5, 0, 0], [3.0, 0, 0]], float)
    gel = make_cells(gx, np.tile([1.0, 0, 0], (4, 1)), 0.0, p, cell_ids=[90, 91, 92, 93])
    gel.arrays["species"][:] = 1
    gel.arrays["director"][:] = 0.0
    gel.arrays["cell_id"][:] = -1
    gel.arrays["radius"][:] = 0.5
    gel.arrays["growth_rate"][:] = 0.0
    atoms = gel + cells  # gel first: cell slots are the cells' order among atoms
    rng = np.random.default_rng(0)
    stress = rng.normal(size=(len(atoms), 3, 3))
    dyn = SimpleNamespace(atoms=atoms, nsteps=0, time=0.0, dt=0.5, params=p,
                          growth_speedup=1.0, noise=False, get_stresses=lambda: stress)
    return dyn, stress


@pytest.mark.parametrize("within, want", [(None, [0, 1, 2, 3]), (1.0, [0, 2])])
def test_gel_group(tmp_path, within, want):
    dyn, stress = gel_scene()
    p = str(tmp_path / "gel.h5")
    with H5MDWriter(p, dyn, gel_interval=2, gel_within=within, dtype="float64") as w:
        for k in range(5):
            dyn.nsteps, dyn.time = k, 0.5 * k
            w()
    with h5py.File(p, "r") as f:
        g = f["particles/gel"]
        assert g["position/step"][:].tolist() == [0, 2, 4]
        assert g["id/step"].id == g["position/step"].id == g["stress/step"].id
        assert f["particles/cells/position/step"][:].tolist() == [0, 1, 2, 3, 4]
        assert g["id/value"][0].tolist() == want
        np.testing.assert_array_equal(g["position/value"][0], dyn.atoms.positions[want])
        np.testing.assert_array_equal(g["stress/value"][2], stress[want])
        assert g["position/value"].attrs["unit"] == "um"
        c = f["particles/cells"]
        np.testing.assert_array_equal(c["id/value"][0], [0, 1])
        np.testing.assert_array_equal(c["stress/value"][0], stress[4:])
    u = open_trajectory(p)
    assert len(u.atoms) == 2 and len(u.trajectory) == 5
    a = read_frame(p, 0)
    assert len(a) == 2 and a.arrays["cell_id"].tolist() == [0, 1]


# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kw, exc, msg", [
    ({"mode": "x"}, ValueError, "mode must be one of ['w', 'a'], got 'x'"),
    ({"gel_interval": 0}, ValueError,
     "gel_interval must be None or an integer >= 1 (steps), got 0"),
    ({"gel_within": -1.0}, ValueError,
     "gel_within must be None or a finite distance > 0 um, got -1.0"),
    ({"gel_within": True}, ValueError,
     "gel_within must be None or a finite distance > 0 um, got True"),
    ({"compression": "zstd"}, ValueError,
     "compression must be one of [None, 'gzip', 'lzf'], got 'zstd'"),
    ({"dtype": "float16"}, ValueError,
     "dtype must be one of ['float32', 'float64'], got 'float16'"),
    ({"author": 3}, TypeError, "author must be a str, got int"),
    ({"flush": 1}, TypeError, "flush must be True or False, got 1"),
    ({"chunk_cells": 0}, ValueError, "chunk_cells must be an integer >= 1, got 0"),
])
def test_writer_argument_errors(tmp_path, kw, exc, msg):
    dyn = make_dyn()
    with pytest.raises(exc, match="^" + re.escape(msg) + "$"):
        H5MDWriter(str(tmp_path / "x.h5"), dyn, **kw)


def test_writer_needs_dynamics(tmp_path):
    with pytest.raises(TypeError, match="^" + re.escape(
            "dyn must be an asefilm.OverdampedDynamics or expose the same attributes; "
            "SimpleNamespace has no 'atoms'") + "$"):
        H5MDWriter(str(tmp_path / "x.h5"), SimpleNamespace())
    dyn = make_dyn()
    w = H5MDWriter(str(tmp_path / "y.h5"), dyn)
    w.close()
    with pytest.raises(ValueError, match=re.escape(f"H5MDWriter for {w.path!r} is closed")):
        w()


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    p = str(d / "good.h5")
    dyn = make_dyn()
    with H5MDWriter(p, dyn) as w:
        dyn.attach(w, interval=20)
        dyn.run(60)
    return d, p


def _variant(good, name, edit):
    import shutil
    d, p = good
    q = str(d / f"{name}.h5")
    shutil.copy(p, q)
    with h5py.File(q, "r+") as f:
        edit(f)
    return q


def _bad_cases(good):
    d, _ = good
    text = str(d / "text.h5")
    with open(text, "w") as fh:
        fh.write("not hdf5\n")
    plain = str(d / "plain.h5")
    with h5py.File(plain, "w") as f:
        f["x"] = 1

    def trunc(f):
        # a step written without its values: value shorter than step
        f["particles/cells/position/step"].resize(5, axis=0)
        f["particles/cells/position/time"].resize(5, axis=0)

    cases = {
        "text": (text, f"{text}: not an HDF5 file (no HDF5 signature); expected an asefilm "
                       f"H5MD trajectory"),
        "plain": (plain, f"{plain}: not an H5MD file: the group /h5md is missing"),
    }
    edits = {
        "nomodule": (lambda f: f.__delitem__("h5md/modules/asefilm"),
                     "{}: not an asefilm trajectory: the group /h5md/modules/asefilm is missing"),
        "nocells": (lambda f: f.__delitem__("particles/cells"),
                    "{}: the group /particles/cells is missing"),
        "nodirector": (lambda f: f.__delitem__("particles/cells/director"),
                       "{}: the element /particles/cells/director is missing"),
        "truncated": (trunc, "{}: truncated frame: /particles/cells/position/value has 4 frames "
                             "but its step has 5; the file was cut while a frame was written"),
        "unit": (lambda f: f["particles/cells/position/value"].attrs.__setitem__("unit", "nm"),
                 "{}: unknown unit 'nm' of /particles/cells/position/value; asefilm reads "
                 "position in 'um' only"),
        "timeunit": (lambda f: f["particles/cells/position/time"].attrs.__setitem__("unit",
                                                                                    "ps"),
                     "{}: unknown unit 'ps' of /particles/cells/position/time; asefilm reads "
                     "times in 's' only"),
        "newer": (lambda f: f["h5md/modules/asefilm"].attrs.__setitem__("layout_version", 2),
                  "{}: layout_version 2 is newer than the layout this asefilm reads (1); "
                  "upgrade asefilm"),
    }
    for name, (edit, msg) in edits.items():
        q = _variant(good, name, edit)
        cases[name] = (q, msg.format(q))
    return cases


@pytest.mark.parametrize("case", ["text", "plain", "nomodule", "nocells", "nodirector",
                                  "truncated", "unit", "timeunit", "newer"])
def test_bad_files(good, case):
    path, msg = _bad_cases(good)[case]
    for fn in (read_frame, open_trajectory, read_parameters):
        with pytest.raises(TrajectoryError, match="^" + re.escape(msg) + "$"):
            fn(path)
    assert issubclass(TrajectoryError, ValueError)


def test_missing_file(tmp_path):
    p = str(tmp_path / "none.h5")
    for fn in (read_frame, open_trajectory):
        with pytest.raises(FileNotFoundError, match=re.escape(f"no such trajectory file: {p!r}")):
            fn(p)


def test_good_file_reads(good):
    _, p = good
    assert count_frames(p) == 4
    assert len(open_trajectory(p).trajectory) == 4


def test_resume_refuses_other_terms_and_scene(tmp_path):
    p = str(tmp_path / "terms.h5")
    H5MDWriter(p, make_dyn()).close()
    atoms = cluster()
    atoms.calc = BiofilmCalculator(Parameters(), terms=("cell_cell", "cell_substrate"))
    other = OverdampedDynamics(atoms, timestep=0.5, seed=3, growth_speedup=100)
    with pytest.raises(TrajectoryError, match=re.escape(
            "cannot resume: the calculator's terms ['cell_cell', 'cell_substrate'] differ "
            "from the file's ['cell_cell']")):
        H5MDWriter(p, other, mode="a")
    atoms = cluster()
    atoms.info["scene"] = "another"
    renamed = OverdampedDynamics(atoms, timestep=0.5, seed=3, growth_speedup=100)
    with pytest.raises(TrajectoryError, match=re.escape(
            "cannot resume: the scene 'another' differs from the file's 'cluster'")):
        H5MDWriter(p, renamed, mode="a")


def test_resume_a_file_with_a_gel_group(tmp_path):
    dyn, stress = gel_scene()
    p = str(tmp_path / "gel-resume.h5")
    with H5MDWriter(p, dyn, gel_interval=2, dtype="float64") as w:
        for k in range(3):
            dyn.nsteps, dyn.time = k, 0.5 * k
            w()
    with h5py.File(p, "r+") as f:  # a gel frame cut after its values, as by a crash
        f["particles/gel/position/value"].resize(3, axis=0)
    with H5MDWriter(p, dyn, mode="a", gel_interval=2, dtype="float64") as w:
        for k in range(3, 7):
            dyn.nsteps, dyn.time = k, 0.5 * k
            w()
    with h5py.File(p, "r") as f:
        g = f["particles/gel"]
        assert g["position/step"][:].tolist() == [0, 2, 4, 6]
        assert g["position/value"].shape[0] == 4
        assert f["particles/cells/position/step"][:].tolist() == list(range(7))
        assert f["observables/n_cells/step"][:].tolist() == list(range(7))


def _cut_append(w, widen):
    """An ``_append`` that leaves a frame half written and is interrupted."""
    def cut(gpath, names, values, n, step, time):
        vals, st, tm = w._handles(gpath, names)
        v = vals[names[0]]
        if widen:
            v.resize(v.shape[1] + 7, axis=1)
        v.resize(v.shape[0] + 1, axis=0)
        tm.resize(tm.shape[0] + 1, axis=0)
        raise KeyboardInterrupt
    return cut


@pytest.mark.parametrize("widen", [False, True])
def test_an_interrupted_frame_is_undone_and_the_writer_goes_on(tmp_path, widen):
    dyn, stress = gel_scene()
    p = str(tmp_path / "cut.h5")
    w = H5MDWriter(p, dyn, gel_interval=2, dtype="float64")
    w()
    dyn.nsteps, dyn.time = 1, 0.5
    w()
    with h5py.File(p, "r") as f:
        before = {n: f[n].shape for n in ("particles/cells/position/value",
                                          "particles/cells/id/value", "observables/n_cells/value")}
    dyn.nsteps, dyn.time = 2, 1.0  # a gel step too: the gel frame is undone with it
    w._append, orig = _cut_append(w, widen), w._append
    with pytest.raises(KeyboardInterrupt):
        w()
    assert count_frames(p) == 2 and read_frame(p, -1).info["step"] == 1
    with h5py.File(p, "r") as f:
        assert {n: f[n].shape for n in before} == before
        assert f["observables/n_cells/step"][:].tolist() == [0, 1]
        assert f["particles/gel/position/step"][:].tolist() == [0]
        assert f["particles/gel/position/value"].shape[0] == 1
    w._append = orig
    w()  # the same step again, then on
    dyn.nsteps, dyn.time = 3, 1.5
    w()
    w.close()
    with h5py.File(p, "r") as f:
        assert f["particles/cells/position/step"][:].tolist() == [0, 1, 2, 3]
        assert f["observables/n_cells/step"][:].tolist() == [0, 1, 2, 3]
        assert f["particles/gel/position/step"][:].tolist() == [0, 2]
    assert len(open_trajectory(p).trajectory) == 4


def test_repair_drops_a_frame_cut_mid_write(tmp_path):
    from asefilm.h5md import repair
    dyn = make_dyn()
    p = str(tmp_path / "cut.h5")
    with H5MDWriter(p, dyn) as w:
        dyn.attach(w, interval=20)
        dyn.run(100)
    with h5py.File(p, "r+") as f:  # cut after the time, before the step: still readable
        f["particles/cells/position/time"].resize(7, axis=0)
    assert count_frames(p) == 6 and read_frame(p, -1).info["step"] == 100
    with h5py.File(p, "r+") as f:  # cut while the particle axis was widened
        v = f["particles/cells/director/value"]
        v.resize(v.shape[1] + 5, axis=1)
        v.resize(7, axis=0)
        f["observables/n_cells/value"].resize(7, axis=0)
    with pytest.raises(TrajectoryError, match=re.escape("asefilm.h5md.repair(path) drops it")):
        count_frames(p)
    assert repair(p) == 6
    assert count_frames(p) == 6 and len(open_trajectory(p).trajectory) == 6
    with h5py.File(p, "r") as f:
        widths = {f[f"particles/cells/{n}/value"].shape[1] for n in CELL_ELEMENTS}
        assert len(widths) == 1
        assert f["particles/cells/position/time"].shape == (6,)
        assert f["observables/n_cells/value"].shape == (6,)
    atoms = read_frame(p, -1)
    assert len(atoms) == dyn.n_cells
    np.testing.assert_allclose(atoms.positions, dyn.atoms.positions, rtol=F32)
    with pytest.raises(FileNotFoundError):
        repair(str(tmp_path / "none.h5"))


def test_a_gel_scene_file_holds_the_gel_parameters(tmp_path):
    from asefilm import scenes
    atoms = scenes.embedded(seed=0, gel_extent=10.0, E_gel=3e3)
    dyn = OverdampedDynamics(atoms, timestep=0.5, seed=0, growth_speedup=1e3)
    p = str(tmp_path / "gi.h5")
    H5MDWriter(p, dyn).close()
    with h5py.File(p, "r") as f:
        gel = json.loads(f["parameters"].attrs["gel"])
    assert gel == dict(atoms.calc.gel.params.to_dict(), extent=[10.0, 10.0, 10.0])
    assert gel["E_gel"] == 3e3
