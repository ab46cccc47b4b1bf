"""The compiled kernels of :class:`trackers.fusion.alignment.FrameAligner`.

What this module is for: the aligner's sliding window of candidate correspondences and its
whole robust estimate, as machine code (numba, :mod:`trackers.numerics.jit`). The window
lives in two buffers whose layout this module owns (:func:`window_buffers`,
:func:`window_arrays`); :func:`add_rows` writes one instant's pairs into them,
:func:`update_kernel` trims the window and runs steps 1-5 of the estimate described in
:mod:`trackers.fusion.alignment` up to the consistency test (hypotheses and MSAC scoring from
:mod:`trackers.fusion.msac`, inliers with temporal support, Kabsch refinement, acceptance
tests, covariance), and :func:`disagreement` is that consistency test's statistic.

Per period the aligner adds a few dozen pairs and the fusion agent transforms a handful of
estimates, and every 0.5 s the whole estimation below runs on ~1000 pairs and ~100
hypotheses; as numpy that is a few hundred calls of ~1 us overhead each, compiled it is one
call. Sums that numpy computes with ``.sum()`` use the same pairwise order
(:func:`~trackers.numerics.reductions.pairwise_sum`), so the MSAC costs equal the numpy ones
bit for bit; dot products that numpy hands to BLAS are plain loops here (equal up to
rounding).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from trackers.fusion.msac import best_hypothesis_cs, even_positions, hypotheses_cs
from trackers.fusion.se2 import dot, kabsch_fit, residual2
from trackers.numerics.angles import wrap_mod_jit
from trackers.numerics.jit import jit
from trackers.numerics.reductions import argsort_stable, pairwise_sum

if TYPE_CHECKING:
    from trackers.fusion.alignment import AlignerConfig

__all__ = [
    "COLLINEAR",
    "EST",
    "EST_INV",
    "FEW_OBJECTS",
    "FEW_PAIRS",
    "KERNEL_STATUSES",
    "add_rows",
    "disagreement",
    "kernel_parameters",
    "update_kernel",
    "window_arrays",
    "window_buffers",
]

#: Statuses of :func:`update_kernel`, indices into :data:`KERNEL_STATUSES`: ``EST`` (``out``
#: holds the params and their covariance), ``EST_INV`` (``out`` holds the information matrix
#: and the scale of its inverse: the caller inverts it), else a rejection.
EST, EST_INV, FEW_OBJECTS, FEW_PAIRS, COLLINEAR = 0, 1, 2, 3, 4
KERNEL_STATUSES = ("accepted", "accepted", "few_objects", "few_pairs", "collinear")

# rows of the float window buffer and of the id buffer
_T, _PX, _PY, _QX, _QY, _W = 0, 1, 2, 3, 4, 5
_A, _B = 0, 1

# entries of the kernel parameter vectors (floats, ints)
_CF_WINDOW, _CF_SPREAD, _CF_D2, _CF_TOL, _CF_BASE, _CF_DECOR, _CF_SUPPORT = range(7)
_CI_MAX_SAMPLES, _CI_MIN_PAIRS, _CI_MIN_OBJECTS, _CI_INSTANTS, _CI_MAX_HYP, _CI_SCORE = range(6)


def window_buffers(cap: int) -> tuple[np.ndarray, np.ndarray]:
    """Fresh (uninitialised) window buffers of ``cap`` columns: floats ``(6, cap)`` (rows:
    stamp s, own x, y, neighbour x, y in m, weight 1 / m^2) and ids ``(2, cap)`` int64 (own,
    neighbour), as :func:`add_rows` and :func:`update_kernel` take them."""
    return np.empty((6, cap)), np.empty((2, cap), np.int64)


def window_arrays(F: np.ndarray, I: np.ndarray, lo: int, hi: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                             np.ndarray]:
    """Copies of the window columns ``[lo, hi)`` of the buffers ``F``, ``I``: stamps ``t (N,)``
    (s), own and neighbour ids ``a, b (N,)``, own-frame positions ``p (N, 2)``,
    neighbour-frame positions ``q (N, 2)`` and weights ``w (N,)`` (1 / m^2)."""
    F, I = F[:, lo:hi], I[:, lo:hi]
    return (F[_T].copy(), I[_A].copy(), I[_B].copy(), F[_PX:_PY + 1].T.copy(),
            F[_QX:_QY + 1].T.copy(), F[_W].copy())


def kernel_parameters(c: AlignerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The parameter vectors :func:`update_kernel` takes for the config ``c``: floats
    ``(7,)`` and ints ``(6,)`` int64 (new arrays)."""
    cf = np.empty(7)
    cf[_CF_WINDOW], cf[_CF_SPREAD], cf[_CF_D2] = c.window, c.min_spread, c.inlier_distance ** 2
    cf[_CF_TOL], cf[_CF_BASE] = c.distance_tolerance, c.min_baseline
    cf[_CF_DECOR], cf[_CF_SUPPORT] = c.decorrelation_time, c.min_pair_support
    ci = np.array([c.max_samples, c.min_pairs, c.min_objects, c.hypothesis_instants,
                   c.max_hypotheses, c.score_samples], dtype=np.int64)
    return cf, ci


