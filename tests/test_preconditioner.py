"""The implicit solve's contact preconditioner: the contacts' Gauss-Newton
data and exact Hessians, the block's assembly and its inverse."""
import math

import numpy as np
import pytest

from asefilm import BiofilmCalculator, Parameters, make_cells, scenes
from asefilm.integrators import ImplicitDynamics, _rotate
from asefilm.kernels import cellgel as CG
from asefilm.kernels.hessian import cellgel_hessians, cellgel_jacobians
from asefilm.reference import hertz_reference, regularised_closest_points_reference

P = Parameters()


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def pair(gap):
    """Two crossing rods whose centre segments are ``gap`` apart at interior
    closest points (overlap ``2R - gap``)."""
    u1 = unit([1.0, 0.2, 0.1])
    u2 = unit([0.3, 1.0, -0.2])
    nrm = unit(np.cross(u1, u2))
    x1 = np.array([0.1, 0.2, 0.3])
    x2 = x1 + 0.35 * u1 - 0.2 * u2 + gap * nrm  # closest points at s = 0.35, t = -0.2
    atoms = make_cells([x1, x2], [u1, u2], [2.0, 2.4], P)
    atoms.calc = BiofilmCalculator(P)
    return atoms


@pytest.mark.parametrize("gap", [1.45, 1.2, 0.9])  # shell, shell, hard core (2Rc = 1.0)
def test_cell_cell_jacobian_is_the_force_direction_and_k_the_hertz_stiffness(gap):
    atoms = pair(gap)
    F = atoms.get_forces()
    T = atoms.calc.get_property("torques", atoms)
    i, j, k, Ji, Jj = atoms.calc.contact_jacobians(atoms)["cell_cell"]
    assert list(i) == [0] and list(j) == [1]
    # U'(delta) at the regularised distance sqrt(G) (its own minimisation)
    x, u, L = atoms.positions, atoms.arrays["director"], atoms.arrays["length"]
    G = regularised_closest_points_reference(x[0], u[0], L[0] / 2, x[1], u[1], L[1] / 2,
                                             P.closest_point_eps)[2]
    f = hertz_reference(2 * P.R - math.sqrt(G), P.E0, P.Ec, P.R, P.Rc)[1]
    # F_i = -U'(delta) d delta/dx_i, M_i = -U'(delta) d delta/dtheta_i, for each rod
    np.testing.assert_allclose(Ji[0], -np.concatenate([F[0], T[0]]) / f, atol=1e-12)
    np.testing.assert_allclose(Jj[0], -np.concatenate([F[1], T[1]]) / f, atol=1e-12)
    # k = dU'/d delta: move rod 2 towards rod 1 along the normal; U' = |F| sqrt(G)/|p_i - p_j|
    e = F[0] / np.linalg.norm(F[0])
    eps = 1e-6

    def force(shift):
        a = atoms.copy()
        a.calc = BiofilmCalculator(P)
        a.positions[1] += shift * e
        y = a.positions
        s, t, G = regularised_closest_points_reference(y[0], u[0], L[0] / 2, y[1], u[1],
                                                       L[1] / 2, P.closest_point_eps)
        d = np.linalg.norm(y[0] + s * u[0] - y[1] - t * u[1])
        return np.linalg.norm(a.get_forces()[0]) * math.sqrt(G) / d, 2 * P.R - math.sqrt(G)

    (fp, dp), (fm, dm) = force(eps), force(-eps)
    kfd = (fp - fm) / (dp - dm)
    # central difference of F(delta) ~ delta^(3/2): error eps^2 F''' ~ 1e-9 relative
    assert k[0] == pytest.approx(kfd, rel=1e-6)


