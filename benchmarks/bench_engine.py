"""Engine benchmark: contact kernel, full steps, neighbour rebuilds, memory.

For dense colonies of N rod cells (a jittered lattice of spacing 2 um with
random orientations and lengths L0..Lmax, the packing density of a grown
colony, many overlaps into the hard core), reports

* ns per candidate pair in the contact kernel (the pairs of the Verlet list),
* us per cell per step of OverdampedDynamics (calculator + integrator +
  growth and division), adaptive step,
* the cost of one neighbour-list build and how often the list was rebuilt,
* peak resident memory of the process, its growth over the baseline after
  imports, and its growth during the timed steps, after a warm-up of two
  steps that compiles (or loads from numba's cache) every kernel: what the
  run itself adds.

``--shuffle`` numbers the agents in random order instead of lattice order:
the state of a grown colony, whose daughters are appended at the end.

Each (N, threads) point runs in its own process so peak memory is its own.

Usage::

    python benchmarks/bench_engine.py            # 1,000 / 5,000 / 50,000 cells, 1 and 2 threads
    python benchmarks/bench_engine.py --smoke    # tiny sizes, seconds (CI)
    python benchmarks/bench_engine.py --sizes 5000 --threads 2   # one point

Writes ``benchmarks/results/engine.json`` (``engine-smoke.json`` in smoke mode).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def dense_colony(n, seed=0, shuffle=False):
    import numpy as np
    from asefilm import BiofilmCalculator, Parameters, make_cells
    p = Parameters()
    rng = np.random.default_rng(seed)
    side = int(np.ceil(n ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = 2.0 * g + rng.uniform(-0.3, 0.3, (n, 3))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    L = rng.uniform(p.L0, p.Lmax, n)
    if shuffle:
        perm = rng.permutation(n)
        x, u, L = x[perm], u[perm], L[perm]
    atoms = make_cells(x, u, L, p, seed=seed)
    atoms.calc = BiofilmCalculator(p)
    return atoms


def measure(n, steps, repeats, shuffle=False):
    """One point, run in a child process; prints a JSON line."""
    from asefilm import OverdampedDynamics, _numba
    from asefilm.kernels.cellcell import cellcell_forces
    from asefilm.kernels.neighbors import build_half_list, chunk_bounds
    base = rss_mb()
    atoms = dense_colony(n, shuffle=shuffle)
    calc = atoms.calc
    p = calc.params
    x = atoms.positions.copy()
    u = atoms.arrays["director"].copy()
    h = 0.5 * atoms.arrays["length"]
    r = atoms.arrays["radius"].copy()
    # warm up (compilation) on the real arrays
    off, nbr = build_half_list(n, x, u, h, r, calc.skin)
    b = chunk_bounds(off, _numba.num_threads())
    args = (x, u, h, r, p.E0 * p.R**0.5, p.Ec * p.R**0.5, p.shell, p.closest_point_eps, off,
            nbr, b, False)
    cellcell_forces(n, *args)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        build_half_list(n, x, u, h, r, calc.skin)
        t.append(time.perf_counter() - t0)
    t_build = min(t)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = cellcell_forces(n, *args)
        t.append(time.perf_counter() - t0)
    t_kernel = min(t)
    contacts = int(res[-1])
    dyn = OverdampedDynamics(atoms, 1.0, seed=0, growth_speedup=1000)
    dyn.run(2)
    compiled = rss_mb()
    b0 = calc.stats["builds"]
    s0 = dyn.nsteps
    n0 = len(atoms)
    t0 = time.perf_counter()
    dyn.run(steps)
    t_steps = time.perf_counter() - t0
    nmean = 0.5 * (n0 + len(atoms))
    rebuilds = calc.stats["builds"] - b0
    out = {
        "cells": n, "threads": _numba.num_threads(), "pairs": int(off[-1]),
        "pairs_per_cell": off[-1] / n, "contacts_per_cell": 2 * contacts / n,
        "ns_per_pair": t_kernel / max(off[-1], 1) * 1e9,
        "kernel_ms": t_kernel * 1e3,
        "build_ms": t_build * 1e3, "build_over_kernel": t_build / t_kernel,
        "us_per_cell_step": t_steps / (dyn.nsteps - s0) / nmean * 1e6,
        "steps": dyn.nsteps - s0, "rebuilds": rebuilds,
        "steps_per_rebuild": (dyn.nsteps - s0) / max(rebuilds, 1),
        "divisions": len(atoms) - n0,
        "peak_rss_mb": rss_mb(), "rss_growth_mb": rss_mb() - base,
        "rss_data_mb": rss_mb() - compiled, "shuffled": bool(shuffle),
    }
    print("RESULT " + json.dumps(out), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes for CI")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    ap.add_argument("--threads", type=int, nargs="*", default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--shuffle", action="store_true",
                    help="agents numbered in random order (a grown colony)")
    a = ap.parse_args(argv)
    if a.child is not None:
        measure(a.child, a.steps, 3 if a.child >= 20000 else 7, a.shuffle)
        return 0
    sizes = a.sizes or ([300, 2500] if a.smoke else [1000, 5000, 50000])
    threads = a.threads or ([1, 2] if not a.smoke else [2])
    rows = []
    for n in sizes:
        steps = a.steps or (5 if a.smoke else max(20, min(400, 400000 // n)))
        for th in threads:
            env = dict(os.environ, NUMBA_NUM_THREADS=str(th))
            cmd = [sys.executable, __file__, "--child", str(n), "--steps", str(steps)]
            cp = subprocess.run(cmd + (["--shuffle"] if a.shuffle else []),
                                env=env, capture_output=True, text=True)
            line = [ln for ln in cp.stdout.splitlines() if ln.startswith("RESULT ")]
            if cp.returncode != 0 or not line:
                sys.stderr.write(cp.stdout + cp.stderr)
                raise SystemExit(f"benchmark point N={n}, threads={th} failed")
            rows.append(json.loads(line[0][7:]))
            r = rows[-1]
            print(f"N={r['cells']:>6} thr={r['threads']}  {r['ns_per_pair']:6.1f} ns/pair  "
                  f"{r['us_per_cell_step']:6.3f} us/cell/step  build {r['build_ms']:8.2f} ms "
                  f"({r['build_over_kernel']:.1f} kernels), every {r['steps_per_rebuild']:.1f} "
                  f"steps  pairs/cell {r['pairs_per_cell']:.1f}  peak {r['peak_rss_mb']:.0f} MB "
                  f"(+{r['rss_growth_mb']:.0f}, data +{r['rss_data_mb']:.0f})", flush=True)
    hdr = ("cells", "thr", "ns/pair", "us/cell/step", "build ms", "steps/rebuild", "pairs/cell",
           "contacts/cell", "peak MB", "+MB", "data +MB")
    print("\n| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        print(f"| {r['cells']} | {r['threads']} | {r['ns_per_pair']:.1f} | {r['us_per_cell_step']:.3f} "
              f"| {r['build_ms']:.2f} | {r['steps_per_rebuild']:.1f} | {r['pairs_per_cell']:.1f} | "
              f"{r['contacts_per_cell']:.1f} | {r['peak_rss_mb']:.0f} | {r['rss_growth_mb']:.0f} | "
              f"{r['rss_data_mb']:.0f} |")
    name = "engine-smoke" if a.smoke else "engine"
    out = HERE / "results" / (name + ("-shuffled" if a.shuffle else "") + ".json")
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "command": " ".join([sys.executable] + sys.argv)},
                              indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
