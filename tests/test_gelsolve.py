"""The gel's elastic operator and the two-grid preconditioner of the implicit solve."""
import numpy as np
import pytest

from asefilm import BiofilmCalculator, scenes
from asefilm.agents import GEL
from asefilm.gelsolve import GelOperator
from asefilm.integrators import ImplicitDynamics

from helpers import assert_columns_are_force_differences


def gel_only(extent=10.0, seed=0, terms=("gel_bonds", "gel_angles")):
    atoms = scenes.embedded(seed=seed, gel_extent=extent)
    calc = atoms.calc
    atoms.calc = BiofilmCalculator(calc.params, gel=calc.gel, terms=terms)
    return atoms


@pytest.mark.parametrize("angles", [True, False])  # the implicit solve takes the bonds only
def test_gel_operator_is_the_hessian_of_the_stress_free_network(angles):
    """At the prepared, stress-free state every bond sits at its rest length
    and every angle at its rest angle, so the Gauss-Newton Hessian is the
    exact one: it equals central differences of the forces."""
    atoms = gel_only(terms=("gel_bonds", "gel_angles") if angles else ("gel_bonds",))
    gel = atoms.calc.gel
    moving = np.flatnonzero((atoms.arrays["species"] == GEL) & ~atoms.arrays["anchored"])
    assert 100 < len(moving) < len(gel.positions)  # anchored members enter as fixed
    op = GelOperator(gel, atoms.positions, moving, drag=1.0, angles=angles)
    G = op.G.toarray()
    np.testing.assert_allclose(G, G.T, rtol=0, atol=1e-12 * np.abs(G).max())
    rng = np.random.default_rng(1)
    assert_columns_are_force_differences(atoms, moving, G,
                                         rng.choice(3 * len(moving), size=60, replace=False))


