"""Scenes: functions that return a ready ``ase.Atoms`` with its calculator.

A scene says which agents and which interaction terms exist; only those terms
are evaluated (``atoms.calc.terms``).  Scenes of the paper:

========================  =================================================
:func:`free_growth`       one founder in a viscous medium (cell-cell only)
:func:`on_substrate`      founder on glass: monolayer to 3D (+ substrate)
:func:`embedded`          G-I: founder inside gel (+ cell-gel, gel network)
:func:`sandwiched`        G-II: founder between glass and gel (all terms)
========================  =================================================

Numerical experiments: ``knockout=`` ("substrate", "gel", "both") of
:func:`sandwiched` / :func:`embedded` (adhesion energies set to zero),
``soft_cylinder=`` of :func:`sandwiched` (a vertical cylinder of softer gel
through the founder, paper Fig. 6E), and :class:`LateralCompression`, a step
callback that compresses the gel's lateral boundary biaxially at a chosen
time (paper Fig. 5C).

The gel region
--------------
The paper's boxes (200 x 200 x 120 and 200^3 um^3) hold millions of gel
spheres.  A biofilm of radius ``a`` pushes on the gel like a pressurised
cavity; with the gel held fixed at distance ``b`` the thick-shell Lame
solution makes the confinement too stiff by about ``2.1 (a/b)^3``
(``nu = 0.22``; a traction-free surface makes it too soft by about
``1.9 (a/b)^3``; :func:`asefilm.gel.confinement_error` gives both exactly).
The G-I box is anchored at its lateral faces and free at top and bottom,
between the two: 8 % (fixed) / 7 % (free) for a biofilm of radius 6 um in
the default ``gel_extent`` of 36 um (``b = 18`` um); 5 % needs ``b >= 3.5 a``,
2 % ``b >= 4.7 a``.  Each scene takes ``gel_extent`` (um, the side of a
cube, or ``(Lx, Ly, Lz)``) and ``far_field``, a bound on that error with
which the gel farther than the bound's ``b`` from the growing biofilm is
not evaluated (:class:`asefilm.gel.ActiveRegion`): the cost then follows the
biofilm, not the box.  With ``far_field_boundary="elastic"`` (the default)
the gel beyond ``b`` is replaced by springs of its stiffness
(:class:`asefilm.gel.ElasticBoundary`, measured error ``0.25 (a/b)^3`` in
G-I, so ``b = 1.7 a`` for 5 %, and ``C (a/b)^3`` around a half ball on
the glass in G-II, ``C`` 0.45-1.1 from 300 Pa to 100 kPa, ``b = 2.2 a`` at
10 kPa, while ``b`` is at most half the gel's height); with
``far_field_boundary="fixed"`` (and in G-II with a soft cylinder) it is held
fixed (``b = 3.5 a`` for 5 % by the thick-shell law in G-I, 4.5 a at 10 kPa
on the glass, where the measured error is larger).
"""
from __future__ import annotations

import math

import numpy as np

from .agents import make_cells
from .calculator import BiofilmCalculator
from .parameters import Parameters, check_seed, is_real

__all__ = ["free_growth", "on_substrate", "embedded", "sandwiched", "LateralCompression",
           "DEFAULT_GEL_EXTENT", "KNOCKOUTS", "SOFT_CYLINDER_RADIUS"]

#: side (um) of the default gel box
DEFAULT_GEL_EXTENT = 36.0
#: adhesion knock-outs: which adhesion energies are set to zero
KNOCKOUTS = {None: (), "substrate": ("Sigma0",), "gel": ("gamma_cg",),
             "both": ("Sigma0", "gamma_cg")}
#: radius (um) of the soft cylinder of :func:`sandwiched` given as a factor only (paper)
SOFT_CYLINDER_RADIUS = 20.0
#: gel spheres closer than ``R + R_gel`` plus this (um) to the founder's axis are removed
FOUNDER_CLEARANCE = 0.01


def _params(params):
    params = Parameters() if params is None else params
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be asefilm.Parameters, got {type(params).__name__}")
    return params


def _seed(seed):
    return check_seed(seed, "a non-negative int")


def _real(name, value, allowed, ok=None):
    """``float(value)`` for a real number ``value`` with ``ok(value)``; else an
    error naming ``name``, the value and ``allowed``."""
    if not is_real(value):
        raise TypeError(f"{name} must be {allowed}, got {value!r}")
    v = float(value)
    if ok is not None and not ok(v):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return v


