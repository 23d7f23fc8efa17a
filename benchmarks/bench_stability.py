"""Stability benchmark: growth runs at the paper's extreme moduli and a long run.

Cases (the default integrator, ``OverdampedDynamics`` with the adaptive
explicit step, ``timestep`` 30 s, ``growth_speedup`` 1000, as ``asefilm run``):

* ``free``: free growth from one founder to ``--cells`` cells for cell
  moduli over the paper's range (E0 100 .. 5000 Pa, Ec 3e4 and 5e4 Pa);
* ``G-I``: a founder embedded in a gel block of side ``--gel-extent`` um,
  grown to ``--gel-cells`` cells (or ``--gel-steps`` steps), gel moduli
  E_gel 100 Pa .. 100 kPa, with the extreme cell moduli at the extreme gels;
* ``long``: free growth at the paper's moduli to ``--long-cells`` cells.

For each case it reports the wall time, the number of steps, the smallest and
the mean step, the largest overlap of two cells relative to the shell
``R - Rc`` (above 1: the contact is in the core law) and to the hard core
``2 (R - Rc)`` (1: the cores touch), the largest cell-gel overlap relative to
the shell, the largest ``|energy|`` of a cell (pN um), the largest cell
pressure ``-tr(sigma)/3`` (Pa, total stress of the dynamics, so in free growth
it scales with the speed-up), the number of non-finite values seen, the cells
lost or gained against a replay of the growth law (ids and lengths), and the
message of a run that stopped with ``SimulationUnstable``.  Overlaps and
non-finite values are checked every ``--check-every`` steps (from neighbour
lists built for the check; a step moves no point more than 0.075 um and
growth changes an overlap by ~1e-3 um per step, so a sparse check misses
little), energies and stresses every ``--every`` steps and at the end.
The wall time is that of the dynamics alone: the checks' time is reported
apart (on a sampling step the check computes the forces that the next step
then takes from the calculator's cache, so the dynamics' time is
underestimated by up to ``1/every`` of its force evaluations).

Usage::

    python benchmarks/bench_stability.py              # 100 cells, G-I to 8 cells, 300 cells
    python benchmarks/bench_stability.py --smoke      # tiny sizes, seconds (CI)
    python benchmarks/bench_stability.py --cells 50 --gel-cells 2 --long-cells 200

Writes ``benchmarks/results/stability.json`` (``stability-smoke.json`` in smoke mode).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent

FREE_MODULI = [(100.0, 3e4), (300.0, 3e4), (1000.0, 3e4), (5000.0, 3e4), (100.0, 5e4),
               (5000.0, 5e4)]
#: (E_gel, E0, Ec)
GEL_MODULI = [(100.0, 300.0, 3e4), (1e3, 300.0, 3e4), (1e4, 300.0, 3e4), (1e5, 300.0, 3e4),
              (100.0, 100.0, 3e4), (1e5, 5000.0, 5e4)]


class Monitor:
    """Overlaps every ``check_every`` steps, energies and stresses every
    ``every`` steps (a multiple of ``check_every``), the steps' ``(t, dt)``."""

    def __init__(self, dyn, every, check_every):
        import numpy as np
        self.np = np
        self.dyn = dyn
        self.every = every
        self.check_every = check_every
        self.dts = []
        self.ov_cc = 0.0
        self.ov_cg = 0.0
        self.e_max = 0.0
        self.p_max = 0.0
        self.nonfinite = 0
        self.seconds = 0.0
        self.initial = dyn.atoms.copy()

    def step(self, dyn, t, dt):  # a step callback: (t, dt) of each step
        self.dts.append((t, dt))

    def __call__(self):  # an observer
        if self.dyn.nsteps % self.check_every:
            return
        np = self.np
        t0 = time.perf_counter()
        atoms = self.dyn.atoms
        self.nonfinite += int(np.sum(~np.isfinite(atoms.positions)))
        self.nonfinite += int(np.sum(~np.isfinite(atoms.arrays["director"])))
        cc, cg = overlaps(atoms)
        self.ov_cc = max(self.ov_cc, cc)
        self.ov_cg = max(self.ov_cg, cg)
        if self.dyn.nsteps % self.every == 0:
            self.sample()
        self.seconds += time.perf_counter() - t0

    def sample(self):
        """Energies and stresses of the cells at the current state."""
        np = self.np
        atoms = self.dyn.atoms
        cells = atoms.arrays["species"] == 0
        E = atoms.calc.get_property("energies", atoms)[cells]
        s = self.dyn.get_stresses()[cells]
        self.nonfinite += int(np.sum(~np.isfinite(E))) + int(np.sum(~np.isfinite(s)))
        if E.size:
            self.e_max = max(self.e_max, float(np.nanmax(np.abs(E))))
            p = -np.trace(s, axis1=1, axis2=2) / 3.0
            self.p_max = max(self.p_max, float(np.nanmax(p)))

    def lost(self):
        """Cells missing from or added to the run, against a replay of the growth law."""
        np = self.np
        from asefilm import Growth
        ref = self.initial.copy()
        g = Growth(self.dyn.params, np.random.default_rng(GROWTH_SEED))
        for t, dt in self.dts:
            g(ref, t, dt)
        a = self.dyn.atoms
        run = dict(zip(a.arrays["cell_id"][a.arrays["species"] == 0].tolist(),
                       a.arrays["length"][a.arrays["species"] == 0].tolist()))
        rep = dict(zip(ref.arrays["cell_id"][ref.arrays["species"] == 0].tolist(),
                       ref.arrays["length"][ref.arrays["species"] == 0].tolist()))
        wrong = sum(1 for k in set(run) & set(rep) if run[k] != rep[k])
        return len(set(rep) - set(run)) + len(set(run) - set(rep)) + wrong


