"""Frame alignment: Kabsch in 2D, transforms of means and covariances (against Monte Carlo),
and the robust sliding-window aligner on two synthetic robots in different frames."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from fusion_synthetic import RobotSpec, SceneSpec, make_scene, se2_apply
from scipy.stats import chi2

from trackers.alignment import (
    AlignerConfig,
    FrameAligner,
    _transform_states_and_measurements,
    kabsch_2d,
    rotation,
    transform_measurements,
    transform_states,
    wrap_angle,
)


def _inverse(frame):
    """Parameters of the inverse of p -> R(th) p + t."""
    tx, ty, th = frame
    t = -rotation(-th) @ np.array([tx, ty])
    return np.array([t[0], t[1], -th])


def test_kabsch_recovers_exact_transform():
    rng = np.random.default_rng(0)
    q = rng.uniform(-5, 5, size=(6, 2))
    true = np.array([1.2, -0.7, 2.5])
    p = se2_apply(true, q)
    est, sse = kabsch_2d(p, q, rng.uniform(0.5, 2.0, 6))
    np.testing.assert_allclose(est, true, atol=1e-10)
    assert sse < 1e-18


def test_kabsch_returns_best_proper_rotation_for_mirrored_points():
    """Points mirrored in x admit no rotation; the result is still a rotation (reflection
    fix) and no rotation on a fine grid fits better."""
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, size=(8, 2))
    p = q * np.array([-1.0, 1.0])
    est, sse = kabsch_2d(p, q)
    assert np.isfinite(est).all()
    for th in np.linspace(-np.pi, np.pi, 3601):
        Rm = rotation(th)
        t = p.mean(0) - Rm @ q.mean(0)
        assert sse <= np.sum((p - q @ Rm.T - t) ** 2) + 1e-9


def _svd_kabsch(p, q, w):
    """Arun / Umeyama: SVD of the weighted cross-covariance with the reflection fix."""
    wn = w / w.sum()
    pc, qc = wn @ p, wn @ q
    U, _, Vt = np.linalg.svd((q - qc).T @ ((p - pc) * wn[:, None]))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    Rm = Vt.T @ np.diag([1.0, d]) @ U.T
    return np.array([*(pc - Rm @ qc), np.arctan2(Rm[1, 0], Rm[0, 0])])


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_kabsch_equals_the_svd_solution(seed):
    """The closed-form angle atan2(B, A) is the SVD solution with the reflection fix, for
    noisy, weighted and (seed 5) mirrored correspondences."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-5, 5, size=(12, 2))
    p = se2_apply(rng.uniform(-3, 3, 3), q) + rng.normal(0, 0.3, (12, 2))
    if seed == 5:
        p = q * np.array([-1.0, 1.0])
    w = rng.uniform(0.1, 3.0, 12)
    est, sse = kabsch_2d(p, q, w)
    np.testing.assert_allclose(est, _svd_kabsch(p, q, w), rtol=1e-9, atol=1e-12)
    r = p - q @ rotation(est[2]).T - est[:2]
    np.testing.assert_allclose(sse, w @ (r ** 2).sum(1), rtol=1e-12)


def test_kabsch_rejects_bad_input():
    with pytest.raises(ValueError):
        kabsch_2d(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError):
        kabsch_2d(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3))


def test_transform_states_matches_monte_carlo():
    """Mean and covariance (with alignment uncertainty) against sampling the exact map."""
    rng = np.random.default_rng(2)
    params = np.array([0.5, -1.0, 0.8])
    cov = np.diag([0.02, 0.03, 0.002])
    x = np.array([[3.0, 0.4, -2.0, 0.2]])
    A = rng.normal(size=(4, 4)) * 0.1
    P = (A @ A.T + 0.01 * np.eye(4))[None]
    xo, Po = transform_states(params, cov, x, P)
    n = 200_000
    ps = rng.multivariate_normal(params, cov, n)
    xs = rng.multivariate_normal(x[0], P[0], n)
    c, s = np.cos(ps[:, 2]), np.sin(ps[:, 2])
    out = np.empty_like(xs)
    out[:, 0] = c * xs[:, 0] - s * xs[:, 2] + ps[:, 0]
    out[:, 2] = s * xs[:, 0] + c * xs[:, 2] + ps[:, 1]
    out[:, 1] = c * xs[:, 1] - s * xs[:, 3]
    out[:, 3] = s * xs[:, 1] + c * xs[:, 3]
    np.testing.assert_allclose(xo[0], out.mean(0), atol=0.01)
    np.testing.assert_allclose(Po[0], np.cov(out.T), atol=0.004, rtol=0.05)
    # Without alignment uncertainty it is the exact rigid map.
    xe, Pe = transform_states(params, None, x, P)
    Rm = rotation(params[2])
    np.testing.assert_allclose(xe[0, [0, 2]], Rm @ x[0, [0, 2]] + params[:2])
    np.testing.assert_allclose(np.trace(Pe[0]), np.trace(P[0]))


