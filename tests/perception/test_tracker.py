"""LocalTracker: MOTA on synthetic streams, NEES consistency, life cycle, edits, bad input."""

import numpy as np
import pytest
from scipy.stats import chi2
from synthetic import StreamSpec, make_stream, mot_summary

from trackers.perception.tracker import LocalTracker, TrackerConfig
from trackers.tracks import TrackSet

SIGMA = 0.05
R1 = SIGMA**2 * np.eye(2)[None]


def run(tracker, stream):
    return [tracker.step(stream.t[k], stream.z[k], stream.R[k]) for k in range(len(stream.t))]


def snapshot(tr):
    s = tr.tracks()
    return (s.ids.copy(), s.x.copy(), s.P.copy(), tr.t, tr.confirmed().ids.copy())


def assert_same(a, b):
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)


# ---------------------------------------------------------------- accuracy on streams
@pytest.mark.parametrize("seed", [0, 1])
def test_mota_on_lines_with_reversals(seed):
    spec = StreamSpec(n_targets=4, duration=120.0, rate=10.0, pd=0.9, clutter_rate=2.0,
                      sigma=SIGMA)
    stream = make_stream(spec, np.random.default_rng(seed))
    # the stream really has reversals: every target's velocity flips sign
    v = stream.truth_x[:, :, 1]
    assert ((np.sign(v[1:]) != np.sign(v[:-1])).sum(axis=0) >= 2).all()
    frames = run(LocalTracker(), stream)
    summary = mot_summary(stream, frames)
    assert summary["mota"] >= 0.95, summary
    for f in frames:
        assert np.isfinite(f.x).all() and np.isfinite(f.P).all()


def test_nees_of_correctly_associated_tracks_within_chi_square_bounds():
    """Monte Carlo over runs whose truth follows the filter's own model (discrete white-noise
    acceleration with the filter's q): the average NEES over runs and targets at each scan
    lies in the two-sided 95% chi-square interval for at least 90% of the scans."""
    q = 1.0
    cfg = TrackerConfig(accel_var=q)
    spec = StreamSpec(n_targets=4, duration=15.0, pd=0.9, clutter_rate=1.0, sigma=SIGMA,
                      area=(-20.0, 20.0, -20.0, 20.0), accel_std=np.sqrt(q))
    runs, burn_in = 25, 30
    n_scans = int(spec.duration * spec.rate)
    nees = np.full((runs, spec.n_targets, n_scans), np.nan)
    for run_i in range(runs):
        stream = make_stream(spec, np.random.default_rng(1000 + run_i))
        tr = LocalTracker(cfg)
        owner: dict[int, int] = {}
        first_seen: dict[int, int] = {}
        for k in range(n_scans):
            tracks = tr.step(stream.t[k], stream.z[k], stream.R[k])
            truth = stream.truth_x[k]
            for i, tid in enumerate(tracks.ids.tolist()):
                d = np.linalg.norm(truth[:, ::2] - tracks.pos[i], axis=1)
                target = int(d.argmin())
                owner.setdefault(tid, target)
                first_seen.setdefault(tid, k)
                # correctly associated: the target it started on, and settled after burn-in
                if owner[tid] != target or d[target] > 0.5 or k - first_seen[tid] < burn_in:
                    continue
                e = tracks.x[i] - truth[target]
                nees[run_i, target, k] = e @ np.linalg.solve(tracks.P[i], e)
    per_scan = []
    for k in range(n_scans):
        vals = nees[:, :, k][np.isfinite(nees[:, :, k])]
        if len(vals) >= 0.8 * runs * spec.n_targets:
            m = len(vals)
            lo, hi = chi2.ppf([0.025, 0.975], 4 * m) / m
            per_scan.append(lo <= vals.mean() <= hi)
    assert len(per_scan) >= 0.5 * n_scans
    assert np.mean(per_scan) >= 0.9, np.mean(per_scan)


def test_deterministic():
    stream = make_stream(StreamSpec(duration=20.0, clutter_rate=3.0), np.random.default_rng(5))
    a = run(LocalTracker(), stream)
    b = run(LocalTracker(), stream)
    for u, v in zip(a, b):
        assert_same((u.ids, u.x, u.P), (v.ids, v.x, v.P))


# ---------------------------------------------------------------- life cycle
def one_target(t, hit):
    """z, R for a target at x = 1 m/s * t, y = 0 (one detection or none)."""
    if hit:
        return np.array([[t, 0.0]]), R1.copy()
    return np.zeros((0, 2)), np.zeros((0, 2, 2))


