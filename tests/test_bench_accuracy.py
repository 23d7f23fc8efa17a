"""Error metric and bookkeeping of the run-time-against-error benchmark."""
import importlib.util
import math
import pathlib

import numpy as np
import pytest

from asefilm import Parameters, make_cells
from asefilm.agents import CELL

_PATH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "bench_accuracy.py"
_spec = importlib.util.spec_from_file_location("bench_accuracy", _PATH)
ba = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ba)


def test_series_error_is_largest_relative_difference_of_seed_means():
    ref = np.array([[1.0, 2.0, 4.0], [3.0, 2.0, 4.0]])  # mean 2, 2, 4
    x = np.array([[2.0, 2.5, 4.0], [3.0, 2.5, 5.0]])    # mean 2.5, 2.5, 4.5
    err, noise, ref_se = ba.series_error(x, ref, np.ones(3, bool), floor=0.0)
    assert err == pytest.approx(0.25)  # 0.5/2 at the first two times, 0.5/4 at the last
    # paired differences (1, 0), (0.5, 0.5), (0, 1): largest std/sqrt(2) is 0.5, / 2
    assert noise == pytest.approx(0.25)
    # reference spread at t0: std(1, 3) = sqrt(2), / sqrt(2) seeds / mean 2
    assert ref_se == pytest.approx(0.5)


def test_series_error_window_floor_and_nan():
    ref = np.array([[0.0, 0.01, 1.0, np.nan]])
    x = np.array([[5.0, 0.02, 1.1, 0.0]])
    window = np.array([False, True, True, True])
    err, noise, ref_se = ba.series_error(x, ref, window, floor=0.1)
    # t0 outside the window, t3 not finite in the reference; t1: 0.01/0.1, t2: 0.1/1
    assert err == pytest.approx(0.1)
    assert math.isnan(noise) and math.isnan(ref_se)  # one seed: no standard error
    assert all(math.isnan(v) for v in ba.series_error(x, ref, np.zeros(4, bool), 0.1))


def test_final_error_relative_to_reference_mean():
    err, noise, ref_se = ba.final_error([2.2, 1.8, 2.3], [2.0, 2.0, 2.0])
    assert err == pytest.approx(abs(np.mean([2.2, 1.8, 2.3]) - 2.0) / 2.0)
    assert noise == pytest.approx(np.std([0.2, -0.2, 0.3], ddof=1) / math.sqrt(3) / 2.0)
    assert ref_se == 0.0


def _tail_critical(stat, level=0.95):
    """Smallest value whose upper tail (values at or above it) is at most 1 - level."""
    stat = np.sort(stat)
    return min(v for v in stat if np.mean(stat >= v) <= 1 - level)


def test_flip_resolution_is_the_exact_critical_value_of_the_error():
    # six seeds, one time, differences +-1 with mean 0: all 64 sign vectors
    # give |2B - 6|/6 with B ~ Binomial(6, 1/2), and the observed 0 is
    # reached by every one
    d = np.array([[1.0], [-1.0], [1.0], [-1.0], [1.0], [-1.0]])
    res, p = ba.flip_resolution(d, 1.0)
    k = np.arange(64)[:, None] >> np.arange(6) & 1
    stat = np.abs(6 - 2 * k.sum(axis=1)) / 6
    assert res == pytest.approx(_tail_critical(stat)) == pytest.approx(1.0)  # 2/64 at |B-3| = 3
    assert p == 1.0
    # the scale divides; a second, larger column makes the maximum over times
    res2, _ = ba.flip_resolution(np.column_stack([d[:, 0], 3 * d[:, 0]]), np.array([2.0, 1.0]))
    assert res2 == pytest.approx(3 * res)
    # every difference +1: only the identity and its negative reach the observed 1
    assert ba.flip_resolution(np.ones((6, 1)), 1.0) == (pytest.approx(res), pytest.approx(2 / 64))


@pytest.mark.parametrize("n", [6, 7, 8, 9, 10, 11, 12, 13])
def test_flip_resolution_resolved_exactly_when_p_is_at_most_5_percent(n):
    # the error is at or above the critical value if and only if p <= 0.05,
    # for enumerated (n <= 12) and drawn (n = 13 > 4096 sign vectors) flips
    rng = np.random.default_rng(n)
    for trial in range(200):
        d = rng.standard_normal((n, 3)) + rng.uniform(0, 1.5)
        res, p = ba.flip_resolution(d, 1.0)
        err = np.max(np.abs(d.mean(axis=0)))
        assert (err >= res * (1 - 1e-12)) == (p <= 0.05 + 1e-12), (trial, err, res, p)
        assert p >= 1 / min(2 ** n, ba.RESOLUTION_FLIPS)  # the identity counts


