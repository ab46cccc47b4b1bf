"""The compiled covariance intersection of :mod:`trackers.fusion.consensus`.

What this module is for: covariance intersection (Julier & Uhlmann) of two estimates per
track, ``P^-1 = omega Pa^-1 + (1 - omega) Pb^-1``, ``x = P (omega Pa^-1 xa + (1 - omega)
Pb^-1 xb)``, with the omega in [0, 1] that minimises ``det P`` found by a golden-section search
of ``-log det P^-1`` (48 steps plus the two ends). As numpy that was ~100
``np.linalg.slogdet`` and three ``np.linalg.inv`` calls per pair of estimate sets, tens of
microseconds of call overhead each, and made the ``ci`` variant replay about ten times slower
than ``dkcf``. Here :func:`ci_pairs` is one call per pair of estimate sets
(:func:`trackers.fusion.consensus.covariance_intersection_pair`) and :func:`ci_fold` one per
period for the agent (:func:`trackers.fusion.consensus.covariance_intersection`: every paired
own track folded with every neighbour), whose inputs :func:`paired_estimates` gathers.

Bit for bit. The search compares nearly equal costs in its last steps, so its outcome depends
on every rounding of the log-determinants; the kernels therefore compute what numpy computed:

* the LU factorisation (:func:`_lu_4x4`) is LAPACK's ``dgetrf`` as numpy's OpenBLAS runs it
  for a 4x4 matrix, the unblocked left-looking ``getf2``: per column the earlier row swaps,
  the unit-lower forward substitution, the update of the rows below by the columns before,
  the first pivot of largest magnitude, the rows below scaled by the pivot's reciprocal;
* ``np.linalg.slogdet``'s log-determinant is the sum of ``log |u_ii|`` in row order;
* ``np.linalg.inv`` is ``dgesv`` with the identity: the row swaps, the unit-lower forward
  and the upper backward substitution (by the reciprocal of each diagonal entry) of
  OpenBLAS's triangular solve;
* ``einsum("nij,nj->ni")`` sums the four products of a row in two lanes,
  ``(p0 + p2) + (p1 + p3)``;

every product and sum rounded separately (no fused multiply-add). They were checked equal to
numpy on 400,000 random symmetric positive definite and general matrices each, and the
reference episodes of ``ci`` are unchanged (``scripts/reference_episodes.py``); a different
BLAS under numpy could round differently, which ``tests/fusion/test_consensus.py`` would show
(it compares the kernels with numpy on the installed one).
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["GOLDEN", "ci_fold", "ci_pairs", "inv_4x4", "neg_logdet_4x4", "paired_estimates"]

#: LAPACK's ``dlamch('S')``: below it ``getf2`` divides by the pivot instead of multiplying
#: by its reciprocal (whose computation would overflow)
_SFMIN = float(np.finfo(np.float64).tiny)

#: the golden ratio's conjugate, as the numpy version computed it
GOLDEN = float((np.sqrt(5.0) - 1.0) / 2.0)


@jit
def _lu_4x4(a: np.ndarray, piv: np.ndarray) -> bool:
    """LU factorisation with partial pivoting of the (4, 4) ``a`` in place (unit lower factor
    below the diagonal, upper on and above it; ``piv (4,)`` the row swapped with each row),
    rounded as numpy's LAPACK; False if a pivot is exactly 0 (LAPACK's ``info > 0``: the
    factorisation goes on, as LAPACK's does)."""
    regular = True
    for j in range(4):
        for i in range(j):  # the earlier rows' swaps, in this column
            p = piv[i]
            if p != i:
                a[i, j], a[p, j] = a[p, j], a[i, j]
        for i in range(1, j):  # forward substitution with the unit lower factor
            s = 0.0
            for k in range(i):
                s += a[i, k] * a[k, j]
            a[i, j] = a[i, j] - s
        if j:  # the rows below: minus the lower factor's columns before j times the column
            for i in range(j, 4):
                s = 0.0
                for k in range(j):
                    s += a[i, k] * a[k, j]
                a[i, j] = a[i, j] - s
        p = j  # the first entry of largest magnitude
        big = abs(a[j, j])
        for i in range(j + 1, 4):
            if abs(a[i, j]) > big:
                big = abs(a[i, j])
                p = i
        piv[j] = p
        t = a[p, j]
        if t == 0.0:
            regular = False
            continue
        if p != j:  # swap the rows in the columns done so far
            for k in range(j + 1):
                a[j, k], a[p, k] = a[p, k], a[j, k]
        if abs(t) >= _SFMIN:
            r = 1.0 / t
            for i in range(j + 1, 4):
                a[i, j] = a[i, j] * r
        else:
            for i in range(j + 1, 4):
                a[i, j] = a[i, j] / t
    return regular