def _skin(skin, params):
    return _real("skin", skin, f"a real number in (0, 2R] = (0, {2 * params.R}] um",
                 lambda v: 0 < v <= 2 * params.R)


def _tolerance(far_field):
    if far_field is None:
        return None
    return _real("far_field", far_field, "None or a confinement-error bound in (0, 1)",
                 lambda t: 0 < t < 1)


def _soft_cylinder(soft_cylinder):
    """``(factor, radius)`` of ``soft_cylinder`` (a factor, or a pair), or None."""
    if soft_cylinder is None:
        return None
    allowed = (f"None, a softening factor >= 1 (radius {SOFT_CYLINDER_RADIUS:g} um) or a pair "
               f"(factor >= 1, radius > 0 um)")
    if isinstance(soft_cylinder, np.ndarray):
        v = soft_cylinder.tolist()
    elif isinstance(soft_cylinder, (tuple, list)):
        v = list(soft_cylinder)
    else:
        v = [soft_cylinder, SOFT_CYLINDER_RADIUS]
    if not isinstance(v, list) or len(v) != 2:
        raise ValueError(f"soft_cylinder must be {allowed}, got {soft_cylinder!r}")
    if not all(is_real(x) for x in v):
        raise TypeError(f"soft_cylinder must be {allowed}, got {soft_cylinder!r}")
    factor, radius = float(v[0]), float(v[1])
    if not (math.isfinite(factor) and factor >= 1 and math.isfinite(radius) and radius > 0):
        raise ValueError(f"soft_cylinder must be {allowed}, got {soft_cylinder!r}")
    return factor, radius


def _knockout(params, knockout, allowed):
    ok = [k for k in KNOCKOUTS if set(KNOCKOUTS[k]) <= set(allowed)]
    # a list or another unhashable value is no knock-out either
    if not (knockout is None or isinstance(knockout, str)) or knockout not in ok:
        raise ValueError(f"knockout must be one of {ok}, got {knockout!r}")
    return params.replace(**{name: 0.0 for name in KNOCKOUTS[knockout]})


def _founder(params, seed, center, director):
    return make_cells(np.asarray([center], float), [director], [params.L0], params, seed=seed)


def _finish(atoms, calc, scene, seed):
    atoms.calc = calc
    atoms.info["scene"] = scene
    atoms.info["seed"] = int(seed)
    return atoms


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
    params = _params(params)
    seed = _seed(seed)
    skin = _skin(skin, params)
    atoms = _founder(params, seed, (0.0, 0.0, 0.0), director)
    return _finish(atoms, BiofilmCalculator(params, skin=skin, terms=("cell_cell",)),
                   "free_growth", seed)


def on_substrate(params: Parameters | None = None, *, seed=0, gel_extent=None, skin=0.4,
                 knockout=None):
    """One founder lying flat on the glass substrate z = 0 (no gel).

    Terms: ``cell_cell``, ``cell_substrate`` (contact, adhesion, and the
    substrate friction of the dynamics).  The founder touches the
    substrate (centre at ``z = R``).  ``gel_extent`` must be None (the scene
    has no gel; the argument exists so that all scenes share a signature);
    ``knockout="substrate"`` sets ``Sigma0 = 0``.
    """
    params = _params(params)
    seed = _seed(seed)
    if gel_extent is not None:
        raise ValueError(f"on_substrate has no gel; gel_extent must be None, got {gel_extent!r}")
    skin = _skin(skin, params)
    params = _knockout(params, knockout, ("Sigma0",))
    atoms = _founder(params, seed, (0.0, 0.0, params.R), (1.0, 0.0, 0.0))
    calc = BiofilmCalculator(params, skin=skin, terms=("cell_cell", "cell_substrate"))
    return _finish(atoms, calc, "on_substrate", seed)


def _extent3(gel_extent, name="gel_extent"):
    if gel_extent is None:
        gel_extent = DEFAULT_GEL_EXTENT
    allowed = "a positive side in um or three sides (Lx, Ly, Lz)"
    if isinstance(gel_extent, np.ndarray):
        v = gel_extent.tolist()
    elif isinstance(gel_extent, (tuple, list)):
        v = list(gel_extent)
    else:
        v = gel_extent
    v = v if isinstance(v, list) else [v]
    # a string, a bool or a nested sequence is no length
    if not all(is_real(x) for x in v):
        raise TypeError(f"{name} must be {allowed}, got {gel_extent!r}")
    e = np.asarray(v * 3 if len(v) == 1 else v, float)
    if e.shape != (3,) or not np.all(np.isfinite(e)) or np.any(e <= 0):
        raise ValueError(f"{name} must be {allowed}, got {gel_extent!r}")
    return tuple(float(v) for v in e)


