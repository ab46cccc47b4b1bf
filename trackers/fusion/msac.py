"""Hypotheses and MSAC scoring of the frame alignment (compiled kernels).

What this module is for: steps 1 and 2 of the robust estimate of
:mod:`trackers.fusion.alignment` -- candidate transforms from minimal samples (two pairs of
one instant whose inter-object distances agree in both frames: rigid motion preserves
distances), plus the last accepted transform, and the choice of the one of least MSAC cost
(truncated squared residual summed over the window's pairs).

The MSAC costs equal numpy's ``np.minimum(r2, d2).sum()`` bit for bit (same terms, numpy's
pairwise summation order, :func:`trackers.numerics.reductions.pairwise_sum`). The winner is
found exactly but cheaply (:func:`best_hypothesis_cs`): every cost is first computed in a
quicker order, and only the hypotheses that could still be least are summed exactly.
"""

from __future__ import annotations

import math

import numpy as np

from trackers.fusion.se2 import residual2, two_pair_params_cs
from trackers.numerics.jit import jit
from trackers.numerics.reductions import leaf_sum, pairwise_plan, run_plan

__all__ = ["best_hypothesis_cs", "even_positions", "hypotheses_cs"]


@jit
def _msac_costs(hyp, p0, p1, q0, q1, d2):
    """``(K,)`` MSAC costs of the transforms ``hyp (K, 3)`` on the pairs with coordinate
    columns ``p0, p1, q0, q1 (N,)``: sums of the squared residual distances truncated at
    ``d2`` (m^2), by numpy's pairwise summation (``np.minimum(r2, d2).sum()``)."""
    C, S = _cos_sin(hyp)
    return _msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def _cos_sin(hyp):
    """``cos, sin (K,)`` of the angles ``hyp[:, 2]``."""
    K = hyp.shape[0]
    C, S = np.empty(K), np.empty(K)
    for k in range(K):
        C[k], S[k] = math.cos(hyp[k, 2]), math.sin(hyp[k, 2])
    return C, S


@jit
def _msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_msac_costs` with ``C, S = _cos_sin(hyp)`` given (the hypotheses' own)."""
    K, n = hyp.shape[0], len(p0)
    out = np.empty(K)
    starts, sizes, prog = pairwise_plan(n)
    terms = np.empty(n)
    sums = np.empty(len(starts))
    for k in range(K):
        tx, ty, c, s = hyp[k, 0], hyp[k, 1], C[k], S[k]
        for i in range(n):
            r = residual2(tx, ty, c, s, p0[i], p1[i], q0[i], q1[i])
            terms[i] = d2 if r > d2 else r  # noqa: FURB136  (np.minimum: a NaN stays NaN)
        for b in range(len(starts)):
            sums[b] = leaf_sum(terms, starts[b], sizes[b])
        out[k] = run_plan(prog, sums)
    return out


@jit
def _approx_costs(hyp, p0, p1, q0, q1, d2):
    """:func:`_msac_costs` with the same terms summed in another order (four pairs at a time,
    vectorised across hypotheses): each differs from the exact cost by at most
    ``gamma_N`` times the true sum (``gamma_N = N u / (1 - N u)``, terms non-negative)."""
    C, S = _cos_sin(hyp)
    return _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_approx_costs` with ``C, S = _cos_sin(hyp)`` given."""
    K, n = hyp.shape[0], len(p0)
    TX, TY = np.empty(K), np.empty(K)
    acc = np.zeros(K)
    for k in range(K):
        TX[k], TY[k] = hyp[k, 0], hyp[k, 1]
    n4 = n - n % 4
    for i in range(0, n4, 4):
        a0, a1, b0, b1 = p0[i], p1[i], q0[i], q1[i]
        c0, c1, e0, e1 = p0[i + 1], p1[i + 1], q0[i + 1], q1[i + 1]
        f0, f1, g0, g1 = p0[i + 2], p1[i + 2], q0[i + 2], q1[i + 2]
        h0, h1, j0, j1 = p0[i + 3], p1[i + 3], q0[i + 3], q1[i + 3]
        for k in range(K):
            c, s, tx, ty = C[k], S[k], TX[k], TY[k]
            r = residual2(tx, ty, c, s, a0, a1, b0, b1)
            t = d2 if r > d2 else r  # noqa: FURB136  (as np.minimum)
            r = residual2(tx, ty, c, s, c0, c1, e0, e1)
            t += d2 if r > d2 else r  # noqa: FURB136
            r = residual2(tx, ty, c, s, f0, f1, g0, g1)
            t += d2 if r > d2 else r  # noqa: FURB136
            r = residual2(tx, ty, c, s, h0, h1, j0, j1)
            t += d2 if r > d2 else r  # noqa: FURB136
            acc[k] += t
    for i in range(n4, n):
        for k in range(K):
            r = residual2(TX[k], TY[k], C[k], S[k], p0[i], p1[i], q0[i], q1[i])
            acc[k] += d2 if r > d2 else r  # noqa: FURB136
    return acc


@jit
def _first_argmin(costs):
    """``np.argmin``: the first least entry, or the first NaN."""
    best = 0
    for k in range(len(costs)):
        if np.isnan(costs[k]):
            return k
        if costs[k] < costs[best]:
            best = k
    return best


@jit
def _best_hypothesis(hyp, p0, p1, q0, q1, d2):
    """Index of the first hypothesis of least MSAC cost (``np.argmin`` of
    :func:`_msac_costs`), exactly.

    All costs are first computed in a cheaper order (:func:`_approx_costs`). Both that and
    the exact pairwise sum of the same ``N`` non-negative terms lie within ``gamma_N`` (relative)
    of the true sum, so a hypothesis whose approximate cost exceeds the least one by more than
    the factor ``((1 + gamma) / (1 - gamma))^2`` can neither have the least exact cost nor tie
    with it; only the others are evaluated exactly, in their original order."""
    C, S = _cos_sin(hyp)
    return best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_best_hypothesis` with ``C, S = _cos_sin(hyp)`` given (as :func:`hypotheses_cs`
    returns them)."""
    K, n = hyp.shape[0], len(p0)
    if K <= 2:
        return _first_argmin(_msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2))
    approx = _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)
    lo = approx[_first_argmin(approx)]
    if np.isnan(lo):
        return _first_argmin(_msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2))
    nu = (n + 1) * 2.0 ** -53
    gamma = nu / (1.0 - nu)
    limit = lo * (1.0 + 8.0 * gamma)  # > lo ((1 + gamma) / (1 - gamma))^2, rounding included
    cand = np.empty(K, np.int64)
    m = 0
    for k in range(K):
        if approx[k] <= limit:
            cand[m] = k
            m += 1
    if m == 1:
        return cand[0]
    sub = np.empty((m, 3))
    Cs, Ss = np.empty(m), np.empty(m)
    for r in range(m):
        for j in range(3):
            sub[r, j] = hyp[cand[r], j]
        Cs[r], Ss[r] = C[cand[r]], S[cand[r]]
    return cand[_first_argmin(_msac_costs_cs(sub, Cs, Ss, p0, p1, q0, q1, d2))]


