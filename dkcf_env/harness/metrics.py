"""Tracking metrics over a whole sequence: CLEAR MOT, IDF1, GOSPA, NEES / NIS.

Every function takes ground truth and hypotheses (tracks) in "long" format, one row per
(frame, object) or (frame, track), the way MOT challenge files and TrackEval do:

* ``gt_frame (G,)`` int frame index in ``[0, n_frames)``, ``gt_ids (G,)`` int object ids,
  ``gt_pos (G, 2)`` positions in metres;
* ``hyp_frame (K,)``, ``hyp_ids (K,)``, ``hyp_pos (K, 2)`` likewise for the tracks, optionally
  ``hyp_cov (K, 2, 2)`` their position covariances (m^2).

Ids are unique within a frame; rows may come in any frame order (within a frame, the order of the
rows is the order in which py-motmetrics would be given them, which only matters for its
tie-breaking). Distances are Euclidean in metres.

CLEAR MOT and IDF1 reproduce py-motmetrics 1.4 (``MOTAccumulator`` + ``metrics.compute``) exactly:
the same events, counts and definitions, with the Hungarian step solved like motmetrics' ``scipy``
solver (so even exact ties are broken the same way). The frame-by-frame dependency of CLEAR
matching is confined to frames whose candidate pairs are ambiguous (a track or an object within
the threshold of two partners); every other frame is matched in one vectorised pass.

:func:`score` turns a :class:`dkcf_env.harness.recording.Recording` into one row per (robot, view).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import cached_property

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import gammaincinv

from trackers.numerics.jit import jit
from trackers.perception.association import solve_lsap

#: Default match threshold (m). A correct track of a lidar-tracked cylinder (radius 0.2 m in the
#: paper scenario) is off by the centroid bias of a one-sided scan (up to the radius) plus the
#: robot's localisation drift (tens of cm); two of the paper's objects come within 1 m of each
#: other in about 5 % of the frames. So 1 m accepts the former while rarely letting a track
#: match a neighbouring object. It is also the middle centre-distance threshold of the nuScenes
#: detection benchmark (0.5, 1, 2, 4 m). A pair matches when d <= threshold.
DEFAULT_THRESHOLD = 1.0

GT_SETS = ("all", "robot", "team")


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ClearMot:
    """CLEAR MOT of one sequence, as py-motmetrics defines every quantity.

    Attributes:
        mota: 1 - (fn + idsw + fp) / gt (nan or -inf when gt == 0, as motmetrics).
        motp: mean Euclidean distance (m) of the matched pairs (motmetrics' convention: a
            distance, lower is better; nan without matches).
        gt, n_hyp: number of ground-truth rows and of track rows.
        n_matches: matched rows (motmetrics' MATCH + SWITCH events).
        fp, fn, idsw: false positives, misses, identity switches.
        frag: fragmentations (tracked -> missed transitions inside an object's tracked span).
        mt, pt, ml: objects tracked >= 80 %, in [20 %, 80 %), < 20 % of their frames.
        n_objects: distinct ground-truth ids.
        match: (G,) index of the hypothesis row matched to each gt row (input order), -1 if missed.
        dist: (G,) matched distance (m), nan if missed.
        switch: (G,) True where the match is an identity switch.
    """

    mota: float
    motp: float
    gt: int
    n_hyp: int
    n_matches: int
    fp: int
    fn: int
    idsw: int
    frag: int
    mt: int
    pt: int
    ml: int
    n_objects: int
    match: np.ndarray
    dist: np.ndarray
    switch: np.ndarray


@dataclass(frozen=True)
class IdScores:
    """Identity measures (Ristani et al. 2016) from the global min-cost id assignment.

    Attributes: idtp, idfp, idfn counts; idf1 = 2 idtp / (gt + n_hyp), idp = idtp / (idtp + idfp),
    idr = idtp / (idtp + idfn) (nan on 0 / 0, as motmetrics).
    """

    idf1: float
    idp: float
    idr: float
    idtp: int
    idfp: int
    idfn: int


@dataclass(frozen=True)
class Gospa:
    """GOSPA (Rahmathullah et al. 2017, alpha = 2) per frame.

    Attributes:
        c: cut-off distance (m); p: exponent.
        distance: (T,) per-frame GOSPA distance (m) = (loc + missed + false) ** (1 / p).
        loc: (T,) sum of d^p over assigned pairs (d < c) (m^p).
        missed: (T,) c^p / 2 times the number of unassigned ground-truth points (m^p).
        false: (T,) c^p / 2 times the number of unassigned estimates (m^p).
        n_assigned, n_missed, n_false: (T,) int counts behind those parts.
    """

    c: float
    p: float
    distance: np.ndarray
    loc: np.ndarray
    missed: np.ndarray
    false: np.ndarray
    n_assigned: np.ndarray
    n_missed: np.ndarray
    n_false: np.ndarray

    @property
    def mean(self) -> float:
        """Mean per-frame GOSPA distance (m); nan for an empty sequence."""
        return float(self.distance.mean()) if len(self.distance) else float("nan")

    @property
    def total(self) -> float:
        """Sum of the per-frame GOSPA distances (m)."""
        return float(self.distance.sum())


# ----------------------------------------------------------------------------- helpers
def _divide(a: float, b: float) -> float:
    """a / b with motmetrics' quiet_divide semantics (x/0 -> +-inf, 0/0 -> nan), no warning."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.true_divide(np.float64(a), np.float64(b)))


def _check_rows(name: str, frame, ids, pos, n_frames: int) -> tuple[np.ndarray, ...]:
    frame = np.asarray(frame)
    pos = np.asarray(pos, dtype=np.float64)
    if frame.ndim != 1:
        raise ValueError(f"{name}_frame must be 1-d, got shape {frame.shape}")
    n = len(frame)
    if n == 0 and pos.size == 0:
        pos = pos.reshape(0, 2)
    if n and not np.issubdtype(frame.dtype, np.integer) and np.any(frame != np.round(frame)):
        raise ValueError(f"{name}_frame must hold integers")
    frame = frame.astype(np.int64)
    if ids is None:  # points without identities (GOSPA)
        ids = np.arange(n)
    ids = np.asarray(ids)
    if n and not np.issubdtype(ids.dtype, np.integer) and np.any(ids != np.round(ids)):
        raise ValueError(f"{name}_ids must hold integers")
    ids = ids.astype(np.int64).reshape(-1)
    if ids.shape != (n,):
        raise ValueError(f"{name}_ids must have shape ({n},), got {ids.shape}")
    if pos.shape != (n, 2):
        raise ValueError(f"{name}_pos must have shape ({n}, 2), got {pos.shape}")
    if n and (frame.min() < 0 or frame.max() >= n_frames):
        raise ValueError(
            f"{name}_frame values must lie in [0, {n_frames}), got [{frame.min()}, {frame.max()}]"
        )
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{name}_pos must be finite")
    if n > 1:
        span = int(ids.max()) - int(ids.min()) + 1
        if span * (n_frames + 1) < 2**62:  # one sort of a combined key is cheaper than lexsort
            key = np.sort(frame * span + (ids - ids.min()))
            dup = np.flatnonzero(np.diff(key) == 0)
            if len(dup):
                k = int(key[dup[0]])
                raise ValueError(f"{name}_ids: id {k % span + int(ids.min())} appears twice in "
                                 f"frame {k // span}")  # fmt: skip
        else:
            o = np.lexsort((ids, frame))
            dup = np.flatnonzero((np.diff(frame[o]) == 0) & (np.diff(ids[o]) == 0))
            if len(dup):
                raise ValueError(f"{name}_ids: id {ids[o][dup[0]]} appears twice in "
                                 f"frame {frame[o][dup[0]]}")  # fmt: skip
    return frame, ids, pos


def _check_n_frames(n_frames) -> int:
    if int(n_frames) != n_frames or n_frames < 0:
        raise ValueError(f"n_frames must be a non-negative integer, got {n_frames!r}")
    return int(n_frames)


def _group_start(frame_sorted: np.ndarray, n_frames: int) -> np.ndarray:
    """(n_frames + 1,) start of each frame's rows in a frame-sorted array."""
    start = np.zeros(n_frames + 1, np.int64)
    np.cumsum(np.bincount(frame_sorted, minlength=n_frames), out=start[1:])
    return start


def _same_frame_pairs(a_frame, a_pos, b_start, b_pos):
    """All (a, b) row pairs of equal frame with their Euclidean distances.

    ``a`` rows in any order, ``b`` rows sorted by frame with ``b_start`` from :func:`_group_start`.
    Pairs come ordered by a row, then b row. Returns ``(ia, ib, d)``.
    """
    lo = b_start[a_frame]
    reps = b_start[a_frame + 1] - lo
    ia = np.repeat(np.arange(len(a_frame)), reps)
    ib = np.arange(int(reps.sum())) + np.repeat(lo - (np.cumsum(reps) - reps), reps)
    dx = a_pos[:, 0].take(ia) - b_pos[:, 0].take(ib)
    dy = a_pos[:, 1].take(ia) - b_pos[:, 1].take(ib)
    return ia, ib, np.sqrt(dx * dx + dy * dy)


def _ambiguous_frames(frame_g, frame_h, eg, eh, n_g, n_h, n_frames):
    """(n_frames,) True where some row has two or more candidate partners in ``(eg, eh)``."""
    bad = np.zeros(n_frames, bool)
    bad[frame_g[np.bincount(eg, minlength=n_g) >= 2]] = True
    bad[frame_h[np.bincount(eh, minlength=n_h) >= 2]] = True
    return bad


@dataclass(frozen=True)
class _Sequence:
    """Validated rows sorted by frame (stable, so within-frame order is the input order) and
    every same-frame (gt, hyp) pair with d <= radius, ordered by gt row then hyp row.

    ``go``/``ho`` map sorted rows back to input rows; ``eg``/``eh`` index the sorted rows.
    """

    n_frames: int
    go: np.ndarray
    ho: np.ndarray
    gf: np.ndarray
    gi: np.ndarray
    gp: np.ndarray
    hf: np.ndarray
    hi: np.ndarray
    hp: np.ndarray
    g_start: np.ndarray
    h_start: np.ndarray
    eg: np.ndarray
    eh: np.ndarray
    ed: np.ndarray

    @cached_property
    def obj_code(self) -> tuple[np.ndarray, np.ndarray]:
        """``(codes, code)``: the distinct object ids and each sorted gt row's index into them
        (``np.unique(gi, return_inverse=True)``, shared by CLEAR MOT and IDF1)."""
        return np.unique(self.gi, return_inverse=True)


def _prepare(gt_frame, gt_ids, gt_pos, hyp_frame, hyp_ids, hyp_pos, n_frames, radius) -> _Sequence:
    n_frames = _check_n_frames(n_frames)
    gf, gi, gp = _check_rows("gt", gt_frame, gt_ids, gt_pos, n_frames)
    hf, hi, hp = _check_rows("hyp", hyp_frame, hyp_ids, hyp_pos, n_frames)
    go = np.argsort(gf, kind="stable")
    ho = np.argsort(hf, kind="stable")
    # take: the fancy index gf[go] etc., several times faster on (n, 2) rows.
    gf, gi, gp = gf.take(go), gi.take(go), gp.take(go, axis=0)
    hf, hi, hp = hf.take(ho), hi.take(ho), hp.take(ho, axis=0)
    h_start = _group_start(hf, n_frames)
    eg, eh, ed = _same_frame_pairs(gf, gp, h_start, hp)
    keep = np.flatnonzero(ed <= radius)
    return _Sequence(n_frames, go, ho, gf, gi, gp, hf, hi, hp, _group_start(gf, n_frames),
                     h_start, eg.take(keep), eh.take(keep), ed.take(keep))


def _check_threshold(threshold) -> float:
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"threshold must be a finite distance >= 0 m, got {threshold!r}")
    return float(threshold)


def _check_gospa(c, p) -> tuple[float, float]:
    if not (np.isfinite(c) and c > 0):
        raise ValueError(f"gospa c must be a positive distance (m), got {c!r}")
    if not (np.isfinite(p) and p >= 1):
        raise ValueError(f"gospa p must be >= 1, got {p!r}")
    return float(c), float(p)


# ----------------------------------------------------------------------------- CLEAR MOT
def clear_mot(
    gt_frame,
    gt_ids,
    gt_pos,
    hyp_frame,
    hyp_ids,
    hyp_pos,
    n_frames: int,
    threshold: float = DEFAULT_THRESHOLD,
) -> ClearMot:
    """CLEAR MOT exactly as py-motmetrics' MOTAccumulator computes it.

    A pair may match when its distance is <= ``threshold`` (m). Per frame, in order: an object
    keeps the hypothesis it was last matched to (ever, not only in the previous frame) if that
    hypothesis is present, unclaimed and within the threshold (objects visited in row order);
    the rest are paired by a maximum-cardinality, minimum-distance assignment, a pair counting
    as an identity switch when the object was last matched to another hypothesis id; unpaired
    objects are misses, unpaired hypotheses false positives. Fragmentations, MT/PT/ML and MOTP
    follow ``motmetrics.metrics``.
    """
    threshold = _check_threshold(threshold)
    seq = _prepare(gt_frame, gt_ids, gt_pos, hyp_frame, hyp_ids, hyp_pos, n_frames, threshold)
    return _clear_mot(seq, threshold)


def _clear_mot(seq: _Sequence, threshold: float) -> ClearMot:
    n_frames, go, ho = seq.n_frames, seq.go, seq.ho
    gfs, his, hfs = seq.gf, seq.hi, seq.hf
    g_start, h_start = seq.g_start, seq.h_start
    G, K = len(gfs), len(hfs)
    codes, gcode = seq.obj_code
    n_obj = len(codes)

    keep = seq.ed <= threshold
    eg, eh, ed = seq.eg[keep], seq.eh[keep], seq.ed[keep]
    ef = gfs[eg]

    match = np.full(G, -1, np.int64)  # hyp row (sorted order) matched to each sorted gt row
    dist = np.full(G, np.nan)
    bad = _ambiguous_frames(gfs, hfs, eg, eh, G, K, n_frames)
    forced = ~bad[ef]
    # Unambiguous frames: every candidate pair is disjoint from the others, so both
    # motmetrics steps end up matching all of them whatever the history.
    match[eg[forced]] = eh[forced]
    dist[eg[forced]] = ed[forced]

    if np.any(bad):
        _match_frames(eg, eh, ed, ef, bad, gcode, his, g_start, h_start, n_obj, match, dist)

    matched = match >= 0
    n_matches = int(matched.sum())
    # Identity switch: the object's previous match (in any earlier frame) had another hyp id.
    # Rows are frame-sorted and an object has one row per frame, so a stable sort by object
    # orders them by (object, frame).
    mrows = np.flatnonzero(matched)
    mrows = mrows[_stable_order(gcode[mrows], n_obj)]
    mh = his[match[mrows]]
    same_obj = gcode[mrows][1:] == gcode[mrows][:-1]
    sw_sorted = np.zeros(len(mrows), bool)
    sw_sorted[1:] = same_obj & (mh[1:] != mh[:-1])
    switch = np.zeros(G, bool)
    switch[mrows] = sw_sorted

    # Per object over its frames (rows sorted by object, then frame).
    orows = _stable_order(gcode, n_obj)
    ocode = gcode[orows]
    miss = ~matched[orows]
    total = np.bincount(gcode, minlength=n_obj)
    tracked = np.bincount(gcode[matched], minlength=n_obj)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = tracked / total
    # Fragmentation: a miss right after a tracked row of the same object, followed later by
    # another tracked row of that object.
    pos_in_seq = np.arange(G)
    last_tracked = np.full(n_obj, -1, np.int64)
    np.maximum.at(last_tracked, ocode[~miss], pos_in_seq[~miss])
    starts = np.zeros(G, bool)
    starts[1:] = miss[1:] & ~miss[:-1] & (ocode[1:] == ocode[:-1])
    frag = int(np.count_nonzero(starts & (pos_in_seq < last_tracked[ocode])))

    fn = G - n_matches
    fp = K - n_matches
    idsw = int(switch.sum())

    match_in = np.full(G, -1, np.int64)
    match_in[go[matched]] = ho[match[matched]]
    dist_in = np.empty(G)
    dist_in[go] = dist
    switch_in = np.empty(G, bool)
    switch_in[go] = switch
    return ClearMot(
        mota=1.0 - _divide(fn + idsw + fp, G),
        motp=_divide(float(np.sum(dist[matched])), n_matches),
        gt=G,
        n_hyp=K,
        n_matches=n_matches,
        fp=fp,
        fn=fn,
        idsw=idsw,
        frag=frag,
        mt=int(np.count_nonzero(ratio >= 0.8)),
        pt=int(np.count_nonzero((ratio >= 0.2) & (ratio < 0.8))),
        ml=int(np.count_nonzero(ratio < 0.2)),
        n_objects=n_obj,
        match=match_in,
        dist=dist_in,
        switch=switch_in,
    )


def _stable_order(code, n_codes):
    """``np.argsort(code, kind="stable")`` for codes in [0, n_codes), on the narrowest unsigned
    dtype that holds them (numpy radix-sorts 8- and 16-bit keys, much faster than int64)."""
    if n_codes <= 1 << 8:
        code = code.astype(np.uint8)
    elif n_codes <= 1 << 16:
        code = code.astype(np.uint16)
    return np.argsort(code, kind="stable")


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


# ----------------------------------------------------------------------------- IDF1
def id_scores(
    gt_frame,
    gt_ids,
    gt_pos,
    hyp_frame,
    hyp_ids,
    hyp_pos,
    n_frames: int,
    threshold: float = DEFAULT_THRESHOLD,
) -> IdScores:
    """IDF1, IDP, IDR with IDTP / IDFP / IDFN as py-motmetrics computes them.

    A (object id, track id) pair earns one true positive for every frame in which both exist
    within ``threshold`` (m) of each other; the one-to-one id assignment over the whole sequence
    maximises the total (motmetrics' min-cost formulation: cost = fp + fn of the pairing).
    """
    threshold = _check_threshold(threshold)
    seq = _prepare(gt_frame, gt_ids, gt_pos, hyp_frame, hyp_ids, hyp_pos, n_frames, threshold)
    return _id_scores(seq, threshold)


def _id_scores(seq: _Sequence, threshold: float) -> IdScores:
    G, K = len(seq.gf), len(seq.hf)
    keep = seq.ed <= threshold
    idtp = 0
    if np.any(keep):
        ocode = seq.obj_code[1][seq.eg[keep]]
        hcodes, hcode = np.unique(seq.hi[seq.eh[keep]], return_inverse=True)
        n_o = int(ocode.max()) + 1
        tp = np.bincount(ocode * len(hcodes) + hcode, minlength=n_o * len(hcodes))
        tp = tp.reshape(n_o, len(hcodes))
        r, c = linear_sum_assignment(tp, maximize=True)
        idtp = int(tp[r, c].sum())
    idfn, idfp = G - idtp, K - idtp
    return IdScores(
        idf1=_divide(2 * idtp, G + K),
        idp=_divide(idtp, idtp + idfp),
        idr=_divide(idtp, idtp + idfn),
        idtp=idtp,
        idfp=idfp,
        idfn=idfn,
    )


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


def gospa(
    gt_frame,
    gt_pos,
    hyp_frame,
    hyp_pos,
    n_frames: int,
    c: float = DEFAULT_THRESHOLD,
    p: float = 2.0,
) -> Gospa:
    """Per-frame GOSPA with alpha = 2 (Rahmathullah, Garcia-Fernandez, Svensson 2017).

    d(X, Y) = (min over partial assignments g of sum_{(i,j) in g} d(x_i, y_j)^p
    + c^p / 2 (|X| + |Y| - 2 |g|)) ** (1 / p), with pairs at d >= c never worth assigning
    (they count as one miss plus one false estimate). Ids are irrelevant. ``c`` (m) defaults to
    the CLEAR match threshold, so a track that is too far to match counts as missed + false in
    both; ``p`` = 2 makes the localisation part a sum of squared errors.
    """
    c, p = _check_gospa(c, p)
    return _gospa(_prepare(gt_frame, None, gt_pos, hyp_frame, None, hyp_pos, n_frames, c), c, p)


def _gospa(seq: _Sequence, c: float, p: float) -> Gospa:
    n_frames, gfr, hfs = seq.n_frames, seq.gf, seq.hf
    keep = seq.ed < c
    eg, eh = seq.eg[keep], seq.eh[keep]
    ef = gfr[eg]
    edp = seq.ed[keep] ** p

    n_gt = np.bincount(gfr, minlength=n_frames)
    n_hyp = np.bincount(hfs, minlength=n_frames)
    loc = np.zeros(n_frames)
    n_assigned = np.zeros(n_frames, np.int64)
    bad = _ambiguous_frames(gfr, hfs, eg, eh, len(gfr), len(hfs), n_frames)
    forced = ~bad[ef]
    # Disjoint candidate pairs are all assigned: each costs d^p < c^p, the price of leaving both.
    np.add.at(loc, ef[forced], edp[forced])
    n_assigned += np.bincount(ef[forced], minlength=n_frames)
    amb = ~forced
    if np.any(amb):
        a_loc, a_n = _gospa_blocks(ef[amb], eg[amb], eh[amb], edp[amb], c**p, n_frames)
        loc += a_loc
        n_assigned += a_n
    n_missed = n_gt - n_assigned
    n_false = n_hyp - n_assigned
    half = float(c) ** p / 2.0
    missed = half * n_missed
    false = half * n_false
    return Gospa(
        c=float(c),
        p=float(p),
        distance=(loc + missed + false) ** (1.0 / p),
        loc=loc,
        missed=missed,
        false=false,
        n_assigned=n_assigned,
        n_missed=n_missed,
        n_false=n_false,
    )


# ----------------------------------------------------------------------------- NEES / NIS
def nees(err, cov) -> np.ndarray:
    """Normalised estimation error squared e^T C^-1 e of each row.

    ``err (n, d)`` estimate minus truth, ``cov (n, d, d)`` the estimator's covariance (its
    symmetric part is used; it must be positive definite, else ValueError naming the row). Each
    value is chi-square with d degrees of freedom when the estimator is consistent.
    """
    err = np.asarray(err, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    if err.ndim != 2 or cov.shape != err.shape + (err.shape[1],):
        raise ValueError(f"nees: err (n, d) and cov (n, d, d) expected, got {err.shape}, {cov.shape}")
    if len(err) == 0:
        return np.zeros(0)
    if not (np.all(np.isfinite(err)) and np.all(np.isfinite(cov))):
        raise ValueError("nees: err and cov must be finite")
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    if err.shape[1] == 2:  # closed form, the hot case (2-d positions)
        a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
        det = a * c - b * b
        bad = np.flatnonzero((a <= 0) | (det <= 0))
        if len(bad):
            raise ValueError(f"nees: covariance {bad[0]} is not positive definite")
        e0, e1 = err[:, 0], err[:, 1]
        return (c * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / det
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        bad = [i for i in range(len(cov)) if np.any(np.linalg.eigvalsh(cov[i]) <= 0)]
        raise ValueError(
            f"nees: covariance {bad[0] if bad else '?'} is not positive definite"
        ) from None
    w = np.linalg.solve(L, err[:, :, None])[:, :, 0]
    return np.einsum("ij,ij->i", w, w)


def nis(innovation, S) -> np.ndarray:
    """Normalised innovation squared nu^T S^-1 nu of each row (``innovation (n, k)``, ``S (n, k, k)``
    the innovation covariance H P H^T + R); chi-square with k dof for a consistent filter."""
    return nees(innovation, S)


def chi2_bounds(dof: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ``confidence`` interval of the mean of ``n`` independent chi-square(dof) values.

    n times that mean is chi-square(n dof), so the bounds are chi2.ppf((1 -+ confidence) / 2,
    n dof) / n (Bar-Shalom, Li, Kirubarajan 2001, sec. 5.4). Returns (nan, nan) for n == 0.
    """
    if int(dof) != dof or dof < 1:
        raise ValueError(f"chi2_bounds: dof must be a positive integer, got {dof!r}")
    if int(n) != n or n < 0:
        raise ValueError(f"chi2_bounds: n must be a non-negative integer, got {n!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"chi2_bounds: confidence must lie in (0, 1), got {confidence!r}")
    if n == 0:
        return float("nan"), float("nan")
    a = (1.0 - confidence) / 2.0
    # chi2.ppf(q, k) is 2 gammaincinv(k / 2, q) (scipy's own formula); called directly it skips
    # ~0.1 ms of scipy.stats argument handling per call.
    lo, hi = 2 * gammaincinv(int(n) * int(dof) / 2, np.array([a, 1.0 - a])) / n
    return float(lo), float(hi)


# ----------------------------------------------------------------------------- one sequence
@dataclass(frozen=True)
class ScoreOptions:
    """How :func:`score` scores a recording.

    Attributes:
        threshold: CLEAR / IDF1 match distance (m); see :data:`DEFAULT_THRESHOLD`.
        gt_set: which objects count as ground truth each frame: "all" (default) every object in
            the arena, so local and global views and all variants face the same truth and an
            object a robot never saw is a miss that cooperation can recover, as in the paper's
            MOTA; "robot" only those visible to the scored robot at that frame; "team" those
            visible to any robot.
        gospa_c: GOSPA cut-off (m), default the match threshold.
        gospa_p: GOSPA exponent (2: squared errors).
        confidence: two-sided level of the NEES chi-square bounds.
        views: the track views scored for every robot.
        robot_ignore_radius: teammate robots are distractors, as MOTChallenge treats objects
            outside the evaluated class: each robot's lidar sees the other robots, which are
            real moving objects but not among the ground-truth objects, so a track within this
            distance (m) of another robot's true position (and not within ``threshold`` of a
            ground-truth object) is removed before scoring instead of counting as a false
            positive. Default 0.7 (robot radius plus a localisation margin); 0 disables it.
    """

    threshold: float = DEFAULT_THRESHOLD
    gt_set: str = "all"
    gospa_c: float = DEFAULT_THRESHOLD
    gospa_p: float = 2.0
    confidence: float = 0.95
    views: tuple[str, ...] = ("local", "global")
    robot_ignore_radius: float = 0.7

    def __post_init__(self) -> None:
        if not (np.isfinite(self.robot_ignore_radius) and self.robot_ignore_radius >= 0):
            raise ValueError(
                f"ScoreOptions.robot_ignore_radius must be >= 0 m, got {self.robot_ignore_radius!r}"
            )
        if not (np.isfinite(self.threshold) and self.threshold >= 0):
            raise ValueError(f"ScoreOptions.threshold must be >= 0 m, got {self.threshold!r}")
        if self.gt_set not in GT_SETS:
            raise ValueError(f"ScoreOptions.gt_set must be one of {GT_SETS}, got {self.gt_set!r}")
        if not (np.isfinite(self.gospa_c) and self.gospa_c > 0):
            raise ValueError(f"ScoreOptions.gospa_c must be > 0 m, got {self.gospa_c!r}")
        if not (np.isfinite(self.gospa_p) and self.gospa_p >= 1):
            raise ValueError(f"ScoreOptions.gospa_p must be >= 1, got {self.gospa_p!r}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"ScoreOptions.confidence must lie in (0, 1), got {self.confidence!r}")
        object.__setattr__(self, "views", tuple(self.views))


def score_sequence(
    gt_frame,
    gt_ids,
    gt_pos,
    hyp_frame,
    hyp_ids,
    hyp_pos,
    n_frames: int,
    hyp_cov=None,
    options: ScoreOptions | None = None,
) -> dict[str, float | int]:
    """All metrics of one sequence as a flat dict of Python numbers.

    Keys: mota, motp, idf1, idp, idr, idsw, fp, fn, gt, n_hyp, n_matches, frag, mt, pt, ml,
    n_objects, idtp, idfp, idfn, gospa (mean per-frame GOSPA, m), gospa_loc / gospa_missed /
    gospa_false (mean per-frame parts, m^p; they sum to the mean of gospa^p), nees (mean 2-dof
    position NEES of the CLEAR matches, nan without ``hyp_cov`` or matches), nees_lo / nees_hi
    (its chi-square bounds for n_matches samples; matches of one track are correlated in time,
    so read them as a yardstick, not a test).
    """
    o = options or ScoreOptions()
    seq = _prepare(gt_frame, gt_ids, gt_pos, hyp_frame, hyp_ids, hyp_pos, n_frames,
                   max(o.threshold, o.gospa_c))
    cm = _clear_mot(seq, o.threshold)
    ids = _id_scores(seq, o.threshold)
    gs = _gospa(seq, o.gospa_c, o.gospa_p)
    nees_mean, lo, hi = float("nan"), float("nan"), float("nan")
    if hyp_cov is not None:
        hyp_cov = np.asarray(hyp_cov, dtype=np.float64)
        if hyp_cov.shape != (cm.n_hyp, 2, 2):
            raise ValueError(f"hyp_cov must have shape ({cm.n_hyp}, 2, 2), got {hyp_cov.shape}")
        if cm.n_matches:
            m = np.flatnonzero(cm.match >= 0)
            j = cm.match.take(m)
            e = (np.asarray(hyp_pos, np.float64).take(j, axis=0)
                 - np.asarray(gt_pos, np.float64).take(m, axis=0))  # fmt: skip
            nees_mean = float(nees(e, hyp_cov.take(j, axis=0)).mean())
            lo, hi = chi2_bounds(2, cm.n_matches, o.confidence)
    T = len(gs.distance)
    mean = (lambda a: float(a.mean())) if T else (lambda a: float("nan"))
    return {
        "mota": cm.mota,
        "motp": cm.motp,
        "idf1": ids.idf1,
        "idp": ids.idp,
        "idr": ids.idr,
        "idsw": cm.idsw,
        "fp": cm.fp,
        "fn": cm.fn,
        "gt": cm.gt,
        "n_hyp": cm.n_hyp,
        "n_matches": cm.n_matches,
        "frag": cm.frag,
        "mt": cm.mt,
        "pt": cm.pt,
        "ml": cm.ml,
        "n_objects": cm.n_objects,
        "idtp": ids.idtp,
        "idfp": ids.idfp,
        "idfn": ids.idfn,
        "gospa": gs.mean,
        "gospa_loc": mean(gs.loc),
        "gospa_missed": mean(gs.missed),
        "gospa_false": mean(gs.false),
        "nees": nees_mean,
        "nees_lo": lo,
        "nees_hi": hi,
    }


# ----------------------------------------------------------------------------- recordings
def ground_truth(recording, agent: str, gt_set: str = "all"):
    """Ground truth of ``recording`` in long format for scoring robot ``agent``.

    Returns ``(frame (G,), ids (G,), pos (G, 2))`` in world coordinates, frame-major, object
    order within a frame as in ``recording.object_ids``. ``gt_set`` as in :class:`ScoreOptions`.
    Objects with a non-finite position at a frame are taken as absent there.
    """
    pos = np.asarray(recording.object_pos, np.float64)
    present = np.all(np.isfinite(pos), axis=-1)
    if gt_set == "robot":
        present &= np.asarray(recording.visible, bool)[:, recording.agents.index(agent)]
    elif gt_set == "team":
        present &= np.asarray(recording.visible, bool).any(axis=1)
    elif gt_set != "all":
        raise ValueError(f"gt_set must be one of {GT_SETS}, got {gt_set!r}")
    f, m = np.nonzero(present)
    return f, np.asarray(recording.object_ids, np.int64)[m], pos[f, m]


def _not_distractor(recording, agent: str, frame, pos, o: ScoreOptions, others=None) -> np.ndarray:
    """(K,) bool: track rows kept for scoring; False for rows on a teammate robot (within
    ``o.robot_ignore_radius`` of another robot's true position) that are not within
    ``o.threshold`` of any object (see :class:`ScoreOptions`). ``others`` (T, R - 1, 2), the
    teammates' true positions, may be passed in when already computed."""
    n = len(frame)
    if o.robot_ignore_radius <= 0 or n == 0 or len(recording.agents) < 2:
        return np.ones(n, bool)
    if others is None:
        others = _teammates(recording, agent)
    px, py = pos[:, 0], pos[:, 1]
    # min over partners of sqrt(dx^2 + dy^2) == sqrt of the min (sqrt is monotonic), the same
    # floats as np.linalg.norm; np.minimum propagates nan like .min().
    d2 = _min_sq_dist(px, py, others, frame)
    cand = np.flatnonzero(np.sqrt(d2) <= o.robot_ignore_radius)
    on_robot = np.zeros(n, bool)
    if len(cand):
        obj = np.asarray(recording.object_pos, np.float64)
        hit = np.ones(len(cand), bool)
        if obj.shape[1]:
            d_obj = np.sqrt(_min_sq_dist(px[cand], py[cand], obj, frame[cand]))
            hit = d_obj > o.threshold
        on_robot[cand[hit]] = True
    return ~on_robot


def _teammates(recording, agent: str) -> np.ndarray:
    """(T, R - 1, 2) true positions of the robots other than ``agent``."""
    me = recording.agent_index(agent)
    return np.delete(np.asarray(recording.true_pose, np.float64)[:, :, :2], me, axis=1)


def _min_sq_dist(px, py, pts, frame) -> np.ndarray:
    """(K,) min over j of (px - pts[frame, j, 0])^2 + (py - pts[frame, j, 1])^2 (nan if any is)."""
    best = None
    for j in range(pts.shape[1]):
        dx = px - pts[:, j, 0].take(frame)
        dy = py - pts[:, j, 1].take(frame)
        d2 = dx * dx + dy * dy
        best = d2 if best is None else np.minimum(best, d2)
    return best


def score(recording, options: ScoreOptions | None = None, **overrides) -> list[dict]:
    """One row of metrics per (robot, view) of a recording, robots in ``recording.agents`` order.

    Tracks are scored as the robot believes them: their map-frame positions are compared with the
    world-frame truth directly (map and world coincide at t = 0), so localisation drift costs the
    robot. ``overrides`` replace fields of ``options`` (e.g. ``threshold=0.5, gt_set="robot"``).
    Tracks on teammate robots are distractors (removed, counted in ``n_ignored``), see
    :class:`ScoreOptions`. Each row has ``robot``, ``view``, ``threshold``, ``gt_set``,
    ``n_ignored`` and the keys of :func:`score_sequence`. A (robot, view) absent from ``recording.tracks`` raises ValueError.
    """
    base = options or ScoreOptions()
    unknown = set(overrides) - {f.name for f in fields(ScoreOptions)}
    if unknown:
        raise ValueError(f"score: unknown option(s) {sorted(unknown)}")
    o = replace(base, **overrides)
    n_frames = len(recording.t)
    rows = []
    gt = None
    for agent in recording.agents:
        if gt is None or o.gt_set == "robot":  # "all" and "team" do not depend on the robot
            gt = ground_truth(recording, agent, o.gt_set)
        gf, gi, gp = gt
        others = _teammates(recording, agent) if len(recording.agents) > 1 else None
        for view in o.views:
            log = recording.tracks.get((agent, view))
            if log is None:
                raise ValueError(f"score: recording has no {view!r} tracks for {agent!r}")
            res = _score_log(recording, agent, view, log, gf, gi, gp, n_frames, o, others)
            rows.append({"robot": agent, "view": view, "threshold": o.threshold,
                         "gt_set": o.gt_set, **res})  # fmt: skip
    return rows


def _score_log(recording, agent, view, log, gf, gi, gp, n_frames, o, others) -> dict:
    """``n_ignored`` and the :func:`score_sequence` keys of one (robot, view) track log."""
    frame, ids = log.frame, log.ids
    x = np.asarray(log.x, np.float64)
    P = np.asarray(log.P, np.float64)
    pos = x[:, 0::2]  # [x, y] of the [x, vx, y, vy] state (a view)
    cov = P[:, 0::2, 0::2]
    keep = _not_distractor(recording, agent, frame, pos, o, others)
    n_ignored = int(len(keep) - np.count_nonzero(keep))
    if n_ignored:
        i = np.flatnonzero(keep)
        frame, ids = np.asarray(frame).take(i), np.asarray(ids).take(i)
        pos, cov = x.take(i, axis=0)[:, 0::2], P.take(i, axis=0)[:, 0::2, 0::2]
    res = {"n_ignored": n_ignored}
    try:
        res.update(score_sequence(gf, gi, gp, frame, ids, pos, n_frames, hyp_cov=cov, options=o))
    except ValueError as exc:
        raise ValueError(f"score: {agent} {view} tracks: {exc}") from exc
    return res
