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
