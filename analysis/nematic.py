"""Nematic order: Q-tensor, global S and director, azimuthally projected map."""
import numpy as np

from . import _core
from .base import CellAnalysis, CylindricalBins, _Binned

PROJECTIONS = ("bin", "cell")


class NematicOrder(_Binned, CellAnalysis):
    r"""Global and local nematic order of the cells.

    Per cell :math:`Q_i = (3\hat n_i\otimes\hat n_i - I)/2` (head-tail
    symmetric, traceless). The global order parameter ``S`` is the largest
    eigenvalue of the mean of :math:`Q_i` over the cells of a frame, the
    global director its unit eigenvector (0 for random orientations in the
    limit of many cells, 1 for perfect alignment).

    The local field follows the paper: cells are binned in cylindrical bins
    (r, theta, z) about ``bins.axis`` through ``bins.centre``; the Q of each
    bin is projected azimuthally, :math:`Q_p = R^T Q R` with R the rotation
    about the axis by the bin's centre angle, so that its components are in
    the local :math:`(\hat e_r, \hat e_\theta, \hat e_z)` frame, and the
    projected tensors are averaged over theta, weighted by the number of
    cells. An axisymmetric field is thereby the same at every angle, and the
    (r, z) map shows it. With ``projection='cell'`` each cell is rotated by
    its own angle instead (the limit dtheta -> 0; exact for any axisymmetric
    field, while the bin projection smears a field that turns within a bin).

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
    bins : CylindricalBins or None or False
        Bins of the local field; None: ``CylindricalBins()`` (dr = dz = 1 um,
        dtheta = pi/4, centroid of the cells, z axis, extent from the last
        frame); False: global order only.
    projection : {'bin', 'cell'}
        Angle of the azimuthal projection (see above); default 'bin' as in
        the paper.
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.n_cells : (T,)
    results.S : (T,)
    results.director : (T, 3)
        Global director (lab frame), largest component positive.
    results.Q : (T, 3, 3)
        Mean Q (lab frame).
    results.binned, results.binned_mean
        ``count`` (.., nr, nz), ``Q`` (.., nr, nz, 3, 3) in
        (e_r, e_theta, e_z) components, ``S`` (.., nr, nz) and ``director``
        (.., nr, nz, 3) in (e_r, e_theta, e_z) components; per frame
        (``binned``, leading axis T) and over all frames (``binned_mean``).
        NaN in empty bins. ``results.r_edges``, ``results.z_edges`` um.
    """

    _required = ("director",)

    def __init__(self, universe_or_atomgroup, bins=None, projection="bin", verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        if projection not in PROJECTIONS:
            raise ValueError(f"projection={projection!r} must be one of {PROJECTIONS}")
        self._projection = projection
        if bins is None:
            bins = CylindricalBins()
        elif bins is False:
            bins = None
        self._bins_setup(bins, {"Q": (3, 3)})

    def _prepare(self):
        self._alloc("n_cells", (), np.int64, 0)
        self._alloc("S")
        self._alloc("director", (3,))
        self._alloc("Q", (3, 3))
        self._bins_prepare()

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        n = np.asarray(self._field(data, "director", slots), dtype=float)
        self.results.n_cells[i] = len(slots)
        if len(slots) == 0:
            return
        q = _core.q_tensor(n)
        qm = q.mean(axis=0)
        s, d = _core.nematic_from_q(qm)
        self.results.Q[i] = qm
        self.results.S[i] = s
        self.results.director[i] = d
        if self._bins is not None:
            b = self._bins
            _, it, _, _, theta = b.index(x)
            angle = b.theta_centres[it] if self._projection == "bin" else theta
            qp = _core.to_cylindrical_components(q, angle, b.basis)
            self._bins_frame(x, {"Q": qp})

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
        self._bins_conclude()
        if self._bins is not None:
            for res in (self.results.binned, self.results.binned_mean):
                res.S, res.director = _core.nematic_from_q(res.Q)
