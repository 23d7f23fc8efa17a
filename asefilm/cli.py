"""The ``asefilm`` command: ``asefilm run`` (the main job) and ``asefilm analyze``."""
from __future__ import annotations

import argparse
import os
import sys
import time as _time

import numpy as np

#: settings of the default run (stated in README.md)
DEFAULT_CELLS = 300
DEFAULT_TIMESTEP = 30.0
DEFAULT_SPEEDUP = 1000.0
DEFAULT_INTERVAL = 400


def _int_at_least(minimum, what):
    """An argparse type: an integer >= ``minimum`` (``what`` names it)."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            v = minimum - 1
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return v
    return parse


_positive_int = _int_at_least(1, "positive")
_non_negative_int = _int_at_least(0, "non-negative")


def _positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text!r}")
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text!r}")
    return v


def _run_parser(sub):
    p = sub.add_parser(
        "run", help="grow a biofilm from one founder cell (the main job)",
        description="Grow a biofilm from one founder cell in a viscous medium (free growth: "
                    "cell-cell Hertz contacts, ambient drag, growth and division) and write its "
                    "trajectory. Prints a summary: cells, growth time, wall time, steps.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scene", choices=["free_growth"], default="free_growth",
                   help="scene to grow")
    p.add_argument("--cells", type=_positive_int, default=DEFAULT_CELLS,
                   help="stop when the biofilm has this many cells")
    p.add_argument("--max-time", type=_positive_float, default=None,
                   help="also stop at this growth time (s)")
    p.add_argument("--output", default="run.h5",
                   help="trajectory file: .h5/.h5md for H5MD, .xyz/.extxyz for the final "
                        "configuration as extended XYZ")
    p.add_argument("--interval", type=_positive_int, default=DEFAULT_INTERVAL,
                   help="steps between trajectory frames")
    p.add_argument("--seed", type=_non_negative_int, default=0,
                   help="seed of every random number (an integer >= 0)")
    p.add_argument("--timestep", type=_positive_float, default=DEFAULT_TIMESTEP,
                   help="largest step (s of growth time); the adaptive step follows the "
                        "stiffest contact below it")
    p.add_argument("--growth-speedup", type=float, default=DEFAULT_SPEEDUP,
                   help="c >= 1 (finite): growth is c times faster relative to mechanical relaxation "
                        "than in the paper (all drags x c); 1 is the paper's model")
    p.add_argument("--no-noise", action="store_true", help="switch the random force off")
    p.add_argument("--compression", choices=["none", "gzip", "lzf"], default="gzip",
                   help="H5MD dataset compression")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    return p


class Progress:
    """A one-line progress bar on stderr, redrawn at most every 0.25 s."""

    def __init__(self, target, stream=sys.stderr, enabled=True):
        self.target = target
        self.stream = stream
        self.enabled = enabled
        self.t0 = _time.perf_counter()
        self.last = 0.0

    def __call__(self, dyn, force=False):
        if not self.enabled:
            return
        now = _time.perf_counter()
        if not force and now - self.last < 0.25:
            return
        self.last = now
        n = len(dyn.atoms)
        frac = min(1.0, np.log(max(n, 1)) / np.log(max(self.target, 2)))
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        self.stream.write(f"\r[{bar}] {n:>6d}/{self.target} cells  t = {dyn.time / 3600:6.2f} h"
                          f"  step {dyn.nsteps:>7d}  {now - self.t0:6.1f} s")
        self.stream.flush()

    def close(self, dyn):
        if self.enabled:
            self(dyn, force=True)
            self.stream.write("\n")


def run(args) -> int:
    from . import OverdampedDynamics, scenes

    if not (np.isfinite(args.growth_speedup) and args.growth_speedup >= 1):
        print(f"asefilm run: error: --growth-speedup must be finite and >= 1, "
              f"got {args.growth_speedup}", file=sys.stderr)
        return 2
    out = args.output
    ext = os.path.splitext(out)[1].lower()
    if ext not in (".h5", ".h5md", ".hdf5", ".xyz", ".extxyz"):
        print(f"asefilm run: error: --output {out!r} must end in .h5, .h5md, .hdf5, .xyz or "
              f".extxyz", file=sys.stderr)
        return 2
    if os.path.exists(out) and not args.overwrite:
        print(f"asefilm run: error: {out!r} exists; pass --overwrite to replace it",
              file=sys.stderr)
        return 2
    d = os.path.dirname(os.path.abspath(out))
    os.makedirs(d, exist_ok=True)

    atoms = scenes.free_growth(seed=args.seed)
    dyn = OverdampedDynamics(atoms, args.timestep, seed=args.seed,
                             growth_speedup=args.growth_speedup, noise=not args.no_noise)
    writer = None
    if ext in (".h5", ".h5md", ".hdf5"):
        from .h5md import H5MDWriter
        writer = H5MDWriter(out, dyn, mode="w",
                            compression=None if args.compression == "none" else args.compression)
        dyn.attach(writer, interval=args.interval)
    bar = Progress(args.cells, enabled=not args.quiet)
    t0 = _time.perf_counter()
    try:
        reason = dyn.run_until(n_cells=args.cells, time=args.max_time, callback=bar)
    finally:
        bar.close(dyn)
        if writer is not None:
            writer()  # the final state
            writer.close()
    wall = _time.perf_counter() - t0
    if writer is None:
        from .extxyz import write_extxyz
        write_extxyz(out, atoms, stresses=dyn.get_stresses())
    calc = atoms.calc
    print(f"scene        {atoms.info.get('scene')}  (seed {args.seed})")
    print(f"cells        {len(atoms)}  ({dyn.ndivisions} divisions; stopped on {reason})")
    print(f"growth time  {dyn.time:.1f} s = {dyn.time / 3600:.2f} h "
          f"(doubling time {dyn.params.doubling_time / 60:.0f} min)")
    print(f"steps        {dyn.nsteps}  (mean step {dyn.time / max(dyn.nsteps, 1):.3g} s, "
          f"growth speed-up {dyn.growth_speedup:g})")
    print(f"wall time    {wall:.1f} s  ({wall / max(dyn.nsteps, 1) * 1e6:.0f} us per step; "
          f"{calc.stats['builds']} neighbour-list builds)")
    print(f"output       {out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="asefilm", description="Grow and analyse 3D bacterial biofilms cell by cell.")
    sub = parser.add_subparsers(dest="command", required=True)
    _run_parser(sub)
    sub.add_parser("analyze", help="figures and a summary from a trajectory "
                                   "(asefilm analyze RUN.h5 --output DIR; see --help)",
                   add_help=False)
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "analyze":
        from .analysis.cli import main as analyze_main
        return analyze_main(argv[1:])
    args = parser.parse_args(argv)
    if args.command == "run":
        return run(args)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
