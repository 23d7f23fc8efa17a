"""The hydrogel: parameters, an amorphous stress-free bonded network, its agents.

The paper (supplementary text, "Gel-gel interactions") models agarose as
spheres of radius ``R_gel`` joined by harmonic pair bonds
``k_r/2 (xi - xi0)^2`` within a cut-off ``R^c_gel,2`` and harmonic bond
angles ``k_zeta/2 (zeta - zeta0)^2`` within ``R^c_gel,3``, with Stokes drag
``eta_gel``.  It prepares the network by annealing a bcc lattice
(``a = 1.15 R_gel``) with a thermostat.  Here (:func:`prepare_gel`):

1. ``G = 2 V/a^3`` points (the number density of that bcc lattice) are drawn
   uniformly in a periodic box with a seeded generator;
2. they are relaxed as soft spheres of diameter ``d0`` (packing fraction
   :data:`PACKING_FRACTION` = 0.70, just above random close packing, so
   every particle is caged and the density uniform) by
   :data:`PACKING_STEPS` FIRE steps, which gives an amorphous packing
   without lattice order (no long-range order to remove);
3. the box is cut open (free faces), the vacated region is removed,
   and every pair closer than ``rc_bond * spacing`` is bonded, every pair
   of bonds at a vertex shorter than ``rc_angle * spacing`` forms an angle;
4. the rest length of each bond and the rest angle of each angle are their
   prepared values, so the network is stress-free by construction: energy,
   forces and virials are exactly zero at preparation.

Choices the paper leaves open, with their reasons:

* cut-offs: the first minimum of the pair distribution of the packing lies
  at ``1.35 d0 = 1.18 a``; ``rc_bond = 1.2`` (in units of ``spacing``)
  bonds the first neighbour shell (about 12 bonds per particle in the
  bulk), and ``rc_angle = 1.0`` restricts angle arms to the first peak of
  the pair distribution (about 8 arms, about 33 angles per vertex);
* ``k_zeta = k_zeta_ratio * k_r * spacing^2`` with ``k_zeta_ratio = 0.01``:
  a fixed fraction, so the energy is ``k_r`` times a fixed function of
  the positions and the Young's modulus is linear in ``k_r``.  0.01 keeps
  the paper's condition ``k_zeta << k_r xi0^2``: the angles add about 14 %
  to the modulus of the central-force network and lower its Poisson's
  ratio from the Cauchy value 0.25 to about 0.22, within the range
  measured for agarose gels (0.1 .. 0.3); 0.1 would give 0.03;
* ``k_r`` is not the paper's estimate ``2 xi0 Y`` but is chosen from the
  requested modulus with a *measured* modulus per unit ``k_r``
  (:data:`MODULUS_CALIBRATION`, re-measured by
  :func:`asefilm.calibration.measure_modulus_per_kr`).

Units: um, s, pN; moduli Pa = pN/um^2; ``k_r`` pN/um; ``k_zeta`` pN um/rad^2.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from . import _numba
from .agents import ARRAY_SPECS, GEL, SYMBOLS
from .kernels import gel as _gel_kernels
from .kernels.gel import (angle_values, bond_forces, bond_lengths, build_angles,
                          group_angles, pack_angles, pack_bounds, pack_values,
                          relax_soft_spheres, term_bounds)
from .parameters import ParameterError, RangeChecked, _meta, check_seed, is_real

__all__ = ["GelParameters", "GelNetwork", "Cylinder", "prepare_gel",
           "biaxial_compression", "bond_stiffness_for", "MODULUS_CALIBRATION",
           "PACKING_FRACTION", "PACKING_STEPS", "ActiveRegion", "confinement_error",
           "frozen_radius", "POISSON_RATIO", "ElasticBoundary", "ELASTIC_BOUNDARY_ERROR",
           "GLASS_ERROR_TABLE", "glass_error_constant",
           "glass_fixed_factor", "glass_normal_stiffness", "glass_equilibrium_overlap",
           "BOTTOM_LAYER"]

#: Poisson's ratio of the prepared network (measured, README calibration table)
POISSON_RATIO = 0.22

#: packing fraction of the soft spheres relaxed at preparation
PACKING_FRACTION = 0.70
#: FIRE steps of the preparation
PACKING_STEPS = 60
#: most particles :func:`prepare_gel` makes (about 3 GB of topology)
MAX_PARTICLES = 20_000_000
#: on the glass, the particles whose centres lie within this many spacings
#: above ``z = R_gel`` form the bottom layer that :func:`prepare_gel` puts
#: in contact with the glass (``glass_overlap``)
BOTTOM_LAYER = 0.25

#: Measured Young's modulus per unit bond stiffness, in the dimensionless
#: form ``c = E spacing / k_r`` (so ``E = c k_r / spacing``), and Poisson's
#: ratio, of networks prepared with the settings listed here.  Measured by
#: ``python -m asefilm.calibration --measure`` (uniaxial tests along x, y
#: and z on 4 blocks of 18 x 18 x 18 um, seeds 0-3; interior virial stress
#: and affine-fit strain, :func:`asefilm.calibration.measure_modulus_per_kr`).
MODULUS_CALIBRATION = {
    "modulus_per_kr": 2.0570,   # seeds 0-3: 2.091, 2.047, 2.052, 2.038 (spread 1.0 %)
    "poisson_ratio": 0.218,     # seeds 0-3: 0.218, 0.217, 0.217, 0.220
    "rc_bond": 1.2,
    "rc_angle": 1.0,
    "k_zeta_ratio": 0.01,
    "packing_fraction": PACKING_FRACTION,
    "packing_steps": PACKING_STEPS,
    "command": "python -m asefilm.calibration --measure",
}


@dataclass(frozen=True)
class GelParameters(RangeChecked):
    """Every parameter of the gel network, validated on construction.

    An invalid value raises :class:`asefilm.ParameterError` naming the
    field, the value and the allowed range.

    Parameters
    ----------
    R_gel : float, um
        Radius of a gel sphere (contacts with cells and the substrate).
        Paper: 1.0.
    spacing : float, um
        Particle spacing: the network has the number density ``2/spacing^3``
        of a bcc lattice of lattice parameter ``spacing``. Paper: 1.15 R_gel.
    E_gel : float, Pa
        Target Young's modulus, ``10 <= E_gel <= 1e6`` (paper: 100 .. 1e5).
        Default 1e4.
    eta_gel : float, pN s/um
        Stokes drag of a gel sphere, ``6 pi mu_water R_gel``. Paper: 0.02.
    k_zeta_ratio : float
        ``k_zeta = k_zeta_ratio k_r spacing^2``, in ``[0, 1]``; 0 removes the
        angle term. Default 0.01.
    rc_bond : float, units of spacing
        Bond cut-off ``R^c_gel,2 / spacing``, in ``[1, 2]``. Default 1.2.
    rc_angle : float, units of spacing
        Arm cut-off of the angles ``R^c_gel,3 / spacing``, in
        ``[0.8, rc_bond]``. Default 1.0.
    anchor_width : float, um
        Particles within this distance of the lateral (x, y) faces of the
        box are anchored. Default 2.0.
    vacate_radius : float, um
        No gel particle centre closer than this to the founder. Default 2.5
        (half the founder's tip-to-tip length 2.6 um plus ``R_gel``, rounded
        up).
    """

    R_gel: float = field(default=1.0, metadata=_meta("um", "gel sphere radius", 0.0))
    spacing: float = field(default=1.15, metadata=_meta("um", "particle spacing", 0.0))
    E_gel: float = field(default=1.0e4, metadata=_meta(
        "Pa", "target Young's modulus", 10.0, 1.0e6, low_open=False, high_open=False))
    eta_gel: float = field(default=0.02, metadata=_meta("pN s/um", "gel Stokes drag", 0.0))
    k_zeta_ratio: float = field(default=0.01, metadata=_meta(
        "1", "angle stiffness / (k_r spacing^2)", 0.0, 1.0, low_open=False, high_open=False))
    rc_bond: float = field(default=1.2, metadata=_meta(
        "spacing", "bond cut-off", 1.0, 2.0, low_open=False, high_open=False))
    rc_angle: float = field(default=1.0, metadata=_meta(
        "spacing", "angle arm cut-off", 0.8, 2.0, low_open=False, high_open=False))
    anchor_width: float = field(default=2.0, metadata=_meta(
        "um", "anchoring width", 0.0, None, low_open=False))
    vacate_radius: float = field(default=2.5, metadata=_meta(
        "um", "vacated radius", 0.0, None, low_open=False))

    _label = "gel parameter"

    def __post_init__(self):
        self._check_fields()
        if self.rc_angle > self.rc_bond:
            raise ParameterError(
                f"GelParameters.rc_angle = {self.rc_angle!r} must not exceed "
                f"GelParameters.rc_bond = {self.rc_bond!r} (angle arms are bonds)")

    # derived ------------------------------------------------------------
    @property
    def number_density(self) -> float:
        """Particles per um^3, ``2/spacing^3``."""
        return 2.0 / self.spacing**3

    @property
    def packing_diameter(self) -> float:
        """Soft-sphere diameter ``d0`` of the preparation (um)."""
        return (6.0 * PACKING_FRACTION / (math.pi * self.number_density)) ** (1.0 / 3.0)

    @property
    def bond_cutoff(self) -> float:
        """``R^c_gel,2 = rc_bond * spacing`` (um)."""
        return self.rc_bond * self.spacing

    @property
    def angle_cutoff(self) -> float:
        """``R^c_gel,3 = rc_angle * spacing`` (um)."""
        return self.rc_angle * self.spacing

    @property
    def k_r(self) -> float:
        """Bond stiffness (pN/um) giving ``E_gel``, from :func:`bond_stiffness_for`."""
        return bond_stiffness_for(self.E_gel, self)

    @property
    def k_zeta(self) -> float:
        """Angle stiffness ``k_zeta_ratio k_r spacing^2`` (pN um/rad^2)."""
        return self.k_zeta_ratio * self.k_r * self.spacing**2

    @property
    def paper_k_r(self) -> float:
        """The paper's estimate ``2 xi0 E_gel`` with ``xi0 = 0.6`` um (pN/um), for reference."""
        return 2.0 * 0.6 * self.E_gel


