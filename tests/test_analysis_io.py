"""asefilm.analysis on H5MD files: synthetic writer round trip, parallel
backends, the command line."""
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from asefilm.analysis import (BipolarOrder, BoundaryLayer, CylindricalBins, Density,
                              Kymograph, Morphology, NematicOrder, RotationSpeed,
                              StressState, open_trajectory, write_synthetic)


def growing_frames(rng, n_frames=6, n0=40, stress=True):
    """A growing ellipsoidal colony: each frame appends new cells (division:
    new slots at the end, a new id in the mother's slot)."""
    frames = []
    ids = np.arange(n0)
    next_id = n0
    x = rng.normal(size=(n0, 3)) * np.array([3.0, 2.5, 2.0])
    for t in range(n_frames):
        m = len(x)
        n = rng.normal(size=(m, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        f = dict(time=600.0 * t, step=100 * t, position=x.copy(), director=n,
                 length=rng.uniform(1.0, 2.6, m), radius=np.full(m, 0.8), id=ids.copy(),
                 parent_id=np.full(m, -1), angular_velocity=rng.normal(size=(m, 3)) * 1e-3,
                 velocity=rng.normal(size=(m, 3)) * 1e-3, birth_time=np.zeros(m),
                 growth_rate=np.full(m, 3e-4))
        if stress:
            f["stress"] = rng.normal(size=(m, 3, 3)) * 50 - 100 * np.eye(3)
        frames.append(f)
        k = m // 4  # a quarter of the cells divide
        mothers = rng.choice(m, k, replace=False)
        ids = ids.copy()
        ids[mothers] = next_id + np.arange(k)
        ids = np.concatenate([ids, next_id + k + np.arange(k)])
        next_id += 2 * k
        x = np.concatenate([x * 1.08, x[mothers] * 1.08 + rng.normal(size=(k, 3)) * 0.5])
    return frames


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("analysis") / "run.h5")
    frames = growing_frames(np.random.default_rng(31))
    write_synthetic(path, frames, seed=31)
    return path, frames


def test_synthetic_file_round_trip(run_file):
    path, frames = run_file
    u = open_trajectory(path)
    nmax = len(frames[-1]["position"])
    assert u.atoms.n_atoms == nmax
    assert u.trajectory.n_frames == len(frames)
    for ts, f in zip(u.trajectory, frames):
        m = len(f["position"])
        assert ts.time == f["time"]
        np.testing.assert_array_equal(ts.data["valid"], np.arange(nmax) < m)
        np.testing.assert_array_equal(ts.data["cell_id"][:m], f["id"])
        np.testing.assert_array_equal(ts.data["director"][:m], f["director"])
        np.testing.assert_array_equal(ts.data["stress"][:m], f["stress"])
        # MDAnalysis keeps positions in float32
        np.testing.assert_allclose(ts.positions[:m], f["position"], rtol=1e-6)
        assert np.all(np.isnan(ts.positions[m:]))
        assert ts.dimensions is None
    assert set(u.atoms.types) == {"cell"}


def analyses(u):
    bins = CylindricalBins()
    return [StressState(u, bins=bins), NematicOrder(u), NematicOrder(u, projection="cell"),
            BipolarOrder(u), BoundaryLayer(u), Density(u), RotationSpeed(u, bins=bins),
            RotationSpeed(u, source="director"), Kymograph(u, quantity="tau_eq"),
            Kymograph(u, quantity="S"), Morphology(u)]


def flat(results, prefix=""):
    out = {}
    for k, v in results.items():
        if hasattr(v, "items"):
            out.update(flat(v, prefix + k + "."))
        else:
            out[prefix + k] = np.asarray(v)
    return out


def test_serial_and_multiprocessing_agree(run_file):
    path, _ = run_file
    u = open_trajectory(path)
    for a_ser, a_par in zip(analyses(u), analyses(u)):
        ser = flat(a_ser.run().results)
        par = flat(a_par.run(backend="multiprocessing", n_workers=2).results)
        assert ser.keys() == par.keys(), type(a_ser).__name__
        for k in ser:
            np.testing.assert_array_equal(par[k], ser[k], err_msg=f"{type(a_ser).__name__}.{k}")
        np.testing.assert_array_equal(a_par.results.time, 600.0 * np.arange(6))


def test_dask_backend_agrees(run_file):
    pytest.importorskip("dask")
    path, _ = run_file
    u = open_trajectory(path)
    ser = flat(NematicOrder(u).run().results)
    par = flat(NematicOrder(u).run(backend="dask", n_workers=2).results)
    for k in ser:
        np.testing.assert_array_equal(par[k], ser[k], err_msg=k)


def test_step_and_frames_selection(run_file):
    path, _ = run_file
    u = open_trajectory(path)
    full = StressState(u).run().results
    part = StressState(u).run(step=2).results
    np.testing.assert_array_equal(part.mean_pressure, full.mean_pressure[::2])
    np.testing.assert_array_equal(part.time, full.time[::2])


def test_file_without_stress_is_refused(tmp_path):
    frames = growing_frames(np.random.default_rng(32), n_frames=2, stress=False)
    path = write_synthetic(str(tmp_path / "nostress.h5"), frames)
    u = open_trajectory(path)
    with pytest.raises(ValueError, match=r"^StressState needs per-frame 'stress' data, which "
                                         r"this trajectory does not have \(ts.data keys: "
                                         r"\['angular_velocity', 'birth_time', 'cell_id', "
                                         r"'director', 'growth_rate', 'length', 'parent_id', "
                                         r"'radius', 'species', 'step', 'time', 'valid', "
                                         r"'velocity'\]\); open asefilm H5MD files with "
                                         r"asefilm.analysis.open_trajectory$"):
        StressState(u)
    NematicOrder(u).run()  # what needs no stress still works


def test_non_finite_stress_of_a_valid_cell_is_an_error():
    from asefilm.analysis import universe_from_frames

    sig = np.zeros((2, 3, 3))
    sig[1, 0, 0] = np.nan
    u = universe_from_frames([dict(position=np.zeros((2, 3)), director=np.eye(3)[:2],
                                   length=np.ones(2), stress=sig)])
    with pytest.raises(ValueError, match=r"^frame 0: stress is not finite for valid slots "
                                         r"\[1\]; StressState needs stresses for every cell$"):
        StressState(u).run()


def test_synthetic_writer_errors(tmp_path):
    with pytest.raises(ValueError, match=r"^frames\[0\] has no 'director': every frame needs "
                                         r"position, director, length$"):
        write_synthetic(str(tmp_path / "a.h5"), [dict(position=np.zeros((1, 3)),
                                                      length=np.ones(1))])
    with pytest.raises(ValueError, match=r"^frames\[0\]\['length'\] has shape \(2,\), expected "
                                         r"\(1,\) \(N = 1 cells in this frame\)$"):
        write_synthetic(str(tmp_path / "a.h5"), [dict(position=np.zeros((1, 3)),
                                                      director=np.eye(3)[:1],
                                                      length=np.ones(2))])


def test_cli_writes_figures_and_summary(run_file, tmp_path):
    from asefilm.analysis.cli import main

    path, frames = run_file
    out = tmp_path / "figs"
    assert main([path, "--output", str(out)]) == 0
    names = set(os.listdir(out))
    for f in ("summary.txt", "order.png", "map_S.png", "map_pressure.png", "kymo_tau_eq.png",
              "map_density.png", "kymo_density.png", "map_rotation.png", "stress.png", "map_n1.png",
              "aspect_ratio.png"):
        assert f in names
    text = (out / "summary.txt").read_text()
    assert f"cells (last frame): {len(frames[-1]['position'])}\n" in text
    p = StressState(open_trajectory(path)).run().results.mean_pressure[-1]
    assert f"mean pressure (last frame): {p:.6g} Pa\n" in text


def test_rz_map_leaves_bins_below_min_count_blank():
    """A map with counts blanks the bins with fewer than min_count cells, and
    draws no oval there; without counts every finite bin is drawn; a count
    of the wrong shape or min_count < 1 is refused."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from asefilm.analysis import figures

    r, z = np.arange(4.0), np.arange(3.0)          # 3 x 2 bins
    S = np.array([[1.0, 0.5], [0.9, 0.2], [1.0, 0.7]])
    count = np.array([[1, 5], [3, 2], [1, 8]])
    d = np.zeros((3, 2, 3))
    d[..., 0] = 1.0

    def drawn(fig):
        a = fig.axes[0]
        return np.ma.getmaskarray(a.collections[0].get_array()).reshape(2, 3).T, len(a.patches)
    blank, ovals = drawn(figures.rz_map(r, z, S, d, count=count, min_count=3))
    np.testing.assert_array_equal(blank, count < 3)
    assert ovals == 3
    blank, ovals = drawn(figures.rz_map(r, z, S, d))
    assert not blank.any() and ovals == 6
    with pytest.raises(ValueError, match="count has shape"):
        figures.rz_map(r, z, S, count=count[:2])
    with pytest.raises(ValueError, match="min_count=0"):
        figures.rz_map(r, z, S, count=count, min_count=0)
    plt.close("all")
    from asefilm.analysis.cli import main
    assert main(["missing.h5", "--output", "x", "--min-count", "0"]) == 2


def test_cli_module_help_and_errors(tmp_path):
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "asefilm.analysis.cli", "--help"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0
    assert r.stdout.startswith("usage: asefilm analyze [-h] --output DIR")
    from asefilm.analysis.cli import main

    assert main([str(tmp_path / "missing.h5"), "--output", str(tmp_path)]) == 1


def test_simulated_run_matches_the_writers_observables(tmp_path):
    # a short free-growth run written by the engine's H5MD writer: the
    # analysis reads back what the writer computed (its observables come from
    # the float64 stresses, the file stores float32: agreement to ~1e-6)
    import h5py

    from asefilm import H5MDWriter, OverdampedDynamics, scenes

    atoms = scenes.free_growth(seed=3)
    dyn = OverdampedDynamics(atoms, timestep=0.5, seed=3, growth_speedup=100)
    path = str(tmp_path / "sim.h5")
    with H5MDWriter(path, dyn) as writer:
        dyn.attach(writer, interval=200)
        dyn.run_until(n_cells=6)
    u = open_trajectory(path)
    st = StressState(u).run().results
    nem = NematicOrder(u, bins=False).run().results
    with h5py.File(path, "r") as f:
        obs = {k: f[f"observables/{k}/value"][:] for k in ("n_cells", "mean_pressure",
                                                            "mean_tau_eq")}
        t = f["observables/n_cells/time"][:]
    np.testing.assert_array_equal(st.n_cells, obs["n_cells"])
    np.testing.assert_array_equal(nem.n_cells, obs["n_cells"])
    np.testing.assert_allclose(st.time, t, rtol=0, atol=0)
    np.testing.assert_allclose(st.mean_pressure, obs["mean_pressure"], rtol=2e-6,
                               atol=1e-7 * np.abs(obs["mean_pressure"]).max())
    np.testing.assert_allclose(st.mean_tau_eq, obs["mean_tau_eq"], rtol=2e-6,
                               atol=1e-7 * np.abs(obs["mean_tau_eq"]).max())
    assert len(st.time) >= 3 and obs["n_cells"][-1] >= 4  # frames every 200 steps


def test_trajectory_without_frames_is_a_trajectory_error(tmp_path):
    import MDAnalysis as mda
    from types import SimpleNamespace

    from asefilm import H5MDWriter, Parameters, make_cells
    from asefilm.h5md import TrajectoryError

    p = Parameters()
    atoms = make_cells([[0.0, 0, 0], [5.0, 0, 0]], [[1.0, 0, 0], [1.0, 0, 0]], 2.0, p)
    dyn = SimpleNamespace(atoms=atoms, nsteps=0, time=0.0, dt=0.5, params=p,
                          growth_speedup=1.0, noise=False,
                          get_stresses=lambda: np.zeros((2, 3, 3)))
    path = str(tmp_path / "empty.h5")
    H5MDWriter(path, dyn).close()  # created, no frame written
    msg = "^" + re.escape(f"{path}: the trajectory has no frames; write at least one "
                          f"frame before opening it") + "$"
    with pytest.raises(TrajectoryError, match=msg):
        open_trajectory(path)
    with pytest.raises(TrajectoryError, match=msg):
        mda.Universe(path, path, topology_format="ASEFILM", format="ASEFILM")
