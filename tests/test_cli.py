"""The main job as a user runs it."""
import subprocess
import sys

import numpy as np
import pytest

from asefilm.cli import main


def test_run_writes_a_readable_trajectory_and_summary(tmp_path, capsys):
    out = tmp_path / "free.h5"
    assert main(["run", "--cells", "12", "--output", str(out), "--quiet",
                 "--interval", "50"]) == 0
    text = capsys.readouterr().out
    assert "cells        12" in text and "wall time" in text and "steps" in text
    from asefilm import read_frame
    from asefilm.analysis import open_trajectory
    last = read_frame(str(out), -1)
    assert len(last) == 12
    u = open_trajectory(str(out))
    assert u.trajectory.n_frames >= 2
    u.trajectory[-1]
    assert int(np.sum(u.trajectory.ts.data["valid"])) == 12
    # the same seed gives the same file contents
    out2 = tmp_path / "free2.h5"
    assert main(["run", "--cells", "12", "--output", str(out2), "--quiet",
                 "--interval", "50"]) == 0
    np.testing.assert_array_equal(read_frame(str(out2), -1).positions, last.positions)


def test_run_extxyz_and_errors(tmp_path, capsys):
    out = tmp_path / "free.xyz"
    assert main(["run", "--cells", "4", "--output", str(out), "--quiet"]) == 0
    from ase.io import read
    a = read(str(out))
    assert len(a) == 4 and "director" in a.arrays
    assert main(["run", "--cells", "4", "--output", str(out), "--quiet"]) == 2
    assert f"asefilm run: error: {str(out)!r} exists; pass --overwrite to replace it" in \
        capsys.readouterr().err
    assert main(["run", "--output", str(tmp_path / "x.txt")]) == 2
    assert main(["run", "--growth-speedup", "0.5", "--output", str(tmp_path / "y.h5")]) == 2
    with pytest.raises(SystemExit):
        main(["run", "--cells", "0"])


def test_help_documents_every_option():
    r = subprocess.run([sys.executable, "-m", "asefilm.cli", "run", "--help"],
                       capture_output=True, text=True)
    assert r.returncode == 0
    for opt in ("--cells", "--output", "--interval", "--seed", "--timestep", "--growth-speedup",
                "--no-noise", "--compression", "--max-time", "--quiet", "--overwrite"):
        assert opt in r.stdout


@pytest.mark.parametrize("option, value, message", [
    ("--seed", "-1", "argument --seed: expected a non-negative integer, got '-1'"),
    ("--seed", "1.5", "argument --seed: expected a non-negative integer, got '1.5'"),
    ("--timestep", "inf", "argument --timestep: expected a finite positive number, got 'inf'"),
    ("--max-time", "nan", "argument --max-time: expected a finite positive number, got 'nan'"),
])
def test_run_rejects_bad_numbers_with_a_usage_error(tmp_path, capsys, option, value, message):
    out = tmp_path / "bad.h5"
    with pytest.raises(SystemExit) as exc:
        main(["run", option, value, "--output", str(out), "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: asefilm run") and f"asefilm run: error: {message}\n" in err
    assert "Traceback" not in err and not out.exists()


@pytest.mark.parametrize("value", ["inf", "nan", "0.5"])
def test_run_growth_speedup_must_be_finite_and_at_least_1(tmp_path, capsys, value):
    out = tmp_path / "bad.h5"
    assert main(["run", "--growth-speedup", value, "--output", str(out), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"asefilm run: error: --growth-speedup must be finite "
                                       f"and >= 1, got {float(value)}\n")
    assert not out.exists()
