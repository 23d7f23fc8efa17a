"""The implicit solve's preconditioner: spectrum and cost of its variants.

Grows a G-I biofilm (by default in a stiff gel, the scale benchmark's
settings) with :class:`asefilm.integrators.ImplicitDynamics`, then, on that
state, for each preconditioner of :data:`VARIANTS` (the contact block of
Gauss-Newton parts or of exact contact Hessians,
:attr:`ImplicitDynamics.CONTACT_HESSIAN`; a coarse correction of the gel
alone or holding the contacts' stiffness on the spheres they touch,
:attr:`ImplicitDynamics.COARSE_CONTACTS`):

* the extreme eigenvalues of the preconditioned Hessian ``M H`` of the
  step's objective ``Phi`` at its start, for several steps
  (:meth:`ImplicitDynamics.preconditioned_spectrum`: Ritz values of 60,
  ``--lanczos``, preconditioned conjugate-gradient iterations, ``H`` applied
  by central differences of the gradient); ``lambda_max/lambda_min`` sets
  the iterations of the solve, ``lambda_max >> 1`` a quasi-Newton step that
  overshoots (a line search of several evaluations), and ``lambda_min < 0``
  a step's objective that is not convex (``M`` is positive definite; the
  condition number is then printed as inf);
* the cost of growing on from it by ``--more`` cells with each variant
  (evaluations and wall time, one after the other on the same core).

    python benchmarks/bench_solver.py --cells 15 --gel-extent 36 --more 3
    python benchmarks/bench_solver.py --E-gel 300 --gel-extent 30 --cells 20 --more 8 \
        --out benchmarks/results/solver-300Pa.json
    python benchmarks/bench_solver.py --smoke

Writes benchmarks/results/solver.json (or solver-smoke.json, or ``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import pickle
import sys
import time


from asefilm import scenes
from asefilm.integrators import ImplicitDynamics

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
#: the preconditioners compared: the contact block (each contact's Gauss-Newton
#: part or its exact Hessian) and what the coarse correction knows of the
#: contacts (:attr:`ImplicitDynamics.COARSE_CONTACTS`)
VARIANTS = {
    "gauss-newton": dict(CONTACT_HESSIAN="gauss-newton", COARSE_CONTACTS="none"),
    "exact": dict(CONTACT_HESSIAN="exact", COARSE_CONTACTS="none"),
    "exact+coarse": dict(CONTACT_HESSIAN="exact", COARSE_CONTACTS="stiffness"),
}


def ritz_extremes(dyn, dt, nlan, variant):
    """(lambda_min, lambda_max) of the preconditioned Hessian at the start of a
    step of ``dt`` from the state of ``dyn`` (which is left unchanged), with
    the preconditioner of ``variant``
    (:meth:`ImplicitDynamics.preconditioned_spectrum`)."""
    with configured(variant):
        dyn._gelop = None
        return dyn.preconditioned_spectrum(dt, iterations=nlan)


class configured:
    """The class attributes of a variant of :data:`VARIANTS`, set for a ``with`` block."""

    def __init__(self, variant):
        self.settings = VARIANTS[variant]

    def __enter__(self):
        self.old = {k: getattr(ImplicitDynamics, k) for k in self.settings}
        for k, v in self.settings.items():
            setattr(ImplicitDynamics, k, v)

    def __exit__(self, *exc):
        for k, v in self.old.items():
            setattr(ImplicitDynamics, k, v)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=15, help="cells grown before the measurement")
    ap.add_argument("--more", type=int, default=3, help="cells grown on with each variant")
    ap.add_argument("--gel-extent", type=float, default=36.0)
    ap.add_argument("--E-gel", type=float, default=1e5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, nargs="+", default=[0.03, 1.0, 30.0],
                    help="steps (s) at which the spectrum is measured")
    ap.add_argument("--lanczos", type=int, default=60)
    ap.add_argument("--max-wall", type=float, default=1200.0,
                    help="limit of each growing-on run, s")
    ap.add_argument("--out", default=None, help="JSON output path")
    ap.add_argument("--smoke", action="store_true", help="3 cells in a 10 um gel, +1 (seconds)")
    a = ap.parse_args(argv)
    if a.smoke:
        a.cells, a.more, a.gel_extent, a.lanczos, a.dt = 3, 1, 10.0, 15, [1.0]
    atoms = scenes.embedded(seed=a.seed, gel_extent=a.gel_extent, E_gel=a.E_gel, far_field=0.05)
    dyn = ImplicitDynamics(atoms, 30.0, seed=a.seed, ftol=1.0, growth_speedup=1e3, maxiter=80)
    t = time.perf_counter()
    dyn.run_until(n_cells=a.cells)
    grow_s = time.perf_counter() - t
    print(f"G-I, E_gel = {a.E_gel:g} Pa, {a.gel_extent:g} um box, seed {a.seed}: "
          f"{dyn.n_cells} cells in {grow_s:.1f} s ({dyn.nevaluations} evaluations)")
    spectrum = []
    print(f"\n{'dt s':>7s} {'preconditioner':>14s} {'lambda_min':>11s} {'lambda_max':>11s} "
          f"{'max/min':>9s}")
    for dt in a.dt:
        for var in VARIANTS:
            lo, hi = ritz_extremes(dyn, dt, a.lanczos, var)
            spectrum.append(dict(dt_s=dt, preconditioner=var, **VARIANTS[var],
                                 lambda_min=lo, lambda_max=hi))
            cond = hi / lo if lo > 0 else float("inf")
            print(f"{dt:7.3g} {var:>14s} {lo:11.4g} {hi:11.4g} {cond:9.3g}")
    state = pickle.dumps(dyn)
    runs = []
    print(f"\n{'preconditioner':>14s} {'cells':>9s} {'evaluations':>12s} {'steps':>7s} "
          f"{'wall s':>8s} {'ms/eval':>8s}")
    for var in VARIANTS:
        d = pickle.loads(state)
        e0, s0, c0 = d.nevaluations, d.nsteps, d.n_cells
        t = time.perf_counter()

        def stop(dd):
            if time.perf_counter() - t > a.max_wall:
                raise TimeoutError

        status = "done"
        try:
            with configured(var):
                d.run_until(n_cells=c0 + a.more, callback=stop)
        except TimeoutError:
            status = f"stopped at --max-wall {a.max_wall:g} s"
        wall = time.perf_counter() - t
        ev = d.nevaluations - e0
        runs.append(dict(preconditioner=var, **VARIANTS[var], cells_from=c0, cells_to=d.n_cells,
                         evaluations=ev, steps=d.nsteps - s0, wall_s=wall, status=status))
        print(f"{var:>14s} {c0:4d}->{d.n_cells:<4d} {ev:12d} {d.nsteps - s0:7d} "
              f"{wall:8.1f} {1e3 * wall / max(ev, 1):8.2f}  {status}")
    out = pathlib.Path(a.out) if a.out else RESULTS / ("solver-smoke.json" if a.smoke
                                                       else "solver.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        gel_extent_um=a.gel_extent, E_gel_Pa=a.E_gel, seed=a.seed, cells=a.cells,
        threads=os.environ.get("NUMBA_NUM_THREADS", "all"), grow_s=grow_s,
        two_grid=ImplicitDynamics.TWO_GRID, coarse_contacts=ImplicitDynamics.COARSE_CONTACTS,
        block_angles=ImplicitDynamics.BLOCK_ANGLES,
        blas_threads=os.environ.get("OPENBLAS_NUM_THREADS", "default"), additive_weight=ImplicitDynamics.ADDITIVE_WEIGHT,
        spectrum=spectrum, runs=runs), indent=1))
    print(f"\nwritten {out}")


if __name__ == "__main__":
    main()