def _founder_distance(x, center, director, half_length):
    """Distance (um) of the points ``x`` (N, 3) from the founder's axis segment."""
    u = np.asarray(director, float)
    q = np.asarray(x, float) - np.asarray(center, float)
    s = np.clip(q @ u, -half_length, half_length)
    return np.linalg.norm(q - s[:, None] * u, axis=1)


def _gel_scene(params, gel_params, seed, gel_extent, substrate, soft_cylinder, skin,
               knockout, E_gel):
    from .gel import Cylinder, GelParameters, glass_equilibrium_overlap, prepare_gel
    # every argument is checked before the gel is prepared (seconds of work)
    params = _params(params)
    seed = _seed(seed)
    skin = _skin(skin, params)
    gp = GelParameters() if gel_params is None else gel_params
    if not isinstance(gp, GelParameters):
        raise TypeError(f"gel_params must be asefilm.gel.GelParameters, got {type(gp).__name__}")
    if E_gel is not None:
        gp = gp.replace(E_gel=_real("E_gel", E_gel, "None or a real number (Pa)"))
    params = _knockout(params, knockout, ("Sigma0", "gamma_cg") if substrate else ("gamma_cg",))
    ext = _extent3(gel_extent)
    soft = _soft_cylinder(soft_cylinder)
    founder_z = params.R if substrate else 0.0
    center = (0.0, 0.0, founder_z)
    director = (1.0, 0.0, 0.0)
    half_tip = 0.5 * params.L0 + params.R
    vac = max(gp.vacate_radius, half_tip + gp.R_gel)
    minside = min(ext[0], ext[1]) if substrate else min(ext)
    if substrate and ext[2] <= vac + gp.R_gel + 2 * gp.spacing:
        raise ValueError(f"gel_extent height {ext[2]} um leaves no gel above the founder "
                         f"(needs more than {vac + gp.R_gel + 2 * gp.spacing:.3g} um)")
    if minside / 2 <= vac + gp.anchor_width:
        raise ValueError(f"gel_extent {ext} um is too small: the vacated region (radius "
                         f"{vac:.3g} um) must lie inside the anchored boundary layer of width "
                         f"{gp.anchor_width} um; allowed: smallest lateral side > "
                         f"{2 * (vac + gp.anchor_width):.3g} um")
    if soft is not None:
        rmax = 0.5 * min(ext[0], ext[1]) - gp.anchor_width
        if soft[1] >= rmax:
            raise ValueError(f"soft_cylinder radius {soft[1]:g} um does not fit gel_extent "
                             f"{ext} um: it would soften the anchored boundary layer (width "
                             f"{gp.anchor_width:g} um); allowed: radius < min(Lx, Ly)/2 - "
                             f"anchor_width = {rmax:.3g} um, or lateral sides > 2 (radius + "
                             f"anchor_width) = {2 * (soft[1] + gp.anchor_width):.3g} um")
    # G-II: the gel adhered to the glass, its bottom layer at the adhesive
    # equilibrium (paper: "to mimic the experimental condition where the gel
    # is adhered to the substrate")
    net = prepare_gel(gp, ext, seed=seed, vacate_center=(0.0, 0.0, 0.0), vacate_radius=vac,
                      shape="hemisphere" if substrate else "sphere", substrate=substrate,
                      glass_overlap=glass_equilibrium_overlap(params, gp.R_gel)
                      if substrate else None)
    # no gel sphere may overlap the founder.  The vacated (half) ball is
    # centred on (0, 0, 0), but in G-II the founder's centre is R above it, so
    # its surface reaches farther than vac: spheres by its ends overlapped it
    # (by up to 0.18 um, pushing it with about 15 pN at t = 0) before the
    # spheres within R + R_gel (+ FOUNDER_CLEARANCE) of its axis were removed
    # as well; an anchored one is an error, a sphere left without bonds goes
    # too (it would float free)
    near = _founder_distance(net.positions, center, director, 0.5 * params.L0) \
        < params.R + gp.R_gel + FOUNDER_CLEARANCE
    if np.any(near & net.anchored):
        raise ValueError("the founder cell overlaps anchored gel; enlarge gel_extent")
    if near.any():
        net = net.subnetwork(~near)
        deg = np.bincount(net.bonds.ravel(), minlength=net.n_particles)
        if np.any(deg == 0):
            net = net.subnetwork(deg > 0)
    if soft is not None:
        net = net.soften(soft[0], Cylinder(center=(0.0, 0.0), radius=soft[1]))
    cells = _founder(params, seed, center, director)
    atoms = net.to_atoms() + cells
    atoms.info["next_cell_id"] = cells.info["next_cell_id"]
    atoms.info["time"] = 0.0
    terms = ["cell_cell", "cell_gel", "gel_bonds", "gel_angles"]
    if substrate:
        terms += ["cell_substrate", "gel_substrate"]
    calc = BiofilmCalculator(params, skin=skin, terms=terms, gel=net)
    atoms.info["gel_extent"] = list(ext)
    atoms.info["E_gel"] = gp.E_gel
    if knockout is not None:
        atoms.info["knockout"] = knockout
    if soft is not None:
        atoms.info["soft_cylinder"] = list(soft)
    return atoms, calc


