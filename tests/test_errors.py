"""Bad input gives a clear error before any work is done."""
import numpy as np
import pytest

from asefilm import BiofilmCalculator, make_cells


def test_make_cells_rejects_bad_arrays():
    with pytest.raises(ValueError, match=r"^positions must have shape \(N, 3\), got \(2, 2\)$"):
        make_cells([[0, 0], [1, 1]], [[1, 0, 0]] * 2, 1.0)
    with pytest.raises(ValueError, match=r"^directors must have shape \(2, 3\), got \(1, 3\)$"):
        make_cells([[0, 0, 0], [1, 1, 1]], [[1, 0, 0]], 1.0)
    with pytest.raises(ValueError, match=r"^positions must be finite; entry \(1, 2\) is nan$"):
        make_cells([[0, 0, 0], [1, 1, np.nan]], [[1, 0, 0]] * 2, 1.0)
    with pytest.raises(ValueError, match=r"^directors must be non-zero vectors; director 1 is "
                                         r"\[0.0, 0.0, 0.0\] \(norm 0\)$"):
        make_cells([[0, 0, 0], [1, 1, 1]], [[1, 0, 0], [0, 0, 0]], 1.0)
    with pytest.raises(ValueError, match=r"^lengths must have shape \(2,\), got \(3,\)$"):
        make_cells([[0, 0, 0], [1, 1, 1]], [[1, 0, 0]] * 2, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"^lengths must be finite and >= 0 um; length 0 is -1.0$"):
        make_cells([[0, 0, 0], [1, 1, 1]], [[1, 0, 0]] * 2, [-1.0, 2.0])


def test_calculator_rejects_bad_state_and_computes_nothing():
    atoms = make_cells([[0, 0, 0], [0, 1.5, 0]], [[1, 0, 0]] * 2, 2.0)
    calc = BiofilmCalculator()
    atoms.calc = calc
    atoms.positions[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"^positions must be finite; agent 1 is at \[nan, 1.5, 0.0\]$"):
        atoms.get_forces()
    assert calc.stats["calls"] == 0 and "forces" not in calc.results
    atoms.positions[1, 0] = 0.0
    atoms.arrays["director"][0] = [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"^cell directors must be unit vectors; agent 0 has "
                                         r"\[0.0, 0.0, 0.0\] \(norm 0\)$"):
        atoms.get_forces()
    atoms.arrays["director"][0] = [1.0, 0.0, 0.0]
    del atoms.arrays["length"]
    with pytest.raises(ValueError, match=r"^atoms lacks the per-agent array 'length'"):
        atoms.get_forces()
    assert calc.stats["calls"] == 0


def test_calculator_rejects_bad_settings():
    with pytest.raises(ValueError, match=r"^skin must be in \(0, 2R\] = \(0, 1.6\] um, got -0.1$"):
        BiofilmCalculator(skin=-0.1)
    with pytest.raises(ValueError, match=r"^terms \['gel'\] unknown; allowed: \['cell_cell', "
                                         r"'cell_gel', 'gel_bonds', 'gel_angles', "
                                         r"'cell_substrate', 'gel_substrate'\]$"):
        BiofilmCalculator(terms=("gel",))
    with pytest.raises(ValueError, match=r"^terms 'gel_bonds' and 'gel_angles' need a gel network: "
                                         r"pass gel=asefilm.gel.prepare_gel\(...\)$"):
        BiofilmCalculator(terms=("cell_cell", "gel_bonds"))
    with pytest.raises(TypeError, match=r"^params must be asefilm.Parameters, got dict$"):
        BiofilmCalculator({"R": 1.0})


def test_nan_after_valid_start_is_caught():
    atoms = make_cells([[0, 0, 0], [0, 1.5, 0]], [[1, 0, 0]] * 2, 2.0)
    atoms.calc = BiofilmCalculator()
    atoms.get_forces()
    p = atoms.positions.copy()
    p[0, 1] = np.inf
    atoms.positions = p
    with pytest.raises(ValueError, match=r"^positions must be finite; agent 0 is at \[0.0, inf, 0.0\]$"):
        atoms.get_forces()


@pytest.mark.parametrize("kw, exc, msg", [
    ({"seed": -1}, ValueError, r"seed must be a non-negative int, got -1"),
    ({"seed": 1.5}, TypeError, r"seed must be an int, got 1.5"),
    ({"seed": True}, TypeError, r"seed must be an int, got True"),
    ({"seed": None}, TypeError, r"seed must be an int, got None"),
    ({"time": float("nan")}, ValueError, r"time must be finite \(s\), got nan"),
    ({"time": float("inf")}, ValueError, r"time must be finite \(s\), got inf"),
    ({"time": "1"}, TypeError, r"time must be a real number \(s\), got '1'"),
    ({"cell_ids": [0.7]}, ValueError, r"cell_ids must be integers; entry 0 is 0.7"),
    ({"parent_ids": [-7]}, ValueError, r"parent_ids must be >= -1 \(-1: a founder\); "
                                       r"entry 0 is -7"),
    ({"parent_ids": [0]}, ValueError, r"parent_ids must differ from the cell's own id; "
                                      r"cell 0 \(cell_id 0\) has parent_id 0"),
    ({"parent_ids": [np.nan]}, ValueError, r"parent_ids must be integers; entry 0 is nan"),
    ({"growth_rates": [1e-4, 2e-4]}, ValueError,
     r"growth_rates must be a scalar or have shape \(1,\), got \(2,\)"),
])
def test_make_cells_rejects_bad_seed_time_ids_and_rates(kw, exc, msg):
    with pytest.raises(exc, match="^" + msg + "$"):
        make_cells([[0, 0, 0]], [[1, 0, 0]], 1.0, **kw)


def test_make_cells_accepts_numpy_seeds_and_integral_ids():
    a = make_cells([[0, 0, 0], [0, 2, 0]], [[1, 0, 0]] * 2, 1.0, seed=np.int64(3),
                   cell_ids=np.array([4.0, 5.0]), parent_ids=[-1, 4], time=np.float32(2.5))
    b = make_cells([[0, 0, 0], [0, 2, 0]], [[1, 0, 0]] * 2, 1.0, seed=3)
    np.testing.assert_array_equal(a.arrays["growth_rate"], b.arrays["growth_rate"])
    assert a.arrays["cell_id"].tolist() == [4, 5] and a.arrays["parent_id"].tolist() == [-1, 4]
    assert a.info["time"] == 2.5 and a.arrays["birth_time"].tolist() == [2.5, 2.5]
    assert make_cells([[0, 0, 0]], [[1, 0, 0]], 1.0, growth_rates=1e-4).arrays[
        "growth_rate"].tolist() == [1e-4]
