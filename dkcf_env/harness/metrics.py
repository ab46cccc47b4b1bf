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

:mod:`dkcf_env.harness.scoring` applies them to a recording; the long-format rows are prepared in
:mod:`dkcf_env.harness.metrics_rows`, the compiled matching and GOSPA kernels live in
:mod:`dkcf_env.harness.metrics_kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import gammaincinv

from dkcf_env.harness.metrics_kernels import _gospa_blocks, _match_frames
from dkcf_env.harness.metrics_rows import (
    _ambiguous_frames,
    _check_gospa,
    _check_threshold,
    _divide,
    _prepare,
    _Sequence,
)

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
    """How :func:`dkcf_env.harness.scoring.score` scores a recording (and :func:`score_sequence` a
    sequence: its threshold, GOSPA and confidence fields).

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