def test_smoother_blocks_are_each_spheres_own_3x3_block():
    """The block-Jacobi smoother inverts each moving sphere's own diagonal
    block of the operator (a .diagonal() of the pairwise-indexed entries had
    copied the first sphere's block to every sphere)."""
    atoms = gel_only()
    gel = atoms.calc.gel
    moving = np.flatnonzero((atoms.arrays["species"] == GEL) & ~atoms.arrays["anchored"])
    op = GelOperator(gel, atoms.positions, moving, drag=1.0, angles=False)
    G = op.G.toarray()
    want = np.array([G[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(len(moving))])
    np.testing.assert_array_equal(op.blocks, want)
    assert not np.allclose(want, want[0])  # the spheres' blocks differ


def test_gel_operator_on_the_glass_is_the_hessian_of_the_adhered_network():
    """G-II at rest: the bottom layer on the glass at the adhesive
    equilibrium, bonds at their rest lengths.  The operator that the implicit
    solve builds (bonds, plus the glass's normal stiffness on the spheres
    that touch it) equals central differences of the forces of the bonds
    and the gel-substrate term; without the glass's springs it misses them."""
    atoms = scenes.sandwiched(seed=1, gel_extent=(12.0, 12.0, 6.0))
    calc = atoms.calc
    gel = calc.gel
    atoms.calc = BiofilmCalculator(calc.params, gel=gel, terms=("gel_bonds", "gel_substrate"))
    dyn = ImplicitDynamics(atoms, 30.0)
    sysd = dyn._system(30.0, np.zeros((len(atoms), 3)), np.zeros((len(atoms), 3)))
    op = dyn._gel_operator(sysd)
    moving = op.spheres
    z = atoms.positions[moving, 2]
    on = np.flatnonzero(z < gel.params.R_gel)
    assert len(on) > 10  # about 1/3 per um^2 of glass inside the anchors
    G = op.G.toarray()
    x0 = atoms.positions.copy()
    rng = np.random.default_rng(2)
    assert_columns_are_force_differences(
        atoms, moving, G, np.concatenate([3 * rng.choice(on, 10, replace=False) + 2,  # normal,
                                          rng.choice(3 * len(moving), 25, replace=False)]))
    bare = GelOperator(gel, x0, moving, drag=1.0, angles=False).G.toarray()
    k = calc.params
    from asefilm.gel import glass_normal_stiffness
    kz = glass_normal_stiffness(k, gel.params.R_gel)
    np.testing.assert_allclose(np.diag(G - bare)[3 * on + 2], kz, rtol=1e-12)
    # one sphere leaving the glass keeps the operator; more than a tenth of
    # those on it (ImplicitDynamics.GLASS_REBUILD) rebuild it
    n_on = len(dyn._gelop[5])
    # the glass set counted is the operator's own: moving spheres only (the
    # anchored ones by the box's faces lie on the glass too)
    assert np.array_equal(np.sort(dyn._gelop[5]), np.sort(moving[on]))
    assert np.any((atoms.positions[:gel.n_particles, 2] < gel.params.R_gel)
                  & atoms.arrays["anchored"][:gel.n_particles])
    pos = x0.copy()
    pos[moving[on[0]], 2] = gel.params.R_gel + 0.01
    atoms.positions = pos
    assert dyn._gel_operator(sysd) is op
    k = int(ImplicitDynamics.GLASS_REBUILD * n_on) + 1
    assert k <= len(on)
    pos[moving[on[:k]], 2] = gel.params.R_gel + 0.01
    atoms.positions = pos
    rebuilt = dyn._gel_operator(sysd)
    assert rebuilt is not op and len(dyn._gelop[5]) == n_on - k


def test_gel_operator_assembles_the_angles_in_chunks_as_in_one_pass(monkeypatch):
    """The angles' Gauss-Newton terms summed chunk by chunk (ANGLE_CHUNK,
    here forced to 500 so that the network's thousands of angles take many
    chunks) give the operator of one pass over them all, to round-off."""
    import scipy.sparse as sp

    import asefilm.gelsolve as gs
    atoms = gel_only()
    gel = atoms.calc.gel
    moving = np.flatnonzero((atoms.arrays["species"] == GEL) & ~atoms.arrays["anchored"])
    one = GelOperator(gel, atoms.positions, moving, drag=1.0, angles=True).G
    monkeypatch.setattr(gs, "ANGLE_CHUNK", 500)
    assert len(gel.angles) > 10 * 500
    many = GelOperator(gel, atoms.positions, moving, drag=1.0, angles=True).G
    n = len(atoms)
    loc = np.full(n, -1)
    loc[moving] = 3 * np.arange(len(moving))
    near = np.zeros(n, bool)
    near[moving] = True
    r, c, v = [], [], []
    gs.gel_gn_terms(gel, atoms.positions, loc, near, r, c, v, bonds=True, angles=True)
    ref = sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                        shape=one.shape)
    scale = abs(ref).max()
    for G in (one, many):
        assert abs(G - ref).max() <= 1e-13 * scale
    assert abs(many - one).max() <= 1e-13 * scale and many.nnz == ref.nnz


def test_coarse_space_reproduces_linear_displacements():
    """Trilinear interpolation is exact for affine fields, so the coarse
    space holds every rigid translation and every uniform strain."""
    atoms = gel_only(12.0)
    gel = atoms.calc.gel
    moving = np.flatnonzero(~atoms.arrays["anchored"][:gel.n_particles])
    op = GelOperator(gel, atoms.positions, moving, drag=1.0)
    xs = atoms.positions[moving]
    # nodal values of u(x) = b + B x: least squares on the spheres (exact if representable)
    B = np.array([[0.1, -0.3, 0.2], [0.05, 0.4, -0.1], [0.3, 0.0, -0.2]])
    b = np.array([0.5, -1.0, 2.0])
    u = (xs @ B.T + b).ravel()
    coef, *_ = np.linalg.lstsq(op.P.toarray(), u, rcond=None)
    np.testing.assert_allclose(op.P @ coef, u, atol=1e-10)
    assert op.ncoarse < len(moving) / 4  # a coarse space, not a copy


