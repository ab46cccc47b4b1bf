"""Frame alignment: Kabsch in 2D, transforms of means and covariances (against Monte Carlo),
and the robust sliding-window aligner on two synthetic robots in different frames."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from scipy.stats import chi2
from synthetic import RobotSpec, SceneSpec, make_scene, se2_apply

from trackers.fusion.alignment import AlignerConfig, Alignment, FrameAligner
from trackers.fusion.alignment_kernels import _dense_ranks, _inliers, _instants, disagreement
from trackers.fusion.msac import (
    _approx_costs,
    _approx_costs_cs,
    _best_hypothesis,
    _cos_sin,
    _hypotheses,
    _msac_costs,
    _msac_costs_cs,
    best_hypothesis_cs,
    even_positions,
    hypotheses_cs,
)
from trackers.fusion.se2 import (
    kabsch_2d,
    rotation,
    transform_from_two_pairs,
    transform_measurements,
    transform_states,
    transform_states_and_measurements_trusted,
)
from trackers.numerics.angles import wrap_mod as wrap_angle
from trackers.numerics.reductions import argsort_stable, pairwise_sum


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
    t, a, b, p, q, _ = al.window()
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


def _kernel_inliers(al, params):
    """The compiled inlier search on the aligner's window, prepared as the estimate does."""
    t, a, b, p, q, _ = al.window()
    uniq_a, inv_a = _dense_ranks(a)
    uniq_b, inv_b = _dense_ranks(b)
    na, nb = len(uniq_a), len(uniq_b)
    starts, rows, ordered = _instants(t)
    k_ab = inv_a * nb + inv_b
    total = np.bincount(k_ab, minlength=na * nb)
    n = len(t)
    r2, keep = np.empty(n), np.empty(n, dtype=bool)
    inl = _inliers(np.asarray(params, dtype=np.float64), p[:, 0].copy(), p[:, 1].copy(),
                   q[:, 0].copy(), q[:, 1].copy(), inv_a, inv_b, na, nb, starts, rows, ordered,
                   k_ab, total, al.config.inlier_distance ** 2, al.config.min_pair_support,
                   r2, keep)
    np.testing.assert_array_equal(np.flatnonzero(keep), inl)
    rr = p - q @ rotation(params[2]).T - params[:2]
    np.testing.assert_allclose(r2, (rr ** 2).sum(axis=1), rtol=1e-12, atol=1e-12)
    return inl, ordered


@pytest.mark.parametrize("order", ["increasing", "shuffled", "repeated"])
def test_inliers_match_the_rule_written_out(order):
    rng = np.random.default_rng({"increasing": 0, "shuffled": 1, "repeated": 2}[order])
    times = np.arange(14) * 0.1
    if order == "shuffled":
        times = rng.permutation(times)
    elif order == "repeated":
        times = np.concatenate([times, times[::3]])  # a second call at some instants
    al, true = _random_window(rng, times=times)
    for params in (true, true + [0.05, -0.05, 0.01], true + [1.0, 0.5, 0.2]):
        inl, ordered = _kernel_inliers(al, params)
        assert ordered == (order == "increasing")
        np.testing.assert_array_equal(inl, _reference_inliers(al, params))


def _numpy_costs(h, p, q, d2):
    """MSAC costs the numpy way (the operations of the residual, np.minimum, .sum())."""
    out = np.empty(len(h))
    for k, (tx, ty, th) in enumerate(h):
        c, s = np.cos(th), np.sin(th)
        ex = p[:, 0] - ((c * q[:, 0] - s * q[:, 1]) + tx)
        ey = p[:, 1] - ((s * q[:, 0] + c * q[:, 1]) + ty)
        out[k] = np.minimum(ex * ex + ey * ey, d2).sum()
    return out


def _window_hypotheses(al):
    t, a, b, p, q, _ = al.window()
    starts, rows, _ = _instants(t)
    c = al.config
    return _hypotheses(a, b, p[:, 0].copy(), p[:, 1].copy(), q[:, 0].copy(), q[:, 1].copy(),
                       starts, rows, np.zeros(3), False, c.distance_tolerance, c.min_baseline,
                       c.hypothesis_instants, c.max_hypotheses)


