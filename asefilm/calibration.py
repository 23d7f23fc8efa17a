"""Virtual mechanical tests of the gel network: Young's modulus, Poisson's ratio, cavity.

Uniaxial test (:func:`uniaxial_test`): the particles in two end slabs of a
prepared block (thickness ``slab`` at the two faces normal to ``axis``) get
the prescribed axial displacement ``u_a = strain (x_a - centre_a)``; their
other coordinates, all other particles and the lateral faces are free
(frictionless grips).  Static equilibrium is the minimum of the network
energy over the free coordinates (scipy L-BFGS on the numba energy and
gradient).  Far from the faces the state is then uniform uniaxial stress;
it is measured on the interior particles (farther than ``margin`` from every
face): the stress as the sum of their virials (:mod:`asefilm.kernels.gel`)
over their volume ``N_int/rho``, the strain as the least-squares affine fit
of their displacements.  :func:`fit_isotropic` fits ``sigma = lambda tr(eps) I
+ 2 mu eps`` to one or several tests and returns ``E`` and ``nu``; this does
not assume that the interior stress is exactly uniaxial.

Because ``k_zeta`` is proportional to ``k_r``, the energy is ``k_r`` times a
function of the positions, so ``E = c k_r / spacing`` with a dimensionless
``c`` (:func:`measure_modulus_per_kr`), stored in
:data:`asefilm.gel.MODULUS_CALIBRATION` and used by
:func:`asefilm.gel.bond_stiffness_for`.

Cavity test (:func:`cavity_test`): a ball of gel of radius ``b`` with an
empty spherical cavity of radius ``a`` (the vacated region) is loaded by
radial forces on the particles lining the cavity (weights corrected so that
the net force is zero; radial forces have no moment).  For a pressurised
cavity the exact thick-shell Lame solution with a free outer surface is::

    u(r) = D / (4 pi (b^3 - a^3)) * (r / (3 K) + b^3 / (4 G r^2)),

with ``D = sum_i f_i . (x_i - c) = 4 pi p a^3`` (the trace of the force
dipole; in an infinite medium this is ``p a^3/(4 G r^2)``), ``G = E/(2(1+nu))``,
``K = E/(3(1-2nu))``.  ``D`` is computed from the applied forces, so no
effective cavity radius enters except through the small ``a^3`` next to
``b^3``.

Run ``python -m asefilm.calibration --measure`` to re-measure the stored
constant (about a minute on one core).
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from .gel import MODULUS_CALIBRATION, GelNetwork, GelParameters, prepare_gel

__all__ = ["minimize_network", "uniaxial_test", "fit_isotropic", "measure_modulus",
           "measure_modulus_per_kr", "cavity_test", "lame_cavity_displacement",
           "far_field_compliance", "FAR_FIELD_LOADS"]


def minimize_network(network: GelNetwork, x0, fixed_mask, *, external=None,
                     scale=None, gtol=1e-7, maxiter=20000):
    """Static equilibrium: minimise ``E(x) - f_ext . x`` over the free coordinates.

    Parameters
    ----------
    network : GelNetwork
    x0 : (G, 3) array_like, um
        Start positions; the fixed coordinates keep their values.
    fixed_mask : (G, 3) bool
        Coordinates held fixed.
    external : (G, 3) array_like, pN, optional
        Constant external forces.
    scale : float, pN um, optional
        Energy unit of the objective (default: mean bond stiffness x
        spacing^2 x 1e-6); it only conditions the tolerances.
    gtol : float
        L-BFGS tolerance on the largest gradient component, in units of
        ``scale/spacing``.
    maxiter : int

    Returns
    -------
    x : (G, 3) ndarray, um
        Equilibrium positions.
    info : dict
        ``nit``, ``nfev``, ``max_force`` (pN, on free coordinates), ``success``.
    """
    from scipy.optimize import minimize

    x0 = np.array(x0, dtype=float)
    free = ~np.asarray(fixed_mask, bool)
    ext = np.zeros_like(x0) if external is None else np.asarray(external, float)
    h = network.params.spacing
    if scale is None:
        kb = float(np.mean(network.k_bond)) if len(network.k_bond) else 1.0
        scale = kb * h * h * 1e-6
    x = x0.copy()

    def fun(y):
        x[free] = y
        r = network.compute(x)
        e = r["energy"] - float(np.sum(ext * x))
        g = -(r["forces"] + ext)[free]
        return e / scale, g * (h / scale)

    res = minimize(fun, x0[free], jac=True, method="L-BFGS-B",
                   options={"maxiter": maxiter, "maxfun": 2 * maxiter, "gtol": gtol,
                            "ftol": 1e-16, "maxcor": 20})
    x[free] = res.x
    F = network.compute(x)["forces"] + ext
    return x, {"nit": int(res.nit), "nfev": int(res.nfev), "success": bool(res.success),
               "max_force": float(np.abs(F[free]).max()) if free.any() else 0.0}


def _interior(x, lo, hi, margin):
    return np.all((x > lo + margin) & (x < hi - margin), axis=1)


def _affine_fit(x, u):
    """Least-squares ``u = H (x - xbar) + t``; returns H (3, 3)."""
    xc = x - x.mean(axis=0)
    uc = u - u.mean(axis=0)
    H, *_ = np.linalg.lstsq(xc, uc, rcond=None)  # xc @ H = uc, so H = grad(u)^T
    return H.T


def uniaxial_test(network: GelNetwork, axis=2, *, strain=1e-3, slab=None, margin=None):
    """One uniaxial test of a block; the interior stress and strain tensors.

    Parameters
    ----------
    network : GelNetwork
        A block prepared without a vacated region.
    axis : {0, 1, 2}
        Loading direction.
    strain : float
        Prescribed strain of the grips, small: ``0 < |strain| <= 0.01``.
    slab : float, um, optional
        Thickness of each grip slab; default 1.5 spacing.
    margin : float, um, optional
        Interior = farther than this from every face; default 3 spacing.

    Returns
    -------
    dict
        ``stress`` (3, 3) Pa (positive in tension), ``strain`` (3, 3),
        ``n_interior``, ``info`` of the minimiser.
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    eps = float(strain)
    if not (math.isfinite(eps) and 0 < abs(eps) <= 0.01):
        raise ValueError(f"strain = {strain!r} must satisfy 0 < |strain| <= 0.01 (linear regime)")
    h = network.params.spacing
    slab = 1.5 * h if slab is None else float(slab)
    margin = 3.0 * h if margin is None else float(margin)
    x0 = network.positions
    lo = x0.min(axis=0)
    hi = x0.max(axis=0)
    inner = _interior(x0, lo, hi, margin)
    if inner.sum() < 50:
        raise ValueError(f"the block has {int(inner.sum())} particles farther than margin = "
                         f"{margin:.6g} um from its faces; at least 50 are needed")
    cen = 0.5 * (lo[axis] + hi[axis])
    grip = (x0[:, axis] < lo[axis] + slab) | (x0[:, axis] > hi[axis] - slab)
    fixed = np.zeros(x0.shape, bool)
    fixed[grip, axis] = True
    start = x0.copy()
    nu0 = 0.25  # a start near the answer; the result does not depend on it
    for d in range(3):
        cd = 0.5 * (lo[d] + hi[d])
        start[:, d] += (eps if d == axis else -nu0 * eps) * (x0[:, d] - cd)
    start[grip, axis] = x0[grip, axis] + eps * (x0[grip, axis] - cen)
    x, info = minimize_network(network, start, fixed)
    W = network.compute(x, want_virial=True)["virials"]
    V = inner.sum() / network.params.number_density
    sig = W[inner].sum(axis=0) / V
    sig = 0.5 * (sig + sig.T)
    H = _affine_fit(x0[inner], (x - x0)[inner])
    return {"stress": sig, "strain": 0.5 * (H + H.T), "n_interior": int(inner.sum()),
            "info": info}


