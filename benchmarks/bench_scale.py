"""Scale: wall time and peak memory to grow a G-I biofilm from one cell.

The issue's targets (2-core machine): 1,000 cells in under 15 minutes, 4,500
cells in under 2 hours, memory under 8 GB, at the default settings for gel
scenes (:class:`asefilm.integrators.ImplicitDynamics`, see README) in a
100 kPa gel.

    python benchmarks/bench_scale.py --cells 1000 --gel-extent 40
    python benchmarks/bench_scale.py --smoke

The gel region: ``--gel-extent`` (um, cube side).  Its error on the
confinement (:func:`asefilm.gel.confinement_error`, about ``2 (a/b)^3`` for
a biofilm of radius ``a`` in a box of half-side ``b``) is in the table, with
the final gyration radius.  ``--far-field`` (default 0.05) holds the gel
beyond the radius of that error bound out of the solve (:class:`asefilm.gel.ActiveRegion`;
``--far-field-boundary``: elastic springs in its place, the default, or held fixed).
A progress line is printed every
``--report`` cells; the run stops at ``--cells`` or after ``--max-wall``
seconds (then the row says so).  Writes benchmarks/results/scale.json (or
scale-smoke.json).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import sys
import time

import numpy as np

from asefilm import scenes
from asefilm.gel import confinement_error
from asefilm.integrators import ImplicitDynamics

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(cells, gel_extent, E_gel, timestep, ftol, speedup, seed, max_wall, report,
        far_field=None, boundary="elastic", maxiter=200, contact_hessian="exact"):
    t0 = time.perf_counter()
    atoms = scenes.embedded(seed=seed, gel_extent=gel_extent, E_gel=E_gel,
                            far_field=far_field or None, far_field_boundary=boundary)
    region = atoms.calc.active_region
    prep = time.perf_counter() - t0
    ngel = int(np.sum(atoms.arrays["species"] == 1))
    dyn = ImplicitDynamics(atoms, timestep, seed=seed, ftol=ftol, growth_speedup=speedup,
                           maxiter=maxiter)
    dyn.CONTACT_HESSIAN = contact_hessian
    log = []
    next_report = [report]

    def progress(d):
        if d.n_cells >= next_report[0]:
            wall = time.perf_counter() - t1
            active = int(np.sum(~d.atoms.arrays["anchored"][:ngel]))
            log.append(dict(cells=d.n_cells, wall_s=wall, time_h=d.time / 3600,
                            steps=d.nsteps, evaluations=d.nevaluations,
                            peak_rss_mb=peak_rss_mb(), active_gel=active))
            print(f"  {d.n_cells:6d} cells  {wall:8.1f} s  t = {d.time / 3600:6.2f} h  "
                  f"{d.nsteps:6d} steps  {d.nevaluations:8d} evaluations  "
                  f"{active:8d} moving gel  {peak_rss_mb():7.0f} MB", flush=True)
            while next_report[0] <= d.n_cells:
                next_report[0] += report
        if time.perf_counter() - t1 > max_wall:
            raise TimeoutError

    t1 = time.perf_counter()
    status = "done"
    try:
        dyn.run_until(n_cells=cells, callback=progress)
    except TimeoutError:
        status = f"stopped at --max-wall {max_wall:g} s"
    wall = time.perf_counter() - t1
    x = atoms.positions[atoms.arrays["species"] == 0]
    rg = float(np.sqrt(((x - x.mean(0)) ** 2).sum(1).mean())) if len(x) > 1 else 0.0
    a = rg * np.sqrt(5.0 / 3.0)  # radius of the uniform ball of that gyration radius
    b = 0.5 * gel_extent
    box_err = confinement_error(a, b) if a < b else float("inf")
    ff_err = region.error(atoms) if region is not None else 0.0
    return dict(cells_target=cells, cells=dyn.n_cells, status=status, gel_particles=ngel,
                gel_extent_um=gel_extent, E_gel_Pa=E_gel, timestep_s=timestep, ftol_pN=ftol,
                growth_speedup=speedup, maxiter=maxiter, seed=seed, prepare_s=prep,
                wall_s=wall,
                growth_time_h=dyn.time / 3600, steps=dyn.nsteps,
                evaluations=dyn.nevaluations, peak_rss_mb=peak_rss_mb(),
                gyration_radius_um=rg, boundary_error_estimate=box_err,
                far_field=far_field or 0.0, far_field_boundary=boundary,
                contact_hessian=contact_hessian, two_grid=dyn.TWO_GRID,
                coarse_contacts=dyn.COARSE_CONTACTS,
                additive_weight=dyn.ADDITIVE_WEIGHT,
                far_field_error=ff_err,
                closest_point_eps=atoms.calc.params.closest_point_eps,
                active_gel=int(np.sum(~atoms.arrays["anchored"][:ngel])),
                progress=log)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=1000)
    ap.add_argument("--gel-extent", type=float, default=40.0)
    ap.add_argument("--E-gel", type=float, default=1e5)
    ap.add_argument("--timestep", type=float, default=30.0)
    ap.add_argument("--ftol", type=float, default=1.0,
                    help="residual force of a solve, pN (README: as accurate as 1e-2 pN in "
                         "0.3-100 kPa gels with 36-46 %% fewer evaluations)")
    ap.add_argument("--growth-speedup", type=float, default=1e3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-wall", type=float, default=7200.0)
    ap.add_argument("--report", type=int, default=50, help="progress line every N cells")
    ap.add_argument("--far-field", type=float, default=0.05,
                    help="confinement-error bound of the frozen far field "
                         "(asefilm.gel.ActiveRegion); 0: all the gel moves")
    ap.add_argument("--maxiter", type=int, default=200,
                    help="L-BFGS iterations before a solve is retried at half the step "
                         "(the examples' setting)")
    ap.add_argument("--far-field-boundary", choices=("elastic", "fixed"), default="elastic",
                    help="surface of the moving gel (asefilm.gel.ActiveRegion)")
    ap.add_argument("--contact-hessian", choices=("exact", "gauss-newton"), default="exact",
                    help="contacts in the solve's preconditioner "
                         "(ImplicitDynamics.CONTACT_HESSIAN)")
    ap.add_argument("--smoke", action="store_true", help="2 cells in a 10 um gel (seconds)")
    a = ap.parse_args(argv)
    if a.smoke:
        a.cells, a.gel_extent, a.report, a.max_wall = 2, 10.0, 1, 120.0
    row = run(a.cells, a.gel_extent, a.E_gel, a.timestep, a.ftol, a.growth_speedup, a.seed,
              a.max_wall, a.report, a.far_field, a.far_field_boundary, a.maxiter,
              a.contact_hessian)
    print(f"\nG-I, E_gel = {row['E_gel_Pa']:g} Pa, {row['gel_particles']} gel particles "
          f"({row['gel_extent_um']:g} um box), implicit dt = {row['timestep_s']:g} s, "
          f"ftol = {row['ftol_pN']:g} pN, c = {row['growth_speedup']:g}, "
          f"far field {row['far_field']:g} {row['far_field_boundary']} "
          f"({row['active_gel']} moving at the end), "
          f"threads = {os.environ.get('NUMBA_NUM_THREADS', 'all')}")
    print(f"{'cells':>6s} {'wall s':>9s} {'growth h':>9s} {'steps':>7s} {'evals':>8s} "
          f"{'peak MB':>8s} {'Rg um':>6s} {'box err':>7s}  status")
    print(f"{row['cells']:6d} {row['wall_s']:9.1f} {row['growth_time_h']:9.2f} "
          f"{row['steps']:7d} {row['evaluations']:8d} {row['peak_rss_mb']:8.0f} "
          f"{row['gyration_radius_um']:6.2f} {100 * row['boundary_error_estimate']:6.1f}%  "
          f"{row['status']}")
    row["command"] = " ".join([os.path.basename(sys.executable)] + sys.argv)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / ("scale-smoke.json" if a.smoke else "scale.json")
    if not a.smoke and out.exists():
        old = json.loads(out.read_text())
        rows = [r for r in old.get("rows", []) if r.get("cells_target") != row["cells_target"]]
    else:
        rows = []
    rows.append(row)
    out.write_text(json.dumps({"rows": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
