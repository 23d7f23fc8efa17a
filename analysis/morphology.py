"""Biofilm shape: gyration ellipsoid, aspect ratio, G-II contact angle."""
import numpy as np

from . import _core
from .base import CellAnalysis
from .bipolar import _centres_for_fit, _check_positive


class Morphology(CellAnalysis):
    r"""Shape of the biofilm per frame.

    Ellipsoid: the uniform solid ellipsoid with the gyration tensor of the
    cell centres (a uniform ellipsoid of semi-axes :math:`a_k` has gyration
    eigenvalues :math:`a_k^2/5`, so :math:`a_k = \sqrt{5\lambda_k}`); with
    ``substrate=True`` the cells are mirrored in z = 0 first, so that a dome
    and its image make one ellipsoid centred on the substrate. The aspect
    ratio is the long over the short semi-axis, :math:`a/c \ge 1`.

    Contact angle (``substrate=True``, G-II): the biofilm is taken as a
    spherical cap on the substrate z = 0 of height h and base radius b,
    whose contact angle is :math:`\theta = 2\arctan(h/b)` (90 degrees for a
    hemisphere). h is the highest point of the cells,
    :math:`\max(z + |n_z| L/2 + R)`; b is the largest horizontal distance,
    from the vertical axis through the centre of the
    footprint's bounding box, of the end points
    :math:`x \pm (L/2)\hat n` of the basal cells (lowest point below
    ``base_band``), plus R.

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    substrate : bool
        G-II scene with the substrate at z = 0.
    base_band : float, um, optional
        Height above the substrate within which a cell's lowest point must
        lie for it to count as basal; default the mean cell radius.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.centre : (T, 3) um
    results.semi_axes : (T, 3) um, descending
    results.axes : (T, 3, 3), ``axes[t, :, k]`` the axis of ``semi_axes[t, k]``
    results.aspect_ratio : (T,)
    results.height, results.base_radius : (T,) um (``substrate=True``)
    results.contact_angle : (T,) degrees (``substrate=True``)
    """

    _required = ("director", "length", "radius")

    def __init__(self, universe_or_atomgroup, substrate=False, base_band=None, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        self._substrate = bool(substrate)
        self._base_band = _check_positive("base_band", base_band, allow_none=True)

    def _prepare(self):
        self._alloc("centre", (3,))
        self._alloc("semi_axes", (3,))
        self._alloc("axes", (3, 3))
        self._alloc("aspect_ratio")
        if self._substrate:
            for q in ("height", "base_radius", "contact_angle"):
                self._alloc(q)

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        if len(slots) == 0:
            return
        c, ax, axes = _core.gyration_ellipsoid(_centres_for_fit(x, self._substrate))
        r = self.results
        r.centre[i], r.semi_axes[i], r.axes[i] = c, ax, axes
        if not _core.degenerate_ellipsoid(ax):  # else NaN: centres on a line or a plane
            r.aspect_ratio[i] = ax[0] / ax[2]
        if not self._substrate:
            return
        n = np.asarray(self._field(data, "director", slots), dtype=float)
        half = 0.5 * np.asarray(self._field(data, "length", slots), dtype=float)
        rad = np.asarray(self._field(data, "radius", slots), dtype=float)
        ext = half * np.abs(n[:, 2])
        h = np.max(x[:, 2] + ext + rad)
        band = self._base_band or rad.mean()
        basal = x[:, 2] - ext - rad < band
        if not np.any(basal):
            return
        ends = np.concatenate([x[basal, :2] + half[basal, None] * n[basal, :2],
                               x[basal, :2] - half[basal, None] * n[basal, :2]])
        axis_xy = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
        b = np.max(np.linalg.norm(ends - axis_xy, axis=1)
                   + np.concatenate([rad[basal], rad[basal]]))
        r.height[i] = h
        r.base_radius[i] = b
        r.contact_angle[i] = np.degrees(2.0 * np.arctan2(h, b))

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
