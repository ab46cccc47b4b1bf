"""Global nearest neighbour association: Mahalanobis cost, chi-square gate, Hungarian solver.

The cost of track i and detection j is the squared Mahalanobis distance of the paper,

    M2_ij = (z_j - H x_i)^T S_ij^-1 (z_j - H x_i),    S_ij = H P_i H^T + R_j,

(``S`` depends on j because every detection carries its own ``R``). A pair is admissible when
``M2_ij <= gate``, with ``gate`` the chi-square quantile of the gate probability (2 degrees of
freedom). :func:`gnn` / :func:`assign` solve the assignment with :func:`solve_lsap`, a
compiled port of ``scipy.optimize.linear_sum_assignment`` (same algorithm, same answer, ties
included, without the Python round trip), on the gated cost, where inadmissible pairs get a
large finite cost ``L`` and are dropped from the answer. ``L`` exceeds the cost of any
admissible assignment, so the result is the admissible assignment with the most pairs and,
among those, the least total cost. Optionally some rows are *preferred* (a tracker's confirmed
tracks): then the most preferred rows are matched first (see :func:`assign`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from trackers.numerics.jit import jit

__all__ = [
    "Association", "assign", "assign_core", "associate", "cost_into", "gate_threshold", "gnn",
    "mahalanobis_cost", "solve_lsap",
]

_NONE = np.zeros(0, np.intp)
_NONE.flags.writeable = False  # shared empty result: read-only, so no state leaks
_NO_PREF = np.zeros(0, np.bool_)  # placeholder when no row is preferred (has no elements)


@dataclass(frozen=True)
class Association:
    """Result of one assignment.

    Attributes:
        matches: (m, 2) intp pairs ``(row, col)`` = (track index, detection index), rows ascending.
        unmatched_rows: (n - m,) ascending track indices without a detection.
        unmatched_cols: (k - m,) ascending detection indices without a track.
    """

    matches: np.ndarray
    unmatched_rows: np.ndarray
    unmatched_cols: np.ndarray


def gate_threshold(probability: float, dof: int = 2) -> float:
    """Chi-square quantile: a true pair's M2 falls below it with ``probability``.

    Raises:
        ValueError: if ``probability`` is not in (0, 1) or ``dof`` < 1.
    """
    if not 0.0 < probability < 1.0:
        raise ValueError(f"gate probability must be in (0, 1), got {probability!r}")
    if dof < 1:
        raise ValueError(f"dof must be >= 1, got {dof!r}")
    return float(chi2.ppf(probability, dof))


@jit
def cost_into(x, P, z, R, out) -> None:
    """Write the (n, k) squared Mahalanobis distances of :func:`mahalanobis_cost` into ``out``
    (compiled; rows of ``x``/``P`` beyond ``out.shape[0]`` are ignored)."""
    for j in range(out.shape[1]):
        z0, z1 = z[j, 0], z[j, 1]
        r00, r01, r11 = R[j, 0, 0], R[j, 0, 1], R[j, 1, 1]
        for i in range(out.shape[0]):
            dx = z0 - x[i, 0]
            dy = z1 - x[i, 2]
            a = P[i, 0, 0] + r00
            b = P[i, 0, 2] + r01
            c = P[i, 2, 2] + r11
            # (c dx^2 - 2 b dx dy + a dy^2) / (a c - b^2), evaluated in that order
            out[i, j] = ((c * dx * dx - b * 2.0 * dx * dy) + a * dy * dy) / (a * c - b * b)


def mahalanobis_cost(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(n, k) squared Mahalanobis distances of n tracks to k detections (see module docstring).

    Args:
        x: (n, 4) predicted states; P: (n, 4, 4) predicted covariances.
        z: (k, 2) detections; R: (k, 2, 2) their covariances (same frame as the tracks).
    """
    x = np.asarray(x, np.float64)
    z = np.asarray(z, np.float64)
    out = np.empty((len(x), len(z)))
    cost_into(x, np.asarray(P, np.float64), z, np.asarray(R, np.float64), out)
    return out


