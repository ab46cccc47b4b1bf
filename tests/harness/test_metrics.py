"""Metrics against independent truth: py-motmetrics, brute-force GOSPA, chi-square statistics."""

from __future__ import annotations

import itertools
import math

import motmetrics as mm
import numpy as np
import pytest
import synthetic
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist
from scipy.stats import chi2, norm

from dkcf_env.harness import metrics as M
from dkcf_env.harness import metrics_kernels as K
from dkcf_env.harness import scoring as S
from dkcf_env.harness.recording import DetectionLog, Recording, TrackLog

MM_METRICS = [
    "mota", "motp", "idf1", "idp", "idr", "idtp", "idfp", "idfn", "num_switches",
    "num_fragmentations", "mostly_tracked", "partially_tracked", "mostly_lost",
    "num_false_positives", "num_misses", "num_objects", "num_predictions", "num_detections",
    "num_unique_objects",
]
EXACT = {  # ours -> motmetrics, compared exactly
    "mota": "mota", "fp": "num_false_positives", "fn": "num_misses", "idsw": "num_switches",
    "frag": "num_fragmentations", "mt": "mostly_tracked", "pt": "partially_tracked",
    "ml": "mostly_lost", "gt": "num_objects", "n_hyp": "num_predictions",
    "n_matches": "num_detections", "n_objects": "num_unique_objects", "idtp": "idtp",
    "idfp": "idfp", "idfn": "idfn",
}
CLOSE = {"motp": "motp", "idf1": "idf1", "idp": "idp", "idr": "idr"}  # to 1e-9


# ----------------------------------------------------------------------------- reference
def motmetrics_reference(gf, gi, gp, hf, hi, hp, n_frames, threshold):
    """py-motmetrics on the same rows: one update per frame (rows in input order) with Euclidean
    distances, nan beyond the threshold (d <= threshold may pair, like norm2squared_matrix's
    max_d2 on squared distances). Returns (summary dict, matched {(frame, oid): (hid, is_switch)})."""
    acc = mm.MOTAccumulator()
    with mm.lap.set_default_solver("scipy"):
        for f in range(n_frames):
            gr, hr = np.flatnonzero(gf == f), np.flatnonzero(hf == f)
            d = cdist(gp[gr].reshape(-1, 2), hp[hr].reshape(-1, 2))
            d[d > threshold] = np.nan
            acc.update(gi[gr], hi[hr], d, frameid=f)
        summary = mm.metrics.create().compute(acc, metrics=MM_METRICS, name="x").iloc[0].to_dict()
    ev = acc.mot_events
    ev = ev[ev.Type.isin(["MATCH", "SWITCH"])]
    matched = {
        (int(f), int(o)): (int(h), t == "SWITCH")
        for (f, _), o, h, t in zip(ev.index, ev.OId, ev.HId, ev.Type)
    }
    return summary, matched


def ours(gf, gi, gp, hf, hi, hp, n_frames, threshold):
    cm = M.clear_mot(gf, gi, gp, hf, hi, hp, n_frames, threshold)
    ids = M.id_scores(gf, gi, gp, hf, hi, hp, n_frames, threshold)
    row = {k: getattr(cm, k) for k in ("mota", "motp", "fp", "fn", "idsw", "frag", "mt", "pt",
                                       "ml", "gt", "n_hyp", "n_matches", "n_objects")}
    row.update(idf1=ids.idf1, idp=ids.idp, idr=ids.idr, idtp=ids.idtp, idfp=ids.idfp,
               idfn=ids.idfn)
    matched = {
        (int(gf[g]), int(gi[g])): (int(hi[cm.match[g]]), bool(cm.switch[g]))
        for g in np.flatnonzero(cm.match >= 0)
    }
    assert np.all(cm.dist[cm.match >= 0] <= threshold)
    return row, matched


def assert_equal_to_motmetrics(gf, gi, gp, hf, hi, hp, n_frames, threshold=1.0):
    gf, gi, gp = np.asarray(gf, np.int64), np.asarray(gi, np.int64), np.asarray(gp, float)
    hf, hi, hp = np.asarray(hf, np.int64), np.asarray(hi, np.int64), np.asarray(hp, float)
    ref, ref_matched = motmetrics_reference(gf, gi, gp, hf, hi, hp, n_frames, threshold)
    row, matched = ours(gf, gi, gp, hf, hi, hp, n_frames, threshold)
    for k, r in EXACT.items():
        assert row[k] == ref[r] or (np.isnan(row[k]) and np.isnan(ref[r])), (k, row[k], ref[r])
    for k, r in CLOSE.items():
        if np.isnan(ref[r]):
            assert np.isnan(row[k]), (k, row[k])
        else:
            assert abs(row[k] - ref[r]) <= 1e-9, (k, row[k], ref[r])
    assert matched == ref_matched
    return row