def fit_isotropic(tests):
    """Least-squares isotropic Lame constants from (stress, strain) pairs.

    Returns ``dict(E=..., nu=..., lam=..., mu=...)`` (Pa, 1, Pa, Pa).
    """
    tests = list(tests)
    if not tests:
        raise ValueError("fit_isotropic needs at least one test (a dict with 'stress' and "
                         "'strain'), got none")
    rows = []
    rhs = []
    for t in tests:
        s = np.asarray(t["stress"])
        e = np.asarray(t["strain"])
        tr = np.trace(e)
        for a in range(3):
            for b in range(a, 3):
                rows.append([tr if a == b else 0.0, 2.0 * e[a, b]])
                rhs.append(s[a, b])
    (lam, mu), *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    E = mu * (3 * lam + 2 * mu) / (lam + mu)
    nu = lam / (2 * (lam + mu))
    return {"E": float(E), "nu": float(nu), "lam": float(lam), "mu": float(mu)}


def measure_modulus(network: GelNetwork, *, axes=(0, 1, 2), strain=1e-3):
    """Young's modulus (Pa) and Poisson's ratio of a block from uniaxial tests.

    Returns ``dict(E, nu, lam, mu, tests)``; see :func:`uniaxial_test`.
    """
    tests = [uniaxial_test(network, a, strain=strain) for a in axes]
    out = fit_isotropic(tests)
    out["tests"] = tests
    return out


