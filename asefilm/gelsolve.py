r"""The gel's elastic operator and a two-grid preconditioner for it.

In a quasi-static step (:class:`asefilm.integrators.ImplicitDynamics`) the
gel around a biofilm is an elastic body loaded at the cells' surface: its
drag ``c eta_gel/dt`` is 1e-2..1e-5 of its bond stiffness, so each solve is
a static elasticity problem over every moving sphere.  Its condition number
grows like ``(b/h)^2`` (``b`` the moving region, ``h`` the spacing), and a
diagonal-scaled L-BFGS needs iterations in proportion to ``b/h``.

:class:`GelOperator` holds the Gauss-Newton Hessian of the network's bonds
(``k_r n n^T``) and angles (``k_zeta grad(zeta) grad(zeta)^T``) over the
moving spheres (members that are anchored enter as fixed), assembled once per
moving set at the positions of that moment (the implicit solve takes the
bonds only: the angles add 14 % to the modulus but triple the operator's
entries, and leaving them out cost no evaluations in the measurement quoted
in :class:`asefilm.integrators.ImplicitDynamics`): the strains of a growing biofilm
are small, so the operator of a deformed gel differs little, and the L-BFGS
pairs correct what it misses.  On top of it a coarse space of trilinear
interpolation from a regular grid of spacing ``H`` (:data:`COARSE_SPACING`
gel spacings) carries the smooth, long-range part of the response, with the
Galerkin coarse operator ``P^T (G + D/dt) P`` factorised (:func:`factorise`;
the implicit solve adds the stiffness of the cells' contacts on the spheres
they touch, :meth:`GelOperator.coarse_with`).

The preconditioner of the solve (``ImplicitDynamics(preconditioner="multigrid")``)
combines a block-Jacobi sweep ``S`` (the cells and the gel spheres touching
them as one block, inverted exactly; a 3x3 block per other sphere) with the
coarse correction ``C = P (P^T A P)^-1 P^T``.  By default
(``ImplicitDynamics.TWO_GRID = "additive"``) it is ``w S + C``: one sweep and
one coarse solve per application, no product with the operator, symmetric
positive definite as a sum of such operators.  ``"multiplicative"`` is the
symmetric two-grid cycle: a damped sweep, the coarse correction of the
residual, and the same sweep again, also symmetric positive definite (the
damping ``omega`` keeps the sweep convergent: ``omega <
2/lambda_max(S^-1 A)``, estimated by power iteration), and dearer per
application (two sweeps and two operator products; the additive form took
20 % less wall time for about the same evaluations, README).  Either is a
valid initial inverse Hessian for L-BFGS.
"""
from __future__ import annotations

import numpy as np

__all__ = ["GelOperator", "COARSE_SPACING", "gel_gn_terms", "spd_lu"]

#: coarse grid spacing in gel spacings (measured, see ImplicitDynamics)
COARSE_SPACING = 3.0

#: bond angles per chunk when :class:`GelOperator` assembles their
#: Gauss-Newton terms (memory: 81 COO entries of 24 bytes per angle)
ANGLE_CHUNK = 25_000


def outer_coo(terms, k, rows, cols, vals):
    """Append the COO entries of ``sum_c k_c J_c J_c^T``.

    ``terms`` is ``[(first local unknown (M,), J (M, w)), ...]``, one entry per
    member of the term; a member whose first unknown is -1 (fixed) is left out.
    """
    for la, Ja in terms:
        for lb, Jb in terms:
            ok = (la >= 0) & (lb >= 0)
            if not ok.any():
                continue
            wa, wb = Ja.shape[1], Jb.shape[1]
            ra = la[ok, None] + np.arange(wa)
            rb = lb[ok, None] + np.arange(wb)
            rows.append(np.repeat(ra, wb, axis=1).ravel())
            cols.append(np.tile(rb, (1, wa)).ravel())
            vals.append((k[ok, None, None] * Ja[ok, :, None] * Jb[ok, None, :]).ravel())