@jit
def _dense_ranks(ids):
    """Distinct values of the int64 ``ids (n,)`` and each one's rank among them:
    ``np.unique(ids, return_inverse=True)``, through a table when their span is small."""
    n = len(ids)
    ranks = np.empty(n, np.int64)
    if n == 0:
        return np.empty(0, np.int64), ranks
    lo = hi = ids[0]
    for v in ids:  # independent min and max: a vectorisable reduction
        lo = min(lo, v)
        hi = max(hi, v)
    span = np.uint64(hi) - np.uint64(lo)  # exact for any int64 pair with hi >= lo
    if span > np.uint64(4 * n + 4096):
        order = argsort_stable(ids)
        uniq = np.empty(n, np.int64)
        r = 0
        uniq[0], ranks[order[0]] = ids[order[0]], 0
        for k in range(1, n):
            if ids[order[k]] != ids[order[k - 1]]:
                r += 1
                uniq[r] = ids[order[k]]
            ranks[order[k]] = r
        return uniq[:r + 1], ranks
    present = np.zeros(np.int64(span) + 1, np.int64)
    for i in range(n):
        present[ids[i] - lo] = 1
    for v in range(1, len(present)):
        present[v] += present[v - 1]
    uniq = np.empty(present[-1], np.int64)
    for i in range(n):
        ranks[i] = present[ids[i] - lo] - 1
        uniq[ranks[i]] = ids[i]
    return uniq, ranks


@jit
def _instants(t):
    """The rows ``0..n-1`` of the stamps ``t (n,)`` grouped by instant, instants in increasing
    time: ``rows[starts[g]:starts[g + 1]]`` are the rows of instant ``g`` (the rows whose stamp
    has rank ``g`` among the distinct stamps, as ``np.unique``'s inverse), in window order;
    ``len(starts) - 1`` instants. Also whether the stamps never decrease (then ``rows`` is
    ``0..n-1``)."""
    n = len(t)
    ordered = True
    n_inst = 1 if n else 0
    for i in range(1, n):
        if t[i] < t[i - 1]:
            ordered = False
            break
        if t[i] != t[i - 1]:
            n_inst += 1
    if ordered:
        starts = np.empty(n_inst + 1, np.int64)
        g = 0
        for i in range(n):
            if i == 0 or t[i] != t[i - 1]:
                starts[g] = i
                g += 1
        starts[n_inst] = n
        return starts, np.arange(n), True
    inst = np.empty(n, np.int64)
    order = argsort_stable(t)
    r = 0
    inst[order[0]] = 0
    for k in range(1, n):
        if t[order[k]] != t[order[k - 1]]:
            r += 1
        inst[order[k]] = r
    n_inst = r + 1
    starts = np.zeros(n_inst + 1, np.int64)
    for i in range(n):
        starts[inst[i] + 1] += 1
    for g in range(n_inst):
        starts[g + 1] += starts[g]
    fill = starts[:n_inst].copy()
    rows = np.empty(n, np.int64)
    for i in range(n):
        rows[fill[inst[i]]] = i
        fill[inst[i]] += 1
    return starts, rows, False