def embedded(params: Parameters | None = None, *, seed=0, gel_extent=None, gel_params=None,
             E_gel=None, skin=0.4, knockout=None, far_field=None, far_field_boundary="elastic"):
    """G-I: one founder cell at the centre of a cube of gel.

    Terms: ``cell_cell``, ``cell_gel``, ``gel_bonds``, ``gel_angles`` (no
    substrate kernel at all).  A ball around the founder is vacated; gel
    spheres near the lateral faces are anchored.

    Parameters
    ----------
    params : Parameters, optional
    seed : int
        Seed of the gel preparation and of the founder's growth rate.
    gel_extent : float or (3,) array_like, um
        Side of the gel cube (default :data:`DEFAULT_GEL_EXTENT`; see the
        module docstring for its error).
    gel_params : asefilm.gel.GelParameters, optional
    E_gel : float, Pa, optional
        Shortcut for ``gel_params.replace(E_gel=...)``.
    knockout : {None, "gel"}
        ``"gel"`` sets the cell-gel adhesion ``gamma_cg`` to zero.
    far_field : float, optional
        Hold the gel far from the biofilm fixed, releasing it as the biofilm
        grows, with this bound on the confinement-stiffness error (a
        fraction, e.g. 0.05): :class:`asefilm.gel.ActiveRegion`, set as
        ``atoms.calc.active_region``.  None (default): all the gel moves.
    far_field_boundary : {"elastic", "fixed"}
        The surface of the moving gel: springs of the exterior's stiffness
        in place of the gel beyond (``"elastic"``, default: error
        ``0.25 (a/b)^3``, measured, so the moving region is ``1.7 a`` for 5 %)
        or held fixed (``2.09 (a/b)^3``, ``3.5 a``); see
        :class:`asefilm.gel.ActiveRegion`.

    Returns
    -------
    ase.Atoms
        Gel spheres first, then the founder, with its calculator
        (``atoms.calc.gel`` is the network).
    """
    _check_boundary(far_field_boundary)
    tolerance = _tolerance(far_field)
    atoms, calc = _gel_scene(params, gel_params, seed, gel_extent, False, None, skin,
                             knockout, E_gel)
    return _far_field(_finish(atoms, calc, "embedded", seed), tolerance, far_field_boundary)