def blocks_coo(firsts, H, rows, cols, vals):
    """Append the COO entries of ``sum_c H_c``, ``H`` (M, w, w) over the
    members' unknowns: ``firsts`` is ``[(first local unknown (M,), width), ...]``
    in the order of ``H``'s rows; a member whose first unknown is -1 (fixed)
    is left out (its rows and columns dropped)."""
    idx = []
    for la, w in firsts:
        idx.append(np.where(la[:, None] >= 0, la[:, None] + np.arange(w), -1))
    idx = np.concatenate(idx, axis=1)  # (M, w)
    ok = (idx[:, :, None] >= 0) & (idx[:, None, :] >= 0)
    r = np.broadcast_to(idx[:, :, None], H.shape)
    c = np.broadcast_to(idx[:, None, :], H.shape)
    rows.append(r[ok])
    cols.append(c[ok])
    vals.append(H[ok])


def gel_gn_terms(net, x, loc, near, rows, cols, vals, *, bonds=True, angles=True):
    """Gauss-Newton entries of the gel's bonds and angles with a member in ``near``.

    ``loc`` maps a particle to its first local unknown; members outside
    ``near`` enter as fixed.  Straight angles are bounded (``sin zeta >= 1e-3``).
    One compiled pass (:func:`asefilm.kernels.gel.gel_gn_coo`; the numpy
    original is :func:`asefilm.reference_confinement.gel_gn_reference`).
    """
    from .kernels.gel import gel_gn_coo
    do_b = bool(bonds) and len(net.bonds) > 0
    do_a = bool(angles) and len(net.angles) > 0
    if not (do_b or do_a):
        return
    r, c, v = gel_gn_coo(np.ascontiguousarray(net.bonds, np.int64).reshape(-1, 2),
                         np.ascontiguousarray(net.k_bond, float),
                         np.ascontiguousarray(net.angles, np.int64).reshape(-1, 3),
                         np.ascontiguousarray(np.broadcast_to(net.k_angle, (len(net.angles),)),
                                              float),
                         np.ascontiguousarray(x, float), np.ascontiguousarray(loc, np.int64),
                         np.ascontiguousarray(near, bool), do_b, do_a)
    if len(r):
        rows.append(r)
        cols.append(c)
        vals.append(v)


#: the coarse operator's diagonal shift, relative to its largest diagonal entry
#: (see :func:`factorise`)
COARSE_SHIFT = 1e-10


def spd_lu(A):
    """Sparse LU (``solve(b)``) of a symmetric positive definite matrix.

    SuperLU in its symmetric mode: a minimum-degree ordering of ``A + A^T``
    applied to rows and columns alike, and the diagonal taken as pivot (no
    row exchanges, which an SPD matrix does not need: ``L D L^T`` without
    pivoting is backward stable for it; SuperLU still forms ``L U``).
    Against the default (column ordering COLAMD, partial pivoting), measured
    on the implicit solve's matrices of a 30 um G-I box in a 300 Pa gel at
    100 cells: the contact block (2,943 unknowns, 319,671 entries, with the
    gel's bond angles in it, see ``ImplicitDynamics.BLOCK_ANGLES``) 209 ms
    against 442 ms and 2.4 against 3.3 million entries in the factors; the
    coarse operator (1,110 unknowns, 210,222 entries) 31.5 against 59.8 ms;
    each solve 1.4x faster.
    """
    import scipy.sparse.linalg as spla
    return spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options=dict(SymmetricMode=True))


def factorise(A):
    """A sparse LU factor (``solve(b)``) of the coarse operator ``A``
    (symmetric positive semi-definite), by :func:`spd_lu`.

    The coarse operator ``P^T M P`` is singular where the interpolation
    ``P`` is (coarse nodes whose spheres lie on a plane), and its LU then
    returns round-off along the null vectors ``v`` (``P v = 0``) that the
    prolongation does not remove (tested).  So ``A + COARSE_SHIFT max(diag
    A) I`` is factorised: the solution's part along ``v`` is then the
    round-off of ``v . P^T r = 0`` over the shift, which ``P`` multiplies by
    its own round-off, and every other part changes by about the shift over
    the eigenvalue.  (A dense Cholesky was 4x faster at 741 unknowns with
    one BLAS thread, and 10-100x slower with the threaded BLAS on two busy
    cores, so it is not used.)
    """
    import scipy.sparse as sp
    shift = COARSE_SHIFT * max(float(A.diagonal().max()), 1e-300)
    return spd_lu(A + shift * sp.identity(A.shape[0], format="csc"))


