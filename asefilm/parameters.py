"""Model parameters of asefilm, with the paper's defaults, validated once.

All values are in asefilm units (um, s, pN; see :mod:`asefilm.units`).
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field, fields

__all__ = ["Parameters", "DOUBLING_TIME_S", "ParameterError", "RangeChecked"]

#: mean doubling time of the paper, 45 min, in s
DOUBLING_TIME_S = 45.0 * 60.0


class ParameterError(ValueError):
    """A model parameter is outside its allowed range."""


def _gamma0_default(R=0.8, Lmax=3.6, T=DOUBLING_TIME_S):
    L0 = Lmax / 2 - R
    return math.log((10 * R + 6 * L0) / (4 * R + 3 * L0)) / T


def _meta(unit, doc, low=None, high=None, low_open=True, high_open=True):
    return {"unit": unit, "doc": doc, "low": low, "high": high,
            "low_open": low_open, "high_open": high_open}


def is_real(value) -> bool:
    """Whether ``value`` is one real number: ``numbers.Real`` (Python and
    numpy ints and floats), never a bool (``np.bool_`` is no Real), a string
    or an array.  The input checks of the package share it."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_seed(seed, kind="an int"):
    """``seed`` as an int >= 0: a TypeError (``seed must be <kind>``) for a
    bool, a float or any non-integer, a ValueError for a negative one."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be {kind}, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    return int(seed)


class RangeChecked:
    """Validation and serialisation shared by the parameter dataclasses.

    Each field carries ``metadata`` from :func:`_meta` (unit, description,
    allowed range); :meth:`_check_fields` requires every value to be a real
    number (``numbers.Real``: Python and numpy ints and floats, never a bool,
    a string or an array), converts it to float and raises
    :class:`ParameterError` naming the class, field, value and range.
    """

    #: word used in messages about unknown names
    _label = "parameter"

    def _check_fields(self):
        cls = type(self).__name__
        for f in fields(self):
            v = getattr(self, f.name)
            if not is_real(v):
                raise ParameterError(
                    f"{cls}.{f.name} must be a real number, got {v!r} "
                    f"of type {type(v).__name__}")
            v = float(v)
            object.__setattr__(self, f.name, v)
            m = f.metadata
            if not math.isfinite(v):
                raise ParameterError(f"{cls}.{f.name} must be finite, got {v!r}")
            lo, hi = m["low"], m["high"]
            bad = (lo is not None and (v <= lo if m["low_open"] else v < lo)) or \
                  (hi is not None and (v >= hi if m["high_open"] else v > hi))
            if bad:
                lb = "(" if m["low_open"] else "["
                rb = ")" if m["high_open"] else "]"
                rng = f"{lb}{lo}, {hi if hi is not None else 'inf'}{rb}"
                raise ParameterError(
                    f"{cls}.{f.name} ({m['doc']}, {m['unit']}) = {v!r} is "
                    f"outside the allowed range {rng}")

    def _unknown(self_or_cls, names):
        allowed = {f.name for f in fields(self_or_cls)}
        unknown = sorted(set(names) - allowed)
        if unknown:
            raise ParameterError(f"unknown {self_or_cls._label} name(s) {unknown}; "
                                 f"allowed: {sorted(allowed)}")

    def to_dict(self) -> dict:
        """Plain dict of every field (floats), for files and JSON."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict):
        """Inverse of :meth:`to_dict`; unknown keys are an error.

        The values go through the constructor's checks unchanged: each must be
        a real number (not a bool or a string such as ``"500"``).
        """
        if not isinstance(d, dict):
            raise TypeError(f"{cls.__name__}.from_dict expects a dict, got {type(d).__name__}")
        cls._unknown(cls, d)
        return cls(**d)

    def replace(self, **changes):
        """A validated copy with some fields changed (typos are errors)."""
        self._unknown(changes)
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls) -> list[tuple[str, float, str, str]]:
        """(name, default, unit, description) of every field, for docs."""
        p = cls()
        return [(f.name, getattr(p, f.name), f.metadata["unit"], f.metadata["doc"])
                for f in fields(cls)]


