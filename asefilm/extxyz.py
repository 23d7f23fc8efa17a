"""Extended XYZ export for OVITO (and anything that reads ``ase.io`` extxyz).

Columns written, one line per agent (``Properties=`` of the comment line):

==================  ===  ===========================================================
column              n    meaning
==================  ===  ===========================================================
``species``         1    ``C`` rod cell, ``O`` gel sphere (OVITO: Particle Type)
``pos``             3    centre, um (OVITO: Position)
``id``              1    cell id, -1 for gel (OVITO: Particle Identifier)
``parent_id``       1    id of the mother
``director``        3    unit rod axis (zero for spheres)
``length``          1    cylinder length L, um
``Radius``          1    radius R, um (OVITO: Radius)
``Orientation``     4    unit quaternion x, y, z, w (OVITO: Orientation.X/Y/Z/W)
``AsphericalShape`` 3    R, R, L/2 + R, um (OVITO: Aspherical Shape.X/Y/Z)
``StressTensor``    6    XX, YY, ZZ, XY, XZ, YZ, Pa (OVITO: Stress Tensor)
==================  ===  ===========================================================

Conventions:

- ``Orientation`` is the unit quaternion ``q = (x, y, z, w)``, ``w`` the
  scalar part, OVITO's component order (Shoemake's notation), of the
  shortest rotation that takes the particle's local z axis onto the
  director: ``q = (z x n, 1 + z.n)`` normalised, i.e. a rotation by
  ``acos(n_z)`` about ``z x n``; for ``n = -z`` it is the half turn about
  x, ``(1, 0, 0, 0)``; spheres (zero director) get ``(0, 0, 0, 1)``.
  OVITO's ellipsoid, cylinder and spherocylinder shapes have their axis
  along local z, so the rods appear along their directors.
- ``AsphericalShape`` is ``(R, R, L/2 + R)``, the half-extents of the
  spherocylinder along its local x, y, z axes: with OVITO's *Ellipsoid*
  shape these are the semi-axes of the ellipsoid that spans the rod from
  cap to cap; a sphere (L = 0) gets ``(R, R, R)``.  The cylinder length
  itself is in the ``length`` column for other shape conventions.
- ``StressTensor`` is the symmetric stress in OVITO's component order
  ``XX YY ZZ XY XZ YZ`` (not ASE's Voigt order ``xx yy zz yz xz xy``),
  positive in tension, Pa.

The column names use OVITO's standard property names with the spaces
removed; OVITO's XYZ reader maps ``pos``, ``species``, ``id`` and ``Radius``
by itself, and the file column mapping dialog assigns the others if an
OVITO version does not map them automatically.  Floats are written with 17
significant digits, so ``ase.io.read`` gives back the exact float64 values.
The comment line carries ``time``, ``step``, ``scene`` and ``seed`` where
``atoms.info`` has them: floats as Python's round-trip ``repr`` (``0.0``, so
they read back as floats), strings quoted with ``"`` and ``\\`` escaped, and
strings that ASE would read as something else (empty, numbers, ``T``/``F``,
line breaks) as ASE's ``_JSON "..."`` values, so ``ase.io.read`` gives back
the exact strings.
"""
from __future__ import annotations

import json
import os

import numpy as np
from ase import Atoms
from ase.io.extxyz import key_val_str_to_dict

__all__ = ["write_extxyz", "director_to_quaternion", "quaternion_to_matrix",
           "ovito_stress", "stress_from_ovito"]

_NEEDED = ("director", "length", "radius", "cell_id")


def director_to_quaternion(directors):
    """Unit quaternions ``(x, y, z, w)`` rotating the z axis onto each director.

    Parameters
    ----------
    directors : (N, 3) array_like
        Rod axes (normalised here); zero rows give the identity ``(0, 0, 0, 1)``.

    Returns
    -------
    (N, 4) ndarray
        OVITO's order x, y, z, w (w scalar).
    """
    n = np.atleast_2d(np.asarray(directors, dtype=np.float64))
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"directors must have shape (N, 3), got {np.shape(directors)}")
    norm = np.linalg.norm(n, axis=1)
    q = np.zeros((len(n), 4))
    q[:, 3] = 1.0
    ok = norm > 0
    u = n[ok] / norm[ok, None]
    w = 1.0 + u[:, 2]
    qq = np.stack([-u[:, 1], u[:, 0], np.zeros(len(u)), w], axis=1)
    flip = w < 1e-12  # n = -z: half turn about x
    qq[flip] = (1.0, 0.0, 0.0, 0.0)
    qq[~flip] /= np.linalg.norm(qq[~flip], axis=1)[:, None]
    q[ok] = qq
    return q + 0.0  # no negative zeros


def quaternion_to_matrix(q):
    """Rotation matrices (N, 3, 3) of unit quaternions ``(x, y, z, w)``."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def ovito_stress(stress):
    """(..., 3, 3) -> (..., 6) symmetric components in OVITO's order
    ``XX, YY, ZZ, XY, XZ, YZ`` (symmetric part)."""
    t = np.asarray(stress, dtype=np.float64)
    if t.shape[-2:] != (3, 3):
        raise ValueError(f"stress must have shape (..., 3, 3), got {t.shape}")
    s = 0.5 * (t + np.swapaxes(t, -1, -2))
    return np.stack([s[..., 0, 0], s[..., 1, 1], s[..., 2, 2],
                     s[..., 0, 1], s[..., 0, 2], s[..., 1, 2]], axis=-1)


def stress_from_ovito(v):
    """Inverse of :func:`ovito_stress`: (..., 6) -> symmetric (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    xx, yy, zz, xy, xz, yz = np.moveaxis(v, -1, 0)
    return np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1),
                     np.stack([xz, yz, zz], -1)], axis=-2)


