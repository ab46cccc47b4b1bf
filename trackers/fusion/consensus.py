"""Fusion rules of one robot for its tracks (pure functions, vectorised over tracks).

Notation of the paper's section "Distributed Kalman-Consensus Filter with Adaptive Weighting"
(robot i, its neighbours j in N_i, one control period k; all quantities in robot i's frame):

* ``x_plus (n, 4)``, ``P_plus (n, 4, 4)``: robot i's locally updated estimates x_i^+, P_i^+;
* ``y (n, 4)``, ``Y (n, 4, 4)``: aggregated measurement information
  ``y_i = sum_j u_j``, ``Y_i = sum_j U_j`` (:func:`aggregate_information`);
* ``x_nbrs (n, J, 4)`` with ``mask (n, J)``: the neighbours' estimates x_j^+ of the same
  tracks (``mask[t, j]`` False where neighbour j has no estimate of track t).

Which information goes into ``y``/``Y`` is the caller's choice and must match what
``x_plus`` already contains (see ``trackers.fusion.agent`` for the agent's choice); the functions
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

The agent's per-period path is compiled (numba, :mod:`trackers.numerics.jit`): :func:`fuse_paired`
applies the DKCF rules to every paired track in one call, folding the measurement information
with :func:`fold_measurement` (the algebraically equal Kalman form) and checking each result;
its products and sums round as the earlier numpy version's did (numpy's matrix products and
einsum, with ``fma`` where BLAS used one), so its results are that version's bit for bit. The
public functions here are the paper's information form in numpy, the reference the tests
compare the fast path with; covariance intersection is compiled
(:mod:`~trackers.fusion.ci_kernels`, bit for bit the numpy version it replaced).

The covariance update ``P_i(k) = A M_i(k) A^T + Q(k)`` of the paper is the prediction to the
next period; :func:`predict_covariance` states it, and the agent realises it by writing
``M`` back into its local tracker, whose next step predicts with the same A (= F) and Q.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from trackers.fusion.ci_kernels import ci_fold, ci_pairs
from trackers.fusion.weights import INVERSE_SIGMA, row_weights
from trackers.numerics.jit import fma, jit
from trackers.numerics.linalg import cholesky_succeeds, inv_2x2_parts
from trackers.numerics.reductions import pairwise_sum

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


@jit
def fold_measurement(x: np.ndarray, M: np.ndarray, z: np.ndarray, R: np.ndarray,
                     scale: float, work: np.ndarray) -> None:
    """Fold one position measurement into one estimate, in place (information form).

    For ``x (4,)``, ``M (4, 4)`` and a measurement ``z (2,)`` with covariance ``R / scale``
    (``R (2, 2)`` SPD, same frame as ``x``; ``scale`` > 0, 1 for the measurement as it is)
    this computes ``M' = (M^-1 + H^T R^-1 H)^-1`` and ``x' = x + M' H^T R^-1 (z - H x)`` --
    the paper's ``M_i = (P^-1 + Y)^-1`` and ``x + M_i (y - Y x)`` for ``y = H^T R^-1 z``,
    ``Y = H^T R^-1 H`` -- as the algebraically equal Kalman update
    ``K = M H^T (H M H^T + R)^-1``, ``x' = x + K (z - H x)``, ``M' = M - K H M``: one
    closed-form 2x2 inverse instead of a 4x4 solve. Folding the measurements of several
    sources one after the other gives ``(P^-1 + sum_j Y_j)^-1`` and the summed information
    term (the information form is additive). ``M`` is not symmetrised here. ``work`` is a
    (4, 4) scratch array.
    """
    r00, r01, r10, r11 = R[0, 0], R[0, 1], R[1, 0], R[1, 1]
    if scale != 1.0:
        r00, r01, r10, r11 = r00 / scale, r01 / scale, r10 / scale, r11 / scale
    i00, i01, i10, i11 = inv_2x2_parts(M[0, 0] + r00, M[0, 2] + r01, M[2, 0] + r10,
                                       M[2, 2] + r11)
    d0, d1 = z[0] - x[0], z[1] - x[2]
    B = work[:, :2]  # M H^T
    K = work[:, 2:]
    for a in range(4):
        B[a, 0], B[a, 1] = M[a, 0], M[a, 2]
    # the products round as numpy's did (see the module docstring)
    for a in range(4):
        K[a, 0] = fma(B[a, 1], i10, B[a, 0] * i00)
        K[a, 1] = fma(B[a, 1], i11, B[a, 0] * i01)
        x[a] += fma(K[a, 0], d0, K[a, 1] * d1)
    for a in range(4):
        for b in range(4):
            M[a, b] -= fma(K[a, 1], B[b, 1], K[a, 0] * B[b, 0])


@jit
def _weighted_sum(c: np.ndarray, d: np.ndarray) -> float:
    """``sum_j c_j d_j`` rounded as numpy's ``c @ d`` of the earlier version (J <= 2 exactly)."""
    if len(c) == 1:
        return c[0] * d[0]
    acc = c[len(c) - 1] * d[len(c) - 1]
    for j in range(len(c) - 2, -1, -1):
        acc = fma(c[j], d[j], acc)
    return acc



