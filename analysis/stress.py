"""Per-cell stress state: pressure, shear, principal stresses, alignment."""
import numpy as np

from . import _core
from .base import CellAnalysis, _Binned


class StressState(_Binned, CellAnalysis):
    r"""Stress state of every cell, its time series and its r-z map.

    From the per-cell total Virial stress ``sigma`` (Pa, positive in tension,
    ``ts.data['stress']``, symmetrised first):

    - pressure :math:`p = -\mathrm{tr}\,\sigma/3` (compression gives p > 0);
    - deviatoric stress :math:`\tau = \sigma + p I`;
    - equivalent shear stress :math:`\tau_{eq} = \sqrt{2\tau:\tau/3}`, as
      printed in the paper; the von Mises stress
      :math:`\sqrt{3\tau:\tau/2} = 1.5\,\tau_{eq}` is given as ``von_mises``;
    - principal stresses :math:`\sigma_1 \ge \sigma_2 \ge \sigma_3`
      (under compression :math:`0 \ge \sigma_1`, sigma1 the least
      compressive) and :math:`\hat n_1` the unit eigenvector of sigma1, NaN
      where :math:`\sigma_1 = \sigma_2` (zero stress included: any
      direction of their plane is one; same tolerance as below);
    - alignment :math:`\alpha = |\hat n_1\cdot\hat n_c|` (1: cell along the
      direction of least compression), NaN where n1 is;
    - anisotropy :math:`\alpha_\sigma = (\sigma_1-\sigma_2)/(\sigma_1-\sigma_3)`,
      NaN where :math:`\sigma_1 = \sigma_3` (isotropic stress, to a relative
      tolerance of 64 float64 epsilons).

    Parameters
    ----------
    universe_or_atomgroup : Universe or AtomGroup
        From :func:`~asefilm.analysis.open_trajectory`.
    bins : CylindricalBins, optional
        r-z bins for ``results.binned`` (per frame) and
        ``results.binned_mean`` (over all analysed frames, cell-weighted).
    per_cell : bool
        Keep the per-cell arrays (T, N_slots, ...) (default True).
    verbose : bool

    Attributes
    ----------
    results.time : (T,) s
    results.n_cells : (T,)
    results.mean_pressure, results.mean_tau_eq, results.mean_von_mises : (T,) Pa
        Means over the cells of each frame.
    results.mean_alpha, results.mean_alpha_sigma : (T,)
        Means over the cells where they are defined.
    results.mean_principal : (T, 3) Pa
    results.pressure, results.tau_eq, results.von_mises : (T, N) Pa
        Per slot, NaN for empty slots (``per_cell=True``).
    results.deviatoric : (T, N, 3, 3) Pa
    results.principal : (T, N, 3) Pa
    results.n1 : (T, N, 3)
    results.alpha, results.alpha_sigma : (T, N)
    results.binned, results.binned_mean
        ``count`` and means of ``pressure``, ``tau_eq``, ``von_mises``,
        ``alpha``, ``alpha_sigma``, ``sigma1``, ``sigma2``, ``sigma3`` per
        (r, z) bin; the map of the first principal direction (paper Fig. 4D)
        as the nematic average of n1: ``n1_Q`` (.., nr, nz, 3, 3), each
        cell's tensor projected azimuthally by its own angle, its largest
        eigenvalue ``n1_order`` and eigenvector ``n1_director`` in
        (e_r, e_theta, e_z) components; ``results.r_edges``,
        ``results.z_edges`` (um).

    Examples
    --------
    >>> import numpy as np
    >>> from asefilm.analysis.synthetic import universe_from_frames
    >>> sig = np.diag([-1.0, -2.0, -4.0])[None].repeat(2, axis=0)
    >>> u = universe_from_frames([dict(position=np.zeros((2, 3)),
    ...     director=np.array([[1.0, 0, 0], [0, 1.0, 0]]), length=np.ones(2), stress=sig)])
    >>> r = StressState(u).run().results
    >>> float(r.mean_pressure[0]), r.alpha[0].tolist(), float(r.alpha_sigma[0, 0])
    (2.3333333333333335, [1.0, 0.0], 0.3333333333333333)
    """

    _required = ("director", "stress")

    def __init__(self, universe_or_atomgroup, bins=None, per_cell=True, verbose=False):
        super().__init__(universe_or_atomgroup, verbose=verbose)
        self._per_cell_flag = bool(per_cell)
        names = {q: () for q in ("pressure", "tau_eq", "von_mises", "alpha", "alpha_sigma",
                                 "sigma1", "sigma2", "sigma3")}
        names["n1_Q"] = (3, 3)
        self._bins_setup(bins, names)

    def _prepare(self):
        n = len(self._sel)
        self._alloc("n_cells", (), np.int64, 0)
        for q in ("mean_pressure", "mean_tau_eq", "mean_von_mises", "mean_alpha",
                  "mean_alpha_sigma"):
            self._alloc(q)
        self._alloc("mean_principal", (3,))
        if self._per_cell_flag:
            for q in ("pressure", "tau_eq", "von_mises", "alpha", "alpha_sigma"):
                self._alloc(q, (n,))
            self._alloc("deviatoric", (n, 3, 3))
            self._alloc("principal", (n, 3))
            self._alloc("n1", (n, 3))
        self._bins_prepare()

    def _single_frame(self):
        slots, x, data = self._frame_cells()
        i = self._frame_index
        sig = _core.symmetrise(self._field(data, "stress", slots).astype(float))
        nc = self._field(data, "director", slots)
        if not np.all(np.isfinite(sig)):
            bad = slots[~np.all(np.isfinite(sig), axis=(1, 2))]
            raise ValueError(f"frame {self._ts.frame}: stress is not finite for valid "
                             f"slots {bad[:10].tolist()}; StressState needs stresses for "
                             f"every cell")
        p = _core.pressure(sig)
        dev = _core.deviatoric(sig)
        te = _core.tau_eq(sig)
        vm = _core.von_mises(sig)
        w, v = _core.principal(sig)
        # n1 is NaN where it is not defined (sigma1 = sigma2, zero stress
        # included: any direction of that plane would do), and so is alpha
        n1 = np.where(_core.n1_defined(w)[:, None], v[:, :, 0], np.nan)
        al = _core.alpha(w, v, nc)
        asg = _core.alpha_sigma(w)
        r = self.results
        r.n_cells[i] = len(slots)
        if len(slots):
            r.mean_pressure[i] = p.mean()
            r.mean_tau_eq[i] = te.mean()
            r.mean_von_mises[i] = vm.mean()
            r.mean_principal[i] = w.mean(axis=0)
            if np.any(np.isfinite(al)):
                r.mean_alpha[i] = np.nanmean(al)
            if np.any(np.isfinite(asg)):
                r.mean_alpha_sigma[i] = np.nanmean(asg)
        if self._per_cell_flag:
            self._per_slot("pressure", slots, p)
            self._per_slot("tau_eq", slots, te)
            self._per_slot("von_mises", slots, vm)
            self._per_slot("alpha", slots, al)
            self._per_slot("alpha_sigma", slots, asg)
            self._per_slot("deviatoric", slots, dev)
            self._per_slot("principal", slots, w)
            self._per_slot("n1", slots, n1)
        if self._bins is not None and len(slots):
            _, theta, _ = self._bins.coordinates(x)
            n1q = _core.to_cylindrical_components(_core.q_tensor(n1), theta, self._bins.basis)
            self._bins_frame(x, dict(pressure=p, tau_eq=te, von_mises=vm, alpha=al,
                                     alpha_sigma=asg, sigma1=w[:, 0], sigma2=w[:, 1],
                                     sigma3=w[:, 2], n1_Q=n1q))

    def _conclude(self):
        self.results.time = np.asarray(self.times, dtype=float).copy()
        self._bins_conclude()
        if self._bins is not None:
            for res in (self.results.binned, self.results.binned_mean):
                res.n1_order, res.n1_director = _core.nematic_from_q(res.n1_Q)
