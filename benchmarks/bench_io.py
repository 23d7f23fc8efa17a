"""Trajectory I/O throughput: H5MD write/read and the cost of writing
relative to a simulation step.

For each number of cells and each compression setting, synthetic frames (no
simulation: random positions moving a little each frame, random stresses)
are written with :class:`asefilm.H5MDWriter` (float32, flushed per frame),
then read back with :func:`asefilm.read_frame` and with the MDAnalysis
reader of :func:`asefilm.analysis.open_trajectory`.  Reported: frames/s,
MB/s (file bytes over time), bytes per cell per frame, and the writing
overhead ``t_write / (interval * t_step)`` with ``t_step`` one step of
:class:`asefilm.OverdampedDynamics` on a packed cluster of the same number
of cells and ``interval`` steps between frames (``--interval``, default 100).

Usage::

    python benchmarks/bench_io.py            # 5,000 and 50,000 cells
    python benchmarks/bench_io.py --smoke    # tiny sizes, seconds

Prints a table and writes JSON to ``benchmarks/results/io.json``
(``io_smoke.json`` with ``--smoke``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from types import SimpleNamespace

import numpy as np

from asefilm import BiofilmCalculator, H5MDWriter, OverdampedDynamics, Parameters, make_cells
from asefilm import read_frame
from asefilm.analysis import open_trajectory

HERE = os.path.dirname(os.path.abspath(__file__))


def packed_cells(n, params, seed=0):
    """``n`` cells along x on a lattice with slight shell overlaps (um)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(n ** (1 / 3)))
    a = 1.5  # < 2R: soft-shell contacts
    b = params.Lmax + 2 * params.R - 0.1
    ijk = np.array([(i, j, k) for i in range(side) for j in range(side)
                    for k in range(side)])[:n]
    x = ijk * [b, a, a]
    d = np.c_[np.ones(n), rng.normal(0, 0.05, (n, 2))]
    L = rng.uniform(params.L0, params.Lmax - 0.05, n)
    return make_cells(x, d, L, params, seed=seed)


def synthetic_dyn(n, params, seed=0):
    rng = np.random.default_rng(seed)
    atoms = packed_cells(n, params, seed)
    stress = rng.normal(0.0, 50.0, (n, 3, 3))
    stress = 0.5 * (stress + np.swapaxes(stress, 1, 2))
    atoms.set_velocities(rng.normal(0, 1e-3, (n, 3)))
    return SimpleNamespace(atoms=atoms, nsteps=0, time=0.0, dt=0.5, params=params,
                           growth_speedup=100.0, noise=True, get_stresses=lambda: stress,
                           rng=rng)


def bench_write(path, n, frames, compression, params, interval):
    dyn = synthetic_dyn(n, params)
    t = 0.0
    with H5MDWriter(path, dyn, compression=compression) as w:
        for k in range(frames):
            dyn.nsteps, dyn.time = k * interval, k * interval * dyn.dt
            dyn.atoms.positions += dyn.rng.normal(0, 0.01, (n, 3))
            t0 = time.perf_counter()
            w()
            t += time.perf_counter() - t0
    return t


def bench_read(path, frames):
    t0 = time.perf_counter()
    for k in range(frames):
        read_frame(path, k)
    t_ase = time.perf_counter() - t0
    u = open_trajectory(path)
    t0 = time.perf_counter()
    for ts in u.trajectory:
        ts.data["stress"]
    t_mda = time.perf_counter() - t0
    u.trajectory.close()
    return t_ase, t_mda


def step_time(n, params, nsteps=3):
    atoms = packed_cells(n, params)
    atoms.calc = BiofilmCalculator(params)
    dyn = OverdampedDynamics(atoms, timestep=0.5, seed=0, growth_speedup=100)
    dyn.run(2)  # compile and build the neighbour list
    t0 = time.perf_counter()
    dyn.run(nsteps)
    return (time.perf_counter() - t0) / nsteps


def _measure(sizes, frames, params, args, tmp):
    """The rows of the table, files written under ``tmp``."""
    rows = []
    for n in sizes:
        ts = step_time(n, params, nsteps=5)
        for comp in (None, "lzf", "gzip"):
            path = os.path.join(tmp, f"io_{n}_{comp}.h5")
            tw = bench_write(path, n, frames, comp, params, args.interval)
            size = os.path.getsize(path)
            ta, tm = bench_read(path, frames)
            os.remove(path)
            mb = size / 1e6
            rows.append({
                "n_cells": n, "compression": comp or "none", "frames": frames,
                "file_MB": mb, "bytes_per_cell_frame": size / (n * frames),
                "write_frames_s": frames / tw, "write_MB_s": mb / tw,
                "read_frame_frames_s": frames / ta, "read_frame_MB_s": mb / ta,
                "mdanalysis_frames_s": frames / tm, "mdanalysis_MB_s": mb / tm,
                "step_s": ts, "interval": args.interval,
                "write_overhead": (tw / frames) / (args.interval * ts),
            })
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, runs in seconds")
    ap.add_argument("--interval", type=int, default=100, help="steps between frames")
    ap.add_argument("--out", default=None, help="JSON output path")
    args = ap.parse_args(argv)
    sizes = (200, 1000) if args.smoke else (5000, 50000)
    frames = 3 if args.smoke else 20
    params = Parameters()
    with tempfile.TemporaryDirectory(prefix="asefilm-bench-io-") as tmp:
        rows = _measure(sizes, frames, params, args, tmp)
    hdr = (f"{'cells':>7} {'comp':>5} {'B/cell/fr':>9} {'write fr/s':>10} {'MB/s':>7} "
           f"{'read fr/s':>9} {'MB/s':>7} {'MDA fr/s':>9} {'step s':>8} {'overhead':>8}")
    print(f"H5MD I/O, float32, flushed per frame, overhead at one frame per "
          f"{args.interval} steps")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['n_cells']:>7} {r['compression']:>5} {r['bytes_per_cell_frame']:>9.1f} "
              f"{r['write_frames_s']:>10.1f} {r['write_MB_s']:>7.1f} "
              f"{r['read_frame_frames_s']:>9.1f} {r['read_frame_MB_s']:>7.1f} "
              f"{r['mdanalysis_frames_s']:>9.1f} {r['step_s']:>8.4f} "
              f"{100 * r['write_overhead']:>7.2f}%")
    out = args.out or os.path.join(HERE, "results", "io_smoke.json" if args.smoke
                                   else "io.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"benchmark": "bench_io", "smoke": args.smoke,
                   "machine": platform.platform(), "cpus": os.cpu_count(),
                   "numba_threads": os.environ.get("NUMBA_NUM_THREADS"),
                   "rows": rows}, fh, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
