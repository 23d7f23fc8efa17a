r"""Bipolar order at the biofilm-gel interface and the boundary-layer thickness.

The bipolar order measures how well the cells near the interface follow the
local meridian. With :math:`\hat n'` and :math:`\hat r'` the unit projections
of the cell director and of its position relative to the biofilm centre onto
the local tangent plane of the interface, the paper prints

.. math:: S_b = \tfrac12\left(3|\hat n'\cdot\hat r'| - 1\right)

('abs'). For orientations random in the tangent plane
:math:`E|\cos\phi| = 2/\pi`, so that form gives :math:`3/\pi - 1/2 = 0.455`
for a disordered layer, above the threshold 0.4 the paper uses for the
boundary layer; the squared (second Legendre) form

.. math:: S_b = \tfrac12\left(3(\hat n'\cdot\hat r')^2 - 1\right)

('squared') gives 0.25 for a random layer and 1 for perfect meridional
alignment, like the nematic S. The default here is 'squared', because only
with it the 0.4 threshold separates an ordered layer from a random one; both
are always reported.
"""
import numpy as np

from . import _core
from .base import CellAnalysis

FORMULAS = ("squared", "abs")
INTERFACES = ("hull", "ellipsoid")


def _check_formula(formula):
    if formula not in FORMULAS:
        raise ValueError(f"formula={formula!r} must be one of {FORMULAS}")


def _check_positive(name, v, allow_none=False):
    if v is None and allow_none:
        return None
    if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > 0):
        raise ValueError(f"{name}={v!r} must be a positive finite number")
    return float(v)


def _centres_for_fit(x, substrate):
    """Cell centres, mirrored in z = 0 for a substrate scene."""
    if substrate:
        return np.concatenate([x, x * np.array([1.0, 1.0, -1.0])])
    return x


