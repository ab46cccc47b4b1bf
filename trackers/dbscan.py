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
(:func:`labels_kernel`, :mod:`trackers.jit`) finds every pair within ``eps`` once, either by
testing all pairs (up to ``_DENSE_MAX_N`` points) or from a grid of cells a little larger than
``eps`` (each point against the rest of its cell and the four cells after it), then labels
the components of the core points by union-find (roots are the lowest indices) and gives each
border point the lowest cluster number among its core neighbours. Memory is O(number of pairs
within eps).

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

from trackers.jit import jit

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
def _pairs_dense(x, y, eps2):
    """Every unordered pair ``i < j`` with ``dx*dx + dy*dy <= eps2``: ``(ei, ej, count,
    deg)``, ``deg`` (n,) each point's number of pairs."""
    n = len(x)
    ei = np.empty(n * (n - 1) // 2, np.int64)
    ej = np.empty(n * (n - 1) // 2, np.int64)
    deg = np.zeros(n, np.int64)
    m = 0
    for i in range(n):
        xi = x[i]
        yi = y[i]
        di = 0
        for j in range(i + 1, n):
            dx = xi - x[j]
            dy = yi - y[j]
            if dx * dx + dy * dy <= eps2:
                ei[m] = i
                ej[m] = j
                m += 1
                di += 1
                deg[j] += 1
        deg[i] += di
    return ei, ej, m, deg


@jit
def _pairs_grid(x, y, eps, eps2):
    """:func:`_pairs_dense`'s pairs from a grid: cells a little larger than ``eps`` (so pairs
    within eps are never two cells apart however the division rounds), each point tested
    against the later points of its own cell and every point of the four cells after it
    (right column, and the cell above). ``count`` -1: the grid would not fit an int64 key."""
    n = len(x)
    inv = 1.0 / (eps * (1.0 + 1e-9))
    x0 = x.min()
    y0 = y.min()
    if (x.max() - x0) * inv >= _MAX_CELLS or (y.max() - y0) * inv >= _MAX_CELLS:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), -1, np.zeros(0, np.int64)
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    for i in range(n):
        cx[i] = np.int64((x[i] - x0) * inv)
        cy[i] = np.int64((y[i] - y0) * inv)
    # key = cx * ny + cy + 1: rows -1 .. ny - 2 of a column are contiguous keys, never shared
    # with the next column (ny = max(cy) + 3)
    ny = cy.max() + 3
    nxc = cx.max() + 2  # one empty column on the right
    n_cells = nxc * ny
    key = cx * ny + cy + 1
    # points sorted by cell (stable), and first[k] = first sorted position with key >= k
    if n_cells <= 16 * n:
        first = np.zeros(n_cells + 1, np.int64)
        for i in range(n):
            first[key[i] + 1] += 1
        for k in range(n_cells):
            first[k + 1] += first[k]
        order = np.empty(n, np.int64)
        fill = first[:-1].copy()
        for i in range(n):
            k = key[i]
            order[fill[k]] = i
            fill[k] += 1
        dense_table = True
    else:
        order = np.argsort(key, kind="mergesort")
        first = np.zeros(0, np.int64)
        dense_table = False
    skey = key[order]
    # candidate range of each sorted position: own column [s + 1, first key >= k + 2), next
    # column [first key >= k + ny - 1, first key >= k + ny + 2), for the point's key k (its own
    # cell and the one above; rows cy - 1 .. cy + 1 of the next column)
    lo0 = np.arange(1, n + 1)
    hi0 = np.empty(n, np.int64)
    lo1 = np.empty(n, np.int64)
    hi1 = np.empty(n, np.int64)
    for s in range(n):
        k = skey[s]
        if dense_table:
            hi0[s] = first[k + 2]
            lo1[s] = first[k + ny - 1]
            hi1[s] = first[k + ny + 2]
        else:
            hi0[s] = np.searchsorted(skey, k + 2)
            lo1[s] = np.searchsorted(skey, k + ny - 1)
            hi1[s] = np.searchsorted(skey, k + ny + 2)
    n_cand = 0
    for s in range(n):
        n_cand += (hi0[s] - lo0[s]) + (hi1[s] - lo1[s])
    ei = np.empty(n_cand, np.int64)
    ej = np.empty(n_cand, np.int64)
    deg = np.zeros(n, np.int64)
    m = 0
    for s in range(n):
        i = order[s]
        xi = x[i]
        yi = y[i]
        di = 0
        for part in range(2):
            lo, hi = (lo0[s], hi0[s]) if part == 0 else (lo1[s], hi1[s])
            for t in range(lo, hi):
                j = order[t]
                dx = xi - x[j]
                dy = yi - y[j]
                if dx * dx + dy * dy <= eps2:
                    ei[m] = i
                    ej[m] = j
                    m += 1
                    di += 1
                    deg[j] += 1
        deg[i] += di
    return ei, ej, m, deg


@jit
def _root(parent, a):
    """Root of ``a`` in the forest ``parent``, halving the path on the way."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@jit
def _expand(ei, ej, m, deg, min_samples):
    """scikit-learn's labels from the ``m`` unordered pairs ``(ei, ej)`` within eps and each
    point's number of them ``deg``: core points have ``min_samples`` neighbours counting
    themselves; clusters are the components
    of the core points (union-find whose roots are the components' lowest indices), numbered
    by lowest core index; a border point takes the lowest cluster number among its core
    neighbours (the first cluster scikit-learn's expansion reaches it with)."""
    n = len(deg)
    core = np.empty(n, np.bool_)
    parent = np.empty(n, np.int64)
    for i in range(n):
        core[i] = deg[i] + 1 >= min_samples
        parent[i] = i
    for q in range(m):
        a = ei[q]
        b = ej[q]
        if core[a] and core[b]:
            a = _root(parent, a)
            b = _root(parent, b)
            if a < b:  # the lower index stays the root
                parent[b] = a
            elif b < a:
                parent[a] = b
    labels = np.full(n, -1, np.int64)
    cluster = 0
    for i in range(n):  # in index order, so every root is numbered before its members
        if core[i]:
            root = _root(parent, i)
            if root == i:
                labels[i] = cluster
                cluster += 1
            else:
                labels[i] = labels[root]
    for q in range(m):
        a = ei[q]
        b = ej[q]
        if core[a] != core[b]:
            if core[b]:
                a, b = b, a
            if labels[b] == -1 or labels[a] < labels[b]:
                labels[b] = labels[a]
    return labels


@jit(signature_or_function=types.Tuple((_I1, types.int64))(
    _RO_F1, _RO_F1, types.float64, types.int64, types.int64))  # fmt: skip
def labels_kernel(x, y, eps, min_samples, method):
    """``(labels (n,) int64, status)`` of DBSCAN on the points ``(x[i], y[i])`` (finite),
    ``eps`` > 0, ``min_samples`` >= 1; ``method`` AUTO (all pairs up to ``_DENSE_MAX_N``
    points, else the grid), DENSE or GRID. ``status`` NEEDS_SKLEARN (labels then empty): the
    neighbourhoods scikit-learn uses may differ from the exact test, ask it instead."""
    n = len(x)
    if n == 0:
        return np.zeros(0, np.int64), OK
    eps2 = eps * eps
    if n <= _SKLEARN_BRUTE_MAX_N and _brute_ambiguous(x, y, eps2):
        return np.zeros(0, np.int64), NEEDS_SKLEARN
    if method == DENSE or (method == AUTO and n <= _DENSE_MAX_N):
        ei, ej, m, deg = _pairs_dense(x, y, eps2)
    else:
        ei, ej, m, deg = _pairs_grid(x, y, eps, eps2)
        if m < 0:
            return np.zeros(0, np.int64), NEEDS_SKLEARN
    return _expand(ei, ej, m, deg, min_samples), OK