@jit
def _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered, k_ab,
             total_ab, d2, support, r2, keep):
    """Sorted row indices of the inliers under ``params (3,)``: residual below ``sqrt(d2)``;
    per instant and object (own side first, then neighbour side) only the one of least
    residual (ties: the older pair); and a correspondence (own object, neighbour object) only
    if it is an inlier at no less than the fraction ``support`` of the pairs it forms in the
    window (``total_ab`` per ``k_ab = inv_a * nb + inv_b``). Instants as from
    :func:`_instants` (``ordered``: ``rows`` is ``0..N-1``). Writes the squared residuals of
    all pairs into ``r2 (N,)`` and the inlier mask into ``keep (N,)``."""
    n = len(p0)
    th = params[2]
    c, s = math.cos(th), math.sin(th)
    tx, ty = params[0], params[1]
    for i in range(n):
        r2[i] = residual2(tx, ty, c, s, p0[i], p1[i], q0[i], q1[i])
        keep[i] = False
    # pairs below the distance, instant by instant (rows ascending within one: ties keep the
    # older); cand[cs[g]:cs[g + 1]] those of instant g
    n_inst = len(starts) - 1
    cand = np.empty(n, np.int64)
    cs = np.empty(n_inst + 1, np.int64)
    m = 0
    for g in range(n_inst):
        cs[g] = m
        for u in range(starts[g], starts[g + 1]):
            if r2[rows[u]] < d2:
                cand[m] = rows[u]
                m += 1
    cs[n_inst] = m
    best_a = np.empty(na, np.int64)
    seen_a = np.full(na, -1, np.int64)  # instant that wrote best_a[key] last
    best_b = np.empty(nb, np.int64)
    seen_b = np.full(nb, -1, np.int64)
    count = 0
    for g in range(n_inst):
        c0, c1 = cs[g], cs[g + 1]
        for u in range(c0, c1):  # least residual per own object in this instant
            i = cand[u]
            key = inv_a[i]
            if seen_a[key] != g or r2[i] < r2[best_a[key]]:
                seen_a[key], best_a[key] = g, i
        for u in range(c0, c1):  # of those, least residual per neighbour object
            i = cand[u]
            if best_a[inv_a[i]] == i:
                key = inv_b[i]
                if seen_b[key] != g or r2[i] < r2[best_b[key]]:
                    seen_b[key], best_b[key] = g, i
        for u in range(c0, c1):
            i = cand[u]
            if seen_b[inv_b[i]] == g and best_b[inv_b[i]] == i:
                keep[i] = True
                count += 1
    if support > 0 and count:
        hits = np.zeros(len(total_ab), np.int64)
        for u in range(m):
            if keep[cand[u]]:
                hits[k_ab[cand[u]]] += 1
        for u in range(m):
            i = cand[u]
            if keep[i] and not (hits[k_ab[i]] / total_ab[k_ab[i]] >= support):
                keep[i] = False
                count -= 1
    out = np.empty(count, np.int64)
    k = 0
    if ordered:  # the candidates are in row order
        for u in range(m):
            if keep[cand[u]]:
                out[k] = cand[u]
                k += 1
        return out
    for i in range(n):
        if keep[i]:
            out[k] = i
            k += 1
    return out


@jit
def _gather(x, idx):
    out = np.empty(len(idx))
    for k in range(len(idx)):
        out[k] = x[idx[k]]
    return out


@jit
def _trim(F, I, lo, hi, tmin, max_samples):
    """Drop the window columns older than ``tmin`` and, beyond ``max_samples``, the oldest
    insertions; returns the new ``(lo, hi)`` (columns stay in insertion order)."""
    n = hi - lo
    if n == 0:
        return lo, hi
    keep = np.empty(n, np.bool_)
    cnt = 0
    for k in range(n):
        keep[k] = F[_T, lo + k] >= tmin
        if keep[k]:
            cnt += 1
    if cnt > max_samples:
        cnt = 0
        for k in range(n):
            if k < n - max_samples:
                keep[k] = False
            elif keep[k]:
                cnt += 1
    if cnt == n:
        return lo, hi
    suffix = True
    for k in range(n - cnt, n):
        if not keep[k]:
            suffix = False
            break
    if suffix:  # the oldest columns go (always so when t never decreases)
        return hi - cnt, hi
    dst = lo
    for k in range(n):
        if keep[k]:
            for r in range(F.shape[0]):
                F[r, dst] = F[r, lo + k]
            for r in range(I.shape[0]):
                I[r, dst] = I[r, lo + k]
            dst += 1
    return lo, dst


