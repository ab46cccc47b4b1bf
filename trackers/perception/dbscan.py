"""DBSCAN for 2D points with exactly scikit-learn's labels, compiled for lidar scans.

:func:`dbscan` returns the labels ``sklearn.cluster.DBSCAN(eps, min_samples).fit(points)``
would: the same clusters, numbered the same way, the same noise points (-1), and border
points assigned as scikit-learn assigns them. scikit-learn expands clusters in index order
from the lowest-index unlabelled core point, so

* the clusters are the connected components of the core points (two core points are joined
  when within ``eps``), numbered in increasing order of their lowest core index;
* a border point (not core, but within ``eps`` of a core point) joins the lowest-numbered
  cluster among its core neighbours (the first that reaches it);
* everything else is noise.

Neighbourhoods use scikit-learn's KD-tree test ``dx*dx + dy*dy <= eps*eps`` in float64
(the point itself included when counting ``min_samples``). The compiled kernel
(:func:`labels_kernel`, :mod:`trackers.numerics.jit`) finds every pair within ``eps`` once, either by
testing all pairs (up to ``_DENSE_MAX_N`` points) or from a grid of cells a little larger than
``eps`` (each point against the rest of its cell and the four cells after it), listing each
point's neighbours, then joins the components of the core points by union-find, numbers them
by lowest core index and gives each border point the lowest cluster number among its core
neighbours. Which pairs exist, hence the labels, does not depend on the order the points are
visited in. Memory is O(number of candidate pairs tested).

scikit-learn's ``NearestNeighbors`` (which ``DBSCAN`` uses, ``n_neighbors`` left at its default
5) switches to brute force when ``n_neighbors >= n // 2``, i.e. for n <= 11 points, where
distances come from the BLAS expansion ``|a|^2 - 2 a.b + |b|^2`` whose rounding depends on the
BLAS build. For such tiny inputs the kernel answers only when no pair's squared distance is
within that rounding error of ``eps**2`` (then both neighbourhood tests agree); otherwise, and
where the grid would not fit an int64 key (extent / eps beyond 2**30), the fast backend calls
scikit-learn itself.
"""

from __future__ import annotations

import numpy as np
from numba import types

from trackers.numerics.jit import jit

__all__ = ["BACKENDS", "dbscan", "dbscan_fast", "dbscan_sklearn", "fast_labels_xy",
           "labels_kernel"]  # fmt: skip

BACKENDS = ("fast", "sklearn")
_MAX_CELLS = float(2**30)
_SKLEARN_BRUTE_MAX_N = 11  # 5 >= n // 2, see the module docstring
_BRUTE_RTOL = 1e-9  # relative margin of the brute-force ambiguity test
_DENSE_MAX_N = 48  # up to here testing all pairs is the cheaper way to find them (measured)
#: labels_kernel's status: labels valid / scikit-learn must answer
OK, NEEDS_SKLEARN = 0, 1
#: labels_kernel's ``method``: choose by size / all pairs / grid
AUTO, DENSE, GRID = 0, 1, 2


def _check(points, eps, min_samples) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite")
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be finite and > 0, got {eps!r}")
    if isinstance(min_samples, bool) or int(min_samples) != min_samples or min_samples < 1:
        raise ValueError(f"min_samples must be an integer >= 1, got {min_samples!r}")
    return p


def dbscan(points, eps: float, min_samples: int, backend: str = "fast") -> np.ndarray:
    """DBSCAN labels of (n, 2) points: cluster index >= 0 or -1 for noise, (n,) intp.

    Args:
        points: (n, 2) finite coordinates (any units; ``eps`` in the same units).
        eps: neighbourhood radius, > 0 (inclusive).
        min_samples: neighbours (the point included) that make a point core, >= 1.
        backend: ``"fast"`` (this module's kernel) or ``"sklearn"`` (scikit-learn itself).

    Raises:
        ValueError: on malformed points, eps, min_samples or backend.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    p = _check(points, eps, min_samples)
    if backend == "sklearn":
        return sklearn_labels(p, float(eps), int(min_samples))
    return fast_labels_xy(p[:, 0].copy(), p[:, 1].copy(), float(eps), int(min_samples))


def dbscan_fast(points, eps: float, min_samples: int) -> np.ndarray:
    """:func:`dbscan` with the fast backend."""
    return dbscan(points, eps, min_samples, "fast")


def dbscan_sklearn(points, eps: float, min_samples: int) -> np.ndarray:
    """:func:`dbscan` with the scikit-learn backend."""
    return dbscan(points, eps, min_samples, "sklearn")


def sklearn_labels(p: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """scikit-learn's DBSCAN labels of validated (n, 2) float64 points, (n,) intp."""
    if len(p) == 0:
        return np.zeros(0, np.intp)
    from sklearn.cluster import DBSCAN

    return DBSCAN(eps=eps, min_samples=min_samples).fit(p).labels_.astype(np.intp)