def scene_at(ncells, preconditioner, **kw):
    atoms = scenes.embedded(seed=3, gel_extent=10.0, E_gel=1e5, **kw)
    dyn = ImplicitDynamics(atoms, 30.0, seed=3, ftol=1e-3, growth_speedup=1e3,
                           preconditioner=preconditioner)
    dyn.run_until(n_cells=ncells)
    return atoms, dyn


@pytest.fixture(scope="module")
def grown3():
    return scene_at(3, "multigrid")


@pytest.mark.parametrize("coarse", ["stiffness", "exclude", "none"])
@pytest.mark.parametrize("combine", ["additive", "multiplicative"])
def test_two_grid_is_a_symmetric_positive_definite_operator(combine, coarse, grown3,
                                                            monkeypatch):
    """L-BFGS needs its initial inverse Hessian symmetric positive definite:
    the cycle (smoothing, coarse correction, smoothing) is, with the damping
    from the power iteration, and so is the additive ``w S + C``, whatever
    the coarse correction knows of the contacts."""
    monkeypatch.setattr(ImplicitDynamics, "TWO_GRID", combine)
    monkeypatch.setattr(ImplicitDynamics, "COARSE_CONTACTS", coarse)
    atoms, dyn = grown3
    dyn._gelop = None  # the multiplicative cycle's damping is the operator's
    dt = dyn.dt
    sysd = dyn._system(dt, *dyn._noise())
    s = np.sqrt(sysd["diag"] / dt + dyn._stiffness_diagonal(sysd))
    jac = atoms.calc.contact_jacobians(atoms)
    assert len(jac["cell_cell"][0]) and len(jac["cell_gel"][0])  # a test of something
    precond = dyn._contact_preconditioner(sysd, s, dt)
    n = len(s)
    M = np.empty((n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = 1.0
        precond(e)
        M[:, k] = e
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-9 * np.abs(M).max())
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_coarse_operator_with_contacts_is_the_galerkin_operator():
    """``coarse_with`` factorises ``P^T (G + drag/dt + K_c) P`` with the 3x3
    contact blocks ``K_c`` on their spheres (a sphere that does not move is
    left out), against the dense product."""
    atoms = gel_only()
    gel = atoms.calc.gel
    anch = atoms.arrays["anchored"][:gel.n_particles]
    spheres = np.flatnonzero(~anch)
    op = GelOperator(atoms.calc.network_parts(anch)["active"], atoms.positions, spheres, 2.0,
                     angles=False)
    rng = np.random.default_rng(7)
    # contacts on moving spheres (one sphere twice) and one on an anchored sphere
    some = rng.choice(spheres, 6, replace=False)
    held = np.concatenate([some, some[:1], spheres[:1], np.flatnonzero(anch)[:1]])
    B = rng.standard_normal((len(held), 3, 3))
    # contacts as stiff as the gel's bonds on a sphere
    K = op.G.diagonal().mean() * np.einsum("mij,mkj->mik", B, B)
    dt = 0.5
    Kc = np.zeros((3 * op.ng, 3 * op.ng))
    where = {a: k for k, a in enumerate(spheres)}
    for a, Kb in zip(held, K):
        if a in where:
            k = 3 * where[a]
            Kc[k:k + 3, k:k + 3] += Kb
    P = op.P.toarray()
    A = P.T @ (op.G.toarray() + (op.drag / dt) * np.eye(3 * op.ng) + Kc) @ P
    b = rng.standard_normal(A.shape[0])

    def close(F, A):
        # the factorisation's shift of 1e-10 max(diag) moves the solution by
        # about 1e-10 max(diag)/lambda_min relative
        w = np.linalg.eigvalsh(A)
        x = np.linalg.solve(A, b)
        tol = 10 * 1e-10 * A.diagonal().max() / w[0] + 1e-12
        np.testing.assert_allclose(F.solve(b), x, rtol=0, atol=tol * np.abs(x).max())

    close(op.coarse_with(dt, held, K), A)
    # without the contacts it is the cached operator of the step
    A0 = P.T @ (op.G.toarray() + (op.drag / dt) * np.eye(3 * op.ng)) @ P
    close(op.at_step(dt)[0], A0)
    assert np.abs(np.linalg.solve(A, b) - np.linalg.solve(A0, b)).max() > 1e-3 * \
        np.abs(np.linalg.solve(A0, b)).max()  # the contacts matter


def test_singular_coarse_operator_gives_the_pseudo_inverse_correction():
    """Where the interpolation is rank deficient (coarse nodes whose spheres
    lie on a plane) the coarse operator ``P^T M P`` is singular; the
    prolongated correction ``P A^-1 P^T r`` is still that of the
    pseudo-inverse (without the shift the LU's round-off along the null
    vector gave an error of order one)."""
    import scipy.sparse as sp
    from asefilm import gelsolve
    rng = np.random.default_rng(2)
    n, m = 40, 12
    P = rng.standard_normal((n, m))
    P[:, -1] = P[:, 0] - 2.0 * P[:, 1]  # one null vector of P
    B = rng.standard_normal((n, n))
    M = B @ B.T + n * np.eye(n)
    A = P.T @ M @ P
    r = rng.standard_normal(n)
    want = P @ np.linalg.pinv(A) @ P.T @ r
    got = P @ gelsolve.factorise(sp.csr_matrix(A)).solve(P.T @ r)
    assert np.all(np.isfinite(got))
    # the shift over the smallest non-zero eigenvalue
    lam = np.linalg.eigvalsh(A)[1]
    tol = 10 * gelsolve.COARSE_SHIFT * A.diagonal().max() / lam
    np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.abs(want).max())


