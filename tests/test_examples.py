"""The example scripts run as a user runs them (tiny sizes)."""
import pathlib
import subprocess
import sys

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def run(script, *args, cwd):
    return subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_sandwiched_example_grows_writes_and_reads_back(tmp_path):
    from asefilm.h5md import count_frames, read_frame
    out = run("grow_sandwiched.py", "--cells", "2", "--gel-extent", "10", "--height", "8",
              "--moduli", "300", "--report", "1", "--outdir", str(tmp_path), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "sandwiched-300Pa" in out.stdout and "cells" in out.stdout
    assert "  sandwiched-300Pa: 2 cells  t = " in out.stdout  # the progress line
    path = str(tmp_path / "sandwiched-300Pa.h5")
    assert count_frames(path) >= 2
    assert sum(read_frame(path, -1).arrays["species"] == 0) >= 2
    assert (tmp_path / "sandwiched-300Pa-final.xyz").stat().st_size > 0


def test_example_report_is_checked(tmp_path):
    out = run("grow_embedded.py", "--report", "-5", "--outdir", str(tmp_path), cwd=tmp_path)
    assert out.returncode == 2
    assert "--report must be a number of cells >= 0" in out.stderr and "'-5'" in out.stderr


@pytest.mark.parametrize("bad", ["soft", "50", "300,2e5", "", "300,300.0001"])
def test_example_moduli_are_checked(tmp_path, bad):
    out = run("grow_embedded.py", "--moduli", bad, "--outdir", str(tmp_path), cwd=tmp_path)
    assert out.returncode == 2
    assert "--moduli must be" in out.stderr


def test_example_max_wall_stops_and_saves(tmp_path):
    from asefilm.h5md import count_frames
    out = run("grow_sandwiched.py", "--cells", "500", "--gel-extent", "10", "--height", "8",
              "--moduli", "300", "--max-wall", "1e-6", "--outdir", str(tmp_path), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "(stopped early: wall-time limit of 1e-06 s)" in out.stdout
    assert count_frames(str(tmp_path / "sandwiched-300Pa.h5")) == 2  # the start and step 1
    assert (tmp_path / "sandwiched-300Pa-final.xyz").stat().st_size > 0


@pytest.mark.parametrize("bad", ["0", "-3", "soon", "inf"])
def test_example_max_wall_is_checked(tmp_path, bad):
    out = run("grow_embedded.py", "--max-wall", bad, "--outdir", str(tmp_path), cwd=tmp_path)
    assert out.returncode == 2
    assert "--max-wall must be a positive number of seconds" in out.stderr


def test_example_ctrl_c_stops_after_the_step_and_saves(tmp_path):
    import signal
    from asefilm.h5md import read_frame
    proc = subprocess.Popen([sys.executable, str(EXAMPLES / "grow_sandwiched.py"), "--cells",
                             "500", "--gel-extent", "10", "--height", "8", "--moduli", "300",
                             "--report", "1", "--outdir", str(tmp_path)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()  # the first progress line: the run is stepping
        assert "sandwiched-300Pa: 1 cells" in first, first + proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "interrupted; stopping after this step" in rest
    assert "(stopped early: interrupted)" in rest
    atoms = read_frame(str(tmp_path / "sandwiched-300Pa.h5"), -1)
    assert atoms.info["step"] >= 1
    assert (tmp_path / "sandwiched-300Pa-final.xyz").stat().st_size > 0