def measure_modulus_per_kr(params: GelParameters | None = None, *, size=18.0,
                           seeds=(0, 1, 2, 3), strain=1e-3):
    """Measure ``c = E spacing / k_r`` and Poisson's ratio for ``params``.

    Blocks of ``size^3`` um^3 (no vacated region) are prepared with
    ``k_r = 1`` pN/um for each seed and tested along x, y and z.

    Returns
    -------
    dict
        ``modulus_per_kr`` (mean c), ``poisson_ratio`` (mean), ``spread``
        (relative standard deviation of c over seeds), ``per_seed`` list.
    """
    params = GelParameters() if params is None else params
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError(f"seeds must hold at least one seed, got {seeds!r}")
    per = []
    for s in seeds:
        net = prepare_gel(params, (size, size, size), seed=int(s), vacate_radius=0.0,
                          anchor_width=0.0, k_r=1.0)
        m = measure_modulus(net, strain=strain)
        per.append({"seed": int(s), "c": m["E"] * params.spacing, "nu": m["nu"],
                    "particles": net.n_particles})
    c = np.array([p["c"] for p in per])
    nu = np.array([p["nu"] for p in per])
    return {"modulus_per_kr": float(c.mean()), "poisson_ratio": float(nu.mean()),
            "spread": float(c.std() / c.mean()) if len(c) > 1 else 0.0, "per_seed": per,
            "rc_bond": params.rc_bond, "rc_angle": params.rc_angle,
            "k_zeta_ratio": params.k_zeta_ratio, "size_um": float(size),
            "strain": float(strain)}


def lame_cavity_displacement(r, D, E, nu, a, b):
    """Radial displacement (um) around a loaded spherical cavity in a ball.

    Parameters
    ----------
    r : array_like, um
    D : float, pN um
        Force-dipole trace ``4 pi p a^3`` of the cavity load.
    E, nu : float
        Young's modulus (Pa) and Poisson's ratio.
    a, b : float, um
        Cavity and outer radius (free outer surface); ``b = inf`` gives
        ``D/(16 pi G r^2)``.
    """
    r = np.asarray(r, float)
    G = E / (2 * (1 + nu))
    K = E / (3 * (1 - 2 * nu))
    if math.isinf(b):
        return D / (16 * math.pi * G * r**2)
    return D / (4 * math.pi * (b**3 - a**3)) * (r / (3 * K) + b**3 / (4 * G * r**2))


