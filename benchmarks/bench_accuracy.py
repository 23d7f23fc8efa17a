"""Run time against error: every integration scheme and speed-up against a converged reference.

A reference scene (``--scene GI``: ``scenes.embedded`` in a 10 kPa gel;
``GII``: ``scenes.sandwiched`` on the same terms; ``free``: free growth) is
grown to ``--cells`` cells with a converged reference setting and with each
setting of a preset list (adaptive explicit at several growth speed-ups c and
safety factors, fixed-step Euler, error-controlled Heun, implicit backward
Euler at several steps and tolerances), for ``--seeds`` seeds each.

Every run samples, on one grid of growth times ``t_k = k dt_s`` (default
``dt_s`` = 270 s, a tenth of the 45 min doubling time; ``run_until(time=t_k)``
lands on each), the observables the paper reports: the number of cells N,
the global nematic order S (``NematicOrder``), the bipolar order S_b of the
three outermost layers (``BipolarOrder``, squared form, hull interface), the
mean over cells of the pressure p and of tau_eq (``dyn.get_stresses()``), and
at the end the aspect ratio of the gyration ellipsoid (``Morphology``). The
wall time counts only the integration (``run_until``), after a warm-up that
compiles or loads every kernel; building the scene and sampling are excluded.

Common random numbers
---------------------
The founder's growth rate comes from the scene seed; a daughter's growth rate
is drawn from a generator seeded by (seed, lineage) (``LineageGrowth``: the
lineage is the heap number of the cell in the division tree, independent of
the order in which simultaneous divisions are processed), and the
symmetry-breaking noise has its own stream. Growth is kinematic (exact
exponential growth, division at the exact moment L reaches Lmax), so every
setting of one seed sees the same N(t): the horizon ``t_end`` is the first
grid time at which the seed mean of N reaches ``--cells``, found by a
growth-only pass before any mechanics, and every run stops there. What differs
between settings of one seed is the mechanics and the noise.

Errors
------
For each observable X, at each grid time the seed means of the setting and of
the reference are compared: ``e_k = |<X>_k - <X_ref>_k| / max(|<X_ref>_k|, floor)``
and the error is ``max_k e_k`` over the window of grid times at which the
reference's mean N is at least ``--error-from-cells`` (S_b is undefined for a
handful of cells; times where any seed has no S_b are left out). Floors:
N 1 cell; S and S_b 0.1 (they pass through zero); p and tau_eq 10 % of the
largest |<X_ref>| in the window. The final aspect ratio is the relative
difference of the seed means. Noise: ``noise`` of a row is the largest
standard error (over seeds, same normalisation) of the paired difference
X - X_ref of one seed. With 6 seeds or more an error is resolved only when a
setting without bias would rarely reach it: ``resolution`` of a row is the
critical value of a sign-flip test at 95 % (:func:`flip_resolution`: the
paired differences of each seed negated at random, which holds the maximum
over the times), ``p_value`` the test's, and an error is resolved exactly
when its p-value is at most 0.05 (no correction for the many errors of a
table: of 35 tests without any bias, about 2 pass by chance); with fewer
seeds the bound is ``noise``. An error below its bound is not resolved and
is shown in parentheses. ``ref_se`` is the standard error of the reference's own seed
mean (the spread between seeds, which the paired comparison removes). The
JSON also holds, per row, the time mean of ``e_k`` over the window
(``errors_time_mean``) and the per-seed series (``per_seed``).

In free growth the only stress is the ambient drag, which is c times the
paper's; there (``--stress-per-speedup auto``, on for ``free``) p and tau_eq
are divided by c before comparison. In gel scenes the stress is set by the
confinement and is compared as it is.

The recommended setting is the fastest (mean wall time per run) whose every
error is below ``--tolerance`` (5 %).

A seed whose reference run fails (unstable, or past ``--max-wall``) is left
out of the whole study and listed under ``dropped_seeds``; the study goes on
with the others (and stops only when no seed is left). A setting's run that
fails marks its row failed. The JSON file is written after every row
(``complete`` false until the end), so a study stopped midway keeps the rows
it finished.

Usage::

    python benchmarks/bench_accuracy.py --smoke                 # seconds (CI)
    python benchmarks/bench_accuracy.py --scene GI --cells 500  # the full study (hours)
    python benchmarks/bench_accuracy.py --scene free --cells 40 --seeds 2 \\
        --schemes adaptive heun --speedups 1e3 1e4
    python benchmarks/bench_accuracy.py --list                  # the settings and exit

A setting on the command line is ``scheme:key=value,...``, e.g.
``--setting implicit:timestep=10,ftol=1e-6,growth_speedup=1`` (keys of each
scheme in ``SCHEMES``; an unknown key is an error).

Writes ``benchmarks/results/accuracy.json`` and ``accuracy.png``
(``accuracy-smoke.json`` and ``accuracy-smoke.png`` with ``--smoke``).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import pathlib
import platform
import sys
import time

import numpy as np

from asefilm.agents import CELL
from asefilm.growth import Growth

HERE = pathlib.Path(__file__).resolve().parent

# ----------------------------------------------------------------------------
# settings
#: scheme -> (allowed keys, defaults).  Units: timestep s, atol um, ftol pN.
SCHEMES = {
    "adaptive": (("timestep", "safety", "growth_speedup"),
                 dict(timestep=30.0, safety=1.0, growth_speedup=1e3)),
    "euler": (("timestep", "growth_speedup"),
              dict(timestep=0.5, growth_speedup=1e3)),
    "heun": (("timestep", "atol", "rtol", "growth_speedup"),
             dict(timestep=30.0, atol=1e-4, rtol=1e-2, growth_speedup=1e3)),
    "implicit": (("timestep", "ftol", "maxiter", "growth_speedup", "max_displacement"),
                 dict(timestep=15.0, ftol=1e-5, maxiter=500, growth_speedup=1.0,
                      max_displacement=0.0)),
}
#: keys of every scheme, with defaults: ``far_field`` (gel scenes) is the
#: confinement-error bound of the frozen far field
#: (:class:`asefilm.gel.ActiveRegion`); 0: all the gel moves.  ``gel_factor``
#: > 0 sets the gel's drag factor to that multiple of the explicit scheme's
#: automatic one (:class:`asefilm.OverdampedDynamics`, ``gel_speedup="auto"``;
#: the gel's compression of time, measured like ``growth_speedup``); 0: the
#: integrator's own default (for the implicit scheme ``c``)
COMMON = dict(far_field=0.0, gel_factor=0.0)

#: the preset list, per scheme (edit here); each entry overrides the defaults
PRESETS = {
    "adaptive": [dict(growth_speedup=c) for c in (1e2, 3e2, 1e3, 3e3, 1e4)]
    + [dict(growth_speedup=1e3, safety=0.5), dict(growth_speedup=1e3, safety=1.5)],
    "euler": [dict(timestep=dt, growth_speedup=1e3) for dt in (0.25, 0.5, 1.0)],
    "heun": [dict(atol=1e-4, rtol=1e-2), dict(atol=1e-3, rtol=3e-2), dict(atol=1e-2, rtol=1e-1)],
    "implicit": [dict(timestep=dt) for dt in (5.0, 15.0, 30.0, 60.0)]
    + [dict(timestep=30.0, ftol=1e-4), dict(timestep=30.0, ftol=1e-6)],
}

#: reference and convergence check per scene: the paper's model (c = 1) by the
#: implicit scheme, and the same at half the step and a tenth of ftol
REFERENCES = {
    "free": ("implicit:timestep=5,ftol=1e-6,growth_speedup=1",
             "implicit:timestep=2.5,ftol=1e-7,growth_speedup=1"),
    "GI": ("implicit:timestep=5,ftol=1e-4,growth_speedup=1",
           "implicit:timestep=2.5,ftol=1e-5,growth_speedup=1"),
    "GII": ("implicit:timestep=5,ftol=1e-4,growth_speedup=1",
            "implicit:timestep=2.5,ftol=1e-5,growth_speedup=1"),
}

OBSERVABLES = ("N", "S", "S_b", "p", "tau_eq")
ALL_ERRORS = OBSERVABLES + ("aspect_ratio",)
#: absolute floors of the relative error; None: 10 % of the reference's largest |value|
FLOORS = {"N": 1.0, "S": 0.1, "S_b": 0.1, "p": None, "tau_eq": None}
RELATIVE_FLOOR = 0.1
#: confidence of the sign-flip test of a bias (:func:`flip_resolution`)
RESOLUTION_LEVEL = 0.95
#: random sign vectors drawn when the seeds are too many to enumerate them all
RESOLUTION_FLIPS = 4096


def make_setting(scheme, **kw):
    """A setting dict: the scheme's defaults updated by ``kw`` (names checked)."""
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {sorted(SCHEMES)}, got {scheme!r}")
    keys, defaults = SCHEMES[scheme]
    keys = keys + tuple(COMMON)
    bad = sorted(set(kw) - set(keys))
    if bad:
        raise ValueError(f"unknown key(s) {bad} for scheme {scheme!r}; allowed: {list(keys)}")
    s = dict(defaults, **COMMON)
    s.update({k: (int(v) if k == "maxiter" else float(v)) for k, v in kw.items()})
    s["scheme"] = scheme
    return s