def test_best_hypothesis_is_the_first_least_exact_cost():
    """The compiled MSAC costs equal numpy's bit for bit (same terms, pairwise summation), and
    the bounded pre-selection returns their argmin, also with duplicated hypotheses (ties go
    to the first), when no pair is an inlier (all tie) and for one or two hypotheses."""
    rng = np.random.default_rng(3)
    al, true = _random_window(rng, n_inst=20)
    _, _, _, p, q, _ = al.window()
    cols = p[:, 0].copy(), p[:, 1].copy(), q[:, 0].copy(), q[:, 1].copy()
    d2 = al.config.inlier_distance ** 2
    hyp = _window_hypotheses(al)
    assert len(hyp) > 20
    cases = [hyp, np.vstack([hyp[5:], hyp]), np.vstack([true, true, hyp]),
             np.array([[50.0, 50.0, 0.0], [60.0, 0.0, 1.0], [-70.0, 0.0, 2.0]]), hyp[:1],
             hyp[:2], np.vstack([hyp[3], hyp[3]])]
    for h in cases:
        h = np.ascontiguousarray(h)
        exact = _msac_costs(h, *cols, d2)
        np.testing.assert_array_equal(exact, _numpy_costs(h, p, q, d2))
        assert _best_hypothesis(h, *cols, d2) == int(np.argmin(exact))
    # the cheaper order stays within its documented bound of the exact costs
    gamma = (len(p) + 1) * 2.0 ** -53
    approx, exact = _approx_costs(hyp, *cols, d2), _msac_costs(hyp, *cols, d2)
    assert np.all(np.abs(approx - exact) <= 2 * gamma * exact)


def test_hypotheses_are_the_distance_consistent_minimal_samples():
    """Hypotheses against a brute-force enumeration: newest picked instant first, pairs in
    ``triu`` order, distinct objects on both sides, distances consistent, evenly capped."""
    rng = np.random.default_rng(8)
    al, _ = _random_window(rng, n_inst=15)
    c = al.config
    t, a, b, p, q, _ = al.window()
    times = np.unique(t)
    pick = np.arange(len(times))
    if len(times) > c.hypothesis_instants:
        pick = np.round(np.linspace(0, len(times) - 1, c.hypothesis_instants)).astype(int)
    want = []
    for tau in times[pick[::-1]]:
        idx = np.flatnonzero(t == tau)
        for u, v in zip(*np.triu_indices(len(idx), 1)):
            i, j = idx[u], idx[v]
            dp, dq = np.linalg.norm(p[j] - p[i]), np.linalg.norm(q[j] - q[i])
            if (a[i] != a[j] and b[i] != b[j] and abs(dp - dq) < c.distance_tolerance
                    and dp >= c.min_baseline):
                want.append(transform_from_two_pairs(np.array([[p[i], p[j]]]),
                                                     np.array([[q[i], q[j]]]))[0])
    want = np.array(want)
    if len(want) > c.max_hypotheses:
        want = want[np.round(np.linspace(0, len(want) - 1, c.max_hypotheses)).astype(int)]
    np.testing.assert_array_equal(_window_hypotheses(al), want)


