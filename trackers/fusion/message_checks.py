"""The compiled checks of a received message (the validation kernels of :mod:`~.messages`).

What this module is for: every array entry of a received :class:`~trackers.fusion.messages.Message`
is checked in one compiled pass (numba, :mod:`trackers.numerics.jit`), :func:`validate_arrays`,
which also makes the receiver's private copies and recovers the measurements ``z = U_pos^-1
u_pos``, ``R = U_pos^-1`` (:func:`recover_measurement`). It returns an outcome code; naming
the rejection (:class:`~trackers.fusion.messages.MessageRejected`), the scalar fields, the
array types and the exact eigenvalue test of the rare message whose positive definiteness the
fast proof cannot show are :mod:`trackers.fusion.messages`' part. The products round as
numpy's did (``fma`` where the earlier version's BLAS used one), so the results are the
earlier ones bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.jit import fma, jit
from trackers.numerics.linalg import cholesky_succeeds, inv_2x2_parts
from trackers.numerics.reductions import argsort_stable

__all__ = [
    "ARRAY_NAMES",
    "ASYMMETRIC",
    "DUPLICATE_IDS",
    "INFO_IDS",
    "INFO_STRUCTURE",
    "MEASUREMENT_RANGE",
    "NONFINITE",
    "OK",
    "OUT_OF_RANGE",
    "PD_UNDECIDED",
    "SHAPE",
    "recover_measurement",
    "validate_arrays",
]

#: Safety margin (relative to the largest eigenvalue) of the fast positive-definiteness
#: acceptance of the validation kernel: far above the rounding of either computation.
_PD_FAST_MARGIN = 1e-9

# Outcomes of validate_arrays (0: valid); "which" names the array of the first failure.
OK, SHAPE, NONFINITE, OUT_OF_RANGE, DUPLICATE_IDS, INFO_IDS, ASYMMETRIC, \
    PD_UNDECIDED, INFO_STRUCTURE, MEASUREMENT_RANGE = range(10)
ARRAY_NAMES = ("x", "P", "u", "U")


@jit
def recover_measurement(u: np.ndarray, U: np.ndarray, q: int, z: np.ndarray,
                        R: np.ndarray) -> None:
    """``z[q] = R[q] u_pos``, ``R[q] = U_pos^-1`` of row ``q`` of ``u (m, 4)``, ``U (m, 4, 4)``
    (the position block's off-diagonal averaged when it is not exactly symmetric)."""
    a, b, c, d = U[q, 0, 0], U[q, 0, 2], U[q, 2, 0], U[q, 2, 2]
    if b != c:
        b = 0.5 * (b + c)
    r00, r01, r10, r11 = inv_2x2_parts(a, b, b, d)
    R[q, 0, 0], R[q, 0, 1], R[q, 1, 0], R[q, 1, 1] = r00, r01, r10, r11
    z[q, 0] = fma(r00, u[q, 0], r01 * u[q, 2])  # rounded as numpy's matmul was
    z[q, 1] = fma(r10, u[q, 0], r11 * u[q, 2])


@jit
def _peak(a: np.ndarray) -> tuple[float, bool]:
    """Largest ``|entry|`` of ``a`` (NaN if one is NaN, as ``np.abs(a).max()``; 0 if empty) and
    whether every entry is finite."""
    peak, finite = 0.0, True
    for v in a.ravel():
        if not math.isfinite(v):
            finite = False
            if math.isnan(v):
                return math.nan, False
        peak = max(peak, abs(v))
    return peak, finite


@jit
def _symmetrise(A: np.ndarray, rtol: float) -> tuple[int, float]:
    """Check ``A (q, 4, 4)`` for symmetry, ``max |A - A^T| <= rtol (1 + max |A|)`` per matrix,
    and make it exactly symmetric, ``(A + A^T) / 2``, in place when some entry differs.
    Returns the first failing matrix and its asymmetry, or ``(-1, 0)``."""
    exact = True
    for i in range(len(A)):
        asym, scale = 0.0, 0.0
        for a in range(4):
            for b in range(4):
                scale = max(scale, abs(A[i, a, b]))
                asym = max(asym, abs(A[i, a, b] - A[i, b, a]))
        if asym > rtol * (1.0 + scale):
            return i, asym
        exact = exact and asym == 0.0
    if not exact:
        for i in range(len(A)):
            for a in range(4):
                for b in range(a + 1, 4):
                    A[i, a, b] = A[i, b, a] = 0.5 * (A[i, a, b] + A[i, b, a])
            for a in range(4):  # (A + A^T) / 2 on the diagonal too (a + a may overflow)
                A[i, a, a] = 0.5 * (A[i, a, a] + A[i, a, a])
    return -1, 0.0


@jit
def _clearly_pd(P: np.ndarray, U: np.ndarray, rtol: float, work: np.ndarray) -> bool:
    """True only if every symmetric ``P (n, 4, 4)`` and every position block of ``U (k, 4, 4)``
    has smallest eigenvalue above ``(rtol + margin) * trace`` (trace >= largest eigenvalue of
    a PSD matrix), proven by a Cholesky factorisation of the matrix minus that multiple of
    the identity: then the exact eigenvalue test of :mod:`~trackers.fusion.messages` passes
    too. False means "not shown", never "not PD". ``work``: (4, 4) scratch."""
    f = rtol + _PD_FAST_MARGIN
    for i in range(len(P)):
        tr = P[i, 0, 0] + P[i, 1, 1] + P[i, 2, 2] + P[i, 3, 3]
        if not (tr > 0.0 and cholesky_succeeds(P[i], f * tr, work)):
            return False
    block = work[2:, 2:]
    L = work[:2, :2]
    for i in range(len(U)):
        block[0, 0], block[1, 0], block[1, 1] = U[i, 0, 0], U[i, 2, 0], U[i, 2, 2]
        tr = U[i, 0, 0] + U[i, 2, 2]
        if not (tr > 0.0 and cholesky_succeeds(block, f * tr, L)):
            return False
    return True


@jit
def _distinct_and_rows(ids: np.ndarray, info_ids: np.ndarray, rows: np.ndarray) -> int:
    """0 if ``ids`` are distinct, ``info_ids`` distinct and among them (then ``rows`` receives
    the row of ``ids`` of each), 1 for repeated ``ids``, 2 for bad ``info_ids``."""
    n, k = len(ids), len(info_ids)
    if n <= 32 and k <= 32:  # a handful of tracks: pairwise comparisons beat sorting
        for i in range(n):
            for j in range(i + 1, n):
                if ids[i] == ids[j]:
                    return 1
        for q in range(k):
            for p in range(q + 1, k):
                if info_ids[q] == info_ids[p]:
                    return 2
            rows[q] = -1
            for i in range(n):
                if ids[i] == info_ids[q]:
                    rows[q] = i
                    break
            if rows[q] < 0:
                return 2
        return 0
    order = argsort_stable(ids)
    for i in range(n - 1):
        if ids[order[i]] == ids[order[i + 1]]:
            return 1
    info_order = argsort_stable(info_ids)
    for q in range(k - 1):
        if info_ids[info_order[q]] == info_ids[info_order[q + 1]]:
            return 2
    for q in range(k):  # binary search of each info id among the sorted ids
        v, lo, hi = info_ids[q], 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if ids[order[mid]] < v:
                lo = mid + 1
            else:
                hi = mid
        if lo >= n or ids[order[lo]] != v:
            return 2
        rows[q] = order[lo]
    return 0


@jit
def _copy(src: np.ndarray, dst: np.ndarray, start: int) -> None:
    """``dst[start:start + len(src)] = src`` (1-D float64; a loop is quicker to compile)."""
    for i in range(len(src)):
        dst[start + i] = src[i]


@jit
def validate_arrays(ids: np.ndarray, x: np.ndarray, P: np.ndarray, info_ids: np.ndarray,
                    u: np.ndarray, U: np.ndarray, bounds: np.ndarray, pd_shown: bool,
                    ints: np.ndarray, floats: np.ndarray) -> int:
    """The array checks of :func:`~trackers.fusion.messages.validate_for_fusion` in one
    compiled pass, in the order of :data:`~trackers.fusion.messages.REJECTION_REASONS`, on
    int64 ``ids (n,)``, ``info_ids (k,)``, float64 ``x (n, 4)``, ``P (n, 4, 4)``, ``u (k, 4)``,
    ``U (k, 4, 4)`` (those dtypes and dimensions; the lengths are checked here) and ``bounds``
    (float64: max_abs_state, max_abs_cov, max_abs_info, symmetry_rtol, pd_rtol,
    structure_atol of the receiver's :class:`~trackers.fusion.messages.MessageLimits`).

    ``ints`` (``n + 2 k + 2``, int64) and ``floats`` (``20 n + 26 k + 17``, float64) receive
    private copies of ``[ids (n), info_ids (k), rows of info_ids in ids (k)]`` and of
    ``[P (16 n), U (16 k), x (4 n), u (4 k)]`` (P and U made exactly symmetric) followed by
    the measurements ``[R = U_pos^-1 (4 k), z = R u_pos (2 k)]`` and scratch.

    Returns 0 (valid) or the first failure: ``SHAPE`` (a length: the exact checks must name
    it), ``NONFINITE`` / ``OUT_OF_RANGE`` with ``ints[-2]`` the array of
    :data:`ARRAY_NAMES`, ``DUPLICATE_IDS``, ``INFO_IDS``, ``ASYMMETRIC`` with ``ints[-2]``
    0 / 1 for P / U and ``ints[-1]``, ``floats[-1]`` the first asymmetric matrix and its
    asymmetry, ``PD_UNDECIDED`` when the fast proof of positive definiteness failed and the
    exact test must decide (then call again with ``pd_shown``), ``INFO_STRUCTURE``,
    ``MEASUREMENT_RANGE``.
    """
    max_state, max_cov, max_info = bounds[0], bounds[1], bounds[2]
    n, k = len(ids), len(info_ids)
    ints[-2], ints[-1], floats[-1] = 0, 0, 0.0
    if (x.shape[0] != n or x.shape[1] != 4 or P.shape[0] != n
            or P.shape[1] != 4 or P.shape[2] != 4 or u.shape[0] != k or u.shape[1] != 4
            or U.shape[0] != k or U.shape[1] != 4 or U.shape[2] != 4):
        return SHAPE
    nP, nU = 16 * n, 16 * (n + k)
    nx, nu = nU + 4 * n, nU + 4 * (n + k)
    Pc = floats[:nP].reshape(n, 4, 4)
    Uc = floats[nP:nU].reshape(k, 4, 4)
    uc = floats[nx:nu].reshape(k, 4)
    R = floats[nu:nu + 4 * k].reshape(k, 2, 2)
    z = floats[nu + 4 * k:nu + 6 * k].reshape(k, 2)
    work = floats[nu + 6 * k:nu + 6 * k + 16].reshape(4, 4)
    _copy(P.ravel(), floats, 0)
    _copy(U.ravel(), floats, nP)
    _copy(x.ravel(), floats, nU)
    _copy(u.ravel(), floats, nx)
    for i in range(n):
        ints[i] = ids[i]
    for q in range(k):
        ints[n + q] = info_ids[q]

    peaks = (_peak(x), _peak(P), _peak(u), _peak(U))
    for a in range(4):
        if not peaks[a][1]:
            ints[-2] = a
            return NONFINITE
    for a in range(4):
        if peaks[a][0] > (max_state, max_cov, max_info, max_cov)[a]:
            ints[-2] = a
            return OUT_OF_RANGE

    bad = _distinct_and_rows(ids, info_ids, ints[n + k:n + 2 * k])
    if bad:
        return DUPLICATE_IDS if bad == 1 else INFO_IDS

    for a in range(2):
        i, asym = _symmetrise(Pc if a == 0 else Uc, bounds[3])
        if i >= 0:
            ints[-2], ints[-1], floats[-1] = a, i, asym
            return ASYMMETRIC
    if not pd_shown and not _clearly_pd(Pc, Uc, bounds[4], work):
        return PD_UNDECIDED

    atol = bounds[5]
    for q in range(k):
        # entries that must be 0 usually are exactly 0 (make_message builds them with H)
        scale_u = max(abs(uc[q, 0]), abs(uc[q, 1]), abs(uc[q, 2]), abs(uc[q, 3]))
        if max(abs(uc[q, 1]), abs(uc[q, 3])) > atol * scale_u:
            return INFO_STRUCTURE
        scale_U, off = 0.0, 0.0
        for a in range(4):
            for b in range(4):
                v = abs(Uc[q, a, b])
                scale_U = max(scale_U, v)
                if a % 2 or b % 2:
                    off = max(off, v)
        if off > atol * scale_U:
            return INFO_STRUCTURE

    for q in range(k):
        recover_measurement(uc, Uc, q, z, R)
    # NaN fails the comparisons (an infinity passes only an infinite bound)
    if not (_peak(z)[0] <= max_state and _peak(R)[0] <= max_cov):
        return MEASUREMENT_RANGE
    return OK