@jit
def solve_lsap(cost):
    """Minimum-cost assignment of the rows and columns of ``cost (nr, nc)`` float64: a
    line-by-line port of scipy's ``linear_sum_assignment`` (the shortest augmenting path
    algorithm of Crouse 2016, scipy/optimize/rectangular_lsap.cpp), so the answer is the same
    one, ties included. Returns ``(rows, cols)`` int64 of length ``min(nr, nc)``, rows
    ascending. Raises ValueError for NaN or -inf entries or when no complete assignment of
    finite cost exists (as scipy does)."""
    nr0, nc0 = cost.shape
    if nr0 == 0 or nc0 == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    transpose = nc0 < nr0  # a tall matrix is solved transposed
    nr, nc = (nc0, nr0) if transpose else (nr0, nc0)
    c = np.empty((nr, nc))
    for i in range(nr0):
        for j in range(nc0):
            v = cost[i, j]
            if np.isnan(v) or v == -np.inf:
                raise ValueError("matrix contains invalid numeric entries")
            if transpose:
                c[j, i] = v
            else:
                c[i, j] = v
    u = np.zeros(nr)
    v = np.zeros(nc)
    spc = np.empty(nc)  # shortestPathCosts
    path = np.full(nc, -1, np.int64)
    col4row = np.full(nr, -1, np.int64)
    row4col = np.full(nc, -1, np.int64)
    SR = np.zeros(nr, np.bool_)
    SC = np.zeros(nc, np.bool_)
    remaining = np.empty(nc, np.int64)
    for cur_row in range(nr):
        # augmenting_path()
        min_val = 0.0
        num_remaining = nc
        for it in range(nc):
            remaining[it] = nc - it - 1  # reverse order (scipy #11602)
            SC[it] = False
            spc[it] = np.inf
        for it in range(nr):
            SR[it] = False
        i = cur_row
        sink = -1
        while sink == -1:
            index = -1
            lowest = np.inf
            SR[i] = True
            for it in range(num_remaining):
                j = remaining[it]
                r = min_val + c[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf:
                raise ValueError("cost matrix is infeasible")
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            SC[j] = True
            num_remaining -= 1
            remaining[index] = remaining[num_remaining]
        # update dual variables
        u[cur_row] += min_val
        for i in range(nr):
            if SR[i] and i != cur_row:
                u[i] += min_val - spc[col4row[i]]
        for j in range(nc):
            if SC[j]:
                v[j] -= min_val - spc[j]
        # augment previous solution
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur_row:
                break
    rows = np.empty(nr, np.int64)
    cols = np.empty(nr, np.int64)
    if transpose:  # pairs in ascending original row (col4row holds distinct original rows)
        col_of = np.full(nr0, -1, np.int64)
        for i in range(nr):
            col_of[col4row[i]] = i
        q = 0
        for r in range(nr0):
            if col_of[r] >= 0:
                rows[q] = r
                cols[q] = col_of[r]
                q += 1
    else:
        for i in range(nr):
            rows[i] = i
            cols[i] = col4row[i]
    return rows, cols


@jit
def assign_core(cost, gate, preferred, use_preferred):
    """Compiled :func:`assign`: ``preferred`` (n,) bool is read only when ``use_preferred``.
    ``cost`` (n, k) float64 with n, k >= 1; returns ``(rows, cols)`` int64."""
    n, k = cost.shape
    n_adm = 0
    n_rows = 0  # rows with an admissible pair
    col_has = np.zeros(k, np.bool_)
    for i in range(n):
        row_has = False
        for j in range(k):
            if cost[i, j] <= gate:
                n_adm += 1
                row_has = True
                col_has[j] = True
        n_rows += row_has
    n_cols = 0
    for j in range(k):
        n_cols += col_has[j]
    if n_rows == n_adm and n_cols == n_adm:
        # as many admissible pairs as rows and as columns holding one: the pairs are
        # disjoint, and every optimum of the weighted problem below contains all of them
        # (each admissible pair costs less than an inadmissible one)
        rows = np.empty(n_adm, np.int64)
        cols = np.empty(n_adm, np.int64)
        q = 0
        for i in range(n):
            for j in range(k):
                if cost[i, j] <= gate:
                    rows[q] = i
                    cols[q] = j
                    q += 1
        return rows, cols
    m = min(n, k)
    w = gate * m + 1.0
    big = w * (m + 1) if use_preferred else w
    penalty = w * m
    weighted = np.empty((n, k))
    for i in range(n):
        extra = 0.0 if (not use_preferred or preferred[i]) else penalty
        for j in range(k):
            weighted[i, j] = cost[i, j] + extra if cost[i, j] <= gate else big
    r, c = solve_lsap(weighted)
    keep = 0
    for q in range(len(r)):
        if cost[r[q], c[q]] <= gate:
            r[keep] = r[q]
            c[keep] = c[q]
            keep += 1
    return r[:keep], c[:keep]


def assign(
    cost: np.ndarray, gate: float, preferred: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lean core of :func:`gnn`: matched ``(rows, cols)`` only, rows ascending.

    Args:
        cost: (n, k) costs, n >= 1 and k >= 1; pairs with ``cost > gate`` (or NaN) never match.
        gate: admissibility threshold.
        preferred: optional (n,) bool. When given, the result maximises, in this order, the
            number of matched preferred rows, the number of matched rows, and minus the total
            cost (e.g. confirmed tracks before tentative ones); without it, the number of
            matched rows then minus the total cost.

    The lexicographic order is enforced with finite costs: with ``m = min(n, k)`` and
    ``w = gate * m + 1`` (more than the cost of any admissible assignment), an inadmissible
    pair costs ``w * (m + 1)``, an admissible pair of a non-preferred row ``cost + w * m`` and
    of a preferred row ``cost`` (without ``preferred``: inadmissible ``w``, admissible
    ``cost``), solved by :func:`solve_lsap` (compiled, scipy's algorithm and answer).
    Inadmissible pairs in the solver's answer are dropped.
    """
    cost = np.asarray(cost, np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be a 2-D (n, k) array, got shape {cost.shape}")
    if preferred is None:
        return assign_core(cost, float(gate), _NO_PREF, False)
    preferred = np.asarray(preferred, np.bool_)
    if preferred.shape != cost.shape[:1]:  # the kernel reads preferred[i] for every row
        raise ValueError(f"preferred must have shape ({cost.shape[0]},), got {preferred.shape}")
    return assign_core(cost, float(gate), preferred, True)


def gnn(cost: np.ndarray, gate: float, preferred: np.ndarray | None = None) -> Association:
    """Optimal gated assignment of rows to columns of ``cost`` (n, k), any n, k >= 0.

    Pairs with ``cost > gate`` (or NaN) are never matched. Returns the admissible assignment of
    maximum size with the least total cost (ties broken by the solver); with ``preferred``
    rows, as :func:`assign` describes.
    """
    n, k = cost.shape
    if n == 0 or k == 0:
        r = c = _NONE
    else:
        r, c = assign(cost, gate, preferred)
    row_free = np.ones(n, bool)
    row_free[r] = False
    col_free = np.ones(k, bool)
    col_free[c] = False
    return Association(
        np.stack((r, c), axis=1), np.flatnonzero(row_free), np.flatnonzero(col_free)
    )


def associate(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, gate_probability: float = 0.99
) -> Association:
    """Convenience: :func:`gnn` of :func:`mahalanobis_cost` with a chi-square gate.

    Hot paths should compute :func:`gate_threshold` once and call the two parts directly.
    """
    gate = gate_threshold(gate_probability, 2)
    return gnn(mahalanobis_cost(x, P, z, R), gate)
