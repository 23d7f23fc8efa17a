"""BiofilmCalculator: the ASE calculator of the rod-cell model."""
from __future__ import annotations

import numpy as np
from ase.calculators.calculator import Calculator, all_changes

from . import _numba
from .agents import CELL, cell_volumes, validate_agents
from .kernels.cellcell import cellcell_forces
from .kernels.integrate import first_invalid
from .kernels.neighbors import build_half_list, chunk_bounds, max_endpoint_displacement
from .parameters import Parameters

__all__ = ["BiofilmCalculator", "voigt_from_tensor"]

#: per-agent arrays whose change invalidates results (ASE does not watch them)
WATCHED_ARRAYS = ("director", "length", "radius", "species")

#: interaction terms the calculator knows
TERMS = ("cell_cell",)


def voigt_from_tensor(t):
    """(..., 3, 3) -> (..., 6) in ASE's Voigt order xx, yy, zz, yz, xz, xy
    (symmetric part)."""
    t = np.asarray(t)
    s = 0.5 * (t + np.swapaxes(t, -1, -2))
    return np.stack([s[..., 0, 0], s[..., 1, 1], s[..., 2, 2],
                     s[..., 1, 2], s[..., 0, 2], s[..., 0, 1]], axis=-1)


class BiofilmCalculator(Calculator):
    """Mechanics of rod cells: hard-core/soft-shell Hertz contacts, eq. (1)-(2).

    Each pair of cells whose centre segments come closer than ``2R`` repels
    along the line of closest approach with the force of eq. (1), applied at
    the closest points, so that the moment about each centre is eq. (2).
    Forces and torques are exact derivatives of the energy
    ``U(delta)`` (:mod:`asefilm.kernels.hertz`).

    Properties (units: um, pN):

    ``energy``, ``free_energy`` (pN um), ``energies`` (N,) half of each
    contact's energy to each partner, ``forces`` (N, 3) pN, ``torques``
    (N, 3) pN um, ``virials`` (N, 3, 3) pN um, the interaction virial
    ``W_i = sum_c (x_c - x_i) (x) F_ic`` (Love-Weber form of eq. (18), with
    x_c the contact point; its antisymmetric part is the contact torque),
    ``stresses`` (N, 6) Pa, ``sym(W_i)/V_i`` in ASE's Voigt order, positive in
    tension, and ``stress`` (6,) Pa, ``sym(sum W_i)/sum V_i``, the
    volume-weighted mean of ``stresses``.  The virial is only computed when
    one of the last three is asked for.  ``stiffness`` (N,) pN/um is the sum
    over each agent's contacts of the normal and geometric contact stiffness,
    used by the integrator to bound its step.

    Parameters
    ----------
    params : Parameters, optional
        Model parameters; the paper's defaults if omitted.
    skin : float, um
        Verlet skin of the neighbour list; the list is rebuilt when a segment
        end point has moved by more than ``skin/2`` or N changed.
    terms : sequence of str, optional
        Interaction terms to evaluate, a subset of ``("cell_cell",)``; terms a
        scene does not list are never evaluated.
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces",
                              "torques", "virials", "stresses", "stress", "stiffness"]
    _virial_properties = ("virials", "stresses", "stress")

    def __init__(self, params: Parameters | None = None, *, skin: float = 0.4,
                 terms=("cell_cell",)):
        super().__init__()
        self.params = Parameters() if params is None else params
        if not isinstance(self.params, Parameters):
            raise TypeError(f"params must be asefilm.Parameters, got "
                            f"{type(self.params).__name__}")
        skin = float(skin)
        if not (np.isfinite(skin) and 0 < skin <= 2 * self.params.R):
            raise ValueError(f"skin must be in (0, 2R] = (0, {2 * self.params.R}] um, "
                             f"got {skin!r}")
        terms = tuple(terms)
        unknown = [t for t in terms if t not in TERMS]
        if unknown:
            raise ValueError(f"terms {unknown} unknown; allowed: {list(TERMS)}")
        self.skin = skin
        self.terms = terms
        self.parameters.update(skin=skin, terms=list(terms), model=self.params.to_dict())
        self._nl = None
        #: counters: force calls, neighbour-list builds, pairs in the list, contacts
        self.stats = {"calls": 0, "builds": 0, "pairs": 0, "contacts": 0}

    # ASE's cache only watches positions, numbers, cell, pbc, ...; its
    # comparison (np.isclose per array) costs more than a small step, so
    # changes are detected here by exact comparison, custom arrays included.
    def check_state(self, atoms, tol=1e-15):
        if self.atoms is None or len(self.atoms) != len(atoms):
            return list(all_changes) + list(WATCHED_ARRAYS)
        old = self.atoms
        changes = []
        if not np.array_equal(old.positions, atoms.positions):
            changes.append("positions")
        if not np.array_equal(old.numbers, atoms.numbers):
            changes.append("numbers")
        if not np.array_equal(old.cell.array, atoms.cell.array):
            changes.append("cell")
        if not np.array_equal(old.pbc, atoms.pbc):
            changes.append("pbc")
        for name in WATCHED_ARRAYS:
            a = self.atoms.arrays.get(name)
            b = atoms.arrays.get(name)
            if a is None or b is None or a.shape != b.shape or not np.array_equal(a, b):
                changes.append(name)
        return changes

    def reset(self):
        super().reset()

    # ------------------------------------------------------------------
    def _neighbors(self, x, u, h, r, rebuild):
        nl = self._nl
        if not rebuild and nl is not None and nl["n"] == len(x):
            disp = max_endpoint_displacement(len(x), x, u, h, nl["ref_a"], nl["ref_b"])
            if disp <= 0.5 * self.skin:
                return nl
        offsets, nbr = build_half_list(len(x), x, u, h, r, self.skin)
        hu = h[:, None] * u
        nl = {"n": len(x), "offsets": offsets, "nbr": nbr,
              "bounds": chunk_bounds(offsets, _numba.num_threads()),
              "ref_a": x - hu, "ref_b": x + hu}
        self._nl = nl
        self.stats["builds"] += 1
        self.stats["pairs"] = int(offsets[-1])
        return nl

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        n = len(atoms)
        p = self.params
        structural = self._nl is None or any(
            c in system_changes for c in ("numbers", "species", "radius"))
        if structural:
            validate_agents(atoms)
        else:  # the same agents: a cheap check of what can go bad
            i, why = first_invalid(atoms.positions, atoms.arrays["director"],
                                   atoms.arrays["length"], atoms.arrays["species"] == CELL)
            if i >= 0:
                validate_agents(atoms)  # raises with the full message
        species = atoms.arrays["species"]
        want_virial = any(q in properties for q in self._virial_properties)
        E = np.zeros(n)
        F = np.zeros((n, 3))
        T = np.zeros((n, 3))
        K = np.zeros(n)
        W = np.zeros((n, 3, 3)) if want_virial else None
        self.stats["calls"] += 1
        if "cell_cell" in self.terms:
            idx = np.flatnonzero(species == CELL)
            whole = len(idx) == n
            x = np.ascontiguousarray(atoms.positions if whole else atoms.positions[idx])
            u = np.ascontiguousarray(atoms.arrays["director"] if whole else atoms.arrays["director"][idx])
            h = 0.5 * (atoms.arrays["length"] if whole else atoms.arrays["length"][idx])
            r = np.ascontiguousarray(atoms.arrays["radius"] if whole else atoms.arrays["radius"][idx])
            nl = self._neighbors(x, u, h, r, structural)
            sqR = np.sqrt(p.R)
            e, f, t, w, k, nc = cellcell_forces(len(x), x, u, h, r, p.E0 * sqR, p.Ec * sqR, p.shell,
                                             nl["offsets"], nl["nbr"], nl["bounds"], want_virial)
            self.stats["contacts"] = int(nc)
            if whole:
                E += e
                F += f
                T += t
                K += k
                if want_virial:
                    W += w
            else:
                E[idx] += e
                F[idx] += f
                T[idx] += t
                K[idx] += k
                if want_virial:
                    W[idx] += w
        self.results["energies"] = E
        self.results["energy"] = float(E.sum())
        self.results["free_energy"] = self.results["energy"]
        self.results["forces"] = F
        self.results["torques"] = T
        self.results["stiffness"] = K
        if want_virial:
            V = self.agent_volumes(atoms)
            self.results["virials"] = W
            self.results["stresses"] = voigt_from_tensor(W) / V[:, None]
            self.results["stress"] = voigt_from_tensor(W.sum(axis=0)) / V.sum() \
                if n else np.zeros(6)

    @staticmethod
    def agent_volumes(atoms) -> np.ndarray:
        """Volume of each agent (um^3): spherocylinders, spheres for L = 0."""
        return cell_volumes(atoms.arrays["length"], atoms.arrays["radius"])
