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