def parse_setting(spec):
    """``"scheme:key=value,key=value"`` -> setting dict."""
    scheme, _, rest = spec.partition(":")
    kw = {}
    for item in filter(None, rest.split(",")):
        k, eq, v = item.partition("=")
        if not eq:
            raise ValueError(f"setting {spec!r}: {item!r} is not key=value")
        try:
            kw[k.strip()] = float(v)
        except ValueError:
            raise ValueError(f"setting {spec!r}: value of {k!r} is not a number: {v!r}") from None
    return make_setting(scheme.strip(), **kw)


def _g(v):
    return f"{v:g}"


def label(s):
    """Short label of a setting, e.g. ``adaptive c=1e3 safety=1``."""
    c = f"c={s['growth_speedup']:.0e}".replace("e+0", "e").replace("e+", "e")
    if s["growth_speedup"] == 1:
        c = "c=1"
    parts = [s["scheme"], c]
    if s["scheme"] == "adaptive":
        parts.append(f"safety={_g(s['safety'])}")
    elif s["scheme"] == "euler":
        parts.append(f"dt={_g(s['timestep'])}")
    elif s["scheme"] == "heun":
        parts.append(f"atol={_g(s['atol'])} rtol={_g(s['rtol'])}")
    else:
        parts.append(f"dt={_g(s['timestep'])} ftol={_g(s['ftol'])}")
        if s.get("max_displacement"):
            parts.append(f"md={_g(s['max_displacement'])}")
    if s.get("far_field"):
        parts.append(f"ff={_g(s['far_field'])}")
    if s.get("gel_factor"):
        parts.append(f"gel x{_g(s['gel_factor'])}")
    return " ".join(parts)


def preset_settings(schemes, speedups=None):
    out = []
    for sch in schemes:
        entries = PRESETS[sch]
        if sch == "adaptive" and speedups:
            entries = [dict(growth_speedup=c) for c in speedups]
        out += [make_setting(sch, **e) for e in entries]
    return out


