"""Detection: DBSCAN equality with scikit-learn, scan geometry, measurement covariance, edges."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.cluster import DBSCAN
from synthetic import synthetic_scan

from trackers.perception import dbscan as dbscan_module
from trackers.perception.dbscan import dbscan
from trackers.perception.detection import DetectorConfig, detect

CYL = np.array([[2.0, 1.0], [-1.5, 2.0], [1.0, -3.0], [-3.0, -2.5]])
RADIUS = 0.2
POSE = np.array([0.3, -0.5, 0.4])


def sk_labels(p, eps, ms):
    return DBSCAN(eps=eps, min_samples=ms).fit(p).labels_


def assert_same_as_sklearn(p, eps, ms):
    ours = dbscan(p, eps, ms)
    ref = sk_labels(p, eps, ms) if len(p) else np.zeros(0, int)
    np.testing.assert_array_equal(ours, ref)
    np.testing.assert_array_equal(dbscan(p, eps, ms, backend="sklearn"), ref)


# ---------------------------------------------------------------- DBSCAN equality
coords = st.floats(-5, 5, allow_nan=False, width=64)


@settings(max_examples=150, deadline=None)
@given(
    p=arrays(np.float64, st.tuples(st.integers(1, 60), st.just(2)), elements=coords),
    eps=st.floats(0.05, 3.0),
    ms=st.integers(1, 6),
)
def test_dbscan_equals_sklearn_random(p, eps, ms):
    assert_same_as_sklearn(p, eps, ms)


@settings(max_examples=150, deadline=None)
@given(
    cells=arrays(np.int64, st.tuples(st.integers(1, 50), st.just(2)), elements=st.integers(-6, 6)),
    k=st.integers(1, 4),
    ms=st.integers(1, 5),
    dup=st.integers(0, 10),
)
def test_dbscan_equals_sklearn_dyadic_ties_and_duplicates(cells, k, ms, dup):
    # dyadic coordinates: every distance computation is exact, so many pairs sit at exactly eps
    # (axis-aligned and 3-4-5 triangles), and repeated rows are exact duplicates
    unit = 0.125
    eps = unit * [1, 2, 3, 5][k - 1]
    p = np.concatenate([cells * unit, cells[:dup] * unit])
    assert_same_as_sklearn(p, eps, ms)


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(1, 80),
    step=st.sampled_from([0.05, 0.1, 0.25, 0.3]),
    angle=st.floats(-math.pi, math.pi),
    ms=st.integers(1, 5),
    eps=st.sampled_from([0.1, 0.25, 0.3, 0.5]),
    shuffle=st.randoms(use_true_random=False),
)
def test_dbscan_equals_sklearn_collinear(n, step, angle, ms, eps, shuffle):
    t = np.arange(n) * step
    idx = list(range(n))
    shuffle.shuffle(idx)
    p = np.stack([1.0 + t * math.cos(angle), -2.0 + t * math.sin(angle)], axis=1)[idx]
    assert_same_as_sklearn(p, eps, ms)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    eps=st.sampled_from([0.1, 0.2, 0.3, 0.5]),
    ms=st.integers(1, 6),
    n_beams=st.sampled_from([90, 360, 720]),
)
def test_dbscan_equals_sklearn_on_scans(seed, eps, ms, n_beams):
    rng = np.random.default_rng(seed)
    pose = (*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi))
    circles = rng.uniform(-4.5, 4.5, (rng.integers(0, 6), 2))
    ang, r = synthetic_scan(pose, circles, 0.25, n_beams=n_beams, noise=0.01, rng=rng)
    valid = r < 8.0
    p = np.stack([r * np.cos(ang + pose[2]), r * np.sin(ang + pose[2])], axis=1)[valid]
    assert_same_as_sklearn(p, eps, ms)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    extra=st.integers(-12, 12),
    eps=st.sampled_from([0.125, 0.25, 0.3]),
    ms=st.integers(1, 5),
    shape=st.sampled_from(["uniform", "dyadic", "arcs"]),
)
def test_dense_and_grid_kernels_equal_sklearn_around_the_switch(seed, extra, eps, ms, shape):
    # both kernels directly, at sizes on either side of the switch between them: uniform
    # clouds, dyadic grids (ties at exactly eps) and interleaved noisy arcs (clusters whose
    # index ranges overlap, so the labels are not monotone in the index)
    rng = np.random.default_rng(seed)
    n = dbscan_module._DENSE_MAX_N + extra
    if shape == "uniform":
        p = rng.uniform(-2, 2, (n, 2))
    elif shape == "dyadic":
        p = rng.integers(-12, 12, (n, 2)) * 0.125
    else:
        t = rng.uniform(0, 2 * math.pi, n)
        rad = rng.choice([1.0, 1.6, 2.2], n)
        p = np.stack([rad * np.cos(t), rad * np.sin(t)], axis=1) + rng.normal(0, 0.03, (n, 2))
    x, y = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    ref = sk_labels(p, eps, ms)
    for method in (dbscan_module.DENSE, dbscan_module.GRID):
        labels, status = dbscan_module.labels_kernel(x, y, eps, ms, method)
        assert status == dbscan_module.OK
        np.testing.assert_array_equal(labels, ref)
    assert_same_as_sklearn(p, eps, ms)


@pytest.mark.parametrize("method", ["DENSE", "GRID"])
def test_labels_kernel_edge_inputs(method):
    """Both pair finders on no point, one point, duplicates and a chain whose links are all
    exactly eps (dyadic, so the squared distances equal eps**2 exactly)."""
    m = getattr(dbscan_module, method)
    labels, status = dbscan_module.labels_kernel(np.zeros(0), np.zeros(0), 0.5, 1, m)
    assert status == dbscan_module.OK and labels.shape == (0,)
    for ms, want in ((1, [0]), (2, [-1])):
        labels, status = dbscan_module.labels_kernel(np.array([1.0]), np.array([2.0]), 0.5, ms, m)
        assert status == dbscan_module.OK and labels.tolist() == want
    x = np.concatenate([np.arange(20) * 0.5, [3.0, 3.0, 20.0]])
    y = np.zeros(23)
    p = np.stack([x, y], axis=1)
    for ms in (1, 2, 3, 4):
        labels, status = dbscan_module.labels_kernel(x, y, 0.5, ms, m)
        assert status == dbscan_module.OK
        np.testing.assert_array_equal(labels, sk_labels(p, 0.5, ms))


def test_tiny_ambiguous_inputs_defer_to_sklearn():
    """n <= 11 points with a pair at exactly eps: the kernel says scikit-learn must answer
    (its brute-force distances may round either way), and dbscan does ask it."""
    p = np.array([[0.0, 0.0], [0.25, 0.0], [3.0, 3.0]])
    labels, status = dbscan_module.labels_kernel(p[:, 0].copy(), p[:, 1].copy(), 0.25, 2,
                                                 dbscan_module.AUTO)  # fmt: skip
    assert status == dbscan_module.NEEDS_SKLEARN and labels.shape == (0,)
    assert_same_as_sklearn(p, 0.25, 2)
    _, status = dbscan_module.labels_kernel(p[:, 0].copy(), p[:, 1].copy(), 0.3, 2,
                                            dbscan_module.AUTO)  # fmt: skip
    assert status == dbscan_module.OK


def test_sparse_grid_and_oversized_extent():
    """A grid far larger than the point count takes the sorted-key path; an extent beyond
    2**30 cells defers to scikit-learn. Labels equal scikit-learn's either way."""
    rng = np.random.default_rng(7)
    centres = rng.uniform(-500, 500, (40, 2))
    p = np.concatenate([c + rng.normal(0, 0.1, (5, 2)) for c in centres])
    labels, status = dbscan_module.labels_kernel(p[:, 0].copy(), p[:, 1].copy(), 0.2, 3,
                                                 dbscan_module.GRID)  # fmt: skip
    assert status == dbscan_module.OK
    np.testing.assert_array_equal(labels, sk_labels(p, 0.2, 3))
    far = np.concatenate([p, [[1e9, 0.0]]])
    _, status = dbscan_module.labels_kernel(far[:, 0].copy(), far[:, 1].copy(), 0.2, 3,
                                            dbscan_module.GRID)  # fmt: skip
    assert status == dbscan_module.NEEDS_SKLEARN
    assert_same_as_sklearn(far, 0.2, 3)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(12, 160),
    k=st.integers(1, 4),
    ms=st.integers(1, 6),
    far=st.booleans(),
)
def test_grid_table_and_sorted_paths_equal_sklearn_on_ties(seed, n, k, ms, far):
    """The grid's two ways to find candidates (a dense table of cells, and sorted keys with
    monotone sweeps when the cells far outnumber the points) against scikit-learn and the
    all-pairs kernel, on dyadic points (many pairs at exactly eps, duplicates, cells shared
    by many points). ``far`` adds isolated points a long way off, which makes the grid
    sparse and takes the sorted-keys path; they are noise, and the other labels are the
    same as without them."""
    rng = np.random.default_rng(seed)
    unit = 0.125
    eps = unit * [1, 2, 3, 5][k - 1]
    p = rng.integers(-8, 8, (n, 2)) * unit
    p = np.concatenate([p, p[: rng.integers(0, n // 4 + 1)]])  # exact duplicates
    if far:
        p = np.concatenate([p, [[400.0, 0.0], [0.0, -400.0], [400.0, 400.0]]])
    x, y = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    ref = sk_labels(p, eps, ms)
    for method in (dbscan_module.DENSE, dbscan_module.GRID, dbscan_module.AUTO):
        labels, status = dbscan_module.labels_kernel(x, y, eps, ms, method)
        assert status == dbscan_module.OK
        np.testing.assert_array_equal(labels, ref)
    if far and ms >= 2:
        near, _ = dbscan_module.labels_kernel(x[:-3].copy(), y[:-3].copy(), eps, ms,
                                              dbscan_module.GRID)  # fmt: skip
        np.testing.assert_array_equal(labels[:-3], near)
        assert (labels[-3:] == -1).all()


def test_dense_blob_many_pairs_equals_sklearn():
    """Nearly every pair within eps (a robot next to an object: hundreds of points in a few
    cells), with borders and noise around it."""
    rng = np.random.default_rng(11)
    blob = rng.normal(0, 0.08, (300, 2))
    ring = np.stack([np.cos(np.arange(40)), np.sin(np.arange(40))], axis=1) * 0.55
    p = np.concatenate([blob, ring, rng.uniform(-3, 3, (40, 2))])
    for ms in (2, 3, 8):
        ref = sk_labels(p, 0.3, ms)
        labels, status = dbscan_module.labels_kernel(p[:, 0].copy(), p[:, 1].copy(), 0.3, ms,
                                                     dbscan_module.GRID)  # fmt: skip
        assert status == dbscan_module.OK
        np.testing.assert_array_equal(labels, ref)


@pytest.mark.parametrize("method", ["DENSE", "GRID"])
@pytest.mark.parametrize("seed", range(6))
def test_shuffled_chains_merging_in_any_order_equal_sklearn(method, seed):
    """Chains of core points listed in a random order, so the union-find joins points to
    components already built on either side (some neighbours already under the current root,
    some not), with borders shared by two chains and noise between them."""
    rng = np.random.default_rng(seed)
    chains = [np.stack([np.linspace(0, 3, 31), np.full(31, 0.5 * k)], axis=1)
              for k in range(4)]  # fmt: skip
    bridge = np.stack([np.full(8, 1.5), np.linspace(0.05, 1.45, 8)], axis=1)
    noise = rng.uniform(-1, 4, (15, 2))
    p = np.concatenate(chains + [bridge, noise])
    p = p[rng.permutation(len(p))]
    for eps, ms in ((0.1, 2), (0.1, 3), (0.25, 5), (0.3, 4)):
        labels, status = dbscan_module.labels_kernel(p[:, 0].copy(), p[:, 1].copy(), eps, ms,
                                                     getattr(dbscan_module, method))  # fmt: skip
        assert status == dbscan_module.OK
        np.testing.assert_array_equal(labels, sk_labels(p, eps, ms))


def test_dbscan_large_and_empty():
    rng = np.random.default_rng(3)
    p = np.concatenate([rng.normal(0, 0.3, (3000, 2)), rng.uniform(-20, 20, (2000, 2))])
    assert_same_as_sklearn(p, 0.2, 5)
    assert dbscan(np.zeros((0, 2)), 0.3, 3).shape == (0,)


def test_dbscan_rejects_bad_arguments():
    p = np.zeros((3, 2))
    for args in [(p, 0.0, 3), (p, -1.0, 3), (p, np.nan, 3), (p, 0.3, 0), (p, 0.3, 1.5)]:
        with pytest.raises(ValueError):
            dbscan(*args)
    with pytest.raises(ValueError, match="finite"):
        dbscan(np.array([[0.0, np.nan]]), 0.3, 1)
    with pytest.raises(ValueError, match="shape"):
        dbscan(np.zeros((3, 3)), 0.3, 1)
    with pytest.raises(ValueError, match="backend"):
        dbscan(p, 0.3, 1, backend="cuda")


# ---------------------------------------------------------------- detection geometry
def scan(pose=POSE, circles=CYL, **kw):
    return synthetic_scan(pose, circles, RADIUS, **kw)


def test_detections_are_the_cylinders_and_walls_are_rejected():
    ang, r = scan()
    det = detect(r, ang, POSE, np.zeros((3, 3)), DetectorConfig(range_max=8.0))
    assert len(det.z) == len(CYL)
    assert det.n_rejected >= 1  # the walls
    d = np.linalg.norm(det.z[:, None] - CYL[None], axis=2)
    nearest = d.min(axis=1)
    assert len(set(d.argmin(axis=1))) == len(CYL)
    # the centroid of the visible arc lies between the surface and the centre, sensor side
    assert (nearest < RADIUS).all() and (nearest > 0.3 * RADIUS).all()
    # every valid beam end point is on a wall or a cylinder surface
    on_cyl = np.abs(np.linalg.norm(det.points[:, None] - CYL[None], axis=2) - RADIUS).min(1) < 1e-9
    on_wall = (np.abs(np.abs(det.points) - 5.0) < 1e-9).any(axis=1)
    assert (on_cyl | on_wall).all()
    assert (det.labels[on_wall] < 0).all()
    assert (det.sizes == np.bincount(det.labels[det.labels >= 0])).all()


def test_cylinder_centroid_correction_recovers_centres():
    ang, r = scan()
    cfg = DetectorConfig(range_max=8.0, cylinder_radius=RADIUS)
    det = detect(r, ang, POSE, np.zeros((3, 3)), cfg)
    d = np.linalg.norm(det.z[:, None] - CYL[None], axis=2).min(axis=1)
    assert (d < 1e-6).all()


def test_max_extent_discards_large_clusters():
    ang, r = scan()
    det = detect(r, ang, POSE, np.zeros((3, 3)), DetectorConfig(range_max=8.0, max_extent=0.05))
    assert len(det.z) == 0 and det.n_rejected >= len(CYL)
    assert set(np.unique(det.labels)) <= {-1, -2}


def test_pose_term_of_R_matches_numerical_jacobian():
    ang, r = scan()
    cfg = DetectorConfig(
        range_max=8.0, range_std=0.0, bearing_std=0.0, spread_scale=0.0, floor_std=1e-9
    )
    sigma = np.diag([0.04, 0.01, 0.003])
    sigma[0, 1] = sigma[1, 0] = 0.005
    det = detect(r, ang, POSE, sigma, cfg)
    h = 1e-6
    J = np.zeros((len(det.z), 2, 3))
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = h
        zp = detect(r, ang, POSE + dp, np.zeros((3, 3)), cfg).z
        zm = detect(r, ang, POSE - dp, np.zeros((3, 3)), cfg).z
        J[:, :, i] = (zp - zm) / (2 * h)
    expected = J @ sigma @ J.swapaxes(1, 2)
    np.testing.assert_allclose(det.R, expected, rtol=1e-5, atol=1e-12)


def test_sensor_term_of_R_matches_monte_carlo():
    ang, r = scan(circles=CYL[:1])
    cfg = DetectorConfig(
        range_max=8.0, range_std=0.03, bearing_std=0.01, spread_scale=0.0, floor_std=1e-9
    )
    det = detect(r, ang, POSE, np.zeros((3, 3)), cfg)
    idx = np.flatnonzero(np.isin(np.arange(len(r)), np.flatnonzero(r < 8.0)[det.labels == 0]))
    rng = np.random.default_rng(0)
    n = 4000
    zs = np.empty((n, 2))
    for k in range(n):
        rk = r[idx] + rng.normal(0, cfg.range_std, len(idx))
        ak = ang[idx] + POSE[2] + rng.normal(0, cfg.bearing_std, len(idx))
        zs[k] = [np.mean(POSE[0] + rk * np.cos(ak)), np.mean(POSE[1] + rk * np.sin(ak))]
    emp = np.cov(zs.T)
    # standard error of a sample covariance with n = 4000 is about sqrt(2/n) ~ 2.2 %
    np.testing.assert_allclose(det.R[0], emp, rtol=0.1, atol=0.1 * np.abs(emp).max())


def test_R_is_symmetric_positive_definite():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)])
        ang, r = scan(pose=pose, noise=0.01, rng=rng)
        a = rng.normal(size=(3, 3)) * 0.05
        det = detect(r, ang, pose, a @ a.T, DetectorConfig(range_max=8.0))
        np.testing.assert_array_equal(det.R, det.R.swapaxes(1, 2))
        assert (np.linalg.eigvalsh(det.R) > 0).all()


def test_R_equals_its_formula_term_by_term():
    """R against the module docstring's sum, computed here with numpy from the labelled
    points (sensor term from the beams, population covariance, J Sigma J^T, floor)."""
    rng = np.random.default_rng(4)
    ang, r = scan(noise=0.01, rng=rng)
    a = rng.normal(size=(3, 3)) * 0.05
    sigma = a @ a.T
    cfg = DetectorConfig(range_max=8.0, range_std=0.03, bearing_std=0.01, spread_scale=0.2,
                         floor_std=0.02)  # fmt: skip
    det = detect(r, ang, POSE, sigma, cfg)
    valid = (r > 0) & (r < 8.0)
    rv, av = r[valid], ang[valid] + POSE[2]
    assert len(det.z) == len(CYL)
    for k in range(len(det.z)):
        sel = det.labels == k
        pts, rr, aa = det.points[sel], rv[sel], av[sel]
        n = len(pts)
        u = np.stack([np.cos(aa), np.sin(aa)], axis=1)
        v = np.stack([-np.sin(aa), np.cos(aa)], axis=1)
        sensor = (cfg.range_std**2 * u.T @ u + ((rr * cfg.bearing_std)[:, None] * v).T
                  @ ((rr * cfg.bearing_std)[:, None] * v)) / n**2  # fmt: skip
        m = pts.mean(axis=0)
        spread = cfg.spread_scale * (pts - m).T @ (pts - m) / n
        J = np.array([[1, 0, -(m[1] - POSE[1])], [0, 1, m[0] - POSE[0]]])
        want = sensor + spread + J @ sigma @ J.T + cfg.floor_std**2 * np.eye(2)
        np.testing.assert_allclose(det.z[k], m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(det.R[k], want, rtol=1e-10, atol=1e-15)
        assert det.sizes[k] == n


def test_sklearn_backend_and_static_map_give_the_same_detections():
    """The scikit-learn backend (labels from scikit-learn between two kernel runs) gives the
    fast backend's detections, with and without map subtraction, and the labels of the
    points off the map are scikit-learn's DBSCAN of those points."""
    from trackers.perception.static_map import StaticMap

    rng = np.random.default_rng(2)
    ang, r = scan(noise=0.01, rng=rng)
    walls = StaticMap.from_boxes(walls=[[[-5, -5], [5, -5]], [[5, -5], [5, 5]],
                                        [[5, 5], [-5, 5]], [[-5, 5], [-5, -5]]])  # fmt: skip
    cov = np.eye(3) * 1e-4
    for smap in (None, walls):
        base = {"range_max": 8.0, "static_map": smap}
        fast = detect(r, ang, POSE, cov, DetectorConfig(**base))
        sk = detect(r, ang, POSE, cov, DetectorConfig(**base, backend="sklearn"))
        for f in ("z", "R", "points", "labels", "sizes"):
            np.testing.assert_array_equal(getattr(fast, f), getattr(sk, f))
        assert (fast.n_rejected, fast.n_static) == (sk.n_rejected, sk.n_static)
        free = fast.labels != -3
        raw = sk_labels(fast.points[free], 0.3, 3)
        # kept clusters renumbered in order, oversize ones -2: the partition is scikit-learn's
        lab = fast.labels[free]
        for c in np.unique(raw[raw >= 0]):
            assert len(np.unique(lab[raw == c])) == 1
        assert ((raw == -1) == (lab == -1)).all()
    assert fast.n_static > 100 and fast.n_rejected == 0  # the walls were removed, not rejected


# ---------------------------------------------------------------- edge inputs
def assert_finite(det):
    for a in (det.z, det.R, det.points):
        assert np.isfinite(a).all()
    assert det.z.shape[1:] == (2,) and det.R.shape[1:] == (2, 2)
    assert len(det.labels) == len(det.points)


def test_edge_scans():
    cfg = DetectorConfig(range_max=8.0)
    cov = np.eye(3) * 1e-4
    det = detect(np.zeros(0), np.zeros(0), POSE, cov, cfg)  # empty scan
    assert_finite(det)
    assert len(det.z) == 0 and det.n_invalid == 0 and det.n_no_return == 0

    ang = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    det = detect(np.full(360, 8.0), ang, POSE, cov, cfg)  # all no-return
    assert_finite(det)
    assert len(det.z) == 0 and len(det.points) == 0 and det.n_no_return == 360

    one = np.full(360, 8.0)
    one[10] = 2.0
    det = detect(one, ang, POSE, cov, cfg)  # one point: noise for min_samples 3
    assert len(det.z) == 0 and len(det.points) == 1 and det.labels[0] == -1
    det = detect(one, ang, POSE, cov, DetectorConfig(range_max=8.0, min_samples=1))
    assert_finite(det)
    assert len(det.z) == 1 and (np.linalg.eigvalsh(det.R) > 0).all()
    a = ang[10] + POSE[2]
    np.testing.assert_allclose(det.z[0], POSE[:2] + 2.0 * np.array([np.cos(a), np.sin(a)]))

    ang_big, r_big = scan(n_beams=10000)  # 10,000 points
    det = detect(r_big, ang_big, POSE, cov, cfg)
    assert_finite(det)
    assert len(det.z) == len(CYL)

    ang, r = scan()
    bad = r.copy()
    bad[[0, 5, 50]] = [np.nan, np.inf, -np.inf]
    bad[7] = -1.0
    det = detect(bad, ang, POSE, cov, cfg)
    assert_finite(det)
    assert det.n_invalid == 4
    assert len(det.points) == int((r < 8.0).sum()) - int((r[[0, 5, 50, 7]] < 8.0).sum())


def test_bad_detect_arguments_raise():
    ang, r = scan()
    cov = np.zeros((3, 3))
    with pytest.raises(ValueError, match="same shape"):
        detect(r[:-1], ang, POSE, cov)
    with pytest.raises(ValueError, match="pose"):
        detect(r, ang, np.array([0.0, np.nan, 0.0]), cov)
    with pytest.raises(ValueError, match="pose_cov"):
        detect(r, ang, POSE, np.full((3, 3), np.inf))
    for kw in [{"eps": 0}, {"min_samples": 0}, {"range_std": -1}, {"backend": "x"},
               {"cylinder_radius": -0.1}, {"max_extent": math.nan}]:
        with pytest.raises(ValueError, match="DetectorConfig"):
            DetectorConfig(**kw)
