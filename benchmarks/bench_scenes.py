"""Cost per step split by interaction term for G-I and G-II scenes.

For gel regions of about 1e4, 1e5 and 1e6 particles (``--smoke``: 3e3), builds
``scenes.embedded`` and ``scenes.sandwiched``, then times one force evaluation
of each interaction term alone (a calculator with only that term, on the same
atoms) and of the whole scene, one full dynamics step, the cell-gel cross-list
build, the scene preparation, and the peak memory of the process; then one
evaluation of the scene built as the examples build it (``far_field=0.05``)
and its moving agents, after the memory figures.  Each point runs in its own
process.

Usage::

    python benchmarks/bench_scenes.py [--smoke] [--sizes 10000 100000 1000000]

Writes ``benchmarks/results/scenes.json`` (``scenes-smoke.json``).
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


def best(fn, repeats):
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def child(scene, G, repeats):
    from asefilm import BiofilmCalculator, OverdampedDynamics, scenes
    from asefilm.gel import GelParameters
    gp = GelParameters()
    rho = gp.number_density
    if scene == "embedded":
        side = (G / rho) ** (1 / 3)
        ext = side
        fn = scenes.embedded
    else:
        side = (2 * G / rho) ** (1 / 3)
        ext = (side, side, side / 2)
        fn = scenes.sandwiched
    base = rss_mb()
    t0 = time.perf_counter()
    atoms = fn(seed=0, gel_extent=ext)
    t_prep = time.perf_counter() - t0
    calc = atoms.calc
    # a few cells in the vacated region so that cell-gel contacts exist
    atoms.get_forces()
    row = {"scene": scene, "gel": int(calc.gel.n_particles), "prepare_s": t_prep, "terms": {}}
    for term in calc.terms:
        c = BiofilmCalculator(calc.params, terms=(term,), gel=calc.gel)
        a = atoms.copy()
        a.calc = c
        a.get_forces()  # compile, build lists

        def ev():
            c.reset()
            c.calculate(a, ["forces"], ["positions"])
        row["terms"][term] = best(ev, repeats) * 1e3
    def ev_all():
        calc.reset()
        calc.calculate(atoms, ["forces"], ["positions"])
    row["all_ms"] = best(ev_all, repeats) * 1e3
    from asefilm.kernels.cellgel import build_cross_list
    G = calc.gel.n_particles
    x = atoms.positions[G:].copy()
    u = atoms.arrays["director"][G:].copy()
    h = 0.5 * atoms.arrays["length"][G:]
    r = atoms.arrays["radius"][G:].copy()
    xs = atoms.positions[:G].copy()
    rs = atoms.arrays["radius"][:G].copy()
    row["cross_build_ms"] = best(lambda: build_cross_list(G, x, u, h, r, xs, rs, calc.skin),
                                 repeats) * 1e3
    dyn = OverdampedDynamics(atoms, 60.0, seed=0, growth_speedup=1e4)
    dyn.run(2)
    steps = max(3, repeats)
    t0 = time.perf_counter()
    dyn.run(steps)
    row["step_ms"] = (time.perf_counter() - t0) / steps * 1e3
    row["peak_rss_mb"] = rss_mb()
    row["rss_growth_mb"] = rss_mb() - base
    # after the memory figures, which are those of the one scene: the scene as
    # the examples run it, the far field replaced by springs beyond the
    # radius of a 5 % confinement error (the scene applies it; in a G-II
    # slab thinner than twice that radius the whole gel moves), so that the
    # terms run over the moving gel only
    dyn = atoms = calc = None  # the first scene freed
    af = fn(seed=0, gel_extent=ext, far_field=0.05)
    cf = af.calc
    af.get_forces()

    def ev_far():
        cf.reset()
        cf.calculate(af, ["forces"], ["positions"])
    row["far_field_ms"] = best(ev_far, repeats) * 1e3
    row["far_field_moving"] = int((~af.arrays["anchored"]).sum())
    print("RESULT " + json.dumps(row), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    ap.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None,
                    help="results file (default benchmarks/results/scenes[-smoke].json)")
    a = ap.parse_args(argv)
    if a.child:
        G = int(a.child[1])
        child(a.child[0], G, 2 if G > 300000 else 5)
        return 0
    sizes = a.sizes or ([3000] if a.smoke else [10000, 100000, 1000000])
    rows = []
    for G in sizes:
        for scene in ("embedded", "sandwiched"):
            cp = subprocess.run([sys.executable, __file__, "--child", scene, str(G)],
                                capture_output=True, text=True, env=dict(os.environ))
            line = [ln for ln in cp.stdout.splitlines() if ln.startswith("RESULT ")]
            if cp.returncode != 0 or not line:
                sys.stderr.write(cp.stdout + cp.stderr)
                raise SystemExit(f"benchmark point {scene} G={G} failed")
            r = json.loads(line[0][7:])
            rows.append(r)
            terms = "  ".join(f"{k} {v:.2f}" for k, v in r["terms"].items())
            print(f"{r['scene']:10s} gel {r['gel']:>8d}  prepare {r['prepare_s']:6.1f} s  "
                  f"all terms {r['all_ms']:8.2f} ms  far field 0.05 {r['far_field_ms']:7.2f} ms "
                  f"({r['far_field_moving']} moving)  step {r['step_ms']:8.2f} ms  cross list "
                  f"{r['cross_build_ms']:.2f} ms  peak {r['peak_rss_mb']:.0f} MB  [{terms}] ms",
                  flush=True)
    out = pathlib.Path(a.out) if a.out else \
        HERE / "results" / ("scenes-smoke.json" if a.smoke else "scenes.json")
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "command": " ".join([sys.executable] + sys.argv)},
                              indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
