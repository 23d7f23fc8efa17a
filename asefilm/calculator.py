"""BiofilmCalculator: the ASE calculator of the biofilm model."""
from __future__ import annotations

import numpy as np
from ase.calculators.calculator import Calculator, all_changes

from . import _numba
from .agents import CELL, GEL, cell_volumes, validate_agents
from .kernels.cellcell import cellcell_forces
from .kernels.integrate import (differs, first_invalid, rows_differ, scatter_add_rows,
                                sync_validated)
from .kernels.neighbors import (build_half_list, chunk_bounds, max_endpoint_displacement,
                                max_point_displacement)
from .parameters import Parameters

__all__ = ["BiofilmCalculator", "voigt_from_tensor", "TERMS"]

#: per-agent arrays whose change invalidates results (ASE does not watch them)
WATCHED_ARRAYS = ("director", "length", "radius", "species")

#: interaction terms the calculator knows, and what each needs
TERMS = {
    "cell_cell": "hard-core/soft-shell Hertz contacts between rods, eq. (1)-(2)",
    "cell_gel": "Hertz contact and adhesion between rods and gel spheres, eq. (3)-(6)",
    "gel_bonds": "harmonic gel bonds E_gel,2 (needs a gel network)",
    "gel_angles": "harmonic gel bond angles E_gel,3 (needs a gel network)",
    "cell_substrate": "rod-substrate contact and adhesion at z = 0, eq. (7)-(12)",
    "gel_substrate": "gel-substrate contact E1 and adhesion Sigma1",
}
_GEL_TERMS = ("cell_gel", "gel_bonds", "gel_angles", "gel_substrate")


def voigt_from_tensor(t):
    """(..., 3, 3) -> (..., 6) in ASE's Voigt order xx, yy, zz, yz, xz, xy
    (symmetric part)."""
    t = np.asarray(t)
    s = 0.5 * (t + np.swapaxes(t, -1, -2))
    return np.stack([s[..., 0, 0], s[..., 1, 1], s[..., 2, 2],
                     s[..., 1, 2], s[..., 0, 2], s[..., 0, 1]], axis=-1)