def _calibrated_for(params: GelParameters) -> bool:
    c = MODULUS_CALIBRATION
    return (params.rc_bond == c["rc_bond"] and params.rc_angle == c["rc_angle"]
            and params.k_zeta_ratio == c["k_zeta_ratio"])


def bond_stiffness_for(E_target, params: GelParameters | None = None, *,
                       modulus_per_kr=None) -> float:
    """Bond stiffness ``k_r`` (pN/um) whose network has Young's modulus ``E_target``.

    The energy is ``k_r`` times a function of the positions alone
    (``k_zeta`` is proportional to ``k_r``), so the modulus is
    ``E = c k_r / spacing`` with a dimensionless ``c`` that depends only on
    the preparation and the cut-offs.

    Parameters
    ----------
    E_target : float, Pa
        Requested Young's modulus, ``10 <= E_target <= 1e6``.
    params : GelParameters, optional
        Spacing, cut-offs and ``k_zeta_ratio``; defaults if omitted.
    modulus_per_kr : float, optional
        ``c`` measured for ``params`` (:func:`asefilm.calibration.measure_modulus_per_kr`).
        Without it the stored :data:`MODULUS_CALIBRATION` is used, which is only
        valid for its cut-offs and ``k_zeta_ratio``.

    Returns
    -------
    float
        ``k_r = E_target spacing / c`` (pN/um).
    """
    params = GelParameters() if params is None else params
    if not isinstance(params, GelParameters):
        raise TypeError(f"params must be GelParameters, got {type(params).__name__}")
    E = float(E_target)
    if not (math.isfinite(E) and 10.0 <= E <= 1.0e6):
        raise ParameterError(f"E_target (Young's modulus, Pa) = {E_target!r} is outside "
                             f"the allowed range [10.0, 1000000.0]")
    if modulus_per_kr is None:
        if not _calibrated_for(params):
            c = MODULUS_CALIBRATION
            raise ParameterError(
                f"the stored modulus calibration holds for rc_bond={c['rc_bond']}, "
                f"rc_angle={c['rc_angle']}, k_zeta_ratio={c['k_zeta_ratio']}; got "
                f"rc_bond={params.rc_bond}, rc_angle={params.rc_angle}, "
                f"k_zeta_ratio={params.k_zeta_ratio}: measure it with "
                f"asefilm.calibration.measure_modulus_per_kr(params) and pass "
                f"modulus_per_kr")
        modulus_per_kr = MODULUS_CALIBRATION["modulus_per_kr"]
    c = float(modulus_per_kr)
    if not (math.isfinite(c) and c > 0):
        raise ParameterError(f"modulus_per_kr must be finite and > 0, got {modulus_per_kr!r}")
    return E * params.spacing / c