@jit
def _frobenius2(M: np.ndarray) -> float:
    """``sum_ab M_ab^2`` of a (4, 4) ``M``, summed as numpy's einsum of the earlier version
    (two lanes, blocks of eight entries from the last pair down)."""
    acc0, acc1 = 0.0, 0.0
    for i in (0, 8):
        for c in (3, 2, 1, 0):
            a, b = divmod(i + 2 * c, 4)
            acc0 = M[a, b] * M[a, b] + acc0
            acc1 = M[a, b + 1] * M[a, b + 1] + acc1
    return acc0 + acc1


@jit
def usable_estimate(x: np.ndarray, M: np.ndarray, work: np.ndarray) -> bool:
    """Whether a fused estimate may be written back: ``x (4,)`` and ``M (4, 4)`` finite and
    ``M`` (symmetric) positive definite by a Cholesky factorisation (``work``: (4, 4)
    scratch)."""
    for a in range(4):
        if not math.isfinite(x[a]):
            return False
        for b in range(4):
            if not math.isfinite(M[a, b]):
                return False
    return cholesky_succeeds(M, 0.0, work)


@jit
def usable_rows(x: np.ndarray, M: np.ndarray) -> np.ndarray:
    """:func:`usable_estimate` of every row of ``x (r, 4)``, ``M (r, 4, 4)`` -> ``(r,)`` bool."""
    ok = np.empty(len(x), np.bool_)
    work = np.empty((4, 4))
    for i in range(len(x)):
        ok[i] = usable_estimate(x[i], M[i], work)
    return ok


#: ``weight_rule`` of :func:`fuse_paired` for the standard DKCF (no weights).
STANDARD = -1


