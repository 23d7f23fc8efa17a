"""Array functions behind the analysis classes: stress invariants, principal
stresses, Q-tensors, cylindrical coordinates, ellipsoids, bipolar order.

These take and return plain arrays (no Universe, no file) and assume valid
input; the analysis classes validate once at their entry point. Units: um for
lengths, Pa for stresses, s for times.

Conventions (used by the whole package):

- stress is positive in tension;
- pressure ``p = -tr(sigma)/3`` (compression gives ``p > 0``);
- deviatoric stress ``tau = sigma + p I``;
- equivalent shear stress ``tau_eq = sqrt(2 tau:tau / 3)`` as printed in the
  paper; the von Mises stress ``sqrt(3 tau:tau / 2)`` is 3/2 of it;
- principal stresses ordered ``sigma1 >= sigma2 >= sigma3`` (under compression
  ``0 >= sigma1``: sigma1 is the least compressive), ``n1`` the unit
  eigenvector of sigma1;
- ``alpha = |n1 . n_c|``, ``alpha_sigma = (sigma1 - sigma2)/(sigma1 - sigma3)``.
"""
import numpy as np

#: relative tolerance below which ``sigma1 - sigma3`` counts as zero (a few
#: float64 round-offs of the eigenvalue solver, relative to max |sigma_i|)
DEGENERATE_RTOL = 64 * np.finfo(float).eps

SQRT_2_3 = np.sqrt(2.0 / 3.0)


# ----------------------------------------------------------------------------
# stress
def symmetrise(sigma):
    """(..., 3, 3) -> (sigma + sigma^T)/2."""
    return 0.5 * (sigma + np.swapaxes(sigma, -1, -2))


def pressure(sigma):
    """Hydrostatic pressure ``p = -tr(sigma)/3``, Pa, shape (...)."""
    return -np.trace(sigma, axis1=-2, axis2=-1) / 3.0


def deviatoric(sigma):
    """Deviatoric stress ``tau = sigma + p I``, Pa, shape (..., 3, 3)."""
    p = pressure(sigma)
    return sigma + p[..., None, None] * np.eye(3)


def tau_eq(sigma):
    """Equivalent shear stress ``sqrt(2 tau:tau/3)``, Pa (paper definition)."""
    tau = deviatoric(symmetrise(sigma))
    return np.sqrt(2.0 / 3.0 * np.einsum("...ij,...ij->...", tau, tau))


def von_mises(sigma):
    """Von Mises stress ``sqrt(3 tau:tau/2) = 1.5 tau_eq``, Pa."""
    tau = deviatoric(symmetrise(sigma))
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", tau, tau))


def _fix_sign(vectors):
    """Sign convention for eigenvectors (..., 3): largest |component| positive."""
    k = np.argmax(np.abs(vectors), axis=-1)
    s = np.take_along_axis(vectors, k[..., None], axis=-1)
    return vectors * np.where(s < 0, -1.0, 1.0)


def principal(sigma):
    """Principal stresses and directions of the symmetrised stress.

    Parameters
    ----------
    sigma : (..., 3, 3) float, Pa

    Returns
    -------
    values : (..., 3) float, Pa
        ``sigma1 >= sigma2 >= sigma3``.
    vectors : (..., 3, 3) float
        ``vectors[..., k]`` is the unit eigenvector of ``values[..., k]``, its
        largest component made positive.
    """
    sig = symmetrise(np.asarray(sigma, dtype=float))
    bad = ~np.all(np.isfinite(sig), axis=(-2, -1))
    if np.any(bad):  # NaN principal values and directions, not a LinAlgError
        sig = np.where(bad[..., None, None], 0.0, sig)
    w, v = np.linalg.eigh(sig)
    w = w[..., ::-1]
    v = v[..., ::-1]
    v = np.swapaxes(_fix_sign(np.swapaxes(v, -1, -2)), -1, -2)
    if np.any(bad):
        w = np.where(bad[..., None], np.nan, w)
        v = np.where(bad[..., None, None], np.nan, v)
    return w, v


def n1_defined(values):
    """Where the direction n1 of the largest principal stress is defined:
    ``sigma1 - sigma2 > DEGENERATE_RTOL * max|sigma_i|`` (else any direction
    in the plane of sigma1 and sigma2 is one, zero stress included)."""
    scale = np.max(np.abs(values), axis=-1)
    return (values[..., 0] - values[..., 1]) > DEGENERATE_RTOL * scale