@pytest.mark.parametrize("delta", [0.02, 0.2, 0.45])  # adhesion-dominated, shell, core
def test_cell_gel_jacobian_and_stiffness(delta):
    u = unit([1.0, 0.4, -0.3])
    side = unit(np.cross(u, [0, 0, 1.0]))
    x = np.array([[0.2, -0.1, 0.3]])
    y = x + 0.3 * u + (P.R + 1.0 - delta) * side
    args = dict(E0=P.E0, Ec=P.Ec, Rc=P.Rc, gamma_cg=P.gamma_cg)

    def run(ys):
        return CG.cell_gel(x, u[None], [2.0], [P.R], ys, [1.0], **args)

    out = run(y)
    fr, tr = out[2][0], out[4][0]
    offsets = np.array([0, 1])
    i, j, k, Jr, e = cellgel_jacobians(x, u[None], np.array([1.0]), np.array([P.R]), y,
                                       np.array([1.0]), P.E0, P.Ec, P.Rc, P.gamma_cg,
                                       offsets, np.array([0]))
    fmag = float(np.dot(fr, e[0]))  # signed: negative where the adhesion wins
    np.testing.assert_allclose(Jr[0], -np.concatenate([fr, tr]) / fmag, atol=1e-12)
    np.testing.assert_allclose(e[0], -side, atol=1e-12)
    eps = 1e-6
    fp = np.dot(run(y + eps * e[0])[2][0], e[0])  # the sphere moves in: delta + eps
    fm = np.dot(run(y - eps * e[0])[2][0], e[0])
    kfd = (fp - fm) / (2 * eps)
    assert k[0] == pytest.approx(max(kfd, 0.0), rel=1e-6, abs=1e-6)
    if delta == 0.02:  # Hertz stiffness below pi gamma_cg R_eq: clamped
        assert kfd < 0 and k[0] == 0.0


def second_differences(E, n, h):
    """Central second differences of ``E(q)`` at ``q = 0``, symmetrised."""
    H = np.zeros((n, n))
    for a in range(n):
        for b in range(a, n):
            v = []
            for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                q = np.zeros(n)
                q[a] += sa * h
                q[b] += sb * h
                v.append(E(q))
            H[a, b] = H[b, a] = (v[0] - v[1] - v[2] + v[3]) / (4 * h * h)
    return H


def psd_part(H):
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    return V @ np.diag(np.maximum(w, 0.0)) @ V.T


def rod_pair(angle, lateral, offset=0.3):
    """Two rods side by side, ``lateral`` apart, the second turned by ``angle``
    (rad) in the plane of both and shifted ``offset`` along the first."""
    u1 = unit([1.0, 0.2, 0.1])
    side = unit(np.cross(u1, [0.0, 0.0, 1.0]))
    u2 = math.cos(angle) * u1 + math.sin(angle) * side
    x1 = np.array([0.1, 0.2, 0.3])
    x2 = x1 + offset * u1 + lateral * unit(np.cross(u1, side))
    atoms = make_cells([x1, x2], [u1, u2], [2.0, 2.4], P)
    atoms.calc = BiofilmCalculator(P)
    return atoms


@pytest.mark.parametrize("config", ["crossing-shell", "crossing-core", "parallel-1deg",
                                    "parallel-0.01deg"])
def test_cell_cell_hessian_is_the_psd_part_of_the_energy_curvature(config):
    """The contact block's rod-rod Hessian against second differences of the
    calculator's energy over ``(x_1, theta_1, x_2, theta_2)`` (rotation
    vectors, as the solve's unknowns); for nearly parallel rods the motion of
    the closest points along the rods makes it far larger than its
    Gauss-Newton part."""
    atoms = {"crossing-shell": lambda: pair(1.45), "crossing-core": lambda: pair(0.9),
             "parallel-1deg": lambda: rod_pair(math.radians(1.0), 1.4),
             "parallel-0.01deg": lambda: rod_pair(math.radians(0.01), 1.4)}[config]()
    x0 = atoms.positions.copy()
    u0 = atoms.arrays["director"].copy()

    def E(q):
        atoms.positions = x0 + np.stack([q[0:3], q[6:9]])
        atoms.arrays["director"] = _rotate(u0, np.stack([q[3:6], q[9:12]]))
        return atoms.get_potential_energy()

    fd = second_differences(E, 12, 1e-5 if config != "parallel-0.01deg" else 2e-7)
    E(np.zeros(12))
    i, j, H = atoms.calc.contact_hessians(atoms)["cell_cell"]
    assert list(i) == [0] and list(j) == [1]
    ref = psd_part(fd)
    # second differences: O(h^2 E^(4)) and round-off 1e-16 E / h^2, both
    # below 1e-4 of the largest entry here
    np.testing.assert_allclose(H[0], ref, atol=1e-4 * np.abs(ref).max())
    i, j, k, Ji, Jj = atoms.calc.contact_jacobians(atoms)["cell_cell"]
    J = np.concatenate([Ji[0], Jj[0]])
    gn = k[0] * np.outer(J, J)
    missed = np.abs(ref - gn).max() / np.abs(ref).max()
    if config.startswith("parallel"):
        # the curvature that the Gauss-Newton block lacks dominates
        assert missed > 0.5
    assert np.all(np.linalg.eigvalsh(H[0]) >= -1e-9 * np.abs(H[0]).max())