class BiofilmCalculator(Calculator):
    """Mechanics of rod cells, gel spheres and the substrate.

    Terms (only those listed in ``terms`` are ever evaluated):

    * ``cell_cell``: each pair of cells whose regularised segment distance
      ``d = sqrt(G)`` (:attr:`Parameters.closest_point_eps
      <asefilm.parameters.Parameters.closest_point_eps>`,
      :func:`asefilm.kernels.cellcell.segment_closest_regularised`) is below
      ``2R`` repels with the force of eq. (1) at the overlap ``2R - d``,
      along ``(p_i - p_j)/d`` and applied at the closest points ``p_i, p_j``,
      so that the moment about each centre is eq. (2);
    * ``cell_gel``: a sphere against the closest point of a rod's segment
      (side or cap), Hertz with ``R_eq`` and adhesion ``pi a^2 gamma_cg``,
      eq. (3)-(6) (:mod:`asefilm.kernels.cellgel`);
    * ``gel_bonds``, ``gel_angles``: the gel network's harmonic bonds and bond
      angles (:mod:`asefilm.kernels.gel`);
    * ``cell_substrate``: eq. (7)-(12) against the plane z = 0, in closed form
      (:mod:`asefilm.kernels.substrate`);
    * ``gel_substrate``: ``E1 R_gel^(1/2) delta^(5/2) - Sigma1 pi R_gel A_e(delta)``,
      the contact area ``A_e`` smoothed over ``adhesion_width``
      (:func:`asefilm.kernels.substrate.gel_substrate_forces`).

    Every force and torque is the exact derivative of the energy.

    Properties (units: um, pN):

    ``energy``, ``free_energy`` (pN um), ``energies`` (N,) per agent (each
    contact's energy split half and half), ``forces`` (N, 3) pN, ``torques``
    (N, 3) pN um (zero for spheres), ``virials`` (N, 3, 3) pN um, the
    interaction virial ``W_i = sum_c (x_c - x_i) (x) F_ic`` (Love-Weber form
    of eq. (18), x_c the contact point; its antisymmetric part is the
    contact torque), ``stresses`` (N, 6) Pa, ``sym(W_i)/V_i`` in ASE's Voigt
    order, positive in tension, ``stress`` (6,) Pa, ``sym(sum W_i)/sum V_i``
    (the volume-weighted mean of ``stresses``), and ``stiffness`` (N,) pN/um,
    a bound on each agent's contact and bond stiffness used by the
    integrator to choose its step.  The virial is only computed when one of
    ``virials``, ``stresses``, ``stress`` is asked for.

    Parameters
    ----------
    params : Parameters, optional
        Model parameters; the paper's defaults if omitted.
    skin : float, um
        Verlet skin of the neighbour lists; a list is rebuilt when a segment
        end point or a sphere has moved by more than ``skin/2`` or N changed.
    terms : sequence of str, optional
        Interaction terms to evaluate, from :data:`TERMS`.  Default:
        ``("cell_cell",)``, plus the four gel terms but ``gel_substrate`` when
        a gel network is given.
    gel : asefilm.gel.GelNetwork, optional
        Bond and angle topology of the gel; its particles must be the first
        ``G`` agents of the Atoms (species ``GEL``), cells after them.
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces",
                              "torques", "virials", "stresses", "stress", "stiffness"]
    _virial_properties = ("virials", "stresses", "stress")

    def __init__(self, params: Parameters | None = None, *, skin: float = 0.4,
                 terms=None, gel=None):
        super().__init__()
        self.params = Parameters() if params is None else params
        if not isinstance(self.params, Parameters):
            raise TypeError(f"params must be asefilm.Parameters, got "
                            f"{type(self.params).__name__}")
        skin = float(skin)
        if not (np.isfinite(skin) and 0 < skin <= 2 * self.params.R):
            raise ValueError(f"skin must be in (0, 2R] = (0, {2 * self.params.R}] um, "
                             f"got {skin!r}")
        if terms is None:
            terms = ("cell_cell",) if gel is None else ("cell_cell", "cell_gel", "gel_bonds",
                                                        "gel_angles")
        terms = tuple(terms)
        unknown = [t for t in terms if t not in TERMS]
        if unknown:
            raise ValueError(f"terms {unknown} unknown; allowed: {list(TERMS)}")
        if gel is None and any(t in ("gel_bonds", "gel_angles") for t in terms):
            raise ValueError("terms 'gel_bonds' and 'gel_angles' need a gel network: "
                             "pass gel=asefilm.gel.prepare_gel(...)")
        self.skin = skin
        self.terms = terms
        self.gel = gel
        self._gel_k = None
        if gel is not None:
            self._gel_k = _gel_stiffness(gel)
        self.parameters.update(skin=skin, terms=list(terms), model=self.params.to_dict())
        self._nl = None
        self._xl = None
        self._gel_parts = None
        self._snap = None
        self._compared = None
        self._is_cell = None
        self._last_atoms = None
        #: an :class:`asefilm.gel.ActiveRegion` (or any ``fn(dyn, t, dt)``)
        #: that every integrator calls after each step; scenes set it
        self.active_region = None
        #: an :class:`asefilm.gel.ElasticBoundary` (set by an elastic
        #: ActiveRegion): the gel beyond it is left out, springs stand in
        self.gel_boundary = None
        #: counters: force calls, neighbour-list builds (cell-cell and
        #: cell-gel), pairs in the lists, contacts
        self.stats = {"calls": 0, "builds": 0, "cross_builds": 0, "pairs": 0,
                      "cross_pairs": 0, "contacts": 0, "gel_contacts": 0}

    # ASE's cache only watches positions, numbers, cell, pbc, ...; its
    # comparison (np.isclose per array) costs more than a small step, so
    # changes are detected here by exact comparison, custom arrays included
    # (a compiled loop that stops at the first difference: on a box whose
    # far field is held fixed most agents never change)
    def check_state(self, atoms, tol=1e-15):
        self._compared = None
        if self.atoms is None or len(self.atoms) != len(atoms):
            return list(all_changes) + list(WATCHED_ARRAYS)
        old = self.atoms
        changes = []
        if _differ(old.positions, atoms.positions):
            changes.append("positions")
        if _differ(old.numbers, atoms.numbers):
            changes.append("numbers")
        if not np.array_equal(old.cell.array, atoms.cell.array):
            changes.append("cell")
        if not np.array_equal(old.pbc, atoms.pbc):
            changes.append("pbc")
        for name in WATCHED_ARRAYS:
            a = old.arrays.get(name)
            b = atoms.arrays.get(name)
            if a is None or b is None or _differ(a, b):
                changes.append(name)
        # the snapshot these changes were found against (calculate then
        # copies only what changed into it)
        self._compared = old
        return changes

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

    def _cross_neighbors(self, x, u, h, r, xs, rs, rebuild, subset=None):
        """The cell-gel list of cells ``x`` and gel spheres ``xs`` (``subset``:
        the gel indices of ``xs``, kept with the list, which is rebuilt when it changes)."""
        from .kernels.cellgel import build_cross_list
        xl = self._xl
        if (not rebuild and xl is not None and xl["n"] == len(x) and xl["ns"] == len(xs)
                and xl.get("subset") is subset):
            d1 = max_endpoint_displacement(len(x), x, u, h, xl["ref_a"], xl["ref_b"])
            d2 = max_point_displacement(len(xs), xs, xl["ref_s"]) if len(xs) else 0.0
            if d1 + d2 <= self.skin:
                return xl
        offsets, nbr = build_cross_list(len(xs), x, u, h, r, xs, rs, self.skin)
        hu = h[:, None] * u
        xl = {"n": len(x), "ns": len(xs), "offsets": offsets, "nbr": nbr,
              "bounds": chunk_bounds(offsets, _numba.num_threads()),
              "ref_a": x - hu, "ref_b": x + hu, "ref_s": xs.copy(), "subset": subset}
        self._xl = xl
        self.stats["cross_builds"] += 1
        self.stats["cross_pairs"] = int(offsets[-1])
        return xl

    def _check_gel(self, atoms):
        g = self.gel
        G = g.n_particles
        species = atoms.arrays["species"]
        if len(atoms) < G or np.any(species[:G] != GEL) or np.any(species[G:] != CELL):
            raise ValueError(f"with a gel network of {G} particles the Atoms must hold the "
                             f"{G} gel spheres first (species {GEL}) and cells after them "
                             f"(species {CELL})")

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        if atoms is None or atoms is self._snap:
            # ASE's calc.get_property(name) without atoms passes the snapshot
            # of the last calculation's state, which holds only what
            # check_state compares: evaluate the Atoms of that calculation if
            # they are still in that state, else the snapshot itself where it
            # is enough (no gel network, whose arrays it lacks)
            last = self._last_atoms
            if last is not None and not self.check_state(last):
                atoms = last
                system_changes = []
            elif self.gel is not None or atoms is None:
                raise ValueError(
                    "BiofilmCalculator: no Atoms in the state of the last calculation to "
                    "evaluate; pass them: calc.get_property(name, atoms)")
        self._last_atoms = atoms
        # every result of a call comes from that call; one that raises (an
        # invalid agent, a kernel error) leaves no snapshot, so the next call
        # compares, and validates, everything again
        self.results = {}
        try:
            self._calculate(atoms, properties, system_changes)
        except BaseException:
            self._snap = self.atoms = None
            self.results = {}
            raise

    def _calculate(self, atoms, properties, system_changes):
        # ASE's base class keeps a full copy of the Atoms; a snapshot of what
        # check_state compares is enough and costs less per step
        # (ASE's reset() drops self.atoms before a calculation; the buffers are kept)
        snap = getattr(self, "_snap", None)
        compared = getattr(self, "_compared", None)
        self._compared = None
        n = len(atoms)
        p = self.params
        structural = self._nl is None or any(
            c in system_changes for c in ("numbers", "species", "radius"))
        synced = False
        if (not structural and snap is not None and compared is snap
                and _same_layout(snap, atoms)
                and all(c in ("positions", "director", "length") for c in system_changes)):
            # the same agents, found by check_state to differ in positions,
            # directors or lengths only: the changed agents are copied into
            # the snapshot and checked (those a relaxation moves), not all
            i, why = sync_validated(snap.arrays["positions"], atoms.positions,
                                    snap.arrays["director"], atoms.arrays["director"],
                                    snap.arrays["length"], atoms.arrays["length"],
                                    snap.arrays["species"] == CELL
                                    if self._is_cell is None else self._is_cell)
            if i >= 0:  # the snapshot is part-filled: the next call compares everything
                self._snap = self.atoms = None
                validate_agents(atoms)  # raises with the full message
                snap = None
            else:
                self.atoms = snap
                synced = True
        if not synced:
            self.atoms = self._snap = _snapshot(atoms, snap)
            self._is_cell = None
            if structural:
                validate_agents(atoms)
                if self.gel is not None:
                    self._check_gel(atoms)
            else:  # the same agents: a cheap check of what can go bad
                i, why = first_invalid(atoms.positions, atoms.arrays["director"],
                                       atoms.arrays["length"], atoms.arrays["species"] == CELL)
                if i >= 0:
                    validate_agents(atoms)  # raises with the full message
            self._is_cell = self._snap.arrays["species"] == CELL
        species = atoms.arrays["species"]
        want_virial = any(q in properties for q in self._virial_properties)
        E = np.zeros(n)
        F = np.zeros((n, 3))
        T = np.zeros((n, 3))
        K = np.zeros(n)
        W = np.zeros((n, 3, 3)) if want_virial else None
        self.stats["calls"] += 1
        G = self.gel.n_particles if self.gel is not None else 0
        if G:
            cells = slice(G, n)
            gels = slice(0, G)
        else:
            idx = np.flatnonzero(species == CELL)
            cells = slice(0, n) if len(idx) == n else idx
            gels = np.flatnonzero(species == GEL)
        x = np.ascontiguousarray(atoms.positions[cells])
        u = np.ascontiguousarray(atoms.arrays["director"][cells])
        h = 0.5 * atoms.arrays["length"][cells]
        r = np.ascontiguousarray(atoms.arrays["radius"][cells])
        nc = len(x)
        sqR = np.sqrt(p.R)
        terms = self.terms

        def add(sl, e, f, t=None, w=None, k=None):
            if isinstance(sl, slice):
                E[sl] += e
                F[sl] += f
                if t is not None:
                    T[sl] += t
                if k is not None:
                    K[sl] += k
                if want_virial and w is not None:
                    W[sl] += w
                return
            # an index array (distinct indices): a loop, not numpy's
            # gather-add-scatter through temporaries (scatter_add_rows)
            # (numba checks no bounds: a term whose rows do not match is an error here)
            sl = np.asarray(sl)
            sl = np.flatnonzero(sl) if sl.dtype == bool else sl.astype(np.int64, copy=False)
            if len(f) != len(sl) or len(e) != len(sl):
                raise ValueError(f"a term returned {len(e)} energies and {len(f)} forces for "
                                 f"{len(sl)} agents")
            scatter_add_rows(sl, E.reshape(n, 1), np.reshape(e, (-1, 1)))
            scatter_add_rows(sl, F, f)
            if t is not None:
                scatter_add_rows(sl, T, t)
            if k is not None:
                scatter_add_rows(sl, K.reshape(n, 1), np.reshape(k, (-1, 1)))
            if want_virial and w is not None:
                scatter_add_rows(sl, W.reshape(n, 9), np.reshape(w, (-1, 9)))

        if "cell_cell" in terms and nc:
            nl = self._neighbors(x, u, h, r, structural)
            e, f, t, w, k, ncont = cellcell_forces(
                nc, x, u, h, r, p.E0 * sqR, p.Ec * sqR, p.shell, p.closest_point_eps,
                nl["offsets"], nl["nbr"], nl["bounds"], want_virial)
            self.stats["contacts"] = int(ncont)
            add(cells, e, f, t, w, k)
        xs = rs = None
        if any(t in terms for t in _GEL_TERMS):
            xs = np.ascontiguousarray(atoms.positions[gels])
            rs = np.ascontiguousarray(atoms.arrays["radius"][gels])
        parts = None
        if G and self.gel_boundary is not None:
            parts = self.network_parts(atoms.arrays["anchored"][:G])
        if "cell_gel" in terms and nc and len(xs):
            from .kernels.cellgel import cellgel_forces
            # with an elastic boundary no cell reaches the exterior (b >= a + margin)
            cg = None if parts is None else parts["contactable"]
            xsc = xs if cg is None else np.ascontiguousarray(xs[cg])
            rsc = rs if cg is None else rs[cg]
            xl = self._cross_neighbors(x, u, h, r, xsc, rsc, structural, cg)
            er, es, fr, fs, tr, wr, ws, ncg, kr, ks = cellgel_forces(
                max(nc, len(xsc)), x, u, h, r, xsc, rsc, p.E0, p.Ec, p.Rc, p.gamma_cg,
                xl["offsets"], xl["nbr"], xl["bounds"], want_virial)
            self.stats["gel_contacts"] = int(ncg)
            add(cells, er, fr, tr, wr, kr)
            add(gels if cg is None else cg, es, fs, None, ws, ks)
        net_terms = [t for t in ("gel_bonds", "gel_angles") if t in terms]
        if G and net_terms:
            from .kernels.gel import bond_forces, term_bounds
            g, frozen = self._gel_split(atoms.arrays["anchored"][:G], xs, net_terms, want_virial)
            if frozen is not None:  # terms among anchored spheres only: constant, cached
                add(gels, *frozen)
            loc = self._gel_parts["local"] if g is not self.gel else None
            xg = xs if loc is None else np.ascontiguousarray(xs[loc])
            sel = gels if loc is None else loc
            if "gel_bonds" in terms and len(g.bonds):
                e, f, w = bond_forces(len(g.bonds), xg, g.bonds, g.rest_lengths, g.k_bond,
                                      term_bounds(len(g.bonds), _numba.num_threads()),
                                      want_virial)
                add(sel, e, f, None, w)
            if "gel_angles" in terms and len(g.angles):
                e, f, w = g.angle_terms(xg, want_virial)
                add(sel, e, f, None, w)
            gb = self.gel_boundary
            if gb is not None and len(gb.index):  # springs in place of the far field
                e, f = gb.energy_forces(xs)
                E[gb.index] += e
                F[gb.index] += f
                K[gb.index] += gb.k
        if self._gel_k is not None and G:
            K[gels] += self._gel_k
        if "cell_substrate" in terms and nc:
            from .kernels.substrate import cell_substrate_forces
            e, f, t, w, touch = cell_substrate_forces(nc, x, u, h, r, p.E0, p.Sigma0,
                                                      p.adhesion_width, p.Ec, p.Rc,
                                                      want_virial)
            xc = x.copy()
            xc[:, 2] += r - p.Rc  # the core's overlap, for its stiffness bound
            add(cells, e, f, t, w, _substrate_stiffness(x, u, h, r, p.E0, p.Sigma0,
                                                        p.adhesion_width)
                + _substrate_stiffness(xc, u, h, r, p.Ec))
        if "gel_substrate" in terms and xs is not None and len(xs):
            from .kernels.substrate import gel_substrate_forces, gel_substrate_stiffness
            # only the spheres that reach the glass (z < R_gel: the kernel's
            # overlap R_gel - z > 0) have a contact; the rest of the gel, most
            # of a box, would add zeros
            near = np.flatnonzero(xs[:, 2] < rs)
            if len(near):
                xn = np.ascontiguousarray(xs[near])
                rn = rs[near]
                e, f, w, touch = gel_substrate_forces(len(xn), xn, rn, p.E1, p.Sigma1,
                                                      p.adhesion_width,
                                                      want_virial)
                add(near + gels.start if isinstance(gels, slice) else gels[near], e, f, None,
                    w, gel_substrate_stiffness(rn - xn[:, 2], rn, p.E1, p.Sigma1,
                                               p.adhesion_width))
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

    def contact_jacobians(self, atoms):
        """Gauss-Newton data of the contacts at the state of ``atoms``.

        Returns ``{"cell_cell": (i, j, k, Ji, Jj), "cell_gel": (i, j, k, Jr, e)}``
        (terms the scene lacks are absent) from :mod:`asefilm.kernels.hessian`,
        with atom indices: contact ``c`` adds ``k_c J_c J_c^T`` to the Hessian
        of the energy with respect to the agents' ``(x, theta)`` (``x`` only
        for a sphere), its Gauss-Newton part.  The implicit solve builds its
        preconditioner from it with ``ImplicitDynamics.CONTACT_HESSIAN =
        "gauss-newton"`` (default: :meth:`contact_hessians`).
        """
        from .kernels.hessian import cellcell_jacobians, cellgel_jacobians
        return self._per_contact(atoms, cellcell_jacobians, cellgel_jacobians)

    def contact_hessians(self, atoms, step=1e-6):
        """Exact contact Hessians at the state of ``atoms``, contact by contact.

        Returns ``{"cell_cell": (i, j, H), "cell_gel": (i, j, H)}`` (terms the
        scene lacks are absent) with atom indices and ``H`` (M, 12, 12) for
        rod pairs over ``(x_i, theta_i, x_j, theta_j)``, (M, 9, 9) for a rod
        and a sphere over ``(x_i, theta_i, y_j)``: the positive
        semi-definite part of the Hessian of each contact's energy, Gauss-Newton
        and geometric parts together (:mod:`asefilm.kernels.hessian`), by
        central differences of its exact gradient with ``step`` (um, rad).
        The implicit solve builds its preconditioner from it.
        """
        from .kernels.hessian import cellcell_hessians, cellgel_hessians
        return self._per_contact(atoms, cellcell_hessians, cellgel_hessians, step)

    def _per_contact(self, atoms, cc, cg, *extra):
        """Run the per-contact kernels ``cc`` (rod pairs, over the half list)
        and ``cg`` (rod-sphere pairs, over the cross list) of
        :mod:`asefilm.kernels.hessian` at the state of ``atoms``, with the
        contact parameters of eq. (1) and (3)-(4) and ``extra`` after them;
        their ``(i, j, ...)`` come back with atom indices."""
        self.get_property("energy", atoms)  # neighbour lists of this state
        p = self.params
        species = atoms.arrays["species"]
        cells = np.flatnonzero(species == CELL)
        gels = np.flatnonzero(species == GEL)
        x = np.ascontiguousarray(atoms.positions[cells])
        u = np.ascontiguousarray(atoms.arrays["director"][cells])
        h = 0.5 * atoms.arrays["length"][cells]
        r = np.ascontiguousarray(atoms.arrays["radius"][cells])
        out = {}
        sqR = np.sqrt(p.R)
        if "cell_cell" in self.terms and len(cells) and self._nl is not None:
            i, j, *rest = cc(x, u, h, r, p.E0 * sqR, p.Ec * sqR, p.shell, p.closest_point_eps,
                             self._nl["offsets"], self._nl["nbr"], *extra)
            out["cell_cell"] = (cells[i], cells[j], *rest)
        if "cell_gel" in self.terms and len(cells) and len(gels) and self._xl is not None:
            if self._xl.get("subset") is not None:  # the list holds the contactable spheres
                gels = gels[self._xl["subset"]]
            xs = np.ascontiguousarray(atoms.positions[gels])
            rs = np.ascontiguousarray(atoms.arrays["radius"][gels])
            i, j, *rest = cg(x, u, h, r, xs, rs, p.E0, p.Ec, p.Rc, p.gamma_cg,
                             self._xl["offsets"], self._xl["nbr"], *extra)
            out["cell_gel"] = (cells[i], gels[j], *rest)
        return out

    def network_parts(self, anchored):
        """``{"active", "frozen", ...}``: the network's terms with a member free
        to move and those among anchored spheres only (cached per anchored
        mask and :attr:`gel_boundary`).  With an elastic boundary the terms
        with a member in its exterior are in neither (its springs stand in for
        them), and neither are the constant terms among anchored spheres: only
        the terms that move are evaluated."""
        g = self.gel
        gb = self.gel_boundary
        c = self._gel_parts
        if c is None or c["boundary"] is not gb or not np.array_equal(c["anchored"], anchored):
            if gb is not None:
                # the terms among anchored spheres only are constant: with the
                # far field replaced by springs they are left out with it
                g = g.split(gb.exterior)[1]  # the terms with no member in the exterior
                active = g.split(~anchored)[0]
                frozen = active.split(np.ones(g.n_particles, bool))[1]
            else:
                active, frozen = g.split(~anchored)
            c = {"anchored": anchored.copy(), "boundary": gb, "idx": np.flatnonzero(anchored),
                 "active": active, "frozen": frozen,
                 "empty": not (len(frozen.bonds) or len(frozen.angles)), "x": None,
                 "local": None, "local_net": active,
                 "contactable": None if gb is None else (
                     np.flatnonzero(~gb.exterior) if gb.reach is None else gb.reach)}
            if anchored.any():
                # the active terms on their members only, renumbered: the kernels
                # then cost what the moving gel costs, not the box
                members = np.zeros(g.n_particles, bool)
                members[active.bonds.ravel()] = True
                members[active.angles.ravel()] = True
                c["local"] = np.flatnonzero(members)
                c["local_net"] = active.subnetwork(members)
            self._gel_parts = c
        return c

    def _gel_split(self, anchored, xs, net_terms, want_virial):
        """The network terms to evaluate and the cached contribution of the rest.

        Bonds and angles whose members are all anchored cannot change while
        the anchored spheres stay where they are: they are evaluated once
        (per anchored mask and anchored positions) and their energies,
        forces and virials added from the cache, so the results equal a
        full evaluation (with an elastic boundary these constant terms are
        left out instead, see :meth:`network_parts`).  Returns
        ``(network, cached)`` with ``cached`` the
        ``(e, f, None, w)`` to add, or None; ``network`` holds the active
        terms renumbered onto their members (``network_parts(...)["local"]``,
        the gel indices of its particles; None: all of them, unrenumbered).
        """
        if not anchored.any() and self.gel_boundary is None:
            return self.gel, None
        c = self.network_parts(anchored)
        if c["empty"]:
            return c["local_net"], None
        reuse = (c["x"] is not None and c["terms"] == net_terms
                 and (c["virial"] or not want_virial)
                 and not rows_differ(xs, c["idx"], c["x"]))  # in place: no gather
        if not reuse:
            r = c["frozen"].compute(xs, want_virial=want_virial,
                                    terms=[t[4:] for t in net_terms])
            c.update(x=xs[c["idx"]], terms=list(net_terms), virial=want_virial,
                     value=(r["energies"], r["forces"], None, r.get("virials")))
        return c["local_net"], c["value"]

    @staticmethod
    def agent_volumes(atoms) -> np.ndarray:
        """Volume of each agent (um^3): spherocylinders, spheres for L = 0."""
        return cell_volumes(atoms.arrays["length"], atoms.arrays["radius"])


#: native dtypes the compiled compare takes (others: numpy.array_equal)
_COMPILED_DTYPES = frozenset(np.dtype(t) for t in (
    np.float64, np.float32, np.int64, np.int32, np.int16, np.int8, np.uint64, np.uint32,
    np.uint16, np.uint8, np.bool_))


def _differ(a, b) -> bool:
    """``not numpy.array_equal(a, b)``, by a loop that stops at the first
    difference where both are contiguous arrays of one shape and dtype."""
    if a.shape != b.shape:
        return True
    if (a.dtype == b.dtype and a.dtype in _COMPILED_DTYPES and a.flags.c_contiguous
            and b.flags.c_contiguous):
        return bool(differs(a.reshape(-1), b.reshape(-1)))
    return not np.array_equal(a, b)


def _same_layout(snap, atoms) -> bool:
    """Whether ``snap`` (a snapshot) holds the watched arrays of ``atoms`` with
    their shapes and dtypes, so that it can be refilled in place."""
    if len(snap) != len(atoms) or any(
            snap.arrays.get(name) is None for name in ("director", "length", "species")):
        return False
    for name in ("positions",) + WATCHED_ARRAYS:
        a = snap.arrays.get(name)
        b = atoms.arrays.get(name)
        if (a is None) != (b is None):
            return False
        if a is not None and (a.shape != b.shape or a.dtype != b.dtype):
            return False
    return True


def _snapshot(atoms, old=None):
    """An Atoms holding what :meth:`BiofilmCalculator.check_state` compares
    (``old``, a previous snapshot of as many agents, is refilled in place)."""
    from ase import Atoms
    if old is not None and len(old) == len(atoms) and all(
            name in old.arrays and old.arrays[name].shape == atoms.arrays[name].shape
            and old.arrays[name].dtype == atoms.arrays[name].dtype
            for name in WATCHED_ARRAYS if name in atoms.arrays) and all(
            name in atoms.arrays for name in WATCHED_ARRAYS if name in old.arrays):
        np.copyto(old.arrays["positions"], atoms.positions)
        np.copyto(old.arrays["numbers"], atoms.numbers)
        old.cell = atoms.cell
        old.pbc = atoms.pbc
        for name in WATCHED_ARRAYS:
            if name in atoms.arrays:
                np.copyto(old.arrays[name], atoms.arrays[name])
        return old
    snap = Atoms(numbers=atoms.numbers, positions=atoms.positions, cell=atoms.cell,
                 pbc=atoms.pbc)
    for name in WATCHED_ARRAYS:
        if name in atoms.arrays:
            snap.new_array(name, atoms.arrays[name].copy())
    return snap


def _gel_stiffness(gel) -> np.ndarray:
    """Per-particle bound of the network stiffness (pN/um): the sum of its
    bonds' k plus ``4 k_angle / l^2`` per angle it takes part in."""
    G = gel.n_particles
    k = np.zeros(G)
    if len(gel.bonds):
        np.add.at(k, gel.bonds[:, 0], gel.k_bond)
        np.add.at(k, gel.bonds[:, 1], gel.k_bond)
    if len(gel.angles):
        a = gel.angles
        x = gel.positions
        l2 = np.minimum(((x[a[:, 0]] - x[a[:, 1]]) ** 2).sum(1), ((x[a[:, 2]] - x[a[:, 1]]) ** 2).sum(1))
        ka = 4.0 * gel.k_angle / np.maximum(l2, 1e-6)
        for c in range(3):
            np.add.at(k, a[:, c], ka)
    return k