def cavity_test(params: GelParameters | None = None, *, a=2.5, b=12.5, seed=0,
                load=1e-3, nbins=6, E=None, nu=None, lining=None):
    """Displacement around a loaded cavity in a gel ball against the Lame solution.

    Parameters
    ----------
    params : GelParameters, optional
        ``E_gel`` sets ``k_r`` (stored calibration).
    a, b : float, um
        Cavity (vacated) radius and outer radius, ``2 spacing <= a <= b/4``
        (the shells reach ``4 a``).
    seed : int
    load : float
        Radial force per lining particle in units of ``k_r spacing`` (small:
        linear regime).
    nbins : int
        Shells between ``1.5 a`` and ``4 a``, ``nbins >= 1``; each must hold
        particles.
    E, nu : float, optional
        Moduli for the comparison; default ``params.E_gel`` and the stored
        Poisson's ratio.
    lining : float, um, optional
        Loaded particles: centres within ``a + lining``; default 0.5 spacing
        (one layer: a thicker loaded layer carries part of the load as hoop
        tension of its own bonds, a discretisation error of order
        ``lining/a``).

    Returns
    -------
    dict
        ``r`` (nbins,) um shell mean radii, ``u`` (nbins,) measured mean radial
        displacement, ``u_lame`` finite-ball theory, ``u_infinite``,
        ``rel_error`` (nbins,), ``D`` pN um, ``n_particles``, ``info``.
    """
    params = GelParameters() if params is None else params
    a = float(a)
    b = float(b)
    # the shells reach 4 a: a smaller ball would leave the outer ones empty
    if not (math.isfinite(b) and a >= 2.0 * params.spacing and b >= 4.0 * a):
        raise ValueError(f"cavity_test needs a >= 2 spacing = {2 * params.spacing:.6g} um and "
                         f"b >= 4 a (the shells reach 4 a); got a = {a!r}, b = {b!r}")
    if isinstance(nbins, (bool, np.bool_)) or not isinstance(nbins, (int, np.integer)) \
            or nbins < 1:
        raise ValueError(f"nbins must be an int >= 1, got {nbins!r}")
    L = 2.0 * b + 2.0 * params.spacing
    net = prepare_gel(params, (L, L, L), seed=seed, vacate_radius=a, anchor_width=0.0)
    r0 = np.linalg.norm(net.positions, axis=1)
    keep = r0 <= b
    net = net.subnetwork(keep)
    x0 = net.positions
    r0 = np.linalg.norm(x0, axis=1)
    rhat = x0 / r0[:, None]
    edges = np.linspace(1.5 * a, 4.0 * a, nbins + 1)
    shells = [(r0 >= edges[k]) & (r0 < edges[k + 1]) for k in range(nbins)]
    empty = [k for k in range(nbins) if not shells[k].any()]
    if empty:
        raise ValueError(f"nbins = {nbins} leaves shells {empty} between 1.5 a and 4 a "
                         f"without particles; use fewer")
    lining = r0 < a + (0.5 * params.spacing if lining is None else float(lining))
    R = rhat[lining].T  # (3, M)
    k_r = float(net.k_bond.mean())
    f0 = load * k_r * params.spacing
    # weights w = 1 + delta with the least-norm delta making sum w rhat = 0
    delta = -R.T @ np.linalg.solve(R @ R.T, R.sum(axis=1))
    w = 1.0 + delta
    ext = np.zeros_like(x0)
    ext[lining] = (f0 * w)[:, None] * rhat[lining]
    D = float(np.sum(ext * x0))
    x, info = minimize_network(net, x0, np.zeros(x0.shape, bool), external=ext)
    u = x - x0
    ur = np.sum(u * rhat, axis=1)
    # remove a rigid translation (a zero mode the minimiser may leave)
    ur = np.sum((u - u.mean(axis=0)) * rhat, axis=1)
    E = params.E_gel if E is None else float(E)
    nu = MODULUS_CALIBRATION["poisson_ratio"] if nu is None else float(nu)
    rb = np.array([r0[m].mean() for m in shells])
    ub = np.array([ur[m].mean() for m in shells])
    # the theory averaged over each shell's particles (u varies over a shell)
    ul = np.array([lame_cavity_displacement(r0[m], D, E, nu, a, b).mean() for m in shells])
    ui = np.array([lame_cavity_displacement(r0[m], D, E, nu, a, math.inf).mean()
                   for m in shells])
    return {"r": rb, "u": ub, "u_lame": ul, "u_infinite": ui, "rel_error": ub / ul - 1.0,
            "D": D, "n_particles": net.n_particles, "info": info, "E": E, "nu": nu,
            "a": a, "b": b}


#: the loads of :func:`far_field_compliance`: radial forces on the cavity's
#: lining with the weights 1, ``P2(cos theta)`` and ``sin^2 theta sin 2 phi``
FAR_FIELD_LOADS = ("isotropic", "axisymmetric", "shear")


