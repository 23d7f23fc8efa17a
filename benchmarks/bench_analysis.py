"""Analysis throughput: frames per second of the asefilm.analysis classes.

Synthetic H5MD files (written with :func:`asefilm.analysis.write_synthetic`:
a uniform ellipsoidal colony of ``N`` cells with random directors and
stresses, the same number of cells in every frame) are analysed by
StressState (with r-z bins), NematicOrder (with the azimuthally projected
map), BipolarOrder (convex hull), Density and Kymograph (tau_eq), with the
serial backend and with MDAnalysis' multiprocessing backend on 2 workers.
Reported: frames/s (file reading included) for each analysis, size and
backend.

Usage::

    python benchmarks/bench_analysis.py            # 5,000 and 50,000 cells
    python benchmarks/bench_analysis.py --smoke    # tiny sizes, seconds

Prints a table and writes JSON to ``benchmarks/results/analysis.json``
(``analysis_smoke.json`` with ``--smoke``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np

from asefilm.analysis import (BipolarOrder, CylindricalBins, Density, Kymograph, NematicOrder,
                              StressState, open_trajectory, write_synthetic)

HERE = os.path.dirname(os.path.abspath(__file__))


def colony_frames(n, n_frames, seed=0):
    """``n_frames`` frames of ``n`` cells filling an ellipsoid of 1 um^3 per
    cell, semi-axes in ratio 1.5 : 1.2 : 1."""
    rng = np.random.default_rng(seed)
    scale = (3 * n / (4 * np.pi * 1.5 * 1.2)) ** (1 / 3)
    frames = []
    for t in range(n_frames):
        s = rng.normal(size=(n, 3))
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        s *= rng.uniform(0, 1, (n, 1)) ** (1 / 3)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        sig = rng.normal(0.0, 50.0, (n, 3, 3)) - 200.0 * np.eye(3)
        frames.append(dict(time=600.0 * t, step=t, position=s * scale * np.array([1.5, 1.2, 1.0]),
                           director=d, length=rng.uniform(1.0, 2.6, n),
                           radius=np.full(n, 0.8), stress=sig,
                           angular_velocity=rng.normal(0, 1e-3, (n, 3))))
    return frames


ANALYSES = {
    "StressState+bins": lambda u: StressState(u, bins=CylindricalBins()),
    "NematicOrder+map": lambda u: NematicOrder(u),
    "BipolarOrder": lambda u: BipolarOrder(u),
    "Density": lambda u: Density(u),
    "Kymograph(tau_eq)": lambda u: Kymograph(u, quantity="tau_eq"),
}


def time_run(make, path, backend, n_workers, repeats):
    best = np.inf
    n_frames = None
    for _ in range(repeats):
        u = open_trajectory(path)
        a = make(u)
        t0 = time.perf_counter()
        if backend == "serial":
            a.run()
        else:
            a.run(backend=backend, n_workers=n_workers)
        best = min(best, time.perf_counter() - t0)
        n_frames = len(a.results.time)
    return n_frames / best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (seconds)")
    ap.add_argument("--frames", type=int, default=None, help="frames per file")
    ap.add_argument("--repeats", type=int, default=None, help="best of this many runs")
    args = ap.parse_args(argv)
    sizes = [300] if args.smoke else [5000, 50000]
    n_frames = args.frames or (2 if args.smoke else 6)
    repeats = args.repeats or (1 if args.smoke else 2)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = os.path.join(tmp, f"colony_{n}.h5")
            write_synthetic(path, colony_frames(n, n_frames))
            for name, make in ANALYSES.items():
                for backend, workers in (("serial", 1), ("multiprocessing", 2)):
                    fps = time_run(make, path, backend, workers, repeats)
                    rows.append(dict(analysis=name, n_cells=n, backend=backend,
                                     n_workers=workers, n_frames=n_frames,
                                     frames_per_s=fps))
                    print(f"{name:20s} {n:7d} {backend:16s} {workers:2d} {fps:10.3f} frames/s",
                          flush=True)
    print()
    print(f"{'analysis':20s} {'cells':>7s} {'serial':>10s} {'2 workers':>10s}  (frames/s)")
    for n in sizes:
        for name in ANALYSES:
            s = [r["frames_per_s"] for r in rows if r["analysis"] == name and r["n_cells"] == n]
            print(f"{name:20s} {n:7d} {s[0]:10.3f} {s[1]:10.3f}")
    out = os.path.join(HERE, "results", "analysis_smoke.json" if args.smoke else "analysis.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(dict(machine=platform.platform(), cpu_count=os.cpu_count(),
                       python=platform.python_version(), smoke=args.smoke, rows=rows), f,
                  indent=1)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