# ----------------------------------------------------------------------------
# runs
class LineageGrowth(Growth):
    """Growth whose daughters' rates depend on (seed, lineage) only.

    Before each division the generator is reseeded from ``(seed, founder,
    heap number of the mother)``; the daughter in the mother's slot gets heap
    number ``2k``, the appended one ``2k + 1`` (the founder is 1).  Every
    setting then draws the same growth rates for the same cells, whatever
    order simultaneous divisions are processed in.

    Parameters
    ----------
    params : Parameters
    seed : int
    atoms : ase.Atoms
        The scene; its cells are the founders.
    """

    def __init__(self, params, seed, atoms):
        super().__init__(params, np.random.default_rng([int(seed), 2]))
        self.seed = int(seed)
        ids = atoms.arrays["cell_id"][atoms.arrays["species"] == CELL]
        self.lineage = {int(c): (f, 1) for f, c in enumerate(ids)}

    def get_state(self):
        return dict(super().get_state(), lineage=dict(self.lineage))

    def set_state(self, state):
        super().set_state(state)
        self.lineage = dict(state["lineage"])

    def _divide(self, atoms, i, tdiv):
        founder, k = self.lineage.pop(int(atoms.arrays["cell_id"][i]))
        self.rng = np.random.default_rng([self.seed, 2, founder, k])
        j = super()._divide(atoms, i, tdiv)
        self.lineage[int(atoms.arrays["cell_id"][i])] = (founder, 2 * k)
        self.lineage[int(atoms.arrays["cell_id"][j])] = (founder, 2 * k + 1)
        return j


def build_scene(scene, seed, gel_extent, E_gel, far_field=0.0):
    from asefilm import scenes
    if scene == "free":
        return scenes.free_growth(seed=seed)
    fn = scenes.embedded if scene == "GI" else scenes.sandwiched
    return fn(seed=seed, gel_extent=gel_extent, E_gel=E_gel, far_field=far_field or None)


def make_dynamics(setting, atoms, seed):
    """The integrator of ``setting`` on ``atoms``: noise and growth from separate streams."""
    from asefilm import OverdampedDynamics
    from asefilm.integrators import EulerDynamics, HeunDynamics, ImplicitDynamics
    s = setting
    noise = np.random.default_rng([seed, 1])
    growth = LineageGrowth(atoms.calc.params, seed, atoms)
    common = dict(seed=noise, growth=growth, growth_speedup=s["growth_speedup"])
    factor = s.get("gel_factor", 0.0)
    if factor:
        if not factor > 0:
            raise ValueError(f"gel_factor must be >= 0, got {factor!r}")
        # the scene's automatic gel drag factor, scaled
        auto = OverdampedDynamics(atoms, 1.0, growth=False, growth_speedup=s["growth_speedup"])
        common["gel_speedup"] = max(1.0, auto.gel_speedup * factor)
    if s["scheme"] == "adaptive":
        return OverdampedDynamics(atoms, s["timestep"], safety=s["safety"], **common)
    if s["scheme"] == "euler":
        return EulerDynamics(atoms, s["timestep"], **common)
    if s["scheme"] == "heun":
        return HeunDynamics(atoms, s["timestep"], atol=s["atol"], rtol=s["rtol"], **common)
    return ImplicitDynamics(atoms, s["timestep"], ftol=s["ftol"], maxiter=s["maxiter"],
                            max_displacement=s.get("max_displacement") or None, **common)


def growth_horizon(scene, seeds, gel_extent, E_gel, target, dt_sample):
    """Grid times ``0, dt_sample, ...`` up to the first at which the seed mean of
    N reaches ``target``, and N (seeds, T) on that grid, from growth alone
    (growth does not depend on the mechanics)."""
    colonies = []
    for seed in seeds:
        atoms = build_scene(scene, seed, gel_extent, E_gel)
        cells = atoms[atoms.arrays["species"] == CELL]
        colonies.append((cells, LineageGrowth(atoms.calc.params, seed, cells)))
    counts = [[len(c)] for c, _ in colonies]
    t = 0.0
    while np.mean([n[-1] for n in counts]) < target:
        for (cells, g), n in zip(colonies, counts):
            g(cells, t, dt_sample)
            n.append(len(cells))
        t += dt_sample
    N = np.array(counts, dtype=float)
    return dt_sample * np.arange(N.shape[1]), N


def sample(dyn, frames, scale):
    """Per-cell frame data and mean stress of the current state."""
    from asefilm.analysis import _core
    atoms = dyn.atoms
    cells = np.flatnonzero(atoms.arrays["species"] == CELL)
    sig = np.asarray(dyn.get_stresses())[cells] * scale
    frames.append(dict(time=dyn.time, position=atoms.positions[cells].copy(),
                       director=atoms.arrays["director"][cells].copy(),
                       length=atoms.arrays["length"][cells].copy(),
                       id=atoms.arrays["cell_id"][cells].copy(),
                       radius=atoms.arrays["radius"][cells].copy()))
    return len(cells), float(_core.pressure(sig).mean()), float(_core.tau_eq(sig).mean())


def frame_observables(frames, substrate):
    """S, S_b (T,) and the final aspect ratio from the sampled frames."""
    from asefilm.analysis import BipolarOrder, Morphology, NematicOrder, universe_from_frames
    u = universe_from_frames(frames)
    S = NematicOrder(u, bins=False).run().results.S
    Sb = BipolarOrder(u, substrate=substrate).run().results.S_b
    ar = Morphology(u, substrate=substrate).run(start=len(frames) - 1).results.aspect_ratio[-1]
    return np.asarray(S, float), np.asarray(Sb, float), float(ar)


