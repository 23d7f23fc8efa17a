"""asefilm: growing 3D bacterial biofilms, cell by cell, as an ASE calculator.

Public names::

    from asefilm import Parameters, BiofilmCalculator, OverdampedDynamics, make_cells
    from asefilm import H5MDWriter, read_frame, write_extxyz
"""
import importlib
import os as _os

# In a source checkout (tests run from the repository root put it first on
# sys.path) the top-level folder analysis/ is not inside asefilm/ as it is
# in an installed wheel (setuptools package-dir); let asefilm.analysis
# resolve to it there too.
_here = _os.path.dirname(__file__)
if not _os.path.isdir(_os.path.join(_here, "analysis")) and _os.path.isfile(
        _os.path.join(_os.path.dirname(_here), "analysis", "__init__.py")):
    __path__.append(_os.path.dirname(_here))

from . import units
from .agents import CELL, GEL, make_cells
from .calculator import BiofilmCalculator
from .dynamics import OverdampedDynamics, SimulationUnstable
from .growth import Growth
from .parameters import ParameterError, Parameters
from . import scenes

__version__ = "0.1.0"

# names served from modules imported on first use (h5py and friends load late)
_LAZY = {
    "H5MDWriter": "asefilm.h5md",
    "read_frame": "asefilm.h5md",
    "write_extxyz": "asefilm.extxyz",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'asefilm' has no attribute {name!r}")


__all__ = ["Parameters", "ParameterError", "BiofilmCalculator", "OverdampedDynamics",
           "SimulationUnstable", "Growth", "make_cells", "scenes", "units", "CELL", "GEL",
           "__version__", *_LAZY]