def test_confirmation_after_m_hits_in_n_scans():
    cfg = TrackerConfig(confirm_hits=3, confirm_window=5, max_misses=3)
    tr = LocalTracker(cfg)
    pattern = [1, 0, 1, 0, 1]  # third hit in the fifth scan: confirmed then
    for k, h in enumerate(pattern):
        out = tr.step(0.1 * k, *one_target(0.1 * k, h))
        assert len(out) == (1 if k == 4 else 0)
    tr = LocalTracker(cfg)
    for k, h in enumerate([1, 0, 0, 0, 1]):
        tr.step(0.1 * k, *one_target(0.1 * k, h))
        # after two misses 3 hits in 5 scans are still possible; after the third they are not
        assert len(tr.tracks()) == (0 if k == 3 else 1)
    assert tr.stats["tracks_born"] == 2 and tr.stats["tracks_deleted"] == 1


def test_confirmed_track_coasts_with_growing_covariance_then_is_deleted():
    cfg = TrackerConfig(max_misses=4)
    tr = LocalTracker(cfg)
    k = 0
    for k in range(10):
        tr.step(0.1 * k, *one_target(0.1 * k, True))
    tid = tr.confirmed().ids[0]
    traces = [np.trace(tr.confirmed().P[0])]
    for j in range(1, 5):
        out = tr.step(0.1 * (k + j), *one_target(0, False))
        if j < 4:
            assert out.ids.tolist() == [tid]
            traces.append(np.trace(out.P[0]))
            np.testing.assert_allclose(out.pos[0], [0.1 * (k + j), 0.0], atol=0.05)
        else:
            assert len(out) == 0 and len(tr.tracks()) == 0
    assert np.all(np.diff(traces) > 0)
    # a new detection later starts a new track with a new id
    tr.step(0.1 * (k + 5), *one_target(0.1 * (k + 5), True))
    assert tr.tracks().ids[0] > tid


def test_deleted_when_position_covariance_exceeds_bound():
    cfg = TrackerConfig(max_misses=1000, max_position_var=0.05, accel_var=1.0)
    tr = LocalTracker(cfg)
    for k in range(10):
        tr.step(0.1 * k, *one_target(0.1 * k, True))
    k = 10
    while len(tr.tracks()) and k < 1000:
        tr.step(0.1 * k, *one_target(0, False))
        k += 1
        tracks = tr.tracks()
        if len(tracks):
            assert np.linalg.eigvalsh(tracks.pos_cov).max() <= 0.05
    assert len(tr.tracks()) == 0 and k < 1000


def test_ids_never_reused():
    stream = make_stream(StreamSpec(duration=30.0, clutter_rate=5.0), np.random.default_rng(9))
    tr = LocalTracker()
    seen_dead: set[int] = set()
    alive_before: set[int] = set()
    for k in range(len(stream.t)):
        tr.step(stream.t[k], stream.z[k], stream.R[k])
        alive = set(tr.tracks().ids.tolist())
        assert not (alive & seen_dead)
        seen_dead |= alive_before - alive
        alive_before = alive
        ids = tr.tracks().ids
        assert (np.diff(ids) > 0).all()


def test_new_track_has_detection_position_and_large_velocity_covariance():
    cfg = TrackerConfig(init_velocity_var=2.5)
    tr = LocalTracker(cfg)
    R = np.array([[[0.01, 0.002], [0.002, 0.02]]])
    tr.step(0.0, np.array([[1.0, 2.0]]), R)
    s = tr.tracks()
    np.testing.assert_array_equal(s.x[0], [1.0, 0.0, 2.0, 0.0])
    np.testing.assert_array_equal(s.pos_cov[0], R[0])
    assert s.P[0, 1, 1] == s.P[0, 3, 3] == 2.5


# ---------------------------------------------------------------- measured / edits
def test_measured_reports_updated_confirmed_tracks_only():
    tr = LocalTracker()
    for k in range(5):
        z = np.array([[0.1 * k, 0.0], [5.0, 0.1 * k]])
        tr.step(0.1 * k, z, np.repeat(R1, 2, axis=0))
    ids = tr.confirmed().ids
    assert len(ids) == 2
    z = np.array([[0.5, 0.0], [30.0, 30.0]])  # second target missed, a far detection
    tr.step(0.5, z, np.repeat(R1, 2, axis=0))
    mid, mz, mR = tr.measured()
    assert mid.tolist() == [ids[0]]
    np.testing.assert_array_equal(mz, z[:1])
    np.testing.assert_array_equal(mR, R1)


