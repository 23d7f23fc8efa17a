"""Scenes: functions that return a ready ``ase.Atoms`` with its calculator."""
from __future__ import annotations

import numpy as np

from .agents import make_cells
from .calculator import BiofilmCalculator
from .parameters import Parameters

__all__ = ["free_growth"]


def free_growth(params: Parameters | None = None, *, seed=0, skin=0.4,
                director=(1.0, 0.0, 0.0)):
    """One founder cell of length ``L0`` at the origin in a viscous medium.

    No gel, no substrate: only cell-cell contacts are evaluated.

    Parameters
    ----------
    params : Parameters, optional
    seed : int
        Seed of the founder's growth rate.
    skin : float, um
        Neighbour-list skin.
    director : (3,) array_like
        Founder orientation.

    Returns
    -------
    ase.Atoms
        With a :class:`BiofilmCalculator` attached and
        ``atoms.info['scene'] = 'free_growth'``.
    """
    params = Parameters() if params is None else params
    atoms = make_cells(np.zeros((1, 3)), [director], [params.L0], params, seed=seed)
    atoms.calc = BiofilmCalculator(params, skin=skin, terms=("cell_cell",))
    atoms.info["scene"] = "free_growth"
    atoms.info["seed"] = int(seed)
    return atoms