@jit
def add_rows(F, I, hi, t, own_ids, own_z, own_R, nbr_ids, nbr_z, nbr_R):
    """Write every (own, neighbour) detection pair of instant ``t`` into the window buffers
    from column ``hi`` on (own-major: column ``hi + i k + j`` pairs own ``i`` with neighbour
    ``j``), weight ``1 / max(mean of the two covariance traces, 1e-12)``; returns the new end
    column, or ``-(columns needed)`` without writing when the buffers are too short."""
    m, k = len(own_ids), len(nbr_ids)
    end = hi + m * k
    if end > F.shape[1]:
        return -end
    col = hi
    for i in range(m):
        tr_a = own_R[i, 0, 0] + own_R[i, 1, 1]
        for j in range(k):
            s = 0.5 * (tr_a + (nbr_R[j, 0, 0] + nbr_R[j, 1, 1]))
            if s < 1e-12:  # noqa: PLR1730  (np.maximum: a NaN stays NaN)
                s = 1e-12
            F[_T, col] = t
            F[_PX, col] = own_z[i, 0]
            F[_PY, col] = own_z[i, 1]
            F[_QX, col] = nbr_z[j, 0]
            F[_QY, col] = nbr_z[j, 1]
            F[_W, col] = 1.0 / s
            I[_A, col] = own_ids[i]
            I[_B, col] = nbr_ids[j]
            col += 1
    return end


@jit
def _count_distinct(ranks, idx, n_values):
    """Distinct values among ``ranks[idx]`` (each in ``[0, n_values)``)."""
    mark = np.zeros(n_values, np.bool_)
    cnt = 0
    for i in idx:
        if not mark[ranks[i]]:
            mark[ranks[i]] = True
            cnt += 1
    return cnt


@jit
def _independent(uniq_a, inv_a, t, starts, rows, inl_mask, decorrelation_time):
    """Distinct (own object, decorrelation block) pairs among the rows of ``inl_mask``: the
    block ``floor(t / decorrelation_time)``, the objects compared as float64 (equal ids, and
    ids above 2^53 that round to the same float). Instants ``g`` ascend in time, so blocks
    never decrease along them and each pair's rows are met in one run per object."""
    # float64 classes of the distinct ids (ascending, so equal floats are consecutive)
    cls = np.empty(len(uniq_a), np.int64)
    r = 0
    for u in range(len(uniq_a)):
        if u and np.float64(uniq_a[u]) != np.float64(uniq_a[u - 1]):
            r += 1
        cls[u] = r
    last = np.full(r + 1, -1, np.int64)  # last block rank met per class
    blk_rank, prev_blk, cnt = -1, 0.0, 0
    for g in range(len(starts) - 1):
        g0, g1 = starts[g], starts[g + 1]
        if g0 == g1:
            continue
        blk = np.floor(t[rows[g0]] / decorrelation_time)
        if blk_rank < 0 or blk != prev_blk:
            blk_rank, prev_blk = blk_rank + 1, blk
        for u in range(g0, g1):
            i = rows[u]
            if inl_mask[i]:
                k = cls[inv_a[i]]
                if last[k] != blk_rank:
                    last[k] = blk_rank
                    cnt += 1
    return cnt