def test_coarse_correction_holds_the_contacts_in_a_soft_gel(monkeypatch):
    """In a soft gel the cells' contacts are far stiffer than the gel around
    the spheres they touch.  A coarse correction of the gel alone moves those
    spheres as if the gel alone held them, and the preconditioned Hessian's
    largest eigenvalue is several times one (a quasi-Newton step too long
    along that mode: a line search on every iteration); with the contacts'
    stiffness in the coarse operator it is smaller (measured at dt = 30 s,
    seed 3: 2.5 against 5.3; 2.5 against 13 in the 3-cell state that the
    solve reached while its contact block held the gel's bond angles, so the
    ratio is the state's; with or without those angles at this state the
    largest eigenvalues agree to 0.2 %)."""
    atoms = scenes.embedded(seed=3, gel_extent=10.0, E_gel=300.0)
    dyn = ImplicitDynamics(atoms, 30.0, seed=3, ftol=1e-2, growth_speedup=1e3)
    dyn.run_until(n_cells=3)
    top = {}
    for coarse in ("stiffness", "none"):
        monkeypatch.setattr(ImplicitDynamics, "COARSE_CONTACTS", coarse)
        top[coarse] = dyn.preconditioned_spectrum(30.0)[1]
    assert top["stiffness"] < 3.0
    assert top["none"] > 1.5 * top["stiffness"]


def test_multigrid_reaches_the_steps_of_the_contact_block_in_fewer_evaluations():
    out = {pc: scene_at(3, pc) for pc in ("multigrid", "contacts")}
    (a1, d1), (a2, d2) = out["multigrid"], out["contacts"]
    # the same horizon: the step before a division ends 1e-9 of itself short
    # of it (ImplicitDynamics.step), so runs whose steps differ (the aimed
    # steps follow the largest moves, which differ by ~1e-4) agree to 1e-9 of
    # a step of at most 30 s
    assert d1.get_time() == pytest.approx(d2.get_time(), rel=0, abs=1e-9 * 30.0)
    # both solve each step to 1e-3 pN against stiffnesses >= 100 pN/um
    # (as test_preconditioner: ~1e-5 um per step over ~100 steps)
    np.testing.assert_allclose(a1.positions, a2.positions, atol=2e-3)
    # the gel's long-range response is what the contact block leaves to L-BFGS
    assert d1.nevaluations < 0.7 * d2.nevaluations


