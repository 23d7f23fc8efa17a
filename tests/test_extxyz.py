"""Extended XYZ export: quaternion and tensor conventions, ase.io round trip."""
import re

import numpy as np
import pytest
from ase.io import read, write

from asefilm import make_cells, write_extxyz
from asefilm.extxyz import (director_to_quaternion, ovito_stress, quaternion_to_matrix,
                            stress_from_ovito)

H = np.sqrt(0.5)


@pytest.mark.parametrize("n, q", [
    ([0, 0, 1], [0, 0, 0, 1]),          # identity
    ([1, 0, 0], [0, H, 0, H]),          # +90 deg about y takes z to x
    ([0, 1, 0], [-H, 0, 0, H]),         # -90 deg about x takes z to y
    ([0, 0, -1], [1, 0, 0, 0]),         # half turn about x
    ([0, 0, 0], [0, 0, 0, 1]),          # sphere
    ([0, 0, 2.5], [0, 0, 0, 1]),        # normalised first
])
def test_quaternion_hand_cases(n, q):
    # one ulp of 1/sqrt(2) from normalising (1, 1)/sqrt(2)
    np.testing.assert_allclose(director_to_quaternion([n])[0], q, rtol=0, atol=2.3e-16)


def test_quaternion_rotates_z_onto_director():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    n[0] = [0, 0, -1 + 1e-9]
    n[0] /= np.linalg.norm(n[0])
    q = director_to_quaternion(n)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15)
    R = quaternion_to_matrix(q)
    np.testing.assert_allclose(R @ [0, 0, 1], n, rtol=0, atol=1e-7)
    np.testing.assert_allclose(R[1:] @ [0, 0, 1], n[1:], rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3),
                               R.shape), atol=1e-14)
    # shortest rotation: the rotation axis is perpendicular to z and n
    np.testing.assert_allclose(q[1:, 2], 0.0, atol=0)
    with pytest.raises(ValueError, match=re.escape("directors must have shape (N, 3), "
                                                   "got (2, 2)")):
        director_to_quaternion(np.zeros((2, 2)))


def test_ovito_tensor_order():
    s = np.array([[1.0, 4.0, 5.0], [4.0, 2.0, 6.0], [5.0, 6.0, 3.0]])
    assert ovito_stress(s).tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    a = s.copy()
    a[1, 0] = 0.0  # asymmetric: the symmetric part is written
    assert ovito_stress(a).tolist() == [1.0, 2.0, 3.0, 2.0, 5.0, 6.0]
    rng = np.random.default_rng(2)
    t = rng.normal(size=(7, 3, 3))
    t = t + np.swapaxes(t, 1, 2)
    np.testing.assert_array_equal(stress_from_ovito(ovito_stress(t)), t)


def _frames():
    rng = np.random.default_rng(0)
    frames, stresses = [], []
    for k in range(3):
        n = 4 + k
        a = make_cells(rng.normal(size=(n, 3)) * 5, rng.normal(size=(n, 3)),
                       rng.uniform(0, 3, n), cell_ids=np.arange(n) + 10 * k,
                       parent_ids=np.full(n, 7), time=12.5 * k, seed=k)
        a.info["step"] = 100 * k
        a.info["scene"] = "free_growth"
        a.info["seed"] = k
        frames.append(a)
        stresses.append(rng.normal(size=(n, 3, 3)) * 1e3)
    return frames, stresses


def test_round_trip_through_ase(tmp_path):
    frames, stresses = _frames()
    p = str(tmp_path / "cells.xyz")
    write_extxyz(p, frames, stresses=stresses)
    back = read(p, index=":")
    assert len(back) == 3
    for a, b, s in zip(frames, back, stresses):
        np.testing.assert_array_equal(b.positions, a.positions)
        assert b.get_chemical_symbols() == ["C"] * len(a)
        np.testing.assert_array_equal(b.arrays["director"], a.arrays["director"])
        np.testing.assert_array_equal(b.arrays["length"], a.arrays["length"])
        np.testing.assert_array_equal(b.arrays["Radius"], a.arrays["radius"])
        np.testing.assert_array_equal(b.arrays["id"], a.arrays["cell_id"])
        np.testing.assert_array_equal(b.arrays["parent_id"], a.arrays["parent_id"])
        np.testing.assert_array_equal(b.arrays["StressTensor"], ovito_stress(s))
        np.testing.assert_array_equal(b.arrays["Orientation"],
                                      director_to_quaternion(a.arrays["director"]))
        R, L = a.arrays["radius"], a.arrays["length"]
        np.testing.assert_array_equal(b.arrays["AsphericalShape"],
                                      np.c_[R, R, L / 2 + R])
        assert b.info["time"] == a.info["time"] and b.info["step"] == a.info["step"]
        assert b.info["scene"] == "free_growth" and b.info["seed"] == a.info["seed"]
        assert not b.pbc.any()
    # ase.io.write of what was read keeps every column (to ASE's own 8 decimals)
    q = str(tmp_path / "again.xyz")
    write(q, back, format="extxyz")
    again = read(q, index=":")
    for b, c in zip(back, again):
        assert set(c.arrays) == set(b.arrays)
        for k in b.arrays:
            np.testing.assert_allclose(c.arrays[k], b.arrays[k], rtol=0, atol=5.1e-9)