@jit
def _estimate(F, I, lo, hi, cf, ci, prev, has_prev, out):
    """One robust estimate from the window columns ``[lo, hi)`` (see
    :mod:`trackers.fusion.alignment`, steps 1-5 up to the consistency test): returns
    ``(status, n_pairs, n_objects)`` and, for ``EST``, ``out[:3]`` the params and
    ``out[3:12]`` their covariance (row-major); for ``EST_INV`` (a non-finite or non-positive
    information determinant) ``out[3:12]`` the information matrix and ``out[12]`` the scale
    of its inverse."""
    n = hi - lo
    a, b = I[_A, lo:hi], I[_B, lo:hi]
    uniq_a, inv_a = _dense_ranks(a)
    uniq_b, inv_b = _dense_ranks(b)
    na, nb = len(uniq_a), len(uniq_b)
    if min(na, nb) < ci[_CI_MIN_OBJECTS]:
        return FEW_OBJECTS, 0, 0
    t = F[_T, lo:hi]
    p0, p1, q0, q1, w = F[_PX, lo:hi], F[_PY, lo:hi], F[_QX, lo:hi], F[_QY, lo:hi], F[_W, lo:hi]
    starts, rows, ordered = _instants(t)
    hyp, C, S = hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev,
                               cf[_CF_TOL], cf[_CF_BASE], ci[_CI_INSTANTS], ci[_CI_MAX_HYP])
    if len(hyp) == 0:
        return FEW_OBJECTS, 0, 0
    d2 = cf[_CF_D2]
    if n <= ci[_CI_SCORE]:
        best = best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2)
    else:  # evenly spread pairs (spacing > 1: distinct, increasing)
        pos = even_positions(n, ci[_CI_SCORE])
        best = best_hypothesis_cs(hyp, C, S, _gather(p0, pos), _gather(p1, pos),
                                   _gather(q0, pos), _gather(q1, pos), d2)
    k_ab = np.empty(n, np.int64)
    total_ab = np.zeros(na * nb, np.int64)
    for i in range(n):
        k_ab[i] = inv_a[i] * nb + inv_b[i]
        total_ab[k_ab[i]] += 1
    support = cf[_CF_SUPPORT]
    r2 = np.empty(n)
    keep = np.empty(n, np.bool_)
    params = np.empty(3)
    for j in range(3):
        params[j] = hyp[best, j]
    # three refinements; once the inliers repeat, further ones reproduce them exactly
    inl = _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered, k_ab,
                   total_ab, d2, support, r2, keep)
    for _ in range(3):
        if len(inl) < 2:
            return FEW_PAIRS, 0, 0
        fit, _ = kabsch_fit(_gather(p0, inl), _gather(p1, inl), _gather(q0, inl),
                             _gather(q1, inl), _gather(w, inl))
        params[0], params[1], params[2] = fit
        prev_inl = inl
        inl = _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered,
                       k_ab, total_ab, d2, support, r2, keep)
        if len(inl) == len(prev_inl):
            same = True
            for k in range(len(inl)):
                if inl[k] != prev_inl[k]:
                    same = False
                    break
            if same:
                break
    m = len(inl)
    n_obj = min(_count_distinct(inv_a, inl, na), _count_distinct(inv_b, inl, nb))
    if n_obj < ci[_CI_MIN_OBJECTS]:
        return FEW_OBJECTS, 0, 0
    if m < ci[_CI_MIN_PAIRS]:
        return FEW_PAIRS, 0, 0
    q0i, q1i, wi = _gather(q0, inl), _gather(q1, inl), _gather(w, inl)
    # weighted scatter of the source points; its smaller eigenvalue in closed form
    _, (s00, s01, s11) = kabsch_fit(_gather(p0, inl), _gather(p1, inl), q0i, q1i, wi)
    lam = 0.5 * (s00 + s11) - math.hypot(0.5 * (s00 - s11), s01)
    if math.sqrt(max(lam, 0.0)) < cf[_CF_SPREAD]:
        return COLLINEAR, 0, 0
    # Gauss-Newton information sum_k w_k J_k^T J_k with J_k = [I, dR/dtheta q_k]: the
    # rotation column g = R J2 q has sum w g = R J2 sum w q and |g| = |q|
    S = pairwise_sum(wi, 0, m)
    sq0, sq1 = dot(q0i, wi), dot(q1i, wi)
    H = 0.0
    wr = 0.0  # weighted squared residuals under the final params (the last inlier search)
    for k in range(m):
        H += wi[k] * (q0i[k] * q0i[k] + q1i[k] * q1i[k])
        wr += wi[k] * r2[inl[k]]
    ct, st = math.cos(params[2]), math.sin(params[2])
    g0, g1 = -st * sq0 - ct * sq1, ct * sq0 - st * sq1
    var_factor = wr / max(1, 2 * m - 3)
    n_indep = _independent(uniq_a, inv_a, t, starts, rows, keep, cf[_CF_DECOR])
    scale = (var_factor if var_factor > 1.0 else 1.0) * (m / n_indep)  # noqa: FURB136
    out[0], out[1], out[2] = params[0], params[1], params[2]
    # inverse of [[S, 0, g0], [0, S, g1], [g0, g1, H]] by its adjugate (exactly symmetric)
    det = S * (S * H - g0 * g0 - g1 * g1)
    if not (det > 0 and math.isfinite(det)):
        out[3], out[4], out[5] = S, 0.0, g0
        out[6], out[7], out[8] = 0.0, S, g1
        out[9], out[10], out[11] = g0, g1, H
        out[12] = scale
        return EST_INV, m, n_obj
    f = scale / det
    c01, c02, c12 = g0 * g1 * f, -S * g0 * f, -S * g1 * f
    out[3], out[4], out[5] = (S * H - g1 * g1) * f, c01, c02
    out[6], out[7], out[8] = c01, (S * H - g0 * g0) * f, c12
    out[9], out[10], out[11] = c02, c12, S * S * f
    return EST, m, n_obj