class GelOperator:
    """The moving gel's Gauss-Newton Hessian and its coarse space.

    Parameters
    ----------
    net : GelNetwork
        The network's terms with a moving member.
    x : (N, 3) array
        Positions of every agent (um); gel spheres are ``0 .. G-1``.
    spheres : (ng,) int array
        The moving gel spheres (atom indices).
    drag : float, pN s/um
        Drag per sphere (``c_gel eta_gel``).
    bonds, angles : bool
        Whether the calculator evaluates these terms.
    coarse_spacing : float
        ``H`` in gel spacings.
    springs : ((nb,) int array, (nb,) float array), optional
        Isotropic springs ``k_i`` on spheres ``i`` (atom indices, pN/um): the
        :class:`asefilm.gel.ElasticBoundary`; those not moving are ignored.
    normal : ((nz,) int array, (nz,) float array), optional
        Springs ``k_i`` along ``z`` only on spheres ``i`` (pN/um): the
        glass's contact stiffness on the spheres that touch it (G-II);
        those not moving are ignored.
    """

    def __init__(self, net, x, spheres, drag, *, bonds=True, angles=True,
                 coarse_spacing=COARSE_SPACING, springs=None, normal=None):
        import scipy.sparse as sp
        self.spheres = np.asarray(spheres, np.int64)
        ng = len(self.spheres)
        self.ng = ng
        self.drag = float(drag)
        n = max(len(x), net.n_particles)
        loc = np.full(n, -1)
        loc[self.spheres] = 3 * np.arange(ng)
        near = np.zeros(n, bool)
        near[self.spheres] = True
        rows, cols, vals = [], [], []
        n3 = 3 * ng
        G = sp.csr_matrix((n3, n3))
        gel_gn_terms(net, x, loc, near, rows, cols, vals, bonds=bonds, angles=False)
        if angles and len(net.angles):
            # the angles in chunks, each summed into G at once: their COO
            # entries (81 per angle, most of them duplicates) would otherwise
            # all be held together (27 million for 12,000 spheres, 2 GB)
            from types import SimpleNamespace
            ka = np.broadcast_to(np.asarray(net.k_angle, float), (len(net.angles),))
            for a0 in range(0, len(net.angles), ANGLE_CHUNK):
                part = SimpleNamespace(bonds=np.zeros((0, 2), np.int64), k_bond=np.zeros(0),
                                       angles=net.angles[a0:a0 + ANGLE_CHUNK],
                                       k_angle=ka[a0:a0 + ANGLE_CHUNK])
                r, c, v = [], [], []
                gel_gn_terms(part, x, loc, near, r, c, v, bonds=False, angles=True)
                if r:
                    G = G + sp.csr_matrix((np.concatenate(v), (np.concatenate(r),
                                                               np.concatenate(c))),
                                          shape=(n3, n3))
        if springs is not None:
            si, sk = (np.asarray(v) for v in springs)
            ok = loc[si] >= 0
            for a in range(3):
                rows.append(loc[si[ok]] + a)
                cols.append(loc[si[ok]] + a)
                vals.append(np.asarray(sk[ok], float))
        if normal is not None:
            zi, zk = (np.asarray(v) for v in normal)
            ok = loc[zi] >= 0
            rows.append(loc[zi[ok]] + 2)
            cols.append(loc[zi[ok]] + 2)
            vals.append(np.asarray(zk[ok], float))
        if rows:
            G = G + sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                          np.concatenate(cols))),
                                  shape=(n3, n3))
        G.sum_duplicates()
        self.G = G
        # 3x3 diagonal blocks of the elastic part
        d = np.arange(3 * ng)
        blk = np.zeros((ng, 3, 3))
        for a in range(3):
            for b in range(3):
                # pairwise fancy indexing: element (3i + a, 3i + b) of each
                # sphere i (a .diagonal() here kept the first sphere's only)
                blk[:, a, b] = np.asarray(G[d[a::3], d[b::3]]).ravel()
        self.blocks = blk
        # coarse space: trilinear interpolation from a regular grid
        H = float(coarse_spacing) * net.params.spacing
        xs = x[self.spheres]
        lo = xs.min(axis=0) - 1e-9 if ng else np.zeros(3)
        f = (xs - lo) / H
        i0 = np.floor(f).astype(np.int64)
        t = f - i0
        dims = i0.max(axis=0) + 2 if ng else np.ones(3, np.int64)
        prow, pcol, pval = [], [], []
        for cx in (0, 1):
            for cy in (0, 1):
                for cz in (0, 1):
                    w = (np.where(cx, t[:, 0], 1 - t[:, 0]) * np.where(cy, t[:, 1], 1 - t[:, 1])
                         * np.where(cz, t[:, 2], 1 - t[:, 2]))
                    node = ((i0[:, 0] + cx) * dims[1] + i0[:, 1] + cy) * dims[2] + i0[:, 2] + cz
                    prow.append(np.arange(ng))
                    pcol.append(node)
                    pval.append(w)
        Pw = sp.csr_matrix((np.concatenate(pval), (np.concatenate(prow), np.concatenate(pcol))),
                           shape=(ng, int(np.prod(dims))))
        Pw.eliminate_zeros()
        used = np.flatnonzero(np.asarray(abs(Pw).sum(axis=0)).ravel() > 0)
        Pw = Pw[:, used].tocsr()
        self.ncoarse = len(used)
        self.P = sp.kron(Pw, sp.identity(3), format="csr")
        self.PT = self.P.T.tocsr()
        self._PGP = (self.PT @ G @ self.P).tocsc()
        self._PP = (self.PT @ self.P).tocsc()
        self._coarse = {}
        #: damping of the smoothing sweep (set by the solve at its first use,
        #: ``0.9/lambda_max(S^-1 A)`` by power iteration)
        self.omega = None

    def at_step(self, dt):
        """``(coarse, binv)`` for a step ``dt`` (cached per ``dt``): the
        factorised coarse operator ``P^T (G + drag/dt) P`` and the inverses
        (ng, 3, 3) of the 3x3 diagonal blocks of ``G + drag/dt``."""
        out = self._coarse.pop(dt, None)
        if out is not None:
            self._coarse[dt] = out  # the most recently used last
        else:
            if len(self._coarse) >= 16:  # the least recently used out (a halving cascade
                del self._coarse[next(iter(self._coarse))]  # visits ~15 steps)
            sg = self.drag / dt
            out = self._coarse[dt] = (factorise(self._PGP + sg * self._PP),
                                      np.linalg.inv(self.blocks + sg * np.eye(3)))
        return out

    def coarse_with(self, dt, spheres, K):
        """The factorised coarse operator ``P^T (G + drag/dt + K_c) P`` for a
        step ``dt``, ``K_c`` the 3x3 blocks ``K`` (M, 3, 3) added on the atoms
        ``spheres`` (M,) (those not moving are left out): the stiffness of
        the contacts that hold them.  Not cached (the contacts change with
        every solve)."""
        import scipy.sparse as sp
        spheres = np.asarray(spheres, np.int64)
        loc = np.full(max(int(spheres.max(initial=-1)), int(self.spheres.max(initial=-1))) + 1,
                      -1)
        loc[self.spheres] = 3 * np.arange(self.ng)
        rows, cols, vals = [], [], []
        blocks_coo([(loc[spheres], 3)], np.asarray(K, float), rows, cols, vals)
        n = 3 * self.ng
        Kc = sp.csr_matrix((vals[0], (rows[0], cols[0])), shape=(n, n))
        return factorise(self._PGP + (self.drag / dt) * self._PP + (self.PT @ Kc @ self.P))
