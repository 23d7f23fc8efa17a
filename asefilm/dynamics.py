"""OverdampedDynamics: the integrator of the biofilm model."""
from __future__ import annotations

import math

import numpy as np
from ase.md.md import MolecularDynamics

from .agents import CELL, GEL, validate_agents
from .calculator import BiofilmCalculator
from .growth import Growth
from .kernels.integrate import advance, euler_velocities, step_displacements

__all__ = ["OverdampedDynamics", "SimulationUnstable"]


class SimulationUnstable(RuntimeError):
    """The integration went unstable; the message says where and why."""


class OverdampedDynamics(MolecularDynamics):
    r"""Overdamped dynamics of rods and gel spheres with growth and division
    (explicit Euler-Maruyama, adaptive step).

    Equations of motion (paper eq. (13)-(16), inertia neglected)::

        [c Z_amb + Z_sub,i] (u_i, omega_i) = (F_i + xi_F, (M_i + xi_M)_perp)   rod cells
        c_gel eta_gel u_j = F_j                                                gel spheres

    with ``Z_amb = diag(eta0 I, eta0 L^3/12 I)`` (eq. 13-14), ``Z_sub`` the
    6x6 substrate friction matrix of eq. (15)-(16) for cells touching the
    substrate (when the calculator has the ``cell_substrate`` term), ``F, M``
    from the calculator, ``(.)_perp`` the part normal to the director (the
    spin about the rod axis is irrelevant), and random force and moment
    ``xi`` with independent normal components of standard deviation
    ``noise_force E0 R^2`` and ``noise_torque E0 R^3`` drawn each step (the
    paper's symmetry-breaking noise, not a thermal bath).  Anchored gel
    spheres do not move.  Directors are advanced by an exact rotation
    (Rodrigues) and stay unit.  Growth and division
    (:class:`asefilm.growth.Growth`) and any ``dyn.callbacks`` act after the
    mechanical update of every step.

    Time ``t`` is growth time (s): cells double in the paper's 45 min
    whatever ``c``.  ``c = growth_speedup >= 1`` multiplies the ambient drag
    of the cells (eq. 13-14), i.e. their viscous relaxation is ``c`` times
    slower relative to growth than in the paper; ``c = 1`` is the paper's
    model.  Its cost is a viscous force ``c`` times the paper's: the
    configuration lags the quasi-static one by ``c eta0 / (k T_growth)`` (about
    1e-3 at ``c = 1000``), but stresses set by the ambient drag alone (free
    growth) scale with ``c``.  The substrate friction of eq. (15)-(16) is a
    physical dissipation that competes with elasticity and adhesion at the
    growth rate and is never scaled.  The gel's own relaxation
    (``eta_gel/k_r`` ~ 1e-7 s) is far faster than anything that matters
    here, so its drag gets its own factor ``c_gel`` (``gel_speedup``; "auto"
    makes the gel's explicit stability limit equal to that of a newborn cell
    in a contact of overlap 0.1 um, so that the gel does not limit the step of
    a growing biofilm and relaxes within about one cell step).

    The explicit step is first order in ``dt`` and stable for
    ``dt lambda_max < 2``, ``lambda_max`` the largest eigenvalue of the
    mobility-weighted Hessian.  With ``adaptive=True`` (default) each step is
    ``dt = min(timestep, safety / max_i lambda_i, max_displacement / (2 max_i s_i))``
    with the Gershgorin bound ``lambda_i = 2 k_i (1 + 3/L_i) / (c eta0)`` for
    cells and ``2 k_j/(c_gel eta_gel)`` for gel (``k`` the calculator's
    ``stiffness``; ``3/L`` is rotation, ``(L/2)^2 / (eta0 L^3/12)``), and
    ``s_i`` the speed of the fastest point of agent i: the step follows the
    stiffest contact and no point moves more than half ``max_displacement``.
    With ``adaptive=False`` the step is ``timestep`` and a step that would
    move a point farther than ``max_displacement`` stops the run.

    Parameters
    ----------
    atoms : ase.Atoms
        Agents with a :class:`BiofilmCalculator`.
    timestep : float, s
        Largest step in growth time.
    seed : int or numpy.random.Generator
        Source of every random number (noise and daughters' growth rates).
    growth : bool or Growth
        True: grow and divide; False or None: no growth; or a configured
        :class:`Growth` (to block elongation or division).
    growth_speedup : float
        ``c >= 1`` above.
    gel_speedup : float or "auto"
        ``c_gel >= 1`` above.
    noise : bool
        Add the random force and moment.
    adaptive : bool
        Limit each step as above.
    safety : float
        ``dt max(lambda_i) <= safety`` when adaptive (0 < safety <= 2).
    min_timestep : float, s
        An adaptive step below this stops the run with
        :class:`SimulationUnstable` (default ``1e-6 timestep``).
    max_displacement : float, um
        Default ``(R - Rc)/2``, half the shell.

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
                 gel_speedup="auto", noise=True, adaptive=True, safety=1.0, min_timestep=None,
                 max_displacement=None, trajectory=None):
        timestep = float(timestep)
        if not (math.isfinite(timestep) and timestep > 0):
            raise ValueError(f"timestep must be a positive finite time in s, got {timestep!r}")
        calc = atoms.calc
        if not isinstance(calc, BiofilmCalculator):
            raise TypeError("atoms.calc must be an asefilm.BiofilmCalculator, got "
                            f"{type(calc).__name__}")
        validate_agents(atoms)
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
        p = self.params
        self.max_displacement = 0.5 * p.shell if max_displacement is None else float(max_displacement)
        if not (self.max_displacement > 0):
            raise ValueError(f"max_displacement must be > 0 um, got {max_displacement!r}")
        species = atoms.arrays["species"]
        ngel = int(np.sum(species == GEL))
        if ngel and calc.gel is None:
            raise ValueError(f"atoms holds {ngel} gel spheres but the calculator has no gel "
                             "network (BiofilmCalculator(gel=...))")
        self.eta_gel = calc.gel.params.eta_gel if calc.gel is not None else 0.0
        if gel_speedup == "auto":
            kmax = float(calc._gel_k.max()) if calc.gel is not None and len(calc._gel_k) else 0.0
            if kmax:
                # the gel's explicit limit equals that of a newborn cell in a
                # contact of overlap 0.1 um, counting for a gel sphere its
                # bonds and up to four such contacts with cells: the gel does
                # not limit the step
                Rg = calc.gel.params.R_gel
                k_c = 3.75 * p.E0 * math.sqrt(2 * Rg * p.R / (Rg + p.R) * 0.1)
                k_ref = 3.75 * p.E0 * math.sqrt(p.R * 0.1) * (1.0 + 3.0 / p.L0)
                gel_speedup = max(c, (kmax + 4 * k_c) / k_ref * c * p.eta0 / self.eta_gel)
            else:
                gel_speedup = c
        gel_speedup = float(gel_speedup)
        if not (math.isfinite(gel_speedup) and gel_speedup >= 1.0):
            raise ValueError(f"gel_speedup must be 'auto' or a finite number >= 1, got "
                             f"{gel_speedup!r}")
        self.gel_speedup = gel_speedup
        #: the last step actually taken (s)
        self.last_dt = timestep
        self._t_stop = None
        #: extra step callbacks ``fn(dyn, t, dt)``, called after growth (then
        #: the calculator's ``active_region``, if set)
        self.callbacks = []
        super().__init__(atoms, timestep, trajectory=trajectory)
        #: growth time (s)
        self.time = float(atoms.info.get("time", 0.0))
        self.nsteps = int(atoms.info.get("step", 0))
        self.ndivisions = 0

    def todict(self):
        return {"type": "overdamped-dynamics", "timestep": self.dt,
                "growth_speedup": self.growth_speedup, "gel_speedup": self.gel_speedup,
                "noise": self.noise, "adaptive": self.adaptive, "safety": self.safety,
                "min_timestep": self.min_timestep, "max_displacement": self.max_displacement}

    def get_time(self):
        """Growth time (s)."""
        return self.time

    # ------------------------------------------------------------------
    def velocities(self, forces, torques):
        """Velocities (um/s) and angular velocities (1/s) from forces and torques
        (pN, pN um), solving the friction balance of every agent."""
        atoms = self.atoms
        calc = atoms.calc
        p = self.params
        c = self.growth_speedup
        species = atoms.arrays["species"]
        n = len(atoms)
        forces = np.ascontiguousarray(forces)
        torques = np.ascontiguousarray(torques)
        u = atoms.arrays["director"]
        L = atoms.arrays["length"]
        zeta = np.where(species == CELL, p.eta0, max(self.eta_gel, 1e-300))
        cfac = np.where(species == CELL, c, self.gel_speedup)
        v, w = euler_velocities(n, u, L, forces, torques, zeta * cfac / c, c)
        gel = species == GEL
        if gel.any():
            w[gel] = 0.0
            v[gel & atoms.arrays["anchored"]] = 0.0
        if "cell_substrate" in calc.terms:
            cells = np.flatnonzero(species == CELL)
            Z = self._friction(cells)
            touch = np.flatnonzero(np.abs(Z).reshape(len(cells), 36).max(axis=1) > 0)
            if touch.size:
                idx = cells[touch]
                A = Z[touch].copy()  # substrate friction is physical: never scaled by c
                zr = p.eta0 * np.maximum(L[idx], 1e-6) ** 3 / 12.0
                A[:, 0, 0] += c * p.eta0
                A[:, 1, 1] += c * p.eta0
                A[:, 2, 2] += c * p.eta0
                A[:, 3, 3] += c * zr
                A[:, 4, 4] += c * zr
                A[:, 5, 5] += c * zr
                m = torques[idx]
                m = m - np.einsum("ij,ij->i", m, u[idx])[:, None] * u[idx]
                rhs = np.concatenate([forces[idx], m], axis=1)
                sol = np.linalg.solve(A, rhs[:, :, None])[:, :, 0]
                v[idx] = sol[:, :3]
                w[idx] = sol[:, 3:]
        return v, w

    def _friction(self, cells):
        from .kernels.substrate import substrate_friction_matrices
        atoms = self.atoms
        x = np.ascontiguousarray(atoms.positions[cells])
        u = np.ascontiguousarray(atoms.arrays["director"][cells])
        h = 0.5 * atoms.arrays["length"][cells]
        r = np.ascontiguousarray(atoms.arrays["radius"][cells])
        # the contact area of the friction is that of the adhesion: the step of
        # eq. (10) smoothed over adhesion_width
        return substrate_friction_matrices(len(x), x, u, h, r, self.params.eta1,
                                           self.params.adhesion_width)

    def step(self):
        atoms = self.atoms
        calc = atoms.calc
        p = self.params
        F = calc.get_property("forces", atoms)
        # torques and stiffness come from the same calculation as the forces
        M = calc.results["torques"].copy()
        K = calc.results["stiffness"]
        species = atoms.arrays["species"]
        if self.noise:
            cells = species == CELL
            nc = int(cells.sum())
            z = self.rng.standard_normal((2, nc, 3))
            if nc == len(atoms):
                F += p.force_noise_amplitude * z[0]
                M += p.torque_noise_amplitude * z[1]
            else:
                F[cells] += p.force_noise_amplitude * z[0]
                M[cells] += p.torque_noise_amplitude * z[1]
        v, w = self.velocities(F, M)
        L = atoms.arrays["length"]
        speed = step_displacements(len(v), v, w, L, 1.0)
        if self.adaptive:
            dt = self.stable_timestep(speed, K)
        else:
            dt = self.dt
        dt = self._clip_to_stop(dt)
        self._check(F, M, speed, dt)
        x = atoms.positions.copy()
        n = atoms.arrays["director"].copy()
        advance(len(x), x, n, v, w, dt)
        atoms.positions = x
        atoms.arrays["director"] = n
        self._finish_step(v, w, dt)

    def _clip_to_stop(self, dt):
        """Shorten ``dt`` so that ``run_until(time=...)`` lands on its time."""
        if self._t_stop is not None:
            dt = min(dt, self._t_stop - self.time)
        return dt

    def _finish_step(self, v, w, dt, grow=True):
        """After the mechanical update of a step: velocities, growth and
        division (unless the scheme grew before its update, ``grow=False``),
        step callbacks, time and step bookkeeping (every scheme)."""
        atoms = self.atoms
        atoms.set_velocities(v)
        atoms.arrays["angular_velocity"] = w
        if grow and self.growth is not None:
            self.ndivisions += self.growth(atoms, self.time, dt)
        for cb in self.callbacks:
            cb(self, self.time, dt)
        region = getattr(atoms.calc, "active_region", None)
        if region is not None:  # the gel that moves follows the biofilm
            region(self, self.time, dt)
        self.time += dt
        self.last_dt = dt
        atoms.info["time"] = self.time
        atoms.info["step"] = self.nsteps + 1

    def stable_timestep(self, speed=None, stiffness=None):
        """The adaptive step (s), see the class docstring; ``speed`` (N,) um/s
        is the fastest point of each agent, ``stiffness`` (N,) pN/um the
        calculator's (computed if omitted)."""
        atoms = self.atoms
        K = atoms.calc.get_property("stiffness", atoms) if stiffness is None else stiffness
        if not len(K):
            return self.dt
        L = atoms.arrays["length"]
        species = atoms.arrays["species"]
        rot = np.where((L > 1e-6) & (species == CELL), 3.0 / np.maximum(L, 1e-6), 0.0)
        c = np.where(species == CELL, self.growth_speedup * self.params.eta0,
                     self.gel_speedup * max(self.eta_gel, 1e-300))
        lam_i = 2.0 * K * (1.0 + rot) / c
        if self.eta_gel:
            lam_i[(species == GEL) & atoms.arrays["anchored"]] = 0.0
        lam = lam_i.max()
        dt = self.dt if lam <= 0 else min(self.dt, self.safety / lam)
        limit = "stiffness"  # which bound set dt, for the message below
        if speed is not None and len(speed):
            smax = speed.max()
            if smax > 0 and np.isfinite(smax) and 0.5 * self.max_displacement / smax < dt:
                dt = 0.5 * self.max_displacement / smax
                limit = "speed"
        if self.growth is not None and self.growth.elongation:
            # growth moves the tips too: dL/dt = gamma (L + 4R/3), a division
            # within the step must not push daughters into their neighbours
            cells = species == CELL
            if cells.any():
                g = np.where(cells, atoms.arrays["growth_rate"], 0.0)
                tip = g * (L + 4.0 * self.params.R / 3.0)
                rate = float(tip.max())
                if rate > 0 and self.max_displacement / rate < dt:
                    dt = self.max_displacement / rate
                    limit = "growth"
        if dt < self.min_timestep:
            ids = atoms.arrays["cell_id"]
            if limit == "speed":
                i = int(np.argmax(speed))
                why = (f"its fastest point moves at {float(speed[i]):.3g} um/s "
                       f"(contact stiffness {K[i]:.3g} pN/um): forces out of bounds")
            elif limit == "growth":
                i = int(np.argmax(tip))
                why = (f"its length grows at {float(tip[i]):.3g} um/s (growth rate "
                       f"{float(g[i]):.3g} 1/s): a growth rate out of bounds")
            else:
                i = int(np.argmax(lam_i))
                why = (f"it has contact stiffness {K[i]:.3g} pN/um: overlaps deep in the "
                       f"hard core")
            raise SimulationUnstable(
                f"step {self.nsteps} (t = {self.time:.6g} s): the stable step {dt:.3g} s fell "
                f"below min_timestep = {self.min_timestep:.3g} s, set by agent {i} (cell id "
                f"{int(ids[i])}): {why}.")
        return dt

    def _check(self, F, M, speed, dt):
        disp = speed * dt
        dmax = disp.max() if disp.size else 0.0
        if not dmax <= self.max_displacement * (1 + 1e-12):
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
        """Step until there are ``n_cells`` cells, growth time ``time`` (s) or
        ``max_steps`` steps, whichever comes first.  ``callback(dyn)`` is
        called after every step (a progress bar); when it returns True the
        run stops there (a wall-clock limit, an interrupt caught by a
        signal handler), after the step and its observers, so the state is a
        whole step's.  Returns the reason: ``"cells"``, ``"time"``,
        ``"steps"`` or ``"callback"``."""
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
            if n_cells is not None and self.n_cells >= n_cells:
                return "cells"
            if time is not None and self.time >= time - 1e-9 * self.dt:
                return "time"
            if max_steps is not None and self.nsteps - start >= max_steps:
                return "steps"
            self.step()
            self.nsteps += 1
            self.call_observers()
            if callback is not None and callback(self) is True:
                return "callback"

    @property
    def n_cells(self) -> int:
        """Number of rod cells."""
        return int(np.sum(self.atoms.arrays["species"] == CELL))

    # ------------------------------------------------------------------
    def get_virials(self):
        """Per-agent virial (N, 3, 3), pN um: interaction part of the calculator
        plus the viscous part of eq. (19).

        The translational ambient drag is uniform along a rod and adds
        nothing (as does the Stokes drag of a sphere); the rotational drag
        adds ``-c zeta_r n (x) (omega x n)`` and substrate friction
        ``int (s n) (x) f(s) ds`` (unscaled), both at the noise-free velocities of the
        current state.  Without substrate, ``c zeta_r omega = M_perp`` and the
        viscous part cancels the antisymmetric (torque) part of the
        interaction virial, so the total is symmetric."""
        atoms = self.atoms
        calc = atoms.calc
        W = calc.get_property("virials", atoms).copy()
        F = calc.get_property("forces", atoms)
        M = calc.get_property("torques", atoms)
        v, w = self.velocities(F, M)
        cells = np.flatnonzero(atoms.arrays["species"] == CELL)
        n = atoms.arrays["director"][cells]
        L = atoms.arrays["length"][cells]
        zr = self.growth_speedup * self.params.eta0 * L**3 / 12.0
        W[cells] -= zr[:, None, None] * n[:, :, None] * np.cross(w[cells], n)[:, None, :]
        if "cell_substrate" in calc.terms and len(cells):
            from .kernels.substrate import substrate_friction_virial
            x = np.ascontiguousarray(atoms.positions[cells])
            W[cells] += substrate_friction_virial(
                len(cells), x, np.ascontiguousarray(n), 0.5 * L,
                np.ascontiguousarray(atoms.arrays["radius"][cells]), self.params.eta1,
                np.ascontiguousarray(v[cells]), np.ascontiguousarray(w[cells]),
                self.params.adhesion_width)
        return W

    def get_stresses(self):
        """Per-agent total stress tensors (N, 3, 3), Pa, positive in tension."""
        V = BiofilmCalculator.agent_volumes(self.atoms)
        return self.get_virials() / V[:, None, None]