class BipolarOrder(CellAnalysis):
    r"""Bipolar order S_b of the outermost cell layers (see the module text).

    Interface: the convex hull (scipy's Qhull) of the cell end points
    :math:`x \pm (L/2 + R)\hat n` ('hull', default); G-I and G-II biofilms are
    convex (spheres, ellipsoids, domes, lenses), and for a convex hull the
    distance from an inner point to the interface and the nearest facet's
    outward normal are exact (smallest distance to the facet planes). Or the
    uniform-solid ellipsoid with the gyration tensor of the cell centres
    ('ellipsoid': normal of the self-similar ellipsoid through the cell,
    depth a(1 - rho) with a the long semi-axis and rho the ellipsoidal
    radius).

    The hull's facet normals scatter by degrees around the true normal of a
    smooth interface; the local normal of a cell is the area-weighted mean
    normal of the facets within ``smoothing`` of the cell's nearest point on
    the hull (default: twice the layer width).

    Layers: by depth of the cell centre below the interface in units of
    ``layer_width`` (default: the mean cell diameter 2R of the frame); the
    three outermost layers are the cells with depth < 3 layer widths.

    Where the position relative to the centre is (nearly) normal to the
    interface, its tangent projection r' has no defined direction (the
    poles and the equator of a spheroid; everywhere on a sphere, where S_b
    is undefined): cells with :math:`|r'| < ` ``min_tangent`` :math:`|r|` are
    left out of the means (their per-cell values are still given).

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    formula : {'squared', 'abs'}
        Which S_b is ``results.S_b``; both are in ``S_b_squared``,
        ``S_b_abs``.
    interface : {'hull', 'ellipsoid'}
    n_layers : int
        Number of outermost layers averaged (paper: 3).
    layer_width : float, um, optional
    substrate : bool
        G-II scene: the substrate z = 0 is a mirror plane (the cells and
        their images define the interface, and the centre lies on z = 0), so
        the substrate is not taken for biofilm-gel interface.
    smoothing : float, um, optional
        Radius of the normal averaging ('hull' only); 0 for facet normals.
    min_tangent : float
        In [0, 1): smallest |r'|/|r| of a cell counted in the means.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.S_b, results.S_b_squared, results.S_b_abs : (T,)
        Means over the outer cells; NaN where no interface can be built
        (fewer than 4 non-coplanar end points) or no cell qualifies.
    results.n_outer : (T,)
    results.depth : (T, N) um
        Per slot depth below the interface.
    results.cos : (T, N)
        Per slot :math:`|\hat n'\cdot\hat r'|`.
    results.S_b_cell : (T, N)
        Per slot S_b of the chosen formula.
    results.normal : (T, N, 3)
        Per slot outward interface normal.
    """

    _required = ("director", "length", "radius")

    def __init__(self, universe_or_atomgroup, formula="squared", interface="hull", n_layers=3,
                 layer_width=None, substrate=False, smoothing=None, min_tangent=0.1,
                 verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        _check_formula(formula)
        if smoothing is not None and not (np.isfinite(smoothing) and smoothing >= 0):
            raise ValueError(f"smoothing={smoothing!r} must be a finite number >= 0 (um)")
        self._smoothing = smoothing
        if not (np.isfinite(min_tangent) and 0 <= min_tangent < 1):
            raise ValueError(f"min_tangent={min_tangent!r} must lie in [0, 1)")
        self._min_tangent = float(min_tangent)
        if interface not in INTERFACES:
            raise ValueError(f"interface={interface!r} must be one of {INTERFACES}")
        if not (isinstance(n_layers, (int, np.integer)) and n_layers >= 1):
            raise ValueError(f"n_layers={n_layers!r} must be a positive integer")
        self._formula = formula
        self._interface = interface
        self._n_layers = int(n_layers)
        self._layer_width = _check_positive("layer_width", layer_width, allow_none=True)
        self._substrate = bool(substrate)

    def _prepare(self):
        n = len(self._sel)
        for q in ("S_b", "S_b_squared", "S_b_abs"):
            self._alloc(q)
        self._alloc("n_outer", (), np.int64, 0)
        self._alloc("depth", (n,))
        self._alloc("cos", (n,))
        self._alloc("S_b_cell", (n,))
        self._alloc("normal", (n, 3))

    def _interface_geometry(self, x, nc, length, radius, width):
        """(depth (n,), normal (n, 3), centre (3,)) or None if degenerate."""
        centre = x.mean(axis=0)
        if self._substrate:
            centre = centre * np.array([1.0, 1.0, 0.0])
        if self._interface == "ellipsoid":
            pts = _centres_for_fit(x, self._substrate)
            c, ax, axes = _core.gyration_ellipsoid(pts)
            if _core.degenerate_ellipsoid(ax):
                return None
            rho, normal = _core.ellipsoidal_radius(x, c, ax, axes)
            return ax[0] * (1.0 - rho), normal, centre
        from scipy.spatial import QhullError

        half = (0.5 * length + radius)[:, None] * nc
        pts = np.concatenate([x + half, x - half])
        pts = _centres_for_fit(pts, self._substrate)
        if len(pts) < 4:
            return None
        try:
            sm = 2.0 * width if self._smoothing is None else self._smoothing
            depth, normal = _core.hull_depth(pts, x, sm)
        except QhullError:
            return None
        return depth, normal, centre

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        if len(slots) == 0:
            return
        nc = np.asarray(self._field(data, "director", slots), dtype=float)
        length = np.asarray(self._field(data, "length", slots), dtype=float)
        radius = np.asarray(self._field(data, "radius", slots), dtype=float)
        width = self._layer_width or 2.0 * radius.mean()
        geo = self._interface_geometry(x, nc, length, radius, width)
        if geo is None:
            return
        depth, normal, centre = geo
        rel = x - centre
        c = _core.bipolar(nc, rel, normal)
        rt = rel - np.einsum("ni,ni->n", rel, normal)[:, None] * normal
        tangent = np.linalg.norm(rt, axis=1) >= self._min_tangent * np.linalg.norm(rel, axis=1)
        outer = (depth < self._n_layers * width) & np.isfinite(c) & tangent
        sq = _core.sb_from_cos(c, "squared")
        ab = _core.sb_from_cos(c, "abs")
        r = self.results
        r.n_outer[i] = np.count_nonzero(outer)
        if r.n_outer[i]:
            r.S_b_squared[i] = sq[outer].mean()
            r.S_b_abs[i] = ab[outer].mean()
            r.S_b[i] = r.S_b_squared[i] if self._formula == "squared" else r.S_b_abs[i]
        self._per_slot("depth", slots, depth)
        self._per_slot("cos", slots, c)
        self._per_slot("S_b_cell", slots, sq if self._formula == "squared" else ab)
        self._per_slot("normal", slots, normal)

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()


class BoundaryLayer(CellAnalysis):
    r"""Thickness of the bipolar boundary layer (paper, Fig. S7).

    Each frame the interface is the uniform-solid ellipsoid with the
    gyration tensor of the cell centres (semi-axes :math:`a \ge b \ge c`);
    the candidate inner surfaces are the self-similar ellipsoids with long
    semi-axis :math:`a - k\,\Delta L`, k = 1, 2, .... For each k the bipolar
    order of the cells between the interface and that surface (cells outside
    the fitted ellipsoid count in the first shell) is averaged, with the
    normal of the self-similar ellipsoid through each cell. The layer is the
    largest k such that this average exceeds ``threshold`` for every
    shell up to k; its thickness is :math:`k\,\Delta L` (0 when the first
    shell does not reach the threshold).

    That running average is the paper's definition; it lags the layer's
    edge, as the ordered layer's cells keep the average up well into a
    disordered interior (with the squared form a random interior scores
    0.25: a 5 um layer on a 15 x 9 x 9 um colony reads as the whole 15 um
    semi-axis). ``shell_profile`` is the mean S_b of each shell alone,
    ``shell_thickness`` the depth at which it first falls to
    ``threshold`` or below: the layer's edge itself.

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    dL : float, um
        Step of the long semi-axis (paper: 0.2 um).
    threshold : float
        S_b above which the region counts as bipolar (paper: 0.4).
    formula : {'squared', 'abs'}
        S_b form (module text: 'abs' gives 0.455 for a random layer, above
        0.4, so 'squared' is the default).
    max_depth : float, um, optional
        Deepest surface considered; default the long semi-axis of the last
        frame rounded up to ``dL``.
    substrate : bool
        G-II: mirror the cells in z = 0 for the ellipsoid fit.
    min_tangent : float
        As in :class:`BipolarOrder`: cells whose position is within
        arcsin(min_tangent) of the local normal are left out.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.depth : (K,) um
        ``k dL``, k = 1..K.
    results.profile : (T, K)
        Mean S_b between the interface and each inner surface (NaN where
        there is no cell or the surface would pass the centre).
    results.thickness : (T,) um
    results.shell_profile : (T, K)
        Mean S_b of the cells of each shell, between the surfaces k - 1 and
        k (NaN where it holds no cell or passes the centre).
    results.shell_thickness : (T,) um
        ``k dL`` of the last shell before the first whose mean S_b is at or
        below ``threshold`` (an empty shell ends the layer too).
    results.semi_axes : (T, 3) um
    """

    _required = ("director",)

    def __init__(self, universe_or_atomgroup, dL=0.2, threshold=0.4, formula="squared",
                 max_depth=None, substrate=False, min_tangent=0.1, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        if not (np.isfinite(min_tangent) and 0 <= min_tangent < 1):
            raise ValueError(f"min_tangent={min_tangent!r} must lie in [0, 1)")
        self._min_tangent = float(min_tangent)
        self._dL = _check_positive("dL", dL)
        if not (np.isfinite(threshold) and -0.5 <= threshold <= 1.0):
            raise ValueError(f"threshold={threshold!r} must lie in [-0.5, 1] (the range of S_b)")
        self._threshold = float(threshold)
        _check_formula(formula)
        self._formula = formula
        self._substrate = bool(substrate)
        if max_depth is None:
            x, _ = self._last_frame_cells()
            _, ax, _ = _core.gyration_ellipsoid(_centres_for_fit(x, self._substrate))
            max_depth = self._dL * max(np.ceil(ax[0] / self._dL - 1e-9), 1)
        self._max_depth = _check_positive("max_depth", max_depth)
        self._K = int(np.ceil(self._max_depth / self._dL - 1e-9))

    def _prepare(self):
        self._alloc("profile", (self._K,))
        self._alloc("thickness")
        self._alloc("shell_profile", (self._K,))
        self._alloc("shell_thickness")
        self._alloc("semi_axes", (3,))

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        if len(slots) < 2:
            return
        nc = np.asarray(self._field(data, "director", slots), dtype=float)
        c, ax, axes = _core.gyration_ellipsoid(_centres_for_fit(x, self._substrate))
        self.results.semi_axes[i] = ax
        if _core.degenerate_ellipsoid(ax):
            return
        rho, normal = _core.ellipsoidal_radius(x, c, ax, axes)
        rel = x - c
        cosb = _core.bipolar(nc, rel, normal)
        sb = _core.sb_from_cos(cosb, self._formula)
        depth = ax[0] * (1.0 - rho)
        rt = rel - np.einsum("ni,ni->n", rel, normal)[:, None] * normal
        ok = np.isfinite(sb) & (np.linalg.norm(rt, axis=1)
                                >= self._min_tangent * np.linalg.norm(rel, axis=1))
        prof = self.results.profile[i]
        shell = self.results.shell_profile[i]
        for k in range(1, self._K + 1):
            if k * self._dL > ax[0]:
                break
            sel = ok & (depth < k * self._dL)
            if np.any(sel):
                prof[k - 1] = sb[sel].mean()
            # cells outside the fitted ellipsoid (depth < 0) in the first shell
            one = sel & (depth >= (k - 1) * self._dL) if k > 1 else sel
            if np.any(one):
                shell[k - 1] = sb[one].mean()
        for name, pr in (("thickness", prof), ("shell_thickness", shell)):
            above = pr > self._threshold  # NaN compares False
            getattr(self.results, name)[i] = self._dL * (np.argmin(above) if not above.all()
                                                         else self._K)

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
        self.results.depth = self._dL * np.arange(1, self._K + 1)
