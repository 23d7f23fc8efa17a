"""The implicit solve's preconditioner: spectrum and cost, Gauss-Newton against exact contact Hessians.

Grows a G-I biofilm in a stiff gel with :class:`asefilm.integrators.ImplicitDynamics`
(the scale benchmark's settings), then, on that state:

* the extreme eigenvalues of the preconditioned Hessian ``M H`` of the
  step's objective ``Phi`` at its start, for each contact block
  (:attr:`ImplicitDynamics.CONTACT_HESSIAN`) and step: Ritz values of 60
  (``--lanczos``) preconditioned conjugate-gradient iterations on ``H x = b``
  (random ``b``), ``H`` applied by central differences of the gradient (two
  evaluations each); the condition number ``lambda_max/lambda_min`` sets the
  iterations of the solve, ``lambda_max >> 1`` a quasi-Newton step that
  overshoots (a line search of several evaluations), and ``lambda_min < 0``
  a step's objective that is not convex (``M`` is positive definite; the
  condition number is then printed as inf);
* the cost of growing on from it by ``--more`` cells with each block
  (evaluations and wall time, one after the other on the same core).

    python benchmarks/bench_solver.py --cells 15 --gel-extent 36 --more 3
    python benchmarks/bench_solver.py --smoke

Writes benchmarks/results/solver.json (or solver-smoke.json).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import pickle
import sys
import time

import numpy as np

from asefilm import scenes
from asefilm.integrators import ImplicitDynamics

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
BLOCKS = ("gauss-newton", "exact")


def ritz_extremes(dyn, dt, nlan, block):
    """(lambda_min, lambda_max) of the preconditioned Hessian at the start of a
    step of ``dt`` from the state of ``dyn`` (which is left unchanged)."""
    saved = dyn._save()
    old = ImplicitDynamics.CONTACT_HESSIAN
    ImplicitDynamics.CONTACT_HESSIAN = block
    try:
        if dyn.growth is not None:
            dyn.growth(dyn.atoms, dyn.time, dt)
        xf, xm = dyn._noise()
        x0 = dyn.atoms.positions.copy()
        u0 = dyn.atoms.arrays["director"].copy()
        E0 = dyn._energy()
        sysd = dyn._system(dt, xf, xm)
        s = np.sqrt(sysd["diag"] / dt + dyn._stiffness_diagonal(sysd))
        precond = dyn._contact_preconditioner(sysd, s, dt)

        def grad(y):
            return dyn._objective(y / s, sysd, x0, u0, E0)[1] / s

        n = len(s)
        h = 1e-7

        def Hv(v):
            nv = np.linalg.norm(v)
            return (grad((h / nv) * v) - grad(-(h / nv) * v)) * (nv / (2 * h))

        def prec(r):
            z = r.copy()
            if precond is not None:
                precond(z)
            return z

        b = np.random.default_rng(0).standard_normal(n)
        r = b.copy()
        z = prec(r)
        p = z.copy()
        rz = r @ z
        al, be = [], []
        for _ in range(nlan):
            Ap = Hv(p)
            pAp = p @ Ap
            if abs(pAp) < 1e-300 or rz == 0.0:  # breakdown: the Krylov space is exhausted
                break
            a = rz / pAp
            r -= a * Ap
            z = prec(r)
            rz1 = r @ z
            al.append(a)
            be.append(rz1 / rz)
            rz = rz1
            p = z + be[-1] * p
        nk = len(al)
        if not nk:
            return math.nan, math.nan
        T = np.zeros((nk, nk))
        for k in range(nk):
            T[k, k] = 1.0 / al[k] + (be[k - 1] / al[k - 1] if k else 0.0)
            if k + 1 < nk:
                T[k, k + 1] = T[k + 1, k] = math.sqrt(max(be[k], 0.0)) / al[k]
        w = np.linalg.eigvalsh(T)
        return float(w[0]), float(w[-1])
    finally:
        ImplicitDynamics.CONTACT_HESSIAN = old
        dyn._restore(saved)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=15, help="cells grown before the measurement")
    ap.add_argument("--more", type=int, default=3, help="cells grown on with each block")
    ap.add_argument("--gel-extent", type=float, default=36.0)
    ap.add_argument("--E-gel", type=float, default=1e5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, nargs="+", default=[0.03, 1.0, 30.0],
                    help="steps (s) at which the spectrum is measured")
    ap.add_argument("--lanczos", type=int, default=60)
    ap.add_argument("--max-wall", type=float, default=1200.0,
                    help="limit of each growing-on run, s")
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
    print(f"\n{'dt s':>7s} {'contact block':>13s} {'lambda_min':>11s} {'lambda_max':>11s} "
          f"{'max/min':>9s}")
    for dt in a.dt:
        for block in BLOCKS:
            lo, hi = ritz_extremes(dyn, dt, a.lanczos, block)
            spectrum.append(dict(dt_s=dt, contact_hessian=block, lambda_min=lo, lambda_max=hi))
            cond = hi / lo if lo > 0 else float("inf")
            print(f"{dt:7.3g} {block:>13s} {lo:11.4g} {hi:11.4g} {cond:9.3g}")
    dyn._gelop = None  # holds factorisations, which do not pickle
    state = pickle.dumps(dyn)
    runs = []
    previous = ImplicitDynamics.CONTACT_HESSIAN
    print(f"\n{'contact block':>13s} {'cells':>9s} {'evaluations':>12s} {'steps':>7s} "
          f"{'wall s':>8s} {'ms/eval':>8s}")
    for block in BLOCKS:
        ImplicitDynamics.CONTACT_HESSIAN = block
        d = pickle.loads(state)
        e0, s0, c0 = d.nevaluations, d.nsteps, d.n_cells
        t = time.perf_counter()

        def stop(dd):
            if time.perf_counter() - t > a.max_wall:
                raise TimeoutError

        status = "done"
        try:
            d.run_until(n_cells=c0 + a.more, callback=stop)
        except TimeoutError:
            status = f"stopped at --max-wall {a.max_wall:g} s"
        wall = time.perf_counter() - t
        ev = d.nevaluations - e0
        runs.append(dict(contact_hessian=block, cells_from=c0, cells_to=d.n_cells,
                         evaluations=ev, steps=d.nsteps - s0, wall_s=wall, status=status))
        print(f"{block:>13s} {c0:4d}->{d.n_cells:<4d} {ev:12d} {d.nsteps - s0:7d} "
              f"{wall:8.1f} {1e3 * wall / max(ev, 1):8.2f}  {status}")
    ImplicitDynamics.CONTACT_HESSIAN = previous
    out = RESULTS / ("solver-smoke.json" if a.smoke else "solver.json")
    RESULTS.mkdir(exist_ok=True)
    out.write_text(json.dumps(dict(
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        gel_extent_um=a.gel_extent, E_gel_Pa=a.E_gel, seed=a.seed, cells=a.cells,
        threads=os.environ.get("NUMBA_NUM_THREADS", "all"), grow_s=grow_s,
        two_grid=ImplicitDynamics.TWO_GRID, additive_weight=ImplicitDynamics.ADDITIVE_WEIGHT,
        spectrum=spectrum, runs=runs), indent=1))
    print(f"\nwritten {out}")


if __name__ == "__main__":
    main()