@dataclass(frozen=True)
class Cylinder:
    """A vertical (z-axis) cylinder ``(x-cx)^2 + (y-cy)^2 < radius^2`` (um)."""

    center: tuple = (0.0, 0.0)
    radius: float = 20.0

    def __post_init__(self):
        c = tuple(float(v) for v in self.center)
        if len(c) != 2 or not all(math.isfinite(v) for v in c):
            raise ValueError(f"Cylinder.center must be two finite numbers (x, y) in um, "
                             f"got {self.center!r}")
        r = float(self.radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"Cylinder.radius must be finite and > 0 um, got {self.radius!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)

    def __call__(self, x):
        x = np.asarray(x, float)
        return (x[:, 0] - self.center[0])**2 + (x[:, 1] - self.center[1])**2 < self.radius**2


@dataclass
class GelNetwork:
    """A bonded gel network; topology refers to gel atom indices ``0..G-1``.

    Attributes
    ----------
    positions : (G, 3) float64, um
    bonds : (B, 2) int64
        Atom indices, ``i < j``.
    rest_lengths : (B,) float64, um
    k_bond : (B,) float64, pN/um
    angles : (A, 3) int64
        ``i, j, k`` with the vertex ``j``, sorted by vertex for speed
        (:func:`asefilm.kernels.gel.build_angles` sorts them).  The angle
        terms are never modified in place: their grouping by vertex and
        their packs for the kernel are derived once and kept
        (:attr:`angle_groups`, :attr:`angle_packs`); replace the arrays
        (``dataclasses.replace``) to change them.
    rest_angles : (A,) float64, rad
    k_angle : (A,) float64, pN um/rad^2
    anchored : (G,) bool
        Particles held fixed (near the lateral faces of the box).
    params : GelParameters
    extent : (3,) float, um
        The box ``(Lx, Ly, Lz)``: centred on the origin, or ``0 <= z <= Lz``
        with a substrate.
    substrate : bool
    seed : int
    """

    positions: np.ndarray
    bonds: np.ndarray
    rest_lengths: np.ndarray
    k_bond: np.ndarray
    angles: np.ndarray
    rest_angles: np.ndarray
    k_angle: np.ndarray
    anchored: np.ndarray
    params: GelParameters
    extent: tuple
    substrate: bool = False
    seed: int = 0
    _groups: tuple = field(default=None, init=False, repr=False, compare=False)
    _packs: dict = field(default=None, init=False, repr=False, compare=False)

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[0])

    @property
    def angle_groups(self) -> tuple:
        """The angles grouped by vertex, :func:`asefilm.kernels.gel.group_angles`.

        Derived from :attr:`angles` on first use and kept while the same
        array is the network's angles.
        """
        cached = self._groups
        if cached is None or cached[0] is not self.angles:
            a = np.ascontiguousarray(self.angles, dtype=np.int64).reshape(-1, 3)
            cached = (self.angles, group_angles(a))
            self._groups = cached
        return cached[1]

    @property
    def angle_packs(self) -> tuple:
        """The arguments of :func:`asefilm.kernels.gel.packed_angle_forces` after the positions.

        ``(values, members, vertex, arm_ptr, arms, pair_ptr, pairs)``: the
        packs of :func:`asefilm.kernels.gel.pack_angles` and the rest angles
        and stiffnesses of their slots (:func:`asefilm.kernels.gel.pack_values`).
        The packs are derived on first use and kept while the same array is
        the network's angles, the values while the same arrays are also its
        rest angles and stiffnesses.
        """
        c = self._packs
        if c is None or c["angles"] is not self.angles:
            a = np.ascontiguousarray(self.angles, dtype=np.int64).reshape(-1, 3)
            c = {"angles": self.angles, "packs": pack_angles(a), "rest": None, "k": None,
                 "bounds": {}}
            self._packs = c
        if c["rest"] is not self.rest_angles or c["k"] is not self.k_angle:
            c["rest"], c["k"] = self.rest_angles, self.k_angle
            c["values"] = pack_values(c["packs"][6], np.ascontiguousarray(self.rest_angles, float),
                                      np.ascontiguousarray(self.k_angle, float))
        return (c["values"],) + c["packs"][:6]

    def angle_terms(self, positions, want_virial=False):
        """Energies, forces and virials of the angle term alone (kernel arrays).

        Parameters
        ----------
        positions : (G, 3) float64 ndarray, um
            C-contiguous gel positions (not checked: the calculator's hot path).
        want_virial : bool

        Returns
        -------
        energies (G,) pN um, forces (G, 3) pN, virials (G, 3, 3) pN um
        (shape (0, 3, 3) unless ``want_virial``):
        :func:`asefilm.kernels.gel.packed_angle_forces`.
        """
        packs = self.angle_packs
        nth = _numba.num_threads()
        bounds = self._packs["bounds"].get(nth)
        if bounds is None:
            bounds = self._packs["bounds"][nth] = pack_bounds(packs[5], nth)
        return _gel_kernels.packed_angle_forces(len(self.angles), positions, *packs, bounds,
                                                want_virial)

    def compute(self, positions=None, *, want_virial=False, terms=("bonds", "angles")):
        """Energies, forces and virials of the network at ``positions``.

        Parameters
        ----------
        positions : (G, 3) array_like, um, optional
            Default: the prepared positions.
        want_virial : bool
            Also return per-agent virials (centroid convention,
            :mod:`asefilm.kernels.gel`).
        terms : sequence of {"bonds", "angles"}

        Returns
        -------
        dict
            ``energy`` (pN um), ``energies`` (G,) pN um, ``forces`` (G, 3) pN,
            and ``virials`` (G, 3, 3) pN um when asked for.
        """
        x = self.positions if positions is None else np.ascontiguousarray(positions, float)
        G = self.n_particles
        if x.shape != (G, 3):
            raise ValueError(f"positions must have shape ({G}, 3), got {x.shape}")
        unknown = [t for t in terms if t not in ("bonds", "angles")]
        if unknown:
            raise ValueError(f"terms {unknown} unknown; allowed: ['bonds', 'angles']")
        nth = _numba.num_threads()
        E = np.zeros(G)
        F = np.zeros((G, 3))
        W = np.zeros((G, 3, 3)) if want_virial else None
        if "bonds" in terms and len(self.bonds):
            e, f, w = bond_forces(G + len(self.bonds) // 8, x, self.bonds, self.rest_lengths,
                                  self.k_bond, term_bounds(len(self.bonds), nth), want_virial)
            E += e
            F += f
            if want_virial:
                W += w
        if "angles" in terms and len(self.angles):
            e, f, w = self.angle_terms(x, want_virial)
            E += e
            F += f
            if want_virial:
                W += w
        out = {"energy": float(E.sum()), "energies": E, "forces": F}
        if want_virial:
            out["virials"] = W
        return out

    def split(self, movable):
        """Split the terms by mobility: ``(active, frozen)`` networks.

        ``active`` keeps the bonds and angles with at least one member where
        ``movable`` is True, ``frozen`` the others (all members held fixed);
        both keep every particle, so their kernels take the same positions.
        Rest values and stiffnesses go with their terms; the angles stay
        sorted by vertex.

        Parameters
        ----------
        movable : (G,) bool array_like
        """
        m = np.asarray(movable, bool)
        if m.shape != (self.n_particles,):
            raise ValueError(f"movable must have shape ({self.n_particles},), got {m.shape}")
        mb = m[self.bonds].any(axis=1) if len(self.bonds) else np.zeros(0, bool)
        ma = m[self.angles].any(axis=1) if len(self.angles) else np.zeros(0, bool)

        def part(b, a):
            return dataclasses.replace(
                self, bonds=self.bonds[b], rest_lengths=self.rest_lengths[b],
                k_bond=self.k_bond[b], angles=self.angles[a], rest_angles=self.rest_angles[a],
                k_angle=self.k_angle[a])
        return part(mb, ma), part(~mb, ~ma)

    def subnetwork(self, keep) -> "GelNetwork":
        """The network restricted to the particles in ``keep`` ((G,) bool),
        renumbered in their order, with the terms whose members are all kept."""
        keep = np.asarray(keep, bool)
        new = -np.ones(self.n_particles, np.int64)
        new[keep] = np.arange(int(keep.sum()))
        inner = self.split(~keep)[1]  # the terms with no member outside keep
        return dataclasses.replace(
            inner, positions=np.ascontiguousarray(self.positions[keep]),
            bonds=np.ascontiguousarray(new[inner.bonds]),
            angles=np.ascontiguousarray(new[inner.angles]).reshape(-1, 3),
            anchored=self.anchored[keep])

    def soften(self, factor, region) -> "GelNetwork":
        """A copy with stiffnesses divided by ``factor`` inside ``region``.

        A bond is softened when its midpoint lies in the region, an angle when
        its vertex does (paper: a cylinder of radius 20 um, 10-25x softer).

        Parameters
        ----------
        factor : float
            Softening factor, ``factor >= 1`` (10 makes the region 10x softer).
        region : Cylinder or callable
            ``region(points) -> (M,) bool`` for (M, 3) points in um.
        """
        f = float(factor)
        if not (math.isfinite(f) and f >= 1.0):
            raise ValueError(f"factor (softening factor) must be finite and >= 1, got {factor!r}")
        if not callable(region):
            raise TypeError(f"region must be a Cylinder or a callable points -> mask, "
                            f"got {type(region).__name__}")
        x = self.positions
        mid = 0.5 * (x[self.bonds[:, 0]] + x[self.bonds[:, 1]])
        mb = np.asarray(region(mid), bool)
        ma = np.asarray(region(x[self.angles[:, 1]]), bool) if len(self.angles) else \
            np.zeros(0, bool)
        if mb.shape != (len(self.bonds),) or ma.shape != (len(self.angles),):
            raise ValueError("region must return one bool per point")
        kb = self.k_bond.copy()
        ka = self.k_angle.copy()
        kb[mb] /= f
        ka[ma] /= f
        return dataclasses.replace(self, k_bond=kb, k_angle=ka)

    def to_atoms(self):
        """The gel particles as ``ase.Atoms`` agents (:data:`asefilm.agents.ARRAY_SPECS`).

        ``species = GEL``, zero directors and lengths, radius ``R_gel``,
        ``cell_id = parent_id = -1``, the anchored mask; symbol ``O``.
        """
        from ase import Atoms

        G = self.n_particles
        atoms = Atoms(SYMBOLS[GEL] * G if G else "", positions=self.positions)
        atoms.set_momenta(np.zeros((G, 3)))
        for name, (dtype, shape, fill) in ARRAY_SPECS.items():
            atoms.new_array(name, np.full((G,) + shape, fill, dtype=dtype))
        atoms.arrays["species"][:] = GEL
        atoms.arrays["radius"][:] = self.params.R_gel
        atoms.arrays["anchored"][:] = self.anchored
        atoms.info["time"] = 0.0
        atoms.info["next_cell_id"] = 0
        return atoms


def _number(name, value):
    """``value`` as a float; a bool, a string or anything but a real number
    (``numbers.Real``, numpy scalars included) is a TypeError naming ``name``."""
    if not is_real(value):
        raise TypeError(f"{name} must be a real number, got {value!r} "
                        f"of type {type(value).__name__}")
    return float(value)


