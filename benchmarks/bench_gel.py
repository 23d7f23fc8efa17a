"""Gel network benchmark: preparation, kernel cost, calibration table, cavity.

Run ``python benchmarks/bench_gel.py`` (full: 1e4 and 1e5 particles, three
calibration targets on 14 um blocks, the cavity test) or with ``--smoke``
(small sizes, well under a minute).  Writes ``benchmarks/results/gel.json``
(``gel-smoke.json`` with ``--smoke``)
and prints a table.  Threads follow ``NUMBA_NUM_THREADS``.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

from asefilm import _numba
from asefilm.calibration import cavity_test, measure_modulus
from asefilm.gel import GelParameters, prepare_gel


def _side(n, p):
    return (n / p.number_density) ** (1.0 / 3.0)


def bench_preparation(counts, p, repeats):
    rows = []
    for n in counts:
        L = _side(n, p)
        t0 = time.perf_counter()
        net = prepare_gel(p, (L, L, L), seed=0, vacate_radius=0.0)
        tp = time.perf_counter() - t0
        G = net.n_particles
        for _ in range(1):  # warm the kernels
            net.compute(want_virial=True)
        t_b = t_a = t_bv = 0.0
        for _ in range(repeats):
            t0 = time.perf_counter()
            net.compute(terms=("bonds",))
            t_b += time.perf_counter() - t0
            t0 = time.perf_counter()
            net.compute(terms=("angles",))
            t_a += time.perf_counter() - t0
            t0 = time.perf_counter()
            net.compute(want_virial=True)
            t_bv += time.perf_counter() - t0
        topo = sum(a.nbytes for a in (net.bonds, net.rest_lengths, net.k_bond, net.angles,
                                      net.rest_angles, net.k_angle))
        rows.append({
            "particles": G, "box_um": L, "prepare_s": tp,
            "bonds_per_particle": len(net.bonds) / G, "angles_per_particle": len(net.angles) / G,
            "bond_ns_per_particle": 1e9 * t_b / repeats / G,
            "angle_ns_per_particle": 1e9 * t_a / repeats / G,
            "all_with_virial_ns_per_particle": 1e9 * t_bv / repeats / G,
            "topology_bytes_per_particle": topo / G,
            "positions_bytes_per_particle": net.positions.nbytes / G,
        })
    return rows


def bench_calibration(targets, size, seed0):
    rows = []
    for k, E in enumerate(targets):
        p = GelParameters(E_gel=E)
        net = prepare_gel(p, (size, size, size), seed=seed0 + k, vacate_radius=0.0,
                          anchor_width=0.0)
        t0 = time.perf_counter()
        m = measure_modulus(net)
        rows.append({"target_Pa": E, "measured_Pa": m["E"], "rel_error": m["E"] / E - 1,
                     "poisson": m["nu"], "k_r_pN_per_um": p.k_r,
                     "paper_k_r_pN_per_um": p.paper_k_r, "particles": net.n_particles,
                     "seconds": time.perf_counter() - t0})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="small sizes, quick")
    ap.add_argument("--out", default=None,
                    help="results file (default results/gel.json, gel-smoke.json with --smoke)")
    args = ap.parse_args(argv)
    p = GelParameters()
    if args.out is None:
        args.out = str(pathlib.Path(__file__).parent / "results" /
                       ("gel-smoke.json" if args.smoke else "gel.json"))
    if args.smoke:
        counts, repeats, targets, size = (2000, 10000), 3, (1e3,), 12.0
    else:
        counts, repeats, targets, size = (10000, 100000), 10, (100.0, 1e4, 1e5), 14.0
    out = {"threads": _numba.num_threads(), "smoke": bool(args.smoke),
           "params": p.to_dict()}
    out["preparation"] = bench_preparation(counts, p, repeats)
    out["calibration"] = bench_calibration(targets, size, 100)
    if args.smoke:
        out["cavity"] = None
    else:
        t0 = time.perf_counter()
        c = cavity_test(GelParameters(E_gel=1e3), a=2.5, b=12.5, seed=0)
        out["cavity"] = {"r_um": c["r"].tolist(), "u_um": c["u"].tolist(),
                         "u_lame_um": c["u_lame"].tolist(),
                         "u_infinite_um": c["u_infinite"].tolist(),
                         "rel_error": c["rel_error"].tolist(), "particles": c["n_particles"],
                         "seconds": time.perf_counter() - t0}
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))

    print(f"gel benchmark ({'smoke' if args.smoke else 'full'}, {out['threads']} threads)")
    print(f"{'particles':>10} {'prep s':>8} {'bonds/p':>8} {'angles/p':>9} "
          f"{'bond ns/p':>10} {'angle ns/p':>11} {'all+W ns/p':>11} {'topo B/p':>9}")
    for r in out["preparation"]:
        print(f"{r['particles']:>10d} {r['prepare_s']:>8.2f} {r['bonds_per_particle']:>8.2f} "
              f"{r['angles_per_particle']:>9.2f} {r['bond_ns_per_particle']:>10.1f} "
              f"{r['angle_ns_per_particle']:>11.1f} {r['all_with_virial_ns_per_particle']:>11.1f} "
              f"{r['topology_bytes_per_particle']:>9.0f}")
    print(f"{'target Pa':>10} {'measured Pa':>12} {'error':>8} {'nu':>6} {'k_r pN/um':>10} "
          f"{'paper k_r':>10}")
    for r in out["calibration"]:
        print(f"{r['target_Pa']:>10.4g} {r['measured_Pa']:>12.5g} {r['rel_error']:>8.2%} "
              f"{r['poisson']:>6.3f} {r['k_r_pN_per_um']:>10.4g} {r['paper_k_r_pN_per_um']:>10.4g}")
    if out["cavity"]:
        c = out["cavity"]
        print(f"{'r um':>8} {'u um':>11} {'Lame um':>11} {'inf. um':>11} {'error':>8}")
        for row in zip(c["r_um"], c["u_um"], c["u_lame_um"], c["u_infinite_um"], c["rel_error"]):
            print(f"{row[0]:>8.2f} {row[1]:>11.4e} {row[2]:>11.4e} {row[3]:>11.4e} {row[4]:>8.2%}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
