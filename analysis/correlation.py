"""Time-lagged cross-correlation of two time series (paper, Fig. 5B-C)."""
from typing import NamedTuple

import numpy as np


class LaggedCorrelation(NamedTuple):
    """Result of :func:`lagged_correlation`."""

    #: (2 max_lag + 1,) int, in samples (times ``dt`` if given)
    lags: np.ndarray
    #: (2 max_lag + 1,) Pearson correlation at each lag, in [-1, 1]
    correlation: np.ndarray
    #: lag of the maximum correlation (same unit as ``lags``)
    best_lag: float
    #: the maximum correlation
    best_correlation: float


def _series(name, v):
    a = np.asarray(v, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D time series, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite values at indices "
                         f"{np.flatnonzero(~np.isfinite(a))[:10].tolist()}")
    return a


_DETRENDS = (None, "linear", "difference")


def _detrend(a, how):
    if how == "linear":
        t = np.arange(len(a), dtype=float)
        return a - np.polyval(np.polyfit(t, a, 1), t)
    if how == "difference":
        return np.diff(a)
    return a


def lagged_correlation(x, y, max_lag, dt=None, detrend=None):
    r"""Normalised cross-correlation of ``x`` and ``y`` at lags -max_lag..max_lag.

    At lag k >= 0 the Pearson correlation of :math:`x_t` with
    :math:`y_{t+k}` over the overlapping samples, at k < 0 of
    :math:`x_{t-k}` with :math:`y_t`: a **positive lag means y follows x**
    (y repeats what x did k samples earlier). Each lag is normalised by the
    standard deviations of its own overlap, so a perfectly shifted copy
    gives exactly 1.

    A series with a trend (a growing colony's pressure, N) correlates with
    any shift of itself: an exponential's overlaps are proportional at
    every lag, all correlations 1 and the best lag arbitrary. ``detrend``
    removes the trend of each whole series first: ``"linear"`` its
    least-squares line, ``"difference"`` takes first differences (one
    sample fewer); an exponential trend is linear in ``np.log`` of the
    series.

    Parameters
    ----------
    x, y : (T,) array
        Equally spaced samples (e.g. ``mean_tau_eq`` and ``mean_alpha``).
    max_lag : int
        Largest lag in samples, ``0 <= max_lag <= T - 3`` (each lag keeps at
        least 3 samples).
    dt : float, optional
        Sample spacing (s); lags are then returned in s.
    detrend : {None, "linear", "difference"}
        Trend removed from each whole series before the lags (above).

    Returns
    -------
    LaggedCorrelation
        ``lags``, ``correlation``, ``best_lag``, ``best_correlation``; NaN
        correlation where an overlap is constant.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(50.0)
    >>> x = np.sin(t / 4)
    >>> y = np.roll(x, 3)
    >>> float(lagged_correlation(x, y, 5).best_lag)
    3.0
    """
    x = _series("x", x)
    y = _series("y", y)
    if len(x) != len(y):
        raise ValueError(f"x and y must have the same length, got {len(x)} and {len(y)}")
    if detrend not in _DETRENDS:
        raise ValueError(f"detrend={detrend!r} must be one of {list(_DETRENDS)}")
    x = _detrend(x, detrend)
    y = _detrend(y, detrend)
    if not isinstance(max_lag, (int, np.integer)) or not 0 <= max_lag <= len(x) - 3:
        raise ValueError(f"max_lag={max_lag!r} must be an integer in [0, {len(x) - 3}] "
                         f"for series of length {len(x)}")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r} must be a positive finite number (s)")
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.full(len(lags), np.nan)
    n = len(x)
    for j, k in enumerate(lags):
        a, b = (x[:n - k], y[k:]) if k >= 0 else (x[-k:], y[:n + k])
        a = a - a.mean()
        b = b - b.mean()
        den = np.sqrt((a @ a) * (b @ b))
        if den > 0:
            corr[j] = (a @ b) / den
    if np.all(np.isnan(corr)):
        j = max_lag
        best = np.nan
    else:
        j = int(np.nanargmax(corr))
        best = float(corr[j])
    scale = 1.0 if dt is None else float(dt)
    out_lags = lags * scale if dt is not None else lags
    return LaggedCorrelation(out_lags, corr, float(lags[j] * scale), best)