@jit
def neg_logdet_4x4(w: float, Ia: np.ndarray, Ib: np.ndarray, a: np.ndarray,
                   piv: np.ndarray) -> float:
    """``-np.linalg.slogdet(w * Ia + (1 - w) * Ib)[1]`` of two (4, 4) float64 matrices, bit
    for bit (``inf`` for an exactly singular matrix, where numpy's log-determinant is
    ``-inf``); ``a (4, 4)`` float64 and ``piv (4,)`` int64 are scratch."""
    v = 1.0 - w
    for i in range(4):
        for j in range(4):
            a[i, j] = w * Ia[i, j] + v * Ib[i, j]
    if not _lu_4x4(a, piv):
        return math.inf
    acc = 0.0
    for i in range(4):
        acc += math.log(abs(a[i, i]))
    return -acc


@jit
def inv_4x4(A: np.ndarray, a: np.ndarray, piv: np.ndarray, out: np.ndarray) -> bool:
    """``out = (B + B^T) / 2`` for ``B = np.linalg.inv(A)`` of a (4, 4) float64 ``A``, bit for
    bit; False (``out`` undefined) where numpy raises ``LinAlgError`` (exactly singular).
    ``a (4, 4)``, ``piv (4,)`` are scratch; ``out`` may not be ``A``."""
    for i in range(4):
        for j in range(4):
            a[i, j] = A[i, j]
    if not _lu_4x4(a, piv):
        return False
    c = out  # the solution of A X = I, column by column, then symmetrised in place
    for i in range(4):
        for j in range(4):
            c[i, j] = 1.0 if i == j else 0.0
    for i in range(4):  # the row swaps of the factorisation, in order
        p = piv[i]
        if p != i:
            for j in range(4):
                c[i, j], c[p, j] = c[p, j], c[i, j]
    for i in range(4):  # forward: unit lower factor
        for j in range(4):
            b = c[i, j]
            for k in range(i + 1, 4):
                c[k, j] -= b * a[k, i]
    for i in range(3, -1, -1):  # backward: upper factor, by the reciprocal of its diagonal
        d = 1.0 / a[i, i]
        for j in range(4):
            b = c[i, j] * d
            c[i, j] = b
            for k in range(i):
                c[k, j] -= b * a[k, i]
    for i in range(4):  # (the diagonal too: 0.5 (d + d) is d unless d + d overflows)
        for j in range(i, 4):
            s = 0.5 * (c[i, j] + c[j, i])
            c[i, j] = s
            c[j, i] = s
    return True


@jit
def _omega(Ia: np.ndarray, Ib: np.ndarray, iterations: int, a: np.ndarray,
           piv: np.ndarray) -> float:
    """The omega of the intersection of the information matrices ``Ia``, ``Ib`` (4, 4): the
    golden-section search of ``iterations`` steps for the minimum of :func:`neg_logdet_4x4`
    over [0, 1], then the best of 0, the search's midpoint and 1 (the first of equal costs; a
    NaN cost wins, as in ``np.argmin``)."""
    g = GOLDEN
    lo, hi = 0.0, 1.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = neg_logdet_4x4(c, Ia, Ib, a, piv), neg_logdet_4x4(d, Ia, Ib, a, piv)
    for _ in range(iterations):
        if fc < fd:
            hi = d
        else:
            lo = c
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        fc, fd = neg_logdet_4x4(c, Ia, Ib, a, piv), neg_logdet_4x4(d, Ia, Ib, a, piv)
    mid = 0.5 * (lo + hi)
    best, cost = 0.0, neg_logdet_4x4(0.0, Ia, Ib, a, piv)
    if math.isnan(cost):
        return best
    for end in (mid, 1.0):
        f = neg_logdet_4x4(end, Ia, Ib, a, piv)
        if math.isnan(f):
            return end
        if f < cost:
            best, cost = end, f
    return best


@jit
def _matvec(A: np.ndarray, x: np.ndarray, a: int) -> float:
    """Row ``a`` of ``A (4, 4) @ x (4,)``, summed as numpy's einsum (two lanes)."""
    return (A[a, 0] * x[0] + A[a, 2] * x[2]) + (A[a, 1] * x[1] + A[a, 3] * x[3])


