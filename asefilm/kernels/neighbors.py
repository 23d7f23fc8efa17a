"""Cell-list construction of a half Verlet list of rod pairs, with a skin.

A pair (i, j), i < j, enters the list when the distance between the two
centre segments is below ``r_i + r_j + skin``.  Because every point of a
segment moves by at most the larger displacement of its two end points, the
list stays complete until some end point has moved by more than ``skin/2``
since the build (see :func:`max_endpoint_displacement`).
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange
from .geometry import segment_distance2


@njit(**JIT)
def _bins(x, bsize, max_bins):
    n = x.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = np.inf
        hi[d] = -np.inf
    for i in range(n):
        for d in range(3):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            if v > hi[d]:
                hi[d] = v
    # grow the bin size until the grid is at most max_bins
    while True:
        nb = np.empty(3, np.int64)
        tot = 1
        for d in range(3):
            nb[d] = max(1, int((hi[d] - lo[d]) / bsize) + 1)
            tot *= nb[d]
        if tot <= max_bins:
            break
        bsize *= 1.26
    binof = np.empty(n, np.int64)
    for i in range(n):
        bx = min(int((x[i, 0] - lo[0]) / bsize), nb[0] - 1)
        by = min(int((x[i, 1] - lo[1]) / bsize), nb[1] - 1)
        bz = min(int((x[i, 2] - lo[2]) / bsize), nb[2] - 1)
        binof[i] = (bx * nb[1] + by) * nb[2] + bz
    nbt = nb[0] * nb[1] * nb[2]
    start = np.zeros(nbt + 1, np.int64)
    for i in range(n):
        start[binof[i] + 1] += 1
    for b in range(nbt):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        b = binof[i]
        order[fill[b]] = i
        fill[b] += 1
    return nb, binof, start, order


@njit(**JIT)
def _scan(i, x, u, h, r, skin, maxh, maxr, nb, binof, start, order, out, pos):
    """Count (out is None-like: pos < 0) or write the neighbours j > i of i."""
    b = binof[i]
    bz = b % nb[2]
    by = (b // nb[2]) % nb[1]
    bx = b // (nb[1] * nb[2])
    cnt = 0
    reach_c = h[i] + maxh + r[i] + maxr + skin
    for ix in range(max(bx - 1, 0), min(bx + 2, nb[0])):
        for iy in range(max(by - 1, 0), min(by + 2, nb[1])):
            for iz in range(max(bz - 1, 0), min(bz + 2, nb[2])):
                bb = (ix * nb[1] + iy) * nb[2] + iz
                for q in range(start[bb], start[bb + 1]):
                    j = order[q]
                    if j <= i:
                        continue
                    dx = x[i, 0] - x[j, 0]
                    dy = x[i, 1] - x[j, 1]
                    dz = x[i, 2] - x[j, 2]
                    cut = r[i] + r[j] + skin
                    rc = h[i] + h[j] + cut
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 >= rc * rc or d2 >= reach_c * reach_c:
                        continue
                    s2 = segment_distance2(x[i, 0], x[i, 1], x[i, 2], u[i, 0], u[i, 1], u[i, 2], h[i],
                                           x[j, 0], x[j, 1], x[j, 2], u[j, 0], u[j, 1], u[j, 2], h[j])
                    if s2 < cut * cut:
                        if pos >= 0:
                            out[pos + cnt] = j
                        cnt += 1
    return cnt


@dual
def build_half_list(x, u, h, r, skin):
    """Half neighbour list in CSR form.

    Parameters
    ----------
    x : (N, 3) float64, um
        Segment centres.
    u : (N, 3) float64
        Unit directors (zero for spheres).
    h : (N,) float64, um
        Half lengths ``L/2``.
    r : (N,) float64, um
        Radii.
    skin : float, um

    Returns
    -------
    offsets : (N+1,) int64
    neighbors : (M,) int64
        Neighbours of i (all > i) are ``neighbors[offsets[i]:offsets[i+1]]``.
    """
    n = x.shape[0]
    maxh = 0.0
    maxr = 0.0
    for i in range(n):
        maxh = max(maxh, h[i])
        maxr = max(maxr, r[i])
    bsize = 2.0 * maxh + 2.0 * maxr + skin
    nb, binof, start, order = _bins(x, bsize, 4 * n + 64)
    counts = np.zeros(n, np.int64)
    dummy = np.empty(0, np.int64)
    for i in prange(n):
        counts[i] = _scan(i, x, u, h, r, skin, maxh, maxr, nb, binof, start, order, dummy, -1)
    offsets = np.zeros(n + 1, np.int64)
    for i in range(n):
        offsets[i + 1] = offsets[i] + counts[i]
    nbr = np.empty(offsets[n], np.int64)
    for i in prange(n):
        _scan(i, x, u, h, r, skin, maxh, maxr, nb, binof, start, order, nbr, offsets[i])
    return offsets, nbr


@dual
def max_endpoint_displacement(x, u, h, ref_a, ref_b):
    """Largest displacement (um) of a segment end point since the reference."""
    n = x.shape[0]
    best = np.zeros(n)
    for i in prange(n):
        m = 0.0
        for sgn in (-1.0, 1.0):
            dx = x[i, 0] + sgn * h[i] * u[i, 0]
            dy = x[i, 1] + sgn * h[i] * u[i, 1]
            dz = x[i, 2] + sgn * h[i] * u[i, 2]
            if sgn < 0:
                dx -= ref_a[i, 0]
                dy -= ref_a[i, 1]
                dz -= ref_a[i, 2]
            else:
                dx -= ref_b[i, 0]
                dy -= ref_b[i, 1]
                dz -= ref_b[i, 2]
            m = max(m, dx * dx + dy * dy + dz * dz)
        best[i] = m
    mx = 0.0
    for i in range(n):
        mx = max(mx, best[i])
    return math.sqrt(mx)


def chunk_bounds(offsets: np.ndarray, nchunks: int) -> np.ndarray:
    """Split agents into ``nchunks`` ranges holding about equal numbers of pairs."""
    n = len(offsets) - 1
    m = offsets[-1]
    if n == 0:
        return np.zeros(2, np.int64)
    targets = np.linspace(0, m, nchunks + 1)
    b = np.searchsorted(offsets, targets, side="left").astype(np.int64)
    b[0] = 0
    b[-1] = n
    return np.maximum.accumulate(np.minimum(b, n))
