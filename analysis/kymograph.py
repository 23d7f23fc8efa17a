"""Kymographs: a quantity against the ellipsoidal radial coordinate and time."""
import numpy as np

from . import _core
from .base import CellAnalysis, binned_sum, safe_divide
from .bipolar import _centres_for_fit, _check_positive
from .density import rotation_speed_from_omega

#: quantity -> ts.data keys it needs
QUANTITIES = {
    "count": (),
    "pressure": ("stress",),
    "tau_eq": ("stress",),
    "von_mises": ("stress",),
    "alpha": ("stress", "director"),
    "alpha_sigma": ("stress",),
    "rotation_speed": ("angular_velocity", "director"),
    "S": ("director",),
    "volume_fraction": ("length", "radius"),
}


class Kymograph(CellAnalysis):
    r"""A binned quantity against the ellipsoidal radial coordinate and time.

    Each frame the biofilm is fitted by the uniform-solid ellipsoid with the
    gyration tensor of the cell centres (centre c, semi-axes
    :math:`a \ge b \ge c`, axes :math:`\hat e_k`; for a G-II scene the cells
    are mirrored in the substrate z = 0 first). A cell at x has the
    ellipsoidal radius :math:`\rho = \sqrt{\sum_k (u_k/a_k)^2}`,
    :math:`u = (x - c)\cdot\hat e_k`, and the radial coordinate
    :math:`r = a\,\rho`: the long-axis distance from the centre of the
    self-similar ellipsoid through the cell, so the fitted interface is at
    r = a as in the paper's kymographs (Fig. 2D, 3B).

    Quantities: 'count' (cells per shell); shell means of the per-cell
    'pressure', 'tau_eq', 'von_mises' (Pa), 'alpha', 'alpha_sigma',
    'rotation_speed' (s^-1); 'S', the local nematic order: the largest
    eigenvalue of the shell's mean Q, each cell's Q taken in its own frame
    (the normal of the self-similar ellipsoid through it, the unit
    projection of x - c on its tangent plane, their cross product: the
    frame of the bipolar order), so that a layer aligned along the
    meridians has S = 1 (in the lab frame its shell would average to 0.5);
    'volume_fraction' (cell volume over the shell volume
    :math:`\frac{4\pi}{3}\frac{abc}{a^3}(r_2^3 - r_1^3)`, halved with a
    substrate).

    Any other per-cell quantity: pass a function ``quantity(cells) -> (n,)``
    that takes a dict of the frame's valid cells (``'position'`` (n, 3) um
    and every per-cell ``ts.data`` array restricted to them) and returns one
    value per cell; the kymograph is its shell mean. For the parallel
    backends it must be picklable (a module-level function).

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    quantity : str or callable
        One of :data:`QUANTITIES`, or a per-cell function (see above).
    dr : float, um
        Shell width in r.
    r_max : float, um, optional
        Outer edge, a whole number of ``dr``; default from the last frame.
    substrate : bool
    verbose : bool

    Attributes
    ----------
    results.kymograph : (T, nbins)
        NaN in empty shells (0 for 'count' and 'volume_fraction').
    results.r_edges : (nbins + 1,) um
    results.time : (T,) s
    results.semi_axes : (T, 3) um
    results.n_outside : (T,)
        Cells beyond ``r_max``.
    """

    _required = ()

    def __init__(self, universe_or_atomgroup, quantity="pressure", dr=1.0, r_max=None,
                 substrate=False, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        if callable(quantity):
            pass
        elif quantity not in QUANTITIES:
            raise ValueError(f"quantity={quantity!r} must be one of {tuple(QUANTITIES)} "
                             f"or a function of the frame's cells")
        else:
            self._check_data(QUANTITIES[quantity])
        self._quantity = quantity
        self._dr = _check_positive("dr", dr)
        self._substrate = bool(substrate)
        if r_max is None:
            x, _ = self._last_frame_cells()
            r = self._radial(x)[0]
            r_max = self._dr * (np.floor(np.nanmax(r) / self._dr) + 1)
        n = r_max / self._dr
        if not (np.isfinite(r_max) and r_max > 0) or abs(n - round(n)) > 1e-9 * max(n, 1):
            raise ValueError(f"r_max={r_max!r} um is not a positive whole number of "
                             f"dr={self._dr!r} um bins")
        self._nb = int(round(n))
        self._r_max = float(r_max)

    def _radial(self, x):
        """(r, semi-axes, normals of the self-similar ellipsoids, centre)."""
        c, ax, axes = _core.gyration_ellipsoid(_centres_for_fit(x, self._substrate))
        rho, normal = _core.ellipsoidal_radius(x, c, ax, axes)
        return ax[0] * rho, ax, normal, c

    def _prepare(self):
        nb = self._nb
        self._alloc("sum", (nb,), float, 0.0)
        self._alloc("count", (nb,), np.int64, 0)
        self._alloc("n_outside", (), np.int64, 0)
        self._alloc("semi_axes", (3,))
        if self._quantity == "S":
            self._alloc("sum_Q", (nb, 3, 3), float, 0.0)

    def _values(self, data, slots, x):
        q = self._quantity
        if callable(q):
            cells = {k: np.asarray(v)[self._sel[slots]] for k, v in data.items()
                     if isinstance(v, np.ndarray) and v.shape[:1] == (self._trajectory.n_atoms,)}
            cells["position"] = x
            v = np.asarray(q(cells), dtype=float)
            if v.shape != (len(slots),):
                raise ValueError(f"quantity function returned shape {v.shape}; expected "
                                 f"({len(slots)},), one value per cell")
            return v
        if q in ("pressure", "tau_eq", "von_mises", "alpha", "alpha_sigma"):
            sig = _core.symmetrise(np.asarray(self._field(data, "stress", slots), dtype=float))
            if q == "pressure":
                return _core.pressure(sig)
            if q == "tau_eq":
                return _core.tau_eq(sig)
            if q == "von_mises":
                return _core.von_mises(sig)
            w, v = _core.principal(sig)
            if q == "alpha_sigma":
                return _core.alpha_sigma(w)
            return _core.alpha(w, v, self._field(data, "director", slots))
        if q == "rotation_speed":
            return rotation_speed_from_omega(
                np.asarray(self._field(data, "angular_velocity", slots), dtype=float),
                np.asarray(self._field(data, "director", slots), dtype=float))
        if q == "volume_fraction":
            return _core.cell_volume(np.asarray(self._field(data, "radius", slots), float),
                                     np.asarray(self._field(data, "length", slots), float))
        return np.ones(len(slots))

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        if len(slots) < 2:
            return
        r, ax, normal, centre = self._radial(x)
        self.results.semi_axes[i] = ax
        if _core.degenerate_ellipsoid(ax):  # centres on a line or in a plane: no shells
            return
        k = np.floor(r / self._dr).astype(np.int64)
        inside = (k >= 0) & (k < self._nb)
        self.results.n_outside[i] = np.count_nonzero(~inside)
        if self._quantity == "S":
            d = np.asarray(self._field(data, "director", slots), dtype=float)
            # each cell's frame: normal, in-surface radial, their cross product
            e_r = _core._unit_tangent(x - centre, normal)
            frame = np.stack([normal, e_r, np.cross(normal, e_r)], axis=2)  # columns
            local = np.einsum("nij,ni->nj", frame, d)
            q = _core.q_tensor(local)
            fine = inside & np.all(np.isfinite(q), axis=(1, 2))  # at the centre or a pole
            self.results.sum_Q[i] = binned_sum(k[fine], self._nb, q[fine])
            self.results.count[i] = binned_sum(k[fine], self._nb)
            return
        v = self._values(data, slots, x)
        ok = inside & np.isfinite(v)
        self.results.sum[i] = binned_sum(k[ok], self._nb, v[ok])
        self.results.count[i] = binned_sum(k[ok], self._nb)

    def _conclude(self):
        res = self.results
        res.time = np.asarray(self.times, dtype=float).copy()
        res.r_edges = np.linspace(0.0, self._r_max, self._nb + 1)
        q = self._quantity
        if callable(q):
            res.kymograph = safe_divide(res.sum, res.count)
        elif q == "count":
            res.kymograph = res.count.astype(float)
        elif q == "S":
            res.kymograph = _core.nematic_from_q(safe_divide(res.sum_Q, res.count))[0]
        elif q == "volume_fraction":
            e = res.r_edges
            ax = res.semi_axes
            ok = ~_core.degenerate_ellipsoid(ax)
            shape = np.where(ok, ax[:, 1] * ax[:, 2] / np.where(ok, ax[:, 0], 1.0) ** 2, np.nan)
            shell = 4.0 * np.pi / 3.0 * shape[:, None] * (e[1:] ** 3 - e[:-1] ** 3)[None, :]
            if self._substrate:
                shell = 0.5 * shell
            # frames whose ellipsoid is degenerate (centres on a line or in a
            # plane) have no shells: NaN
            with np.errstate(divide="ignore", invalid="ignore"):
                res.kymograph = np.where(shell > 0, res.sum / np.where(shell > 0, shell, 1.0),
                                         np.nan)
        else:
            res.kymograph = safe_divide(res.sum, res.count)