# ----------------------------------------------------------------------------- generators
def random_sequence(rng: np.random.Generator, n_frames=80, n_obj=5, box=3.0, noise=0.45):
    """Objects with births, deaths and gaps random-walking in a small box (so they cross and
    crowd); per object a track that drops out, changes id, swaps id with another, plus ghosts
    (near-duplicates) and clutter; track noise of the order of the 1 m threshold."""
    alive = np.zeros((n_frames, n_obj), bool)
    for o in range(n_obj):
        for _ in range(rng.integers(1, 4)):
            a = rng.integers(0, n_frames)
            alive[a : a + rng.integers(1, n_frames // 2 + 2), o] = True
    pos = rng.uniform(0, box, (n_obj, 2)) + np.cumsum(rng.normal(0, 0.15, (n_frames, n_obj, 2)), 0)
    track_id = np.arange(n_obj) + 100
    next_id = 1000
    gf, gi, gp, hf, hi, hp = [], [], [], [], [], []
    for f in range(n_frames):
        if rng.random() < 0.1:  # swap two objects' track ids
            a, b = rng.choice(n_obj, 2, replace=False)
            track_id[[a, b]] = track_id[[b, a]]
        for o in range(n_obj):
            if not alive[f, o]:
                continue
            gf.append(f), gi.append(o), gp.append(pos[f, o])
            if rng.random() < 0.05:
                track_id[o], next_id = next_id, next_id + 1
            if rng.random() < 0.85:
                hf.append(f), hi.append(track_id[o])
                hp.append(pos[f, o] + rng.normal(0, noise, 2))
            if rng.random() < 0.08:  # ghost near the object
                hf.append(f), hi.append(next_id), hp.append(pos[f, o] + rng.normal(0, 0.5, 2))
                next_id += 1
        for _ in range(rng.poisson(0.4)):  # clutter, ids from a small pool so they persist
            cid = 5000 + int(rng.integers(0, 3))
            if cid not in [h for h, ff in zip(hi, hf) if ff == f]:
                hf.append(f), hi.append(cid), hp.append(rng.uniform(0, box, 2))
    gp = np.array(gp).reshape(-1, 2)
    hp = np.array(hp).reshape(-1, 2)
    # Rows in a random frame order (within-frame order is kept by both implementations).
    og, oh = rng.permutation(len(gf)), rng.permutation(len(hf))
    return (np.array(gf, np.int64)[og], np.array(gi, np.int64)[og], gp[og],
            np.array(hf, np.int64)[oh], np.array(hi, np.int64)[oh], hp[oh], n_frames)


def frames_strategy(coords):
    point = st.tuples(coords, coords)
    gt = st.lists(st.tuples(st.integers(0, 3), point), max_size=4, unique_by=lambda r: r[0])
    hyp = st.lists(st.tuples(st.integers(0, 5), point), max_size=5, unique_by=lambda r: r[0])
    return st.lists(st.tuples(gt, hyp), min_size=1, max_size=7)


def flatten(frames):
    gf, gi, gp, hf, hi, hp = [], [], [], [], [], []
    for f, (gt, hyp) in enumerate(frames):
        for i, p in gt:
            gf.append(f), gi.append(i), gp.append(p)
        for i, p in hyp:
            hf.append(f), hi.append(i), hp.append(p)
    return (gf, gi, np.array(gp, float).reshape(-1, 2), hf, hi,
            np.array(hp, float).reshape(-1, 2), len(frames))


# ----------------------------------------------------------------------------- CLEAR + IDF1
@pytest.mark.parametrize("seed", range(24))
def test_clear_and_idf1_equal_motmetrics_on_random_sequences(seed):
    rng = np.random.default_rng(seed)
    kw = [{}, {"box": 1.5, "noise": 0.6}, {"box": 8.0, "noise": 0.2}, {"n_obj": 2, "noise": 0.8}]
    seq = random_sequence(rng, **kw[seed % 4])
    row = assert_equal_to_motmetrics(*seq, threshold=1.0)
    assert row["gt"] > 0


def test_random_sequences_exercise_every_event():
    """The generator above really produces switches, fragmentations, FP/FN and ambiguity."""
    tot = {"idsw": 0, "frag": 0, "fp": 0, "fn": 0, "pt": 0}
    amb = 0
    for seed in range(24):
        gf, gi, gp, hf, hi, hp, T = random_sequence(np.random.default_rng(seed))
        row, _ = ours(gf, gi, gp, hf, hi, hp, T, 1.0)
        for k in tot:
            tot[k] += row[k]
        ia, ib = np.nonzero((gf[:, None] == hf[None]) & (cdist(gp, hp) <= 1.0))
        amb += len(set(ia.tolist())) < len(ia) or len(set(ib.tolist())) < len(ib)
    assert all(v > 0 for v in tot.values()), tot
    assert amb > 0


@pytest.mark.parametrize("threshold", [0.3, 2.5])
def test_equal_motmetrics_other_thresholds(threshold):
    for seed in range(3):
        seq = random_sequence(np.random.default_rng(100 + seed))
        assert_equal_to_motmetrics(*seq, threshold=threshold)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames_strategy(st.integers(0, 6).map(lambda k: 0.5 * k)))
def test_equal_motmetrics_grid_ties_and_exact_threshold(frames):
    """Half-metre grid: exact ties in the assignment and distances exactly at the threshold."""
    assert_equal_to_motmetrics(*flatten(frames), threshold=1.0)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames_strategy(st.floats(-2, 2, allow_nan=False, allow_infinity=False)))
