"""Fusion rules of one robot for its tracks (pure functions, vectorised over tracks).

Notation of the paper's section "Distributed Kalman-Consensus Filter with Adaptive Weighting"
(robot i, its neighbours j in N_i, one control period k; all quantities in robot i's frame):

* ``x_plus (n, 4)``, ``P_plus (n, 4, 4)``: robot i's locally updated estimates x_i^+, P_i^+;
* ``y (n, 4)``, ``Y (n, 4, 4)``: aggregated measurement information
  ``y_i = sum_j u_j``, ``Y_i = sum_j U_j`` (:func:`aggregate_information`);
* ``x_nbrs (n, J, 4)`` with ``mask (n, J)``: the neighbours' estimates x_j^+ of the same
  tracks (``mask[t, j]`` False where neighbour j has no estimate of track t).

Which information goes into ``y``/``Y`` is the caller's choice and must match what
``x_plus`` already contains (see ``trackers.fusion`` for the agent's choice); the functions
apply the paper's equations to exactly what they are given.

The consensus gain of the standard rule uses the Frobenius norm
``||M|| = sqrt(trace(M^T M))``, as in Olfati-Saber's Kalman-consensus filter on which the
paper and MOTLEE build. It bounds the spectral norm, so ``||M / (1 + ||M||_F)||_2 < 1``:
the consensus step never moves an estimate past its neighbours' (no overshoot), whatever the
covariance scale. The adaptive rule has no such normalisation in the paper; its step is
``M sum_j w_j (x_j - x_i)``, which moves less than the full difference as long as the
spectral norm of ``M`` is below 1 (covariances below 1 m^2 and 1 (m/s)^2).

Rules: :func:`no_consensus` (``none``), :func:`dkcf` (standard), :func:`adaptive_dkcf` (the
paper's adaptive rule), :func:`covariance_intersection` (baseline), and the extension
:func:`adaptive_dkcf_weighted_information`, whose weights also discount the information of
neighbours trusted less than oneself.

The covariance update ``P_i(k) = A M_i(k) A^T + Q(k)`` of the paper is the prediction to the
next period; :func:`predict_covariance` states it, and the agent realises it by writing
``M`` back into its local tracker, whose next step predicts with the same A (= F) and Q.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from trackers.kalman import inv_2x2

__all__ = [
    "Fused",
    "adaptive_dkcf",
    "adaptive_dkcf_weighted_information",
    "aggregate_information",
    "covariance_intersection",
    "covariance_intersection_pair",
    "dkcf",
    "frobenius_norm",
    "information_gain",
    "information_scales",
    "no_consensus",
    "predict_covariance",
]


class Fused(NamedTuple):
    """Result of a fusion rule: fused states ``x (n, 4)`` and their covariance ``M (n, 4, 4)``
    (for the DKCF rules the information gain matrix M_i(k), for CI the intersected covariance)."""

    x: np.ndarray
    M: np.ndarray


def _sym(A: np.ndarray) -> np.ndarray:
    """``(A + A^T) / 2`` over the last two axes: exactly symmetric."""
    return 0.5 * (A + A.swapaxes(-1, -2))


def _states(name: str, x: np.ndarray, n: int | None = None) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 4 or (n is not None and len(x) != n):
        raise ValueError(f"{name} must have shape ({'n' if n is None else n}, 4), got {x.shape}")
    return x


def _covs(name: str, P: np.ndarray, n: int) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (n, 4, 4):
        raise ValueError(f"{name} must have shape ({n}, 4, 4), got {P.shape}")
    return P


def _neighbours(x_nbrs: np.ndarray, mask: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    x_nbrs = np.asarray(x_nbrs, dtype=np.float64)
    if x_nbrs.ndim != 3 or x_nbrs.shape[0] != n or x_nbrs.shape[2] != 4:
        raise ValueError(f"x_nbrs must have shape ({n}, J, 4), got {x_nbrs.shape}")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != x_nbrs.shape[:2]:
        raise ValueError(f"mask must have shape {x_nbrs.shape[:2]}, got {mask.shape}")
    return x_nbrs, mask


def frobenius_norm(M: np.ndarray) -> np.ndarray:
    """``sqrt(trace(M^T M))`` of each matrix of ``M (..., a, b)`` -> ``(...)``."""
    M = np.asarray(M, dtype=np.float64)
    return np.sqrt(np.einsum("...ij,...ij->...", M, M))


def aggregate_information(u: np.ndarray, U: np.ndarray,
                          mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The paper's ``y_i = sum_j u_j`` and ``Y_i = sum_j U_j``.

    Args:
        u: ``(n, K, 4)`` information vectors of K sources for n tracks.
        U: ``(n, K, 4, 4)`` information matrices.
        mask: ``(n, K)`` which sources contribute to which track (default all).

    Returns:
        ``y (n, 4)``, ``Y (n, 4, 4)``.
    """
    u = np.asarray(u, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    if u.ndim != 3 or u.shape[2] != 4 or U.shape != u.shape + (4,):
        raise ValueError(f"u must be (n, K, 4) and U (n, K, 4, 4), got {u.shape}, {U.shape}")
    m = np.ones(u.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != u.shape[:2]:
        raise ValueError(f"mask must have shape {u.shape[:2]}, got {m.shape}")
    return _aggregate(u, U, m)


def _aggregate(u: np.ndarray, U: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`aggregate_information` of validated float64 ``u``, ``U`` and bool ``m``."""
    w = m.astype(np.float64)
    return np.einsum("nk,nki->ni", w, u), _sym(np.einsum("nk,nkij->nij", w, U))


def information_gain(P_plus: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``M_i = (P_i^+^-1 + Y_i)^-1`` for ``P_plus (n, 4, 4)`` SPD and ``Y (n, 4, 4)`` PSD,
    computed as ``(I + P Y)^-1 P`` (no inverse of P)."""
    P = np.asarray(P_plus, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    n = len(P)
    _covs("P_plus", P, n)
    _covs("Y", Y, n)
    return _gain(P, Y)


def _gain(P: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """:func:`information_gain` of validated float64 ``P (n, 4, 4)``, ``Y (n, 4, 4)``."""
    if len(P) == 0:
        return np.zeros((0, 4, 4))
    return _sym(np.linalg.solve(np.eye(4) + P @ Y, P))


def _fold_measurements(x: np.ndarray, M: np.ndarray, rows: np.ndarray, z: np.ndarray,
                       R: np.ndarray) -> None:
    """Fold one position measurement per row into an estimate, in place (information form).

    For the rows ``rows (q,)`` (distinct indices into ``x (r, 4)``, ``M (r, 4, 4)``) with
    measurements ``z (q, 2)``, ``R (q, 2, 2)`` (SPD, same frame as ``x``), this computes
    ``M' = (M^-1 + H^T R^-1 H)^-1`` and ``x' = x + M' H^T R^-1 (z - H x)`` -- the paper's
    ``M_i = (P^-1 + Y)^-1`` and ``x + M_i (y - Y x)`` for ``y = H^T R^-1 z``,
    ``Y = H^T R^-1 H`` -- as the algebraically equal Kalman update
    ``K = M H^T (H M H^T + R)^-1``, ``x' = x + K (z - H x)``, ``M' = M - K H M``: one
    closed-form 2x2 inverse instead of a 4x4 solve. Folding the measurements of several
    sources one after the other gives ``(P^-1 + sum_j Y_j)^-1`` and the summed information
    term (the information form is additive). ``M`` is not symmetrised here.
    """
    xs, Ms = x[rows], M[rows]
    B = Ms[:, :, ::2]  # M H^T
    K = B @ inv_2x2(Ms[:, ::2, ::2] + R)
    x[rows] = xs + (K @ (z - xs[:, ::2])[:, :, None])[:, :, 0]
    M[rows] = Ms - K @ B.swapaxes(1, 2)


def no_consensus(x_plus: np.ndarray, P_plus: np.ndarray) -> Fused:
    """The ``none`` rule: local estimates unchanged (copies), ``M = P_plus``."""
    x = _states("x_plus", x_plus)
    return Fused(x.copy(), _covs("P_plus", P_plus, len(x)).copy())


def _innovation_step(x: np.ndarray, M: np.ndarray, y: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``x + M (y - Y x)``."""
    return x + np.einsum("nij,nj->ni", M, y - np.einsum("nij,nj->ni", Y, x))


def _dkcf_inputs(x_plus, P_plus, y, Y, x_nbrs, mask):
    """Validated float64 ``(x (n,4), P (n,4,4), y (n,4), Y (n,4,4), x_nbrs (n,J,4), mask (n,J))``
    of the DKCF rules (ValueError naming the argument on a wrong shape or value)."""
    x = _states("x_plus", x_plus)
    n = len(x)
    P = _covs("P_plus", P_plus, n)
    xn, m = _neighbours(x_nbrs, mask, n)
    return x, P, _states("y", y, n), _covs("Y", Y, n), xn, m


def dkcf(x_plus: np.ndarray, P_plus: np.ndarray, y: np.ndarray, Y: np.ndarray,
         x_nbrs: np.ndarray, mask: np.ndarray) -> Fused:
    """Standard DKCF update of the paper.

    ``M_i = (P_i^+^-1 + Y_i)^-1``,
    ``x_i = x_i^+ + M_i (y_i - Y_i x_i^+) + M_i / (1 + ||M_i||_F) sum_{j in N_i} (x_j^+ - x_i^+)``.

    Args:
        x_plus, P_plus: ``(n, 4)``, ``(n, 4, 4)`` own local estimates.
        y, Y: ``(n, 4)``, ``(n, 4, 4)`` aggregated information (see module docstring).
        x_nbrs: ``(n, J, 4)`` neighbour estimates in the own frame.
        mask: ``(n, J)`` availability of the neighbour estimates.

    Returns:
        :class:`Fused` with the updated states and M_i.
    """
    return _dkcf(*_dkcf_inputs(x_plus, P_plus, y, Y, x_nbrs, mask))


def _dkcf(x: np.ndarray, P: np.ndarray, y: np.ndarray, Y: np.ndarray, xn: np.ndarray,
          m: np.ndarray) -> Fused:
    """:func:`dkcf` of validated inputs (float64 arrays of the documented shapes, bool mask)."""
    M = _gain(P, Y)
    diff = np.einsum("nj,nji->ni", m.astype(np.float64), xn - x[:, None, :])
    gain = M / (1.0 + frobenius_norm(M))[:, None, None]
    return Fused(_innovation_step(x, M, y, Y) + np.einsum("nij,nj->ni", gain, diff), M)


def _dkcf_folded(x: np.ndarray, P: np.ndarray,
                 folds: list[tuple[np.ndarray, np.ndarray, np.ndarray]], xn: np.ndarray,
                 m: np.ndarray, w: np.ndarray | None = None) -> Fused:
    """:func:`dkcf` (``w`` None) or :func:`adaptive_dkcf` (neighbour weights ``w (n, J)``) of
    validated inputs whose information is given as position measurements: ``folds`` lists
    ``(rows (q,), z (q, 2), R (q, 2, 2))`` per source, distinct rows per source, and stands
    for ``y = sum H^T R^-1 z``, ``Y = sum H^T R^-1 H`` over the rows (see
    :func:`_fold_measurements`; equal to the information form up to rounding)."""
    xi, M = x.copy(), P.copy()
    for rows, z, R in folds:
        if len(rows):
            _fold_measurements(xi, M, rows, z, R)
    M = _sym(M)
    coef = m.astype(np.float64) if w is None else np.where(m, w, 0.0)
    diff = (coef[:, None, :] @ (xn - x[:, None, :]))[:, 0]  # sum_j c_j (x_j - x_i)
    if w is None:
        diff = diff / (1.0 + frobenius_norm(M))[:, None]
    return Fused(xi + (M @ diff[:, :, None])[:, :, 0], M)


def adaptive_dkcf(x_plus: np.ndarray, P_plus: np.ndarray, y: np.ndarray, Y: np.ndarray,
                  x_nbrs: np.ndarray, mask: np.ndarray, w_nbrs: np.ndarray) -> Fused:
    """Adaptive (weighted) DKCF update of the paper.

    ``x_i = x_i^+ + M_i (y_i - Y_i x_i^+) + M_i sum_{j in N_i} w_j (x_j^+ - x_i^+)`` with M_i as
    in :func:`dkcf`.

    Args:
        x_plus, P_plus, y, Y, x_nbrs, mask: as for :func:`dkcf`.
        w_nbrs: ``(n, J)`` neighbour weights (``trackers.weights``, the neighbour part of
            weights over self and neighbours that sum to 1); ignored where ``mask`` is False.

    Returns:
        :class:`Fused` with the updated states and M_i.
    """
    x, P, y, Y, xn, m = _dkcf_inputs(x_plus, P_plus, y, Y, x_nbrs, mask)
    w = np.asarray(w_nbrs, dtype=np.float64)
    if w.shape != m.shape:
        raise ValueError(f"w_nbrs must have shape {m.shape}, got {w.shape}")
    return _adaptive_dkcf(x, P, y, Y, xn, m, w)


def _adaptive_dkcf(x: np.ndarray, P: np.ndarray, y: np.ndarray, Y: np.ndarray,
                   xn: np.ndarray, m: np.ndarray, w: np.ndarray) -> Fused:
    """:func:`adaptive_dkcf` of validated inputs (float64 arrays of the documented shapes,
    bool mask)."""
    M = _gain(P, Y)
    diff = np.einsum("nj,nji->ni", np.where(m, w, 0.0), xn - x[:, None, :])
    return Fused(_innovation_step(x, M, y, Y) + np.einsum("nij,nj->ni", M, diff), M)


def information_scales(w: np.ndarray) -> np.ndarray:
    """Fractions ``c_j = min(1, w_j / w_i)`` of each neighbour's information that
    :func:`adaptive_dkcf_weighted_information` keeps.

    Args:
        w: ``(n, J + 1)`` weights over self (index 0, > 0) and the J neighbours.

    Returns:
        ``(n, J)`` in [0, 1]: a neighbour trusted less than self is discounted by the weight
        ratio, one trusted at least as much keeps all of its information (never more).
    """
    w = np.asarray(w, dtype=np.float64)
    return np.minimum(1.0, w[:, 1:] / w[:, :1])


def adaptive_dkcf_weighted_information(x_plus: np.ndarray, P_plus: np.ndarray,
                                       u_nbrs: np.ndarray, U_nbrs: np.ndarray,
                                       info_mask: np.ndarray, x_nbrs: np.ndarray,
                                       mask: np.ndarray, w: np.ndarray) -> Fused:
    """Adaptive DKCF whose weights also discount the neighbours' information (an extension,
    not in the paper).

    In the paper's adaptive rule the weights enter only the consensus term
    ``M_i sum_j w_j (x_j^+ - x_i^+)``, which is small whenever M_i is small in absolute units
    (covariances well below 1 m^2), so the unweighted information term dominates and the rule
    behaves like the standard one. Here neighbour j's information is scaled by
    ``c_j = min(1, w_j / w_i)`` (:func:`information_scales`):

    ``y_i = sum_j c_j u_j``, ``Y_i = sum_j c_j U_j``, then the paper's adaptive rule.

    A well-localised robot thus discounts a poorly localised neighbour (the paper's
    "conservative rejection by stable agents"), a poorly localised one takes its neighbour's
    information at face value. Nothing is made more confident than its source claims, and the
    own estimate is never discounted (discounting an accumulated posterior every period would
    compound into exponential forgetting).

    Args:
        x_plus, P_plus: ``(n, 4)``, ``(n, 4, 4)`` own local estimates (posterior).
        u_nbrs, U_nbrs: ``(n, J, 4)``, ``(n, J, 4, 4)`` the neighbours' information per track.
        info_mask: ``(n, J)`` where neighbour information exists.
        x_nbrs, mask: ``(n, J, 4)``, ``(n, J)`` neighbour estimates and their availability.
        w: ``(n, J + 1)`` weights over self (index 0) and the neighbours.

    Returns:
        :class:`Fused` with the updated states and M_i.
    """
    x = _states("x_plus", x_plus)
    n = len(x)
    P = _covs("P_plus", P_plus, n)
    xn, m = _neighbours(x_nbrs, mask, n)
    w = np.asarray(w, dtype=np.float64)
    if w.shape != (n, m.shape[1] + 1) or not (w[:, 0] > 0).all():
        raise ValueError(f"w must have shape {(n, m.shape[1] + 1)} with w[:, 0] > 0, got "
                         f"{w.shape}")
    c = information_scales(w)
    y, Y = aggregate_information(np.asarray(u_nbrs, dtype=np.float64) * c[:, :, None],
                                 np.asarray(U_nbrs, dtype=np.float64) * c[:, :, None, None],
                                 info_mask)
    return adaptive_dkcf(x, P, y, Y, xn, m, w[:, 1:])


def covariance_intersection_pair(xa: np.ndarray, Pa: np.ndarray, xb: np.ndarray,
                                 Pb: np.ndarray, *, iterations: int = 48
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance intersection of two estimates per track (Julier & Uhlmann).

    ``P^-1 = omega Pa^-1 + (1 - omega) Pb^-1``, ``x = P (omega Pa^-1 xa + (1 - omega) Pb^-1 xb)``
    with ``omega in [0, 1]`` minimising ``det P`` (log det P is convex in omega, so a
    golden-section search of ``iterations`` steps finds it to ~0.618^iterations).

    Args:
        xa, Pa, xb, Pb: ``(n, 4)`` and ``(n, 4, 4)`` (SPD) estimates of the same n tracks.

    Returns:
        ``x (n, 4)``, ``P (n, 4, 4)``, ``omega (n,)``.
    """
    xa = _states("xa", xa)
    n = len(xa)
    Pa = _covs("Pa", Pa, n)
    xb = _states("xb", xb, n)
    Pb = _covs("Pb", Pb, n)
    if n == 0:
        return np.zeros((0, 4)), np.zeros((0, 4, 4)), np.zeros(0)
    Ia = _sym(np.linalg.inv(Pa))
    Ib = _sym(np.linalg.inv(Pb))

    def neg_logdet_info(w: np.ndarray) -> np.ndarray:
        return -np.linalg.slogdet(w[:, None, None] * Ia + (1.0 - w)[:, None, None] * Ib)[1]

    g = (np.sqrt(5.0) - 1.0) / 2.0
    lo, hi = np.zeros(n), np.ones(n)
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = neg_logdet_info(c), neg_logdet_info(d)
    for _ in range(iterations):
        left = fc < fd
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        fc, fd = neg_logdet_info(c), neg_logdet_info(d)
    w = 0.5 * (lo + hi)
    # The ends are candidates too (the optimum may be omega = 0 or 1 exactly).
    ends = np.stack([np.zeros(n), w, np.ones(n)], axis=1)
    costs = np.stack([neg_logdet_info(ends[:, k]) for k in range(3)], axis=1)
    w = ends[np.arange(n), np.argmin(costs, axis=1)]
    info = w[:, None, None] * Ia + (1.0 - w)[:, None, None] * Ib
    P = _sym(np.linalg.inv(info))
    vec = w[:, None] * np.einsum("nij,nj->ni", Ia, xa) + (1.0 - w)[:, None] * np.einsum(
        "nij,nj->ni", Ib, xb)
    return np.einsum("nij,nj->ni", P, vec), P, w


def covariance_intersection(x_plus: np.ndarray, P_plus: np.ndarray, x_nbrs: np.ndarray,
                            P_nbrs: np.ndarray, mask: np.ndarray) -> Fused:
    """Covariance-intersection baseline: consistent under unknown cross-correlation.

    Neighbours are folded in one after the other (``j = 0, 1, ...`` where ``mask`` is True)
    with :func:`covariance_intersection_pair`; each step intersects two consistent estimates,
    so the result stays consistent. Tracks without neighbour estimates are returned unchanged.

    Args:
        x_plus, P_plus: ``(n, 4)``, ``(n, 4, 4)`` own estimates.
        x_nbrs, P_nbrs: ``(n, J, 4)``, ``(n, J, 4, 4)`` neighbour estimates in the own frame.
        mask: ``(n, J)`` availability.

    Returns:
        :class:`Fused` with the fused states and covariances.
    """
    x = _states("x_plus", x_plus).copy()
    n = len(x)
    P = _covs("P_plus", P_plus, n).copy()
    xn, m = _neighbours(x_nbrs, mask, n)
    Pn = np.asarray(P_nbrs, dtype=np.float64)
    if Pn.shape != xn.shape + (4,):
        raise ValueError(f"P_nbrs must have shape {xn.shape + (4,)}, got {Pn.shape}")
    for j in range(xn.shape[1]):
        sel = np.flatnonzero(m[:, j])
        if len(sel):
            x[sel], P[sel], _ = covariance_intersection_pair(x[sel], P[sel], xn[sel, j],
                                                             Pn[sel, j])
    return Fused(x, P)


def predict_covariance(M: np.ndarray, A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The paper's ``P_i(k) = A M_i(k) A^T + Q(k)`` for ``M (n, 4, 4)``, ``A (4, 4)``,
    ``Q (4, 4)``: the covariance the local tracker predicts at its next step."""
    M = np.asarray(M, dtype=np.float64)
    return _sym(np.einsum("ij,njk,lk->nil", A, M, A) + Q)