@pytest.mark.parametrize("where, delta", [("side", 0.02), ("side", 0.2), ("side", 0.45),
                                          ("cap", 0.2)])
def test_cell_gel_hessian_is_the_psd_part_of_the_energy_curvature(where, delta):
    """Rod-sphere contact: the kernel's 9x9 block against second differences of
    the energy of :func:`asefilm.kernels.cellgel.cell_gel` over ``(x, theta,
    y)``; at 0.02 um the adhesion makes the curvature indefinite and the
    block keeps its positive part."""
    u = unit([1.0, 0.4, -0.3])
    side = unit(np.cross(u, [0, 0, 1.0]))
    x0 = np.array([0.2, -0.1, 0.3])
    if where == "side":
        y0 = x0 + 0.3 * u + (P.R + 1.0 - delta) * side
    else:  # beyond the end of the segment, off the axis
        y0 = x0 + (1.0 + (P.R + 1.0 - delta) * 0.8) * u + (P.R + 1.0 - delta) * 0.6 * side
    args = dict(E0=P.E0, Ec=P.Ec, Rc=P.Rc, gamma_cg=P.gamma_cg)

    def E(q):
        out = CG.cell_gel((x0 + q[:3])[None], _rotate(u[None], q[None, 3:6]), [2.0], [P.R],
                          (y0 + q[6:9])[None], [1.0], **args)
        return out[0].sum() + out[1].sum()

    fd = second_differences(E, 9, 1e-5)
    i, j, H = cellgel_hessians(x0[None], u[None], np.array([1.0]), np.array([P.R]), y0[None],
                               np.array([1.0]), P.E0, P.Ec, P.Rc, P.gamma_cg,
                               np.array([0, 1]), np.array([0]), 1e-6)
    assert list(i) == [0] and list(j) == [0]
    w = np.linalg.eigvalsh(fd)
    if delta == 0.02:
        assert w.min() < -1.0  # the adhesion: a negative curvature, dropped
    ref = psd_part(fd)
    np.testing.assert_allclose(H[0], ref, atol=1e-4 * np.abs(ref).max())


def test_contact_hessians_of_rods_apart_are_empty():
    atoms = pair(1.7)  # 2R = 1.6: apart
    i, j, H = atoms.calc.contact_hessians(atoms)["cell_cell"]
    assert len(i) == 0 and H.shape == (0, 12, 12)


def dense_preconditioner(dyn, sysd, s, dt):
    """The matrix the preconditioner inverts, assembled term by term in the
    solve's unknowns, densely: on the cells and the gel spheres touching
    them ``Z/dt`` + each contact's block (its exact Hessian's positive part,
    or ``k J J^T`` with ``CONTACT_HESSIAN = "gauss-newton"``) + ``k J J^T``
    over gel bonds (and angles, with ``BLOCK_ANGLES``) with a member among
    them (+ the substrate blocks); ``s^2`` on every other unknown."""
    assert dyn.GEL_LAYERS == 0  # the block below: cells and the spheres they touch
    atoms = dyn.atoms
    Pm = np.diag(s**2)
    cells, dofs, tpos = dyn._cell_dofs(sysd)
    jac = atoms.calc.contact_jacobians(atoms)
    touched = {int(g) for g in jac.get("cell_gel", [(), ()])[1] if tpos[g] >= 0}
    idx = {int(a): [d for d in dofs[c] if d >= 0] for c, a in enumerate(cells)}
    idx.update({g: list(3 * tpos[g] + np.arange(3)) for g in touched})
    block = sorted(d for v in idx.values() for d in v)
    Z = np.diag(sysd["diag"]) if sysd["A"] is None else sysd["A"].toarray()
    Pm[np.ix_(block, block)] = Z[np.ix_(block, block)] / dt

    def add(members, k):
        # members: [(atom, gradient of the term's coordinate w.r.t. its unknowns)]
        for a, Ja in members:
            for b, Jb in members:
                if a in idx and b in idx:
                    ra = np.array(idx[a])
                    rb = np.array(idx[b])
                    Pm[np.ix_(ra, rb)] += k * np.outer(Ja[:len(ra)], Jb[:len(rb)])

    if dyn.CONTACT_HESSIAN == "exact":
        hess = atoms.calc.contact_hessians(atoms)

        def add_block(members, H):
            # members: [(atom, its number of unknowns in H)], in H's order
            at = np.cumsum([0] + [w for _, w in members])
            for (a, wa), oa in zip(members, at):
                for (b, wb), ob in zip(members, at):
                    if a in idx and b in idx:
                        ra, rb = np.array(idx[a]), np.array(idx[b])
                        Pm[np.ix_(ra, rb)] += H[oa:oa + len(ra), ob:ob + len(rb)]

        for a, b, H in zip(*hess.get("cell_cell", [()] * 3)):
            add_block([(int(a), 6), (int(b), 6)], H)
        for a, g, H in zip(*hess.get("cell_gel", [()] * 3)):
            add_block([(int(a), 6), (int(g), 3)], H)
    else:
        for a, b, k, Ja, Jb in zip(*jac.get("cell_cell", [()] * 5)):
            add([(int(a), Ja), (int(b), Jb)], k)
        for a, g, k, Jr, e in zip(*jac.get("cell_gel", [()] * 5)):
            add([(int(a), Jr), (int(g), e)], k)
    gel = atoms.calc.gel
    x = atoms.positions
    for (i, j), k in zip(gel.bonds, gel.k_bond):
        if i in touched or j in touched:
            n = (x[j] - x[i]) / np.linalg.norm(x[j] - x[i])
            add([(int(i), -n), (int(j), n)], k)
    for (i, v, j), k in zip(gel.angles, gel.k_angle):
        if dyn.BLOCK_ANGLES and (i in touched or v in touched or j in touched):
            a, c = x[i] - x[v], x[j] - x[v]
            la, lc = np.linalg.norm(a), np.linalg.norm(c)
            cz = a @ c / (la * lc)
            sz = math.sqrt(1 - cz * cz)
            ga = (cz * a / la - c / lc) / (la * sz)  # d zeta / d x_i of zeta = acos(cz)
            gc = (cz * c / lc - a / la) / (lc * sz)
            add([(int(i), ga), (int(v), -(ga + gc)), (int(j), gc)], k)
    if "cell_substrate" in atoms.calc.terms:
        H = dyn._substrate_hessian(cells)
        for c in range(len(cells)):
            ok = dofs[c] >= 0
            Pm[np.ix_(dofs[c][ok], dofs[c][ok])] += H[c][np.ix_(ok, ok)]
    return Pm


