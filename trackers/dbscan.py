"""DBSCAN for 2D points with exactly scikit-learn's labels, several times faster on lidar scans.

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
(the point itself included when counting ``min_samples``). The fast kernel bins points into a
grid of cell size ``eps``, collects candidate pairs from a cell's own column and the next
column (each unordered pair once), labels components by vectorised union-find whose initial
forest already links runs of consecutive core points (a scan's natural order), and resolves
border points with a scatter-minimum. Memory is O(number of pairs within eps).

scikit-learn's ``NearestNeighbors`` (which ``DBSCAN`` uses, ``n_neighbors`` left at its default
5) switches to brute force when ``n_neighbors >= n // 2``, i.e. for n <= 11 points, where
distances come from the BLAS expansion ``|a|^2 - 2 a.b + |b|^2`` whose rounding depends on the
BLAS build. For such tiny inputs the fast kernel answers only when no pair's squared
distance is within that rounding error of ``eps**2`` (then both neighbourhood tests agree);
otherwise, and where the grid would not fit an int64 key (extent / eps beyond 2**30), the
fast backend calls scikit-learn itself.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BACKENDS", "dbscan", "dbscan_fast", "dbscan_sklearn"]

BACKENDS = ("fast", "sklearn")
_MAX_CELLS = float(2**30)
_SKLEARN_BRUTE_MAX_N = 11  # 5 >= n // 2, see the module docstring
_BRUTE_RTOL = 1e-9  # relative margin of _brute_ambiguous
_DENSE_MAX_N = 96  # up to here the (n, n) kernel is the cheaper one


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
        return _sklearn(p, float(eps), int(min_samples))
    return _fast(p, float(eps), int(min_samples))


def dbscan_fast(points, eps: float, min_samples: int) -> np.ndarray:
    """:func:`dbscan` with the fast backend."""
    return dbscan(points, eps, min_samples, "fast")


def dbscan_sklearn(points, eps: float, min_samples: int) -> np.ndarray:
    """:func:`dbscan` with the scikit-learn backend."""
    return dbscan(points, eps, min_samples, "sklearn")


def _sklearn(p: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    if len(p) == 0:
        return np.zeros(0, np.intp)
    from sklearn.cluster import DBSCAN

    return DBSCAN(eps=eps, min_samples=min_samples).fit(p).labels_.astype(np.intp)


def _brute_ambiguous(x: np.ndarray, y: np.ndarray, eps2: float) -> bool:
    """Whether scikit-learn's brute-force neighbourhoods (n <= 11) might differ from the exact
    test ``dx*dx + dy*dy <= eps2``: some pair's squared distance lies within the rounding
    error of the BLAS expansion ``|a|^2 - 2 a.b + |b|^2`` (a few ulps of ``|a|^2 + |b|^2``;
    the margin here is ~10^7 ulps) of ``eps2``. Otherwise both give the same neighbourhoods,
    hence (same expansion order) the same labels, and the fast kernel can answer."""
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    sq = x * x + y * y
    tol = _BRUTE_RTOL * (sq[:, None] + sq[None, :] + eps2)
    return bool((np.abs(dx * dx + dy * dy - eps2) <= tol).any())


def _fast(p: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    return fast_labels_xy(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), eps,
                          min_samples)  # fmt: skip


def fast_labels_xy(x: np.ndarray, y: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """The fast backend's labels of the points ``(x, y)``, for callers that hold validated
    data: ``x``, ``y`` (n,) finite contiguous float64, ``eps`` > 0 float, ``min_samples`` >= 1
    int (not checked here; :func:`dbscan` is the checked entry point)."""
    n = len(x)
    if n == 0:
        return np.zeros(0, np.intp)
    eps2 = eps * eps
    if n <= _DENSE_MAX_N:
        return _dense_labels(x, y, eps, eps2, min_samples)
    return _grid_labels(x, y, eps, eps2, min_samples)


def _dense_labels(x: np.ndarray, y: np.ndarray, eps: float, eps2: float, min_samples: int):
    """Labels from the full (n, n) neighbourhood matrix: fewer, larger numpy operations than
    the grid kernel, cheaper for a few dozen points. Components of the core points by min-label
    propagation with pointer jumping: ``lab[v]`` is always a core point of ``v``'s component
    with index <= ``v``, so at the fixed point it is the component's lowest core index."""
    n = len(x)
    dx = x[:, None] - x
    dy = y[:, None] - y
    d2 = dx * dx
    d2 += dy * dy
    if n <= _SKLEARN_BRUTE_MAX_N:  # _brute_ambiguous on the same squared distances
        sq = x * x + y * y
        if (np.abs(d2 - eps2) <= _BRUTE_RTOL * (sq[:, None] + sq + eps2)).any():
            return _sklearn(np.stack((x, y), axis=1), eps, min_samples)
    adj = d2 <= eps2  # symmetric (the squares of dx and -dx are equal), diagonal True
    ci = (np.add.reduce(adj, axis=1) >= min_samples).nonzero()[0]
    nc = len(ci)
    if nc == 0:
        return np.full(n, -1, np.intp)
    to_core = adj[:, ci]  # (n, nc)
    cadj = to_core[ci]  # (nc, nc) core-core links
    # start from runs of consecutive linked core points (a scan's order)
    arc = np.arange(nc)
    run_start = np.ones(nc, bool)
    run_start[1:] = ~np.diagonal(cadj, 1)
    lab = np.maximum.accumulate(np.where(run_start, arc, 0))
    # lab is non-decreasing, so the least label among a point's core neighbours is that of
    # its first core neighbour (argmax of a boolean row): a cheap fixed-point test
    monotone = bool((lab[cadj.argmax(axis=1)] == lab).all())
    if not monotone:
        while True:
            m = np.where(cadj, lab, nc).min(axis=1)  # <= lab: the diagonal is set
            m = m[m]
            if np.array_equal(m, lab):  # then the propagation itself changed nothing
                break
            lab = m
    rank = np.cumsum(lab == arc)
    rank -= 1
    clab = rank[lab]  # cluster number of each core point, numbered by lowest core index
    # every point takes the lowest cluster number among its core neighbours: a core point
    # its own cluster's (all its core neighbours share it), a border point the first cluster
    # that reaches it, the rest none (noise)
    if monotone:  # clab is non-decreasing too: the first core neighbour has the lowest
        first = to_core.argmax(axis=1)
        labels = clab[first]
        labels[~to_core[np.arange(n), first]] = -1
    else:
        labels = np.where(to_core, clab, nc).min(axis=1)
        labels[labels == nc] = -1
    return labels