def test_two_pair_transform_is_exact_and_matches_the_formula():
    rng = np.random.default_rng(9)
    q = rng.uniform(-5, 5, size=(20, 2, 2))
    true = np.column_stack([rng.uniform(-3, 3, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    p = np.stack([se2_apply(true[k], q[k]) for k in range(20)])
    est = transform_from_two_pairs(p, q)
    err = est - true
    err[:, 2] = wrap_angle(err[:, 2])
    np.testing.assert_allclose(err, 0.0, atol=1e-9)
    dp, dq = p[:, 1] - p[:, 0], q[:, 1] - q[:, 0]
    th = wrap_angle(np.arctan2(dp[:, 1], dp[:, 0]) - np.arctan2(dq[:, 1], dq[:, 0]))
    np.testing.assert_allclose(est[:, 2], th, rtol=1e-15, atol=1e-15)
    assert transform_from_two_pairs(np.zeros((0, 2, 2)), np.zeros((0, 2, 2))).shape == (0, 3)
    with pytest.raises(ValueError):
        transform_from_two_pairs(np.zeros((3, 2)), np.zeros((3, 2)))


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
        Ra = np.broadcast_to(rng.uniform(0.5, 2) * np.eye(2), (m, 2, 2))
        Rb = np.broadcast_to(rng.uniform(0.5, 2) * np.eye(2), (n, 2, 2))
        al.add_pairs(tau, ia, za, Ra, ib, zb, Rb)
        model += [(tau, ia[i], ib[j], *za[i], *zb[j],
                   1.0 / (0.5 * ((Ra[i, 0, 0] + Ra[i, 1, 1]) + (Rb[j, 0, 0] + Rb[j, 1, 1]))))
                  for i in range(m) for j in range(n)]
        if k % 5 == 4:
            al.update(t_now)
            fresh = [x[0] >= t_now - cfg.window for x in model]
            if sum(fresh) > cfg.max_samples:  # the cap counts positions, newest last
                fresh[:len(model) - cfg.max_samples] = [False] * (len(model) - cfg.max_samples)
            model = [x for x, f in zip(model, fresh) if f]
            t, a, b, p, q, w = al.window()
            got = [(t[i], a[i], b[i], *p[i], *q[i], w[i]) for i in range(len(t))]
            assert got == model
            assert al.n_samples == len(model)


def test_buffers_grow_and_keep_the_window():
    """Many pairs at once (beyond the initial buffers) arrive intact, own-major."""
    al = FrameAligner(AlignerConfig())
    rng = np.random.default_rng(10)
    for k in range(3):
        za, zb = rng.normal(size=(30, 2)), rng.normal(size=(17, 2))
        R = np.broadcast_to(np.eye(2), (30, 2, 2))
        al.add_pairs(0.1 * k, np.arange(30), za, R, np.arange(17) + 50, zb, R[:17])
    t, a, b, p, q, _ = al.window()
    assert len(t) == 3 * 30 * 17 == al.n_samples
    np.testing.assert_array_equal(a[-510:], np.repeat(np.arange(30), 17))
    np.testing.assert_array_equal(b[-510:], np.tile(np.arange(17) + 50, 30))
    np.testing.assert_array_equal(p[-510:], np.repeat(za, 17, axis=0))
    np.testing.assert_array_equal(q[-510:], np.tile(zb, (30, 1)))
    al.add_pairs(1.0, np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2, 2)), [1], [[0, 0]],
                 [np.eye(2)])
    assert al.n_samples == 3 * 30 * 17


def test_sort_ranks_instants_and_even_positions_match_numpy():
    rng = np.random.default_rng(5)
    for ids in (rng.integers(0, 30, 500), rng.integers(-10, 10, 7),
                rng.integers(-2 ** 62, 2 ** 62, 50), np.array([3, 3, 3]), np.array([7]),
                np.array([-2 ** 63, 2 ** 63 - 1, 0]), np.zeros(0, np.int64)):
        ids = ids.astype(np.int64)
        u, inv = np.unique(ids, return_inverse=True)
        uniq, ranks = _dense_ranks(ids)
        np.testing.assert_array_equal(uniq, u)
        np.testing.assert_array_equal(ranks, inv.reshape(-1))
        np.testing.assert_array_equal(argsort_stable(ids), np.argsort(ids, kind="stable"))
    for t in (np.repeat(np.arange(6) * 0.1, 3), rng.permutation(np.repeat(np.arange(9.0), 2)),
              np.array([0.5]), np.zeros(0), np.array([0.2, 0.1, 0.2, -0.0, 0.0]),
              rng.normal(size=300)):
        starts, rows, ordered = _instants(t)
        u, inv = np.unique(t, return_inverse=True)
        assert len(starts) - 1 == len(u) and ordered == bool(np.all(np.diff(t) >= 0))
        for g in range(len(u)):
            np.testing.assert_array_equal(rows[starts[g]:starts[g + 1]], np.flatnonzero(inv == g))
        np.testing.assert_array_equal(argsort_stable(t), np.argsort(t, kind="stable"))
    for n in range(2, 400, 7):
        for num in (1, 2, 8, 150, 1000):
            if n > num:
                np.testing.assert_array_equal(
                    even_positions(n, num),
                    np.unique(np.round(np.linspace(0, n - 1, num)).astype(np.int64)))


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 127, 128, 129, 255, 256, 257, 999, 1000,
                               2171, 3000])