@jit
def _ci_one(xa: np.ndarray, Pa: np.ndarray, xb: np.ndarray, Pb: np.ndarray, iterations: int,
            work: np.ndarray, piv: np.ndarray, out_x: np.ndarray, out_P: np.ndarray
            ) -> float:
    """The intersection of ``xa (4,)``, ``Pa (4, 4)`` and ``xb``, ``Pb`` into ``out_x``,
    ``out_P`` (which may be ``xa``, ``Pa``); returns its omega, or NaN (outputs unchanged)
    where numpy's ``inv`` would raise. ``work``: (5, 4, 4) scratch."""
    Ia, Ib, info, a = work[0], work[1], work[2], work[3]
    if not (inv_4x4(Pa, a, piv, Ia) and inv_4x4(Pb, a, piv, Ib)):
        return math.nan
    w = _omega(Ia, Ib, iterations, a, piv)
    v = 1.0 - w
    for i in range(4):
        for j in range(4):
            info[i, j] = w * Ia[i, j] + v * Ib[i, j]
    P = work[4]
    if not inv_4x4(info, a, piv, P):
        return math.nan
    vec = info[0]  # (info is used up)
    for i in range(4):
        vec[i] = w * _matvec(Ia, xa, i) + v * _matvec(Ib, xb, i)
    for i in range(4):
        out_x[i] = _matvec(P, vec, i)
        for j in range(4):
            out_P[i, j] = P[i, j]
    return w


@jit
def ci_pairs(xa: np.ndarray, Pa: np.ndarray, xb: np.ndarray, Pb: np.ndarray, iterations: int,
             out_x: np.ndarray, out_P: np.ndarray, out_w: np.ndarray) -> int:
    """:func:`_ci_one` of every row of float64 ``xa (n, 4)``, ``Pa (n, 4, 4)``, ``xb``,
    ``Pb`` into ``out_x (n, 4)``, ``out_P (n, 4, 4)``, ``out_w (n,)``; returns the first row
    where numpy's ``inv`` would raise (exactly singular), or -1."""
    work = np.empty((5, 4, 4))
    piv = np.empty(4, np.int64)
    for q in range(len(xa)):
        w = _ci_one(xa[q], Pa[q], xb[q], Pb[q], iterations, work, piv, out_x[q], out_P[q])
        if math.isnan(w):
            return q
        out_w[q] = w
    return -1


@jit
def ci_fold(x: np.ndarray, P: np.ndarray, xn: np.ndarray, Pn: np.ndarray, mask: np.ndarray,
            iterations: int) -> int:
    """Intersect every row of ``x (n, 4)``, ``P (n, 4, 4)`` in place with its neighbours'
    estimates ``xn (n, J, 4)``, ``Pn (n, J, 4, 4)`` where ``mask (n, J)``, neighbour 0 first
    (:func:`trackers.fusion.consensus.covariance_intersection`); returns the first row where
    numpy's ``inv`` would raise (that row is left partly folded), or -1."""
    work = np.empty((5, 4, 4))
    piv = np.empty(4, np.int64)
    for i in range(x.shape[0]):
        xi, Pi = x[i], P[i]
        for j in range(xn.shape[1]):
            if mask[i, j] and math.isnan(_ci_one(xi, Pi, xn[i, j], Pn[i, j], iterations, work,
                                                 piv, xi, Pi)):
                return i
    return -1


@jit
def paired_estimates(n: int, xn: np.ndarray, Pn: np.ndarray, to_own: np.ndarray,
                     offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray]:
    """The neighbours' estimates per paired own track, the input of
    :func:`trackers.fusion.consensus.covariance_intersection`.

    Args:
        n: the number of own tracks.
        xn, Pn: ``(m, 4)``, ``(m, 4, 4)`` the J neighbours' tracks in the own frame, one
            after the other: neighbour j's are rows ``offsets[j]:offsets[j + 1]``.
        to_own: ``(m,)`` own index of each neighbour track, -1 where it has none.
        offsets: ``(J + 1,)``.

    Returns:
        ``rows (r,)``: the own tracks paired with some neighbour (ascending), and per row and
        neighbour its estimate ``xn (r, J, 4)``, ``Pn (r, J, 4, 4)`` and ``mask (r, J)`` (zeros,
        the identity and False where it has none).
    """
    J = len(offsets) - 1
    row_of = np.full(n, -1, np.int64)
    for q in range(offsets[J]):
        if to_own[q] >= 0:
            row_of[to_own[q]] = 0
    r = 0
    for i in range(n):
        if row_of[i] >= 0:
            row_of[i] = r
            r += 1
    rows = np.empty(r, np.int64)
    for i in range(n):
        if row_of[i] >= 0:
            rows[row_of[i]] = i
    out_x = np.zeros((r, J, 4))
    out_P = np.zeros((r, J, 4, 4))
    mask = np.zeros((r, J), np.bool_)
    for t in range(r):
        for j in range(J):
            for a in range(4):
                out_P[t, j, a, a] = 1.0
    for j in range(J):
        for q in range(offsets[j], offsets[j + 1]):
            o = to_own[q]
            if o >= 0:
                t = row_of[o]
                mask[t, j] = True
                for a in range(4):
                    out_x[t, j, a] = xn[q, a]
                    for b in range(4):
                        out_P[t, j, a, b] = Pn[q, a, b]
    return rows, out_x, out_P, mask