GROWTH_SEED = 11


def overlaps(atoms):
    """Largest cell-cell and cell-gel overlaps (um), from neighbour lists."""
    import numpy as np
    from asefilm.kernels.cellgel import build_cross_list
    from asefilm.kernels.neighbors import build_half_list
    sp = atoms.arrays["species"]
    c = np.flatnonzero(sp == 0)
    x = np.ascontiguousarray(atoms.positions[c])
    u = np.ascontiguousarray(atoms.arrays["director"][c])
    h = 0.5 * atoms.arrays["length"][c]
    r = np.ascontiguousarray(atoms.arrays["radius"][c])
    cc = cg = 0.0
    if len(c) > 1:
        off, nbr = build_half_list(len(x), x, u, h, r, 0.0)
        if len(nbr):
            i = np.repeat(np.arange(len(x)), np.diff(off))
            cc = float((r[i] + r[nbr] - segment_distances(x[i], u[i], h[i], x[nbr], u[nbr],
                                                          h[nbr])).max())
    g = np.flatnonzero(sp == 1)
    if len(c) and len(g):
        xs = np.ascontiguousarray(atoms.positions[g])
        rs = np.ascontiguousarray(atoms.arrays["radius"][g])
        off, nbr = build_cross_list(len(xs), x, u, h, r, xs, rs, 0.0)
        if len(nbr):
            i = np.repeat(np.arange(len(x)), np.diff(off))
            d = xs[nbr] - x[i]
            s = np.clip(np.einsum("ij,ij->i", d, u[i]), -h[i], h[i])
            dist = np.linalg.norm(d - s[:, None] * u[i], axis=1)
            cg = float((r[i] + rs[nbr] - dist).max())
    return max(cc, 0.0), max(cg, 0.0)


def segment_distances(xi, ni, hi, xj, nj, hj):
    """Distances (um) between centre segments, pair by pair."""
    from asefilm.reference import segment_distances_reference
    return segment_distances_reference(xi, ni, hi, xj, nj, hj)