@jit
def fuse_paired(ids: np.ndarray, x: np.ndarray, P: np.ndarray, xn: np.ndarray,
                Pn: np.ndarray, to_own: np.ndarray, offsets: np.ndarray, sigma: np.ndarray,
                info_rows: np.ndarray, z: np.ndarray, R: np.ndarray, weight_rule: int,
                tau: float, weight_information: bool, out_ids: np.ndarray, out_x: np.ndarray,
                out_M: np.ndarray) -> tuple[int, int, float, int]:
    """The DKCF rules on the own tracks paired with some neighbour, compiled (the agent's
    fast path: one call per period for all neighbours).

    :func:`dkcf` (``weight_rule`` = :data:`STANDARD`) or :func:`adaptive_dkcf` with the
    weights :func:`trackers.fusion.weights.row_weights` of rule ``weight_rule`` per track, optionally
    discounting the information as :func:`adaptive_dkcf_weighted_information`, on inputs whose
    information is given as position measurements (folded with :func:`fold_measurement`,
    equal to the information form up to rounding). The result of every track is checked:
    only finite ``x`` and positive definite ``M`` (a Cholesky factorisation) are returned.
    Products and sums are rounded as the numpy version of this computation did.

    Args:
        ids, x, P: ``(n,)``, ``(n, 4)``, ``(n, 4, 4)`` own posterior tracks x_i^+, P_i^+.
        xn, Pn: ``(m, 4)``, ``(m, 4, 4)`` the J neighbours' tracks in the own frame, one
            after the other: neighbour j's are rows ``offsets[j]:offsets[j + 1]``.
        to_own: ``(m,)`` own index of each neighbour track, -1 where it has no partner (an
            own track has at most one partner per neighbour).
        offsets: ``(2 J + 2,)``: ``offsets[:J + 1]`` of the neighbours in ``xn``, then
            ``offsets[J + 1:]`` of their measurements in ``info_rows``.
        sigma: ``(J + 1,)`` position std of self and the neighbours (inverse-sigma rule).
        info_rows, z, R: ``(p,)``, ``(p, 2)``, ``(p, 2, 2)`` the neighbours' measurements in
            the own frame (SPD ``R``) and the rows of their tracks they belong to (neighbour j:
            entries ``offsets[J + 1 + j]:offsets[J + 2 + j]``, rows relative to its first
            track, distinct).
        weight_rule: :data:`STANDARD` or a rule code of :mod:`trackers.fusion.weights`.
        tau: temperature of the exponential rule.
        weight_information: scale neighbour j's information by ``min(1, w_j / w_i)``
            (:func:`information_scales`; information with scale 0 is left out); ignored
            with :data:`STANDARD`, which has no weights (as the agent's ``"dkcf"`` rule).
        out_ids, out_x, out_M: ``(n,)``, ``(n, 4)``, ``(n, 4, 4)`` receive the fused tracks
            that pass the check, in their first ``q`` rows (ascending own index).

    Returns:
        ``(n_rows, q, weight_mean, status)``: the number of paired tracks, of usable results,
        the mean neighbour weight over the pairs (0 without weights or pairs) and ``status``
        0, or 1 when some weight score was invalid (nothing fused then).
    """
    n, J = len(x), len(sigma) - 1
    nb_off, info_off = offsets[:J + 1], offsets[J + 1:]
    iwork = np.empty(n * (2 * J + 1), np.int64)  # one allocation for the index tables
    for i in range(len(iwork)):  # (loops rather than slice assignments: quicker to compile)
        iwork[i] = -1
    pair = iwork[:n * J].reshape(n, J)  # neighbour track of (own row, neighbour)
    info = iwork[n * J:2 * n * J].reshape(n, J)  # its measurement
    rows = iwork[2 * n * J:]
    for j in range(J):
        for q in range(nb_off[j], nb_off[j + 1]):
            if to_own[q] >= 0:
                pair[to_own[q], j] = q
        for p in range(info_off[j], info_off[j + 1]):
            o = to_own[nb_off[j] + info_rows[p]]
            if o >= 0:
                info[o, j] = p
    r = 0
    for i in range(n):
        for j in range(J):
            if pair[i, j] >= 0:
                rows[r] = i
                r += 1
                break
    weighted = weight_rule != STANDARD
    K1 = J + 1
    fwork = np.empty(4 * K1 + r * J + 40)  # and one for the scratch vectors and matrices
    score, w = fwork[:K1], fwork[K1:2 * K1]
    coef, d = fwork[2 * K1:3 * K1 - 1], fwork[3 * K1:4 * K1 - 1]
    wlist = fwork[4 * K1:4 * K1 + r * J]  # the neighbour weights of the pairs, for their mean
    rest = fwork[4 * K1 + r * J:]
    xi, diff = rest[:4], rest[4:8]
    M, Ms = rest[8:24].reshape(4, 4), rest[24:40].reshape(4, 4)
    avail = np.zeros(K1, np.bool_)
    wcount = 0
    q_ok = 0
    for t in range(r):
        i = rows[t]
        if weighted:
            avail[0] = True
            score[0] = sigma[0] if weight_rule == INVERSE_SIGMA else P[i, 0, 0] + P[i, 2, 2]
            for j in range(J):
                q = pair[i, j]
                avail[j + 1] = q >= 0
                if q >= 0:
                    score[j + 1] = sigma[j + 1] if weight_rule == INVERSE_SIGMA else (
                        Pn[q, 0, 0] + Pn[q, 2, 2])
            if not row_weights(weight_rule, score, avail, tau, w):
                return r, 0, 0.0, 1
            for j in range(J):
                coef[j] = w[j + 1]
                if avail[j + 1]:
                    wlist[wcount] = w[j + 1]
                    wcount += 1
        else:
            for j in range(J):
                coef[j] = 1.0 if pair[i, j] >= 0 else 0.0
        for a in range(4):
            xi[a] = x[i, a]
            for b in range(4):
                M[a, b] = P[i, a, b]
        for j in range(J):
            p = info[i, j]
            if p >= 0:
                scale = 1.0
                if weight_information and weighted:  # no weights (w unset) for STANDARD
                    scale = min(1.0, w[j + 1] / w[0])
                    if not scale > 0.0:
                        continue
                fold_measurement(xi, M, z[p], R[p], scale, Ms)  # Ms: scratch here
        for a in range(4):
            for b in range(4):
                Ms[a, b] = 0.5 * (M[a, b] + M[b, a])
        for a in range(4):  # sum_j c_j (x_j - x_i); c_j = 0 and x_j = 0 where unpaired
            for j in range(J):
                q = pair[i, j]
                d[j] = (xn[q, a] if q >= 0 else 0.0) - x[i, a]
            diff[a] = _weighted_sum(coef, d)
        if not weighted:
            diff_scale = 1.0 + math.sqrt(_frobenius2(Ms))
            for a in range(4):
                diff[a] = diff[a] / diff_scale
        for a in range(4):
            out_x[q_ok, a] = xi[a] + ((Ms[a, 0] * diff[0] + Ms[a, 2] * diff[2])
                                      + (Ms[a, 1] * diff[1] + Ms[a, 3] * diff[3]))
        # A valid but numerically extreme message must not corrupt the tracker: only finite,
        # positive definite results are written back.
        if usable_estimate(out_x[q_ok], Ms, M):  # M: scratch now
            out_ids[q_ok] = ids[i]
            for a in range(4):
                for b in range(4):
                    out_M[q_ok, a, b] = Ms[a, b]
            q_ok += 1
    mean = 0.0
    if weighted and wcount:
        if J == 1 and weight_rule == INVERSE_SIGMA:
            mean = w[1]  # every pair has the same weight: exactly it, not a rounded mean
        else:
            if J == 1:  # summed in the neighbour's track order, as numpy's mean was
                by_track = np.empty(len(xn))
                for q in range(len(xn)):
                    by_track[q] = np.nan
                for t in range(r):
                    by_track[pair[rows[t], 0]] = wlist[t]
                c = 0
                for q in range(len(xn)):
                    if not np.isnan(by_track[q]):
                        wlist[c] = by_track[q]
                        c += 1
            mean = pairwise_sum(wlist, 0, wcount) / wcount
    return r, q_ok, mean, 0


