r"""Integration schemes for the overdamped biofilm model.

The mechanics of a growing biofilm is quasi-static: a soft-shell contact
relaxes in ``eta0/k ~ 6e-3 s``, a hard-core contact in ``~6e-5 s``, a cell
doubles in 2700 s (DESIGN.md, "Time scales").  Three schemes integrate the
same equation of motion (that of :class:`asefilm.dynamics.OverdampedDynamics`)::

    Z(q) dq/dt = -grad E(q) + f_nc,    q = (centres, rotation vectors; gel centres)

with ``Z`` the friction matrix (ambient drag times ``c = growth_speedup``,
plus the unscaled 6x6 substrate friction of cells touching the substrate; gel drag
times ``c_gel``), ``-grad E`` the calculator's forces and torques and
``f_nc`` the random force and moment, drawn once per step (the paper's
symmetry-breaking noise: a force held over a step, not a Wiener increment).

=====================  =======  ======================================  =====================
scheme                 order    stability                               step
=====================  =======  ======================================  =====================
:class:`EulerDynamics`  1       ``dt lambda_max < 2``                    fixed ``timestep``
:class:`HeunDynamics`   2       ``dt lambda_max < 2``                    error-controlled
:class:`ImplicitDynamics` 1     any ``dt`` (A-stable, energy decreasing) fixed ``timestep``
=====================  =======  ======================================  =====================

``lambda_max`` is the largest eigenvalue of ``Z^-1 Hess E``, about
``2 k (1 + 3/L)/(c eta0)`` for a cell in a contact of stiffness ``k``.
Growth and division (``dyn.growth``) and ``dyn.callbacks`` act after the
mechanical update of every step in every scheme; directors are rotated
exactly (Rodrigues) and stay unit.
"""
from __future__ import annotations

import math

import numpy as np

from .agents import CELL, GEL
from .dynamics import OverdampedDynamics, SimulationUnstable
from .gelsolve import blocks_coo, gel_gn_terms, spd_lu
from .kernels.integrate import advance, step_displacements
from .kernels.integrate import dot as _dot
from .kernels.integrate import first_loop as _first_loop
from .kernels.integrate import left_jacobian_T as _left_jacobian_T_kernel
from .kernels.integrate import second_loop as _second_loop
from .kernels.integrate import two_loop as _two_loop

__all__ = ["EulerDynamics", "HeunDynamics", "ImplicitDynamics", "ImplicitSolveError"]


class _Masked:
    """``diag(m) P`` (``left``) or ``P^T diag(m)`` as an operator: ``@`` only."""

    def __init__(self, M, mask, left):
        self.M, self.mask, self.left = M, mask, left

    def __matmul__(self, v):
        return self.mask * (self.M @ v) if self.left else self.M @ (self.mask * v)


class ImplicitSolveError(SimulationUnstable):
    """The minimisation of an implicit step did not converge."""


class _TooFar(Exception):
    """An iterate of an implicit solve moves a point beyond ``max_displacement``;
    ``args[0]``: the trial point (the solver's variables)."""


def _rotate(u, theta):
    """Directors ``u`` (n, 3) rotated by rotation vectors ``theta`` (n, 3), exactly."""
    u = np.array(u, dtype=float, order="C")
    n = len(u)
    if n:
        advance(n, np.zeros((n, 3)), u, np.zeros((n, 3)), np.ascontiguousarray(theta), 1.0)
    return u


def _left_jacobian_T(theta, m):
    """``J_l(theta)^T m`` for rotation vectors ``theta`` (n, 3) and vectors ``m`` (n, 3).

    ``R(theta + d theta) = exp([J_l(theta) d theta]_x) R(theta)``, so the
    gradient of ``E(R(theta) u)`` with respect to ``theta`` is
    ``-J_l(theta)^T M`` with ``M`` the torque at the rotated state.
    ``J_l^T = I - b [theta]_x + c [theta]_x^2``, ``b = (1 - cos a)/a^2``,
    ``c = (a - sin a)/a^3``, ``a = |theta|``.
    """
    return _left_jacobian_T_kernel(np.ascontiguousarray(theta, dtype=float),
                                   np.ascontiguousarray(m, dtype=float))


#: L-BFGS pairs kept by the implicit solve (measured: see ImplicitDynamics)
LBFGS_MEMORY = 40


def _lbfgs(fun, y, gtol, maxiter, m=LBFGS_MEMORY, fnoise=0.0, maxfar=3, start=None,
           precond=None):
    """Minimise ``fun`` from ``y`` by L-BFGS with a backtracking Armijo line search.

    A rejected trial step ``t`` is followed by the minimum of the quadratic
    through ``f``, the slope and the trial's ``f``, kept within ``[0.1 t,
    0.5 t]`` (halving where the rise is round-off): a step far too long along
    a stiff mode (a daughter driven into the hard core after a division) is
    shortened in a few trials instead of one halving each.

    ``fun(y) -> (f, g, res)``; stops as soon as ``res <= gtol`` (the caller's
    residual), after ``maxiter`` iterations, or when not even the steepest
    descent lowers ``f`` within round-off (``stalled``: a minimum at which the
    gradient is discontinuous).  Returns ``(y, res, iterations, stalled)``
    of the last point.  ``fnoise`` is the round-off of ``f``: a trial step is
    accepted when it lowers ``f`` by the Armijo amount to within ``fnoise``
    (near convergence the decrease falls below the round-off of the energy).
    ``f = inf`` marks a trial point outside the caller's domain (a move
    beyond ``max_displacement``): the step is shortened, and when the full
    quasi-Newton step of ``maxfar`` iterations in a row leaves the domain,
    the minimum lies outside it and :class:`_TooFar` is raised.
    ``precond(d)``, if given, multiplies ``d`` in place by the initial
    inverse Hessian (instead of ``gamma I``, see :func:`two_loop`).
    """
    f, g, res = fun(y) if start is None else start  # start: fun(y), if already known
    n = len(y)
    S = np.empty((m, n))
    Y = np.empty((m, n))
    rho = np.empty(m)
    alphas = np.empty(m)
    d = np.empty(n)
    head, count = m - 1, 0
    nit = 0
    nfar = 0
    stalled = False
    while res > gtol and nit < maxiter:
        if precond is None:
            _two_loop(S, Y, rho, head, count, g, d, alphas)
        else:
            _first_loop(S, Y, rho, head, count, g, d, alphas)
            precond(d)
            _second_loop(S, Y, rho, head, count, d, alphas)
        slope = _dot(g, d)
        if not slope < 0:  # not a descent direction: restart from the gradient
            count = 0
            np.negative(g, out=d)
            if precond is not None:
                precond(d)
            slope = _dot(g, d)
        t = 1.0
        for trial in range(40):
            y1 = y + t * d
            f1, g1, res1 = fun(y1)
            if f1 == math.inf:  # outside the caller's domain: shorten
                if trial == 0:
                    nfar += 1
                    if nfar >= maxfar:
                        raise _TooFar(y1)
                t *= 0.5
                continue
            if trial == 0:
                nfar = 0
            if f1 <= f + 1e-4 * t * slope + fnoise or res1 <= gtol:
                break
            # the minimum of the quadratic through f, slope and f1, kept
            # within [0.1 t, 0.5 t] (safeguarded quadratic backtracking);
            # halving where f1 - f is round-off (or f1 is not finite)
            curv = f1 - f - slope * t
            if f1 - f > 10.0 * fnoise and curv > 0:
                t = min(max(-slope * t * t / (2.0 * curv), 0.1 * t), 0.5 * t)
            else:
                t *= 0.5
        else:
            if count:  # retry once along the steepest descent
                count = 0
                continue
            stalled = True  # no decrease along -g within round-off
            break
        sk = y1 - y
        yk = g1 - g
        sy = _dot(sk, yk)
        if sy > 1e-300:
            head = (head + 1) % m
            S[head] = sk
            Y[head] = yk
            rho[head] = 1.0 / sy
            count = min(count + 1, m)
        y, f, g, res = y1, f1, g1, res1
        nit += 1
    return y, res, nit, stalled


class EulerDynamics(OverdampedDynamics):
    r"""Explicit Euler-Maruyama at a fixed step.

    ``q_{n+1} = q_n + dt Z(q_n)^-1 (F(q_n) + f_nc)``, directors rotated by
    ``omega dt`` exactly.  First order in ``dt``; stable for
    ``dt lambda_max < 2`` (see the module docstring); a step that moves a
    point farther than ``max_displacement`` stops the run with
    :class:`~asefilm.dynamics.SimulationUnstable`.  This is
    :class:`~asefilm.dynamics.OverdampedDynamics` with ``adaptive=False``.

    Parameters
    ----------
    atoms : ase.Atoms
        Agents with a :class:`~asefilm.calculator.BiofilmCalculator`.
    timestep : float, s
        The step, in growth time.
    seed, growth, growth_speedup, gel_speedup, noise, max_displacement, trajectory
        As for :class:`~asefilm.dynamics.OverdampedDynamics`.

    Examples
    --------
    >>> from asefilm import scenes
    >>> from asefilm.integrators import EulerDynamics
    >>> atoms = scenes.free_growth(seed=1)
    >>> dyn = EulerDynamics(atoms, timestep=0.5, seed=1, growth_speedup=100)
    >>> dyn.run(4)
    True
    >>> round(dyn.get_time(), 6)
    2.0
    """

    def __init__(self, atoms, timestep, *, seed=0, growth=True, growth_speedup=1.0,
                 gel_speedup="auto", noise=True, max_displacement=None, trajectory=None):
        super().__init__(atoms, timestep, seed=seed, growth=growth,
                         growth_speedup=growth_speedup, gel_speedup=gel_speedup, noise=noise,
                         adaptive=False, max_displacement=max_displacement,
                         trajectory=trajectory)

    def todict(self):
        d = super().todict()
        d["type"] = "euler-dynamics"
        return d