def test_set_estimates_and_delete():
    tr = LocalTracker()
    for k in range(5):
        z = np.array([[0.1 * k, 0.0], [5.0, 0.1 * k]])
        tr.step(0.1 * k, z, np.repeat(R1, 2, axis=0))
    conf = tr.confirmed()
    x = conf.x.copy()
    x[:, 0] += 1.0
    P = conf.P * 2.0
    tr.set_estimates(conf.ids, x, P)
    np.testing.assert_array_equal(tr.confirmed().x, x)
    np.testing.assert_array_equal(tr.confirmed().P, P)

    before = snapshot(tr)
    bad_P = P.copy()
    bad_P[0] = -np.eye(4)
    asym = P.copy()
    asym[0, 0, 1] += 1.0
    for args in [
        ([conf.ids[0], 999], x, P),  # unknown id
        (conf.ids, x[:1], P),  # shape
        (conf.ids, np.full_like(x, np.nan), P),  # NaN
        (conf.ids, x, bad_P),  # not PD
        (conf.ids, x, asym),  # not symmetric
        ([conf.ids[0], conf.ids[0]], x, P),  # repeated
    ]:
        with pytest.raises(ValueError, match="set_estimates"):
            tr.set_estimates(*args)
        assert_same(snapshot(tr), before)

    tr.delete([conf.ids[0], 12345])
    assert conf.ids[0] not in tr.tracks().ids
    assert conf.ids[0] not in tr.measured()[0]
    tr.step(0.5, np.array([[0.5, 0.0]]), R1.copy())
    assert conf.ids[0] not in tr.tracks().ids  # the re-born track got a fresh id


# ---------------------------------------------------------------- bad and edge input
def test_bad_input_raises_and_leaves_state_unchanged():
    tr = LocalTracker()
    for k in range(4):
        tr.step(0.1 * k, *one_target(0.1 * k, True))
    before = snapshot(tr)
    cases = [
        (0.2, *one_target(0.2, True)),  # time going back
        (np.nan, *one_target(0.4, True)),
        (0.4, np.array([[np.nan, 0.0]]), R1.copy()),
        (0.4, np.array([[0.4, 0.0]]), np.array([[[np.inf, 0], [0, 1.0]]])),
        (0.4, np.array([[0.4, 0.0]]), np.array([[[1.0, 0], [0, -1.0]]])),  # not PD
        (0.4, np.array([[0.4, 0.0]]), np.array([[[1.0, 0.1], [0, 1.0]]])),  # not symmetric
        (0.4, np.zeros((1, 3)), R1.copy()),
        (0.4, np.array([[0.4, 0.0]]), np.zeros((2, 2, 2))),
    ]
    for t, z, R in cases:
        with pytest.raises(ValueError):
            tr.step(t, z, R)
        assert_same(snapshot(tr), before)
    for kw in [{"accel_var": 0.0}, {"gate_probability": 1.0}, {"confirm_hits": 6},
               {"confirm_window": 17}, {"max_misses": 0}, {"init_velocity_var": np.nan},
               {"confirm_hits": 2.5}]:
        with pytest.raises(ValueError, match="TrackerConfig"):
            TrackerConfig(**kw)