def run_case(kind, E0, Ec, E_gel, n_cells, max_steps, gel_extent, every, check_every,
             speedup, timestep):
    import numpy as np
    from asefilm import Growth, OverdampedDynamics, Parameters, SimulationUnstable, scenes
    p = Parameters(E0=E0, Ec=Ec)
    if kind == "G-I":
        atoms = scenes.embedded(p, seed=0, gel_extent=gel_extent, E_gel=E_gel)
    else:
        atoms = scenes.free_growth(p, seed=0)
    dyn = OverdampedDynamics(atoms, timestep, seed=0, growth_speedup=speedup,
                             growth=Growth(p, np.random.default_rng(GROWTH_SEED)))
    mon = Monitor(dyn, every, check_every)
    dyn.callbacks.append(mon.step)
    dyn.attach(mon, interval=1)
    stopped = ""
    t0 = time.perf_counter()
    try:
        reason = dyn.run_until(n_cells=n_cells, max_steps=max_steps)
    except SimulationUnstable as exc:
        stopped = str(exc)
        reason = "unstable"
    wall = time.perf_counter() - t0 - mon.seconds  # the dynamics alone
    mon.sample()
    dts = np.array([dt for _, dt in mon.dts]) if mon.dts else np.zeros(1)
    shell = p.R - p.Rc
    return {
        "case": kind, "E0": E0, "Ec": Ec, "E_gel": E_gel, "cells": dyn.n_cells,
        "agents": len(atoms), "stop": reason, "steps": dyn.nsteps, "time_s": dyn.time,
        "wall_s": wall, "monitor_s": mon.seconds, "dt_min": float(dts.min()),
        "dt_mean": float(dts.mean()),
        "overlap_over_shell": mon.ov_cc / shell, "overlap_over_core": mon.ov_cc / (2 * shell),
        "gel_overlap_over_shell": mon.ov_cg / shell, "max_energy_per_cell": mon.e_max,
        "max_pressure_Pa": mon.p_max, "nonfinite": mon.nonfinite, "lost_cells": mon.lost(),
        "unstable": stopped,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes for CI")
    ap.add_argument("--cells", type=int, default=None, help="free-growth cells (default 100)")
    ap.add_argument("--gel-cells", type=int, default=None, help="G-I cells (default 8)")
    ap.add_argument("--gel-steps", type=int, default=None,
                    help="stop G-I runs after this many steps (default: no limit)")
    ap.add_argument("--gel-extent", type=float, default=None, help="G-I gel side, um (default 12)")
    ap.add_argument("--long-cells", type=int, default=None, help="long-run cells (default 300)")
    ap.add_argument("--check-every", type=int, default=None,
                    help="overlaps every this many steps (default 5; smoke 1)")
    ap.add_argument("--every", type=int, default=None,
                    help="energies and stresses every this many steps, a multiple of "
                         "--check-every (default 20)")
    ap.add_argument("--speedup", type=float, default=1000.0, help="growth_speedup c")
    ap.add_argument("--timestep", type=float, default=30.0, help="largest step, s")
    ap.add_argument("--only", choices=["free", "G-I", "long"], nargs="*", default=None)
    a = ap.parse_args(argv)
    smoke = a.smoke
    cells = a.cells or (2 if smoke else 100)
    gel_cells = a.gel_cells or (2 if smoke else 8)
    gel_steps = a.gel_steps if a.gel_steps is not None else (30 if smoke else None)
    gel_extent = a.gel_extent or (10.0 if smoke else 12.0)
    long_cells = a.long_cells or (6 if smoke else 300)
    check_every = a.check_every or (1 if smoke else 5)
    every = a.every or (5 if smoke else 20)
    if every % check_every:
        ap.error(f"--every ({every}) must be a multiple of --check-every ({check_every})")
    only = set(a.only or ["free", "G-I", "long"])
    free = FREE_MODULI if not smoke else [FREE_MODULI[0], FREE_MODULI[-1]]
    gel = GEL_MODULI if not smoke else [GEL_MODULI[0], GEL_MODULI[-1]]
    plan = []
    if "free" in only:
        plan += [("free", E0, Ec, None, cells, None) for E0, Ec in free]
    if "G-I" in only:
        plan += [("G-I", E0, Ec, Eg, gel_cells, gel_steps) for Eg, E0, Ec in gel]
    if "long" in only:
        plan += [("long", 300.0, 3e4, None, long_cells, None)]
    rows = []
    hdr = ("case", "E0 Pa", "Ec Pa", "E_gel Pa", "cells", "steps", "wall s", "dt min s",
           "dt mean s", "ov/shell", "ov/core", "gel ov/shell", "max abs E/cell", "max p Pa",
           "NaN", "lost")
    for kind, E0, Ec, Eg, n, ms in plan:
        r = run_case("free" if kind == "long" else kind, E0, Ec, Eg, n, ms, gel_extent, every,
                     check_every, a.speedup, a.timestep)
        r["case"] = kind
        rows.append(r)
        print(f"{kind:5s} E0={E0:g} Ec={Ec:g} E_gel={Eg if Eg else '-'}: {r['cells']} cells, "
              f"{r['steps']} steps in {r['wall_s']:.1f} s (checks {r['monitor_s']:.1f} s), "
              f"dt {r['dt_min']:.3g}..{r['dt_mean']:.3g}"
              f" s, overlap {r['overlap_over_shell']:.2f} shell, NaN {r['nonfinite']}, "
              f"lost {r['lost_cells']}" + (f"; STOPPED: {r['unstable']}" if r["unstable"] else ""),
              flush=True)
    print("\n| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        eg = f"{r['E_gel']:g}" if r["E_gel"] else "-"
        gov = f"{r['gel_overlap_over_shell']:.2f}" if r["E_gel"] else "-"
        print(f"| {r['case']} | {r['E0']:g} | {r['Ec']:g} | {eg} | {r['cells']} | {r['steps']} | "
              f"{r['wall_s']:.1f} | {r['dt_min']:.3g} | {r['dt_mean']:.3g} | "
              f"{r['overlap_over_shell']:.2f} | {r['overlap_over_core']:.2f} | {gov} | "
              f"{r['max_energy_per_cell']:.3g} | {r['max_pressure_Pa']:.3g} | {r['nonfinite']} | "
              f"{r['lost_cells']} |")
    stopped = [r for r in rows if r["unstable"]]
    for r in stopped:
        print(f"\n{r['case']} E0={r['E0']:g} Ec={r['Ec']:g} E_gel={r['E_gel']}: {r['unstable']}")
    from asefilm import _numba
    name = "stability-smoke" if smoke else "stability"
    out = HERE / "results" / (name + ".json")
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({
        "rows": rows, "threads": _numba.num_threads(),
        "settings": {"cells": cells, "gel_cells": gel_cells, "gel_steps": gel_steps,
                     "gel_extent": gel_extent, "long_cells": long_cells, "every": every,
                     "check_every": check_every,
                     "growth_speedup": a.speedup, "timestep": a.timestep},
        "command": " ".join([sys.executable] + sys.argv)}, indent=1))
    print(f"\nwrote {out}")
    bad = [r for r in rows if r["nonfinite"] or r["lost_cells"]]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
