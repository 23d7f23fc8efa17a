"""OverdampedDynamics: the integrator of the rod-cell model."""
from __future__ import annotations

import math

import numpy as np
from ase.md.md import MolecularDynamics

from .agents import CELL, validate_agents
from .calculator import BiofilmCalculator
from .growth import Growth
from .kernels.integrate import advance, euler_velocities, step_displacements

__all__ = ["OverdampedDynamics", "SimulationUnstable"]


class SimulationUnstable(RuntimeError):
    """The integration went unstable; the message says where and why."""


class OverdampedDynamics(MolecularDynamics):
    r"""Overdamped rigid-rod dynamics with growth and division (explicit Euler-Maruyama).

    Equations of motion (paper eq. (13)-(14), inertia neglected)::

        c eta0 dx_i/dt            = F_i + xi_F
        c eta0 L_i^3/12 omega_i   = (M_i + xi_M)_perp,   dn_i/dt = omega_i x n_i

    with ``F_i, M_i`` from the calculator, ``(.)_perp`` the part normal to
    the director (the spin about the rod axis is irrelevant), and random
    force and moment ``xi`` with independent normal components of standard
    deviation ``noise_force E0 R^2`` and ``noise_torque E0 R^3`` drawn each
    step (the paper's symmetry-breaking noise, not a thermal bath).  Time
    ``t`` is growth time (s): cells double in the paper's 45 min whatever
    ``c``.  ``c = growth_speedup >= 1`` multiplies every drag, i.e. growth is
    ``c`` times faster relative to mechanical relaxation than in the paper;
    ``c = 1`` is the paper's model.  The explicit step is first order in
    ``dt`` and stable for ``dt lambda_max < 2``, with ``lambda_max`` the
    largest eigenvalue of the mobility-weighted Hessian.  With
    ``adaptive=True`` (default) each step is
    ``dt = min(timestep, safety / max_i lambda_i)`` with the Gershgorin bound
    ``lambda_i = 2 k_i (1 + 3/L_i) / (c eta0)`` (``k_i`` the summed contact
    stiffness of agent i from the calculator's ``stiffness``; the ``3/L``
    term is rotation, ``(L/2)^2 / (eta0 L^3/12)``), so that the step follows the
    stiffest contact and a gradient flow decreases its energy monotonically;
    with ``adaptive=False`` the step is ``timestep`` and stability is the
    user's responsibility.  Directors are advanced by an exact rotation (Rodrigues) and
    stay unit.  Growth and division (:class:`asefilm.growth.Growth`) are a
    callback of every step.

    Parameters
    ----------
    atoms : ase.Atoms
        Agents from :func:`asefilm.make_cells`, with a :class:`BiofilmCalculator`.
    timestep : float, s
        Step in growth time.
    seed : int or numpy.random.Generator
        Source of every random number (noise and daughters' growth rates).
    growth : bool or Growth
        True: grow and divide; False or None: no growth; or a configured
        :class:`Growth` (to block elongation or division).
    growth_speedup : float
        ``c >= 1`` above.
    noise : bool
        Add the random force and moment.
    adaptive : bool
        Limit each step by the stability bound above.
    safety : float
        ``dt max(lambda_i) <= safety`` when adaptive (0 < safety <= 2).
    min_timestep : float, s
        An adaptive step below this stops the run with
        :class:`SimulationUnstable` (default ``1e-6 timestep``).
    max_displacement : float, um
        A step that would move an agent farther than this stops the run
        with :class:`SimulationUnstable` (default ``(R - Rc)/2``, half the shell).

    Observers are attached the ASE way, ``dyn.attach(fn, interval=n)``; with
    a ``with`` block files attached by ``closelater`` are closed.

    Examples
    --------
    >>> from asefilm import scenes, OverdampedDynamics
    >>> atoms = scenes.free_growth(seed=1)
    >>> dyn = OverdampedDynamics(atoms, timestep=1.0, seed=1, growth_speedup=100)
    >>> dyn.run(10)
    True
    >>> round(dyn.get_time(), 6)
    10.0
    """

    def __init__(self, atoms, timestep, *, seed=0, growth=True, growth_speedup=1.0,
                 noise=True, adaptive=True, safety=1.0, min_timestep=None,
                 max_displacement=None, trajectory=None):
        timestep = float(timestep)
        if not (math.isfinite(timestep) and timestep > 0):
            raise ValueError(f"timestep must be a positive finite time in s, got {timestep!r}")
        calc = atoms.calc
        if not isinstance(calc, BiofilmCalculator):
            raise TypeError("atoms.calc must be an asefilm.BiofilmCalculator, got "
                            f"{type(calc).__name__}")
        validate_agents(atoms)
        species = atoms.arrays["species"]
        if np.any(species != CELL):
            raise ValueError("OverdampedDynamics moves rod cells only; atoms holds "
                             f"{int(np.sum(species != CELL))} non-cell agents")
        c = float(growth_speedup)
        if not (math.isfinite(c) and c >= 1.0):
            raise ValueError(f"growth_speedup must be a finite number >= 1, got {growth_speedup!r}")
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.params = calc.params
        if growth is True:
            growth = Growth(self.params, self.rng)
        elif growth is False:
            growth = None
        elif growth is not None and not isinstance(growth, Growth):
            raise TypeError(f"growth must be bool, None or Growth, got {type(growth).__name__}")
        self.growth = growth
        self.growth_speedup = c
        self.noise = bool(noise)
        self.adaptive = bool(adaptive)
        safety = float(safety)
        if not (0 < safety <= 2):
            raise ValueError(f"safety must be in (0, 2], got {safety!r}")
        self.safety = safety
        self.min_timestep = 1e-6 * timestep if min_timestep is None else float(min_timestep)
        if not (0 < self.min_timestep <= timestep):
            raise ValueError(f"min_timestep must be in (0, timestep = {timestep}] s, "
                             f"got {min_timestep!r}")
        #: the last step actually taken (s)
        self.last_dt = timestep
        self._t_stop = None
        p = self.params
        self.max_displacement = 0.5 * p.shell if max_displacement is None else float(max_displacement)
        if not (self.max_displacement > 0):
            raise ValueError(f"max_displacement must be > 0 um, got {max_displacement!r}")
        super().__init__(atoms, timestep, trajectory=trajectory)
        #: growth time (s)
        self.time = float(atoms.info.get("time", 0.0))
        self.ndivisions = 0

    def todict(self):
        return {"type": "overdamped-dynamics", "timestep": self.dt,
                "growth_speedup": self.growth_speedup, "noise": self.noise,
                "adaptive": self.adaptive, "safety": self.safety,
                "min_timestep": self.min_timestep}

    def get_time(self):
        """Growth time (s)."""
        return self.time

    # ------------------------------------------------------------------
    def velocities(self, forces, torques):
        """Velocities (um/s) and angular velocities (1/s) from forces and torques."""
        atoms = self.atoms
        zeta = np.full(len(atoms), self.params.eta0)
        return euler_velocities(len(atoms), atoms.arrays["director"], atoms.arrays["length"],
                                np.ascontiguousarray(forces), np.ascontiguousarray(torques),
                                zeta, self.growth_speedup)

    def step(self):
        atoms = self.atoms
        calc = atoms.calc
        p = self.params
        F = calc.get_property("forces", atoms)
        M = calc.get_property("torques", atoms)
        N = len(atoms)
        dt = self.stable_timestep() if self.adaptive else self.dt
        if self._t_stop is not None:
            dt = min(dt, self._t_stop - self.time)
        if self.noise:
            F += self.rng.normal(0.0, p.force_noise_amplitude, (N, 3))
            M += self.rng.normal(0.0, p.torque_noise_amplitude, (N, 3))
        v, w = self.velocities(F, M)
        self._check(F, M, v, w, dt)
        x = atoms.positions.copy()
        n = atoms.arrays["director"].copy()
        advance(len(x), x, n, v, w, dt)
        atoms.positions = x
        atoms.arrays["director"] = n
        atoms.set_velocities(v)
        atoms.arrays["angular_velocity"] = w
        if self.growth is not None:
            self.ndivisions += self.growth(atoms, self.time, dt)
        self.time += dt
        self.last_dt = dt
        atoms.info["time"] = self.time

    def stable_timestep(self):
        """The adaptive step (s): ``min(timestep, safety / max lambda_i)``."""
        atoms = self.atoms
        K = atoms.calc.get_property("stiffness", atoms)
        L = atoms.arrays["length"]
        if not len(K):
            return self.dt
        rot = np.where(L > 1e-6, 3.0 / np.maximum(L, 1e-6), 0.0)
        lam = (2.0 * K * (1.0 + rot)).max() / (self.growth_speedup * self.params.eta0)
        dt = self.dt if lam <= 0 else min(self.dt, self.safety / lam)
        if dt < self.min_timestep:
            i = int(np.argmax(K * (1.0 + rot)))
            raise SimulationUnstable(
                f"step {self.nsteps} (t = {self.time:.6g} s): the stable step {dt:.3g} s fell "
                f"below min_timestep = {self.min_timestep:.3g} s; agent {i} (cell id "
                f"{int(atoms.arrays['cell_id'][i])}) has contact stiffness {K[i]:.3g} pN/um "
                f"(overlaps deep in the hard core).")
        return dt

    def _check(self, F, M, v, w, dt):
        L = self.atoms.arrays["length"]
        disp = step_displacements(len(v), v, w, L, dt)
        dmax = disp.max() if disp.size else 0.0
        if not dmax <= self.max_displacement:
            bad = ~np.isfinite(disp)
            i = int(np.argmax(bad)) if bad.any() else int(np.argmax(disp))
            ids = self.atoms.arrays["cell_id"]
            order = np.argsort(-np.nan_to_num(disp, nan=np.inf))[:5]
            cause = ("non-finite force or torque" if bad.any() else
                     f"a move of {disp[i]:.3g} um in one step, above max_displacement "
                     f"= {self.max_displacement:.3g} um")
            raise SimulationUnstable(
                f"step {self.nsteps} (t = {self.time:.6g} s, dt = {dt:.3g} s): agent {i} "
                f"(cell id {int(ids[i])}) has {cause}; |F| = {np.linalg.norm(F[i]):.3g} pN, "
                f"|M| = {np.linalg.norm(M[i]):.3g} pN um. Agents most affected: "
                f"{order.tolist()}. The step is too large for the contact stiffness "
                f"(explicit limit dt < 2 c eta0/k): reduce timestep or raise growth_speedup.")

    # ------------------------------------------------------------------
    def irun(self, steps=1):
        """Run ``steps`` steps as a generator (yields False until done, then True)."""
        self.max_steps = self.nsteps + int(steps)
        if self.nsteps == 0:
            self.call_observers()
        while self.nsteps < self.max_steps:
            self.step()
            self.nsteps += 1
            self.call_observers()
            yield False
        yield True

    def run(self, steps=1):
        """Run ``steps`` steps; returns True (ASE convention)."""
        for _ in self.irun(steps):
            pass
        return True

    def run_until(self, *, n_cells=None, time=None, max_steps=None, callback=None):
        """Step until there are ``n_cells`` agents, growth time ``time`` (s) or
        ``max_steps`` steps, whichever comes first.  ``callback(dyn)`` is
        called after every step (a progress bar).  Returns the reason:
        ``"cells"``, ``"time"`` or ``"steps"``."""
        if n_cells is None and time is None and max_steps is None:
            raise ValueError("run_until needs n_cells, time or max_steps")
        if n_cells is not None and int(n_cells) < 1:
            raise ValueError(f"n_cells must be >= 1, got {n_cells!r}")
        start = self.nsteps
        if self.nsteps == 0:
            self.call_observers()
        self._t_stop = time  # the last step lands on the requested time
        try:
            return self._run_until(n_cells, time, max_steps, callback, start)
        finally:
            self._t_stop = None

    def _run_until(self, n_cells, time, max_steps, callback, start):
        while True:
            if n_cells is not None and len(self.atoms) >= n_cells:
                return "cells"
            if time is not None and self.time >= time - 1e-9 * self.dt:
                return "time"

            if max_steps is not None and self.nsteps - start >= max_steps:
                return "steps"
            self.step()
            self.nsteps += 1
            self.call_observers()
            if callback is not None:
                callback(self)

    # ------------------------------------------------------------------
    def get_virials(self):
        """Per-agent virial (N, 3, 3), pN um: interaction part of the calculator
        plus the viscous part of eq. (19).

        The translational ambient drag is uniform along the rod and adds
        nothing; the rotational drag adds ``-zeta_r n (x) (omega x n)``, which
        with the overdamped balance ``zeta_r omega = M_perp`` (no noise) is
        ``-n (x) (M_perp x n)`` and cancels the antisymmetric (torque) part
        of the interaction virial, so the total is symmetric."""
        atoms = self.atoms
        W = atoms.calc.get_property("virials", atoms).copy()
        M = atoms.calc.get_property("torques", atoms)
        n = atoms.arrays["director"]
        mperp = M - np.einsum("ij,ij->i", M, n)[:, None] * n
        W -= n[:, :, None] * np.cross(mperp, n)[:, None, :]
        return W

    def get_stresses(self):
        """Per-agent total stress tensors (N, 3, 3), Pa, positive in tension."""
        V = BiofilmCalculator.agent_volumes(self.atoms)
        return self.get_virials() / V[:, None, None]