def test_zero_rows_and_many_detections():
    tr = LocalTracker()
    out = tr.step(0.0, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert isinstance(out, TrackSet) and len(out) == 0 and tr.t == 0.0
    rng = np.random.default_rng(0)
    z = rng.uniform(-50, 50, (2_000, 2))
    R = np.repeat(R1, len(z), axis=0)
    for k in range(1, 4):
        out = tr.step(0.1 * k, z + rng.normal(0, SIGMA, z.shape), R)
        assert np.isfinite(out.x).all() and np.isfinite(out.P).all()
    assert len(out) > 1900
    out = tr.step(0.4, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert np.isfinite(out.x).all() and np.isfinite(out.P).all()


def test_covariances_symmetric_pd_over_1e5_steps_with_coasting():
    rng = np.random.default_rng(4)
    cfg = TrackerConfig(max_misses=8)
    tr = LocalTracker(cfg)
    gap = 0
    for k in range(100_000):
        t = 0.1 * k
        gap = gap - 1 if gap > 0 else (int(rng.integers(1, 8)) if rng.random() < 0.05 else 0)
        z, R = one_target(0.0, False)
        if gap == 0:
            z = np.array([[np.cos(0.05 * t) * 3.0, np.sin(0.05 * t) * 3.0]])
            z += rng.normal(0, SIGMA, (1, 2))
            R = R1.copy()
        out = tr.step(t, z, R)
        if k % 101 == 0 or gap:
            P = tr.tracks().P
            assert np.array_equal(P, P.swapaxes(1, 2))
            if len(P):
                np.linalg.cholesky(P)
            assert np.isfinite(out.x).all()
    assert len(tr.confirmed()) == 1


def test_tie_goes_to_the_track_scipy_picks():
    """Two tentative tracks born on the same point, then one detection equally far from both:
    the tracker's assignment is scipy's on that (tied) cost matrix."""
    from scipy.optimize import linear_sum_assignment

    tr = LocalTracker()
    z = np.array([[1.0, 2.0], [1.0, 2.0]])
    tr.step(0.0, z, np.repeat(R1, 2, axis=0))
    z1 = np.array([[1.01, 2.0]])
    tr.step(0.1, z1, R1.copy())
    s = tr.tracks()
    hit = np.flatnonzero(s.x[:, 0] != 1.0)  # the updated track moved toward the detection
    rows, _ = linear_sum_assignment(np.array([[1.0], [1.0]]))
    assert hit.tolist() == rows.tolist() == [0]
    assert len(s) == 2


def test_measured_arrays_are_fresh_on_every_call():
    tr = LocalTracker()
    for k in range(4):
        tr.step(0.1 * k, *one_target(0.1 * k, True))
    a = tr.measured()
    b = tr.measured()
    assert len(a[0]) == 1
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
        assert not np.shares_memory(u, v)
    a[1][:] = 99.0
    np.testing.assert_array_equal(tr.measured()[1], one_target(0.1 * 3, True)[0])


def test_set_estimates_validated_equals_set_estimates():
    streams = make_stream(StreamSpec(duration=3.0, clutter_rate=0.0), np.random.default_rng(3))
    a, b = LocalTracker(), LocalTracker()
    run(a, streams)
    run(b, streams)
    conf = a.confirmed()
    assert len(conf) >= 2
    order = np.arange(len(conf))[::-1]  # any order of ids
    x = conf.x[order] + 0.25
    P = conf.P[order] * 1.5
    a.set_estimates(conf.ids[order], x, P)
    b.set_estimates_trusted(conf.ids[order], x, P)
    assert_same(snapshot(a), snapshot(b))
    np.testing.assert_array_equal(a.confirmed().x[order], x)


def test_confirmed_and_measured_follow_edits_and_growth():
    """After set_estimates the confirmed set has the new states (earlier sets unchanged,
    read-only); delete() drops the track from confirmed() and measured(); growing past the
    initial capacity keeps measured() right."""
    tr = LocalTracker()
    for k in range(6):
        z = np.array([[0.1 * k, 0.0], [5.0, 0.1 * k]])
        tr.step(0.1 * k, z, np.repeat(R1, 2, axis=0))
    old = tr.confirmed()
    ids, x0 = old.ids.copy(), old.x.copy()
    assert len(ids) == 2 and tr.measured()[0].tolist() == ids.tolist()
    x = old.x + 1.0
    tr.set_estimates_trusted(old.ids, x, old.P)
    new = tr.confirmed()
    np.testing.assert_array_equal(new.ids, ids)
    np.testing.assert_array_equal(new.x, x)
    np.testing.assert_array_equal(old.x, x0)  # handed-out sets keep their values
    assert not (new.x.flags.writeable or new.P.flags.writeable or new.ids.flags.writeable)
    tr.delete(ids[:1])
    mid, mz, _ = tr.measured()
    assert mid.tolist() == [ids[1]]
    np.testing.assert_array_equal(mz, [[5.0, 0.5]])
    assert tr.confirmed().ids.tolist() == [ids[1]]
    tr.set_estimates_trusted(ids[1:], x0[1:], old.P[1:])  # right after delete()
    np.testing.assert_array_equal(tr.confirmed().x, x0[1:])
    far = np.column_stack([np.arange(100.0) * 3 + 50.0, np.full(100, 40.0)])
    z = np.vstack([[[5.0, 0.6]], far])
    tr.step(0.6, z, np.repeat(R1, len(z), axis=0))
    assert len(tr.tracks()) > 100  # past the initial capacity (64)
    mid, mz, mR = tr.measured()
    assert mid.tolist() == [ids[1]]
    np.testing.assert_array_equal(mz, z[:1])
    np.testing.assert_array_equal(mR, R1)


def test_trackset_concatenate_and_trusted_agree_with_the_checked_constructor():
    """concatenate() (built without re-checking) holds what the validating constructor makes of
    the stacked arrays: dtypes, shapes, values, order."""
    from trackers.tracks import TrackSet

    rng = np.random.default_rng(3)
    sets = [TrackSet(rng.integers(0, 99, n), rng.standard_normal((n, 4)),
                     rng.standard_normal((n, 4, 4))) for n in (2, 0, 3, 1)]
    got = TrackSet.concatenate(sets)
    want = TrackSet(np.hstack([s.ids for s in sets]), np.vstack([s.x for s in sets]),
                    np.vstack([s.P for s in sets]))
    for g, w in ((got.ids, want.ids), (got.x, want.x), (got.P, want.P)):
        assert g.dtype == w.dtype and g.shape == w.shape and np.array_equal(g, w)
    assert len(TrackSet.concatenate([])) == 0 and TrackSet.concatenate([]).P.shape == (0, 4, 4)
    t = TrackSet.trusted(want.ids, want.x, want.P)
    assert t.ids is want.ids and t.x is want.x and t.P is want.P
    with pytest.raises(AttributeError):  # still frozen
        t.ids = want.ids