def alpha(values, vectors, director):
    """``alpha = |n1 . n_c|`` per cell, NaN where n1 is not defined
    (:func:`n1_defined`) or the stress is not finite."""
    al = alignment(vectors[..., :, 0], director)
    return np.where(n1_defined(values), al, np.nan)


def alpha_sigma(values):
    """Stress anisotropy ``(sigma1 - sigma2)/(sigma1 - sigma3)``; NaN where
    ``sigma1 - sigma3 <= DEGENERATE_RTOL * max|sigma_i|`` (isotropic)."""
    d13 = values[..., 0] - values[..., 2]
    scale = np.max(np.abs(values), axis=-1)
    ok = d13 > DEGENERATE_RTOL * scale
    out = np.full(d13.shape, np.nan)
    np.divide(values[..., 0] - values[..., 1], d13, out=out, where=ok)
    return out


def alignment(n1, director):
    """``alpha = |n1 . n_c|`` for unit vectors (..., 3)."""
    return np.abs(np.einsum("...i,...i->...", n1, director))


# ----------------------------------------------------------------------------
# nematic order
def q_tensor(director):
    """Per-cell ``Q = (3 n n - I)/2`` for unit directors (N, 3) -> (N, 3, 3)."""
    return 1.5 * director[:, :, None] * director[:, None, :] - 0.5 * np.eye(3)


def nematic_from_q(qmean):
    """Largest eigenvalue and its eigenvector of (..., 3, 3) mean Q tensors.

    Returns ``S`` (...) and ``director`` (..., 3) (largest component
    positive); NaN where the input is NaN.
    """
    q = np.asarray(qmean, dtype=float)
    bad = ~np.all(np.isfinite(q), axis=(-1, -2))
    qq = np.where(bad[..., None, None], 0.0, q)
    w, v = np.linalg.eigh(symmetrise(qq))
    s = w[..., -1]
    d = _fix_sign(v[..., :, -1])
    s = np.where(bad, np.nan, s)
    d = np.where(bad[..., None], np.nan, d)
    return s, d