def far_field_compliance(atoms, boundary, b, a, loads=FAR_FIELD_LOADS, glass="adhered"):
    """Compliances ``f . u`` of loads on a cavity with the moving gel cut at ``b``.

    ``atoms`` is a G-I scene (:func:`asefilm.scenes.embedded`) whose vacated
    ball of radius ``a`` (um) is centred on the origin, or a G-II scene
    (:func:`asefilm.scenes.sandwiched`), whose vacated half ball is centred
    on the origin of the glass.  The gel farther
    than ``b`` is held fixed (``boundary="fixed"``) or replaced by the
    springs of :class:`asefilm.gel.ElasticBoundary` (``"elastic"``), exactly
    as :class:`asefilm.gel.ActiveRegion` does in a run; the linear response
    at rest is that of the network's Hessian (bonds and angles,
    :class:`asefilm.gelsolve.GelOperator`, exact at the stress-free state),
    solved by conjugate gradients to 1e-10.  The loads are radial unit
    forces on the spheres within ``a + spacing/2`` weighted by
    :data:`FAR_FIELD_LOADS`, net force removed.  On the glass (G-II) the
    gel slides freely along the glass and only the net lateral force is
    removed.  The glass's normal response is one-sided (the scene's bottom
    layer rests on it at the adhesive equilibrium; a sphere pulled up far
    enough leaves it), so two linear limits bound it: ``glass="adhered"``,
    the spheres of the bottom layer (centres below ``R_gel +
    BOTTOM_LAYER spacing``) held by the glass's normal stiffness at the
    adhesive equilibrium, ``(15/4) E1
    R_gel^(1/2) delta*^(1/2)`` with ``(5/2) E1 R_gel^(1/2) delta*^(3/2) = pi
    Sigma1 R_gel`` (:func:`asefilm.gel.glass_normal_stiffness`);
    ``glass="free"``, no normal stiffness (a traction-free bottom).  Resets the scene's
    anchored mask and boundary first.  Returns ``(compliances (len(loads),),
    moving spheres)``.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from .gel import ActiveRegion
    from .gelsolve import GelOperator
    if glass not in ("adhered", "free"):
        raise ValueError(f"glass must be 'adhered' or 'free', got {glass!r}")
    calc = atoms.calc
    calc.gel_boundary = None
    calc._gel_parts = None
    G = calc.gel.n_particles
    atoms.arrays["anchored"][:G] = calc.gel.anchored
    reg = ActiveRegion(atoms, 0.9, margin=0.0, centre=np.zeros(3), boundary=boundary)
    reg.update(atoms, radius=b)
    anch = atoms.arrays["anchored"][:G]
    moving = np.flatnonzero(~anch)
    gb = calc.gel_boundary
    op = GelOperator(calc.network_parts(anch)["active"], atoms.positions, moving, drag=1.0,
                     angles=True, springs=None if gb is None else (gb.index, gb.k))
    # a tiny drag removes the zero modes of spheres left without bonds at the cut
    K = (op.G + 1e-9 * op.G.diagonal().mean() * sp.identity(op.G.shape[0])).tocsr()
    x = atoms.positions[moving]
    on_glass = bool(getattr(calc.gel, "substrate", False))
    if on_glass and glass == "adhered":
        from .gel import BOTTOM_LAYER, glass_normal_stiffness
        gp = calc.gel.params
        kz = glass_normal_stiffness(calc.params, gp.R_gel)
        bottom = x[:, 2] < gp.R_gel + BOTTOM_LAYER * gp.spacing
        zz = np.zeros(3 * len(x))
        zz[3 * np.flatnonzero(bottom) + 2] = kz
        K = (K + sp.diags(zz)).tocsr()
    d = K.diagonal()
    M = spla.LinearOperator(K.shape, matvec=lambda v: v / d)
    r = np.linalg.norm(x, axis=1)
    n = x / r[:, None]
    lining = r < a + 0.5 * calc.gel.params.spacing
    weights = {"isotropic": np.ones(len(x)), "axisymmetric": 0.5 * (3 * n[:, 2] ** 2 - 1),
               "shear": 2 * n[:, 0] * n[:, 1]}
    out = []
    for name in loads:
        f = np.where(lining[:, None], weights[name][:, None] * n, 0.0)
        if on_glass:
            f[lining, :2] -= f[lining, :2].mean(axis=0)
        else:
            f[lining] -= f[lining].mean(axis=0)
        u, info = spla.cg(K, f.ravel(), rtol=1e-10, maxiter=50000, M=M)
        if info != 0:
            raise RuntimeError(f"conjugate gradients did not converge (b = {b}, {boundary})")
        out.append(float(f.ravel() @ u))
    return np.array(out), len(moving)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measure", action="store_true",
                    help="re-measure MODULUS_CALIBRATION (modulus per unit k_r)")
    ap.add_argument("--size", type=float, default=18.0, help="block side (um)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    args = ap.parse_args(argv)
    if args.measure:
        out = measure_modulus_per_kr(size=args.size, seeds=tuple(args.seeds))
        print(json.dumps(out, indent=1))
    else:
        print(json.dumps({k: v for k, v in MODULUS_CALIBRATION.items()}, indent=1))


if __name__ == "__main__":
    main()