def run_one(setting, scene, seed, grid, gel_extent, E_gel, stress_per_speedup, max_wall):
    """One run; returns a dict of series, wall time, steps, evaluations, status."""
    from asefilm.dynamics import SimulationUnstable
    atoms = build_scene(scene, seed, gel_extent, E_gel, setting.get("far_field", 0.0))
    dyn = make_dynamics(setting, atoms, seed)
    scale = 1.0 / setting["growth_speedup"] if stress_per_speedup else 1.0
    frames, N, p, te = [], [], [], []
    n, pk, tk = sample(dyn, frames, scale)
    N.append(n), p.append(pk), te.append(tk)
    wall, status = 0.0, "ok"
    t_start = time.perf_counter()

    def past_max_wall(_dyn):  # True stops run_until after the step
        return bool(max_wall) and time.perf_counter() - t_start > max_wall
    for t in grid[1:]:
        t0 = time.perf_counter()
        try:
            if dyn.run_until(time=float(t), callback=past_max_wall) == "callback":
                status = f"timed out after {max_wall:g} s at t = {dyn.time:.0f} s"
        except SimulationUnstable as exc:
            status = f"unstable: {str(exc).split(';')[0]}"
        wall += time.perf_counter() - t0
        if status != "ok":
            break
        n, pk, tk = sample(dyn, frames, scale)
        N.append(n), p.append(pk), te.append(tk)
    evals = getattr(dyn, "nevaluations", None)
    out = dict(seed=seed, status=status, wall_s=wall, steps=int(dyn.nsteps),
               evaluations=int(evals) if evals is not None else int(dyn.nsteps),
               rejected=int(getattr(dyn, "nrejected", 0)))
    if status == "ok":
        S, Sb, ar = frame_observables(frames, scene == "GII")
        out.update(N=N, S=S.tolist(), S_b=Sb.tolist(), p=p, tau_eq=te, aspect_ratio=ar)
    return out


def warm_up(settings, scene, gel_extent, E_gel):
    """Compile (or load from numba's cache) every kernel each scheme uses."""
    for sch in sorted({s["scheme"] for s in settings}):
        s = next(x for x in settings if x["scheme"] == sch)
        atoms = build_scene(scene, 0, gel_extent, E_gel)
        dyn = make_dynamics(s, atoms, 0)
        try:
            dyn.run(3)
            dyn.get_stresses()
        except Exception:  # noqa: BLE001 - a warm-up failure shows again in the real run
            pass


# ----------------------------------------------------------------------------
# errors
def _floor(name, ref_mean):
    f = FLOORS[name]
    if f is None:
        f = RELATIVE_FLOOR * (np.max(np.abs(ref_mean)) if len(ref_mean) else 0.0)
    return max(float(f), 1e-300)


def series_error(x, ref, window, floor, reduce="max"):
    """Error of seed series ``x`` (S, T) against ``ref`` (S, T) (same seeds, paired).

    Returns ``(error, noise, ref_se)``: the largest (``reduce="mean"``: the
    mean) relative difference of the seed means over the grid times in
    ``window`` (T,) bool where every seed of both is finite, relative to
    ``max(|ref mean|, floor)``; the largest standard error of the paired
    difference; the largest standard error of the reference's mean.  NaN
    where no time qualifies; the standard errors are NaN for one seed.
    """
    x = np.asarray(x, float)
    ref = np.asarray(ref, float)
    ok = np.asarray(window, bool) & np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(ref), axis=0)
    if not ok.any():
        return math.nan, math.nan, math.nan
    x, ref = x[:, ok], ref[:, ok]
    mr = ref.mean(axis=0)
    scale = np.maximum(np.abs(mr), floor)
    e = np.abs(x.mean(axis=0) - mr) / scale
    err = float(np.max(e) if reduce == "max" else np.mean(e))
    n = x.shape[0]
    if n < 2:
        return err, math.nan, math.nan
    se_d = np.std(x - ref, axis=0, ddof=1) / math.sqrt(n)
    se_r = np.std(ref, axis=0, ddof=1) / math.sqrt(n)
    return err, float(np.max(se_d / scale)), float(np.max(se_r / scale))


def final_error(x, ref):
    """Relative difference of the seed means of ``x`` (S,) and ``ref`` (S,),
    the standard error of the paired difference and of the reference's mean
    (relative to |mean ref|)."""
    x = np.asarray(x, float)
    ref = np.asarray(ref, float)
    mr = ref.mean()
    if not np.isfinite(mr) or mr == 0:
        return math.nan, math.nan, math.nan
    err = float(abs(x.mean() - mr) / abs(mr))
    n = len(x)
    if n < 2:
        return err, math.nan, math.nan
    return (err, float(np.std(x - ref, ddof=1) / math.sqrt(n) / abs(mr)),
            float(np.std(ref, ddof=1) / math.sqrt(n) / abs(mr)))