class _Scheme(OverdampedDynamics):
    """Shared pieces of the schemes below: noise, state, the end of a step."""

    def _noise(self):
        atoms = self.atoms
        n = len(atoms)
        xf = np.zeros((n, 3))
        xm = np.zeros((n, 3))
        if self.noise:
            p = self.params
            cells = atoms.arrays["species"] == CELL
            nc = int(cells.sum())
            xf[cells] = self.rng.normal(0.0, p.force_noise_amplitude, (nc, 3))
            xm[cells] = self.rng.normal(0.0, p.torque_noise_amplitude, (nc, 3))
        return xf, xm

    def _set_state(self, x, u):
        self.atoms.positions = x
        self.atoms.arrays["director"] = u


    def _lever(self):
        """Distance (um) from the centre to the farthest point of each agent, ``L/2 + R``."""
        return 0.5 * self.atoms.arrays["length"] + self.atoms.arrays["radius"]


class HeunDynamics(_Scheme):
    r"""Explicit Heun (trapezoidal predictor-corrector) with an embedded Euler
    error estimate and an adaptive step.

    With ``V(q) = Z(q)^-1 (F(q) + f_nc)`` (``f_nc`` held over the step)::

        q* = q_n + dt V(q_n)                     (Euler, order 1)
        q_{n+1} = q_n + dt (V(q_n) + V(q*)) / 2  (Heun, order 2)

    directors rotated exactly by the averaged angular velocity (second order
    on the sphere).  The local error of the Euler step is estimated per agent
    by the displacement of its farthest point, ``e_i = dt/2 (|dv_i| +
    (L_i/2 + R) |domega_i|)`` with ``dv, domega`` the differences of the two
    stages, and weighed by ``tol_i = atol + rtol d_i``, ``d_i`` the
    displacement of that point over the step.  A step is accepted when
    ``err = max_i e_i/tol_i <= 1`` and is otherwise retried with
    ``dt max(0.2, 0.9 err^(-1/2))``.  The next step follows the PI controller
    ``dt 0.9 err_n^(-0.35) err_{n-1}^(0.2)`` (Gustafsson), clipped to a
    factor in [0.2, 5], to ``[min_timestep, timestep]`` and so that no point
    moves farther than ``max_displacement``.  The error estimate is that of
    the first-order solution while the second-order one is kept (local
    extrapolation).  Stability: ``dt lambda_max < 2`` as for Euler
    (``|1 + z + z^2/2| <= 1`` on the negative real axis); the controller keeps
    the step there, since a growing stiff mode makes the two stages differ.
    Two force evaluations per attempt.

    Parameters
    ----------
    atoms : ase.Atoms
        Agents with a :class:`~asefilm.calculator.BiofilmCalculator`.
    timestep : float, s
        Largest step.
    atol : float, um
        Absolute tolerance of the local error (displacement of a point).
    rtol : float
        Relative tolerance, per agent, on the displacement of its farthest point.
    adaptive : bool
        False: fixed step ``timestep`` (for convergence studies); the error
        estimate is still recorded in ``last_error``.
    min_timestep : float, s
        A step below this with the error above tolerance stops the run with
        :class:`~asefilm.dynamics.SimulationUnstable` (default ``1e-6 timestep``).
    seed, growth, growth_speedup, gel_speedup, noise, max_displacement, trajectory
        As for :class:`~asefilm.dynamics.OverdampedDynamics`.

    Attributes
    ----------
    last_error : float
        Scaled error ``err`` of the last accepted step.
    nrejected : int
        Rejected attempts so far.
    nevaluations : int
        Force evaluations so far.

    Examples
    --------
    >>> from asefilm import scenes
    >>> from asefilm.integrators import HeunDynamics
    >>> atoms = scenes.free_growth(seed=1)
    >>> dyn = HeunDynamics(atoms, timestep=5.0, seed=1, growth_speedup=100)
    >>> dyn.run_until(time=20.0)
    'time'
    """

    def __init__(self, atoms, timestep, *, atol=1e-4, rtol=1e-2, seed=0, growth=True,
                 growth_speedup=1.0, gel_speedup="auto", noise=True, adaptive=True,
                 min_timestep=None, max_displacement=None, trajectory=None):
        atol = float(atol)
        rtol = float(rtol)
        if not (math.isfinite(atol) and atol > 0):
            raise ValueError(f"atol must be a positive finite length in um, got {atol!r}")
        if not (math.isfinite(rtol) and rtol >= 0):
            raise ValueError(f"rtol must be a finite number >= 0, got {rtol!r}")
        super().__init__(atoms, timestep, seed=seed, growth=growth,
                         growth_speedup=growth_speedup, gel_speedup=gel_speedup, noise=noise,
                         adaptive=adaptive, min_timestep=min_timestep,
                         max_displacement=max_displacement, trajectory=trajectory)
        self.atol = atol
        self.rtol = rtol
        self.last_error = 0.0
        self.nrejected = 0
        self.nevaluations = 0
        self._h = None
        self._err_prev = 1.0

    def todict(self):
        d = super().todict()
        d.update(type="heun-dynamics", atol=self.atol, rtol=self.rtol)
        return d

    def _stage(self, xf, xm):
        calc = self.atoms.calc
        F = calc.get_property("forces", self.atoms)
        M = calc.get_property("torques", self.atoms)
        self.nevaluations += 1
        return F, M, self.velocities(F + xf, M + xm)

    def step(self):
        atoms = self.atoms
        n = len(atoms)
        xf, xm = self._noise()
        F0, M0, (v0, w0) = self._stage(xf, xm)
        lever = self._lever()
        speed0 = step_displacements(n, v0, w0, 2.0 * lever, 1.0)
        smax = float(speed0.max()) if n else 0.0
        if not self.adaptive:
            h = self.dt
        else:
            h = self._h if self._h is not None else self.stable_timestep(speed0)
            h = min(max(h, self.min_timestep), self.dt)
            if smax > 0 and math.isfinite(smax):
                h = min(h, self.max_displacement / smax)
        planned = h
        h = self._clip_to_stop(h)
        cut = h < planned  # shortened only to land on a stop time
        rejected = False
        x0 = atoms.positions.copy()
        u0 = atoms.arrays["director"].copy()
        while True:
            x1 = x0 + h * v0
            u1 = _rotate(u0, h * w0)
            self._set_state(x1, u1)
            F1, M1, (v1, w1) = self._stage(xf, xm)
            e = 0.5 * h * (np.linalg.norm(v1 - v0, axis=1)
                           + lever * np.linalg.norm(w1 - w0, axis=1))
            vh = 0.5 * (v0 + v1)
            wh = 0.5 * (w0 + w1)
            d = h * (np.linalg.norm(vh, axis=1) + lever * np.linalg.norm(wh, axis=1))
            err = float(np.max(e / (self.atol + self.rtol * d))) if n else 0.0
            if not math.isfinite(err):
                self._set_state(x0, u0)
                # the agents whose stages are not finite are the ones named
                self._check(F1, M1, np.where(np.isfinite(e), 0.0, np.inf), h)
            if not self.adaptive or err <= 1.0:
                break
            self.nrejected += 1
            rejected = True
            if h <= self.min_timestep * (1 + 1e-12):
                self._set_state(x0, u0)
                i = int(np.argmax(e / (self.atol + self.rtol * d)))
                raise SimulationUnstable(
                    f"step {self.nsteps} (t = {self.time:.6g} s): the local error "
                    f"{err:.3g} x tolerance persists at min_timestep = {self.min_timestep:.3g} s "
                    f"(atol = {self.atol:.3g} um, rtol = {self.rtol:.3g}); agent {i} (cell id "
                    f"{int(atoms.arrays['cell_id'][i])}) has the largest error, {e[i]:.3g} um. "
                    "Raise growth_speedup or the tolerances, or lower min_timestep.")
            h = max(self.min_timestep, h * max(0.2, 0.9 * err ** -0.5))
        speed = step_displacements(n, vh, wh, 2.0 * lever, 1.0)
        self._set_state(x0, u0)  # a failed check leaves the last good state
        self._check(0.5 * (F0 + F1), 0.5 * (M0 + M1), speed, h)
        self._set_state(x0 + h * vh, _rotate(u0, h * wh))
        self.last_error = err
        if self.adaptive:
            if cut and not rejected:
                # shortened only to land on a stop time: the plan stands, and
                # the error of the short step says nothing of the next one
                self._h = planned
            else:
                en = max(err, 1e-10)
                fac = 0.9 * en ** -0.35 * self._err_prev ** 0.2
                self._h = min(self.dt, max(self.min_timestep, h * min(5.0, max(0.2, fac))))
                self._err_prev = en
        self._finish_step(vh, wh, h)


