"""``asefilm analyze RUN.h5 --output DIR``: the standard figures and a summary.

Also runnable as ``python -m asefilm.analysis.cli RUN.h5 --output DIR``.
"""
import argparse
import os
import sys

import numpy as np

PROG = "asefilm analyze"


def build_parser():
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Analyse an asefilm H5MD trajectory: nematic and bipolar order, "
                    "stress state, density, rotation speed and shape; write PNG figures "
                    "(r-z maps of the last analysed frame, kymographs, time series) and "
                    "summary.txt to the output folder.")
    p.add_argument("trajectory", metavar="RUN.h5", help="asefilm H5MD trajectory")
    p.add_argument("--output", "-o", required=True, metavar="DIR",
                   help="folder for the figures and summary.txt (created if missing)")
    p.add_argument("--step", type=int, default=1, metavar="N",
                   help="analyse every N-th frame (default 1)")
    p.add_argument("--substrate", action="store_true",
                   help="G-II scene: substrate at z = 0 (mirror plane for the interface, "
                        "contact angle, z measured from the substrate)")
    p.add_argument("--min-count", type=int, default=3, metavar="N",
                   help="order-parameter maps (S, order of n1) leave bins with fewer than "
                        "N cells blank: one cell's order is 1 by definition (default 3)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="worker processes (MDAnalysis multiprocessing backend; default 1)")
    return p


def _run(analysis, args):
    if args.workers > 1:
        return analysis.run(step=args.step, backend="multiprocessing", n_workers=args.workers)
    return analysis.run(step=args.step)


def _last(a):
    a = np.asarray(a)
    return a[-1] if len(a) else np.nan


def main(argv=None):
    """Entry point; returns the exit status (0 on success)."""
    args = build_parser().parse_args(argv)
    if args.step < 1:
        print(f"{PROG}: error: --step={args.step} must be >= 1", file=sys.stderr)
        return 2
    if args.min_count < 1:
        print(f"{PROG}: error: --min-count={args.min_count} must be >= 1", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"{PROG}: error: --workers={args.workers} must be >= 1", file=sys.stderr)
        return 2
    from . import figures
    from .base import CylindricalBins
    from .bipolar import BipolarOrder
    from .density import Density, RotationSpeed
    from .kymograph import Kymograph
    from .morphology import Morphology
    from .nematic import NematicOrder
    from .stress import StressState
    from .trajectory import open_trajectory

    try:
        u = open_trajectory(args.trajectory)
    except (FileNotFoundError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    os.makedirs(args.output, exist_ok=True)
    out = lambda name: os.path.join(args.output, name)  # noqa: E731
    written = []
    bins = CylindricalBins(centre="centroid_xy" if args.substrate else "centroid")
    data = u.trajectory.ts.data
    lines = [f"trajectory: {os.path.abspath(args.trajectory)}",
             f"frames: {u.trajectory.n_frames} (analysed every {args.step})",
             f"slots: {u.atoms.n_atoms}"]

    nem = _run(NematicOrder(u, bins=bins), args).results
    time = nem.time
    lines.append(f"time: {time[0]:.6g} .. {time[-1]:.6g} s")
    lines.append(f"cells (last frame): {int(_last(nem.n_cells))}")
    lines.append(f"nematic S (last frame): {_last(nem.S):.4f}")
    bip = _run(BipolarOrder(u, substrate=args.substrate), args).results
    lines.append(f"bipolar S_b (squared form, last frame): {_last(bip.S_b_squared):.4f}")
    lines.append(f"bipolar S_b (abs form as printed, last frame): {_last(bip.S_b_abs):.4f}")
    written.append(figures.save(figures.time_series(
        time, {"S": nem.S, "S_b": bip.S_b}, ylabel="order parameter"), out("order.png")))
    written.append(figures.save(figures.time_series(time, {"N": nem.n_cells}, ylabel="cells",
                                                    logy=True), out("n_cells.png")))
    written.append(figures.save(figures.rz_map(
        nem.r_edges, nem.z_edges, nem.binned.S[-1], nem.binned.director[-1], label="S",
        vmin=0, vmax=1, title="nematic order", count=nem.binned.count[-1],
        min_count=args.min_count), out("map_S.png")))

    if "stress" in data:
        st = _run(StressState(u, bins=bins), args).results
        lines.append(f"mean pressure (last frame): {_last(st.mean_pressure):.6g} Pa")
        lines.append(f"mean tau_eq (last frame): {_last(st.mean_tau_eq):.6g} Pa")
        lines.append(f"mean alpha (last frame): {_last(st.mean_alpha):.4f}")
        written.append(figures.save(figures.time_series(
            time, {"p": st.mean_pressure, "tau_eq": st.mean_tau_eq}, ylabel="stress (Pa)"),
            out("stress.png")))
        for q, label in (("pressure", "p (Pa)"), ("tau_eq", "tau_eq (Pa)"), ("alpha", "alpha"),
                         ("alpha_sigma", "alpha_sigma")):
            written.append(figures.save(figures.rz_map(
                st.r_edges, st.z_edges, st.binned[q][-1], label=label), out(f"map_{q}.png")))
        written.append(figures.save(figures.rz_map(
            st.r_edges, st.z_edges, st.binned.n1_order[-1], st.binned.n1_director[-1],
            label="order of n1", vmin=0, vmax=1, title="first principal direction",
            count=st.binned.count[-1], min_count=args.min_count),
            out("map_n1.png")))
        for q, label in (("pressure", "p (Pa)"), ("tau_eq", "tau_eq (Pa)"), ("alpha", "alpha")):
            k = _run(Kymograph(u, quantity=q, substrate=args.substrate), args).results
            written.append(figures.save(figures.kymograph(k.time, k.r_edges, k.kymograph,
                                                          label=label), out(f"kymo_{q}.png")))
    else:
        lines.append("stress: not in the file (no stress figures)")
    if "length" in data and "radius" in data:
        den = _run(Density(u, bins=bins), args).results
        written.append(figures.save(figures.rz_map(
            den.r_edges, den.z_edges, den.binned.volume_fraction[-1], label="volume fraction"),
            out("map_density.png")))
        k = _run(Kymograph(u, quantity="volume_fraction", substrate=args.substrate), args)
        written.append(figures.save(figures.kymograph(
            k.results.time, k.results.r_edges, k.results.kymograph, label="volume fraction"),
            out("kymo_density.png")))
    if "angular_velocity" in data:
        rot = _run(RotationSpeed(u, bins=bins), args).results
        lines.append(f"mean rotation speed (last frame): {_last(rot.mean_rotation_speed):.6g} 1/s")
        written.append(figures.save(figures.rz_map(
            rot.r_edges, rot.z_edges, rot.binned.rotation_speed[-1],
            label="rotation speed (1/s)"), out("map_rotation.png")))
    mor = _run(Morphology(u, substrate=args.substrate), args).results
    lines.append(f"aspect ratio (last frame): {_last(mor.aspect_ratio):.4f}")
    lines.append("semi-axes (last frame): " + ", ".join(f"{v:.4g}" for v in mor.semi_axes[-1])
                 + " um")
    if args.substrate:
        lines.append(f"contact angle (last frame): {_last(mor.contact_angle):.2f} deg")
    written.append(figures.save(figures.time_series(time, {"a/c": mor.aspect_ratio},
                                                    ylabel="aspect ratio"),
                                out("aspect_ratio.png")))
    lines.append("figures: " + ", ".join(os.path.basename(w) for w in written))
    with open(out("summary.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