def adaptive_dkcf(x_plus: np.ndarray, P_plus: np.ndarray, y: np.ndarray, Y: np.ndarray,
                  x_nbrs: np.ndarray, mask: np.ndarray, w_nbrs: np.ndarray) -> Fused:
    """Adaptive (weighted) DKCF update of the paper.

    ``x_i = x_i^+ + M_i (y_i - Y_i x_i^+) + M_i sum_{j in N_i} w_j (x_j^+ - x_i^+)`` with M_i as
    in :func:`dkcf`.

    Args:
        x_plus, P_plus, y, Y, x_nbrs, mask: as for :func:`dkcf`.
        w_nbrs: ``(n, J)`` neighbour weights (``trackers.fusion.weights``, the neighbour part of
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
    # compiled, bit for bit the numpy version (ci_kernels)
    x, P, w = np.empty((n, 4)), np.empty((n, 4, 4)), np.empty(n)
    if ci_pairs(np.ascontiguousarray(xa), np.ascontiguousarray(Pa), np.ascontiguousarray(xb),
                np.ascontiguousarray(Pb), int(iterations), x, P, w) >= 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return x, P, w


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
    # compiled, bit for bit covariance_intersection_pair of each neighbour's rows in turn
    if ci_fold(x, P, np.ascontiguousarray(xn), np.ascontiguousarray(Pn),
               np.ascontiguousarray(m), 48) >= 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return Fused(x, P)


def predict_covariance(M: np.ndarray, A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The paper's ``P_i(k) = A M_i(k) A^T + Q(k)`` for ``M (n, 4, 4)``, ``A (4, 4)``,
    ``Q (4, 4)``: the covariance the local tracker predicts at its next step."""
    M = np.asarray(M, dtype=np.float64)
    return _sym(np.einsum("ij,njk,lk->nil", A, M, A) + Q)
