"""Small compiled helpers that several kernels share: numpy's pairwise summation order, a
stable argsort and the linear search of a value in a short id list.

Kernels that must give the numpy versions' results bit for bit sum in numpy's order:
``np.add.reduce`` of a contiguous float64 array adds blocks of up to 128 terms with eight
interleaved accumulators (sequentially below 8 terms) and splits longer runs at
``n // 2 - (n // 2) % 8``. :func:`pairwise_sum` is that order; :func:`pairwise_plan`,
:func:`leaf_sum` and :func:`run_plan` are its parts, for callers that sum many arrays of one
length (the plan is then built once).
"""

from __future__ import annotations

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["argsort_stable", "first_index", "leaf_sum", "pairwise_plan", "pairwise_sum",
           "run_plan"]


@jit
def pairwise_plan(n):
    """numpy's pairwise summation of ``n`` terms as leaves and a program: ``starts, sizes``
    of the leaf blocks (<= 128 terms each, left to right) and the post-order program over
    them (an entry >= 0 pushes that leaf's sum, -1 replaces the top two by their sum). A block
    of more than 128 terms splits at ``n2 = n // 2 - (n // 2) % 8``, as in numpy."""
    cap = n // 64 + 2
    starts, sizes = np.empty(cap, np.int64), np.empty(cap, np.int64)
    prog = np.empty(2 * cap, np.int64)
    st_s, st_n = np.empty(256, np.int64), np.empty(256, np.int64)
    st_done = np.empty(256, np.bool_)
    st_s[0], st_n[0], st_done[0] = 0, n, False
    sp, n_leaf, n_prog = 1, 0, 0
    while sp > 0:
        sp -= 1
        s0, m, done = st_s[sp], st_n[sp], st_done[sp]
        if done:
            prog[n_prog] = -1
            n_prog += 1
        elif m <= 128:
            starts[n_leaf], sizes[n_leaf] = s0, m
            prog[n_prog] = n_leaf
            n_leaf += 1
            n_prog += 1
        else:
            m2 = m // 2
            m2 -= m2 % 8
            st_s[sp], st_n[sp], st_done[sp] = s0, m, True
            st_s[sp + 1], st_n[sp + 1], st_done[sp + 1] = s0 + m2, m - m2, False
            st_s[sp + 2], st_n[sp + 2], st_done[sp + 2] = s0, m2, False
            sp += 3
    return starts[:n_leaf], sizes[:n_leaf], prog[:n_prog]


@jit
def run_plan(prog, leaf_sums):
    """Value of a :func:`pairwise_plan` program on its leaves' sums."""
    stack = np.empty(len(prog) + 1)
    sp = 0
    for op in prog:
        if op >= 0:
            stack[sp] = leaf_sums[op]
            sp += 1
        else:
            stack[sp - 2] = stack[sp - 2] + stack[sp - 1]
            sp -= 1
    return stack[0]


@jit
def leaf_sum(x, i0, n):
    """One leaf of numpy's pairwise summation: ``x[i0:i0 + n]`` (``n <= 128``) summed with
    eight accumulators (sequentially below 8 terms)."""
    if n < 8:
        res = 0.0
        for i in range(i0, i0 + n):
            res += x[i]
        return res
    r0, r1, r2, r3 = x[i0], x[i0 + 1], x[i0 + 2], x[i0 + 3]
    r4, r5, r6, r7 = x[i0 + 4], x[i0 + 5], x[i0 + 6], x[i0 + 7]
    i, stop = i0 + 8, i0 + n - n % 8
    while i < stop:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < i0 + n:
        res += x[i]
        i += 1
    return res


@jit
def pairwise_sum(a, i0, n):
    """``a[i0:i0 + n].sum()`` of a float64 array by numpy's pairwise summation: the same
    additions in the same order, hence the same value bit for bit."""
    if n <= 128:
        return leaf_sum(a, i0, n)
    starts, sizes, prog = pairwise_plan(n)
    sums = np.empty(len(starts))
    for k in range(len(starts)):
        sums[k] = leaf_sum(a, i0 + starts[k], sizes[k])
    return run_plan(prog, sums)


@jit
def argsort_stable(keys):
    """Stable argsort (bottom-up merge sort) of ``keys (n,)`` (int64 or float64, no NaN)."""
    n = len(keys)
    idx = np.arange(n)
    tmp = np.empty(n, np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid, hi = min(lo + width, n), min(lo + 2 * width, n)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                if keys[idx[j]] < keys[idx[i]]:
                    tmp[k] = idx[j]
                    j += 1
                else:
                    tmp[k] = idx[i]
                    i += 1
                k += 1
            while i < mid:
                tmp[k] = idx[i]
                i += 1
                k += 1
            while j < hi:
                tmp[k] = idx[j]
                j += 1
                k += 1
        idx, tmp = tmp, idx
        width *= 2
    return idx


@jit(inline="always")
def first_index(a, n, value):
    """The first ``j < n`` with ``a[j] == value``, or -1 (a linear scan: the id lists it serves
    hold a handful of entries)."""
    for j in range(n):
        if a[j] == value:
            return j
    return -1