def fast_labels_xy(x: np.ndarray, y: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """The fast backend's labels of the points ``(x, y)``, for callers that hold validated
    data: ``x``, ``y`` (n,) finite float64, ``eps`` > 0 float, ``min_samples`` >= 1 int (not
    checked here; :func:`dbscan` is the checked entry point)."""
    labels, status = labels_kernel(x, y, eps, min_samples, AUTO)
    if status != OK:
        return sklearn_labels(np.stack((x, y), axis=1), eps, min_samples)
    return labels


_RO_F1 = types.Array(types.float64, 1, "A", readonly=True)
_I1 = types.int64[::1]


@jit
def _brute_ambiguous(x, y, eps2):
    """Whether scikit-learn's brute-force neighbourhoods (n <= 11) might differ from the exact
    test ``dx*dx + dy*dy <= eps2``: some pair's squared distance lies within the rounding
    error of the BLAS expansion ``|a|^2 - 2 a.b + |b|^2`` (a few ulps of ``|a|^2 + |b|^2``;
    the margin here is ~10^7 ulps) of ``eps2``. Otherwise both give the same neighbourhoods,
    hence (same expansion order) the same labels, and the kernel can answer."""
    n = len(x)
    for i in range(n):
        sqi = x[i] * x[i] + y[i] * y[i]
        for j in range(i, n):  # the point with itself too (d2 = 0)
            dx = x[i] - x[j]
            dy = y[i] - y[j]
            d2 = dx * dx + dy * dy
            sqj = x[j] * x[j] + y[j] * y[j]
            if abs(d2 - eps2) <= _BRUTE_RTOL * (sqi + sqj + eps2):
                return True
    return False


@jit
def _grid_ranges(x, y, eps, order, hi0, lo1, hi1, c1, c2):
    """Sort the points by grid cell and give each sorted position ``s`` its candidates.

    Cells are a little larger than ``eps`` (pairs within eps are never two cells apart
    however the division rounds); key ``cx * ny + cy + 1`` (``ny`` = max(cy) + 3, so rows
    -1 .. ny - 2 of a column are contiguous keys never shared with the next column). Fills
    ``order`` (sorted position -> index) and, for the point's key ``k``, its own column's
    candidates ``[s + 1, hi0[s])`` (the rest of its cell and the cell above: keys < k + 2)
    and the next column's ``[lo1[s], hi1[s])`` (rows cy - 1 .. cy + 1: keys k + ny - 1 ..
    k + ny + 1). ``c1``, ``c2`` (n,) are scratch. False: the grid would not fit an int64 key.
    """
    n = len(x)
    inv = 1.0 / (eps * (1.0 + 1e-9))
    x0 = x[0]
    x1 = x[0]
    y0 = y[0]
    y1 = y[0]
    for i in range(1, n):
        x0 = min(x0, x[i])
        x1 = max(x1, x[i])
        y0 = min(y0, y[i])
        y1 = max(y1, y[i])
    if (x1 - x0) * inv >= _MAX_CELLS or (y1 - y0) * inv >= _MAX_CELLS:
        return False
    mx = 0
    my = 0
    for i in range(n):
        cx = np.int64((x[i] - x0) * inv)
        cy = np.int64((y[i] - y0) * inv)
        c1[i] = cx
        c2[i] = cy
        mx = max(mx, cx)
        my = max(my, cy)
    ny = my + 3
    n_cells = (mx + 2) * ny  # one empty column on the right
    key = c1
    for i in range(n):
        key[i] = c1[i] * ny + c2[i] + 1
    if n_cells <= 16 * n:
        # counting sort; first[k] then ends key k's points: first position with key >= k + 1
        first = np.zeros(n_cells + 1, np.int64)
        for i in range(n):
            first[key[i] + 1] += 1
        for k in range(n_cells):
            first[k + 1] += first[k]
        for i in range(n):
            k = key[i]
            order[first[k]] = i
            first[k] += 1
        for s in range(n):
            k = key[order[s]]
            hi0[s] = first[k + 1]
            lo1[s] = first[k + ny - 2]
            hi1[s] = first[k + ny + 1]
        return True
    # sparse grid: sort the keys (the order within a cell does not matter), then three
    # monotone sweeps find the same boundaries
    order[:] = np.argsort(key)
    skey = c2
    for s in range(n):
        skey[s] = key[order[s]]
    p0 = 0
    p1 = 0
    p2 = 0
    for s in range(n):
        k = skey[s]
        while p0 < n and skey[p0] < k + 2:
            p0 += 1
        while p1 < n and skey[p1] < k + ny - 1:
            p1 += 1
        while p2 < n and skey[p2] < k + ny + 2:
            p2 += 1
        hi0[s] = p0
        lo1[s] = p1
        hi1[s] = p2
    return True


@jit
def _root(parent, a):
    """Root of ``a`` in the forest ``parent``, halving the path on the way."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@jit(signature_or_function=types.Tuple((_I1, types.int64))(
    _RO_F1, _RO_F1, types.float64, types.int64, types.int64))  # fmt: skip
def labels_kernel(x, y, eps, min_samples, method):
    """``(labels (n,) int64, status)`` of DBSCAN on the points ``(x[i], y[i])`` (finite),
    ``eps`` > 0, ``min_samples`` >= 1; ``method`` AUTO (all pairs up to ``_DENSE_MAX_N``
    points, else the grid), DENSE or GRID. ``status`` NEEDS_SKLEARN (labels then empty): the
    neighbourhoods scikit-learn uses may differ from the exact test, ask it instead.

    The points are put in an order (the index order for DENSE, by grid cell for GRID) in
    which each one's candidate neighbours after it are two ranges; pass 1 tests every
    candidate once (``dx*dx + dy*dy <= eps**2``), counting neighbours and listing them per
    point; pass 2 joins the components of the core points (union-find) and keeps the
    core-border pairs; the clusters are then numbered by lowest core index, and a border
    point takes the lowest number among its core neighbours. The pairs found, hence the
    labels, do not depend on the order.
    """
    n = len(x)
    if n == 0:
        return np.zeros(0, np.int64), OK
    eps2 = eps * eps
    if n <= _SKLEARN_BRUTE_MAX_N and _brute_ambiguous(x, y, eps2):
        return np.zeros(0, np.int64), NEEDS_SKLEARN
    # one work array: order, position of each index, the two candidate ranges, neighbour
    # count, union-find parent (sorted positions throughout)
    iw = np.empty(7 * n, np.int64)
    order = iw[0:n]
    pos = iw[n : 2 * n]
    hi0 = iw[2 * n : 3 * n]
    lo1 = iw[3 * n : 4 * n]
    hi1 = iw[4 * n : 5 * n]
    deg = iw[5 * n : 6 * n]
    parent = iw[6 * n : 7 * n]
    if method == DENSE or (method == AUTO and n <= _DENSE_MAX_N):
        for s in range(n):
            order[s] = s
            hi0[s] = n
            lo1[s] = 0
            hi1[s] = 0
    elif not _grid_ranges(x, y, eps, order, hi0, lo1, hi1, deg, parent):
        return np.zeros(0, np.int64), NEEDS_SKLEARN
    fw = np.empty(2 * n)
    sx = fw[0:n]
    sy = fw[n : 2 * n]
    n_cand = 1
    for s in range(n):
        i = order[s]
        pos[i] = s
        sx[s] = x[i]
        sy[s] = y[i]
        n_cand += (hi0[s] - s - 1) + (hi1[s] - lo1[s])
    # pass 1: every candidate tested once; nbr[lo1[s]:hi1[s]] then lists s's neighbours
    # after it (branch-free: each candidate is written, and kept by advancing m)
    nbr = np.empty(n_cand, np.int64)
    deg[:] = 0
    m = 0
    for s in range(n):
        xs = sx[s]
        ys = sy[s]
        m0 = m
        for part in range(2):
            lo = s + 1 if part == 0 else lo1[s]
            hi = hi0[s] if part == 0 else hi1[s]
            for t in range(lo, hi):
                dx = xs - sx[t]
                dy = ys - sy[t]
                h = dx * dx + dy * dy <= eps2
                nbr[m] = t
                m += h
                deg[t] += h
        deg[s] += m - m0
        lo1[s] = m0
        hi1[s] = m
    # core: min_samples neighbours counting itself
    need = min_samples - 1
    n_border = 0
    for s in range(n):
        parent[s] = s
        if deg[s] < need:
            n_border += deg[s]
    border = np.empty(2 * n_border, np.int64)  # (core, border) pairs
    nb = 0
    # pass 2: core-core pairs join components (roots: lowest sorted position)
    for s in range(n):
        if deg[s] >= need:
            a = _root(parent, s)
            for q in range(lo1[s], hi1[s]):
                t = nbr[q]
                if deg[t] >= need:
                    if parent[t] == a:  # already joined (a is a root): skip the walk
                        continue
                    b = _root(parent, t)
                    if a < b:
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
                        a = b
                else:
                    border[nb] = s
                    border[nb + 1] = t
                    nb += 2
        else:
            for q in range(lo1[s], hi1[s]):
                t = nbr[q]
                if deg[t] >= need:
                    border[nb] = t
                    border[nb + 1] = s
                    nb += 2
    number = hi0  # cluster number of each root
    number[:] = -1
    labels = np.full(n, -1, np.int64)
    cluster = 0
    for i in range(n):  # in index order: clusters numbered by lowest core index
        s = pos[i]
        if deg[s] >= need:
            r = _root(parent, s)
            if number[r] < 0:
                number[r] = cluster
                cluster += 1
            labels[i] = number[r]
    for q in range(0, nb, 2):
        c = labels[order[border[q]]]
        b = order[border[q + 1]]
        if labels[b] == -1 or c < labels[b]:
            labels[b] = c
    return labels, OK