def sandwiched(params: Parameters | None = None, *, seed=0, gel_extent=None, gel_params=None,
               E_gel=None, skin=0.4, knockout=None, soft_cylinder=None, far_field=None,
               far_field_boundary=None):
    """G-II: one founder lying on the glass substrate under gel.

    Terms: all six (cell-cell, cell-gel, gel network, cell-substrate,
    gel-substrate).  The gel fills ``0 <= z <= Lz`` above the substrate
    with a hemisphere around the founder's footprint vacated (and every
    sphere that would overlap the founder removed), and is adhered to it: its
    bottom layer lies on the glass at the adhesive equilibrium overlap
    (:func:`asefilm.gel.glass_equilibrium_overlap`; ``glass_overlap`` of
    :func:`asefilm.gel.prepare_gel`), force-free at the start.

    Parameters
    ----------
    gel_extent : float or (3,) array_like, um
        ``(Lx, Ly, Lz)`` of the gel box (a float: a cube).
    knockout : {None, "substrate", "gel", "both"}
        Adhesion knock-outs of paper Fig. 6B-D (``Sigma0`` and/or ``gamma_cg``
        set to zero).
    soft_cylinder : float or (factor, radius), optional
        Make a vertical cylinder through the founder (radius
        :data:`SOFT_CYLINDER_RADIUS` = 20 um, the paper's, by default)
        ``factor >= 1`` times softer (paper: 10-25 in a 20 kPa gel).  The
        radius must be below ``min(Lx, Ly)/2 - anchor_width`` (the anchored
        boundary layer stays stiff): the paper's 20 um needs lateral sides
        above 44 um, more than the default ``gel_extent``.
    far_field_boundary : {None, "elastic", "fixed"}
        As for :func:`embedded`, on the half ball around the founder's
        footprint on the glass: ``"elastic"`` (the default without
        ``soft_cylinder``) has the measured error ``C (a/b)^3``, ``C`` from
        0.45 at 300 Pa to 1.1 at 100 kPa (:func:`asefilm.gel.glass_error_constant`:
        the softer the glass's hold on the gel, the larger; ``b = 2.2 a``
        for 5 % at 10 kPa, 2.8 a at 100 kPa) while ``b`` is at most half the
        gel's height, and releases the whole gel beyond
        (:class:`asefilm.gel.ActiveRegion`: a thin slab is a plate, which
        the springs do not stand for); ``"fixed"`` (the default with
        ``soft_cylinder``, whose softened gel the springs' uniform modulus
        would misstate) holds the surface at the ``b`` of the thick-shell
        law times the measured :func:`asefilm.gel.glass_fixed_factor`
        (4.5 a for 5 % at 10 kPa; README "Scenes").
    Other arguments as :func:`embedded`.
    """
    if far_field_boundary is None:
        far_field_boundary = "fixed" if soft_cylinder is not None else "elastic"
    _check_boundary(far_field_boundary)
    if soft_cylinder is not None and far_field_boundary == "elastic":
        raise ValueError("far_field_boundary='elastic' takes a uniform gel beyond b, which "
                         "soft_cylinder breaks; use far_field_boundary='fixed' (or None, which "
                         "chooses it) with soft_cylinder")
    tolerance = _tolerance(far_field)
    atoms, calc = _gel_scene(params, gel_params, seed, gel_extent, True, soft_cylinder, skin,
                             knockout, E_gel)
    return _far_field(_finish(atoms, calc, "sandwiched", seed), tolerance, far_field_boundary)


def _check_boundary(boundary):
    if not isinstance(boundary, str) or boundary not in ("elastic", "fixed"):
        raise ValueError(f"far_field_boundary must be 'elastic' or 'fixed', got {boundary!r}")


def _far_field(atoms, t, boundary):
    # t: far_field checked by _tolerance
    if t is None:
        return atoms
    from .gel import ActiveRegion
    region = ActiveRegion(atoms, t, boundary=boundary)
    region.update(atoms)
    atoms.calc.active_region = region
    atoms.info["far_field"] = t
    atoms.info["far_field_boundary"] = boundary
    return atoms


class LateralCompression:
    """Step callback: compress the gel's lateral boundary biaxially.

    From growth time ``time`` (s) on, the anchored gel spheres move linearly
    over ``ramp`` (s) to ``x -> (1 - strain) x``, ``y -> (1 - strain) y``
    about the founder's axis (paper: strain 0.2 after about 11 h), and stay
    there.  Use as ``dyn.callbacks.append(LateralCompression(atoms, 0.2, 11 * 3600))``.
    """

    def __init__(self, atoms, strain=0.2, time=11 * 3600.0, ramp=60.0):
        calc = atoms.calc
        if not isinstance(calc, BiofilmCalculator) or calc.gel is None:
            raise ValueError("LateralCompression needs a scene with gel (embedded or sandwiched)")
        if getattr(calc, "active_region", None) is not None:
            raise ValueError("LateralCompression moves the box's anchored faces, which a frozen "
                             "far field would not pass on to the biofilm: build the scene with "
                             "far_field=None")
        s = _real("strain", strain, "in [0, 1)", lambda v: 0.0 <= v < 1.0)
        time = _real("time", time, "finite and >= 0 s", lambda v: math.isfinite(v) and v >= 0)
        ramp = _real("ramp", ramp, "finite and >= 0 s", lambda v: math.isfinite(v) and v >= 0)
        self.strain = s
        self.time = time
        self.ramp = ramp
        G = calc.gel.n_particles
        self.index = np.flatnonzero(calc.gel.anchored)
        self.x0 = atoms.positions[:G][self.index].copy()

    def __call__(self, dyn, t, dt):
        t1 = t + dt
        if t1 <= self.time:
            return
        f = 1.0 if self.ramp == 0 else min(1.0, (t1 - self.time) / self.ramp)
        x = dyn.atoms.positions.copy()
        target = self.x0.copy()
        target[:, :2] *= (1.0 - self.strain * f)
        x[self.index] = target
        dyn.atoms.positions = x