def test_transform_measurements_matches_monte_carlo():
    rng = np.random.default_rng(3)
    params = np.array([-0.3, 0.2, -1.1])
    cov = np.diag([0.01, 0.01, 0.004])
    z = np.array([[4.0, 1.0]])
    R = np.array([[[0.02, 0.005], [0.005, 0.01]]])
    zo, Ro = transform_measurements(params, cov, z, R)
    n = 200_000
    ps = rng.multivariate_normal(params, cov, n)
    zs = rng.multivariate_normal(z[0], R[0], n)
    c, s = np.cos(ps[:, 2]), np.sin(ps[:, 2])
    out = np.stack([c * zs[:, 0] - s * zs[:, 1] + ps[:, 0], s * zs[:, 0] + c * zs[:, 1] + ps[:, 1]],
                   1)
    np.testing.assert_allclose(zo[0], out.mean(0), atol=0.01)
    np.testing.assert_allclose(Ro[0], np.cov(out.T), atol=0.003, rtol=0.05)


def _feed(aligner, scene, k_range, own=0, nbr=1):
    """Pair the two robots' detections of each instant (ids: the true target index, as a
    tracker would give distinct ids; the aligner does not know they correspond)."""
    a, b = scene.robots[own], scene.robots[nbr]
    status = []
    for k in k_range:
        aligner.add_pairs(scene.t[k], a.origin[k], a.z[k], a.R[k], b.origin[k] + 100, b.z[k],
                          b.R[k])
        s = aligner.update(scene.t[k])
        if s is not None:
            status.append(s)
    return status


