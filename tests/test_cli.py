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