def test_append_and_single_frame(tmp_path):
    frames, stresses = _frames()
    p = str(tmp_path / "a.xyz")
    write_extxyz(p, frames[0])
    write_extxyz(p, frames[1], stresses=stresses[1], append=True)
    back = read(p, index=":")
    assert [len(b) for b in back] == [4, 5]
    assert "StressTensor" not in back[0].arrays and "StressTensor" in back[1].arrays


def test_gel_spheres_and_stress_array(tmp_path):
    a = make_cells([[0, 0, 0], [3, 0, 0]], [[1, 0, 0], [1, 0, 0]], [2.0, 0.0])
    a.arrays["species"][1] = 1
    a.arrays["director"][1] = 0.0
    a.set_chemical_symbols(["C", "O"])
    s = np.zeros((2, 3, 3))
    s[0] = np.diag([-1.0, -2.0, -3.0])
    a.new_array("stress", s)
    p = str(tmp_path / "g.xyz")
    write_extxyz(p, a)
    b = read(p)
    assert b.get_chemical_symbols() == ["C", "O"]
    np.testing.assert_allclose(b.arrays["Orientation"], [[0, H, 0, H], [0, 0, 0, 1]],
                               rtol=0, atol=2.3e-16)
    np.testing.assert_array_equal(b.arrays["AsphericalShape"],
                                  [[0.8, 0.8, 1.8], [0.8, 0.8, 0.8]])
    assert b.arrays["StressTensor"][0].tolist() == [-1, -2, -3, 0, 0, 0]


def test_from_trajectory_frame(tmp_path):
    from asefilm import H5MDWriter, OverdampedDynamics, read_frame, scenes
    atoms = scenes.free_growth(seed=1)
    dyn = OverdampedDynamics(atoms, timestep=0.5, seed=1, growth_speedup=100)
    p = str(tmp_path / "r.h5")
    with H5MDWriter(p, dyn, dtype="float64") as w:
        dyn.attach(w, interval=5)
        dyn.run(10)
        want = dyn.get_stresses()
    f = read_frame(p, -1, stress=True)
    q = str(tmp_path / "r.xyz")
    write_extxyz(q, f)
    np.testing.assert_array_equal(read(q).arrays["StressTensor"], ovito_stress(want))


def test_errors(tmp_path):
    frames, stresses = _frames()
    p = str(tmp_path / "e.xyz")
    bad = frames[0].copy()
    del bad.arrays["length"]
    with pytest.raises(ValueError, match="^" + re.escape(
            "frame 0 lacks the per-agent array 'length'; build agents with "
            "asefilm.make_cells or read them with asefilm.read_frame") + "$"):
        write_extxyz(p, bad)
    with pytest.raises(ValueError, match="^" + re.escape(
            "stress of frame 1 must have shape (5, 3, 3) Pa, got (4, 3, 3)") + "$"):
        write_extxyz(p, frames[:2], stresses=[stresses[0], stresses[0]])
    with pytest.raises(ValueError, match="^" + re.escape(
            "stresses must hold one (N, 3, 3) array per frame: got 1 for 3 frames") + "$"):
        write_extxyz(p, frames, stresses=stresses[:1])
    with pytest.raises(TypeError, match="^" + re.escape(
            "atoms_or_frames must be ase.Atoms or a sequence of them; item 1 is int") + "$"):
        write_extxyz(p, [frames[0], 3])
    with pytest.raises(TypeError, match="^" + re.escape(
            "path must be a str or os.PathLike, got int") + "$"):
        write_extxyz(3, frames)


@pytest.mark.parametrize("scene", ["", "two words", 'q"uote', "back\\slash", 'a\\"b"\\',
                                   "1", "2.5", "1 2", "T", "x=y", "[1, 2]", "{a}", "'single'",
                                   "_JSON 3", "tab\tand\nnewline"])
def test_info_strings_round_trip_exactly(tmp_path, scene):
    frames, _ = _frames()
    a = frames[1]
    a.info["scene"] = scene
    p = str(tmp_path / "s.xyz")
    write_extxyz(p, [a, frames[2]])
    back = read(p, index=":")
    assert len(back) == 2 and len(back[0]) == len(a)
    assert type(back[0].info["scene"]) is str and back[0].info["scene"] == scene
    # the pairs after the string are unaffected
    assert back[0].info["seed"] == 1 and back[0].info["time"] == 12.5
    assert back[1].info["scene"] == "free_growth"


@pytest.mark.parametrize("t", [0.0, 3.0, -2.0, 1e16, 0.1, 1 / 3, 5e-324, np.float64(7.0),
                               np.float32(0.1)])
def test_info_floats_read_back_as_exact_floats(tmp_path, t):
    frames, _ = _frames()
    a = frames[0]
    a.info["time"] = t
    p = str(tmp_path / "t.xyz")
    write_extxyz(p, a)
    b = read(p)
    assert isinstance(b.info["time"], float) and b.info["time"] == float(t)
    assert isinstance(b.info["step"], (int, np.integer))
