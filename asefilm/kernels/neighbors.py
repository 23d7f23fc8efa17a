"""Cell-list construction of a half Verlet list of rod pairs, with a skin.

A pair (i, j), i < j, enters the list when the distance between the two
centre segments is below ``r_i + r_j + skin``.  Because every point of a
segment moves by at most the larger displacement of its two end points, the
list stays complete until some end point has moved by more than ``skin/2``
since the build (see :func:`max_endpoint_displacement`).

The build (:func:`build_half_list`) works on a copy of the agents sorted by
bin (so that the candidates of an agent are a few contiguous runs of memory),
with bins of a third of the largest centre distance a listed pair can have
and a 7x7x7 stencil of bins (2.1 times fewer candidates than 3x3x3 bins of
the full distance; measured faster than a 5x5x5 stencil, and insensitive to
the agents' numbering).  Candidates are screened by the overlap of the
segments' bounding boxes grown by ``r + skin/2`` (necessary for a listed
pair; float32, six comparisons in one branch) before the exact segment
distance.  One pass finds the pairs, each agent
writing into its own slots (race-free in parallel); a serial pass turns them
into the CSR list in the original atom order, each row sorted, so the list
is canonical: the same for any binning, thread count or agent order.
"""
import math

import numpy as np

from .._numba import JIT, dual, njit, prange
from .cellcell import segment_closest_minmax

#: stencil half-width in bins; the bin is the largest listed centre distance / STENCIL
STENCIL = 3
#: pair slots per agent of the first pass (an agent with more makes the pass rerun once)
SLOTS = 16
#: growth of the bounding boxes (stored as float32) against round-off:
#: 1e-4 um plus 1e-6 of the coordinate, far above float32's 6e-8 relative
_BOX_ABS = 1e-4
_BOX_REL = 1e-6


@njit(**JIT)
def _grid(x, bsize, max_bins):
    """Bins of edge >= ``bsize`` (at most ``max_bins``): the grid shape, the
    bin of each agent, CSR bin starts and the agents in bin order."""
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
    nb = np.empty(3, np.int64)
    while True:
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
    start, order = counting_sort(binof, nb[0] * nb[1] * nb[2])
    return nb, binof, start, order


@njit(**JIT)
def counting_sort(keys, nbuckets):
    """Stable counting sort of ``keys`` (n,) in ``[0, nbuckets)``: the CSR
    starts (nbuckets + 1,) of each bucket and the indices of ``keys`` in
    bucket order (ties in their original order)."""
    n = keys.shape[0]
    start = np.zeros(nbuckets + 1, np.int64)
    for i in range(n):
        start[keys[i] + 1] += 1
    for b in range(nbuckets):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        b = keys[i]
        order[fill[b]] = i
        fill[b] += 1
    return start, order