def _numbers(name, value):
    """``value`` as a float array; bools, strings and other non-numbers are a
    TypeError naming ``name``."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        a = None
    if a is None or a.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be real numbers, got {value!r}")
    return a.astype(float)


def _extent(extent, params):
    e = _numbers("extent", extent)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise ValueError(f"extent must be three finite lengths (Lx, Ly, Lz) in um, got {extent!r}")
    lo = 4.0 * params.spacing
    if np.any(e < lo):
        raise ValueError(f"extent = {tuple(float(v) for v in e)} um: every side must be at "
                         f"least 4 spacing = {lo:.6g} um")
    return e


def prepare_gel(params: GelParameters | None = None, extent=(20.0, 20.0, 20.0), *, seed,
                vacate_center=(0.0, 0.0, 0.0), vacate_radius=None, shape="sphere",
                substrate=False, anchor_width=None, k_r=None,
                glass_overlap=None) -> GelNetwork:
    """An amorphous, stress-free gel network filling a box (see module docstring).

    Every numeric argument must be a real number (Python or numpy; a bool or
    a string such as ``"2.5"`` is a TypeError).

    Parameters
    ----------
    params : GelParameters, optional
        Defaults if omitted.
    extent : (3,) array_like, um
        Box ``(Lx, Ly, Lz)``, centred on the origin; with ``substrate`` the
        box spans ``0 <= z <= Lz`` and particle centres ``R_gel <= z <= Lz``
        (no overlap with the substrate plane z = 0, unless ``glass_overlap``
        puts the bottom layer in contact with it). Each side at least
        ``4 spacing``.
    seed : int
        Seed of the generator, a non-negative int (not a bool); the same seed
        gives the same network, bit for bit.
    vacate_center : (3,) array_like, um
        Centre of the vacated region (the founder), inside the box.
    vacate_radius : float, um, optional
        No particle centre closer than this to ``vacate_center``; default
        ``params.vacate_radius``; 0 vacates nothing.  Smaller than half the
        smallest side of the box.
    shape : {"sphere", "hemisphere"}
        Vacated region: a ball (G-I) or the half ball ``z >= vacate_center z`` (G-II).
    substrate : bool
        Box above the substrate plane z = 0 (G-II).
    anchor_width : float, um, optional
        Anchor particles within this distance of the faces ``x = +-Lx/2``,
        ``y = +-Ly/2``; default ``params.anchor_width``; below half of the
        smaller lateral side.
    k_r : float, pN/um, optional
        Bond stiffness; default ``params.k_r`` (from ``E_gel`` and the stored
        calibration).  ``k_zeta`` follows as ``k_zeta_ratio k_r spacing^2``.
    glass_overlap : float, um, optional
        With ``substrate``: the particles of the bottom layer (centres
        within :data:`BOTTOM_LAYER` spacings above ``z = R_gel``) are placed
        at ``z = R_gel - glass_overlap``, in contact with the glass, before
        the bonds are made (so the network is stress-free there too): a gel
        adhered to the glass, as G-II needs (0: the layer rests flat at
        ``z = R_gel``, touching the glass without overlap, so nothing holds
        it there; what :func:`glass_equilibrium_overlap` gives where the
        adhesion never beats the contact).  At the adhesive equilibrium
        (:func:`glass_equilibrium_overlap`, what
        :func:`asefilm.scenes.sandwiched` passes) the glass exerts no force
        on them.  Without it (None) no particle touches the glass, so neither
        the gel-substrate contact nor its adhesion acts until one is pressed
        onto it.  In ``[0, R_gel)``.

    Returns
    -------
    GelNetwork

    Examples
    --------
    >>> from asefilm.gel import GelParameters, prepare_gel
    >>> net = prepare_gel(GelParameters(), (8.0, 8.0, 8.0), seed=1, vacate_radius=2.0)
    >>> abs(net.compute()["energy"]) < 1e-20
    True
    """
    params = GelParameters() if params is None else params
    if not isinstance(params, GelParameters):
        raise TypeError(f"params must be GelParameters, got {type(params).__name__}")
    check_seed(seed)
    e = _extent(extent, params)
    if shape not in ("sphere", "hemisphere"):
        raise ValueError(f"shape must be 'sphere' or 'hemisphere', got {shape!r}")
    rv = params.vacate_radius if vacate_radius is None else _number("vacate_radius",
                                                                    vacate_radius)
    if not (math.isfinite(rv) and 0.0 <= rv < 0.5 * e.min()):
        raise ValueError(f"vacate_radius = {rv!r} um must be in [0, {0.5 * e.min():.6g}) "
                         f"um (half the smallest side of the box {tuple(float(v) for v in e)})")
    c = _numbers("vacate_center", vacate_center)
    lo = np.array([-e[0] / 2, -e[1] / 2, 0.0 if substrate else -e[2] / 2])
    hi = lo + e
    if c.shape != (3,) or not np.all(np.isfinite(c)) or np.any(c < lo) or np.any(c > hi):
        raise ValueError(f"vacate_center = {vacate_center!r} um must be a point inside the box "
                         f"{lo.tolist()} .. {hi.tolist()}")
    if glass_overlap is not None:
        go = _number("glass_overlap", glass_overlap)
        if not substrate:
            raise ValueError("glass_overlap places the bottom layer on the glass: it needs "
                             "substrate=True")
        if not (math.isfinite(go) and 0.0 <= go < params.R_gel):
            raise ValueError(f"glass_overlap = {glass_overlap!r} um must be in [0, R_gel = "
                             f"{params.R_gel:g}) um")
    aw = params.anchor_width if anchor_width is None else _number("anchor_width", anchor_width)
    if not (math.isfinite(aw) and 0.0 <= aw < 0.5 * min(e[0], e[1])):
        raise ValueError(f"anchor_width = {aw!r} um must be in "
                         f"[0, {0.5 * min(e[0], e[1]):.6g}) um (half the smaller lateral side)")
    if k_r is None:
        k_r = params.k_r
    else:
        k_r = _number("k_r (bond stiffness, pN/um)", k_r)
        if not (math.isfinite(k_r) and k_r > 0):
            raise ValueError(f"k_r (bond stiffness, pN/um) must be finite and > 0, got {k_r!r}")
    # the periodic box in which the packing is made
    box = e.copy()
    base = lo.copy()
    if substrate:
        box[2] = e[2] - params.R_gel
        base[2] = params.R_gel
        if box[2] < 4.0 * params.spacing:
            raise ValueError(f"extent z = {e[2]!r} um leaves {box[2]:.6g} um above the "
                             f"substrate layer R_gel; at least 4 spacing = "
                             f"{4.0 * params.spacing:.6g} um are needed")
    G = int(round(params.number_density * float(np.prod(box))))
    if G > MAX_PARTICLES:
        raise ValueError(f"extent = {tuple(float(v) for v in e)} um holds {G} particles at "
                         f"spacing {params.spacing} um, more than MAX_PARTICLES = {MAX_PARTICLES}")
    rng = np.random.default_rng(seed)
    x = rng.random((G, 3)) * box
    # spatial order (blocks of ~4 spacing) for memory locality in the kernels
    blk = np.floor(x / (4.0 * params.spacing)).astype(np.int64)
    nblk = blk.max(axis=0) + 1
    x = x[np.argsort((blk[:, 0] * nblk[1] + blk[:, 1]) * nblk[2] + blk[:, 2], kind="stable")]
    x = np.ascontiguousarray(x)
    d0 = params.packing_diameter
    relax_soft_spheres(x, box, d0, 0.5 * d0, PACKING_STEPS)
    x += base
    if substrate and glass_overlap is not None:
        # the bottom layer flat on the glass, at the given overlap
        x[x[:, 2] < params.R_gel + BOTTOM_LAYER * params.spacing, 2] = params.R_gel - go
    if rv > 0:
        r2 = np.sum((x - c) ** 2, axis=1)
        gone = r2 < rv * rv
        if shape == "hemisphere":
            gone &= x[:, 2] >= c[2]
        x = x[~gone]
    bonds = _bonds(x, params.bond_cutoff)
    # a particle left without bonds (a corner of the box) would float free
    deg = np.bincount(bonds.ravel(), minlength=len(x))
    if np.any(deg == 0):
        x = x[deg > 0]
        bonds = _bonds(x, params.bond_cutoff)
    x = np.ascontiguousarray(x)
    rest = bond_lengths(x, bonds)
    if params.k_zeta_ratio > 0:
        angles = build_angles(len(x), bonds, rest, params.angle_cutoff)
    else:
        angles = np.zeros((0, 3), np.int64)
    theta0 = angle_values(x, angles)
    anchored = (np.abs(x[:, 0]) > 0.5 * e[0] - aw) | (np.abs(x[:, 1]) > 0.5 * e[1] - aw)
    return GelNetwork(positions=x, bonds=bonds, rest_lengths=rest,
                      k_bond=np.full(len(bonds), k_r),
                      angles=angles, rest_angles=theta0,
                      k_angle=np.full(len(angles), params.k_zeta_ratio * k_r * params.spacing**2),
                      anchored=anchored, params=params, extent=tuple(float(v) for v in e),
                      substrate=bool(substrate), seed=int(seed))


def _bonds(x, cutoff):
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(cutoff, output_type="ndarray").astype(np.int64)
    pairs.sort(axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.ascontiguousarray(pairs[order])


def biaxial_compression(network: GelNetwork, strain=0.2, *, positions=None,
                        center=(0.0, 0.0)) -> np.ndarray:
    """Positions with the anchored particles moved by a lateral biaxial strain.

    ``x -> cx + (1 - strain)(x - cx)``, ``y -> cy + (1 - strain)(y - cy)`` for
    anchored particles; the others are left where they are (the dynamics
    relaxes them).  Paper: ``dLx/Lx = dLy/Ly = 0.2``.

    Parameters
    ----------
    network : GelNetwork
    strain : float
        Compressive strain of the lateral boundary, ``0 <= strain < 1``
        (negative values stretch, down to -1).
    positions : (G, 3) array_like, um, optional
        Current gel positions (default: the prepared ones).
    center : (2,) array_like, um
        Fixed point of the compression in the x-y plane.

    Returns
    -------
    (G, 3) float64 ndarray, um
    """
    s = float(strain)
    if not (math.isfinite(s) and -1.0 < s < 1.0):
        raise ValueError(f"strain = {strain!r} must be in (-1, 1) (compression positive)")
    x = network.positions if positions is None else np.asarray(positions, float)
    if x.shape != network.positions.shape:
        raise ValueError(f"positions must have shape {network.positions.shape}, got {x.shape}")
    cxy = np.asarray(center, float)
    if cxy.shape != (2,) or not np.all(np.isfinite(cxy)):
        raise ValueError(f"center must be two finite numbers (x, y) in um, got {center!r}")
    out = np.array(x, dtype=float, copy=True)
    a = network.anchored
    out[a, :2] = cxy + (1.0 - s) * (out[a, :2] - cxy)
    return out


# ----------------------------------------------------------------------
# the frozen far field


def _poisson(nu):
    """``nu`` as a float in ``(-1, 0.5)``, the range of an isotropic elastic solid."""
    n = _number("nu (Poisson's ratio)", nu)
    if not (-1 < n < 0.5):
        raise ValueError(f"nu (Poisson's ratio) must be in (-1, 0.5) (an isotropic elastic "
                         f"solid), got {nu!r}")
    return n


def _lame_c(nu):
    """``c = (1 + nu)/(2 (1 - 2 nu)) = 3K/(4G)`` of the thick-shell solution."""
    nu = _poisson(nu)
    return (1 + nu) / (2 * (1 - 2 * nu))


#: Measured error constant of the elastic far-field boundary
#: (``ActiveRegion(boundary="elastic")``): the compliance of a loaded cavity
#: of radius ``a`` with the moving gel cut at ``b`` and the springs of
#: :class:`ElasticBoundary` in place of the gel beyond is off by at most
#: ``ELASTIC_BOUNDARY_ERROR (a/b)^3`` (``python benchmarks/bench_far_field.py``:
#: a = 3.5 um in a 44 um cube, isotropic, axisymmetric and shear loads,
#: 1.5 <= b/a <= 4 against b = 5 a; largest error 1.3 % at b = 2 a, fitted
#: constant 0.21 for the worst load; a fixed surface: 2.09).
ELASTIC_BOUNDARY_ERROR = 0.25

#: The same for a gel on the glass (G-II, :func:`asefilm.scenes.sandwiched`),
#: as a table ``(rho, C, F)`` interpolated linearly in ``rho`` (clamped at
#: its ends) by :func:`glass_error_constant` (``C``) and
#: :func:`glass_fixed_factor` (``F``, the fixed surface's error over the
#: thick-shell law's).  ``rho = k_glass/(E_gel R_gel)`` measures how firmly
#: the glass holds the gel's bottom layer in its normal
#: (:func:`glass_normal_stiffness`: 4,360 pN/um per sphere at the defaults,
#: so ``rho`` = 14.5 / 0.436 / 0.145 / 0.0436 at 300 Pa / 10 / 30 / 100 kPa;
#: 0 a bottom free of the glass).  Measured with ``python
#: benchmarks/bench_far_field.py --scene GII --height 44 [--E-gel E | --glass
#: free]``: a half ball of a = 3.5 um vacated on the glass, a gel 44 um wide
#: and high, the three loads, 1.5 <= b/a <= 5 against the whole gel moving.
#: ``C`` rounds up the worst ``|error| (b/a)^3`` of the elastic rows with
#: 2 <= b/a <= 3 (0.40 / 0.48 / 0.55 / 1.04 / 1.47 from 300 Pa to the free
#: bottom on the loose bottom layer the table was made from; 0.44 / 0.50 /
#: 0.52 / 0.98 / 1.39 with the layer adhered to the glass; 0.504 for the
#: smaller cavity of the test, a = 2.5 um, b = 2 a, 10 kPa).  ``F`` is the
#: fixed rows' largest stiffness error over the law (over the loads and
#: 1.5 <= b/a <= 5: 1.08 / 1.72 / 2.83 / 4.09 / 5.2 loose, 1.08 / 1.72 /
#: 2.74 / 3.92 / 4.95 adhered, at 4 a for 300 Pa and at 5 a for the rest)
#: raised by a fifth, as the whole
#: box is itself held at its anchors (6.3 a) and so too stiff by about
#: 0.5-0.9 % (the elastic rows at 4-5 a show it).  Both are measured to
#: b = 5 a; a free bottom's ``F`` still grows there (1.6 at 2 a, 4.9 at 5 a),
#: so the fixed surface's radius for 5 % beyond 5 a (100 kPa: 5.9 a; a free
#: bottom: 6.4 a) is extrapolated.  Softer glass, larger
#: errors: the springs stand for the gel's mirror image below a glass that
#: holds it, and a free bottom's error decays slower than ``(a/b)^3``.
GLASS_ERROR_TABLE = ((0.0, 1.6, 6.3), (0.0436, 1.1, 5.0), (0.145, 0.6, 3.5),
                     (0.436, 0.55, 2.1), (14.5, 0.45, 1.3))


def _glass_force(params, R_gel, d):
    """``F_z`` (pN) of the gel-substrate term on spheres of radius ``R_gel``
    at overlaps ``d`` (array, um): ``dE/d delta``, > 0 pushes out
    (:func:`asefilm.kernels.substrate.gel_substrate_forces` itself)."""
    from .kernels.substrate import gel_substrate
    d = np.atleast_1d(np.asarray(d, float))
    x = np.zeros((len(d), 3))
    x[:, 2] = R_gel - d
    return gel_substrate(x, np.full(len(d), float(R_gel)), E1=params.E1, Sigma1=params.Sigma1,
                         adhesion_width=params.adhesion_width, want_virial=False)[1][:, 2]


def glass_equilibrium_overlap(params, R_gel):
    """The overlap ``delta*`` (um) of a gel sphere of radius ``R_gel`` (um)
    with the glass at the adhesive equilibrium of the gel-substrate energy
    ``E1 R_gel^(1/2) delta^(5/2) - Sigma1 pi R_gel A_e(delta)``
    (``params``: the model's :class:`~asefilm.parameters.Parameters`;
    ``A_e`` the contact area smoothed over ``adhesion_width``), where no
    force acts and the energy is a (local) minimum: ``(5/2) E1 R_gel^(1/2)
    delta*^(3/2) = pi Sigma1 R_gel`` (0.054 um at the defaults) when that
    lies beyond ``adhesion_width``; else the stable root inside the
    smoothed onset (found by bisection), or 0 where the contact's repulsion
    exceeds the adhesion at every overlap (no adhesive equilibrium: the
    sphere rests on the glass untouched). 0 without contact stiffness or
    adhesion."""
    E1, S1 = float(params.E1), float(params.Sigma1)
    if not (E1 > 0 and S1 > 0):
        return 0.0
    d = (math.pi * S1 * R_gel / (2.5 * E1 * math.sqrt(R_gel))) ** (2.0 / 3.0)
    e = float(params.adhesion_width)
    if d >= e:
        return d
    # inside the onset: F > 0 at small overlaps (the contact's d^1.5 beats
    # the onset's d^2) and at e; the stable root is the last crossing of F
    # from negative to positive
    grid = np.linspace(0.0, e, 4097)[1:]
    f = _glass_force(params, R_gel, grid)
    up = np.flatnonzero((f[:-1] < 0) & (f[1:] >= 0))
    if not len(up):
        return 0.0
    lo, hi = grid[up[-1]], grid[up[-1] + 1]
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _glass_force(params, R_gel, mid)[0] < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def glass_normal_stiffness(params, R_gel):
    """The glass's normal stiffness (pN/um) on a gel sphere of radius
    ``R_gel`` (um) at the adhesive equilibrium
    (:func:`glass_equilibrium_overlap`): ``(15/4) E1 R_gel^(1/2)
    delta*^(1/2)``, less the smoothed adhesion onset's curvature ``6 pi
    Sigma1 R_gel t (1 - t)/e`` (``t = delta*/e``) where ``delta*`` lies inside
    it; 0 without contact stiffness or adhesion."""
    dstar = glass_equilibrium_overlap(params, R_gel)
    if not dstar > 0:
        return 0.0
    from .kernels.substrate import gel_substrate_stiffness
    return float(gel_substrate_stiffness(dstar, R_gel, float(params.E1), float(params.Sigma1),
                                         float(params.adhesion_width), signed=True))


def _glass_table(rho, col):
    t = GLASS_ERROR_TABLE
    r = 0.0 if rho is None else float(rho)
    if not (math.isfinite(r) and r >= 0):
        raise ValueError(f"rho must be a ratio >= 0, got {rho!r}")
    return float(np.interp(r, [p[0] for p in t], [p[col] for p in t]))


def glass_error_constant(rho=None):
    """``C`` of the elastic boundary's error ``C (a/b)^3`` on the glass for
    the glass-to-gel stiffness ratio ``rho`` (:data:`GLASS_ERROR_TABLE`;
    None: the free bottom, the largest)."""
    return _glass_table(rho, 1)


def glass_fixed_factor(rho=None):
    """The fixed surface's error on the glass over the thick-shell law's,
    for the glass-to-gel stiffness ratio ``rho`` (:data:`GLASS_ERROR_TABLE`;
    None: the free bottom, the largest)."""
    return _glass_table(rho, 2)


def confinement_error(a, b, nu=POISSON_RATIO, boundary="fixed", glass=False, rho=None):
    """Relative error of the confinement stiffness of a gel held at radius ``b``.

    A spherical cavity of radius ``a`` in a linear-elastic gel (Poisson's
    ratio ``nu``) resists an inner pressure with the stiffness
    ``p/u(a) = 4 G/a`` in an infinite gel.  With the gel's surface at
    ``r = b`` held fixed (``u(b) = 0``) the thick-shell Lame solution
    ``u = A r + B/r^2`` gives
    ``p/u(a) = 4G/a (1 + c x)/(1 - x)``, ``x = (a/b)^3``,
    ``c = (1 + nu)/(2 (1 - 2 nu))``: too stiff by ``(1 + c) x`` to first
    order (2.09 ``(a/b)^3`` at ``nu = 0.22``).  With a traction-free surface
    (``boundary="free"``) it is ``4G/a (1 - x)/(1 + x/c)``: too soft by
    ``(1 + 1/c) x``.  With the springs of :class:`ElasticBoundary` at ``b``
    (``boundary="elastic"``: the exterior's exact response to the uniform
    expansion, ``4 G/b`` per unit area) the isotropic error vanishes in the
    continuum; the measured bound over isotropic and anisotropic loads of
    the particle gel is ``ELASTIC_BOUNDARY_ERROR x`` (either sign), and
    ``glass_error_constant(rho) x`` for a half ball on the glass
    (``glass=True``, G-II).  Returns the relative error (a fraction,
    positive for all three).

    Parameters
    ----------
    a, b : float, um
        Biofilm (cavity) radius and the radius of the held surface, ``0 <= a < b``.
    nu : float
        Poisson's ratio, ``-1 < nu < 0.5``.
    boundary : {"fixed", "free", "elastic"}
    glass : bool
        A gel on the glass (G-II): the measured constant of the elastic
        boundary there, and the fixed surface's thick-shell error times the
        measured :func:`glass_fixed_factor` (the free surface keeps the law).
    rho : float, optional
        On the glass, the glass-to-gel stiffness ratio of
        :func:`glass_error_constant` (None: a bottom free of the glass).
    """
    a = _number("a", a)
    b = _number("b", b)
    if not (0 <= a < b and math.isfinite(b)):
        raise ValueError(f"need 0 <= a < b (um), got a = {a!r}, b = {b!r}")
    c = _lame_c(nu)
    x = (a / b) ** 3
    if boundary == "fixed":
        return (glass_fixed_factor(rho) if glass else 1.0) * ((1 + c * x) / (1 - x) - 1.0)
    if boundary == "free":
        return 1.0 - (1 - x) / (1 + x / c)
    if boundary == "elastic":
        return (glass_error_constant(rho) if glass else ELASTIC_BOUNDARY_ERROR) * x
    raise ValueError(f"boundary must be 'fixed', 'free' or 'elastic', got {boundary!r}")


def frozen_radius(a, tolerance, nu=POISSON_RATIO, boundary="fixed", glass=False, rho=None):
    """The smallest ``b`` with ``confinement_error(a, b, nu, boundary, glass, rho) <= tolerance``.

    Fixed surface: ``(1 + c x)/(1 - x) = 1 + tol`` gives
    ``x = tol/(1 + c + tol)``, ``b = a x^(-1/3)``: 3.5 a for 5 %, 2.8 a for
    10 %, 4.7 a for 2 % (``nu = 0.22``).  Elastic boundary:
    ``b = a (ELASTIC_BOUNDARY_ERROR/tol)^(1/3)``: 1.7 a for 5 %, 2.3 a for 2 %
    (below ``a`` for ``tol > 0.25``: :class:`ActiveRegion` keeps at least
    ``a + margin``); on the glass :func:`glass_error_constant`: 2.2 a for
    5 % in a 10 kPa gel, 2.8 a at 100 kPa, 3.2 a for a free bottom, and the
    fixed surface's ``tol`` divided by :func:`glass_fixed_factor` (4.5 a
    for 5 % at 10 kPa).  ``a`` (um) is finite and >= 0 and ``nu`` in
    ``(-1, 0.5)`` whatever the boundary.
    """
    a = _number("a (biofilm radius, um)", a)
    if not (math.isfinite(a) and a >= 0):
        raise ValueError(f"a (biofilm radius) must be finite and >= 0 um, got {a!r}")
    tol = _number("tolerance", tolerance)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance must be a positive fraction, got {tolerance!r}")
    c = _lame_c(nu)
    if boundary == "elastic":
        C = glass_error_constant(rho) if glass else ELASTIC_BOUNDARY_ERROR
        return a * (C / tol) ** (1.0 / 3.0)
    if boundary != "fixed":
        raise ValueError(f"boundary must be 'fixed' or 'elastic', got {boundary!r}")
    if glass:
        tol = tol / glass_fixed_factor(rho)
    return a * (tol / (1 + c + tol)) ** (-1.0 / 3.0)


@dataclass(frozen=True)
class ElasticBoundary:
    """Springs that stand in for the gel beyond the moving region.

    The gel outside a sphere of radius ``b`` around a biofilm is an elastic
    body whose displacement is small and smooth (``~1/r^2``).  Holding it
    fixed makes the confinement too stiff by ``2.09 (a/b)^3``
    (:func:`confinement_error`).  Here its terms are left out instead and
    each moving sphere that was bonded to it carries an isotropic spring
    ``k_i/2 |x_i - X_i|^2`` to its stress-free position ``X_i``, with
    ``k_i = (4 G/b) A_i``: ``4 G/b`` is the exterior's exact stiffness per
    unit area under the uniform expansion ``u = u_b (b/r)^2``
    (``sigma_rr = -4 G u_b/b``), and ``A_i`` the sphere's share of the cut
    surface: the stiffness of its cut bonds over the bulk's cut stiffness
    per unit area (so a surface that runs into the box's own anchors or
    faces gets springs only where it cuts gel).  The spring
    acts at the sphere's centre: it adds to the energy, force and stiffness,
    not to the virial.

    Attributes
    ----------
    exterior : (G,) bool
        Gel spheres whose terms are left out (frozen, not evaluated).
    index : (nb,) int64
        Gel spheres carrying a spring.
    k : (nb,) float64, pN/um
    rest : (nb, 3) float64, um
    radius : float, um
        The mean radius of the springs' spheres (``b``).
    reach : (nr,) int64 or None
        The gel spheres a cell can touch: the moving ones and the fixed ones
        within the moving radius (None: every sphere outside the exterior).
        The cell-gel term is evaluated on these alone.
    """

    exterior: np.ndarray
    index: np.ndarray
    k: np.ndarray
    rest: np.ndarray
    radius: float
    reach: np.ndarray | None = None

    def energy_forces(self, xs):
        """``(e (nb,), f (nb, 3))`` of the springs at gel positions ``xs`` (G, 3)."""
        d = xs[self.index] - self.rest
        e = 0.5 * self.k * np.einsum("ij,ij->i", d, d)
        return e, -self.k[:, None] * d


def _cut_stiffness_per_area(net):
    """Bond stiffness cut per unit area by a surface through the bulk (pN/um^3):
    ``(1/V) sum_b k_b l_b / 2`` (a bond of length ``l`` at a random angle
    crosses a plane with probability ``l/2`` per unit area), over the bonds
    whose midpoints lie two cut-offs inside the box."""
    x = net.positions
    lo = x.min(axis=0) + 2 * net.params.bond_cutoff
    hi = x.max(axis=0) - 2 * net.params.bond_cutoff
    if not np.all(hi > lo) or not len(net.bonds):
        return 0.0
    mid = 0.5 * (x[net.bonds[:, 0]] + x[net.bonds[:, 1]])
    inside = np.all((mid >= lo) & (mid <= hi), axis=1)
    return float(np.sum(net.k_bond[inside] * net.rest_lengths[inside])
                 / (2.0 * np.prod(hi - lo)))


class ActiveRegion:
    """Hold the gel far from the biofilm fixed; release it as the biofilm grows.

    Strain around a pressurised cavity decays like ``1/r^2``: gel far from
    the biofilm barely moves, yet evaluating it costs as much as gel next to
    the cells.  This step callback keeps every gel sphere farther than
    ``b`` from the founder's centre anchored, with ``b`` chosen so that the
    confinement stiffness is too high by at most ``tolerance``
    (:func:`confinement_error`, fixed surface at ``b`` around a biofilm of
    radius ``a``, the largest distance of a cell's tip from the centre):
    ``b = max(frozen_radius(a, tolerance), a + margin)``, rounded up to the
    geometric grid ``ratio^k`` um so that the set changes only every
    ``ratio - 1`` growth of ``b``.  Particles are only ever released, never
    frozen again, and a frozen particle has never moved, so releasing one
    is exact: the network is stress-free around it.  The calculator
    evaluates no term whose members are all anchored
    (:class:`asefilm.BiofilmCalculator`), so the cost follows the active gel,
    about ``(4 pi/3) b^3`` times the gel's number density, instead of the box.

    Every integrator of asefilm calls the calculator's ``active_region``
    after each step (scenes set it, ``far_field=``); it can also be appended
    to ``dyn.callbacks`` by hand.  The first update anchors everything
    outside ``b``; later ones only release, and only when ``b`` exceeds the
    largest radius reached so far (:attr:`radius`).  Integrators call it
    after accepted steps only, so a retried step is unaffected.

    ``boundary="elastic"`` replaces the fixed surface by the springs of
    :class:`ElasticBoundary` (set on the calculator as ``gel_boundary``):
    the terms of the gel beyond ``b`` are left out and the spheres bonded to
    it are held by springs of the exterior's stiffness, which makes the
    error ``ELASTIC_BOUNDARY_ERROR (a/b)^3`` (measured) instead of
    ``2.09 (a/b)^3``, so ``b = 1.7 a`` for 5 % instead of ``3.5 a``: 10x
    fewer moving spheres (``(3.5^3 - 1)/(1.7^3 - 1)``).  Releasing is then approximate: the spheres of a
    new shell start displaced by ``u_j (r_j/r)^2``, ``u_j`` the displacement
    of the nearest sphere of the old surface, and the solve relaxes the
    rest (a disturbance of the order of the boundary's error).

    On the glass (a G-II network, ``GelNetwork.substrate``) the region
    is the half ball around the founder's footprint on the glass (``centre``
    defaults to the cells' mean position projected onto ``z = 0``), and the
    elastic boundary's measured constant is :func:`glass_error_constant`
    of the glass-to-gel stiffness ratio :attr:`rho` (``b = 2.2 a`` for 5 %
    in a 10 kPa gel, 2.8 a at 100 kPa) and the fixed surface's error is
    :func:`glass_fixed_factor` times the thick-shell law's.  Its
    springs stand for a thick gel: measured against the whole gel of a slab
    of height ``h`` moving (a = 3.5 um, b = 2 a, 10 kPa), the error is
    that of the thick gel (up to 5.4 %) for ``h >= 2 b`` and three times
    larger (15 %) at
    ``h = 1.4 b``, where the gel above is a plate rather than a half-space.
    So once the required ``b`` exceeds :attr:`SLAB_FRACTION` ``h`` (``h``
    the height of the gel's top sphere) the whole gel is released (a
    :class:`UserWarning` says so once): a thin slab is then solved whole.
    Those constants hold while the glass holds the gel's bottom layer; once
    the gel has peeled off the glass near ``b`` (:attr:`delaminated`) the
    free bottom's, the largest, are taken instead.

    Every numeric argument must be a real number (Python or numpy; a bool or
    a string such as ``"0.05"`` is a TypeError).

    Parameters
    ----------
    atoms : ase.Atoms
        A gel scene: gel spheres first, with a calculator holding the network.
    tolerance : float
        Allowed confinement-stiffness error, a fraction in (0, 1).
    margin : float, um, optional
        Least gel kept moving beyond the biofilm's tip (default ``4 spacing``;
        with the elastic boundary at least ``2 R_gel``, so that no cell reaches
        the gel that is left out).
    centre : (3,) array_like, um, optional
        Default: the mean position of the cells when created.
    ratio : float
        Growth factor of ``b`` between updates (> 1).
    nu : float
        Poisson's ratio (default :data:`POISSON_RATIO`), in ``(-1, 0.5)``
        whatever the boundary (the elastic one's springs take the shear
        modulus ``E/(2 (1 + nu))``).
    boundary : {"fixed", "elastic"}
        The surface at ``b``: held fixed (default) or elastic (above).
    """

    #: on the glass, the elastic boundary's largest ``b`` as a fraction of
    #: the gel's height (above)
    SLAB_FRACTION = 0.5
    # defaults for regions pickled before these attributes existed
    delaminated = False
    _bottom = np.zeros(0, np.int64)
    _bottom_r = np.zeros(0)

    #: on the glass, the gel counts as peeled off up to its far field once a
    #: sphere of its bottom layer has left the glass within this many
    #: spacings of ``b`` (:attr:`delaminated`)
    DELAMINATION_MARGIN = 2.0

    def __init__(self, atoms, tolerance=0.05, *, margin=None, centre=None, ratio=1.1,
                 nu=POISSON_RATIO, boundary="fixed"):
        from .agents import CELL
        net = getattr(atoms.calc, "gel", None)
        if net is None:
            raise ValueError("ActiveRegion needs a gel scene: atoms.calc.gel is None")
        tol = _number("tolerance", tolerance)
        if not (0 < tol < 1):
            raise ValueError(f"tolerance must be a fraction in (0, 1), got {tolerance!r}")
        ratio = _number("ratio", ratio)
        if not (math.isfinite(ratio) and ratio > 1):
            raise ValueError(f"ratio must be finite and > 1, got {ratio!r}")
        margin = 4.0 * net.params.spacing if margin is None else _number("margin", margin)
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be finite and >= 0 um, got {margin!r}")
        nu = _poisson(nu)
        if centre is not None:
            centre = _numbers("centre", centre)
            if centre.shape != (3,) or not np.all(np.isfinite(centre)):
                raise ValueError(f"centre must be three finite coordinates (x, y, z) in um, "
                                 f"got {centre.tolist()}")
        if boundary not in ("fixed", "elastic"):
            raise ValueError(f"boundary must be 'fixed' or 'elastic', got {boundary!r}")
        self.boundary = boundary
        self._per_area = None
        self._R_gel = float(net.params.R_gel)
        G = net.n_particles
        cells = np.flatnonzero(atoms.arrays["species"] == CELL)
        #: whether the gel lies on the glass (a G-II network)
        self.glass = bool(getattr(net, "substrate", False))
        if centre is None:
            if not len(cells):
                raise ValueError("ActiveRegion: no cells to centre on; pass centre=")
            centre = atoms.positions[cells].mean(axis=0)
            if self.glass:
                centre = np.array([centre[0], centre[1], 0.0])  # the footprint on the glass
        self.centre = np.asarray(centre, float).reshape(3)
        #: the gel's height above the glass (um; None off the glass)
        self.height = float(net.positions[:, 2].max()) if self.glass and G else None
        #: on the glass, its stiffness on the gel's bottom layer over
        #: ``E_gel R_gel`` (:func:`glass_error_constant`; None off the glass)
        self.rho = None
        if self.glass:
            # the nominal modulus (a soft cylinder's softer gel would give a
            # larger rho and so a smaller error constant: the nominal one is
            # the conservative choice); without the gel-substrate term the
            # glass holds nothing
            gp = net.params
            held = "gel_substrate" in getattr(atoms.calc, "terms", ())
            self.rho = glass_normal_stiffness(atoms.calc.params, gp.R_gel) / (
                gp.E_gel * gp.R_gel) if held else 0.0
        #: whether the whole gel was released (an elastic boundary on the glass
        #: that outgrew the gel's height, above)
        self.released_all = False
        #: on the glass: whether a sphere of the bottom layer (those touching
        #: the glass when the region was made) has left it within
        #: :attr:`DELAMINATION_MARGIN` spacings of ``b``.  From then on ``b``
        #: takes the free bottom's constants (``rho = 0``, the largest error
        #: of :data:`GLASS_ERROR_TABLE`): the gel beyond ``b``, which the
        #: springs stand for as held by the glass, may be peeled off too
        self.delaminated = False
        self._spacing = float(net.params.spacing)
        self._bottom = np.zeros(0, np.int64)
        if self.glass and G:
            self._bottom = np.flatnonzero(atoms.positions[:G, 2] < self._R_gel)
            if not len(self._bottom):
                # a gel that does not touch the glass (prepare_gel without
                # glass_overlap): nothing holds its bottom
                self.delaminated = True
        self._bottom_r = np.hypot(*(atoms.positions[self._bottom, :2]
                                    - self.centre[:2]).T) if len(self._bottom) else np.zeros(0)
        self.tolerance = tol
        self.margin = margin
        self.ratio = ratio
        self.nu = nu
        self.n_gel = G
        self.base = net.anchored.copy()
        d = np.sqrt(((net.positions - self.centre) ** 2).sum(axis=1))
        self._order = np.argsort(d, kind="stable")
        self._dsorted = d[self._order]
        #: the current radius b (um), updates that changed it, calls as a callback
        self.radius = 0.0
        self.nupdates = 0
        self.ncalls = 0

    def biofilm_radius(self, atoms) -> float:
        """Largest distance (um) of a cell's tip (segment end + R) from the centre."""
        from .agents import CELL
        sp = atoms.arrays["species"]
        cells = np.flatnonzero(sp == CELL)
        if not len(cells):
            return 0.0
        x = atoms.positions[cells] - self.centre
        hu = 0.5 * atoms.arrays["length"][cells, None] * atoms.arrays["director"][cells]
        tip = np.maximum(np.sqrt(((x + hu) ** 2).sum(1)), np.sqrt(((x - hu) ** 2).sum(1)))
        return float((tip + atoms.arrays["radius"][cells]).max())

    def _least_radius(self, a) -> float:
        """The least ``b`` (um) for a biofilm of radius ``a``, before the grid."""
        margin = self.margin
        if self.boundary == "elastic":
            # the calculator lists no contact with the exterior: keep it out of
            # reach of every cell (a sphere touching a tip has its centre within R_gel)
            margin = max(margin, 2.0 * self._R_gel)
        return max(frozen_radius(a, self.tolerance, self.nu, self.boundary, self.glass,
                                 self.held_rho), a + margin, 1.0)

    @property
    def held_rho(self):
        """The glass-to-gel stiffness ratio that the error constants take:
        :attr:`rho`, or 0 (the free bottom) once :attr:`delaminated` (None
        off the glass)."""
        return 0.0 if self.glass and self.delaminated else self.rho

    def _check_delamination(self, atoms):
        """Set :attr:`delaminated` once a bottom-layer sphere within
        :attr:`DELAMINATION_MARGIN` spacings of ``b`` no longer touches the glass."""
        if (self.delaminated or not len(self._bottom) or not self.radius > 0
                or math.isinf(self.radius)):
            return
        off = atoms.positions[self._bottom, 2] >= self._R_gel
        if off.any() and self._bottom_r[off].max() > (
                self.radius - self.DELAMINATION_MARGIN * self._spacing):
            self.delaminated = True

    def required_radius(self, atoms) -> float:
        """``b`` (um) for the current cells, on the grid ``ratio^k``."""
        b = self._least_radius(self.biofilm_radius(atoms))
        k = math.ceil(math.log(b) / math.log(self.ratio) - 1e-12)
        if self.boundary == "elastic" and self.height is not None:
            cap = self.SLAB_FRACTION * self.height
            if b > cap:
                return math.inf  # a slab, not a half-space: the whole gel moves
            return min(self.ratio ** k, cap)  # the grid, but never past the cap
        return self.ratio ** k

    def update(self, atoms, radius=None) -> bool:
        """Release the gel within the required radius (at least ``radius`` um,
        if given); True if anything changed."""
        anch = atoms.arrays["anchored"]
        G = self.n_gel
        if len(anch) < G:
            raise ValueError(f"atoms holds fewer agents ({len(anch)}) than the gel network ({G})")
        self._check_delamination(atoms)
        b = self.required_radius(atoms)  # >= 1 um, so the first call always passes
        if radius is not None:
            r = _number("radius", radius)
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"radius must be a positive number of um, got {radius!r}")
            b = max(b, r)
        if b <= self.radius:
            return False
        if math.isinf(b) and not self.released_all:
            import warnings
            self.released_all = True
            a = self.biofilm_radius(atoms)
            need = self._least_radius(a)
            warnings.warn(f"ActiveRegion: the elastic far-field boundary on the glass stands "
                          f"for a thick gel, b <= {self.SLAB_FRACTION:g} x the gel's height "
                          f"{self.height:.3g} um; the biofilm (radius {a:.3g} um) needs "
                          f"b = {need:.3g} um, so the whole gel now moves (a thin slab is "
                          f"solved whole)", UserWarning, stacklevel=2)
        self.radius = b
        release = self._order[:int(np.searchsorted(self._dsorted, b, side="right"))]
        keep = self.base[release]
        if self.nupdates == 0:  # first call: freeze everything outside b
            frozen = np.ones(G, bool)
            frozen[release[~keep]] = False
            new = frozen | self.base
            changed = not np.array_equal(anch[:G], new)
            anch[:G] = new
        else:
            r = release[~keep]
            r = r[anch[r]]
            changed = bool(len(r))
            if changed and self.boundary == "elastic":
                self._extrapolate(atoms, r)
            anch[r] = False
        calc = atoms.calc
        if self.boundary == "elastic":
            # b grew: new springs if a shell was released, and in any case the
            # fixed spheres within the new b join those a cell can reach
            calc.gel_boundary = self._springs(calc, anch[:G])
            calc.results.clear()  # the terms changed, not the positions: evaluate again
        elif self.nupdates == 0 and getattr(calc, "gel_boundary", None) is not None:
            calc.gel_boundary = None  # a fixed surface replaces an earlier elastic one
            calc.results.clear()
        self.nupdates += 1
        return changed

    def _extrapolate(self, atoms, new):
        """Start the spheres ``new`` of a released shell on the far field of the
        old surface: ``u_j (r_j/r)^2`` from its nearest sphere ``j``."""
        from scipy.spatial import cKDTree
        old = getattr(atoms.calc, "gel_boundary", None)
        if old is None or not len(old.index):
            return
        net = atoms.calc.gel
        u = atoms.positions[old.index] - old.rest
        _, j = cKDTree(old.rest).query(net.positions[new])
        rj = np.linalg.norm(old.rest[j] - self.centre, axis=1)
        rn = np.maximum(np.linalg.norm(net.positions[new] - self.centre, axis=1), 1e-9)
        pos = atoms.positions.copy()
        pos[new] = net.positions[new] + u[j] * ((rj / rn) ** 2)[:, None]
        atoms.positions = pos

    def _springs(self, calc, anchored):
        """The :class:`ElasticBoundary` of the moving set ``~anchored``."""
        net = calc.gel
        exterior = anchored & ~self.base
        # a cell stays within b - 2 R_gel of the centre (required_radius): the
        # spheres it can touch move, or are fixed ones within b
        within = np.zeros(net.n_particles, bool)
        within[self._order[:int(np.searchsorted(self._dsorted, self.radius, side="right"))]] = True
        reach = np.flatnonzero(~exterior & (~anchored | within))
        bd = net.bonds
        ext = exterior[bd]
        cut = ext[:, 0] ^ ext[:, 1]
        inner = np.where(ext[cut, 0], bd[cut, 1], bd[cut, 0])
        ok = ~anchored[inner]
        w = np.zeros(net.n_particles)
        np.add.at(w, inner[ok], net.k_bond[cut][ok])
        idx = np.flatnonzero(w > 0)
        if not len(idx):
            return ElasticBoundary(exterior, idx, np.zeros(0), np.zeros((0, 3)), self.radius,
                                   reach)
        X = net.positions[idx]
        bs = float(np.sum(w[idx] * np.linalg.norm(X - self.centre, axis=1)) / w[idx].sum())
        if self._per_area is None:
            self._per_area = _cut_stiffness_per_area(net)
        area = w[idx] / self._per_area if self._per_area > 0 else \
            (2.0 if self.glass else 4.0) * math.pi * bs**2 * w[idx] / w[idx].sum()
        p = net.params
        E = (MODULUS_CALIBRATION["modulus_per_kr"] * float(net.k_bond[cut][ok].mean())
             / p.spacing) if _calibrated_for(p) else p.E_gel
        shear = E / (2.0 * (1.0 + self.nu))
        k = 4.0 * shear / bs * area
        return ElasticBoundary(exterior, idx, k, X.copy(), bs, reach)

    def __call__(self, dyn, time=None, dt=None):
        self.ncalls += 1
        self.update(dyn.atoms)

    def active_fraction(self, atoms) -> float:
        """Fraction of the gel spheres that move."""
        return float(np.mean(~atoms.arrays["anchored"][:self.n_gel])) if self.n_gel else 0.0

    def error(self, atoms) -> float:
        """:func:`confinement_error` of the current biofilm radius and ``b``."""
        a = self.biofilm_radius(atoms)
        if math.isinf(self.radius) and a < self.radius:
            return 0.0  # the whole gel moves: the box itself
        return (confinement_error(a, self.radius, self.nu, self.boundary, self.glass,
                                  self.held_rho) if a < self.radius else float("inf"))