def grown(scene, ncells, **kw):
    atoms = scene(seed=3, **kw)
    dyn = ImplicitDynamics(atoms, 30.0, seed=3, ftol=1e-2, growth_speedup=1e3,
                           preconditioner="contacts")
    dyn.run_until(n_cells=ncells)
    return atoms, dyn


@pytest.fixture(scope="module")
def grown3():
    """Each scene grown to 3 cells once (:func:`grown`), for the
    parametrised test below (which draws noise and builds matrices, and
    moves nothing)."""
    return {"embedded": grown(scenes.embedded, 3, gel_extent=10.0),
            "sandwiched": grown(scenes.sandwiched, 3, gel_extent=(10.0, 10.0, 6.0), E_gel=300.0)}


@pytest.mark.parametrize("angles", [False, True])
@pytest.mark.parametrize("contacts", ["exact", "gauss-newton"])
@pytest.mark.parametrize("scene", ["embedded", "sandwiched"])
def test_preconditioner_applies_the_exact_inverse(scene, contacts, angles, monkeypatch, grown3):
    """In scaled variables ``y = s q`` the preconditioner is
    ``d -> s P^-1 (s d)`` for the matrix ``P`` above (the identity in ``y``
    on the unknowns outside the block), with either contact Hessian, with
    and without the gel's bond angles in the block."""
    monkeypatch.setattr(ImplicitDynamics, "CONTACT_HESSIAN", contacts)
    monkeypatch.setattr(ImplicitDynamics, "BLOCK_ANGLES", angles)
    atoms, dyn = grown3[scene]
    dt = dyn.dt
    xf, xm = dyn._noise()
    sysd = dyn._system(dt, xf, xm)
    s = np.sqrt(sysd["diag"] / dt + dyn._stiffness_diagonal(sysd))
    jac = atoms.calc.contact_jacobians(atoms)
    assert len(jac["cell_cell"][0]) and len(jac["cell_gel"][0])  # a test of something
    precond = dyn._contact_preconditioner(sysd, s, dt)
    Pm = dense_preconditioner(dyn, sysd, s, dt)
    assert np.all(np.linalg.eigvalsh(Pm) > 0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = rng.normal(size=len(s))
        want = s * np.linalg.solve(Pm, s * d)
        got = d.copy()
        precond(got)
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


def test_substrate_hessian_blocks_are_the_energy_curvature():
    """A tilted rod pressed into the glass, its ends beyond the adhesion band:
    the 6x6 block equals second differences of the energy, its negative
    eigenvalues flipped."""
    u = unit([1.0, 0.3, 0.08])  # both ends pressed in by 0.176 and 0.024 um
    atoms = make_cells([[0.0, 0.0, P.R - 0.1]], [u], [2.0], P)
    atoms.calc = BiofilmCalculator(P, terms=("cell_substrate",))
    dyn = ImplicitDynamics(atoms, 10.0, growth=False, noise=False)
    H = dyn._substrate_hessian(np.array([0]))[0]
    x0 = atoms.positions.copy()
    u0 = atoms.arrays["director"].copy()

    def E(q):
        atoms.positions = x0 + q[:3]
        atoms.arrays["director"] = _rotate(u0, q[None, 3:])
        return atoms.get_potential_energy()

    h = 1e-4
    fd = np.zeros((6, 6))
    for a in range(6):
        for b in range(6):
            qs = []
            for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                q = np.zeros(6)
                q[a] += sa * h
                q[b] += sb * h
                qs.append(E(q))
            fd[a, b] = (qs[0] - qs[1] - qs[2] + qs[3]) / (4 * h * h)
    fd = 0.5 * (fd + fd.T)
    w, V = np.linalg.eigh(fd)
    # the curvature is indefinite here (the adhesion of a tilted rod, -14 pN um
    # against +1212 for its stiffest mode): the block flips that eigenvalue
    assert w.min() < -1.0 and w.max() > 100.0
    flipped = V @ np.diag(np.abs(w)) @ V.T
    # second differences: O(h^2 E'''') ~ 1e-6 relative, round-off 1e-16 E/h^2
    np.testing.assert_allclose(H, flipped, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


@pytest.mark.parametrize("scene", ["embedded", "sandwiched"])
def test_contact_and_diagonal_preconditioners_reach_the_same_steps(scene):
    kw = dict(gel_extent=10.0) if scene == "embedded" else dict(gel_extent=(10.0, 10.0, 6.0),
                                                                  E_gel=300.0)
    out = {}
    for pc in ("contacts", "diagonal"):
        atoms = getattr(scenes, scene)(seed=3, **kw)
        dyn = ImplicitDynamics(atoms, 30.0, seed=3, ftol=1e-3, growth_speedup=1e3,
                               preconditioner=pc)
        dyn.run_until(n_cells=3)
        out[pc] = (atoms.positions.copy(), dyn.nevaluations, dyn.get_time(), dyn.nsteps)
    # the steps after a short one are sized by the largest move
    # (GROW_TARGET max_displacement / dmax): two converged states differ by
    # ~1e-5 um (below), moves are ~0.1 um, so such a step differs by ~1e-4;
    # the count of steps is not continuous in them (a try whose largest move
    # lies that close to max_displacement is kept by one and halved by the
    # other: the G-II box of seed 3 takes 147 steps with one, 146 with the
    # other, the times and states agreeing as below), so it may differ by one
    assert abs(out["contacts"][3] - out["diagonal"][3]) <= 1
    np.testing.assert_allclose(out["contacts"][2], out["diagonal"][2], rtol=1e-4)
    # both solve each step to residual 1e-3 pN; contact stiffness >= 100 pN/um
    # bounds the difference of the converged states by ~1e-5 um per step,
    # accumulated over ~100 steps
    np.testing.assert_allclose(out["contacts"][0], out["diagonal"][0], atol=2e-3)


def test_preconditioner_argument():
    atoms = pair(1.4)
    with pytest.raises(ValueError, match=r"^preconditioner must be 'multigrid', 'contacts', "
                                         r"'diagonal' or False, got 'lu'$"):
        ImplicitDynamics(atoms, 1.0, preconditioner="lu")
    assert ImplicitDynamics(atoms, 1.0, preconditioner=True).preconditioner == "multigrid"
    assert ImplicitDynamics(atoms, 1.0).todict()["preconditioner"] == "multigrid"


def test_implicit_gel_drag_is_c_and_its_explicit_steps_keep_the_explicit_factor(monkeypatch):
    from asefilm import OverdampedDynamics
    atoms = scenes.embedded(seed=0, gel_extent=10.0)
    explicit = OverdampedDynamics(atoms, 1.0, growth=False, growth_speedup=1e3).gel_speedup
    dyn = ImplicitDynamics(atoms, 30.0, growth_speedup=1e3, explicit_below=1.0, seed=0)
    assert dyn.gel_speedup == 1e3  # "auto": the gel's time compressed as the cells'
    assert dyn._gel_explicit == explicit > 1e5
    assert ImplicitDynamics(atoms, 30.0, gel_speedup=50.0).gel_speedup == 50.0
    seen = []
    step = OverdampedDynamics.step

    def spy(self):
        seen.append(self.gel_speedup)
        return step(self)

    monkeypatch.setattr(OverdampedDynamics, "step", spy)
    dyn._explicit_step()
    # the explicit step runs at the explicit factor (else the gel limits it to ~1e-4 s)
    assert seen == [explicit] and dyn.gel_speedup == 1e3
    assert dyn.last_dt > 1e-2


@pytest.mark.parametrize("gap", [1e-4, 1e-6])
def test_contact_hessian_keeps_the_normal_stiffness_where_the_axes_nearly_cross(gap):
    """Two rods crossing at their centres with the centre segments ``gap``
    apart (far inside the hard core): central differences of a step larger
    than the distance would straddle the cone point of the distance; the
    kernel shrinks its step and keeps the normal stiffness ``k |J|^2``
    (along the normal the point distance has no curvature, and the lever
    arms are zero, so that is the whole of it)."""
    u1 = unit([1.0, 0.2, 0.1])
    u2 = unit([0.3, 1.0, -0.2])
    nrm = unit(np.cross(u1, u2))
    x1 = np.array([0.1, 0.2, 0.3])
    atoms = make_cells([x1, x1 + gap * nrm], [u1, u2], [2.0, 2.4], P)
    atoms.calc = BiofilmCalculator(P)
    i, j, H = atoms.calc.contact_hessians(atoms)["cell_cell"]
    i, j, k, Ji, Jj = atoms.calc.contact_jacobians(atoms)["cell_cell"]
    J = np.concatenate([Ji[0], Jj[0]])
    assert np.all(np.isfinite(H[0]))
    normal = J @ H[0] @ J / (J @ J)
    # differences of step 1e-3 gap: relative error ~1e-6 from the Hertz law's
    # curvature, round-off 1e-16 F / (1e-3 gap) below 1e-4 of k
    assert normal == pytest.approx(k[0] * (J @ J), rel=1e-3)


def test_calculator_contact_hessians_are_the_kernels_pair_by_pair():
    """``BiofilmCalculator.contact_hessians`` in a grown G-I scene: the same
    contacts as ``contact_jacobians`` (atom indices through the cross list's
    subset), and each rod-sphere block the kernel's for that pair alone with
    the parameters of eq. (3)-(4)."""
    atoms, dyn = grown(scenes.embedded, 3, gel_extent=10.0)
    calc = atoms.calc
    hess = calc.contact_hessians(atoms)
    jac = calc.contact_jacobians(atoms)
    for term in ("cell_cell", "cell_gel"):
        assert len(hess[term][0]) > 0
        assert sorted(zip(hess[term][0], hess[term][1])) == \
            sorted(zip(jac[term][0], jac[term][1]))
    x, u = atoms.positions, atoms.arrays["director"]
    h, r = 0.5 * atoms.arrays["length"], atoms.arrays["radius"]
    for a, g, H in zip(*hess["cell_gel"]):
        i, j, Hp = cellgel_hessians(x[[a]], u[[a]], h[[a]], r[[a]], x[[g]], r[[g]],
                                    P.E0, P.Ec, P.Rc, P.gamma_cg, np.array([0, 1]),
                                    np.array([0]), 1e-6)
        np.testing.assert_array_equal(Hp[0], H)


def test_implicit_dynamics_pickles_without_its_factorisations():
    import pickle
    atoms = scenes.embedded(seed=2, gel_extent=10.0, far_field=0.05)
    dyn = ImplicitDynamics(atoms, 30.0, seed=2, ftol=1e-3, growth_speedup=1e3, noise=False)
    dyn.run(3)
    assert dyn._gelop is not None  # SuperLU objects, which do not pickle
    copy = pickle.loads(pickle.dumps(dyn))
    assert copy._gelop is None and dyn._gelop is not None
    dyn.run(2)
    copy.run(2)  # rebuilds the gel operator
    assert copy.get_time() == dyn.get_time()
    # both solve to 1e-3 pN against contact stiffnesses >= 100 pN/um: the
    # states agree to ~1e-5 um per step (the rebuilt preconditioner changes
    # the iterates, not the solution)
    np.testing.assert_allclose(copy.atoms.positions, dyn.atoms.positions, atol=1e-4)
