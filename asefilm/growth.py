"""Growth and division of rod cells: a callback of the integrator."""
from __future__ import annotations

import math

import numpy as np
from ase import Atoms

from .agents import CELL, draw_growth_rates
from .parameters import Parameters

__all__ = ["Growth"]


class Growth:
    """Exact exponential volume growth and division at ``Lmax``.

    Each cell's volume ``V = pi R^2 (4R/3 + L)`` grows as ``dV/dt = gamma V``,
    integrated exactly over a step: ``L(t+dt) + 4R/3 = (L + 4R/3) e^(gamma dt)``
    (the paper's ``dL = gamma (4R/3 + L) dt`` is its first-order form).  A
    cell that reaches ``Lmax`` within a step divides at the exact moment it
    does: it is replaced by two daughters of length ``L0 = Lmax/2 - R`` that
    fill the mother's head-to-tail extent without overlap, the first in the
    mother's slot (atom index), the second appended at the end.  Both get
    new unique ids, the mother's id as parent id, the division time as birth
    time and a fresh growth rate ``N(gamma0, 0.2 gamma0)`` (clipped
    positive); they then grow for the rest of the step.  The doubling time
    is therefore exact for any step, ``ln((10R + 6L0)/(4R + 3L0))/gamma``.

    Parameters
    ----------
    params : Parameters
    rng : numpy.random.Generator
        Source of the daughters' growth rates.
    elongation : bool
        If False, lengths are frozen (paper Fig. 5A, blocked elongation).
    division : bool
        If False, cells elongate past ``Lmax`` without dividing.
    """

    def __init__(self, params: Parameters, rng: np.random.Generator, *,
                 elongation: bool = True, division: bool = True):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.params = params
        self.rng = rng
        self.elongation = bool(elongation)
        self.division = bool(division)
        #: number of divisions so far
        self.ndivisions = 0

    def get_state(self) -> dict:
        """What a call changes besides the atoms (for a scheme that retries a
        step): the division count and the generator with its state.
        Subclasses with more state extend it."""
        return {"ndivisions": self.ndivisions, "rng": self.rng,
                "rng_state": self.rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        """Undo the calls made since :meth:`get_state` returned ``state``."""
        self.ndivisions = state["ndivisions"]
        self.rng = state["rng"]
        self.rng.bit_generator.state = state["rng_state"]

    def time_to_division(self, atoms: Atoms, after: float = -1.0) -> float:
        """Growth time (s) until the first cell of ``atoms`` reaches ``Lmax``.

        ``ln((Lmax + 4R/3)/(L + 4R/3))/gamma``, the least over the cells
        that grow (0 for a cell at or past ``Lmax``) of those later than
        ``after`` (s; default: all); ``inf`` without division or elongation,
        or when there is none.  A scheme that must treat a division's step
        specially (:class:`~asefilm.integrators.ImplicitDynamics`) ends a
        step just short of it.  (The daughters' own divisions, a doubling
        time later, are not among these.)
        """
        if not (self.elongation and self.division):
            return math.inf
        p = self.params
        cells = atoms.arrays["species"] == CELL
        g = atoms.arrays["growth_rate"][cells]
        L = atoms.arrays["length"][cells]
        k = 4.0 * p.R / 3.0
        t = np.full(len(L), math.inf)
        t[L >= p.Lmax] = 0.0  # divides at the next call, whatever its rate
        grows = (g > 0) & (L < p.Lmax)
        t[grows] = np.log((p.Lmax + k) / (L[grows] + k)) / g[grows]
        t = t[t > after]
        return float(t.min()) if len(t) else math.inf

    def __call__(self, atoms: Atoms, t: float, dt: float) -> int:
        """Grow cells of ``atoms`` from time ``t`` over ``dt``; return the number of divisions."""
        if not self.elongation:
            return 0
        p = self.params
        cells = atoms.arrays["species"] == CELL
        L = atoms.arrays["length"].copy()
        g = atoms.arrays["growth_rate"]
        k = 4.0 * p.R / 3.0
        Lnew = np.where(cells, (L + k) * np.exp(g * dt) - k, L)
        if not self.division:
            atoms.arrays["length"][:] = Lnew
            return 0
        due = np.flatnonzero(cells & (Lnew >= p.Lmax))
        atoms.arrays["length"][:] = np.where(cells & (Lnew < p.Lmax), Lnew, L)
        if due.size == 0:
            return 0
        ndiv = 0
        # work list of (index, time already used within this step)
        work = []
        for i in due:
            atoms.arrays["length"][i] = max(L[i], p.Lmax)
            # at or past Lmax already (held back, or a zero rate at Lmax): at once
            thit = 0.0 if L[i] >= p.Lmax else math.log((p.Lmax + k) / (L[i] + k)) / g[i]
            work.append((int(i), min(max(thit, 0.0), dt)))
        while work:
            i, used = work.pop()
            j = self._divide(atoms, i, t + used)
            ndiv += 1
            rest = dt - used
            for c in (i, j):
                gc = atoms.arrays["growth_rate"][c]
                Lc = atoms.arrays["length"][c]
                Lgrown = (Lc + k) * math.exp(gc * rest) - k
                if Lgrown >= p.Lmax:
                    # a daughter born at or past Lmax (of a mother held back
                    # beyond 2 Lmax + 2R) divides at its birth, at its length
                    thit = 0.0 if Lc >= p.Lmax else math.log((p.Lmax + k) / (Lc + k)) / gc
                    atoms.arrays["length"][c] = max(Lc, p.Lmax)
                    work.append((c, used + min(max(thit, 0.0), rest)))
                else:
                    atoms.arrays["length"][c] = Lgrown
        self.ndivisions += ndiv
        return ndiv

    def _divide(self, atoms: Atoms, i: int, tdiv: float) -> int:
        p = self.params
        n = atoms.arrays["director"][i].copy()
        c = atoms.positions[i].copy()
        Lm = float(atoms.arrays["length"][i])  # Lmax, or more if division was held back
        Ld = 0.5 * Lm - p.R
        off = 0.5 * Ld + p.R  # daughters meet at the mother's centre
        mother_id = int(atoms.arrays["cell_id"][i])
        nid = int(atoms.info.get("next_cell_id", atoms.arrays["cell_id"].max() + 1))
        rates = draw_growth_rates(self.rng, 2, p)
        daughter = atoms[[i]].copy()
        # first daughter in the mother's slot
        atoms.positions[i] = c - off * n
        atoms.arrays["length"][i] = Ld
        atoms.arrays["cell_id"][i] = nid
        atoms.arrays["parent_id"][i] = mother_id
        atoms.arrays["birth_time"][i] = tdiv
        atoms.arrays["growth_rate"][i] = rates[0]
        # second daughter appended; every array set explicitly
        for name in atoms.arrays:
            if name in ("positions", "numbers"):
                continue
            daughter.arrays[name][0] = atoms.arrays[name][i]
        daughter.positions[0] = c + off * n
        daughter.arrays["cell_id"][0] = nid + 1
        daughter.arrays["growth_rate"][0] = rates[1]
        atoms.info["next_cell_id"] = nid + 2
        atoms.extend(daughter)
        return len(atoms) - 1
