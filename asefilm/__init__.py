"""asefilm: growing 3D bacterial biofilms, cell by cell, as an ASE calculator.

Public names::

    from asefilm import Parameters, BiofilmCalculator, OverdampedDynamics, make_cells
"""
from . import units
from .agents import CELL, GEL, make_cells
from .calculator import BiofilmCalculator
from .dynamics import OverdampedDynamics, SimulationUnstable
from .growth import Growth
from .parameters import ParameterError, Parameters
from . import scenes

__version__ = "0.1.0"

__all__ = ["Parameters", "ParameterError", "BiofilmCalculator", "OverdampedDynamics",
           "SimulationUnstable", "Growth", "make_cells", "scenes", "units", "CELL", "GEL",
           "__version__"]