# ----------------------------------------------------------------------------
# geometry
def axis_basis(axis):
    """Orthonormal basis (3, 3) whose columns are e1, e2, axis (right-handed)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    trial = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = trial - a * (trial @ a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return np.stack([e1, e2, a], axis=1)


def cylindrical(x, centre, basis):
    """Cylindrical coordinates ``r, theta (in [0, 2 pi)), z`` (um, rad, um)
    of points (N, 3) about the axis ``basis[:, 2]`` through ``centre``."""
    u = (x - centre) @ basis
    r = np.hypot(u[:, 0], u[:, 1])
    theta = np.mod(np.arctan2(u[:, 1], u[:, 0]), 2 * np.pi)
    return r, theta, u[:, 2]


def to_cylindrical_components(q, theta, basis):
    """Azimuthal projection ``Q_p = R^T Q' R`` of tensors (N, 3, 3).

    ``Q' = B^T Q B`` are the components in the axis frame ``B = basis`` and
    ``R`` the rotation about the axis by ``theta`` (N,); the result holds the
    components in the local ``(e_r, e_theta, e_z)`` frame, so that an
    axisymmetric field is the same at every angle.
    """
    qa = np.einsum("ji,njk,kl->nil", basis, q, basis)
    c, s = np.cos(theta), np.sin(theta)
    rot = np.zeros((len(theta), 3, 3))
    rot[:, 0, 0] = c
    rot[:, 0, 1] = -s
    rot[:, 1, 0] = s
    rot[:, 1, 1] = c
    rot[:, 2, 2] = 1.0
    return np.einsum("nji,njk,nkl->nil", rot, qa, rot)


def cell_volume(radius, length):
    """Spherocylinder volume ``pi R^2 (4R/3 + L)``, um^3."""
    return np.pi * radius**2 * (4.0 * radius / 3.0 + length)


def mirror_substrate(x, director):
    """Cells and their mirror images in the substrate plane z = 0."""
    xm = x * np.array([1.0, 1.0, -1.0])
    nm = director * np.array([1.0, 1.0, -1.0])
    return np.concatenate([x, xm]), np.concatenate([director, nm])


#: a fitted ellipsoid whose shortest semi-axis is at most this fraction of its
#: longest is degenerate (centres on a line or in a plane: 2 or 3 cells, or
#: the symmetric first divisions), its axes' ratios round-off
FLAT_RTOL = 1e-6


def degenerate_ellipsoid(semi_axes):
    """Whether fitted semi-axes (..., 3), descending, are degenerate
    (:data:`FLAT_RTOL`; a single point included)."""
    ax = np.asarray(semi_axes, dtype=float)
    return ~(ax[..., 2] > FLAT_RTOL * ax[..., 0])


def gyration_ellipsoid(x):
    """Uniform-solid ellipsoid with the gyration tensor of points (N, 3).

    A uniform solid ellipsoid of semi-axes ``a_i`` has gyration eigenvalues
    ``a_i^2 / 5``, so ``a_i = sqrt(5 lambda_i)``.

    Returns
    -------
    centre : (3,) um
    semi_axes : (3,) um, descending
    axes : (3, 3) columns the unit axes of ``semi_axes``
    """
    c = x.mean(axis=0)
    d = x - c
    g = d.T @ d / len(x)
    w, v = np.linalg.eigh(g)
    w = np.clip(w[::-1], 0.0, None)
    v = np.swapaxes(_fix_sign(v[:, ::-1].T), 0, 1)
    return c, np.sqrt(5.0 * w), v


def ellipsoidal_radius(x, centre, semi_axes, axes):
    """``rho = sqrt(sum_i (u_i / a_i)^2)`` (dimensionless, 1 on the surface)
    and the outward unit normal of the self-similar ellipsoid through each
    point, for points (N, 3)."""
    u = (x - centre) @ axes
    a = np.where(semi_axes > 0, semi_axes, np.inf)
    rho = np.sqrt(np.sum((u / a) ** 2, axis=1))
    g = (u / a**2) @ axes.T
    norm = np.linalg.norm(g, axis=1)
    normal = np.divide(g, norm[:, None], out=np.full_like(g, np.nan), where=norm[:, None] > 0)
    return rho, normal


def _unit_tangent(v, normal):
    t = v - np.einsum("ni,ni->n", v, normal)[:, None] * normal
    n = np.linalg.norm(t, axis=1)
    return np.divide(t, n[:, None], out=np.full_like(t, np.nan), where=n[:, None] > 1e-12)


def bipolar(director, rel, normal):
    """Per-cell ``|n' . r'|`` with n', r' the unit projections of the director
    and of the position relative to the centre onto the tangent plane of the
    local surface normal; NaN where a projection vanishes.

    ``S_b`` as printed is ``(3 |n'.r'| - 1)/2``; the squared form is
    ``(3 (n'.r')^2 - 1)/2``.
    """
    nt = _unit_tangent(director, normal)
    rt = _unit_tangent(rel, normal)
    return np.abs(np.einsum("ni,ni->n", nt, rt))


def sb_from_cos(c, formula):
    """``S_b`` per cell from ``|n'.r'|`` for ``formula`` 'squared' or 'abs'."""
    if formula == "squared":
        return 1.5 * c**2 - 0.5
    return 1.5 * c - 0.5


def hull_depth(points, cells, smoothing=0.0, chunk=2048):
    """Depth below the convex hull of ``points`` and the local outward
    normal of the interface for each of ``cells`` (N, 3).

    For a convex polytope the distance from an inner point to the boundary
    is the smallest distance to the facet planes, and that facet is the
    nearest. Facet normals of a hull through discrete cells scatter by a
    few degrees; with ``smoothing > 0`` (um) the normal is the
    area-weighted mean of the normals of the facets whose centroids lie
    within ``smoothing`` of the nearest point on the hull (the nearest
    facet's alone if none). Points outside get negative depth. Raises
    scipy's QhullError for degenerate point sets.
    """
    from scipy.spatial import ConvexHull, cKDTree
    from scipy.sparse import coo_matrix

    hull = ConvexHull(points)
    eq = hull.equations  # n . x + b <= 0 inside, n outward unit
    depth = np.empty(len(cells))
    normal = np.empty((len(cells), 3))
    for s in range(0, len(cells), chunk):
        c = cells[s:s + chunk]
        d = -(c @ eq[:, :3].T + eq[:, 3])
        k = np.argmin(d, axis=1)
        depth[s:s + chunk] = d[np.arange(len(c)), k]
        normal[s:s + chunk] = eq[k, :3]
    if smoothing > 0 and len(cells):
        tri = points[hull.simplices]
        centroid = tri.mean(axis=1)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                    axis=1)
        foot = cells + depth[:, None] * normal
        pairs = cKDTree(foot).sparse_distance_matrix(cKDTree(centroid), smoothing,
                                                     output_type="coo_matrix")
        w = coo_matrix((area[pairs.col], (pairs.row, pairs.col)),
                       shape=(len(cells), len(eq))).tocsr()
        acc = w @ eq[:, :3]
        norm = np.linalg.norm(acc, axis=1)
        ok = norm > 0
        normal[ok] = acc[ok] / norm[ok, None]
    return depth, normal