@njit(**JIT)
def _scan_sorted(a, ys, us, hs, rs, box, skin, nb, sbin, start, slots, cap):
    """Pairs (a, b), b > a, of sorted agent a; writes up to ``cap`` of them
    into ``slots[a]`` and returns how many there are."""
    bb = sbin[a]
    bz = bb % nb[2]
    by = (bb // nb[2]) % nb[1]
    bx = bb // (nb[1] * nb[2])
    z0 = max(bz - STENCIL, 0)
    z1 = min(bz + STENCIL, nb[2] - 1)
    lox, hix, loy, hiy, loz, hiz = box[a, 0], box[a, 1], box[a, 2], box[a, 3], box[a, 4], box[a, 5]
    cnt = 0
    for ix in range(max(bx - STENCIL, 0), min(bx + STENCIL + 1, nb[0])):
        for iy in range(max(by - STENCIL, 0), min(by + STENCIL + 1, nb[1])):
            row = (ix * nb[1] + iy) * nb[2]
            q0 = max(start[row + z0], a + 1)
            q1 = start[row + z1 + 1]
            for q in range(q0, q1):
                # one branch for the six comparisons (bitwise &: no short circuit)
                if not ((box[q, 0] <= hix) & (box[q, 1] >= lox) & (box[q, 2] <= hiy)
                        & (box[q, 3] >= loy) & (box[q, 4] <= hiz) & (box[q, 5] >= loz)):
                    continue
                cut = rs[a] + rs[q] + skin
                s, t = segment_closest_minmax(ys[a, 0], ys[a, 1], ys[a, 2], us[a, 0], us[a, 1],
                                              us[a, 2], hs[a], ys[q, 0], ys[q, 1], ys[q, 2],
                                              us[q, 0], us[q, 1], us[q, 2], hs[q])
                # as geometry.segment_distance2
                dx = ys[a, 0] + s * us[a, 0] - ys[q, 0] - t * us[q, 0]
                dy = ys[a, 1] + s * us[a, 1] - ys[q, 1] - t * us[q, 1]
                dz = ys[a, 2] + s * us[a, 2] - ys[q, 2] - t * us[q, 2]
                s2 = dx * dx + dy * dy + dz * dz
                if s2 < cut * cut:
                    if cnt < cap:
                        slots[a, cnt] = q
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
        Neighbours of i (all > i, ascending) are
        ``neighbors[offsets[i]:offsets[i+1]]``: every j whose centre
        segment is closer to that of i than ``r_i + r_j + skin``.
    """
    n = x.shape[0]
    maxh = 0.0
    maxr = 0.0
    for i in range(n):
        maxh = max(maxh, h[i])
        maxr = max(maxr, r[i])
    # a listed pair has centre distance < h_i + h_j + r_i + r_j + skin
    reach = 2.0 * maxh + 2.0 * maxr + skin
    nb, binof, start, order = _grid(x, reach / STENCIL, 4 * n + 64)
    # the agents in bin order, with bounding boxes of segment + r + skin/2
    ys = np.empty((n, 3))
    us = np.empty((n, 3))
    hs = np.empty(n)
    rs = np.empty(n)
    sbin = np.empty(n, np.int64)
    box = np.empty((n, 6), np.float32)  # lo x, hi x, lo y, hi y, lo z, hi z
    for a in prange(n):
        i = order[a]
        hs[a] = h[i]
        rs[a] = r[i]
        sbin[a] = binof[i]
        for d in range(3):
            ys[a, d] = x[i, d]
            us[a, d] = u[i, d]
            w = h[i] * abs(u[i, d]) + r[i] + 0.5 * skin
            w += _BOX_ABS + _BOX_REL * (w + abs(x[i, d]))
            box[a, 2 * d] = x[i, d] - w
            box[a, 2 * d + 1] = x[i, d] + w
    cap = SLOTS
    counts = np.empty(n, np.int64)
    while True:
        slots = np.empty((n, cap), np.int32)
        for a in prange(n):
            counts[a] = _scan_sorted(a, ys, us, hs, rs, box, skin, nb, sbin, start, slots, cap)
        most = 0
        for a in range(n):
            most = max(most, counts[a])
        if most <= cap:
            break
        cap = most
    # CSR in the original order: pair (i, j) goes to row min(i, j)
    offsets = np.zeros(n + 1, np.int64)
    for a in range(n):
        i = order[a]
        for k in range(counts[a]):
            j = order[slots[a, k]]
            offsets[min(i, j) + 1] += 1
    for i in range(n):
        offsets[i + 1] += offsets[i]
    nbr = np.empty(offsets[n], np.int64)
    fill = offsets[:-1].copy()
    for a in range(n):
        i = order[a]
        for k in range(counts[a]):
            j = order[slots[a, k]]
            if i < j:
                nbr[fill[i]] = j
                fill[i] += 1
            else:
                nbr[fill[j]] = i
                fill[j] += 1
    # sort each row (insertion sort: rows are short)
    for i in prange(n):
        for k in range(offsets[i] + 1, offsets[i + 1]):
            v = nbr[k]
            m = k - 1
            while m >= offsets[i] and nbr[m] > v:
                nbr[m + 1] = nbr[m]
                m -= 1
            nbr[m + 1] = v
    return offsets, nbr


@dual
def max_endpoint_displacement(x, u, h, ref_a, ref_b):
    """Largest displacement (um) of a segment end point since the reference."""
    n = x.shape[0]
    mx = 0.0
    for i in prange(n):  # a max reduction: no per-agent buffer
        hx = h[i] * u[i, 0]
        hy = h[i] * u[i, 1]
        hz = h[i] * u[i, 2]
        ax = x[i, 0] - hx - ref_a[i, 0]
        ay = x[i, 1] - hy - ref_a[i, 1]
        az = x[i, 2] - hz - ref_a[i, 2]
        bx = x[i, 0] + hx - ref_b[i, 0]
        by = x[i, 1] + hy - ref_b[i, 1]
        bz = x[i, 2] + hz - ref_b[i, 2]
        mx = max(mx, max(ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz))
    return math.sqrt(mx)


@dual
def max_point_displacement(x, ref):
    """Largest displacement (um) of a point since the reference."""
    n = x.shape[0]
    mx = 0.0
    for i in prange(n):
        dx = x[i, 0] - ref[i, 0]
        dy = x[i, 1] - ref[i, 1]
        dz = x[i, 2] - ref[i, 2]
        mx = max(mx, dx * dx + dy * dy + dz * dz)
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
