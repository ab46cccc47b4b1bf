"""The compiled kernels of :mod:`dkcf_env.harness.metrics`: py-motmetrics' two-step CLEAR
matching on the frames whose candidate pairs are ambiguous, and the optimal GOSPA assignment of
ambiguous frames (with numpy's summation order, so results equal numpy's bit for bit).

They take the candidate pairs that :func:`dkcf_env.harness.metrics_rows._prepare` builds; the
metric functions of :mod:`dkcf_env.harness.metrics` call them only on the ambiguous frames.
"""

from __future__ import annotations

import numpy as np

from trackers.numerics.jit import jit
from trackers.perception.association import solve_lsap


# ----------------------------------------------------------------------------- CLEAR MOT
@jit
def _match_frames(eg, eh, ed, ef, bad, gcode, his, g_start, h_start, n_obj, match, dist):
    """motmetrics' two-step matching on the ambiguous frames (fills match / dist there).

    ``eg, eh, ed, ef``: gt row, hyp row, distance and frame of every candidate pair (d <=
    threshold), ordered by gt row then hyp row (so by frame); ``bad`` (n_frames,) the ambiguous
    frames. Pairs of other frames are all matches (already in ``match``) and only update the
    state an object carries forward: its last match (frame, hyp id). In an ambiguous frame:
    1. each object, in row order, keeps the hyp id of its last match if a pair with it is
    within the threshold and that hyp row is unclaimed; 2. the remaining pairs (neither side
    taken) go to motmetrics' ``lsa_solve_scipy``: forbidden pairs cost ``2 r c + 1`` with
    ``c`` = max |d| + 1, ``r`` the smaller side of the frame's matrix, and :func:`solve_lsap`
    (scipy's algorithm, ties included) picks the assignment, of which the allowed pairs match.
    """
    last_f = np.full(n_obj, -1, np.int64)
    last_h = np.zeros(n_obj, np.int64)
    taken_g = np.full(len(match), -1, np.int64)  # frame in which a gt row was taken
    taken_h = np.full(len(his), -1, np.int64)
    cnt_h = np.zeros(len(his), np.int64)
    n_pairs = len(eg)
    p = 0
    while p < n_pairs:
        f = ef[p]
        if not bad[f]:
            obj = gcode[eg[p]]
            last_f[obj] = f
            last_h[obj] = his[eh[p]]
            p += 1
            continue
        q = p
        while q < n_pairs and ef[q] == f:
            q += 1
        # 1. keep previous correspondences still within the threshold (objects in row order).
        row = -1
        has_want = False
        want = 0
        for k in range(p, q):
            g, h = eg[k], eh[k]
            obj = gcode[g]
            if g != row:
                row = g
                has_want = last_f[obj] >= 0
                want = last_h[obj]
            if has_want and his[h] == want and taken_h[h] != f:
                taken_g[g] = f
                taken_h[h] = f
                match[g] = h
                dist[g] = ed[k]
                last_f[obj] = f
                last_h[obj] = his[h]
        # 2. assignment on the rest.
        n_rest = 0
        dup = False
        prev_g = -1
        for k in range(p, q):
            g, h = eg[k], eh[k]
            if taken_g[g] != f and taken_h[h] != f:
                n_rest += 1
                if g == prev_g:
                    dup = True
                prev_g = g
                cnt_h[h] += 1
                if cnt_h[h] > 1:
                    dup = True
        for k in range(p, q):
            cnt_h[eh[k]] = 0
        if n_rest == 0:
            p = q
            continue
        if not dup:
            for k in range(p, q):
                g, h = eg[k], eh[k]
                if taken_g[g] != f and taken_h[h] != f:
                    match[g] = h
                    dist[g] = ed[k]
                    last_f[gcode[g]] = f
                    last_h[gcode[g]] = his[h]
        else:
            gs, hs = g_start[f], h_start[f]
            nr, nc = g_start[f + 1] - gs, h_start[f + 1] - hs
            at = np.full((nr, nc), -1, np.int64)
            big = 0.0
            first = True
            for k in range(p, q):
                g, h = eg[k], eh[k]
                if taken_g[g] != f and taken_h[h] != f:
                    at[g - gs, h - hs] = k
                    a = abs(ed[k])
                    if first or a > big:
                        big = a
                        first = False
            c = big + 1
            forbidden = 2 * min(nr, nc) * c + 1
            costs = np.full((nr, nc), forbidden)
            for i in range(nr):
                for j in range(nc):
                    if at[i, j] >= 0:
                        costs[i, j] = ed[at[i, j]]
            rows, cols = solve_lsap(costs)
            for t in range(len(rows)):
                k = at[rows[t], cols[t]]
                if k >= 0:
                    g, h = eg[k], eh[k]
                    match[g] = h
                    dist[g] = ed[k]
                    last_f[gcode[g]] = f
                    last_h[gcode[g]] = his[h]
        p = q


# ----------------------------------------------------------------------------- GOSPA
#: Largest ambiguous GOSPA component solved by enumerating its permutations (5! = 120);
#: larger ones go to :func:`solve_lsap` (scipy's Hungarian algorithm).
_MAX_ENUMERATED_BLOCK = 5