def test_equal_motmetrics_hypothesis_floats(frames):
    assert_equal_to_motmetrics(*flatten(frames), threshold=1.0)


def test_handmade_switch_fragment_and_stale_correspondence():
    # Frame 0: o1-h10, o2-h11. Frame 1: o1 missed (fragment), h10 moves to o2's side while h11
    # stays: o2 keeps h11. Frame 2: o1 back on h12 -> switch. Frame 3: o1 near h10 again, its
    # last match is h12 which is absent: Hungarian -> switch back. Empty frame 4.
    gf = [0, 0, 1, 1, 2, 2, 3, 3]
    gi = [1, 2, 1, 2, 1, 2, 1, 2]
    gp = [[0, 0], [5, 0], [0, 0], [5, 0], [0, 0], [5, 0], [0, 0], [5, 0]]
    hf = [0, 0, 1, 1, 2, 2, 3, 3]
    hi = [10, 11, 10, 11, 12, 11, 10, 11]
    hp = [[0.1, 0], [5.2, 0], [4.5, 0], [5.1, 0], [0.3, 0], [5, 0.1], [0.2, 0], [5, 0.2]]
    row = assert_equal_to_motmetrics(gf, gi, gp, hf, hi, hp, 5, 1.0)
    assert (row["fn"], row["fp"], row["idsw"], row["frag"]) == (1, 1, 2, 1)
    assert row["mota"] == 1 - 4 / 8


def test_empty_sequences_follow_motmetrics_conventions():
    e2 = np.zeros((0, 2))
    assert_equal_to_motmetrics([], [], e2, [], [], e2, 3)  # nothing at all: nan
    assert_equal_to_motmetrics([], [], e2, [0, 2], [4, 4], [[0, 0], [1, 1]], 3)  # -inf
    row = assert_equal_to_motmetrics([0, 1], [7, 7], [[0, 0], [1, 1]], [], [], e2, 3)
    assert row["mota"] == 0.0 and row["ml"] == 1


def test_bad_input_raises_value_error_naming_the_field():
    p = np.zeros((2, 2))
    with pytest.raises(ValueError, match="gt_ids: id 3 appears twice in frame 0"):
        M.clear_mot([0, 0], [3, 3], p, [], [], np.zeros((0, 2)), 1)
    with pytest.raises(ValueError, match=r"hyp_frame values must lie in \[0, 2\)"):
        M.clear_mot([0], [1], p[:1], [2], [1], p[:1], 2)
    with pytest.raises(ValueError, match="hyp_pos must be finite"):
        M.id_scores([0], [1], p[:1], [0], [1], [[np.nan, 0.0]], 1)
    with pytest.raises(ValueError, match="gt_pos must have shape"):
        M.gospa([0, 0], np.zeros((2, 3)), [], np.zeros((0, 2)), 1)
    with pytest.raises(ValueError, match="threshold"):
        M.clear_mot([0], [1], p[:1], [0], [1], p[:1], 1, threshold=-1.0)
    with pytest.raises(ValueError, match="gt_set"):
        M.ScoreOptions(gt_set="visible")