def test_flip_resolution_seeded_draws_bias_and_few_seeds():
    rng = np.random.default_rng(3)
    biased = 1.0 + 0.1 * rng.standard_normal((20, 8))  # 2^20 > flips: drawn, seeded
    res, p = ba.flip_resolution(biased, 1.0)
    err = np.max(np.abs(biased.mean(axis=0)))
    assert p == pytest.approx(1 / ba.RESOLUTION_FLIPS) and err > res  # only the identity
    assert ba.flip_resolution(biased, 1.0) == (res, p)  # same seed, same draws
    # the maximum over times: more independent times, a larger resolution
    noise = rng.standard_normal((12, 40))
    assert ba.flip_resolution(noise, 1.0)[0] > ba.flip_resolution(noise[:, :1], 1.0)[0]
    # fewer than 6 seeds (5 cannot reach p <= 0.05), non-finite data or scale: not defined
    assert all(math.isnan(v) for v in ba.flip_resolution(np.ones((5, 3)), 1.0))
    assert all(math.isnan(v) for v in ba.flip_resolution(np.full((6, 1), np.nan), 1.0))
    assert all(math.isnan(v) for v in ba.flip_resolution(np.ones((6, 1)), math.nan))
    assert all(math.isnan(v) for v in ba.flip_resolution(np.ones((6, 1)), 0.0))


def test_rescore_reproduces_row_errors(tmp_path, capsys):
    import json
    rng = np.random.default_rng(0)
    T, S = 6, 6
    window = np.array([False, True, True, True, True, True])

    def runs(bias):
        out = []
        for s in range(S):
            r = {k: (1.0 + bias + 0.1 * rng.standard_normal(T)).tolist() for k in ba.OBSERVABLES}
            r["aspect_ratio"] = 2.0 + bias + 0.1 * rng.standard_normal()
            out.append(r)
        return out
    ref, other = runs(0.0), runs(0.3)
    direct = ba.row_errors(other, ref, window)
    rows = []
    for role, rr in (("reference", ref), ("setting", other)):
        rows.append(dict(role=role, label=role, status="ok", wall_s=1.0, steps=1, evaluations=1,
                         setting={},
                         per_seed={k: [r[k] for r in rr] for k in ba.ALL_ERRORS}))
    path = tmp_path / "acc.json"
    path.write_text(json.dumps({"n_cells_per_seed": [[1, 9, 9, 9, 9, 9]] * S,
                                "error_from_cells": 8, "rows": rows}))
    assert ba.main(["--rescore", str(path)]) == 0
    doc = json.loads(path.read_text())
    row = doc["rows"][1]
    for name, got in zip(("errors", "noise", "ref_se", "floors", "errors_time_mean",
                          "resolution", "p_value"), direct):
        for k in got:
            assert row[name][k] == pytest.approx(got[k], nan_ok=True)
    assert row["p_value"]["S"] == pytest.approx(2 / 64)  # the bias beyond every seed's spread
    assert "sign-flip" in capsys.readouterr().out


def _row(label, wall, err, role="setting", status="ok"):
    errors = {k: err for k in ba.ALL_ERRORS}
    return dict(label=label, wall_s=wall, max_error=err, errors=errors, role=role,
                status=status, setting={"scheme": "adaptive"})


def test_pareto_front_and_recommendation():
    rows = [_row("ref", 100.0, 0.0, role="reference"), _row("a", 1.0, 0.3),
            _row("b", 2.0, 0.04), _row("c", 3.0, 0.06), _row("d", 5.0, 0.01),
            _row("e", 0.5, math.nan, status="unstable: ...")]
    assert [rows[i]["label"] for i in ba.pareto_front(rows)] == ["a", "b", "d", "ref"]
    assert rows[ba.recommend(rows, 0.05)]["label"] == "b"
    assert ba.recommend(rows, 0.001) is None  # the reference itself is never recommended


def test_parse_setting_checks_names_and_values():
    s = ba.parse_setting("implicit:timestep=10,ftol=1e-6,growth_speedup=1")
    assert s == dict(scheme="implicit", timestep=10.0, ftol=1e-6, maxiter=500, growth_speedup=1.0,
                     max_displacement=0.0, far_field=0.0, gel_factor=0.0)
    assert ba.label(s) == "implicit c=1 dt=10 ftol=1e-06"
    f = ba.parse_setting("implicit:timestep=10,far_field=0.2")
    assert f["far_field"] == 0.2 and ba.label(f).endswith(" ff=0.2")
    g = ba.parse_setting("implicit:timestep=10,gel_factor=1e-3")
    assert g["gel_factor"] == 1e-3 and ba.label(g).endswith(" gel x0.001")
    with pytest.raises(ValueError, match=r"^unknown key\(s\) \['safety'\] for scheme 'heun'; "
                                         r"allowed: \['timestep', 'atol', 'rtol', "
                                         r"'growth_speedup', 'far_field', 'gel_factor'\]$"):
        ba.parse_setting("heun:safety=0.5")
    with pytest.raises(ValueError, match=r"^scheme must be one of \['adaptive', 'euler', 'heun', "
                                         r"'implicit'\], got 'rk4'$"):
        ba.parse_setting("rk4:timestep=1")
    with pytest.raises(ValueError, match=r"^setting 'euler:timestep=fast': value of 'timestep' "
                                         r"is not a number: 'fast'$"):
        ba.parse_setting("euler:timestep=fast")