def test_pairwise_sum_is_numpys_bit_for_bit(n):
    rng = np.random.default_rng(n)
    x = rng.exponential(size=n) * 10.0 ** rng.integers(-8, 8, n)
    assert pairwise_sum(x, 0, n) == x.sum()
    y = np.concatenate([rng.normal(size=5), x])  # an offset into a longer array
    assert pairwise_sum(y, 5, n) == x.sum()


def test_disagreement_is_the_aged_mahalanobis_distance():
    rng = np.random.default_rng(11)
    rate = AlignerConfig().drift_cov_rate
    for _ in range(20):
        A, B = rng.normal(size=(2, 3, 3)) * 0.1
        ca, cb = A @ A.T + 1e-3 * np.eye(3), B @ B.T + 1e-3 * np.eye(3)
        pa, pb = rng.normal(size=(2, 3)) * 2
        sa, sb, t = 3.0, 4.5, 4.0  # b is newer than t: not aged
        d = pb - pa
        d[2] = wrap_angle(d[2])
        S = ca + (t - sa) * rate + cb
        np.testing.assert_allclose(disagreement(pa, ca, sa, pb, cb, sb, t, rate),
                                   d @ np.linalg.solve(S, d), rtol=1e-10)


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
    xa, Pa, za, Ra = transform_states_and_measurements_trusted(params, cov, x, P, z, R)
    for got, want in ((xa, xo), (Pa, Po), (za, zo), (Ra, Ro)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    xa, Pa, za, Ra = transform_states_and_measurements_trusted(params, None, x, P, z, R)
    np.testing.assert_allclose(Pa, transform_states(params, None, x, P)[1], rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(Ra, transform_measurements(params, None, z, R)[1], rtol=1e-12,
                               atol=1e-15)


def test_measurements_map_exactly_like_zero_velocity_states():
    """The compiled measurement path is the state formula on the position entries, bit for
    bit; the identity without uncertainty leaves everything unchanged; empty inputs work."""
    rng = np.random.default_rng(12)
    params = np.array([1.3, -0.2, -2.9])
    B = rng.normal(size=(3, 3)) * 0.1
    for cov in (B @ B.T + 1e-4 * np.eye(3), None):
        z = rng.normal(size=(6, 2)) * 4.0
        C = rng.normal(size=(6, 2, 2)) * 0.1
        R = C @ C.transpose(0, 2, 1) + 0.01 * np.eye(2)
        x = np.zeros((6, 4))
        x[:, ::2] = z
        P = np.zeros((6, 4, 4))
        P[:, ::2, ::2] = R
        xo, Po = transform_states(params, cov, x, P)
        zo, Ro = transform_measurements(params, cov, z, R)
        np.testing.assert_array_equal(zo, xo[:, ::2])
        np.testing.assert_array_equal(Ro, Po[:, ::2, ::2])
    x = rng.normal(size=(3, 4))
    A = rng.normal(size=(3, 4, 4))
    P = A @ A.transpose(0, 2, 1)
    xo, Po, zo, Ro = transform_states_and_measurements_trusted(np.zeros(3), None, x, P, z, R)
    for got, want in ((xo, x), (Po, P), (zo, z), (Ro, R)):
        np.testing.assert_array_equal(got, want)
    xo, Po = transform_states(params, np.eye(3), np.zeros((0, 4)), np.zeros((0, 4, 4)))
    assert xo.shape == (0, 4) and Po.shape == (0, 4, 4)


# ------------------------------------------- cross-robot association kernel: edge cases
# (the association's behavioural tests are in test_fusion.py)

def _tracks(pos, var=0.04):
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    x = np.zeros((len(pos), 4))
    x[:, ::2] = pos
    return x, np.broadcast_to(var * np.eye(4), (len(pos), 4, 4)).copy()


def test_association_of_empty_sides_gives_fresh_global_ids():
    from trackers.fusion.cross_association import CrossAssociator
    ca = CrossAssociator()
    x, P = _tracks(np.zeros((0, 2)))
    r = ca.associate("b", [], x, P, [], np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert r.own_gids.shape == r.nbr_gids.shape == r.nbr_to_own.shape == (0,)
    r = ca.associate("b", [], x, P, [7, 9], np.ones((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2)))
    np.testing.assert_array_equal(r.nbr_gids, [0, 1])
    np.testing.assert_array_equal(r.nbr_to_own, [-1, -1])
    x, P = _tracks([[5.0, 5.0]])
    r = ca.associate("b", [3], x, P, [], np.zeros((0, 2)), np.zeros((0, 2, 2)))
    np.testing.assert_array_equal(r.own_gids, [2])
    np.testing.assert_array_equal(ca.own_gids(np.array([3, 4])), [2, 3])
    np.testing.assert_array_equal(ca.own_gids(np.array([4])), [3])  # 3 forgotten
    np.testing.assert_array_equal(ca.own_gids(np.array([3, 3])), [4, 4])  # 3 is new again
    assert ca.stats == {"links_created": 2, "links_merged": 0, "mistracks_removed": 0}


def _read_only(a):
    a = np.array(a, dtype=np.int64)
    a.flags.writeable = False
    return a


@pytest.mark.parametrize("frozen", [False, True])
def test_own_gids_after_association_forget_gone_tracks(frozen):
    """own_gids right after associate with the same (read-only: the tracker's) ids is served
    from that call; either way it forgets gone tracks, so an id that comes back is new again,
    and links that stand are kept (and may be re-checked) as before."""
    from trackers.fusion.cross_association import CrossAssociator
    ids = _read_only if frozen else (lambda a: np.array(a, dtype=np.int64))
    ca = CrossAssociator()
    R = np.broadcast_to(0.04 * np.eye(2), (2, 2, 2))
    x, P = _tracks([[0.0, 0.0], [5.0, 0.0]])
    own = ids([1, 2])
    r = ca.associate("b", own, x, P, [10, 11], np.array([[0.05, 0.0], [9.0, 9.0]]), R)
    np.testing.assert_array_equal(r.nbr_to_own, [0, -1])
    np.testing.assert_array_equal(r.own_gids, [0, 2])  # 11 took 1 before own track 2 joined
    g = ca.own_gids(own)
    np.testing.assert_array_equal(g, [0, 2])
    g[:] = -5  # a fresh array: the next answer is unaffected
    for _ in range(2):  # the links stand: same answer, nothing created
        r = ca.associate("b", own, x, P, [10, 11], np.array([[0.05, 0.0], [9.0, 9.0]]), R)
        np.testing.assert_array_equal(r.nbr_gids, [0, 1])
        np.testing.assert_array_equal(ca.own_gids(own), [0, 2])
    assert ca.stats == {"links_created": 2, "links_merged": 0, "mistracks_removed": 0}
    x1, P1 = _tracks([[5.0, 0.0]])
    own = ids([2])
    r = ca.associate("b", own, x1, P1, [11], np.array([[9.0, 9.0]]), R[:1])
    np.testing.assert_array_equal(ca.own_gids(own), [2])  # own track 1 is gone now
    np.testing.assert_array_equal(ca.own_gids(ids([1, 2])), [3, 2])  # so 1 is new again
    # another call in between: own_gids does its own work on the current table
    r = ca.associate("b", ids([1, 2]), x, P, [10], np.array([[0.05, 0.0]]), R[:1])
    np.testing.assert_array_equal(r.own_gids, [3, 2])
    # 10 was not reported last time, so its link is gone: a new link with 1's new id
    np.testing.assert_array_equal(r.nbr_gids, [3])
    assert ca.stats == {"links_created": 3, "links_merged": 0, "mistracks_removed": 0}
    np.testing.assert_array_equal(ca.own_gids(ids([2])), [2])
    np.testing.assert_array_equal(ca.own_gids(ids([1])), [4])


def test_association_ties_and_contention_follow_scipy():
    """One own track equidistant to two neighbour tracks takes the first (scipy's tie rule);
    competing admissible pairs get the optimal gated assignment (scipy on the same costs)."""
    from scipy.optimize import linear_sum_assignment

    from trackers.fusion.cross_association import CrossAssociator, track_distance2
    ca = CrossAssociator()
    x, P = _tracks([[0.0, 0.0]])
    R = np.broadcast_to(0.04 * np.eye(2), (2, 2, 2))
    r = ca.associate("b", [1], x, P, [10, 11], np.array([[0.1, 0.0], [-0.1, 0.0]]), R)
    np.testing.assert_array_equal(r.nbr_to_own, [0, -1])
    rng = np.random.default_rng(13)
    for _ in range(20):
        own = rng.uniform(-0.3, 0.3, (3, 2))
        nbr = rng.uniform(-0.3, 0.3, (3, 2))
        x, P = _tracks(own)
        R = np.broadcast_to(0.04 * np.eye(2), (3, 2, 2))
        ca = CrossAssociator()
        r = ca.associate("b", [1, 2, 3], x, P, [4, 5, 6], nbr, R)
        d2 = track_distance2(x, P, nbr, R)
        gate = ca._gate
        w = np.where(d2 <= gate, d2, gate * 3 + 1.0)
        rows, cols = linear_sum_assignment(w)
        want = np.full(3, -1)
        for i, k in zip(rows, cols):
            if d2[i, k] <= gate:
                want[k] = i
        np.testing.assert_array_equal(r.nbr_to_own, want)
        # matched pairs share the global id, the rest are distinct
        for k in range(3):
            if want[k] >= 0:
                assert r.nbr_gids[k] == r.own_gids[want[k]]
        assert len(set(r.own_gids) | set(r.nbr_gids)) == 6 - np.count_nonzero(want >= 0)


def test_hypotheses_cosines_are_the_angles_own_and_the_scorers_agree():
    """The cosines and sines the hypotheses come with are numpy's of their angles bit for
    bit, and the scorers given them return what they return computing them (also for the
    previous transform first, and for one or two hypotheses)."""
    rng = np.random.default_rng(21)
    for seed in range(6):
        al, true = _random_window(np.random.default_rng(seed), n_inst=10 + 3 * seed)
        t, a, b, p, q, _ = al.window()
        starts, rows, _ = _instants(t)
        c = al.config
        cols = p[:, 0].copy(), p[:, 1].copy(), q[:, 0].copy(), q[:, 1].copy()
        prev = true + rng.normal(0, 0.05, 3)
        for has_prev in (False, True):
            hyp, C, S = hypotheses_cs(a, b, *cols, starts, rows, prev, has_prev,
                                       c.distance_tolerance, c.min_baseline,
                                       c.hypothesis_instants, c.max_hypotheses)
            np.testing.assert_array_equal(hyp, _window_hypotheses(al) if not has_prev
                                          else np.vstack([prev, _window_hypotheses(al)]))
            np.testing.assert_array_equal(C, np.cos(hyp[:, 2]))
            np.testing.assert_array_equal(S, np.sin(hyp[:, 2]))
            Cc, Sc = _cos_sin(hyp)
            np.testing.assert_array_equal(Cc, C)
            np.testing.assert_array_equal(Sc, S)
            d2 = c.inlier_distance ** 2
            np.testing.assert_array_equal(_msac_costs_cs(hyp, C, S, *cols, d2),
                                          _numpy_costs(hyp, p, q, d2))
            np.testing.assert_array_equal(_approx_costs_cs(hyp, C, S, *cols, d2),
                                          _approx_costs(hyp, *cols, d2))
            for k in (len(hyp), 1, 2):
                h = np.ascontiguousarray(hyp[:k])
                best = best_hypothesis_cs(h, C[:k].copy(), S[:k].copy(), *cols, d2)
                assert best == _best_hypothesis(h, *cols, d2)
                assert best == int(np.argmin(_numpy_costs(h, p, q, d2)))


def test_aged_and_estimated_alignments_are_plain_dataclass_instances():
    """What :meth:`Alignment.aged` and the aligner build equals the dataclass built through
    its constructor field by field (types included) and stays frozen."""
    import dataclasses
    rate = AlignerConfig().drift_cov_rate
    a = Alignment(np.array([0.1, -0.2, 0.03]), np.diag([0.04, 0.05, 0.001]), 2.0, 12, 3)
    for t, dt in ((3.5, 1.5), (2.0, 0.0), (1.0, 0.0)):
        b = a.aged(t, rate)
        want = Alignment(a.params, a.cov + dt * rate, 2.0, 12, 3)
        assert [f.name for f in dataclasses.fields(b)] == list(vars(b))
        for f in dataclasses.fields(Alignment):
            x, y = getattr(b, f.name), getattr(want, f.name)
            assert type(x) is type(y)
            np.testing.assert_array_equal(x, y)
        with pytest.raises(dataclasses.FrozenInstanceError):
            b.stamp = 0.0
    al, true = _random_window(np.random.default_rng(4), n_inst=30, frame=(0.05, -0.05, 0.01))
    assert al.update(3.0) in ("accepted", "reset")
    cur = al.current(3.0)
    assert type(cur.stamp) is float and type(cur.n_pairs) is int and cur.n_pairs >= 10
    assert type(cur.n_objects) is int and cur.n_objects >= 2
    np.testing.assert_allclose(cur.params, true, atol=0.2)
    assert al.stats["alignment_accepted"] + al.stats["alignment_reset"] == 1


def test_association_takes_ids_of_any_integer_type_alike():
    """int64 arrays (passed as they are), lists and int32 arrays of the same ids give the same
    results and the same links over a sequence of periods."""
    from trackers.fusion.cross_association import CrossAssociator
    rng = np.random.default_rng(5)
    cas = [CrossAssociator() for _ in range(3)]
    kinds = (lambda a: np.asarray(a, np.int64), list, lambda a: np.asarray(a, np.int32))
    objs = rng.uniform(-5, 5, (6, 2))
    for _ in range(15):
        own = np.flatnonzero(rng.random(6) < 0.7)
        nbr = np.flatnonzero(rng.random(6) < 0.7)
        x, P = _tracks(objs[own] + rng.normal(0, 0.05, (len(own), 2)))
        z = objs[nbr] + rng.normal(0, 0.05, (len(nbr), 2))
        R = np.broadcast_to(0.04 * np.eye(2), (len(nbr), 2, 2))
        res = [ca.associate("b", k(own + 1), x, P, k(nbr + 20), z, R)
               for ca, k in zip(cas, kinds)]
        for r in res[1:]:
            for f in ("own_gids", "nbr_gids", "nbr_to_own"):
                np.testing.assert_array_equal(getattr(r, f), getattr(res[0], f))
        # a matched neighbour track is the same object as its own partner
        for k, o in enumerate(res[0].nbr_to_own):
            if o >= 0:
                assert own[o] == nbr[k]
    assert cas[0].stats == cas[1].stats == cas[2].stats
    assert cas[0].stats["links_created"] > 0


@pytest.mark.parametrize("prior", [None, (0.0, 0.0, 0.0)])
def test_update_current_equals_update_then_current(prior):
    """The fusion agent's combined call gives bit for bit what update() then current() give,
    and leaves the aligner in the same state, at irregular times (due and not due)."""
    spec = SceneSpec(robots=(RobotSpec((-2.0, 0.0)), RobotSpec((2.0, 0.0), frame=FRAME_B)),
                     duration=6.0)
    scene = make_scene(spec, np.random.default_rng(3))
    cfg = AlignerConfig(prior=prior, update_interval=0.35)
    a, b = FrameAligner(cfg), FrameAligner(cfg)
    rng = np.random.default_rng(4)
    ra, rb = scene.robots[0], scene.robots[1]
    seen = 0
    for k in range(len(scene.t)):
        for al in (a, b):
            al.add_pairs(scene.t[k], ra.origin[k], ra.z[k], ra.R[k], rb.origin[k] + 100,
                         rb.z[k], rb.R[k])
        t = float(scene.t[k] + rng.uniform(0.0, 0.05))
        a.update(t)
        ref = a.current(t)
        got = b.update_current(t)
        if ref is None:
            assert got is None
            continue
        seen += 1
        assert np.array_equal(got[0], ref.params) and np.array_equal(got[1], ref.cov)
        assert a.stats == b.stats and a._last_update == b._last_update
    assert seen > 0 and a.stats["alignment_accepted"] > 0