# ----------------------------------------------------------------------------- GOSPA
def gospa_brute_force(X, Y, c, p):
    """GOSPA (alpha = 2) of one frame by its two definitions, over all permutations:
    the cut-off form min_pi sum min(d, c)^p + c^p / 2 (|Y| - |X|) (|X| <= |Y|), and the
    partial-assignment form, which also gives the parts. Returns (distance, loc, n_missed, n_false).
    """
    n, m = len(X), len(Y)
    D = cdist(np.reshape(X, (-1, 2)), np.reshape(Y, (-1, 2)))
    if n > m:
        perms = ((D.T, pi) for pi in itertools.permutations(range(n), m))
    else:
        perms = ((D, pi) for pi in itertools.permutations(range(m), n))
    best_cut = min(
        sum(min(Dm[i, j], c) ** p for i, j in enumerate(pi)) + c**p / 2 * abs(m - n)
        for Dm, pi in perms
    ) if min(n, m) else c**p / 2 * (n + m)
    best = (np.inf, 0.0, 0)
    for k in range(min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                loc = sum(D[i, j] ** p for i, j in zip(rows, cols))
                total = loc + c**p / 2 * (n + m - 2 * k)
                if total < best[0]:
                    best = (total, loc, k)
    assert np.isclose(best[0], best_cut, rtol=1e-12, atol=1e-12)
    return best_cut ** (1 / p), best[1], n - best[2], m - best[2]


@pytest.mark.parametrize("seed", range(6))
def test_gospa_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    c, p = [(1.0, 2.0), (2.0, 1.0), (0.7, 3.0)][seed % 3]
    T = 40
    box = [1.0, 2.5, 6.0][seed % 3]  # crowded (ambiguous) to sparse (disjoint pairs)
    gf, gp, hf, hp = [], [], [], []
    for f in range(T):
        n, m = rng.integers(0, 5), rng.integers(0, 5)
        X = rng.uniform(0, box, (n, 2))
        Y = np.concatenate([X[: m // 2] + rng.normal(0, 0.3 * c, (min(m // 2, n), 2)),
                            rng.uniform(0, box, (m - min(m // 2, n), 2))])
        gf += [f] * n
        hf += [f] * len(Y)
        gp.append(X), hp.append(Y)
    gp, hp = np.concatenate(gp), np.concatenate(hp)
    og, oh = rng.permutation(len(gf)), rng.permutation(len(hf))
    g = M.gospa(np.array(gf)[og], gp[og], np.array(hf)[oh], hp[oh], T, c=c, p=p)
    for f in range(T):
        X, Y = gp[np.array(gf) == f], hp[np.array(hf) == f]
        dist, loc, nm, nf = gospa_brute_force(X, Y, c, p)
        assert g.distance[f] == pytest.approx(dist, rel=1e-12, abs=1e-12)
        assert g.loc[f] == pytest.approx(loc, rel=1e-12, abs=1e-12)
        assert (g.n_missed[f], g.n_false[f]) == (nm, nf)
        assert g.missed[f] == pytest.approx(c**p / 2 * nm) and g.false[f] == pytest.approx(
            c**p / 2 * nf)
    np.testing.assert_allclose(g.distance**p, g.loc + g.missed + g.false, rtol=1e-12)
    assert g.mean == pytest.approx(g.distance.mean())


def test_gospa_crowded_frame_beyond_enumeration_uses_hungarian():
    rng = np.random.default_rng(7)
    X, Y = rng.uniform(0, 1.2, (6, 2)), rng.uniform(0, 1.2, (7, 2))
    assert K._MAX_ENUMERATED_BLOCK < 7
    g = M.gospa([0] * 6 + [1] * 2, np.concatenate([X, X[:2]]), [0] * 7 + [1] * 2,
                np.concatenate([Y, Y[:2]]), 2, c=1.0, p=2.0)
    for f, (Xf, Yf) in enumerate([(X, Y), (X[:2], Y[:2])]):
        dist, loc, nm, nf = gospa_brute_force(Xf, Yf, 1.0, 2.0)
        assert g.distance[f] == pytest.approx(dist, rel=1e-12)
        assert g.loc[f] == pytest.approx(loc, rel=1e-12)
        assert (g.n_missed[f], g.n_false[f]) == (nm, nf)


@settings(max_examples=80, deadline=None)
@given(frames_strategy(st.integers(0, 4).map(lambda k: 0.5 * k)))
def test_gospa_brute_force_with_ties(frames):
    gf, _, gp, hf, _, hp, T = flatten(frames)
    g = M.gospa(gf, gp, hf, hp, T, c=1.0, p=2.0)
    for f in range(T):
        dist, *_ = gospa_brute_force(gp[np.array(gf, int) == f], hp[np.array(hf, int) == f],
                                     1.0, 2.0)
        assert g.distance[f] == pytest.approx(dist, rel=1e-12, abs=1e-12)


# ----------------------------------------------------------------------------- NEES / NIS
def random_spd(rng, n, d=2):
    A = rng.normal(0, 1, (n, d, d))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)


def test_nees_matches_explicit_inverse_and_rejects_bad_covariance():
    rng = np.random.default_rng(0)
    S = random_spd(rng, 50, 3)
    e = rng.normal(0, 1, (50, 3))
    ref = [ei @ np.linalg.inv(Si) @ ei for ei, Si in zip(e, S)]
    np.testing.assert_allclose(M.nees(e, S), ref, rtol=1e-10)
    np.testing.assert_allclose(M.nis(e, S), ref, rtol=1e-10)
    S2, e2 = random_spd(rng, 50, 2), rng.normal(0, 1, (50, 2))
    ref2 = [ei @ np.linalg.inv(Si) @ ei for ei, Si in zip(e2, S2)]
    np.testing.assert_allclose(M.nees(e2, S2), ref2, rtol=1e-10)
    for d in (2, 3):
        S_bad = np.tile(np.eye(d), (3, 1, 1))
        S_bad[1, 0, 1] = S_bad[1, 1, 0] = 2.0
        with pytest.raises(ValueError, match="covariance 1 is not positive definite"):
            M.nees(np.ones((3, d)), S_bad)


def test_nees_of_consistent_gaussian_errors_lies_within_chi2_bounds():
    rng = np.random.default_rng(1)
    n = 4000
    S = random_spd(rng, n)
    L = np.linalg.cholesky(S)
    e = (L @ rng.normal(0, 1, (n, 2, 1)))[:, :, 0]
    lo, hi = M.chi2_bounds(2, n, 0.99)
    assert lo < M.nees(e, S).mean() < hi
    # An overconfident filter (true errors twice the claimed std) is flagged.
    assert M.nees(2 * e, S).mean() > hi
    assert M.nees(0.5 * e, S).mean() < lo


def test_chi2_bounds_cover_the_mean_of_n_nees_values_at_the_stated_level():
    rng = np.random.default_rng(2)
    trials, n, conf = 4000, 15, 0.95
    S = random_spd(rng, trials * n)
    e = (np.linalg.cholesky(S) @ rng.normal(0, 1, (trials * n, 2, 1)))[:, :, 0]
    means = M.nees(e, S).reshape(trials, n).mean(1)
    lo, hi = M.chi2_bounds(2, n, conf)
    inside = np.mean((means > lo) & (means < hi))
    assert abs(inside - conf) < 4 * np.sqrt(conf * (1 - conf) / trials)
    # Large n: the normal approximation dof +- z sqrt(2 dof / n).
    lo, hi = M.chi2_bounds(2, 100_000, conf)
    half = norm.ppf(0.975) * np.sqrt(4 / 100_000)
    assert lo == pytest.approx(2 - half, abs=2e-4) and hi == pytest.approx(2 + half, abs=2e-4)
    assert M.chi2_bounds(2, 1, 0.9) == pytest.approx(tuple(chi2.ppf([0.05, 0.95], 2)))
    assert all(np.isnan(M.chi2_bounds(2, 0)))


def test_chi2_bounds_equal_scipy_chi2_ppf_bit_for_bit():
    for conf in (0.5, 0.9, 0.95, 0.999):
        a = (1.0 - conf) / 2.0
        for dof in (1, 2, 4):
            for n in [*range(1, 60), 999, 5000, 123_457]:
                lo, hi = chi2.ppf([a, 1.0 - a], n * dof) / n
                assert M.chi2_bounds(dof, n, conf) == (lo, hi), (conf, dof, n)


# ----------------------------------------------------------------------------- recordings
def synthetic_recording(seed=0, T=150, n_robots=2, n_obj=4) -> Recording:
    """A genuine Recording built from its documented fields: objects bouncing on straight
    segments, robots whose tracks drift, drop out, swap ids and include ghosts."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    t = np.arange(T) * dt
    start = rng.uniform(0, 6, (n_obj, 2))
    vel = rng.uniform(-0.6, 0.6, (n_obj, 2))
    s = (start[None] + t[:, None, None] * vel[None]) % 12.0
    obj = np.where(s > 6.0, 12.0 - s, s)  # reflect at the arena walls [0, 6]
    obj_vel = np.gradient(obj, dt, axis=0)
    agents = [f"robot_{i}" for i in range(n_robots)]
    robot = rng.uniform(0, 6, (n_robots, 2))
    visible = np.linalg.norm(obj[:, None] - robot[None, :, None], axis=-1) < 3.5  # (T, N, M)
    tracks = {}
    for n, a in enumerate(agents):
        drift = np.cumsum(rng.normal(0, 0.01 * (n + 1), (T, 2)), 0)
        for view, seen in (("local", visible[:, n]), ("global", visible.any(1))):
            ids, nid = np.arange(n_obj) + 10 * (n + 1), 100
            frames, rid, xs, Ps = [], [], [], []
            for k in range(T):
                if rng.random() < 0.03:
                    i, j = rng.choice(n_obj, 2, replace=False)
                    ids[[i, j]] = ids[[j, i]]
                for m in np.flatnonzero(seen[k] & (rng.random(n_obj) < 0.9)):
                    sd = rng.uniform(0.05, 0.4)
                    p = obj[k, m] + drift[k] + rng.normal(0, sd, 2)
                    frames.append(k), rid.append(ids[m])
                    xs.append([p[0], obj_vel[k, m, 0], p[1], obj_vel[k, m, 1]])
                    Ps.append(np.diag([sd**2, 0.1, sd**2, 0.1]))
                if rng.random() < 0.1:
                    frames.append(k), rid.append(nid), Ps.append(0.2 * np.eye(4))
                    xs.append([rng.uniform(0, 6), 0, rng.uniform(0, 6), 0])
                    nid += 1
            tracks[(a, view)] = TrackLog(np.array(frames), np.array(rid), np.array(xs),
                                         np.array(Ps).reshape(-1, 4, 4))
    poses = np.concatenate([robot, np.zeros((n_robots, 1))], 1)[None].repeat(T, 0)
    return Recording(
        scenario_name="synthetic", variant="none", seed=seed, dt=dt, agents=agents, t=t,
        object_ids=np.arange(n_obj, dtype=np.int64) + 1, object_pos=obj, object_vel=obj_vel,
        visible=visible, true_pose=poses, pose=poses.copy(),
        pose_cov=np.tile(np.eye(3) * 1e-4, (T, n_robots, 1, 1)),
        detections={a: DetectionLog.from_frames([], []) for a in agents}, tracks=tracks,
    )


def drop_distractors(rec: Recording, n: int, log, radius: float, threshold: float):
    """Row-by-row reference of the teammate-distractor rule: (frame, ids, pos, P) without the
    rows within ``radius`` of another robot that are farther than ``threshold`` from every
    object."""
    keep = []
    for j, f in enumerate(log.frame):
        p = log.x[j, [0, 2]]
        near_robot = any(
            math.dist(p, rec.true_pose[f, m, :2]) <= radius
            for m in range(len(rec.agents)) if m != n
        )
        near_object = any(math.dist(p, q) <= threshold for q in rec.object_pos[f])
        keep.append(not (radius > 0 and near_robot and not near_object))
    keep = np.array(keep, bool)
    return log.frame[keep], log.ids[keep], log.x[keep], log.P[keep]


def reference_rows(rec: Recording, gt_set: str, threshold: float = 1.0, radius: float = 0.7):
    """Per (robot, view): motmetrics on the recording (teammate distractors removed row by row)
    plus NEES over motmetrics' own matches."""
    out = []
    for n, a in enumerate(rec.agents):
        mask = np.ones(rec.object_pos.shape[:2], bool)
        if gt_set == "robot":
            mask = rec.visible[:, n]
        elif gt_set == "team":
            mask = rec.visible.any(1)
        gf, gm = np.nonzero(mask)
        gi, gp = rec.object_ids[gm], rec.object_pos[gf, gm]
        for view in ("local", "global"):
            frame, ids, x, P = drop_distractors(rec, n, rec.tracks[(a, view)], radius, threshold)
            hp = x[:, [0, 2]]
            ref, matched = motmetrics_reference(gf, gi, gp, frame, ids, hp, len(rec.t), threshold)
            vals = []
            for (f, o), (h, _) in matched.items():
                j = np.flatnonzero((frame == f) & (ids == h))[0]
                e = hp[j] - rec.object_pos[f, np.flatnonzero(rec.object_ids == o)[0]]
                Pj = P[j][np.ix_([0, 2], [0, 2])]
                vals.append(e @ np.linalg.inv(Pj) @ e)
            out.append((a, view, ref, float(np.mean(vals)) if vals else np.nan))
    return out


@pytest.mark.parametrize("gt_set", ["all", "robot", "team"])
def test_score_recording_equals_motmetrics_and_direct_nees(gt_set):
    rec = synthetic_recording(seed=3)
    rows = S.score(rec, gt_set=gt_set)
    refs = reference_rows(rec, gt_set)
    assert [(r["robot"], r["view"]) for r in rows] == [(a, v) for a, v, _, _ in refs]
    for row, (_, _, ref, nees_ref) in zip(rows, refs):
        for k, r in EXACT.items():
            assert row[k] == ref[r], (row["robot"], row["view"], k)
        for k, r in CLOSE.items():
            assert abs(row[k] - ref[r]) <= 1e-9
        assert row["nees"] == pytest.approx(nees_ref, rel=1e-10)
        lo, hi = M.chi2_bounds(2, row["n_matches"])
        assert (row["nees_lo"], row["nees_hi"]) == (lo, hi)
        assert row["gt_set"] == gt_set and row["threshold"] == 1.0
        for k in ("mota", "motp", "idf1", "idsw", "fp", "fn", "gt", "gospa", "nees", "frag",
                  "mt", "pt", "ml", "idtp", "idfp", "idfn", "gospa_loc", "gospa_missed",
                  "gospa_false", "n_matches"):
            assert k in row


def test_score_gospa_rows_and_gt_set_effect():
    rec = synthetic_recording(seed=4)
    # every track scored (no distractor rule) so GOSPA is over exactly the recorded tracks
    rows = {(r["robot"], r["view"]): r for r in S.score(rec, robot_ignore_radius=0.0)}
    robot = {(r["robot"], r["view"]): r
             for r in S.score(rec, gt_set="robot", robot_ignore_radius=0.0)}
    gf, gm = np.nonzero(np.ones(rec.object_pos.shape[:2], bool))
    for (a, view), row in rows.items():
        log = rec.tracks[(a, view)]
        g = M.gospa(gf, rec.object_pos[gf, gm], log.frame, log.x[:, [0, 2]], len(rec.t))
        assert row["gospa"] == pytest.approx(g.distance.mean())
        assert row["gospa_missed"] == pytest.approx(g.missed.mean())
        assert row["gt"] == rec.object_pos.shape[0] * rec.object_pos.shape[1]
        assert robot[(a, view)]["gt"] == int(rec.visible[:, rec.agents.index(a)].sum())
    with pytest.raises(ValueError, match="unknown option"):
        S.score(rec, treshold=1.0)


def test_drift_beyond_the_threshold_costs_the_robot():
    """Tracks scored as the robot believes them: a 20 m map-frame offset turns every track into
    a false positive and every object into a miss (MOTA = -1), and GOSPA charges c^p per pair."""
    rec = synthetic_recording(seed=6, T=30)
    gf, gm = np.nonzero(np.ones(rec.object_pos.shape[:2], bool))
    exact = TrackLog(gf, gm + 50, np.stack([rec.object_pos[gf, gm, 0], np.zeros(len(gf)),
                                            rec.object_pos[gf, gm, 1], np.zeros(len(gf))], 1),
                     np.tile(np.eye(4) * 0.01, (len(gf), 1, 1)))
    shifted = TrackLog(exact.frame, exact.ids, exact.x + [20.0, 0, 0, 0], exact.P)
    rec.tracks[("robot_0", "local")] = exact
    rec.tracks[("robot_0", "global")] = shifted
    rows = S.score(rec, views=("local", "global"))
    good, bad = rows[0], rows[1]
    assert (good["mota"], good["idf1"], good["motp"], good["gospa"]) == (1.0, 1.0, 0.0, 0.0)
    assert good["nees"] == 0.0
    assert bad["mota"] == -1.0 and bad["fp"] == bad["fn"] == bad["gt"]
    assert np.isnan(bad["nees"]) and np.isnan(bad["motp"])
    assert bad["gospa"] == pytest.approx(np.sqrt(rec.object_pos.shape[1] * 1.0))
    del rec.tracks[("robot_1", "global")]
    with pytest.raises(ValueError, match="no 'global' tracks for 'robot_1'"):
        S.score(rec)


def test_score_is_unchanged_by_a_save_load_round_trip(tmp_path):
    rec = synthetic_recording(seed=5, T=60)
    back = Recording.load(rec.save(tmp_path / "rec.npz"))
    a, b = S.score(back, gt_set="team"), S.score(rec, gt_set="team")
    assert len(a) == len(b) == 4
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            assert ra[k] == rb[k] or (np.isnan(ra[k]) and np.isnan(rb[k])), k


def test_recorded_episode_equals_motmetrics():
    rollout = pytest.importorskip("dkcf_env.harness.rollout", reason="dkcf_env.harness.rollout not available yet")
    result = rollout.run_episode(scenario="paper", variant="dkcf-adaptive", seed=0, seconds=20.0)
    rec = result.recording
    rows = S.score(rec)
    for mine, theirs in zip(rows, result.metrics, strict=True):  # EpisodeResult uses score()
        for k, v in mine.items():
            assert theirs[k] == v or (isinstance(v, float) and np.isnan(v) and np.isnan(theirs[k]))
    for row, (_, _, ref, nees_ref) in zip(rows, reference_rows(rec, "all")):
        for k, r in EXACT.items():
            assert row[k] == ref[r] or (np.isnan(row[k]) and np.isnan(ref[r])), k
        for k, r in CLOSE.items():
            assert abs(row[k] - ref[r]) <= 1e-9 or (np.isnan(row[k]) and np.isnan(ref[r]))
        assert row["nees"] == pytest.approx(nees_ref, rel=1e-9, nan_ok=True)


def test_episode_like_recording_equals_motmetrics():
    """The scoring benchmark's recording (episode-shaped: drop-outs, new ids after gaps,
    ghosts, drift), scored with every track and with the teammate-distractor rule: every
    (robot, view) row equals py-motmetrics, the independent truth."""
    rec = synthetic.synthetic_recording(seconds=4.0, seed=1)
    assert len(rec.t) == 40 and len(rec.agents) == 2
    for radius in (0.0, 0.7):
        rows = S.score(rec, robot_ignore_radius=radius)
        refs = reference_rows(rec, "all", radius=radius)
        assert [(r["robot"], r["view"]) for r in rows] == [(a, v) for a, v, _, _ in refs]
        for row, (_, _, ref, _) in zip(rows, refs, strict=True):
            for k, r in EXACT.items():
                assert row[k] == ref[r] or (np.isnan(row[k]) and np.isnan(ref[r])), (radius, k)
            for k, r in CLOSE.items():
                assert abs(row[k] - ref[r]) <= 1e-9 or (np.isnan(row[k]) and np.isnan(ref[r]))


def test_teammate_robots_are_distractors_not_false_positives():
    """A track sitting on the other robot is removed (counted in n_ignored), one on an object
    next to a robot is kept, and radius 0 scores every track."""
    rec = synthetic_recording(seed=5)
    n_frames = len(rec.t)
    other = rec.true_pose[:, 1, :2]
    log = rec.tracks[("robot_0", "local")]
    ghost_id = int(log.ids.max()) + 1000 if len(log.ids) else 1000
    frame = np.concatenate([log.frame, np.arange(n_frames)])
    order = np.argsort(frame, kind="stable")
    ghost_x = np.zeros((n_frames, 4))
    ghost_x[:, [0, 2]] = other + 0.1
    rec.tracks[("robot_0", "local")] = type(log)(
        frame[order],
        np.concatenate([log.ids, np.full(n_frames, ghost_id)])[order],
        np.concatenate([log.x, ghost_x])[order],
        np.concatenate([log.P, np.tile(np.eye(4) * 0.01, (n_frames, 1, 1))])[order],
    )
    with_rule = {(r["robot"], r["view"]): r for r in S.score(rec)}
    without = {(r["robot"], r["view"]): r for r in S.score(rec, robot_ignore_radius=0.0)}
    row, raw = with_rule[("robot_0", "local")], without[("robot_0", "local")]
    far = np.linalg.norm(rec.object_pos - (other + 0.1)[:, None, :], axis=2).min(axis=1) > 1.0
    assert far.sum() > 10  # the ghost is off every object in these frames
    assert raw["n_ignored"] == 0 and row["n_ignored"] >= far.sum()
    # a removed row is farther than the threshold from every object: a sure false positive
    assert raw["fp"] - row["fp"] == row["n_ignored"]
    ref = reference_rows(rec, "all")[0][2]
    assert row["fp"] == ref["num_false_positives"] and row["mota"] == ref["mota"]
    with pytest.raises(ValueError, match="robot_ignore_radius"):
        S.score(rec, robot_ignore_radius=-1.0)


def _not_distractor_norm(rec: Recording, agent, frame, pos, o: M.ScoreOptions):
    """The distractor rule written with np.linalg.norm over all (row, partner) pairs at once."""
    others = np.delete(rec.true_pose[:, :, :2], rec.agent_index(agent), axis=1)
    on_robot = np.linalg.norm(pos[:, None] - others[frame], axis=2).min(axis=1) <= (
        o.robot_ignore_radius)
    d_obj = np.linalg.norm(pos[:, None] - rec.object_pos[frame], axis=2).min(axis=1)
    return ~(on_robot & (d_obj > o.threshold))


@pytest.mark.parametrize("seed", range(6))
def test_distractor_rule_and_score_rows_equal_the_broadcast_formulas(seed):
    """The column-wise distractor test and the view-based score path give the same bits as
    norms over (row, partner) broadcasts and score_sequence on copied [x, y] columns, with
    three robots, absent (nan) objects and tracks placed on teammates."""
    rng = np.random.default_rng(seed)
    rec = synthetic_recording(seed=seed, T=60, n_robots=3)
    rec.object_pos[rng.random(rec.object_pos.shape[:2]) < 0.1] = np.nan
    o = M.ScoreOptions(robot_ignore_radius=rng.uniform(0.3, 1.5), threshold=rng.uniform(0.5, 1.5))
    for n, a in enumerate(rec.agents):
        log = rec.tracks[(a, "local")]
        on = rng.random(len(log.frame)) < 0.3
        m = (n + 1) % 3
        log.x[on, 0] = rec.true_pose[log.frame[on], m, 0] + rng.normal(0, 0.3, on.sum())
        log.x[on, 2] = rec.true_pose[log.frame[on], m, 1] + rng.normal(0, 0.3, on.sum())
    ignored = 0
    for a in rec.agents:
        for view in o.views:
            log = rec.tracks[(a, view)]
            pos = log.x[:, [0, 2]]
            keep = S._not_distractor(rec, a, log.frame, pos, o)
            ref = _not_distractor_norm(rec, a, log.frame, pos, o)
            assert np.array_equal(keep, ref)
            ignored += int((~ref).sum())
    assert ignored > 0
    rows = S.score(rec, o)
    k = 0
    for a in rec.agents:
        gf, gi, gp = S.ground_truth(rec, a, o.gt_set)
        for view in o.views:
            log = rec.tracks[(a, view)]
            keep = _not_distractor_norm(rec, a, log.frame, log.x[:, [0, 2]], o)
            x, P = log.x[keep], log.P[keep]
            ref = M.score_sequence(gf, gi, gp, log.frame[keep], log.ids[keep], x[:, [0, 2]],
                                   len(rec.t), hyp_cov=P[:, [0, 2]][:, :, [0, 2]], options=o)
            row = rows[k]
            k += 1
            assert (row["robot"], row["view"], row["n_ignored"]) == (a, view, int((~keep).sum()))
            for key, v in ref.items():
                assert row[key] == v or (math.isnan(v) and math.isnan(row[key])), (a, view, key)


@pytest.mark.parametrize("n_codes", [1, 7, 256, 257, 70_000, 1 << 20])
def test_stable_order_equals_numpy_stable_argsort(n_codes):
    rng = np.random.default_rng(n_codes)
    code = rng.integers(0, n_codes, 5000)
    assert np.array_equal(M._stable_order(code, n_codes), np.argsort(code, kind="stable"))


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 15, 16, 17, 127, 128, 129, 300, 1031])
def test_reduce_sum_equals_numpy_sum_bit_for_bit(n):
    """The compiled GOSPA kernel sums a cluster's costs in numpy's (pairwise) order."""
    from dkcf_env.harness.metrics_kernels import _reduce_sum

    rng = np.random.default_rng(n)
    for _ in range(20):
        a = rng.uniform(0.0, 1.0, n) * 10.0 ** rng.integers(-3, 4, n)
        assert _reduce_sum(a, n) == a.sum()


@pytest.mark.parametrize("seed", range(6))
def test_crowded_tied_sequences_equal_motmetrics(seed):
    """Many ambiguous frames with exact ties (quarter-metre grid, few distinct distances), so the
    compiled two-step matching runs its assignment branch on nearly every frame."""
    rng = np.random.default_rng(100 + seed)
    frames = []
    for _ in range(25):
        n_g, n_h = int(rng.integers(1, 7)), int(rng.integers(1, 8))
        g = [(int(i), tuple(np.round(rng.uniform(0, 1.5, 2) * 4) / 4))
             for i in rng.permutation(8)[:n_g]]  # fmt: skip
        h = [(int(i), tuple(np.round(rng.uniform(0, 1.5, 2) * 4) / 4))
             for i in rng.permutation(9)[:n_h]]  # fmt: skip
        frames.append((g, h))
    assert_equal_to_motmetrics(*flatten(frames), threshold=1.0)
