"""Shared driver of the example scripts: grow a scene, write H5MD, print a summary."""
import argparse
import os
import signal
import time

import numpy as np

from asefilm import H5MDWriter, OverdampedDynamics, write_extxyz
from asefilm.integrators import ImplicitDynamics


def moduli(text):
    """``--moduli 300,3e4``: gel Young's moduli (Pa), each in the calibrated
    range 0.1-100 kPa."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--moduli must be comma-separated numbers in Pa, got {text!r}") from None
    bad = [v for v in values if not 100.0 <= v <= 1e5]
    # distinct as the output files name them (f"{E:g}Pa")
    if not values or bad or len({f"{v:g}" for v in values}) != len(values):
        raise argparse.ArgumentTypeError(
            f"--moduli must be distinct gel moduli in [100, 1e5] Pa, got {text!r}")
    return values


def report_every(text):
    """``--report N``: a progress line every N cells, N >= 0 (0: none)."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(
            f"--report must be a number of cells >= 0 (0: no progress lines), got {text!r}")
    return n


def wall_seconds(text):
    """``--max-wall S``: a wall-clock limit in seconds, > 0."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(
            f"--max-wall must be a positive number of seconds, got {text!r}")
    return v


def parser(description, cells=60, gel_extent=16.0, speedup=1e3, with_moduli=True):
    ap = argparse.ArgumentParser(description=description,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--cells", type=int, default=cells, help="stop at this many cells")
    if with_moduli:
        ap.add_argument("--moduli", type=moduli, default=[300.0, 3.0e4],
                        help="gel Young's moduli (Pa, comma-separated), one run each")
    ap.add_argument("--gel-extent", type=float, default=gel_extent,
                    help="side of the gel box (um); see asefilm.scenes for its error")
    ap.add_argument("--growth-speedup", type=float, default=speedup,
                    help="c: ambient drag factor (time compression)")
    ap.add_argument("--scheme", choices=("auto", "implicit", "adaptive"), default="auto",
                    help="implicit: backward Euler (ImplicitDynamics), the fast choice in a "
                         "gel; adaptive: the explicit default of OverdampedDynamics; auto: "
                         "implicit (gel scenes)")
    ap.add_argument("--timestep", type=float, default=30.0,
                    help="step (implicit) or largest step (adaptive), s")
    ap.add_argument("--ftol", type=float, default=1.0,
                    help="residual force of an implicit solve (pN; README: as accurate as "
                         "1e-2 pN in 0.3-100 kPa gels with 36-46 %% fewer evaluations)")
    ap.add_argument("--maxiter", type=int, default=200,
                    help="implicit: L-BFGS iterations before a solve is retried at half the "
                         "step (README 'Not done yet': 5-18 %% fewer evaluations than 80 "
                         "from 20-25-cell states, the same on small boxes)")
    ap.add_argument("--far-field", type=float, default=0.05,
                    help="gel scenes: confinement-error bound of the far field "
                         "(asefilm.gel.ActiveRegion; the gel beyond its radius is not "
                         "evaluated, springs stand in for it; a G-II slab thinner than "
                         "twice that radius moves whole); 0: all the gel moves")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", type=report_every, default=20,
                    help="print a progress line every this many cells (0: none)")
    ap.add_argument("--interval", type=int, default=None,
                    help="steps between frames (default: 10 implicit, 400 adaptive)")
    ap.add_argument("--max-wall", type=wall_seconds, default=None,
                    help="stop each run after this many seconds of wall time and save it "
                         "as usual (trajectory, final state, summary); Ctrl-C does the same "
                         "at the end of the current step (twice: abort)")
    ap.add_argument("--outdir", default="runs", help="where trajectories go")
    return ap


def grow(atoms, name, args, callbacks=()):
    """Grow ``atoms`` to ``args.cells`` cells; H5MD trajectory and final extended XYZ.
    ``callbacks`` are step callbacks ``fn(dyn, t, dt)`` (e.g. a compression)."""
    os.makedirs(args.outdir, exist_ok=True)
    path = os.path.join(args.outdir, name + ".h5")
    scheme = args.scheme
    if scheme == "auto":
        scheme = "implicit"
    if scheme == "implicit":
        dyn = ImplicitDynamics(atoms, args.timestep, seed=args.seed, ftol=args.ftol,
                               maxiter=args.maxiter, growth_speedup=args.growth_speedup)
    else:
        dyn = OverdampedDynamics(atoms, args.timestep, seed=args.seed,
                                 growth_speedup=args.growth_speedup)
    dyn.callbacks.extend(callbacks)
    t0 = time.perf_counter()
    next_report = [args.report]

    max_wall = getattr(args, "max_wall", None)
    stop = []  # why the run was stopped early: "wall-time limit", "interrupted"

    def progress(d):
        if args.report and d.n_cells >= next_report[0]:
            evals = f"  {d.nevaluations} evaluations" if hasattr(d, "nevaluations") else ""
            print(f"  {name}: {d.n_cells} cells  t = {d.time / 3600:.2f} h  {d.nsteps} steps"
                  f"{evals}  wall {time.perf_counter() - t0:.0f} s", flush=True)
            while next_report[0] <= d.n_cells:
                next_report[0] += args.report
        if max_wall is not None and time.perf_counter() - t0 > max_wall:
            stop.append(f"wall-time limit of {max_wall:g} s")
        return bool(stop)  # True ends run_until after this step

    def interrupt(signum, frame):
        if stop:  # the second Ctrl-C aborts
            raise KeyboardInterrupt
        stop.append("interrupted")
        print(f"  {name}: interrupted; stopping after this step and saving "
              "(Ctrl-C again to abort)", flush=True)

    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        with H5MDWriter(path, dyn, mode="w", compression="gzip") as writer:
            interval = args.interval or (10 if scheme == "implicit" else 400)
            dyn.attach(writer, interval=interval)
            reason = dyn.run_until(n_cells=args.cells, callback=progress)
            writer()
    finally:
        signal.signal(signal.SIGINT, previous)
    if reason == "callback":
        reason = f"stopped early: {stop[0]}"
    wall = time.perf_counter() - t0
    cells = atoms.arrays["species"] == 0
    S = dyn.get_stresses()[cells]
    p = -np.trace(S, axis1=1, axis2=2) / 3
    x = atoms.positions[cells]
    write_extxyz(os.path.join(args.outdir, name + "-final.xyz"), atoms[cells],
                 stresses=S)
    g = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov((x - x.mean(0)).T)), 0.0)) \
        if len(x) > 1 else np.zeros(3)
    evals = f" ({dyn.nevaluations} force evaluations)" if hasattr(dyn, "nevaluations") else ""
    print(f"{name:28s} {dyn.n_cells:5d} cells  t = {dyn.time / 3600:5.2f} h  {dyn.nsteps:7d} steps"
          f"{evals}"
          f"  wall {wall:7.1f} s  mean p = {p.mean():8.2f} Pa  gyration radii "
          f"{g[2]:.2f} {g[1]:.2f} {g[0]:.2f} um  ({reason}) -> {path}")
    return dyn
