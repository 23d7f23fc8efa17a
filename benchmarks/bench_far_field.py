"""The far-field boundary: error of a gel cut at ``b`` around a loaded cavity.

A ball of radius ``a`` is vacated in a cube of gel and the spheres lining it
are loaded (unit radial forces: isotropic; ``P2(cos theta)`` radial forces:
axisymmetric; ``sin^2 theta sin 2 phi`` radial forces: shear).  The gel
farther than ``b`` from the centre is held fixed (``boundary="fixed"``) or
replaced by the springs of :class:`asefilm.gel.ElasticBoundary`
(``"elastic"``), exactly as :class:`asefilm.gel.ActiveRegion` does in a run,
and the linear response at rest gives the compliance ``f.u`` of each load
(:func:`asefilm.calibration.far_field_compliance`).  The reference is the elastic boundary at the largest ``b``;
the error of each row is its compliance over the reference, minus one, and
the fitted constant ``C`` of ``error = C (a/b)^3`` from the two largest
``b`` below the reference is what :data:`asefilm.gel.ELASTIC_BOUNDARY_ERROR`
rounds up.

``--scene GII`` does the same for a half ball vacated on the glass of a
G-II scene (:func:`asefilm.scenes.sandwiched`) under a gel slab (``--height``,
default half the cube's side), the bottom layer of the gel held by the
glass's normal stiffness (the gel slides along the glass; see
:func:`asefilm.calibration.far_field_compliance`).

Run ``python benchmarks/bench_far_field.py`` (a = 3.5 um in a 44 um cube,
b/a = 1.5 .. 5, about 5 minutes), ``--scene GII`` (about 2 minutes) or
``--smoke`` (a 20 um cube, both scenes, seconds).  Writes
``benchmarks/results/far_field.json`` (``far_field-gii.json``; smoke:
``...-smoke.json``) and prints a table.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from asefilm import scenes
from asefilm.calibration import FAR_FIELD_LOADS as LOADS
from asefilm.calibration import far_field_compliance as compliance
from asefilm.gel import ELASTIC_BOUNDARY_ERROR, GelParameters, confinement_error

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--radius", type=float, default=3.5, help="cavity radius a (um)")
    ap.add_argument("--extent", type=float, default=44.0, help="gel cube side (um)")
    ap.add_argument("--ratios", default="1.5,2,2.5,3,4,5", help="b/a, the last the reference")
    ap.add_argument("--scene", choices=("GI", "GII"), default=None,
                    help="GI (default): a ball in a cube of gel; GII: a half ball on the glass "
                         "under a gel slab of half the cube's height (--smoke without "
                         "--scene runs both)")
    ap.add_argument("--height", type=float, default=None,
                    help="GII: gel height above the glass (um; default half the cube side)")
    ap.add_argument("--output", default=None)
    args = ap.parse_args(argv)
    if args.scene is None:
        if args.smoke:
            for scene in ("GI", "GII"):
                main(list(sys.argv[1:] if argv is None else argv) + ["--scene", scene])
            return
        args.scene = "GI"
    if args.smoke:
        args.radius, args.extent, args.ratios = 2.5, 20.0, "2,3"
    a = args.radius
    ratios = [float(v) for v in args.ratios.split(",")]
    gp = GelParameters(vacate_radius=a)
    if args.scene == "GI":
        atoms = scenes.embedded(seed=0, gel_extent=args.extent, E_gel=1e4, gel_params=gp)
    else:
        h = 0.5 * args.extent if args.height is None else args.height
        atoms = scenes.sandwiched(seed=0, gel_extent=(args.extent, args.extent, h),
                                  E_gel=1e4, gel_params=gp)
    rows = []
    t0 = time.perf_counter()
    for q in ratios:
        for boundary in ("fixed", "elastic"):
            c, n = compliance(atoms, boundary, q * a, a)
            rows.append({"b_over_a": q, "boundary": boundary, "moving": n,
                         **{f"compliance_{k}": float(v) for k, v in zip(LOADS, c)}})
    ref = rows[-1]
    for r in rows:
        for k in LOADS:
            r[f"error_{k}"] = r[f"compliance_{k}"] / ref[f"compliance_{k}"] - 1.0
        r["lame_fixed_error"] = -confinement_error(1.0, r["b_over_a"]) / (
            1 + confinement_error(1.0, r["b_over_a"])) if r["boundary"] == "fixed" else None
    fit = {}
    el = [r for r in rows if r["boundary"] == "elastic"][:-1]
    if len(el) >= 2:
        r1, r2 = el[-2], el[-1]
        for k in LOADS:
            # c(b) = c_inf (1 + C x), x = (a/b)^3, from the two largest b below the reference
            x1, x2 = r1["b_over_a"] ** -3, r2["b_over_a"] ** -3
            c1, c2 = r1[f"compliance_{k}"], r2[f"compliance_{k}"]
            fit[k] = (c1 - c2) / (c2 * x1 - c1 * x2)
    print(f"{'b/a':>5} {'boundary':>8} {'moving':>7} " + " ".join(f"{k:>13}" for k in LOADS)
          + f" {'Lame fixed':>11}")
    for r in rows:
        lf = "" if r["lame_fixed_error"] is None else f"{100 * r['lame_fixed_error']:10.1f}%"
        print(f"{r['b_over_a']:5.2f} {r['boundary']:>8} {r['moving']:7d} "
              + " ".join(f"{100 * r[f'error_{k}']:12.2f}%" for k in LOADS) + f" {lf:>11}")
    print("fitted C of error = C (a/b)^3, elastic:", {k: round(v, 3) for k, v in fit.items()},
          f"(ELASTIC_BOUNDARY_ERROR = {ELASTIC_BOUNDARY_ERROR})")
    gii = args.scene == "GII"
    out = {"command": "python benchmarks/bench_far_field.py" + (" --scene GII" if gii else "")
           + ("" if args.height is None else f" --height {args.height:g}")
           + (" --smoke" if args.smoke else ""), "scene": args.scene,
           "height_um": (0.5 * args.extent if args.height is None else args.height) if gii
           else None,
           "a_um": a, "extent_um": args.extent, "rows": rows, "fit_C": fit,
           "ELASTIC_BOUNDARY_ERROR": ELASTIC_BOUNDARY_ERROR,
           "wall_s": time.perf_counter() - t0}
    path = pathlib.Path(args.output or pathlib.Path(__file__).parent / "results" / (
        ("far_field-gii" if gii else "far_field") + ("-smoke.json" if args.smoke else ".json")))
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