def _fmt_float(a):
    return np.char.mod("%.17g", a)


def _info_str(key, v):
    """``key=value`` of the string ``v`` that ``ase.io.read`` reads back as ``v``."""
    def quote(s):
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'

    pair = f"{key}={quote(v)}"
    back = key_val_str_to_dict(pair).get(key)
    if not (v.isprintable() and isinstance(back, str) and back == v):
        pair = f"{key}={quote('_JSON ' + json.dumps(v))}"  # ASE parses it to v
    return pair


def _frame_text(atoms, stress, k):
    n = len(atoms)
    for name in _NEEDED:
        if name not in atoms.arrays:
            raise ValueError(f"frame {k} lacks the per-agent array {name!r}; build agents "
                             f"with asefilm.make_cells or read them with asefilm.read_frame")
    a = atoms.arrays
    d = np.asarray(a["director"], float)
    L = np.asarray(a["length"], float)
    R = np.asarray(a["radius"], float)
    cols = [("species", "S", 1, np.array(atoms.get_chemical_symbols(), dtype=str)[:, None]),
            ("pos", "R", 3, atoms.positions),
            ("id", "I", 1, np.asarray(a["cell_id"], np.int64)[:, None]),
            ("parent_id", "I", 1,
             np.asarray(a.get("parent_id", np.full(n, -1)), np.int64)[:, None]),
            ("director", "R", 3, d),
            ("length", "R", 1, L[:, None]),
            ("Radius", "R", 1, R[:, None]),
            ("Orientation", "R", 4, director_to_quaternion(d) if n else np.zeros((0, 4))),
            ("AsphericalShape", "R", 3, np.stack([R, R, 0.5 * L + R], axis=1))]
    if stress is not None:
        s = np.asarray(stress, dtype=np.float64)
        if s.shape != (n, 3, 3):
            raise ValueError(f"stress of frame {k} must have shape ({n}, 3, 3) Pa, "
                             f"got {s.shape}")
        cols.append(("StressTensor", "R", 6, ovito_stress(s)))
    props = ":".join(f"{name}:{t}:{m}" for name, t, m, _ in cols)
    info = [f"Properties={props}"]
    for key in ("time", "step", "scene", "seed"):
        if key in atoms.info:
            v = atoms.info[key]
            if isinstance(v, str):
                info.append(_info_str(key, v))
            elif isinstance(v, (float, np.floating)):
                info.append(f"{key}={float(v)!r}")
            else:
                info.append(f"{key}={int(v)}")
    info.append('pbc="F F F"')
    parts = []
    for name, t, m, v in cols:
        parts.append(_fmt_float(v) if t == "R" else v.astype(str))
    body = np.concatenate(parts, axis=1) if n else np.zeros((0, 0), str)
    lines = [str(n), " ".join(info)] + [" ".join(row) for row in body]
    return "\n".join(lines) + "\n"


def write_extxyz(path, atoms_or_frames, *, stresses=None, append=False):
    """Write agents as extended XYZ for OVITO (columns and conventions in the
    module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        Output file (one frame after the other).
    atoms_or_frames : ase.Atoms or sequence of ase.Atoms
        Agents with the arrays of :mod:`asefilm.agents` (``director``,
        ``length``, ``radius``, ``cell_id``; ``parent_id`` optional).
    stresses : (N, 3, 3) array_like or sequence of them, Pa, optional
        Per-agent stress of each frame (e.g. ``dyn.get_stresses()``).  If
        omitted, ``atoms.arrays['stress']`` is used where present (as set by
        ``read_frame(..., stress=True)``); frames without either get no
        ``StressTensor`` column.
    append : bool
        Append to an existing file instead of overwriting it.

    Examples
    --------
    >>> import os, tempfile
    >>> from ase.io import read
    >>> from asefilm import make_cells, write_extxyz
    >>> atoms = make_cells([[0, 0, 0]], [[0, 0, 1]], 2.0)
    >>> p = os.path.join(tempfile.mkdtemp(), "cells.xyz")
    >>> write_extxyz(p, atoms)
    >>> read(p).arrays["Orientation"].tolist()
    [[0.0, 0.0, 0.0, 1.0]]
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    single = isinstance(atoms_or_frames, Atoms)
    frames = [atoms_or_frames] if single else list(atoms_or_frames)
    for k, a in enumerate(frames):
        if not isinstance(a, Atoms):
            raise TypeError(f"atoms_or_frames must be ase.Atoms or a sequence of them; "
                            f"item {k} is {type(a).__name__}")
    if stresses is None:
        sig = [a.arrays.get("stress") for a in frames]
    elif single:
        sig = [stresses]
    else:
        sig = list(stresses)
        if len(sig) != len(frames):
            raise ValueError(f"stresses must hold one (N, 3, 3) array per frame: got "
                             f"{len(sig)} for {len(frames)} frames")
    text = "".join(_frame_text(a, s, k) for k, (a, s) in enumerate(zip(frames, sig)))
    with open(path, "a" if append else "w") as fh:
        fh.write(text)
