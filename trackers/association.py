"""Global nearest neighbour association: Mahalanobis cost, chi-square gate, Hungarian solver.

The cost of track i and detection j is the squared Mahalanobis distance of the paper,

    M2_ij = (z_j - H x_i)^T S_ij^-1 (z_j - H x_i),    S_ij = H P_i H^T + R_j,

(``S`` depends on j because every detection carries its own ``R``). A pair is admissible when
``M2_ij <= gate``, with ``gate`` the chi-square quantile of the gate probability (2 degrees of
freedom). :func:`gnn` / :func:`assign` solve the assignment with
``scipy.optimize.linear_sum_assignment`` on the gated cost, where inadmissible pairs get a
large finite cost ``L`` and are dropped from the answer. ``L`` exceeds the cost of any
admissible assignment, so the result is the admissible assignment with the most pairs and,
among those, the least total cost. Optionally some rows are *preferred* (a tracker's confirmed
tracks): then the most preferred rows are matched first (see :func:`assign`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

__all__ = ["Association", "assign", "associate", "gate_threshold", "gnn", "mahalanobis_cost"]

_NONE = np.zeros(0, np.intp)
_NONE.flags.writeable = False  # shared empty result: read-only, so no state leaks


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


def mahalanobis_cost(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(n, k) squared Mahalanobis distances of n tracks to k detections (see module docstring).

    Args:
        x: (n, 4) predicted states; P: (n, 4, 4) predicted covariances.
        z: (k, 2) detections; R: (k, 2, 2) their covariances (same frame as the tracks).
    """
    dx = z[None, :, 0] - x[:, None, 0]
    dy = z[None, :, 1] - x[:, None, 2]
    a = P[:, None, 0, 0] + R[None, :, 0, 0]
    b = P[:, None, 0, 2] + R[None, :, 0, 1]
    c = P[:, None, 2, 2] + R[None, :, 1, 1]
    # (c dx^2 - 2 b dx dy + a dy^2) / (a c - b^2), evaluated in that order, in place
    m2 = c * dx
    m2 *= dx
    t = b * 2.0
    t *= dx
    t *= dy
    m2 -= t
    a_dy = a * dy
    a_dy *= dy
    m2 += a_dy
    a *= c
    b *= b
    a -= b
    m2 /= a
    return m2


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
    ``cost``). Inadmissible pairs in the solver's answer are dropped.
    """
    valid = cost <= gate
    n_adm = np.count_nonzero(valid)
    if n_adm == 0:
        return _NONE, _NONE
    if (np.count_nonzero(np.logical_or.reduce(valid, axis=0)) == n_adm
            and np.count_nonzero(np.logical_or.reduce(valid, axis=1)) == n_adm):  # fmt: skip
        # as many admissible pairs as rows and as columns holding one: the pairs are
        # disjoint, and every optimum of the weighted problem below contains all of them
        # (each admissible pair costs less than an inadmissible one)
        return np.nonzero(valid)
    m = min(cost.shape)
    w = gate * m + 1.0
    if preferred is None:
        c_adm, big = cost, w
    else:
        c_adm, big = cost + np.where(preferred, 0.0, w * m)[:, None], w * (m + 1)
    r, c = linear_sum_assignment(np.where(valid, c_adm, big))
    keep = valid[r, c]
    return r[keep], c[keep]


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