def _grow(seed, dts):
    """Grow one founder over the steps ``dts`` (s); returns {lineage: (rate, length)}."""
    p = Parameters()
    cells = make_cells([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [p.L0], p, seed=seed)
    g = ba.LineageGrowth(p, seed, cells)
    t = 0.0
    for dt in dts:
        g(cells, t, dt)
        t += dt
    assert np.all(cells.arrays["species"] == CELL)
    ids = cells.arrays["cell_id"]
    assert sorted(g.lineage) == sorted(ids.tolist())
    return {g.lineage[int(c)]: (cells.arrays["growth_rate"][i], cells.arrays["length"][i])
            for i, c in enumerate(ids)}


def test_lineage_growth_is_independent_of_the_step():
    # one 5-doubling step (the divisions are processed depth first from one
    # work list, so ids and draw order differ) against 300 small steps
    # (chronological order): every cell of the same lineage has the same
    # growth rate and, by exact exponential growth, the same length
    coarse = _grow(3, [13500.0])
    fine = _grow(3, [45.0] * 300)
    assert len(coarse) > 16
    assert coarse.keys() == fine.keys()
    for k in coarse:
        assert coarse[k][0] == fine[k][0]
        assert coarse[k][1] == pytest.approx(fine[k][1], abs=1e-9)
    other = _grow(4, [13500.0])
    common = coarse.keys() & other.keys()
    assert all(coarse[k][0] != other[k][0] for k in common)


def test_a_seed_whose_reference_fails_is_dropped_and_rows_are_written(tmp_path, monkeypatch):
    import json
    T = 5
    ref_s = ba.parse_setting(ba.REFERENCES["free"][0])
    calls = []

    def fake_run(setting, scene, seed, grid, *args):
        calls.append((setting == ref_s, seed))
        out = dict(seed=seed, wall_s=1.0, steps=1, evaluations=1, rejected=0, status="ok")
        if setting == ref_s and seed == 1:
            out["status"] = "timed out after 1 s at t = 3 s"
            return out
        bias = 0.0 if setting == ref_s else 0.2
        out.update({k: [1.0 + bias + 0.01 * seed] * T for k in ba.OBSERVABLES},
                   aspect_ratio=2.0 + bias)
        return out

    monkeypatch.setattr(ba, "run_one", fake_run)
    monkeypatch.setattr(ba, "warm_up", lambda *a: None)
    monkeypatch.setattr(ba, "growth_horizon", lambda scene, seeds, *a: (
        270.0 * np.arange(T), np.tile([1.0, 2, 4, 8, 16], (len(seeds), 1))))
    out = tmp_path / "acc.json"
    written = []
    write = pathlib.Path.write_text

    def spy(self, text, *a, **k):
        written.append(json.loads(text)["complete"])
        return write(self, text, *a, **k)
    monkeypatch.setattr(pathlib.Path, "write_text", spy)
    assert ba.main(["--scene", "free", "--cells", "16", "--seeds", "3", "--no-presets",
                    "--check", "none", "--setting", "adaptive:growth_speedup=1e4",
                    "--no-figure", "--output", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["seeds"] == [0, 2] and doc["complete"]
    assert doc["dropped_seeds"][0]["seed"] == 1
    assert "timed out" in doc["dropped_seeds"][0]["status"]
    assert len(doc["n_cells_per_seed"]) == 2
    # the other settings are run on the kept seeds only
    assert calls == [(True, 0), (True, 1), (True, 2), (False, 0), (False, 2)]
    assert written == [False, False, True]  # after each row, then the whole
    row = doc["rows"][1]
    assert row["errors"]["S"] == pytest.approx(0.2 / 1.01)
    assert len(row["per_seed"]["S"]) == 2


def test_a_reference_failing_for_every_seed_stops_the_study(tmp_path, monkeypatch):
    monkeypatch.setattr(ba, "run_one", lambda setting, scene, seed, *a: dict(
        seed=seed, wall_s=1.0, steps=1, evaluations=1, rejected=0, status="unstable: x"))
    monkeypatch.setattr(ba, "warm_up", lambda *a: None)
    monkeypatch.setattr(ba, "growth_horizon", lambda scene, seeds, *a: (
        270.0 * np.arange(3), np.tile([1.0, 2, 4], (len(seeds), 1))))
    with pytest.raises(SystemExit, match="failed for every seed: seed 0: unstable"):
        ba.main(["--scene", "free", "--cells", "4", "--seeds", "2", "--no-presets",
                 "--check", "none", "--no-figure", "--output", str(tmp_path / "a.json")])