FRAME_B = (2.0, -1.5, 0.7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aligner_recovers_injected_offset(seed):
    spec = SceneSpec(robots=(RobotSpec((-2.0, 0.0)), RobotSpec((2.0, 0.0), frame=FRAME_B)),
                     duration=15.0)
    scene = make_scene(spec, np.random.default_rng(seed))
    al = FrameAligner(AlignerConfig(prior=None))
    status = _feed(al, scene, range(len(scene.t)))
    assert "accepted" in status
    est = al.current(scene.t[-1])
    true = _inverse(FRAME_B)  # robot 1's map -> robot 0's map (= world)
    err = est.params - true
    err[2] = wrap_angle(err[2])
    assert np.hypot(*err[:2]) < 0.05 and abs(err[2]) < 0.01
    # the reported uncertainty covers the error (chi-square, 3 dof, 99.9 %)
    assert err @ np.linalg.solve(est.cov, err) < chi2.ppf(0.999, 3)
    assert est.n_objects >= 2


def test_aligner_ignores_a_target_seen_only_by_one_robot_and_clutter():
    rng = np.random.default_rng(5)
    spec = SceneSpec(robots=(RobotSpec((-2.0, 0.0)), RobotSpec((2.0, 0.0), frame=FRAME_B)),
                     duration=15.0)
    scene = make_scene(spec, rng)
    al = FrameAligner(AlignerConfig(prior=None))
    a, b = scene.robots
    for k in range(len(scene.t)):
        ghost = rng.uniform(-5, 5, size=(2, 2))  # two clutter detections per robot
        za = np.vstack([a.z[k], ghost[:1]])
        zb = np.vstack([b.z[k], ghost[1:]])
        Ra = np.concatenate([a.R[k], 0.0025 * np.eye(2)[None]])
        Rb = np.concatenate([b.R[k], 0.0025 * np.eye(2)[None]])
        al.add_pairs(scene.t[k], np.append(a.origin[k], 50), za, Ra,
                     np.append(b.origin[k] + 100, 150), zb, Rb)
        al.update(scene.t[k])
    err = al.current(scene.t[-1]).params - _inverse(FRAME_B)
    assert np.hypot(*err[:2]) < 0.05 and abs(wrap_angle(err[2])) < 0.01


def _static_scene(points_world, frame, n=60, sigma=0.03, seed=0):
    """Both robots see the given static points; robot 1 in ``frame``."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(points_world, dtype=float)
    out = []
    for k in range(n):
        za = pts + rng.normal(0, sigma, pts.shape)
        zb = se2_apply(frame, pts) + rng.normal(0, sigma, pts.shape)
        out.append((k * 0.1, za, zb))
    return out


def _run_static(al, frames_data):
    statuses = []
    def R(m):
        return np.broadcast_to(0.03 ** 2 * np.eye(2), (m, 2, 2))

    for t, za, zb in frames_data:
        ids = np.arange(len(za))
        al.add_pairs(t, ids, za, R(len(za)), ids + 10, zb, R(len(zb)))
        s = al.update(t)
        if s is not None:
            statuses.append(s)
    return statuses


def test_one_object_yields_no_alignment_and_is_flagged():
    al = FrameAligner(AlignerConfig(prior=None))
    statuses = _run_static(al, _static_scene([[1.0, 2.0]], FRAME_B))
    assert statuses and set(statuses) == {"few_objects"}
    assert al.current(10.0) is None
    assert al.stats["alignment_few_objects"] == len(statuses)
    assert al.stats["alignment_accepted"] == 0


def test_one_moving_object_on_a_line_yields_no_alignment():
    """A single target moving straight: many pairs, but one object (and collinear)."""
    pts = [[[-3.0 + 0.05 * k, 1.0 + 0.02 * k]] for k in range(80)]
    rng = np.random.default_rng(1)
    data = [(k * 0.1, np.asarray(p) + rng.normal(0, 0.03, (1, 2)),
             se2_apply(FRAME_B, np.asarray(p)) + rng.normal(0, 0.03, (1, 2)))
            for k, p in enumerate(pts)]
    al = FrameAligner(AlignerConfig(prior=None))
    statuses = _run_static(al, data)
    assert "accepted" not in statuses and al.current(8.0) is None


def test_collinear_objects_yield_no_alignment_and_are_flagged():
    al = FrameAligner(AlignerConfig(prior=None))
    line = [[-2.0, -1.0], [0.0, 0.0], [2.0, 1.0], [4.0, 2.0]]  # on y = x / 2
    statuses = _run_static(al, _static_scene(line, FRAME_B))
    # the first update has too few pairs; every later one is flagged collinear
    assert statuses[0] == "few_pairs" and set(statuses[1:]) == {"collinear"}
    assert al.current(10.0) is None
    assert al.stats["alignment_collinear"] == len(statuses) - 1
    assert al.stats["alignment_accepted"] == 0


def test_degenerate_geometry_keeps_the_prior():
    cfg = AlignerConfig(prior=(0.1, 0.0, 0.0))
    al = FrameAligner(cfg)
    _run_static(al, _static_scene([[1.0, 2.0], [3.0, 4.0]], FRAME_B))
    np.testing.assert_array_equal(al.current(10.0).params, [0.1, 0.0, 0.0])


def test_non_collinear_static_objects_align():
    al = FrameAligner(AlignerConfig(prior=None))
    pts = [[-2.0, -1.0], [0.0, 1.5], [2.0, -0.5], [1.0, 3.0]]
    statuses = _run_static(al, _static_scene(pts, FRAME_B))
    assert "accepted" in statuses
    err = al.current(6.0).params - _inverse(FRAME_B)
    assert np.hypot(*err[:2]) < 0.05 and abs(wrap_angle(err[2])) < 0.01


def test_inconsistent_jump_is_rejected_then_reset():
    pts = [[-2.0, -1.0], [0.0, 1.5], [2.0, -0.5], [1.0, 3.0]]
    cfg = AlignerConfig(prior=None, window=2.0, update_interval=0.5, max_inconsistent=4)
    al = FrameAligner(cfg)
    _run_static(al, _static_scene(pts, FRAME_B, n=40))
    before = al.current(4.0).params.copy()
    jumped = (FRAME_B[0] + 1.0, FRAME_B[1], FRAME_B[2] + 0.3)
    later = [(4.0 + t, za, zb) for t, za, zb in _static_scene(pts, jumped, n=60, seed=1)]
    statuses = _run_static(al, later)
    assert "inconsistent" in statuses
    first_bad = statuses.index("inconsistent")
    assert "reset" in statuses[first_bad:]
    reset_at = statuses.index("reset")
    assert statuses[first_bad:reset_at] == ["inconsistent"] * (cfg.max_inconsistent - 1)
    err = al.current(10.0).params - _inverse(jumped)
    assert np.hypot(*err[:2]) < 0.05 and abs(wrap_angle(err[2])) < 0.01
    assert not np.allclose(before, al.current(10.0).params)


def test_covariance_grows_with_age():
    al = FrameAligner(AlignerConfig(prior=(0.0, 0.0, 0.0)))
    al.update(0.0)
    c0, c1 = al.current(0.0).cov, al.current(100.0).cov
    np.testing.assert_allclose(c1 - c0, 100.0 * AlignerConfig().drift_cov_rate)


def test_config_validation():
    with pytest.raises(ValueError, match="window"):
        AlignerConfig(window=0.0)
    with pytest.raises(ValueError, match="min_objects"):
        AlignerConfig(min_objects=1)
    with pytest.raises(ValueError, match="prior"):
        AlignerConfig(prior=(0.0, np.nan, 0.0))


# ---------------------------------------------------------------- internals against brute force

def _random_window(rng, n_inst=12, times=None, frame=(0.7, -0.4, 0.3)):
    """An aligner fed with ``n_inst`` instants of objects seen by both robots (ids 0.., and
    100.. in the neighbour) plus clutter; ``times`` overrides the instants' stamps (any
    order, repeats allowed)."""
    al = FrameAligner(AlignerConfig())
    times = np.arange(n_inst) * 0.1 if times is None else np.asarray(times, dtype=float)
    objs = rng.uniform(-6, 6, size=(6, 2))
    for tau in times:
        seen_a = np.flatnonzero(rng.random(6) < 0.7)
        seen_b = np.flatnonzero(rng.random(6) < 0.7)
        za = objs[seen_a] + rng.normal(0, 0.15, (len(seen_a), 2))
        zb = se2_apply(frame, objs[seen_b]) + rng.normal(0, 0.15, (len(seen_b), 2))
        ia, ib = seen_a.astype(np.int64), seen_b + 100
        if rng.random() < 0.5:  # clutter
            za, ia = np.vstack([za, rng.uniform(-6, 6, (1, 2))]), np.append(ia, 50)
        Ra = np.broadcast_to(rng.uniform(0.01, 0.05) * np.eye(2), (len(za), 2, 2))
        Rb = np.broadcast_to(rng.uniform(0.01, 0.05) * np.eye(2), (len(zb), 2, 2))
        al.add_pairs(float(tau), ia, za, Ra, ib, zb, Rb)
    return al, _inverse(frame)


def _reference_inliers(al, params):
    """The documented inlier rule, written out pair by pair."""
    c = al.config
    lo, hi = al._lo, al._hi
    t, a, b = al._bt[lo:hi], al._ba[lo:hi], al._bb[lo:hi]
    p, q = al._bp[lo:hi], al._bq[lo:hi]
    r = p - q @ rotation(params[2]).T - params[:2]
    r2 = (r ** 2).sum(axis=1)
    order = sorted((i for i in range(len(t)) if r2[i] < c.inlier_distance ** 2),
                   key=lambda i: (r2[i], i))
    seen, kept = set(), []
    for i in order:  # one partner per own object and instant, least residual first
        if (t[i], a[i]) not in seen:
            seen.add((t[i], a[i]))
            kept.append(i)
    seen, kept2 = set(), []
    for i in kept:  # then per neighbour object and instant
        if (t[i], b[i]) not in seen:
            seen.add((t[i], b[i]))
            kept2.append(i)
    total = {}
    for i in range(len(t)):
        total[(a[i], b[i])] = total.get((a[i], b[i]), 0) + 1
    hits = {}
    for i in kept2:
        hits[(a[i], b[i])] = hits.get((a[i], b[i]), 0) + 1
    return sorted(i for i in kept2
                  if hits[(a[i], b[i])] / total[(a[i], b[i])] >= c.min_pair_support)


@pytest.mark.parametrize("order", ["increasing", "shuffled", "repeated"])
def test_inliers_match_the_rule_written_out(order):
    rng = np.random.default_rng({"increasing": 0, "shuffled": 1, "repeated": 2}[order])
    times = np.arange(14) * 0.1
    if order == "shuffled":
        times = rng.permutation(times)
    elif order == "repeated":
        times = np.concatenate([times, times[::3]])  # a second call at some instants
    al, true = _random_window(rng, times=times)
    w = al._window()
    assert w is not None
    assert (w.times is None) == (order == "increasing")
    for params in (true, true + [0.05, -0.05, 0.01], true + [1.0, 0.5, 0.2]):
        np.testing.assert_array_equal(al._inliers(params, w), _reference_inliers(al, params))


def test_best_hypothesis_is_the_first_least_exact_cost():
    """The bounded pre-selection returns the argmin of the exact MSAC costs, also with
    duplicated hypotheses (ties go to the first) and when no pair is an inlier (all tie)."""
    rng = np.random.default_rng(3)
    al, true = _random_window(rng, n_inst=20)
    w = al._window()
    d2 = al.config.inlier_distance ** 2
    hyp = al._hypotheses(w)
    cases = [hyp, np.vstack([hyp[5:], hyp]), np.vstack([true, true, hyp]),
             np.array([[50.0, 50.0, 0.0], [60.0, 0.0, 1.0], [-70.0, 0.0, 2.0]])]
    for h in cases:
        exact = al._msac_costs(h, np.cos(h[:, 2:3]), np.sin(h[:, 2:3]), w.p0, w.p1, w.q0,
                               w.q1, d2)
        # the exact costs themselves: truncated squared residuals summed directly
        for k in range(0, len(h), 7):
            r = w.p - w.q @ rotation(h[k, 2]).T - h[k, :2]
            np.testing.assert_allclose(exact[k], np.minimum((r ** 2).sum(1), d2).sum(),
                                       rtol=1e-12)
        assert al._best_hypothesis(h, w.p0, w.p1, w.q0, w.q1, d2) == int(np.argmin(exact))


def test_window_keeps_the_newest_pairs_within_the_window():
    """Trimming against a list model: pairs no older than ``window`` before the update
    time and, when more than ``max_samples`` are, only those among the ``max_samples``
    newest insertions; in insertion order, also when stamps arrive out of order."""
    rng = np.random.default_rng(4)
    cfg = AlignerConfig(window=1.0, max_samples=40, update_interval=0.0)
    al = FrameAligner(cfg)
    model = []
    t_now = 0.0
    for k in range(200):
        t_now += 0.05
        tau = t_now - (rng.uniform(0, 1.5) if k % 7 == 3 else 0.0)  # some late stamps
        m, n = rng.integers(1, 4), rng.integers(1, 4)
        za, zb = rng.normal(size=(m, 2)), rng.normal(size=(n, 2))
        ia, ib = rng.integers(0, 5, m), rng.integers(0, 5, n)
        al.add_pairs(tau, ia, za, np.broadcast_to(np.eye(2), (m, 2, 2)), ib, zb,
                     np.broadcast_to(np.eye(2), (n, 2, 2)))
        model += [(tau, ia[i], ib[j]) for i in range(m) for j in range(n)]
        if k % 5 == 4:
            al.update(t_now)
            fresh = [x[0] >= t_now - cfg.window for x in model]
            if sum(fresh) > cfg.max_samples:  # the cap counts positions, newest last
                fresh[:len(model) - cfg.max_samples] = [False] * (len(model) - cfg.max_samples)
            model = [x for x, f in zip(model, fresh) if f]
            lo, hi = al._lo, al._hi
            got = list(zip(al._bt[lo:hi], al._ba[lo:hi], al._bb[lo:hi]))
            assert got == model
            assert al.n_samples == len(model)


def test_dense_ranks_and_even_positions_match_numpy():
    from trackers.alignment import _dense_ranks, _even_positions
    rng = np.random.default_rng(5)
    for ids in (rng.integers(0, 30, 500), rng.integers(-10, 10, 7),
                rng.integers(-2 ** 62, 2 ** 62, 50), np.array([3, 3, 3])):
        u, inv = np.unique(ids, return_inverse=True)
        n, ranks = _dense_ranks(ids.astype(np.int64))
        assert n == len(u)
        np.testing.assert_array_equal(ranks, inv)
    for n in range(2, 400, 7):
        for num in (1, 2, 8, 150, 1000):
            if n > num:
                np.testing.assert_array_equal(
                    _even_positions(n, num),
                    np.unique(np.round(np.linspace(0, n - 1, num)).astype(np.int64)))


def _numeric_jacobian(f, p, h=1e-6):
    """Central differences of ``f (3,) -> (d,)`` at ``p``: ``(d, 3)``."""
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    return np.stack(cols, axis=1)


def test_transforms_match_the_first_order_propagation_by_finite_differences():
    """``P' = G P G^T + J cov J^T`` with J the derivative of the map w.r.t. (tx, ty, theta),
    here from finite differences of the exact map (independent of the closed form)."""
    rng = np.random.default_rng(7)
    params = np.array([0.4, -0.7, 2.3])
    B = rng.normal(size=(3, 3)) * 0.05
    cov = B @ B.T + 1e-4 * np.eye(3)  # correlated translation / rotation
    x = rng.normal(size=(5, 4)) * 3.0
    A = rng.normal(size=(5, 4, 4)) * 0.2
    P = A @ A.transpose(0, 2, 1) + 0.01 * np.eye(4)
    z = rng.normal(size=(4, 2)) * 3.0
    C = rng.normal(size=(4, 2, 2)) * 0.1
    R = C @ C.transpose(0, 2, 1) + 0.01 * np.eye(2)

    def state_map(s, p):
        c, sn = np.cos(p[2]), np.sin(p[2])
        return np.array([c * s[0] - sn * s[2] + p[0], c * s[1] - sn * s[3],
                         sn * s[0] + c * s[2] + p[1], sn * s[1] + c * s[3]])

    xo, Po = transform_states(params, cov, x, P)
    zo, Ro = transform_measurements(params, cov, z, R)
    c, s = np.cos(params[2]), np.sin(params[2])
    G = np.array([[c, 0, -s, 0], [0, c, 0, -s], [s, 0, c, 0], [0, s, 0, c]])
    Rm = G[::2, ::2]
    for k in range(len(x)):
        J = _numeric_jacobian(partial(state_map, x[k]), params)
        np.testing.assert_allclose(xo[k], state_map(x[k], params), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Po[k], G @ P[k] @ G.T + J @ cov @ J.T, rtol=1e-6, atol=1e-9)
    for k in range(len(z)):
        zmap = partial(state_map, np.array([z[k, 0], 0.0, z[k, 1], 0.0]))  # zero velocity
        J = _numeric_jacobian(zmap, params)[::2]
        np.testing.assert_allclose(zo[k], zmap(params)[::2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Ro[k], Rm @ R[k] @ Rm.T + J @ cov @ J.T, rtol=1e-6,
                                   atol=1e-9)
    for M in (Po, Ro):
        np.testing.assert_array_equal(M, M.transpose(0, 2, 1))
    # the one-pass helper of the fusion agent gives the same, up to rounding
    xa, Pa, za, Ra = _transform_states_and_measurements(params, cov, x, P, z, R)
    for got, want in ((xa, xo), (Pa, Po), (za, zo), (Ra, Ro)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    xa, Pa, za, Ra = _transform_states_and_measurements(params, None, x, P, z, R)
    np.testing.assert_allclose(Pa, transform_states(params, None, x, P)[1], rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(Ra, transform_measurements(params, None, z, R)[1], rtol=1e-12,
                               atol=1e-15)