@jit
def disagreement(pa, ca, sa, pb, cb, sb, t, rate):
    """``d^T (C_a + C_b)^-1 d`` of two estimates (params ``(3,)``, covariance ``(3, 3)``,
    stamp s), each covariance aged to ``t`` by ``max(0, t - stamp) rate``; ``d = p_b - p_a``
    with the angle wrapped (solved by Gaussian elimination with partial pivoting)."""
    dta, dtb = max(0.0, t - sa), max(0.0, t - sb)
    A = np.empty((3, 4))
    for i in range(3):
        for j in range(3):
            A[i, j] = (ca[i, j] + dta * rate[i, j]) + (cb[i, j] + dtb * rate[i, j])
    d = np.empty(3)
    for i in range(3):
        d[i] = pb[i] - pa[i]
    d[2] = wrap_mod_jit(d[2])
    for i in range(3):
        A[i, 3] = d[i]
    for j in range(3):
        piv = j
        for i in range(j + 1, 3):
            if abs(A[i, j]) > abs(A[piv, j]):
                piv = i
        if piv != j:
            for k in range(4):
                A[j, k], A[piv, k] = A[piv, k], A[j, k]
        for i in range(j + 1, 3):
            f = A[i, j] / A[j, j]
            for k in range(j, 4):
                A[i, k] -= f * A[j, k]
    y = np.empty(3)
    for i in range(2, -1, -1):
        acc = A[i, 3]
        for k in range(i + 1, 3):
            acc -= A[i, k] * y[k]
        y[i] = acc / A[i, i]
    return d[0] * y[0] + d[1] * y[1] + d[2] * y[2]


@jit
def update_kernel(F, I, lo, hi, t, cf, ci, prev, has_prev, out):
    """Trim the window at ``t`` (s) and estimate from it (:func:`_trim`, :func:`_estimate`):
    returns ``(status, lo, hi, n_pairs, n_objects)``.

    ``F``, ``I``: the buffers (:func:`window_buffers`) with the window in columns ``[lo,
    hi)``, trimmed in place; ``cf``, ``ci``: :func:`kernel_parameters`; ``prev (3,)``: the
    accepted params, a hypothesis if ``has_prev``; ``out (13,)`` float64 receives the estimate
    as :func:`_estimate` describes for ``status`` ``EST`` / ``EST_INV``."""
    lo, hi = _trim(F, I, lo, hi, t - cf[_CF_WINDOW], ci[_CI_MAX_SAMPLES])
    status, m, n_obj = _estimate(F, I, lo, hi, cf, ci, prev, has_prev, out)
    return status, lo, hi, m, n_obj