def test_multigrid_operator_follows_the_moving_set():
    """With a frozen far field the operator covers the moving spheres only and
    is rebuilt when the active region releases more."""
    atoms = scenes.embedded(seed=3, gel_extent=16.0, E_gel=1e5, far_field=0.05)
    dyn = ImplicitDynamics(atoms, 30.0, seed=3, ftol=1e-2, growth_speedup=1e3,
                           preconditioner="multigrid")
    dyn.run_until(n_cells=2)
    op = dyn._gelop[3]
    moving = np.flatnonzero(~atoms.arrays["anchored"][:atoms.calc.gel.n_particles])
    np.testing.assert_array_equal(op.spheres, moving)
    assert len(moving) < atoms.calc.gel.n_particles


@pytest.mark.parametrize("bonds,angles", [(True, True), (True, False), (False, True)])
def test_compiled_gauss_newton_entries_match_the_numpy_reference(bonds, angles):
    """The compiled assembly of the gel's Gauss-Newton entries gives the
    matrix of the per-group numpy original, on a strained network with a
    part of the spheres near (the others fixed), including nearly straight
    angles (the sin bound)."""
    import scipy.sparse as sp
    from asefilm.gelsolve import gel_gn_terms
    from asefilm.reference_confinement import gel_gn_reference
    import dataclasses
    atoms = gel_only()
    rng = np.random.default_rng(4)
    gel = atoms.calc.gel
    # stiffnesses that differ per term, so that each term must take its own
    gel = dataclasses.replace(gel, k_bond=gel.k_bond * rng.uniform(0.5, 2.0, len(gel.bonds)),
                              k_angle=gel.k_angle * rng.uniform(0.5, 2.0, len(gel.angles)))
    x = atoms.positions + 0.05 * rng.standard_normal(atoms.positions.shape)
    a = gel.angles[0]
    x[a[2]] = 2 * x[a[1]] - x[a[0]]  # one straight angle
    near = rng.random(len(x)) < 0.3
    near[a[1]] = True  # its vertex near: the straight angle enters
    loc = np.full(len(x), -1)
    loc[near] = 3 * np.arange(int(near.sum()))
    n = 3 * int(near.sum())
    mats = []
    for fn in (gel_gn_terms, gel_gn_reference):
        rows, cols, vals = [], [], []
        fn(gel, x, loc, near, rows, cols, vals, bonds=bonds, angles=angles)
        mats.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                          np.concatenate(cols))),
                                  shape=(n, n)).toarray())
    assert np.abs(mats[1]).max() > 0
    np.testing.assert_allclose(mats[0], mats[1], rtol=0, atol=1e-12 * np.abs(mats[1]).max())


def test_spd_lu_is_backward_stable_on_a_badly_scaled_spd_matrix():
    """The symmetric-mode factorisation (diagonal pivots, one ordering of
    rows and columns) of a sparse SPD matrix ``D B B^T D`` with ``D``
    spanning eight decades, like the contact block's friction and contact
    stiffnesses side by side, solves to a componentwise backward error
    ``max |A x - b| / (|A| |x| + |b|)`` of a few ulps (measured 2.1e-16;
    SuperLU's default, COLAMD with partial pivoting, gave 1.1e-13 here); and
    on a well-conditioned one (condition number 218) to the forward error
    that its condition number allows."""
    import scipy.sparse as sp
    from asefilm import gelsolve
    rng = np.random.default_rng(4)
    n = 300
    B = sp.random(n, n, density=0.02, random_state=5) + sp.identity(n)
    D = sp.diags(10.0 ** rng.uniform(-3, 5, n))
    A = (D @ B @ B.T @ D).tocsc()
    b = rng.standard_normal(n)
    x = gelsolve.spd_lu(A).solve(b)
    backward = np.abs(A @ x - b) / (abs(A) @ np.abs(x) + np.abs(b))
    assert backward.max() < 1e-14
    A1 = (B @ B.T + 0.1 * sp.identity(n)).tocsc()
    want = np.linalg.solve(A1.toarray(), b)
    cond = np.linalg.cond(A1.toarray())
    assert cond < 1e3
    np.testing.assert_allclose(gelsolve.spd_lu(A1).solve(b), want, rtol=0,
                               atol=10 * cond * np.finfo(float).eps * np.abs(want).max())