@jit
def even_positions(n, num):
    """``np.round(np.linspace(0, n - 1, num)).astype(np.int64)`` (the same operations); for
    ``n > num`` the positions are distinct (spacing > 1)."""
    out = np.zeros(num, np.int64)
    if num == 1:
        return out
    step = np.float64(n - 1) / (num - 1)
    for i in range(num - 1):
        out[i] = np.int64(np.rint(np.float64(i) * step))
    out[num - 1] = n - 1
    return out


@jit
def _hypotheses(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol, min_baseline,
                n_pick, max_hyp):
    """:func:`hypotheses_cs` without the cosines and sines."""
    hyp, _, _ = hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol,
                               min_baseline, n_pick, max_hyp)
    return hyp


@jit
def hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol, min_baseline,
                   n_pick, max_hyp):
    """Candidate transforms ``(K, 3)``: ``prev`` first if ``has_prev``, then the minimal-sample
    transforms of every two pairs of one instant with distinct objects on both sides whose
    inter-object distances agree within ``tol`` and are at least ``min_baseline``, from
    ``n_pick`` instants evenly spread over the window (newest instant first, the rows of an
    instant in ``np.triu_indices`` order); at most ``max_hyp`` of these, evenly spread (the
    samples are tested first, and only the kept ones turned into transforms). Also ``C, S
    (K,)``: the cosines and sines of the angles (as :func:`_cos_sin` gives them)."""
    n_inst = len(starts) - 1
    pick = even_positions(n_inst, n_pick) if n_inst > n_pick else np.arange(n_inst)
    total = 0
    for g in pick:
        m = starts[g + 1] - starts[g]
        total += m * (m - 1) // 2
    si, sj = np.empty(total, np.int64), np.empty(total, np.int64)
    k = 0
    for gi in range(len(pick) - 1, -1, -1):
        g = pick[gi]
        g0, g1 = starts[g], starts[g + 1]
        for u in range(g0, g1):
            i = rows[u]
            for v in range(u + 1, g1):
                j = rows[v]
                if a[i] == a[j] or b[i] == b[j]:
                    continue
                d0, d1 = p0[j] - p0[i], p1[j] - p1[i]
                d2, d3 = q0[j] - q0[i], q1[j] - q1[i]
                dp = math.sqrt(d0 * d0 + d1 * d1)
                dq = math.sqrt(d2 * d2 + d3 * d3)
                if abs(dp - dq) < tol and dp >= min_baseline:
                    si[k], sj[k] = i, j
                    k += 1
    sel = even_positions(k, max_hyp) if k > max_hyp else np.arange(k)
    off = 1 if has_prev else 0
    out = np.empty((len(sel) + off, 3))
    C, S = np.empty(len(sel) + off), np.empty(len(sel) + off)
    if has_prev:
        out[0, 0], out[0, 1], out[0, 2] = prev[0], prev[1], prev[2]
        C[0], S[0] = math.cos(prev[2]), math.sin(prev[2])
    for r in range(len(sel)):
        i, j = si[sel[r]], sj[sel[r]]
        (out[r + off, 0], out[r + off, 1], out[r + off, 2], C[r + off],
         S[r + off]) = two_pair_params_cs(p0[i], p1[i], q0[i], q1[i], p0[j], p1[j], q0[j],
                                           q1[j])
    return out, C, S
