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
glass's normal stiffness (``--glass adhered``, default) or free of it
(``--glass free``; the gel slides along the glass either way, see
:func:`asefilm.calibration.far_field_compliance`), at the modulus
``--E-gel``; its reference is the whole gel moving, its fit takes the rows
up to 3 a, and it prints the worst ``|error| (b/a)^3`` of the rows with
2 <= b/a <= 3, which :data:`asefilm.gel.GLASS_ERROR_TABLE` rounds up.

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
from asefilm.gel import (ELASTIC_BOUNDARY_ERROR, ActiveRegion, GelParameters,
                         confinement_error, glass_error_constant,
                         glass_fixed_factor)


def fixed_over_law(rows):
    """Per ``b/a`` of the fixed rows: the largest stiffness error over the
    loads (the compliance error ``e`` as a stiffness error ``1/(1 + e) - 1``)
    divided by the thick-shell law's at that ``b/a``
    (:func:`asefilm.gel.confinement_error`), which
    :data:`asefilm.gel.GLASS_ERROR_TABLE`'s ``F`` rounds up."""
    out = {}
    for r in rows:
        if r["boundary"] != "fixed" or r["b_over_a"] is None:
            continue
        ks = max((1 / (1 + r[f"error_{k}"]) - 1 for k in LOADS), key=abs)
        out[f"{r['b_over_a']:.1f}"] = ks / confinement_error(1.0, r["b_over_a"])
    return out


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
    ap.add_argument("--glass", choices=("adhered", "free"), default="adhered",
                    help="GII: the glass's normal response in the linear limit "
                         "(asefilm.calibration.far_field_compliance)")
    ap.add_argument("--E-gel", type=float, default=1e4, help="gel modulus (Pa)")
    ap.add_argument("--output", default=None)
    args = ap.parse_args(argv)
    if args.scene is None:
        if args.smoke:
            base = list(sys.argv[1:] if argv is None else argv)
            for scene in ("GI", "GII"):
                extra = ["--scene", scene]
                if args.output:  # one file per scene
                    p = pathlib.Path(args.output)
                    extra += ["--output", str(p.with_name(f"{p.stem}-{scene.lower()}{p.suffix}"))]
                main(base + extra)
            return
        args.scene = "GI"
    if args.smoke:
        args.radius, args.extent, args.ratios = 2.5, 20.0, "2,3"
    a = args.radius
    ratios = [float(v) for v in args.ratios.split(",")]
    gp = GelParameters(vacate_radius=a)
    gii = args.scene == "GII"
    if not gii:
        atoms = scenes.embedded(seed=0, gel_extent=args.extent, E_gel=args.E_gel, gel_params=gp)
    else:
        h = 0.5 * args.extent if args.height is None else args.height
        atoms = scenes.sandwiched(seed=0, gel_extent=(args.extent, args.extent, h),
                                  E_gel=args.E_gel, gel_params=gp)
    rows = []
    t0 = time.perf_counter()
    for q in ratios:
        for boundary in ("fixed", "elastic"):
            c, n = compliance(atoms, boundary, q * a, a, glass=args.glass)
            rows.append({"b_over_a": q, "boundary": boundary, "moving": n,
                         **{f"compliance_{k}": float(v) for k, v in zip(LOADS, c)}})
    if gii:
        # the reference of a slab: the whole gel moving (an elastic boundary
        # near the slab's top would stand for a half-space that is not there)
        c, n = compliance(atoms, "fixed", 1e3, a, glass=args.glass)
        whole = {"b_over_a": None, "boundary": "whole gel", "moving": n,
                 **{f"compliance_{k}": float(v) for k, v in zip(LOADS, c)}}
        rows.append(whole)
    ref = rows[-1]
    for r in rows:
        for k in LOADS:
            r[f"error_{k}"] = r[f"compliance_{k}"] / ref[f"compliance_{k}"] - 1.0
        r["lame_fixed_error"] = -confinement_error(1.0, r["b_over_a"]) / (
            1 + confinement_error(1.0, r["b_over_a"])) if r["boundary"] == "fixed" else None
    fit = {}
    el = [r for r in rows if r["boundary"] == "elastic"]
    if not gii:
        el = el[:-1]  # the last is the reference
    # the fit: the two largest b below the reference (G-II: at most 3 a, as
    # beyond, the rows show the reference box's own stiffness)
    efit = el if not gii else [r for r in el if r["b_over_a"] <= 3.0]
    if len(efit) >= 2:
        r1, r2 = efit[-2], efit[-1]
        for k in LOADS:
            # c(b) = c_inf (1 + C x), x = (a/b)^3, from the two largest b below the reference
            x1, x2 = r1["b_over_a"] ** -3, r2["b_over_a"] ** -3
            c1, c2 = r1[f"compliance_{k}"], r2[f"compliance_{k}"]
            fit[k] = (c1 - c2) / (c2 * x1 - c1 * x2)
    print(f"{'b/a':>5} {'boundary':>8} {'moving':>7} " + " ".join(f"{k:>13}" for k in LOADS)
          + f" {'Lame fixed':>11}")
    for r in rows:
        lf = "" if r["lame_fixed_error"] is None else f"{100 * r['lame_fixed_error']:10.1f}%"
        q = "  -  " if r["b_over_a"] is None else f"{r['b_over_a']:5.2f}"
        print(f"{q} {r['boundary']:>9} {r['moving']:7d} "
              + " ".join(f"{100 * r[f'error_{k}']:12.2f}%" for k in LOADS) + f" {lf:>11}")
    def worst_of(rs):  # the largest |error| (b/a)^3 over the rows and loads
        return max(abs(r[f"error_{k}"]) * r["b_over_a"] ** 3 for r in rs for k in LOADS) \
            if rs else None

    worst = worst_of(el)
    over_law = fixed_over_law(rows) if gii else None
    # the region's own ratio (a free bottom: 0)
    rho = (0.0 if args.glass == "free" else
           ActiveRegion(atoms, 0.5, centre=(0.0, 0.0, 0.0)).rho) if gii else None
    const = glass_error_constant(rho) if gii else ELASTIC_BOUNDARY_ERROR
    factor = glass_fixed_factor(rho) if gii else None
    worst_mid = worst_of([r for r in el if 2.0 <= r["b_over_a"] <= 3.0])
    print("fitted C of error = C (a/b)^3, elastic:", {k: round(v, 3) for k, v in fit.items()},
          f"; worst |error| (b/a)^3 of an elastic row: {worst if worst is None else round(worst, 3)}"
          f", of those with 2 <= b/a <= 3: "
          f"{worst_mid if worst_mid is None else round(worst_mid, 3)}"
          + (f" (rho = {rho:.4g}: glass_error_constant = {const:.3g})" if gii else
             f" (ELASTIC_BOUNDARY_ERROR = {const})"))
    if gii:
        print("fixed surface: largest stiffness error over the thick-shell law's, per b/a:",
              {k: round(v, 3) for k, v in over_law.items()},
              f"; largest {max(over_law.values()):.3g} (glass_fixed_factor = {factor:.3g})")
    opts = "" if not gii else (" --scene GII" + ("" if args.height is None else
                                                 f" --height {args.height:g}")
                               + ("" if args.glass == "adhered" else f" --glass {args.glass}"))
    opts += "" if args.E_gel == 1e4 else f" --E-gel {args.E_gel:g}"
    out = {"command": "python benchmarks/bench_far_field.py" + opts
           + (" --smoke" if args.smoke else ""), "scene": args.scene,
           "height_um": (0.5 * args.extent if args.height is None else args.height) if gii
           else None, "glass": args.glass if gii else None, "E_gel_Pa": args.E_gel,
           "reference": "the whole gel moving" if gii else "the elastic boundary at the largest b",
           "a_um": a, "extent_um": args.extent, "rows": rows, "fit_C": fit,
           "worst_error_times_ratio_cubed": worst,
           "worst_error_times_ratio_cubed_2_to_3": worst_mid, "rho": rho,
           ("glass_error_constant" if gii else "ELASTIC_BOUNDARY_ERROR"): const,
           **({"glass_fixed_factor": factor, "fixed_stiffness_error_over_law": over_law}
              if gii else {}),
           "wall_s": time.perf_counter() - t0}
    name = "far_field-gii" if gii else "far_field"
    path = pathlib.Path(args.output or pathlib.Path(__file__).parent / "results" / (
        name + ("-smoke.json" if args.smoke else ".json")))
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
