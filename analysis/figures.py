"""Figures of the paper's kinds with matplotlib (Agg backend): r-z maps with
the mean director as black ovals, kymographs and time series.

Every function draws into ``ax`` (a new figure if None) and returns the
matplotlib Figure; :func:`save` writes it as PNG and closes it.
"""
import numpy as np


def _mpl():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - matplotlib is a dependency
        raise ImportError("asefilm.analysis.figures needs matplotlib: "
                          "pip install matplotlib") from exc
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def _axes(ax, figsize=(5.0, 4.0)):
    plt = _mpl()
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax.figure, ax


def rz_map(r_edges, z_edges, values, director=None, ax=None, label="", cmap="viridis",
           vmin=None, vmax=None, title=None, count=None, min_count=1):
    """Colour map of a binned quantity in the (r, z) plane.

    Parameters
    ----------
    r_edges : (nr + 1,) um
    z_edges : (nz + 1,) um
    values : (nr, nz)
        NaN bins are left blank.
    director : (nr, nz, 3), optional
        Mean director in (e_r, e_theta, e_z) components: drawn as a black
        oval per bin, long axis along its (r, z) projection, of length
        proportional to the projected length (a director along e_theta
        shows as a small circle).
    label : str
        Colour-bar label with its unit.
    count, min_count : (nr, nz) int array, int
        Cells per bin; bins with fewer than ``min_count`` are left blank
        with their oval (an order parameter of one cell is 1 by definition,
        of a few biased high).
    """
    from matplotlib.patches import Ellipse

    fig, ax = _axes(ax)
    v = np.array(values, dtype=float)
    if count is not None:
        c = np.asarray(count)
        if c.shape != v.shape:
            raise ValueError(f"count has shape {c.shape}, values {v.shape}: they must match")
        if int(min_count) < 1:
            raise ValueError(f"min_count={min_count!r} must be an integer >= 1")
        v[c < int(min_count)] = np.nan
    mesh = ax.pcolormesh(r_edges, z_edges, v.T, cmap=cmap, vmin=vmin, vmax=vmax,
                         shading="flat")
    fig.colorbar(mesh, ax=ax, label=label)
    if director is not None:
        d = np.asarray(director, dtype=float)
        rc = 0.5 * (r_edges[1:] + r_edges[:-1])
        zc = 0.5 * (z_edges[1:] + z_edges[:-1])
        size = 0.85 * min(np.diff(r_edges).min(), np.diff(z_edges).min())
        for i, r in enumerate(rc):
            for k, z in enumerate(zc):
                dr, dz = d[i, k, 0], d[i, k, 2]
                if not (np.isfinite(dr) and np.isfinite(dz) and np.isfinite(v[i, k])):
                    continue
                proj = np.hypot(dr, dz)
                ax.add_patch(Ellipse((r, z), width=max(size * proj, 0.3 * size),
                                     height=0.3 * size,
                                     angle=np.degrees(np.arctan2(dz, dr)),
                                     facecolor="none", edgecolor="black", linewidth=0.6))
    ax.set_xlabel("r (um)")
    ax.set_ylabel("z (um)")
    ax.set_aspect("equal")
    if title:
        ax.set_title(title)
    return fig


def kymograph(time, r_edges, values, ax=None, label="", cmap="viridis", time_unit="h",
              title=None):
    """Kymograph: ``values`` (T, nbins) against time (s) and r (um)."""
    fig, ax = _axes(ax)
    scale = {"s": 1.0, "min": 60.0, "h": 3600.0}[time_unit]
    t = np.asarray(time, dtype=float) / scale
    if len(t) > 1:
        mid = 0.5 * (t[1:] + t[:-1])
        t_edges = np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])
    else:
        t_edges = np.array([t[0] - 0.5, t[0] + 0.5])
    mesh = ax.pcolormesh(t_edges, r_edges, np.asarray(values, dtype=float).T, cmap=cmap,
                         shading="flat")
    fig.colorbar(mesh, ax=ax, label=label)
    ax.set_xlabel(f"time ({time_unit})")
    ax.set_ylabel("r (um)")
    if title:
        ax.set_title(title)
    return fig


def time_series(time, series, ax=None, ylabel="", time_unit="h", logy=False, title=None):
    """Lines of ``series`` {label: (T,)} against time (s)."""
    fig, ax = _axes(ax)
    scale = {"s": 1.0, "min": 60.0, "h": 3600.0}[time_unit]
    t = np.asarray(time, dtype=float) / scale
    for name, y in series.items():
        ax.plot(t, y, label=name)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(f"time ({time_unit})")
    ax.set_ylabel(ylabel)
    if len(series) > 1:
        ax.legend()
    if title:
        ax.set_title(title)
    return fig


def save(fig, path, dpi=120):
    """Write ``fig`` as PNG and close it; returns ``path``."""
    plt = _mpl()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