def flip_resolution(d, scale, level=RESOLUTION_LEVEL, flips=RESOLUTION_FLIPS, seed=0):
    """Sign-flip (paired permutation) test of a bias, for the error statistic above.

    ``d`` (S, T) are one observable's paired differences, setting minus
    reference, per seed and time (T = 1 for a final value), ``scale`` (T,)
    their normalisation.  The statistic is ``max_t |mean_s d[s, t]| /
    scale[t]`` (the error of :func:`series_error` and :func:`final_error`).
    With no bias each seed's difference series is as likely as its negative
    (the seeds are independent; paired runs of one seed share its growth,
    and their mechanics diverge), so the statistic of ``eps_s d[s, t]`` over
    the sign vectors ``eps`` is its distribution without bias: all ``2^S``
    of them when ``2^S <= flips``, else the identity and ``flips - 1`` drawn
    from a generator seeded by ``seed``.  It holds the maximum over the
    times, which a standard error of one time does not.

    Returns ``(resolution, p_value)``.  ``p_value``: the fraction of the
    sign vectors whose statistic is at least the observed one (the identity
    among them, so never 0).  ``resolution``: the test's critical value, the
    smallest statistic of a sign vector whose upper tail holds at most ``1 -
    level`` of them; as the observed statistic is one of them, an error at or
    above it is exactly one with ``p_value <= 1 - level`` (resolved), one
    below it is not told apart from no bias.  For a setting with a small bias
    it is about the smallest error that the seeds resolve; a large bias
    raises it with the spread it adds to the flipped sums.  NaN for fewer
    than 6 seeds (a sign vector and its negative tie, so 5 seeds cannot reach
    p <= 0.0625), a scale that is not finite and positive, or no finite data.
    """
    d = np.asarray(d, float)
    if d.ndim == 1:
        d = d[:, None]
    scale = np.broadcast_to(np.asarray(scale, float), d.shape[1:])
    n = d.shape[0]
    if (n < 6 or d.size == 0 or not np.all(np.isfinite(d))
            or not np.all(np.isfinite(scale) & (scale > 0))):
        return math.nan, math.nan
    if 2 ** n <= flips:
        eps = 1.0 - 2.0 * ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1)
    else:
        eps = np.random.default_rng(seed).choice([-1.0, 1.0], size=(flips, n))
        eps[0] = 1.0  # the observed differences themselves
    stat = np.sort(np.max(np.abs(eps @ d) / n / scale, axis=1))
    observed = float(np.max(np.abs(d.mean(axis=0)) / scale))
    m = len(stat)
    tie = 1.0 - 1e-12
    # upper tail of each value: the fraction of statistics at or above it
    tail = (m - np.searchsorted(stat, stat * tie, side="left")) / m
    ok = tail <= 1.0 - level
    crit = float(stat[np.argmax(ok)]) if ok.any() else math.nan
    return crit, float(np.mean(stat >= observed * tie))


def row_errors(runs, ref_runs, window):
    """Errors, noise and reference standard errors of one setting (runs per seed)."""
    errors, noise, ref_se, floors, mean, resolution, p_value = {}, {}, {}, {}, {}, {}, {}
    for name in OBSERVABLES:
        x = np.array([r[name] for r in runs], float)
        ref = np.array([r[name] for r in ref_runs], float)
        fin = np.all(np.isfinite(ref), axis=0) & window
        floors[name] = _floor(name, ref[:, fin].mean(axis=0) if fin.any() else np.zeros(0))
        errors[name], noise[name], ref_se[name] = series_error(x, ref, window, floors[name])
        mean[name] = series_error(x, ref, window, floors[name], reduce="mean")[0]
        ok = window & np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(ref), axis=0)
        resolution[name], p_value[name] = flip_resolution(
            (x - ref)[:, ok], np.maximum(np.abs(ref[:, ok].mean(axis=0)), floors[name]))
    xa = np.array([r["aspect_ratio"] for r in runs], float)
    ra = np.array([r["aspect_ratio"] for r in ref_runs], float)
    errors["aspect_ratio"], noise["aspect_ratio"], ref_se["aspect_ratio"] = final_error(xa, ra)
    mean["aspect_ratio"] = errors["aspect_ratio"]
    resolution["aspect_ratio"], p_value["aspect_ratio"] = flip_resolution(xa - ra, abs(ra.mean()))
    return errors, noise, ref_se, floors, mean, resolution, p_value


def max_error(errors):
    v = [e for e in errors.values() if e is not None and np.isfinite(e)]
    return max(v) if v else math.nan


def pareto_front(rows):
    """Indices of rows no other row beats in both wall time and max error."""
    ok = [i for i, r in enumerate(rows) if r["status"] == "ok" and np.isfinite(r["max_error"])]
    ok.sort(key=lambda i: (rows[i]["wall_s"], rows[i]["max_error"]))
    front, best = [], math.inf
    for i in ok:
        if rows[i]["max_error"] < best:
            front.append(i)
            best = rows[i]["max_error"]
    return front


def recommend(rows, tolerance):
    """Index of the fastest row with every error below ``tolerance`` (or None)."""
    ok = [i for i, r in enumerate(rows) if r["status"] == "ok" and r["role"] == "setting"
          and all(np.isfinite(e) and e < tolerance for e in r["errors"].values())]
    return min(ok, key=lambda i: rows[i]["wall_s"]) if ok else None


# ----------------------------------------------------------------------------
# output
def _pct(e, n):
    """``e`` in %, in parentheses when below the bound ``n`` (a NaN bound: none)."""
    if e is None or not np.isfinite(e):
        return "-"
    s = f"{100 * e:.2g}" if e < 0.1 else f"{100 * e:.0f}"
    return f"({s})" if n is not None and np.isfinite(n) and e < n else s


def _bound(row, key):
    """The bound below which ``row``'s error of ``key`` is not resolved: the
    sign-flip test's critical value (6 seeds or more), else the paired noise."""
    res = row.get("resolution", {}).get(key, math.nan)
    return res if res is not None and np.isfinite(res) else row["noise"][key]