@jit
def _reduce_sum(a, n):
    """``a[:n].sum()`` (n >= 1) in numpy's order (its pairwise sum): one by one below 8
    values, up to 128 8 running partial sums combined pairwise then the tail one by one,
    beyond that the two halves (the first a multiple of 8) summed so and added."""
    if n < 8:
        acc = a[0]
        for i in range(1, n):
            acc += a[i]
        return acc
    if n <= 128:
        r = a[:8].copy()
        i = 8
        while i <= n - 8:
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        acc = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            acc += a[i]
            i += 1
        return acc
    n2 = n // 2
    n2 -= n2 % 8
    return _reduce_sum(a, n2) + _reduce_sum(a[n2:], n - n2)


@jit
def _next_permutation(p) -> bool:
    """Advance ``p`` to the next permutation in lexicographic order (itertools' order for
    ``range(s)``); False after the last one."""
    n = len(p)
    i = n - 2
    while i >= 0 and p[i] >= p[i + 1]:
        i -= 1
    if i < 0:
        return False
    j = n - 1
    while p[j] <= p[i]:
        j -= 1
    p[i], p[j] = p[j], p[i]
    lo, hi = i + 1, n - 1
    while lo < hi:
        p[lo], p[hi] = p[hi], p[lo]
        lo += 1
        hi -= 1
    return True


@jit
def _gospa_blocks(af, ag, ah, adp, cp, n_frames):
    """Optimal GOSPA assignment of every ambiguous frame.

    ``af, ag, ah, adp``: frame, gt row, hyp row and d^p of the candidate pairs (d < c) of the
    ambiguous frames, ordered by gt row then hyp row. The pairs of a frame split into connected
    clusters (a gt point and the estimates within c of it, and so on), each solved on its own:
    padded to a square s x s with cost c^p (rows and columns in index order), which adds the
    same constant to every partial assignment, so the minimiser is GOSPA's. Up to
    ``_MAX_ENUMERATED_BLOCK`` the first permutation (itertools order) of least total wins,
    larger clusters go to :func:`solve_lsap`. Returns per frame (loc = sum of assigned d^p over
    the clusters in order of their first gt row, n_assigned).
    """
    frame_loc = np.zeros(n_frames)
    frame_n = np.zeros(n_frames, np.int64)
    n_pairs = len(af)
    p = 0
    while p < n_pairs:
        f = af[p]
        q = p
        while q < n_pairs and af[q] == f:
            q += 1
        # local rows (gt rows of the frame) and columns (hyp rows), offset from the smallest
        g0 = ag[p]
        nr = ag[q - 1] - g0 + 1
        h0 = ah[p]
        h1 = ah[p]
        for k in range(p, q):
            h0 = min(h0, ah[k])
            h1 = max(h1, ah[k])
        nv = nr + h1 - h0 + 1
        # union-find over rows (0..nr) and columns (nr..nv); a root is its cluster's smallest
        # node, so a row: the cluster's first gt row
        parent = np.arange(nv)
        used = np.zeros(nv, np.bool_)
        for k in range(p, q):
            a = ag[k] - g0
            b = nr + ah[k] - h0
            used[a] = True
            used[b] = True
            while parent[a] != a:
                a = parent[a]
            while parent[b] != b:
                b = parent[b]
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
        root = np.empty(nv, np.int64)
        for v in range(nv):
            r = v
            while parent[r] != r:
                r = parent[r]
            root[v] = r
        local = np.zeros(nv, np.int64)  # rank of a row / column within its cluster
        n_rows = np.zeros(nr, np.int64)  # per cluster root: its numbers of rows and columns
        n_cols = np.zeros(nr, np.int64)
        for v in range(nv):
            if used[v]:
                if v < nr:
                    local[v] = n_rows[root[v]]
                    n_rows[root[v]] += 1
                else:
                    local[v] = n_cols[root[v]]
                    n_cols[root[v]] += 1
        for r in range(nr):  # clusters in order of their first gt row
            if not used[r] or root[r] != r:
                continue
            s = max(n_rows[r], n_cols[r])
            cost = np.full((s, s), cp)
            for k in range(p, q):
                a = ag[k] - g0
                if root[a] == r:
                    cost[local[a], local[nr + ah[k] - h0]] = adp[k]
            chosen = np.empty(s)
            if s <= _MAX_ENUMERATED_BLOCK:
                perm = np.arange(s)
                trial = np.empty(s)
                best = np.inf
                first = True
                while True:
                    for i in range(s):
                        trial[i] = cost[i, perm[i]]
                    tot = _reduce_sum(trial, s)
                    if first or tot < best:
                        best = tot
                        first = False
                        chosen[:] = trial
                    if not _next_permutation(perm):
                        break
            else:
                rows, cols = solve_lsap(cost)
                for i in range(s):
                    chosen[rows[i]] = cost[rows[i], cols[i]]
            n_real = 0
            for i in range(s):
                if chosen[i] < cp:
                    n_real += 1
                else:
                    chosen[i] = 0.0
            frame_loc[f] += _reduce_sum(chosen, s)
            frame_n[f] += n_real
        p = q
    return frame_loc, frame_n