class ImplicitDynamics(_Scheme):
    r"""Backward Euler (implicit, quasi-static) step by energy minimisation.

    For ``Z dq/dt = -grad E(q) + f_nc`` the backward Euler step
    ``Z (q_{n+1} - q_n)/dt = -grad E(q_{n+1}) + f_nc`` is the stationary
    point of::

        Phi(dq) = E(q_n + dq) + dq^T Z dq / (2 dt) - f_nc . dq

    over ``dq = (dx_i for every movable agent, theta_i for every cell)``.
    ``Z`` is the friction matrix at ``q_n`` (ambient drag ``c eta0`` and
    ``c eta0 L^3/12`` per axis, plus the (unscaled) 6x6 substrate friction of
    a cell touching the substrate; gel ``c_gel eta_gel``; anchored gel is
    fixed), so the step is linearly implicit in the friction, which keeps it
    first order.  Rotations: each cell's director is ``u = R(theta) u_n``
    with ``theta`` a rotation vector about the current director, so
    ``theta = 0`` is the start and the parametrisation is regular for the
    small angles of a step; ``R`` is applied exactly (Rodrigues) and the
    gradient of ``E`` with respect to ``theta`` is ``-J_l(theta)^T M``
    (``J_l`` the left Jacobian of SO(3), ``M`` the calculator's torque at the
    rotated state); the spin component along ``u_n`` carries the drag only.
    ``Phi`` is minimised by L-BFGS (:func:`_lbfgs`: ``memory`` pairs, backtracking
    Armijo line search by safeguarded quadratic interpolation, every iterate
    lowers ``Phi``) in variables scaled by
    ``sqrt(diag(Z)/dt + K)`` (``K`` the calculator's contact stiffness of
    each agent, times ``L^2/12`` for rotations: a Jacobi scaling, so that a
    cell in a hard-core contact and a free gel sphere both see a Hessian of
    order one) with, for the cells, the initial inverse Hessian of the
    L-BFGS recursion replaced by the exact inverse of the Hessian of their
    contacts, each contact's exact Hessian with its negative eigenvalues set
    to zero (see :meth:`_contact_preconditioner`: the collective stiffness
    of cells squeezed against each other, which a diagonal misses, and the
    rotational stiffness of nearly parallel neighbours, whose closest points
    run along the rods as they turn, which a Gauss-Newton block misses) and,
    for the gel, a two-grid preconditioner over the moving
    spheres (``preconditioner="multigrid"``: the gel's elastic response, its
    coarse operator holding the stiffness of the contacts on the spheres
    they touch, :attr:`COARSE_CONTACTS`), starting
    from the previous step's velocities times ``dt`` (``predictor=True``;
    from ``dq = 0`` when that does not lower ``Phi``).  Convergence: the residual
    of the step equations, ``r = Z dq/dt - F - f_nc`` per agent, satisfies
    ``max_i |r_i| <= ftol`` pN for forces and ``|r_i^rot| <= ftol (L_i/2 + R)``
    for torques (a force ``ftol`` at the tip); or, where the forces jump
    (the onset of an adhesion contact, the closest-point switch of
    near-parallel rods), the solve reaches a point at which not even the
    steepest descent lowers ``Phi`` within round-off: a minimum of ``Phi``
    with no zero-residual point, accepted and counted in ``nnonsmooth``.  A solve that does not converge
    in ``maxiter`` iterations, or whose step moves a point farther than
    ``max_displacement``, is retried with half the step; below
    ``min_timestep`` the run stops with :class:`ImplicitSolveError`.
    After a step shorter than ``timestep`` the next is twice as long, four
    times when it was taken at the first try and moved no point more than
    ``max_displacement/8`` (the climb back after a fast rearrangement), but
    never more than the step that would move the fastest point
    ``GROW_TARGET max_displacement`` (0.6) at the speeds of the step just
    taken (never less than that step): a try that would move it too far
    costs a solve and is halved (the soft G-I example's state at 100 cells,
    80 steps: 3,291 evaluations in 55.2 s for 241 s of growth against 4,602
    in 77.0 s for 287 s, 0.229 against 0.269 s of wall time per second of
    growth; a 16 um G-I box in a 100 kPa gel from one cell to 12, seeds 0
    and 1: 50.5 and 54.6 s against 51.6 and 60.3 s; the same box at 30 kPa
    to 16 cells 90.7 and 61.9 s against 70.3 and 66.3 s, either way with
    the seed; a 30 kPa G-II state at 90 cells, 300 s: 1,709 against 1,738
    evaluations; README "Aiming the climb back").  A
    step across a division (:meth:`~asefilm.growth.Growth.time_to_division`)
    ends just short of it, and the division's own step starts at twice the
    step that the last division's took, instead of halving down to it from
    the long step each time (on a 16 um G-I box in a 30 kPa gel, dt = 30 s,
    ftol 1 pN, c = 1000, ``maxiter`` 80, to 16 cells, seeds 0-5: 20,828-30,725
    evaluations, mean 23,428, against 29,550-37,126, mean 33,316, with the
    doubling alone; in a 100 kPa gel, to 14 cells, not resolved: median
    22,545 against 22,251, means 26,055 and 22,229; the 10 um box of the
    accuracy study at 100 kPa, 6 seeds to 6 cells, gave the same errors
    against its reference with either,
    ``benchmarks/results/accuracy-controller-100kPa-6seeds*.json``).
    Growth and division over the step act *before* the solve (a retried
    step restores the state of ``t`` and grows again over the shorter step),
    so the solve relaxes the lengths of ``t + dt`` and the state that
    observers see is the relaxed one: backward Euler in the growth as well.
    (The explicit schemes grow after their update; the state they record
    carries one step's unrelaxed growth, a relative stress bias of about
    ``dt/tau`` with ``tau = c eta0/k``.)

    Order 1; A-stable: any ``dt`` is stable and, as
    ``Phi(dq_{n+1}) <= Phi(0)``, the energy never increases without growth
    and noise.  The step is limited by accuracy (cells follow the growth
    with a lag of order ``dt``), not by the contact stiffness.

    Parameters
    ----------
    atoms : ase.Atoms
        Agents with a :class:`~asefilm.calculator.BiofilmCalculator`.
    timestep : float, s
        The step, in growth time.
    ftol : float, pN
        Convergence threshold on the residual force (above).  Default 1e-5,
        for relaxations; growth runs need far less: on 10 um G-I boxes (dt =
        30 s, c = 1000, 2 seeds to 6 cells, against dt = 10 s and 1e-3 pN)
        1 pN put S, p and tau_eq within 0.4, 0.2 and 0.7 % in a 10 kPa gel
        and 3.3 % (at the noise), 0.3 and 0.6 % in a 100 kPa gel, as 1e-2 pN
        did (0.4, 0.2, 0.5 %; 3.4, 2.5 and 8.5 %), with 36-39 % fewer
        evaluations, and in a 10 um G-II box (10 kPa) S, p, tau_eq
        1.6, 1.3 and 2.1 % as 1e-2 pN did (1.6, 1.3, 2.0 %) with 51 % fewer;
        3 pN put p and tau_eq 4.1 and 2.5 % off (at the noise of two seeds)
        and 10 pN 22-80 % (``benchmarks/results/accuracy-ftol*.json``); in a
        300 Pa gel 1 pN gave S, p, tau_eq 3.9, 1.8, 1.5 % against 3.7 (at
        the noise), 1.5, 1.1 % with 46 % fewer evaluations.  So the examples
        and the scale benchmark take 1 pN.  It stopped the scale benchmark's
        36 um box at 100 kPa twice (steps 1,092 and 1,044, residuals of
        1.3e4 and 3.5e3 pN at dt = 6e-5 s: the sweep of the closest points of
        nearly parallel rods), which the regularised closest points
        (:attr:`~asefilm.parameters.Parameters.closest_point_eps`) removed:
        that box then grew to 24 cells in 20 min without stopping.
    maxiter : int
        L-BFGS iterations per solve; a solve not converged by then is retried
        at half the step.  Default 500, for relaxations at tight ``ftol``
        along shallow minima.  In growth runs a solve that needs more than
        80 iterations is one the halving resolves, so the examples and the
        scale benchmark take 80 (measured, dt = 30 s, ftol 1e-2 pN, c = 1000,
        far field 0.05: a 20 um G-I box at 10 kPa to 10 cells took 654 steps
        with 500, 150 and 80 and 52,428, 29,819 and 25,182 evaluations, 40
        took 732 steps; a 30 um box at 100 kPa to 13 cells 814, 814 and 815
        steps with 48,806, 36,922 and 33,727 evaluations, 427, 340 and 276 s).
    memory : int
        L-BFGS pairs kept (default :data:`LBFGS_MEMORY` = 40).  The solve is
        stiff in a few collective modes of the cells in contact, which ten
        pairs do not capture: on a 16 um G-I box (10 kPa, dt = 30 s, ftol
        1e-2 pN, far field 0.05, to 8 cells) 10 / 40 / 100 / 200 pairs took
        26,567 / 16,168 / 15,273 / 15,038 evaluations; 40 was the fastest in
        wall time (the two-loop recursion costs ``4 memory`` passes over the
        unknowns per iteration).  Memory: ``16 memory`` bytes per unknown.
    min_timestep : float, s
        Default ``1e-6 timestep``.
    max_displacement : float, um
        Largest move of a point in one step before the step is halved
        (an iterate beyond it abandons the solve at once); the steps then
        grow back (above) up to ``timestep``.  Default
        ``R - Rc``, the soft shell: a fast rearrangement (after a division
        under confinement) is then followed over several shorter steps
        rather than jumped in one, which can land in another local minimum
        than the continuous dynamics (measured on a growing cluster: 0.024
        um from the explicit path at the default, 0.14-0.18 um with ``R``;
        on a 10 um G-I box, 2 seeds to 6 cells, ``max_displacement`` = 0.8
        and 1.6 um saved 22-28 % of the wall time; 0.8 um put S, p and tau_eq
        38, 32 and 27 % off, each at the noise of the paired difference of
        two seeds (so not resolved), 1.6 um put p and tau_eq 74
        and 165 % off against a noise of 40 and 68 %; the default 0.4, 0.17
        and 0.53 %: ``benchmarks/results/accuracy-maxdisp.json``).  In a
        stiff gel the largest moves follow divisions: the gel's axial
        compression of the mother (10^4 pN at 100 kPa) passes at once onto
        the daughters' new contact, which it drives into the hard core, and
        the collinear pair then buckles.  On a 20 um box at 100 kPa (dt = 30
        s, ftol 1e-2 pN, c = 1000, ``maxiter`` 80) to 12 cells, 298 steps at
        the full step took 5,520 of the 21,862 evaluations and the 490 shorter
        steps after divisions the rest; with 1.6 um the run took 535 steps but
        37,511 evaluations (solves of the whole collapse in one step do not
        converge within 80 iterations and are halved).
    preconditioner : {"multigrid", "contacts", "diagonal", False}
        ``"multigrid"`` (default; True means the same): the Jacobi scaling,
        the cells' contact block (``"contacts"``) and, in gel scenes, a
        two-grid preconditioner over every moving gel sphere
        (:mod:`asefilm.gelsolve`: the Gauss-Newton operator of the gel's
        bonds, cached per moving set, a trilinear coarse space of spacing
        3 gel spacings, block-Jacobi smoothing with the contact block as
        one block, combined additively, :attr:`TWO_GRID`): the gel's
        long-range elastic response, which
        the contact block leaves to the L-BFGS pairs.  ``"contacts"``: the
        Jacobi scaling and the contact block alone; ``"diagonal"``: the
        Jacobi scaling alone (by drag and contact stiffness); False: scaled
        by the drag only.  Measured (dt = 30 s, ftol 1e-2 pN, c = 1000, far
        field 0.05, seed 0, each run beside another job on the second core):
        16 um G-I box in a 100 kPa gel to 8 cells, ``"multigrid"`` 12,434
        evaluations and 140 s against 45,960 and 342 s for ``"contacts"``
        (longest solve 95 against 4,952 evaluations); 20x20x8 um G-II box in
        a 300 Pa gel to 32 cells, 27,474 evaluations and 225 s against 64,774
        and 373 s.  With the
        explicit schemes' former gel drag, ``"contacts"`` had taken 11,635
        evaluations against 20,479 for ``"diagonal"`` on that G-I box.
    predictor : bool
        Start from the previous step's velocities (above; False: from rest).
    explicit_below : float, s
        A step halved below this is taken instead by the adaptive explicit
        scheme (:class:`~asefilm.dynamics.OverdampedDynamics`, one
        evaluation per step at its stability limit), and so are the next
        ones until every point is slow enough that a step of
        ``2 explicit_below`` moves it less than ``max_displacement/2``;
        then the implicit steps resume from ``2 explicit_below`` and grow back
        (above).
        Meant for a fast rearrangement (a daughter snapping round in a
        stiff gel), followed at the explicit limit instead of by implicit
        solves of hundreds of evaluations each.  Default 0 (never): on a
        16 um G-I box (10 kPa, dt = 30 s, to 8 cells, the former gel drag)
        ``timestep/64`` made the run 2x slower (337 s, 5,783 steps against
        171 s, 468), as the explicit steps at the hard core's limit
        outnumber the solves they replace.  The explicit steps use the
        explicit schemes' automatic gel drag (``gel_speedup="auto"`` of
        :class:`~asefilm.dynamics.OverdampedDynamics`).
    gel_speedup : float or "auto"
        The gel's drag factor ``c_gel``.  ``"auto"`` (default) is ``c`` (the
        gel's time compressed by the same factor as the cells'): the implicit
        step has no stability limit to respect, and the explicit schemes'
        automatic factor (a gel as slow as a newborn cell in contact,
        :class:`~asefilm.dynamics.OverdampedDynamics`, 115x the cells' drag
        per sphere in a 10 kPa gel) makes the gel's collective modes lag:
        measured on a 10 um G-I box (10 kPa, dt = 30 s, ftol 1e-2 pN, 2 seeds,
        to 6 cells) against ``c_gel = 1e-4 x`` that factor (~ ``c``), the
        factor itself gave p, tau_eq and S 60-100 % off and 0.01 x of it
        31, 27 and 38 %, while 1e-3 x, 1e-4 x and the physical drag
        (``c_gel = 1``) agree within 1.9 % (S), 0.35 % (p), 0.53 % (tau_eq).
        The quasi-static gel costs the solve 2.6x the evaluations.
    seed, growth, growth_speedup, noise, trajectory
        As for :class:`~asefilm.dynamics.OverdampedDynamics`.

    Attributes
    ----------
    niterations, nevaluations : int
        L-BFGS iterations and energy-force evaluations so far: the
        calculator's evaluations (the start of each try of a step and each
        new iterate; a state the calculator holds already costs none).
    nnonsmooth : int
        Solves accepted at a minimum with a force jump (above).
    nexplicit : int
        Steps taken by the explicit scheme (``explicit_below``).
    last_residual : float, pN
        Largest residual of the last solve.

    Examples
    --------
    >>> from asefilm import scenes
    >>> from asefilm.integrators import ImplicitDynamics
    >>> atoms = scenes.free_growth(seed=1)
    >>> dyn = ImplicitDynamics(atoms, timestep=20.0, seed=1)
    >>> dyn.run(3)
    True
    >>> round(dyn.get_time(), 6)
    60.0
    """

    def __init__(self, atoms, timestep, *, ftol=1e-5, maxiter=500, seed=0, growth=True,
                 growth_speedup=1.0, gel_speedup="auto", noise=True, min_timestep=None,
                 max_displacement=None, preconditioner="multigrid", predictor=True,
                 explicit_below=None, memory=LBFGS_MEMORY, trajectory=None):
        ftol = float(ftol)
        if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 1:
            raise ValueError(f"memory must be an integer number of L-BFGS pairs >= 1, got "
                             f"{memory!r}")
        self.memory = int(memory)
        if not (math.isfinite(ftol) and ftol > 0):
            raise ValueError(f"ftol must be a positive finite force in pN, got {ftol!r}")
        maxiter = int(maxiter)
        if maxiter < 1:
            raise ValueError(f"maxiter must be an integer >= 1, got {maxiter!r}")
        p = atoms.calc.params if atoms.calc is not None and hasattr(atoms.calc, "params") \
            else None
        if max_displacement is None and p is not None:
            max_displacement = p.shell
        auto = isinstance(gel_speedup, str) and gel_speedup == "auto"
        super().__init__(atoms, timestep, seed=seed, growth=growth,
                         growth_speedup=growth_speedup, gel_speedup=gel_speedup, noise=noise,
                         adaptive=False, min_timestep=min_timestep,
                         max_displacement=max_displacement, trajectory=trajectory)
        #: the gel drag factor of the explicit steps of ``explicit_below`` (they
        #: need the explicit schemes' automatic factor, or the gel limits them)
        self._gel_explicit = self.gel_speedup
        if auto:
            # no stability limit: the gel's time compressed as the cells' (see above)
            self.gel_speedup = max(1.0, self.growth_speedup)
        self.ftol = ftol
        if isinstance(preconditioner, (bool, np.bool_)):
            preconditioner = "multigrid" if preconditioner else False
        if preconditioner not in ("multigrid", "contacts", "diagonal", False, None):
            raise ValueError(f"preconditioner must be 'multigrid', 'contacts', 'diagonal' or "
                             f"False, got "
                             f"{preconditioner!r}")
        self.preconditioner = preconditioner or False
        self._kscale = 1.0 if preconditioner else 0.0
        self.predictor = bool(predictor)
        self._dt_next = None
        self._dt_division = None
        self.maxiter = maxiter
        self.niterations = 0
        self.nevaluations = 0
        self.nnonsmooth = 0
        self.last_residual = 0.0
        eb = 0.0 if explicit_below is None else float(explicit_below)
        if not (math.isfinite(eb) and 0.0 <= eb < self.dt):
            raise ValueError(f"explicit_below must be a step in [0, timestep = {self.dt:g}) s, "
                             f"got {explicit_below!r}")
        self.explicit_below = eb
        self.nexplicit = 0
        self._explicit = False

    def __getstate__(self):
        # the gel operator holds SuperLU factorisations, which do not pickle:
        # it is rebuilt on the next solve
        state = dict(self.__dict__)
        state["_gelop"] = None
        return state

    def todict(self):
        d = super().todict()
        d.update(type="implicit-dynamics", ftol=self.ftol, maxiter=self.maxiter,
                 memory=self.memory, contact_hessian=self.CONTACT_HESSIAN,
                 two_grid=self.TWO_GRID, additive_weight=self.ADDITIVE_WEIGHT,
                 coarse_contacts=self.COARSE_CONTACTS, block_angles=self.BLOCK_ANGLES,
                 explicit_below=self.explicit_below, grow_target=self.GROW_TARGET,
                 grow_max=self.GROW_MAX, too_far_iterations=self.TOO_FAR_ITERATIONS,
                 preconditioner=self.preconditioner, predictor=self.predictor)
        return d

    # ------------------------------------------------------------------
    def _system(self, dt, xf, xm):
        """Degrees of freedom, friction matrix and non-conservative forces of a step."""
        import scipy.sparse as sp
        atoms = self.atoms
        p = self.params
        c = self.growth_speedup
        species = atoms.arrays["species"]
        L = atoms.arrays["length"]
        n = len(atoms)
        gel = species == GEL
        movable = ~(gel & atoms.arrays["anchored"]) if gel.any() else np.ones(n, bool)
        imov = np.flatnonzero(movable)
        irot = np.flatnonzero((species == CELL) & (L > 1e-6))
        nt = 3 * len(imov)
        ndof = nt + 3 * len(irot)
        tpos = np.full(n, -1)
        tpos[imov] = np.arange(len(imov))
        rpos = np.full(n, -1)
        rpos[irot] = np.arange(len(irot))
        zt = np.where(species[imov] == CELL, c * p.eta0, self.gel_speedup * self.eta_gel)
        zr = c * p.eta0 * L[irot] ** 3 / 12.0
        diag = np.concatenate([np.repeat(zt, 3), np.repeat(zr, 3)])
        rows = [np.arange(ndof)]
        cols = [np.arange(ndof)]
        vals = [diag]
        if "cell_substrate" in atoms.calc.terms:
            cells = np.flatnonzero(species == CELL)
            if len(cells):
                Z = self._friction(cells)
                touch = np.abs(Z).reshape(len(cells), -1).max(axis=1) > 0
                for k in np.flatnonzero(touch):
                    i = cells[k]
                    dofs = 3 * tpos[i] + np.arange(3)
                    block = Z[k]  # substrate friction is physical: never scaled by c
                    if rpos[i] >= 0:
                        dofs = np.concatenate([dofs, nt + 3 * rpos[i] + np.arange(3)])
                    else:
                        block = block[:3, :3]
                    m = len(dofs)
                    rows.append(np.repeat(dofs, m))
                    cols.append(np.tile(dofs, m))
                    vals.append(block.ravel())
        if len(vals) == 1:  # no substrate contact: Z is diagonal
            A = None
        else:
            A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                      np.concatenate(cols))), shape=(ndof, ndof))
        u = atoms.arrays["director"][irot]
        mperp = xm[irot] - np.einsum("ij,ij->i", xm[irot], u)[:, None] * u
        fnc = np.concatenate([xf[imov].ravel(), mperp.ravel()])
        lever = self._lever()[irot]
        return dict(imov=imov, irot=irot, tpos=tpos, rpos=rpos, nt=nt, A=A,
                    diag=diag if A is None else A.diagonal(),
                    fnc=fnc, dt=dt,
                    lever=lever)

    def _moves_too_far(self, qt, qr, sysd):
        """Whether a point of some agent moves farther than ``max_displacement``
        (a translation plus the lever arm times the rotation angle, an upper bound)."""
        return self._largest_move(qt, qr, sysd) > self.max_displacement

    @staticmethod
    def _moves(qt, qr, sysd):
        """Largest move (um) of a point of each movable agent: its translation
        plus the lever arm times its rotation angle (an upper bound)."""
        move = np.sqrt(np.einsum("ij,ij->i", qt, qt))  # per movable agent
        rot = sysd["lever"] * np.sqrt(np.einsum("ij,ij->i", qr, qr))
        if len(rot):
            move[sysd["tpos"][sysd["irot"]]] += rot  # every rotating cell translates too
        return move

    def _largest_move(self, qt, qr, sysd):
        move = self._moves(qt, qr, sysd)
        return float(move.max()) if len(move) else 0.0

    def _worst_agents(self, q, sysd, x0, u0, E0, residual, count=3):
        """The agents of a failed try, for its message: the ``count`` largest
        residuals (pN, torques at the tip) when ``residual``, else the
        largest moves (um) of the try ``q``; "" when ``q`` is unknown."""
        if q is None or sysd is None:
            return ""
        nt = sysd["nt"]
        imov, irot, tpos = sysd["imov"], sysd["irot"], sysd["tpos"]
        if residual:
            out = self._objective(q, sysd, x0, u0, E0)
            if out[1] is None:
                return ""
            g = out[1]
            value = np.linalg.norm(g[:nt].reshape(-1, 3), axis=1)
            rr = np.linalg.norm(g[nt:].reshape(-1, 3), axis=1) / sysd["lever"]
            if len(rr):
                value[tpos[irot]] = np.maximum(value[tpos[irot]], rr)
            what, unit = "residual", "pN"
        else:
            value = self._moves(q[:nt].reshape(-1, 3), q[nt:].reshape(-1, 3), sysd)
            what, unit = "move", "um"
        if not len(value):
            return ""
        ids = self.atoms.arrays["cell_id"]
        cell = self.atoms.arrays["species"] == CELL
        top = np.argsort(-np.nan_to_num(value, nan=np.inf))[:count]
        return f"largest {what}s: " + ", ".join(
            f"agent {int(imov[k])} ("
            + (f"cell id {int(ids[imov[k]])}" if cell[imov[k]] else "gel sphere")
            + f") {value[k]:.3g} {unit}" for k in top)

    def _objective(self, q, sysd, x0, u0, E0):
        """``Phi(q)`` (pN um), its gradient (pN, pN um) and the residual norm (pN)."""
        atoms = self.atoms
        calc = atoms.calc
        imov, irot, nt, A, dt = sysd["imov"], sysd["irot"], sysd["nt"], sysd["A"], sysd["dt"]
        qt = q[:nt].reshape(-1, 3)
        qr = q[nt:].reshape(-1, 3)
        if self._moves_too_far(qt, qr, sysd):
            return math.inf, None, math.inf
        # in place, the moving rows only (as _set_state, no constraint is
        # applied): the others hold x0, u0 throughout the solve, so a box far
        # larger than its moving gel copies nothing
        atoms.arrays["positions"][imov] = x0[imov] + qt
        atoms.arrays["director"][irot] = _rotate(u0[irot], qr)
        E = self._energy()
        # one evaluation fills every result: no second and third state check
        F = calc.results["forces"]
        M = calc.results["torques"]
        Aq = sysd["diag"] * q if A is None else A @ q
        phi = (E - E0) + 0.5 * _dot(q, Aq) / dt - _dot(sysd["fnc"], q)
        g = Aq / dt - sysd["fnc"]
        g[:nt] -= F[imov].ravel()
        g[nt:] -= _left_jacobian_T(qr, M[irot]).ravel()
        rt = np.linalg.norm(g[:nt].reshape(-1, 3), axis=1)
        rr = np.linalg.norm(g[nt:].reshape(-1, 3), axis=1) / sysd["lever"]
        res = max(rt.max() if len(rt) else 0.0, rr.max() if len(rr) else 0.0)
        return phi, g, res

    def _energy(self):
        """The calculator's energy at the present state, counted in
        ``nevaluations`` as the evaluations it made (a state it holds
        already costs none)."""
        calc = self.atoms.calc
        calls = getattr(calc, "stats", {}).get("calls")
        E = calc.get_property("energy", self.atoms)
        self.nevaluations += 1 if calls is None else calc.stats["calls"] - calls
        return E

    def _stiffness_diagonal(self, sysd):
        """Estimate (pN/um per translation, pN um per rotation) of the diagonal
        of the Hessian of ``E`` at the start of the step: the calculator's
        contact stiffness of each agent, times ``L^2/12`` for rotations (a
        contact anywhere along the rod, on average)."""
        atoms = self.atoms
        K = atoms.calc.get_property("stiffness", atoms)
        L = atoms.arrays["length"]
        kt = np.repeat(K[sysd["imov"]], 3)
        kr = np.repeat(K[sysd["irot"]] * L[sysd["irot"]] ** 2 / 12.0, 3)
        return self._kscale * np.concatenate([kt, kr])

    def _cell_dofs(self, sysd):
        """The cells and their 6 unknowns ``(x, theta)`` in the solve (-1: none)."""
        atoms = self.atoms
        cells = np.flatnonzero(atoms.arrays["species"] == CELL)
        tpos, rpos = sysd["tpos"], sysd["rpos"]
        dofs = np.empty((len(cells), 6), np.int64)
        dofs[:, :3] = 3 * tpos[cells, None] + np.arange(3)
        rp = rpos[cells]
        dofs[:, 3:] = np.where(rp[:, None] >= 0, sysd["nt"] + 3 * rp[:, None] + np.arange(3), -1)
        return cells, dofs, tpos

    #: gel spheres within this many bonds of a sphere touching a cell join the
    #: cells in the direct block of the contact preconditioner (measured on a
    #: 16 um G-I box, 100 kPa, to 4 cells: 1 layer saved 7 % of the evaluations
    #: and made each factorisation 6x dearer, 81 against 12 ms)
    GEL_LAYERS = 0
    #: whether the contact block holds the Gauss-Newton Hessians of the gel's
    #: bond angles among its spheres (bonds always).  The angles couple second
    #: neighbours, so they make the block denser and its factorisation dearer;
    #: without them (driver scripts, the two settings side by side on the two
    #: cores; from pickled states, 80 steps each) a 30 um G-I box at 300 Pa
    #: took 4,002 evaluations in 43.5 s against 3,547 in 54.4 s from 60 cells
    #: and 4,602 in 74.6 s against 4,366 in 116.2 s from 100 cells; a 30 um
    #: G-II box at 30 kPa from 90 cells 2,004 in 29.8 s against 1,979 in
    #: 34.7 s; and grown from one cell to 12 on the 16 um G-I box at 100 kPa,
    #: seeds 0 and 1, 11,432 / 13,925 evaluations in 51.2 / 53.8 s against
    #: 16,406 / 11,935 in 73.1 / 49.4 s (the paths differ).  More evaluations
    #: in all three pickled cases, each one cheaper
    BLOCK_ANGLES = False
    #: the contacts' part of the contact block: ``"exact"``, the positive
    #: semi-definite part of each contact's exact Hessian
    #: (:meth:`BiofilmCalculator.contact_hessians`), or ``"gauss-newton"``,
    #: ``k J J^T`` alone
    CONTACT_HESSIAN = "exact"
    #: how the two-grid cycle of ``preconditioner="multigrid"`` combines its
    #: smoother ``S`` (the contact block and 3x3 blocks) and its coarse
    #: correction ``C = P (P^T A P)^-1 P^T``: ``"additive"``, ``w S + C``
    #: (:attr:`ADDITIVE_WEIGHT`), one smoothing and one coarse solve per
    #: application and no product with the operator, or ``"multiplicative"``,
    #: the symmetric cycle (smooth, coarse correction of the residual, smooth
    #: again: two smoothings and two operator products)
    TWO_GRID = "additive"
    #: the smoother's weight ``w`` in the additive two-grid preconditioner (it
    #: scales the whole sweep, the inverse of the contact block included;
    #: measured: 0.7 against 0.5 and 1, README "The contacts' exact Hessian")
    ADDITIVE_WEIGHT = 0.7
    #: what the coarse correction knows of the contacts between the cells and
    #: the gel spheres of the contact block: ``"stiffness"``, the Galerkin
    #: coarse operator ``P^T (G + D/dt + K_c) P`` holds each such sphere's
    #: 3x3 block ``K_c`` of its contacts' Hessian (so that a sphere held by a
    #: stiff contact in a soft gel is stiff on the coarse grid too, as it is
    #: in the block), factorised at every solve; ``"exclude"``, the coarse
    #: correction leaves out every gel sphere of the block (its rows and
    #: columns there zero, the coarse operator unchanged: not the Galerkin
    #: operator of the reduced space); ``"none"``,
    #: the gel's operator alone (the coarse correction then moves a sphere
    #: that a contact holds as if the gel alone held it)
    COARSE_CONTACTS = "stiffness"
    #: the gel operator of the two-grid preconditioner is rebuilt once the set
    #: of gel spheres touching the glass has changed by more than this
    #: fraction of it (G-II; the glass's normal stiffness is in the operator)
    GLASS_REBUILD = 0.1
    #: a division due within this fraction of ``timestep`` is at a step's start
    DIVISION_AT_START = 1e-6
    #: a solve is abandoned as too far (and the step halved) when the full
    #: quasi-Newton step of this many L-BFGS iterations in a row would move a
    #: point beyond ``max_displacement`` (:func:`_lbfgs`, ``maxfar``).  1
    #: saved 1-21 % of the evaluations from four states of the stiff G-I
    #: example but took 11-17 % more tries, each factorising its blocks, and
    #: more wall time from three of them (README "Where a stiff gel's time
    #: goes")
    TOO_FAR_ITERATIONS = 3

    def _contact_preconditioner(self, sysd, s, dt):
        """The initial inverse Hessian of the L-BFGS solve near the cells.

        The unknowns of the cells and of the gel spheres in contact with them
        (and those within :attr:`GEL_LAYERS` bonds of these) get the matrix
        ``Z/dt + H``: their friction plus, for each cell-cell and cell-gel
        contact, the positive semi-definite part of its exact Hessian
        (:meth:`BiofilmCalculator.contact_hessians`, with
        :attr:`CONTACT_HESSIAN` = ``"exact"``, the default; ``"gauss-newton"``:
        ``k J J^T`` alone, :meth:`BiofilmCalculator.contact_jacobians`), and
        the Gauss-Newton Hessian of each gel bond (``k_r n n^T``) and, with
        :attr:`BLOCK_ANGLES`, bond angle (``k_zeta grad(zeta) grad(zeta)^T``)
        with a member in the set (terms reaching outside it enter with the
        outside fixed), and the exact 6x6 Hessian block of each cell's
        substrate energy (central differences, negative eigenvalues flipped).
        That matrix is factorised (:func:`~asefilm.gelsolve.spd_lu`) once per
        solve; every other unknown keeps the Jacobi scaling (the identity in
        the scaled variables).  Returns ``precond(d)``, which applies ``s P^-1 s`` in
        the solve's scaled variables ``y = s q``, or None without cells.

        This captures the collective stiffness of cells squeezed against each
        other and into the gel next to them, which the diagonal misses: where
        the solve spent most of its iterations (measured, see the class
        docstring).
        """
        import scipy.sparse as sp
        atoms = self.atoms
        calc = atoms.calc
        cells, dofs, tpos = self._cell_dofs(sysd)
        nc = len(cells)
        if not nc:
            return None
        # any calculator may drive the dynamics; only the BiofilmCalculator
        # knows its contacts (others: the friction block alone)
        # per contact (i, j, H): the exact Hessian's positive part, or k J J^T
        if self.CONTACT_HESSIAN == "exact" and hasattr(calc, "contact_hessians"):
            hess = calc.contact_hessians(atoms)
        else:
            jac = calc.contact_jacobians(atoms) if hasattr(calc, "contact_jacobians") else {}
            hess = {}
            for term, (i, j, k, Ja, Jb) in jac.items():
                J = np.concatenate([Ja, Jb], axis=1)
                hess[term] = (i, j, k[:, None, None] * J[:, :, None] * J[:, None, :])
        gel = getattr(calc, "gel", None)
        near = np.zeros(len(atoms), bool)
        if "cell_gel" in hess:
            near[hess["cell_gel"][1]] = True
            if gel is not None and len(gel.bonds):
                bd = self._moving_network(gel).bonds
                for _ in range(self.GEL_LAYERS):
                    grow = near[bd[:, 0]] | near[bd[:, 1]]
                    near[bd[grow].ravel()] = True
        near &= tpos >= 0  # anchored spheres do not move
        gels = np.flatnonzero(near)
        # local unknowns: 6 per cell (-1: a rotation the solve lacks), 3 per gel sphere
        g = np.concatenate([dofs.ravel(), (3 * tpos[gels, None] + np.arange(3)).ravel()])
        nl = len(g)
        have = g >= 0
        gsel = g[have]
        lsel = np.flatnonzero(have)
        loc = np.full(len(atoms), -1)
        loc[cells] = 6 * np.arange(nc)
        loc[gels] = 6 * nc + 3 * np.arange(len(gels))
        rows, cols, vals = [], [], []
        A = sysd["A"]
        if A is None:
            rows.append(lsel)
            cols.append(lsel)
            vals.append(sysd["diag"][gsel] / dt)
        else:
            sub = A[gsel][:, gsel].tocoo()
            rows.append(lsel[sub.row])
            cols.append(lsel[sub.col])
            vals.append(sub.data / dt)
        missing = np.flatnonzero(~have)  # rotations of zero-length cells: identity
        rows.append(missing)
        cols.append(missing)
        vals.append(np.ones(len(missing)))
        # the contacts (cells with cells, gel and substrate) apart
        crow, ccol, cval = [], [], []
        if "cell_cell" in hess:
            i, j, Hc = hess["cell_cell"]
            blocks_coo([(loc[i], 6), (loc[j], 6)], Hc, crow, ccol, cval)
        if "cell_gel" in hess:
            i, j, Hc = hess["cell_gel"]
            blocks_coo([(loc[i], 6), (np.where(near[j], loc[j], -1), 3)], Hc, crow, ccol, cval)
        terms = getattr(calc, "terms", ())
        if len(gels) and gel is not None:
            gel_gn_terms(self._moving_network(gel), atoms.positions, loc, near, rows, cols, vals,
                         bonds="gel_bonds" in terms,
                         angles=self.BLOCK_ANGLES and "gel_angles" in terms)
        if "cell_substrate" in terms:
            Hs = self._substrate_hessian(cells)
            ra = 6 * np.arange(nc)[:, None] + np.arange(6)
            crow.append(np.repeat(ra, 6, axis=1).ravel())
            ccol.append(np.tile(ra, (1, 6)).ravel())
            cval.append(Hs.ravel())

        def coo(r, c, v):
            if not r:
                return sp.csc_matrix((nl, nl))
            return sp.csc_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                                 shape=(nl, nl))
        H = coo(rows + crow, cols + ccol, vals + cval)  # one conversion, duplicates summed
        lu = spd_lu(H)  # friction + PSD Hessians: SPD
        if self.preconditioner == "multigrid" and gel is not None and "gel_bonds" in terms \
                and len(gel.bonds) and self._gel_operator(sysd).ncoarse:
            Cb = None
            if self.TWO_GRID != "additive":  # the contacts alone, for the cycle's operator
                Cb = coo(crow, ccol, cval)[lsel][:, lsel].tocsr()
            held = None
            if "cell_gel" in hess:  # each gel sphere's own block of its contacts' Hessian
                held = (hess["cell_gel"][1], hess["cell_gel"][2][:, 6:, 6:])
            return self._two_grid(sysd, s, dt, lu, gsel, lsel, Cb, held)
        sl = s[gsel]
        buf = np.zeros(nl)

        def precond(d):
            buf[lsel] = sl * d[gsel]
            z = lu.solve(buf)
            d[gsel] = sl * z[lsel]

        return precond

    def _gel_operator(self, sysd):
        """The :class:`~asefilm.gelsolve.GelOperator` of the moving gel
        (cached per moving set and drag)."""
        from .gelsolve import GelOperator
        from .kernels.substrate import gel_substrate_stiffness
        atoms = self.atoms
        gel = atoms.calc.gel
        anch = atoms.arrays["anchored"][:gel.n_particles]
        drag = self.gel_speedup * self.eta_gel
        gb = atoms.calc.gel_boundary
        terms = atoms.calc.terms
        # G-II: the spheres on the glass (its normal stiffness holds them)
        # (the moving ones: the operator holds no other, so only they count
        # towards GLASS_REBUILD)
        glass = np.zeros(0, np.int64)
        if "gel_substrate" in terms:
            glass = np.flatnonzero((atoms.positions[:gel.n_particles, 2]
                                    < atoms.arrays["radius"][:gel.n_particles])
                                   & ~anch & (sysd["tpos"][:gel.n_particles] >= 0))
        c = getattr(self, "_gelop", None)
        # a few spheres leaving the glass (or touching it) leave the operator
        # a good preconditioner; rebuild once the set has changed by a tenth
        moved = c is not None and len(np.setxor1d(c[5], glass, assume_unique=True)) > max(
            1, self.GLASS_REBUILD * len(c[5]))
        if (c is None or c[0] is not gel or c[1] != drag or c[4] is not gb
                or not np.array_equal(c[2], anch) or moved):
            spheres = np.flatnonzero(~anch & (sysd["tpos"][:gel.n_particles] >= 0))
            p = atoms.calc.params
            r = atoms.arrays["radius"][glass]
            # the contact's stiffness only: the adhesion onset's negative
            # curvature (within adhesion_width of lift-off) is left out, so
            # that the operator stays positive definite as a preconditioner
            kz = gel_substrate_stiffness(r - atoms.positions[glass, 2], r, p.E1)
            # bonds only: the angles add 14 % to the modulus but triple the
            # operator's entries (second neighbours); measured on a 16 um G-I
            # box (100 kPa, to 3 cells) 2,666 evaluations without them against
            # 2,691 with, and 31 against 45 s
            op = GelOperator(self._moving_network(gel), atoms.positions, spheres, drag,
                             bonds="gel_bonds" in terms, angles=False,
                             springs=None if gb is None else (gb.index, gb.k),
                             normal=(glass, kz) if len(glass) else None)
            c = self._gelop = (gel, drag, anch.copy(), op, gb, glass)
        return c[3]

    def _two_grid(self, sysd, s, dt, lu, gsel, lsel, Cb, held=None):
        """The two-grid preconditioner over the solve's unknowns (see
        :mod:`asefilm.gelsolve`; :attr:`TWO_GRID`, :attr:`COARSE_CONTACTS`),
        in the scaled variables: ``d -> s M s d``.  ``held``: ``(j, K)``, the
        gel spheres ``j`` of the cell-gel contacts and the 3x3 blocks ``K``
        of those contacts' Hessians on them."""
        if self.TWO_GRID not in ("additive", "multiplicative"):
            raise ValueError(f"ImplicitDynamics.TWO_GRID must be 'additive' or "
                             f"'multiplicative', got {self.TWO_GRID!r}")
        if self.COARSE_CONTACTS not in ("stiffness", "exclude", "none"):
            raise ValueError(f"ImplicitDynamics.COARSE_CONTACTS must be 'stiffness', "
                             f"'exclude' or 'none', got {self.COARSE_CONTACTS!r}")
        op = self._gel_operator(sysd)
        tpos = sysd["tpos"]
        gd = (3 * tpos[op.spheres, None] + np.arange(3)).ravel()
        G = op.G
        A = sysd["A"]
        zdiag = sysd["diag"] / dt
        buf = np.zeros(lu.shape[0])
        coarse, binv = op.at_step(dt)
        if self.COARSE_CONTACTS == "stiffness" and held is not None and len(held[0]):
            coarse = op.coarse_with(dt, *held)
        P, PT = op.P, op.PT
        if self.COARSE_CONTACTS == "exclude":
            keep = (~np.isin(gd, gsel)).astype(float)
            P0, PT0 = P, PT
            P = _Masked(P0, keep, left=True)
            PT = _Masked(PT0, keep, left=False)
        jac = 1.0 / (s * s)  # unknowns outside the gel and the block: Jacobi

        def apply_A(z):
            out = zdiag * z if A is None else (A @ z) / dt
            out[gd] += G @ z[gd]
            out[gsel] += Cb @ z[gsel]
            return out

        def smooth(r):
            z = jac * r
            z[gd] = np.einsum("nij,nj->ni", binv, r[gd].reshape(-1, 3)).ravel()
            buf[lsel] = r[gsel]
            z[gsel] = lu.solve(buf)[lsel]
            return z

        if op.omega is None and self.TWO_GRID != "additive":
            # damping 0.9/lambda_max(S^-1 A), by power iteration
            v = np.random.default_rng(0).standard_normal(len(s))
            lam = 1.0
            for _ in range(12):
                w = smooth(apply_A(v))
                lam = np.linalg.norm(w) / np.linalg.norm(v)
                v = w / np.linalg.norm(w)
            op.omega = 0.9 / lam
        om = op.omega

        if self.TWO_GRID == "additive":
            w = self.ADDITIVE_WEIGHT

            def precond(d):
                r = s * d
                z = w * smooth(r)
                z[gd] += P @ coarse.solve(PT @ r[gd])
                d[:] = s * z

            return precond

        def precond(d):
            r = s * d
            z = om * smooth(r)
            rr = r - apply_A(z)
            z[gd] += P @ coarse.solve(PT @ rr[gd])
            rr = r - apply_A(z)
            z += om * smooth(rr)
            d[:] = s * z

        return precond

    def preconditioned_spectrum(self, dt, iterations=60, seed=0):
        """Extreme eigenvalues ``(lambda_min, lambda_max)`` of the
        preconditioned Hessian ``M H`` of a step of ``dt`` from the present
        state (which is left as it was): Ritz values of ``iterations``
        preconditioned conjugate-gradient iterations on ``H x = b`` (``b``
        random from ``seed``), ``H`` applied by central differences of the
        step's gradient (two evaluations per iteration).

        A diagnostic of the solve: ``lambda_max/lambda_min`` sets its
        iterations, ``lambda_max >> 1`` means quasi-Newton steps too long
        along some mode (a line search of several evaluations per
        iteration), ``lambda_min < 0`` a step's objective that is not convex
        (``M`` is positive definite).  NaNs without unknowns.
        """
        saved = self._save()
        try:
            if self.growth is not None:
                self.growth(self.atoms, self.time, dt)
            xf, xm = self._noise()
            x0 = self.atoms.positions.copy()
            u0 = self.atoms.arrays["director"].copy()
            E0 = self._energy()
            sysd = self._system(dt, xf, xm)
            s = np.sqrt(sysd["diag"] / dt + self._stiffness_diagonal(sysd))
            precond = None
            if self.preconditioner in ("contacts", "multigrid"):
                precond = self._contact_preconditioner(sysd, s, dt)

            def grad(y):
                return self._objective(y / s, sysd, x0, u0, E0)[1] / s

            h = 1e-7

            def Hv(v):
                nv = math.sqrt(_dot(v, v))
                return (grad((h / nv) * v) - grad(-(h / nv) * v)) * (nv / (2 * h))

            def prec(r):
                z = r.copy()
                if precond is not None:
                    precond(z)
                return z

            if not len(s):
                return math.nan, math.nan
            r = np.random.default_rng(seed).standard_normal(len(s))
            z = prec(r)
            p = z.copy()
            rz = _dot(r, z)
            al, be = [], []
            for _ in range(int(iterations)):
                if rz == 0.0:  # the Krylov space is exhausted
                    break
                Ap = Hv(p)
                pAp = _dot(p, Ap)
                if abs(pAp) < 1e-300:
                    break
                a = rz / pAp
                r -= a * Ap
                z = prec(r)
                rz1 = _dot(r, z)
                al.append(a)
                be.append(rz1 / rz)
                rz = rz1
                p = z + be[-1] * p
            nk = len(al)
            if not nk:
                return math.nan, math.nan
            # the Lanczos tridiagonal matrix of the CG coefficients
            T = np.zeros((nk, nk))
            for k in range(nk):
                T[k, k] = 1.0 / al[k] + (be[k - 1] / al[k - 1] if k else 0.0)
                if k + 1 < nk:
                    T[k, k + 1] = T[k + 1, k] = math.sqrt(max(be[k], 0.0)) / al[k]
            w = np.linalg.eigvalsh(T)
            return float(w[0]), float(w[-1])
        finally:
            self._restore(saved)

    def _moving_network(self, gel):
        """The gel's bonds and angles with a member free to move (the far field
        that an ActiveRegion freezes or replaces by springs is left out)."""
        anch = self.atoms.arrays["anchored"][:gel.n_particles]
        return self.atoms.calc.network_parts(anch)["active"]

    def _substrate_hessian(self, cells, eps=1e-6):
        """Exact 6x6 Hessian blocks (N, 6, 6) of each cell's substrate energy
        with respect to ``(x, theta)``, by central differences of its forces
        and torques (one-body: every cell is displaced at once), symmetrised,
        negative eigenvalues flipped."""
        from .kernels.substrate import cell_substrate_forces
        atoms = self.atoms
        p = self.params
        x = np.ascontiguousarray(atoms.positions[cells])
        u = np.ascontiguousarray(atoms.arrays["director"][cells])
        h = 0.5 * atoms.arrays["length"][cells]
        r = np.ascontiguousarray(atoms.arrays["radius"][cells])
        nc = len(cells)
        H = np.zeros((nc, 6, 6))
        for b in range(6):
            col = []
            for sgn in (1.0, -1.0):
                xb, ub = x, u
                if b < 3:
                    xb = x.copy()
                    xb[:, b] += sgn * eps
                else:
                    th = np.zeros((nc, 3))
                    th[:, b - 3] = sgn * eps
                    ub = _rotate(u, th)
                _, f, t, _, _ = cell_substrate_forces(nc, xb, ub, h, r, p.E0, p.Sigma0,
                                                      p.adhesion_width, p.Ec, p.Rc, False)
                col.append(np.concatenate([f, t], axis=1))
            H[:, :, b] = -(col[0] - col[1]) / (2 * eps)
        H = 0.5 * (H + H.transpose(0, 2, 1))
        w, V = np.linalg.eigh(H)
        return np.einsum("nij,nj,nkj->nik", V, np.abs(w), V)

    def _solve(self, dt, xf, xm, x0, u0, E0):
        """Minimise Phi; returns (dq, residual, converged, system)."""
        sysd = self._system(dt, xf, xm)
        s = np.sqrt(sysd["diag"] / dt + self._stiffness_diagonal(sysd))

        def fun(y):
            q = y / s
            phi, g, res = self._objective(q, sysd, x0, u0, E0)
            return phi, (None if g is None else g / s), res

        # at the start of the step, as the scaling s
        precond = None
        if self.preconditioner in ("contacts", "multigrid"):
            precond = self._contact_preconditioner(sysd, s, dt)
        # round-off of the energy sum, a few ulps per agent
        fnoise = 1e-15 * len(self.atoms) * max(abs(E0), 1e-300)
        y0 = np.zeros(len(s))
        # Phi at the start: the calculator's results of the state the step
        # began from (no new evaluation), so that a rejected predictor costs
        # no second one
        start = fun(y0)
        if self.predictor:
            # the previous step's velocities extrapolated over this step
            v = self.atoms.get_velocities()
            w = self.atoms.arrays["angular_velocity"]
            u = self.atoms.arrays["director"][sysd["irot"]]
            wr = w[sysd["irot"]]
            wr = wr - np.einsum("ij,ij->i", wr, u)[:, None] * u
            q1 = dt * np.concatenate([v[sysd["imov"]].ravel(), wr.ravel()])
            if np.all(np.isfinite(q1)) and np.any(q1):
                y1 = q1 * s
                out = fun(y1)
                if out[0] < 0.0:  # Phi(0) = 0; inf when too far
                    y0, start = y1, out
        try:
            y, res, nit, stalled = _lbfgs(fun, y0, self.ftol, self.maxiter, m=self.memory,
                                          fnoise=fnoise, start=start, precond=precond,
                                          maxfar=self.TOO_FAR_ITERATIONS)
        except _TooFar as exc:  # the trial point in the step's unknowns, for a message
            exc.q = exc.args[0] / s if exc.args else None
            exc.sysd = sysd
            raise
        self.niterations += nit
        if stalled and res > self.ftol:
            self.nnonsmooth += 1
        return y / s, res, res <= self.ftol or stalled, sysd

    #: the step after a short one aims at moving no point more than this
    #: fraction of ``max_displacement`` (:meth:`_grow_factor`; None: no aim)
    GROW_TARGET = 0.6
    #: the largest growth of the step after one taken at the first try that
    #: moved no point more than ``max_displacement/8`` (:meth:`_grow_factor`;
    #: 16 was not told apart from 4, within the spread of the paths, on the
    #: stiff G-I example's 20-cell state,
    #: README "Where a stiff gel's time goes")
    GROW_MAX = 4.0

    def _grow_factor(self, halved, dmax):
        """The next step over this one: 2, or 4 when this one was taken at
        the first try and moved no point more than ``max_displacement/8``,
        but at most ``GROW_TARGET max_displacement/dmax`` and at least 1: the
        step that would move the fastest point ``GROW_TARGET
        max_displacement`` at this step's speeds, instead of a try that moves
        it too far and is halved."""
        md = self.max_displacement
        g = self.GROW_MAX if not halved and dmax <= 0.125 * md else 2.0
        if self.GROW_TARGET is None or not dmax > 0:
            return g
        return float(min(g, max(1.0, self.GROW_TARGET * md / dmax)))

    def _time_to_division(self, after=-1.0):
        """Growth time until the next division later than ``after`` (inf:
        none, or a growth callable without a method
        ``time_to_division(atoms, after)``, as
        :meth:`~asefilm.growth.Growth.time_to_division`)."""
        ttd = getattr(self.growth, "time_to_division", None)
        return math.inf if ttd is None else float(ttd(self.atoms, after))

    def _save(self):
        """What growth changes: the agents' arrays, info and the generator state."""
        atoms = self.atoms
        return ({k: v.copy() for k, v in atoms.arrays.items()}, dict(atoms.info),
                self.rng.bit_generator.state,
                None if self.growth is None else self.growth.get_state())

    def _restore(self, saved):
        arrays, info, state, gstate = saved
        atoms = self.atoms
        atoms.arrays.clear()
        atoms.arrays.update({k: v.copy() for k, v in arrays.items()})
        atoms.info.clear()
        atoms.info.update(info)
        self.rng.bit_generator.state = state
        if gstate is not None:
            self.growth.set_state(gstate)

    def _explicit_step(self):
        """One step of the adaptive explicit scheme; back to implicit steps
        once a step of ``2 explicit_below`` would move no point more than
        ``max_displacement/2``."""
        md = self.max_displacement
        cg = self.gel_speedup
        self.adaptive = True
        self.max_displacement = 0.5 * self.params.shell  # the explicit default
        self.gel_speedup = self._gel_explicit
        try:
            OverdampedDynamics.step(self)
        finally:
            self.adaptive = False
            self.max_displacement = md
            self.gel_speedup = cg
        self.nevaluations += 1
        self.nexplicit += 1
        atoms = self.atoms
        v = atoms.get_velocities()
        w = atoms.arrays["angular_velocity"]
        speed = step_displacements(len(v), v, w, atoms.arrays["length"], 1.0)
        trial = 2.0 * self.explicit_below
        if not len(speed) or speed.max() * trial <= 0.5 * md:
            self._explicit = False
            self._dt_next = trial

    def step(self):
        if self._explicit:
            return self._explicit_step()
        atoms = self.atoms
        # after a shortened step, grow back by a factor 2 (or 4) per step
        planned = self.dt if self._dt_next is None else min(self.dt, self._dt_next)
        dt = planned
        division = False
        near = max(self.DIVISION_AT_START * self.dt, 2.0 * self.min_timestep)
        td = self._time_to_division()
        if td <= near:
            # a division at the start of this step: from the step that the
            # last one took, twice as long (its halving ladder is not repeated)
            division = True
            if self._dt_division is not None:
                dt = planned = min(dt, 2.0 * self._dt_division)
            td = self._time_to_division(after=near)
        if td < dt:
            # end the step just short of a division: the division's own step
            # starts short (above), the state before it takes the long step
            dt = td * (1.0 - 1e-9)
        dt = self._clip_to_stop(dt)
        cut = dt < planned  # shortened to meet a division or the stop time
        halved = False
        saved = self._save()
        while True:
            # growth and division over the step come first, so that the solve
            # relaxes the configuration of t + dt (lengths of t + dt: backward
            # Euler in the growth too); a retried step starts again from t
            ndiv = 0
            if halved:  # a failed solve leaves its last iterate: start again from t
                self._restore(saved)
            if self.growth is not None:
                ndiv = self.growth(atoms, self.time, dt)
            xf, xm = self._noise()
            x0 = atoms.positions.copy()
            u0 = atoms.arrays["director"].copy()
            E0 = self._energy()
            try:
                q, res, ok, sysd = self._solve(dt, xf, xm, x0, u0, E0)
            except _TooFar as exc:  # an iterate left the displacement bound: halve at once
                ok, res, dmax = True, float("nan"), float("inf")
                q, sysd = exc.q, exc.sysd
            else:
                nt = sysd["nt"]
                qt = q[:nt].reshape(-1, 3)
                qr = q[nt:].reshape(-1, 3)
                dmax = self._largest_move(qt, qr, sysd)
                if ok and dmax <= self.max_displacement:
                    break
            if 0.5 * dt < self.explicit_below:  # a fast rearrangement: explicit steps
                self._restore(saved)
                self._explicit = True
                return self._explicit_step()
            if 0.5 * dt < self.min_timestep:
                who = self._worst_agents(q, sysd, x0, u0, E0, residual=not ok)
                self._restore(saved)
                why = (f"the largest residual is {res:.3g} pN > ftol = {self.ftol:.3g} pN "
                       f"after {self.maxiter} iterations" if not ok else
                       f"a point moves {'farther than' if math.isinf(dmax) else f'{dmax:.3g} um >'}"
                       f" max_displacement = {self.max_displacement:.3g} um")
                why += f" ({who})" if who else ""
                raise ImplicitSolveError(
                    f"step {self.nsteps} (t = {self.time:.6g} s): the implicit solve failed at "
                    f"dt = {dt:.3g} s, the smallest step allowed (min_timestep = "
                    f"{self.min_timestep:.3g} s): {why}. Raise maxiter or ftol, or lower "
                    "min_timestep.")
            dt *= 0.5
            halved = True
        x = x0.copy()
        x[sysd["imov"]] += qt
        u = u0.copy()
        u[sysd["irot"]] = _rotate(u0[sysd["irot"]], qr)
        self._set_state(x, u)
        v = np.zeros_like(x)
        w = np.zeros_like(x)
        v[sysd["imov"]] = qt / dt
        w[sysd["irot"]] = qr / dt
        self.last_residual = res
        if halved or not cut:
            if division:
                self._dt_division = dt
            grow = self._grow_factor(halved, dmax)
            self._dt_next = grow * dt if dt < self.dt and grow * dt < self.dt else None
        else:  # shortened only to meet a division or the stop time: the plan stands
            self._dt_next = planned if planned < self.dt else None
        self.ndivisions += ndiv
        self._finish_step(v, w, dt, grow=False)