def _grid_labels(x: np.ndarray, y: np.ndarray, eps: float, eps2: float, min_samples: int):
    """Labels from candidate pairs of a grid of cell size ~eps (memory O(pairs within eps))."""
    n = len(x)
    if n <= _SKLEARN_BRUTE_MAX_N and _brute_ambiguous(x, y, eps2):
        return _sklearn(np.stack((x, y), axis=1), eps, min_samples)
    # cells a little larger than eps, so pairs within eps are never two cells apart however
    # the division rounds
    inv = 1.0 / (eps * (1.0 + 1e-9))
    x0, y0 = x.min(), y.min()
    if (x.max() - x0) * inv >= _MAX_CELLS or (y.max() - y0) * inv >= _MAX_CELLS:
        return _sklearn(np.stack((x, y), axis=1), eps, min_samples)
    cx = ((x - x0) * inv).astype(np.int64)
    cy = ((y - y0) * inv).astype(np.int64)
    ny = int(cy.max()) + 3
    key = cx * ny + cy
    order = np.argsort(key, kind="stable")
    skey = key[order]
    # candidate ranges in sorted order, for the point at sorted position s:
    #  own column: cells cy .. cy+1, positions after s  -> [s + 1, first key >= key + 2)
    #  next column: cells cy-1 .. cy+1 of cx+1          -> [first >= key+ny-1, first >= key+ny+2)
    needles = np.concatenate((skey + 2, skey + (ny - 1), skey + (ny + 2)))
    n_cells = (int(cx.max()) + 2) * ny + 3  # every needle is < n_cells
    if n_cells <= 16 * n:
        # dense table: first sorted position with key >= K is the count of keys < K
        first = np.zeros(n_cells + 1, np.int64)
        np.cumsum(np.bincount(skey, minlength=n_cells), out=first[1:])
        ends = first[needles]
    else:
        ends = np.searchsorted(skey, needles)
    ar = np.arange(n)
    lo = np.concatenate((ar + 1, ends[n : 2 * n]))
    cnt = np.concatenate((ends[:n], ends[2 * n :])) - lo
    cs = np.cumsum(cnt)
    i = np.repeat(np.concatenate((ar, ar)), cnt)
    j = np.arange(int(cs[-1])) + np.repeat(lo - cs + cnt, cnt)
    xs = x[order]
    ys = y[order]
    dx = xs[i] - xs[j]
    dy = ys[i] - ys[j]
    within = dx * dx + dy * dy <= eps2
    i = order[i[within]]  # original indices; every unordered pair within eps exactly once
    j = order[j[within]]
    core = (np.bincount(i, minlength=n) + np.bincount(j, minlength=n)) >= min_samples - 1

    # union-find over core-core pairs; parents point to lower indices, roots are the lowest
    # core index of their component. Start from runs of consecutive linked core points.
    dxc = x[1:] - x[:-1]
    dyc = y[1:] - y[:-1]
    run_start = np.ones(n, bool)
    run_start[1:] = ~((dxc * dxc + dyc * dyc <= eps2) & core[1:] & core[:-1])
    parent = np.maximum.accumulate(np.where(run_start, ar, 0))
    both = core[i] & core[j]
    ei = i[both]
    ej = j[both]
    while True:
        pi = parent[ei]
        pj = parent[ej]
        differ = pi != pj
        if not differ.any():
            break
        pi = pi[differ]
        pj = pj[differ]
        np.minimum.at(parent, pi, pj)
        np.minimum.at(parent, pj, pi)
        while True:  # pointer jumping until every node points at its root
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped
    is_root = core & (parent == ar)
    rank = np.cumsum(is_root) - 1
    labels = np.where(core, rank[parent], n)
    # border points: lowest cluster number among core neighbours (both pair orientations)
    b = core[j] & ~core[i]
    np.minimum.at(labels, i[b], labels[j[b]])
    b = core[i] & ~core[j]
    np.minimum.at(labels, j[b], labels[i[b]])
    labels[labels == n] = -1
    return labels.astype(np.intp, copy=False)