def _substrate_stiffness(x, u, h, r, E0, Sigma0=0.0, width=0.0):
    """Vertical contact stiffness bound of eq. (7) per rod (pN/um):
    ``2 E0 R^(1/2) (R^(1/2) w l + (1 - w) D^(1/2))`` with ``w = |n_par|^2``,
    ``l`` the length of the rod in contact and ``D`` its deepest overlap;
    plus, for the adhesion step smoothed over ``width`` (eq. (10)), the bound
    ``Sigma0 pi R |n_z| (H_e'(d_1) + H_e'(d_2))`` of its curvature, ``d_1, d_2``
    the overlaps at the rod ends (non-zero while an end lies in the band)."""
    nz = u[:, 2]
    w = 1.0 - nz**2
    d1 = r - (x[:, 2] - h * nz)
    d2 = r - (x[:, 2] + h * nz)
    D = np.maximum(np.maximum(d1, d2), 0.0)
    lo = np.minimum(d1, d2)
    span = np.abs(d1 - d2)
    frac = np.where(span > 1e-12, np.clip(D / np.maximum(span, 1e-12), 0, 1), (lo > 0) * 1.0)
    ell = 2 * h * np.where(lo > 0, 1.0, frac)
    k = 2 * E0 * np.sqrt(r) * (np.sqrt(r) * w * ell + (1 - w) * np.sqrt(D) + 0.0)
    if width > 0.0 and Sigma0 > 0.0:
        t1 = np.clip(d1 / width, 0.0, 1.0)
        t2 = np.clip(d2 / width, 0.0, 1.0)
        k = k + Sigma0 * np.pi * r * np.abs(nz) * 6.0 * (t1 * (1 - t1) + t2 * (1 - t2)) / width
    return k