@dataclass(frozen=True)
class Parameters(RangeChecked):
    """Every model parameter of the rod-cell model (paper, supplementary text).

    The object is immutable and validated on construction; an invalid value
    raises :class:`ParameterError` naming the field, the value and the
    allowed range.  Use :meth:`replace` to derive a modified copy and
    :meth:`to_dict` / :meth:`from_dict` to serialise it.

    Parameters
    ----------
    R : float, um
        Cell radius (matrix shell included). Paper: 0.8.
    Rc : float, um
        Hard-core radius, ``0 < Rc < R``. Paper: 0.5.
    Lmax : float, um
        Cylinder length at division; daughters start at
        ``L0 = Lmax/2 - R``, so ``Lmax > 2 R``. Paper: 3.6.
    E0 : float, Pa
        Soft-shell contact stiffness, eq. (1). Paper: 300.
    Ec : float, Pa
        Hard-core contact stiffness, eq. (1), ``Ec >= E0``. Paper: 3e4.
    eta0 : float, pN s/um
        Ambient drag, eq. (13); rotational drag ``eta0 L^3/12``, eq. (14).
        Paper: 2e-6 Pa s m = 2.
    gamma0 : float, 1/s
        Mean volume growth rate. Default ``ln(14/6.2)/2700 s`` = 3.018e-4,
        so that a cell born at L0 divides after the paper's 45 min.
    gamma_spread : float
        Relative standard deviation of the growth rate,
        ``gamma ~ N(gamma0, gamma_spread*gamma0)`` clipped positive. Paper: 0.2.
    noise_force : float
        Amplitude of the random force per step in units of ``E0 R^2``. Paper: 1e-7.
    noise_torque : float
        Amplitude of the random moment per step in units of ``E0 R^3``. Paper: 1e-7.
    gamma_cg : float, pN/um
        Cell-gel adhesion energy per area, eq. (4). Not given by the paper;
        80 makes the equilibrium overlap of a free rod-sphere contact 0.1 um,
        a third of the soft shell. 0 knocks gel adhesion out.
    Sigma0 : float, pN/um
        Cell-substrate adhesion energy density, eq. (10). Not given by the
        paper; 10 puts the equilibrium overlap of a flat cell at 0.044 um and
        of a vertical one at 0.17 um, inside the shell (the substrate law
        has no hard core). 0 knocks substrate adhesion out.
    adhesion_width : float, um
        Width over which the cell-substrate adhesion H(delta) of eq. (10)
        switches on; 0 is the printed step. Not in the paper; 0.01 (a cubic
        smoothstep, C1) is well below the equilibrium overlaps 0.044 (flat)
        and 0.17 (vertical), so equilibria with every overlap above it are
        unchanged, and removes the force jump at lift-off that stalls the
        implicit solver.  The contact area of the substrate friction,
        eq. (15)-(16), uses the same smoothed step, and so does the
        gel-substrate adhesion (its contact area ``pi R_gel delta`` starts
        over the same width; its equilibrium overlap, 0.054 um, is
        unchanged).
    eta1 : float, Pa s
        Substrate friction coefficient, eq. (15)-(16). Paper: 2e5.
    E1 : float, Pa
        Gel-substrate contact stiffness. Paper: 5e3.
    Sigma1 : float, pN/um
        Gel-substrate adhesion energy density. The paper prints
        5e-2 N/m = 5e4 pN/um, which would sink a gel sphere 5.4 um into the
        substrate (more than its radius 1 um); 50 pN/um (5e-2 mN/m) gives an
        equilibrium overlap of 0.054 um and is the default.
    closest_point_eps : float
        Regularisation of the closest points of two rods: the contact
        distance of eq. (1)-(2) is ``min sqrt(|p_i(s) - p_j(t)|^2 + eps (s^2
        + t^2))`` over the two centre segments (um^2 per um^2).  Not in the
        paper, whose closest points of nearly parallel rods are
        ill-conditioned (they sweep along the rods as ``1/theta^2`` of the
        relative angle; daughters inherit the mother's director and stay
        within 1e-4 rad of it in a stiff gel, where a 1e-4 um move then swings
        a contact's torque by 10^4 pN um and stalls the implicit solve).
        1e-5 bounds that sensitivity by 1e5 and lengthens a contact
        distance by at most ``eps (h_i^2 + h_j^2)/(2 d)``, 3e-5 um at the
        division length (1e-4 of the shell); 0 is the paper's closest points;
        allowed 0 or [1e-9, 1e-2).  Where the centre lines nearly meet
        (``|p_i - p_j| < sqrt(eps (s^2 + t^2))``, ~3e-3 um, far inside the
        hard core) the regularised repulsion falls to ``F |p_i - p_j|/d``;
        exactly there (``|p_i - p_j| < 1e-12`` um) the force is ``F`` along
        the common normal, as without ``eps``, not the (vanishing) gradient.
        Trajectories written before this parameter existed read back with 0.
    """

    R: float = field(default=0.8, metadata=_meta("um", "cell radius", 0.0))
    Rc: float = field(default=0.5, metadata=_meta("um", "hard-core radius", 0.0))
    Lmax: float = field(default=3.6, metadata=_meta("um", "division length", 0.0))
    E0: float = field(default=300.0, metadata=_meta("Pa", "soft-shell stiffness", 0.0))
    Ec: float = field(default=3.0e4, metadata=_meta("Pa", "hard-core stiffness", 0.0))
    eta0: float = field(default=2.0, metadata=_meta("pN s/um", "ambient drag", 0.0))
    gamma0: float = field(default_factory=_gamma0_default,
                          metadata=_meta("1/s", "mean growth rate", 0.0))
    gamma_spread: float = field(default=0.2, metadata=_meta(
        "1", "relative spread of growth rates", 0.0, 1.0, low_open=False))
    noise_force: float = field(default=1e-7, metadata=_meta(
        "E0 R^2", "random force amplitude", 0.0, 1.0, low_open=False))
    noise_torque: float = field(default=1e-7, metadata=_meta(
        "E0 R^3", "random moment amplitude", 0.0, 1.0, low_open=False))
    gamma_cg: float = field(default=80.0, metadata=_meta(
        "pN/um", "cell-gel adhesion energy", 0.0, None, low_open=False))
    Sigma0: float = field(default=10.0, metadata=_meta(
        "pN/um", "cell-substrate adhesion energy", 0.0, None, low_open=False))
    adhesion_width: float = field(default=0.01, metadata=_meta(
        "um", "cell-substrate adhesion width", 0.0, None, low_open=False))
    eta1: float = field(default=2.0e5, metadata=_meta(
        "Pa s", "substrate friction coefficient", 0.0, None, low_open=False))
    E1: float = field(default=5.0e3, metadata=_meta("Pa", "gel-substrate stiffness", 0.0))
    Sigma1: float = field(default=50.0, metadata=_meta(
        "pN/um", "gel-substrate adhesion energy", 0.0, None, low_open=False))
    closest_point_eps: float = field(default=1e-5, metadata=_meta(
        "1", "closest-point regularisation", 0.0, 1e-2, low_open=False))

    def __post_init__(self):
        self._check_fields()
        if not self.Rc < self.R:
            raise ParameterError(
                f"Parameters.Rc = {self.Rc!r} must be smaller than "
                f"Parameters.R = {self.R!r} (0 < Rc < R)")
        if not self.Lmax > 2 * self.R:
            raise ParameterError(
                f"Parameters.Lmax = {self.Lmax!r} must exceed 2 R = "
                f"{2 * self.R!r} so that daughters have L0 = Lmax/2 - R > 0 "
                f"(Lmax > 2 L0 > 0)")
        if 0.0 < self.closest_point_eps < 1e-9:
            raise ParameterError(
                f"Parameters.closest_point_eps = {self.closest_point_eps!r} must be 0 (the "
                f"paper's closest points) or in [1e-9, 1e-2) (below 1e-9 the regularised "
                f"problem of parallel rods is singular to round-off)")
        if not self.Ec >= self.E0:
            raise ParameterError(
                f"Parameters.Ec = {self.Ec!r} must be at least "
                f"Parameters.E0 = {self.E0!r} (the core is stiffer than the shell)")

    # derived quantities -------------------------------------------------
    @property
    def L0(self) -> float:
        """Daughter length ``Lmax/2 - R`` (um)."""
        return self.Lmax / 2 - self.R

    @property
    def shell(self) -> float:
        """Overlap at which eq. (1) switches to the hard core, ``R - Rc`` (um)."""
        return self.R - self.Rc

    @property
    def doubling_time(self) -> float:
        """``ln((10R + 6L0)/(4R + 3L0))/gamma0`` (s), the paper's formula."""
        return math.log((10 * self.R + 6 * self.L0) / (4 * self.R + 3 * self.L0)) / self.gamma0

    @property
    def force_noise_amplitude(self) -> float:
        """Random force per component and step, ``noise_force E0 R^2`` (pN)."""
        return self.noise_force * self.E0 * self.R**2

    @property
    def torque_noise_amplitude(self) -> float:
        """Random moment per component and step, ``noise_torque E0 R^3`` (pN um)."""
        return self.noise_torque * self.E0 * self.R**3