def table(rows, ref_label):
    hdr = ("setting", "wall s", "steps", "evals") + tuple(f"{k} %" for k in ALL_ERRORS) + ("max %",)
    lines = [f"reference: {ref_label}; errors in % of the reference's seed mean, "
             f"(x): not resolved (with 6 seeds or more: below the {RESOLUTION_LEVEL:.0%} "
             "critical value of the sign-flip test, flip_resolution; with fewer: below the "
             "standard error of the paired difference)", "",
             "| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in rows:
        name = r["label"] + {"reference": " (reference)", "check": " (check)"}.get(r["role"], "")
        if r["status"] != "ok":
            lines.append(f"| {name} | {r['wall_s']:.1f} | {r['steps']} | {r['evaluations']} | "
                         + " | ".join("-" for _ in ALL_ERRORS) + f" | {r['status']} |")
            continue
        errs = " | ".join(_pct(r["errors"][k], _bound(r, k)) for k in ALL_ERRORS)
        lines.append(f"| {name} | {r['wall_s']:.1f} | {r['steps']} | {r['evaluations']} | {errs} | "
                     f"{_pct(r['max_error'], math.nan)} |")
    return "\n".join(lines)


MARKERS = {"adaptive": "o", "euler": "s", "heun": "^", "implicit": "D"}
COLORS = {"adaptive": "C0", "euler": "C1", "heun": "C2", "implicit": "C3"}


def figure(rows, front, rec, tolerance, title, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.ticker import NullFormatter

    lo = 1e-4  # errors below 0.01 % are drawn at 0.01 %
    fig = plt.figure(figsize=(11, 4.6), constrained_layout=True)
    gs = fig.add_gridspec(2, 5, width_ratios=[1.6, 1.6, 1, 1, 1])
    ax = fig.add_subplot(gs[:, :2])
    small = [fig.add_subplot(gs[i, 2 + j]) for i in range(2) for j in range(3)]
    ok = [r for r in rows if r["status"] == "ok" and r["role"] != "reference"]

    def draw(a, key, big):
        for sch in MARKERS:
            rs = [r for r in ok if r["setting"]["scheme"] == sch]
            if not rs:
                continue
            y = [100 * max(r["max_error"] if key is None else r["errors"][key], lo) for r in rs]
            a.scatter([r["wall_s"] for r in rs], y, marker=MARKERS[sch], c=COLORS[sch],
                      s=36 if big else 14, label=sch if big else None, zorder=3)
        a.axhline(100 * tolerance, color="k", lw=0.8, ls="--")
        a.set_xscale("log")
        a.set_yscale("log")
        a.yaxis.set_minor_formatter(NullFormatter())
        a.grid(True, which="major", lw=0.3)
    draw(ax, None, True)
    if front:
        fr = [rows[i] for i in front if rows[i]["role"] != "reference"]
        ax.plot([r["wall_s"] for r in fr], [100 * max(r["max_error"], lo) for r in fr], "k-", lw=0.8,
                label="Pareto front", zorder=2)
    if rec is not None:
        r = rows[rec]
        ax.scatter([r["wall_s"]], [100 * max(r["max_error"], lo)], s=160, facecolors="none",
                   edgecolors="k", lw=1.5, zorder=4, label=f"default: {r['label']}")
    for r in rows:
        if r["role"] == "check" and r["status"] == "ok":
            ax.annotate("check", (r["wall_s"], 100 * max(r["max_error"], lo)), fontsize=7,
                        xytext=(4, 4), textcoords="offset points")
    ax.text(0.01, 100 * tolerance * 1.08, f"{100 * tolerance:g} %",
            transform=ax.get_yaxis_transform(), fontsize=8)
    ax.set_xlabel("wall time per run (s)")
    ax.set_ylabel("largest error (%) of N, S, S_b, p, tau_eq, aspect ratio")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="best")
    for a, key in zip(small, ALL_ERRORS):
        draw(a, key, False)
        a.set_title(f"{key} (%)", fontsize=8)
        a.tick_params(labelsize=6)
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ----------------------------------------------------------------------------
def _settings(a):
    """Reference, check and settings of the command line ``a``."""
    if a.smoke:
        a.scene, a.cells, a.seeds, a.error_from_cells = "free", 6, 1, 2
        ref_s = parse_setting("adaptive:growth_speedup=3e3,safety=0.5")
        chk_s = parse_setting("adaptive:growth_speedup=3e3,safety=0.25")
        settings = [parse_setting("adaptive:growth_speedup=1e4"),
                    parse_setting("implicit:timestep=60,growth_speedup=1e3")]
    else:
        ref_spec, chk_spec = REFERENCES[a.scene]
        ref_s = parse_setting(a.reference or ref_spec)
        chk = a.check or chk_spec
        chk_s = None if chk == "none" else parse_setting(chk)
        settings = [] if a.no_presets else preset_settings(a.schemes, a.speedups)
        settings += [parse_setting(s) for s in a.setting]
    return ref_s, chk_s, settings


def _score(row, runs, ref_runs, window):
    """Set ``row``'s error fields from its runs against the reference's."""
    (row["errors"], row["noise"], row["ref_se"], row["floors"], row["errors_time_mean"],
     row["resolution"], row["p_value"]) = row_errors(runs, ref_runs, window)
    row["max_error"] = max_error(row["errors"])


def _recommended(rows, rec):
    """The JSON entry of the recommended row ``rec`` (None: none)."""
    if rec is None:
        return None
    r = rows[rec]
    return {"setting": r["setting"], "label": r["label"], "wall_s": r["wall_s"],
            "max_error": r["max_error"]}


def rescore(path, tolerance=None):
    """Recompute the error fields of the results file ``path`` from its per-seed
    series (the error window from its ``n_cells_per_seed`` and
    ``error_from_cells``; ``tolerance``: the file's, unless given), print the
    table and write the file back (compact JSON)."""
    path = pathlib.Path(path)
    doc = json.loads(path.read_text())
    if tolerance is None:
        tolerance = doc.get("tolerance", 0.05)
    window = np.asarray(doc["n_cells_per_seed"], float).mean(axis=0) >= doc["error_from_cells"]
    rows = doc["rows"]
    ref = next(r for r in rows if r["role"] == "reference")

    def runs_of(row):
        ps = row["per_seed"]
        return [{k: ps[k][i] for k in ps} for i in range(len(ps["aspect_ratio"]))]
    ref_runs = runs_of(ref)
    for row in rows:
        if row["status"] == "ok":
            _score(row, runs_of(row), ref_runs, window)
    doc["noise_floor"] = ref["ref_se"]
    doc["pareto_front"] = [rows[i]["label"] for i in pareto_front(rows)]
    doc["recommended"] = _recommended(rows, recommend(rows, tolerance))
    doc["rescored"] = f"python benchmarks/bench_accuracy.py --rescore {path}"
    print(table(rows, ref["label"]))
    print("\nresolution (critical value of the 95 % sign-flip test, %) per row: ")
    for r in rows[1:]:
        if r["status"] == "ok":
            print(f"  {r['label']:<42} " + ", ".join(
                f"{k} {_pct(r['resolution'][k], math.nan)}" for k in ALL_ERRORS if k != "N"))
    path.write_text(json.dumps(doc, separators=(",", ":"), default=float, allow_nan=True))
    print(f"\nwrote {path}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--smoke", action="store_true",
                    help="free growth to 6 cells, 2 settings, 1 seed (seconds; CI)")
    ap.add_argument("--scene", choices=("free", "GI", "GII"), default="GI")
    ap.add_argument("--cells", type=int, default=100,
                    help="target N (the seed mean of N at the last sample); default 100")
    ap.add_argument("--gel-extent", type=float, default=24.0, help="gel box side (um)")
    ap.add_argument("--E-gel", type=float, default=1e4, help="gel modulus (Pa)")
    ap.add_argument("--seeds", type=int, default=3, help="number of seeds (0, 1, ...)")
    ap.add_argument("--sample-interval", type=float, default=270.0,
                    help="growth time between samples (s); 270 s = 0.1 doubling time")
    ap.add_argument("--error-from-cells", type=float, default=8,
                    help="errors are taken over the times where the reference's mean N >= this")
    ap.add_argument("--schemes", nargs="*", choices=tuple(SCHEMES), default=list(SCHEMES),
                    help="preset schemes to run")
    ap.add_argument("--speedups", type=float, nargs="*", default=None,
                    help="growth speed-ups c of the adaptive preset (replaces its list)")
    ap.add_argument("--setting", action="append", default=[], metavar="SPEC",
                    help="extra setting 'scheme:key=value,...' (repeatable)")
    ap.add_argument("--no-presets", action="store_true", help="only the --setting settings")
    ap.add_argument("--reference", default=None, metavar="SPEC",
                    help="reference setting (default per scene, see REFERENCES)")
    ap.add_argument("--check", default=None, metavar="SPEC",
                    help="tighter reference-like setting whose error shows the reference's "
                         "convergence; 'none' to skip")
    ap.add_argument("--stress-per-speedup", choices=("auto", "yes", "no"), default="auto",
                    help="divide p, tau_eq by c before comparing (auto: free growth only)")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="error bound of the recommended setting (default 0.05; "
                         "--rescore: the file's)")
    ap.add_argument("--max-wall", type=float, default=None,
                    help="stop a run after this many seconds (marked timed out)")
    ap.add_argument("--output", default=None, help="JSON path (figure: same name, .png)")
    ap.add_argument("--no-figure", action="store_true")
    ap.add_argument("--list", action="store_true", help="print the settings and exit")
    ap.add_argument("--rescore", default=None, metavar="JSON",
                    help="recompute the errors, resolutions and table of a results file from "
                         "its per-seed series (no runs), write them back and exit")
    a = ap.parse_args(argv)
    if a.rescore:
        return rescore(a.rescore, a.tolerance)
    if a.tolerance is None:
        a.tolerance = 0.05

    try:
        ref_s, chk_s, settings = _settings(a)
    except ValueError as exc:
        ap.error(str(exc))
    if a.list:
        print(f"reference: {label(ref_s)}\ncheck:     {label(chk_s) if chk_s else 'none'}")
        for s in settings:
            print(f"  {label(s)}")
        return 0
    if a.cells < 2:
        raise SystemExit(f"--cells must be >= 2, got {a.cells}")
    if a.seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {a.seeds}")
    stress_c = a.stress_per_speedup == "yes" or (a.stress_per_speedup == "auto"
                                                 and a.scene == "free")
    seeds = all_seeds = list(range(a.seeds))
    name = "accuracy-smoke" if a.smoke else "accuracy"
    out = pathlib.Path(a.output) if a.output else HERE / "results" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)

    import numba

    import asefilm
    grid, n_grid = growth_horizon(a.scene, seeds, a.gel_extent, a.E_gel, a.cells,
                                  a.sample_interval)
    window = n_grid.mean(axis=0) >= a.error_from_cells
    print(f"scene {a.scene}, seeds {seeds}, horizon t_end = {grid[-1]:.0f} s "
          f"({len(grid)} samples, mean N {n_grid[:, -1].mean():.1f}); errors over t >= "
          f"{grid[np.argmax(window)]:.0f} s; stress {'/ c' if stress_c else 'as is'}; "
          f"numba threads {numba.get_num_threads()}", flush=True)
    todo = [("reference", ref_s)] + ([("check", chk_s)] if chk_s else []) \
        + [("setting", s) for s in settings]
    warm_up([s for _, s in todo], a.scene, a.gel_extent, a.E_gel)
    rows, ref_runs, dropped = [], None, []

    def document(rows, complete):
        rec = recommend(rows, a.tolerance) if complete else None
        return {
            "benchmark": "run time against error",
            "command": " ".join([sys.executable] + sys.argv),
            "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "complete": complete,
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                        "numba_threads": numba.get_num_threads(),
                        "python": platform.python_version()},
            "asefilm_version": asefilm.__version__,
            "model": asefilm.Parameters().to_dict(),  # the scenes' defaults
            "scene": a.scene, "cells": a.cells,
            "gel_extent_um": a.gel_extent if a.scene != "free" else None,
            "E_gel_Pa": a.E_gel if a.scene != "free" else None, "seeds": seeds,
            "dropped_seeds": dropped,
            "sample_interval_s": a.sample_interval, "grid_s": grid.tolist(),
            "n_cells_per_seed": n_grid[[all_seeds.index(k) for k in seeds]].tolist(),
            "error_from_cells": a.error_from_cells,
            "stress_divided_by_speedup": stress_c, "tolerance": a.tolerance,
            "floors": {k: ("%g x max |ref|" % RELATIVE_FLOOR if v is None else v)
                       for k, v in FLOORS.items()},
            "reference": {"setting": ref_s, "label": label(ref_s)},
            "check": {"setting": chk_s, "label": label(chk_s)} if chk_s else None,
            "noise_floor": rows[0]["ref_se"] if rows else None,
            "recommended": _recommended(rows, rec),
            "pareto_front": [rows[i]["label"] for i in pareto_front(rows)] if complete else [],
            "rows": rows,
        }

    for role, s in todo:
        runs = []
        for seed in seeds:
            r = run_one(s, a.scene, seed, grid, a.gel_extent, a.E_gel, stress_c, a.max_wall)
            print(f"  {label(s):<42} seed {seed}: {r['wall_s']:8.2f} s, {r['steps']:7d} steps"
                  f"  {r['status']}", flush=True)
            if role == "reference" and r["status"] != "ok":
                # a seed whose reference fails is left out of the whole study
                # (every row is compared seed by seed), not the study itself
                dropped.append({"seed": seed, "status": r["status"], "wall_s": r["wall_s"]})
                print(f"  seed {seed} dropped: its reference failed", flush=True)
                continue
            runs.append(r)
            if r["status"] != "ok":
                break
        if role == "reference":
            if not runs:
                raise SystemExit(f"the reference {label(s)} failed for every seed: "
                                 + "; ".join(f"seed {d['seed']}: {d['status']}"
                                             for d in dropped))
            seeds = [r["seed"] for r in runs]
            window = n_grid[[all_seeds.index(k) for k in seeds]].mean(axis=0) \
                >= a.error_from_cells
            ref_runs = runs
        status = next((r["status"] for r in runs if r["status"] != "ok"), "ok")
        row = dict(role=role, setting=s, label=label(s), status=status,
                   wall_s=float(np.mean([r["wall_s"] for r in runs])),
                   wall_s_per_seed=[r["wall_s"] for r in runs],
                   steps=int(round(np.mean([r["steps"] for r in runs]))),
                   evaluations=int(round(np.mean([r["evaluations"] for r in runs]))),
                   rejected=int(round(np.mean([r["rejected"] for r in runs]))))
        if status == "ok":
            _score(row, runs, ref_runs, window)
            row["series"] = {k: np.mean([r[k] for r in runs], axis=0).tolist()
                             for k in OBSERVABLES}
            row["aspect_ratio"] = float(np.mean([r["aspect_ratio"] for r in runs]))
            row["per_seed"] = {k: [r[k] for r in runs] for k in OBSERVABLES + ("aspect_ratio",)}
        else:
            row["max_error"] = math.nan
        rows.append(row)
        # the rows so far, so that a study stopped later keeps them
        out.write_text(json.dumps(document(rows, False), indent=1, default=float,
                                  allow_nan=True))

    front = pareto_front(rows)
    rec = recommend(rows, a.tolerance)
    ref_row = rows[0]
    print()
    print(table(rows, label(ref_s)))
    print("\nnoise floor (standard error of the reference's seed mean, %): "
          + ", ".join(f"{k} {_pct(ref_row['ref_se'][k], math.nan)}" for k in ALL_ERRORS))
    chk_row = next((r for r in rows if r["role"] == "check"), None)
    if chk_row is not None:
        print(f"convergence of the reference: {chk_row['label']} differs by at most "
              f"{_pct(chk_row['max_error'], math.nan)} %"
              if chk_row["status"] == "ok" else f"check {chk_row['label']}: {chk_row['status']}")
    if rec is not None:
        print(f"fastest setting with every error under {100 * a.tolerance:g} %: "
              f"{rows[rec]['label']} ({rows[rec]['wall_s']:.2f} s per run, reference "
              f"{ref_row['wall_s']:.2f} s)")
    else:
        print(f"no setting has every error under {100 * a.tolerance:g} %")
    doc = document(rows, True)
    out.write_text(json.dumps(doc, indent=1, default=float, allow_nan=True))
    print(f"\nwrote {out}")
    if not a.no_figure:
        png = out.with_suffix(".png")
        title = (f"{a.scene}, {a.cells} cells, {len(seeds)} seed(s); reference "
                 f"{label(ref_s)}")
        figure(rows, front, rec, a.tolerance, title, png)
        print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
