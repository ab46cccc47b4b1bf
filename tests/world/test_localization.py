"""Localization EKF against independent truth: exact unicycle kinematics and chi-square bounds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import binom, chi2

from dkcf_env.world.localization import FixRegion, LocalizationSpec, Localizer
from trackers.numerics.angles import wrap_exact as wrap_angle

R_WHEEL, BASE, DT = 0.05, 0.3, 0.1
N_RUNS = 60


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def _unicycle(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact pose after driving at constant (v, w) for dt (closed-form circle; for a nearly
    straight step, whose closed form cancels badly, the line at the mean heading, off by
    O(v dt (w dt)^2) < 1e-13 m)."""
    x, y, th = pose
    if abs(w * dt) > 1e-6:
        x += v / w * (math.sin(th + w * dt) - math.sin(th))
        y -= v / w * (math.cos(th + w * dt) - math.cos(th))
    else:
        x += v * dt * math.cos(th + w * dt / 2)
        y += v * dt * math.sin(th + w * dt / 2)
    return np.array([x, y, float(_wrap(th + w * dt))])


def _wheels(v: float, w: float, dt: float) -> np.ndarray:
    """True wheel rotation increments [left, right] in rad for (v, w) held over dt."""
    return np.array([(v - w * BASE / 2) * dt / R_WHEEL, (v + w * BASE / 2) * dt / R_WHEEL])


def _run(spec, seed, T=10.0, phys_slip=0.0, start=None, cmds=None):
    """One seeded run with varied commands. Returns (errors (n,3), covs (n,3,3), truth (n,3),
    localizer). ``phys_slip``: fractional std of a per-wheel perturbation of the TRUE motion
    that the encoders do not see (stands in for physical slip in MuJoCo)."""
    rng = np.random.default_rng(seed)
    world = np.random.default_rng(100_000 + seed)
    pose = np.array([0.0, 0.0, world.uniform(-np.pi, np.pi)]) if start is None else start
    loc = Localizer(spec, R_WHEEL, BASE, pose, rng)
    n = round(T / DT)
    errs, covs, truth = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3))
    for k in range(n):
        if cmds is not None:
            v, w = cmds(k)
        elif k % 10 == 0:
            v, w = world.uniform(0.0, 0.4), world.uniform(-1.2, 1.2)
        dphi = _wheels(v, w, DT)
        eff = dphi * (1.0 + phys_slip * world.standard_normal(2))
        ve = R_WHEEL * (eff[0] + eff[1]) / 2 / DT
        we = R_WHEEL * (eff[1] - eff[0]) / BASE / DT
        pose = _unicycle(pose, ve, we, DT)
        loc.step(dphi, pose, (k + 1) * DT, DT)
        e = loc.pose - pose
        e[2] = _wrap(e[2])
        errs[k], covs[k], truth[k] = e, loc.cov, pose
    return errs, covs, truth, loc


def _anees(spec, n_runs=N_RUNS, **kw):
    """Average NEES over runs at every step (n_steps,)."""
    nees = []
    for s in range(n_runs):
        e, P, _, _ = _run(spec, s, **kw)
        nees.append(np.einsum("ki,kij,kj->k", e, np.linalg.inv(P), e))
    return np.mean(nees, axis=0)


def _assert_consistent(anees, n_runs=N_RUNS):
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    checkpoints = anees[9::10]  # once per second
    inside = (checkpoints >= lo) & (checkpoints <= hi)
    assert inside.mean() >= 0.9, (lo, hi, checkpoints)
    assert lo <= anees[-1] <= hi, (lo, hi, anees[-1])
    assert lo <= anees.mean() <= hi, (lo, hi, anees.mean())


IDEAL = {"unmodelled_slip": 0.0}  # the test's truth is exact kinematics


@pytest.mark.parametrize("preset", ["accurate", "drifting"])
def test_nees_dead_reckoning(preset):
    spec = dataclasses.replace(getattr(LocalizationSpec, preset)(), fix_rate=0.0, **IDEAL)
    anees = _anees(spec)
    _assert_consistent(anees)


@pytest.mark.parametrize("preset", ["accurate", "drifting"])
def test_nees_with_fixes(preset):
    # drifting keeps its default regions (absent and degraded fixes): consistency there too
    spec = dataclasses.replace(getattr(LocalizationSpec, preset)(), **IDEAL)
    anees = _anees(spec, T=15.0)
    _assert_consistent(anees)


def test_unmodelled_slip_term_covers_physical_slip():
    base = dataclasses.replace(LocalizationSpec.accurate(), fix_rate=0.0, unmodelled_slip=0.05)
    _assert_consistent(_anees(base, phys_slip=0.05))
    # without the term the same truth is far outside the bound: the term is needed
    blind = dataclasses.replace(base, unmodelled_slip=0.0)
    anees = _anees(blind, phys_slip=0.05)
    assert anees[-1] > chi2.ppf(0.975, 3 * N_RUNS) / N_RUNS


def test_drifting_error_larger_than_accurate():
    def rms(spec):
        e = np.array([_run(spec, s, T=15.0)[0][-1] for s in range(40)])
        return np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)), np.sqrt(np.mean(e[:, 2] ** 2))

    pos_d, yaw_d = rms(LocalizationSpec.drifting())
    pos_a, yaw_a = rms(LocalizationSpec.accurate())
    assert pos_d > 3 * pos_a
    assert yaw_d > 3 * yaw_a


def test_noise_free_odometry_is_exact_arc():
    spec = LocalizationSpec(encoder_noise=0.0, encoder_floor=0.0, slip_rate=0.0,
                            unmodelled_slip=0.0, fix_rate=0.0, initial_std=(0.0, 0.0, 0.0))
    cmds = [(0.3, 0.0), (0.2, 1.5), (0.0, -2.0), (0.35, -0.4), (0.1, 1e-9)]
    e, P, truth, loc = _run(spec, 0, T=5.0, cmds=lambda k: cmds[k // 10],
                            start=np.array([1.0, -2.0, 3.0]))
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
    np.testing.assert_allclose(loc.odom, [0.1, 1e-9], atol=1e-12)
    np.testing.assert_array_equal(P[-1], np.zeros((3, 3)))
    assert np.ptp(truth[:, 2]) > 3  # the heading actually wrapped through +-pi


def _motion(pose: np.ndarray, dl: float, dr: float) -> np.ndarray:
    """Pose after wheel increments (dl, dr) rad over one period, via the exact unicycle."""
    v = R_WHEEL * (dl + dr) / 2 / DT
    w = R_WHEEL * (dr - dl) / BASE / DT
    return _unicycle(pose.copy(), v, w, DT)


def _num_jac(f, x0, eps=1e-6):
    cols = []
    for i in range(len(x0)):
        d = np.zeros(len(x0))
        d[i] = eps
        diff = f(x0 + d) - f(x0 - d)
        diff[2] = _wrap(diff[2])
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=1)


def test_covariance_propagation_matches_numerical_jacobians():
    # noise-free readings (measured == true), so the test knows the EKF's exact inputs;
    # the only modelled noise is the (not injected) unmodelled-slip term
    k_slip = 0.05
    spec = LocalizationSpec(encoder_noise=0.0, encoder_floor=0.0, slip_rate=0.0,
                            unmodelled_slip=k_slip, fix_rate=0.0,
                            initial_std=(0.05, 0.08, 0.3))
    loc = Localizer(spec, R_WHEEL, BASE, np.array([0.5, -0.2, 2.0]), np.random.default_rng(4))
    world = np.random.default_rng(5)
    pose = loc.pose
    for k in range(40):
        v, w = world.uniform(-0.4, 0.4), world.uniform(-2.5, 2.5)
        dl, dr = _wheels(v, w, DT)
        mean, P = loc.pose, loc.cov
        F = _num_jac(lambda p, dl=dl, dr=dr: _motion(p, dl, dr), mean)
        G = _num_jac(lambda u, m=mean: _motion(m, u[0], u[1]), np.array([dl, dr]))
        V = np.diag([(k_slip * dl) ** 2, (k_slip * dr) ** 2])
        expected = F @ P @ F.T + G @ V @ G.T
        loc.step(np.array([dl, dr]), pose, (k + 1) * DT, DT)
        np.testing.assert_allclose(loc.cov, expected, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(loc.pose[:2], _motion(mean, dl, dr)[:2], atol=1e-12)
    assert abs(loc.cov[0, 1]) > 1e-4  # the cross terms were exercised


def test_encoder_floor_at_rest():
    floor = 1e-3
    spec = LocalizationSpec(encoder_noise=0.0, encoder_floor=floor, slip_rate=0.0,
                            unmodelled_slip=0.0, fix_rate=0.0, initial_std=(0.0, 0.0, 0.0))
    n_steps, yaw_err = 30, []
    for s in range(400):
        loc = Localizer(spec, R_WHEEL, BASE, np.zeros(3), np.random.default_rng(s))
        for k in range(n_steps):
            loc.step(np.zeros(2), np.zeros(3), (k + 1) * DT, DT)
        yaw_err.append(loc.pose[2])
    # each step adds two independent wheel errors of std `floor`
    var_true = n_steps * 2 * (R_WHEEL / BASE * floor) ** 2
    assert loc.cov[2, 2] == pytest.approx(var_true, rel=0.02)
    lo, hi = chi2.ppf([0.005, 0.995], 400) / 400
    assert lo <= np.mean(np.square(yaw_err)) / var_true <= hi


def _straight_run(spec, speed=0.2, T=15.0, seed=1):
    loc = Localizer(spec, R_WHEEL, BASE, np.zeros(3), np.random.default_rng(seed))
    pose = np.zeros(3)
    rows = []
    for k in range(round(T / DT)):
        pose = _unicycle(pose, speed, 0.0, DT)
        before = loc.stats["fixes"]
        loc.step(_wheels(speed, 0.0, DT), pose, (k + 1) * DT, DT)
        rows.append((pose[0], loc.stats["fixes"] - before, np.trace(loc.cov)))
    return np.array(rows)


def test_no_fixes_in_absent_region_and_covariance_grows():
    spec = dataclasses.replace(
        LocalizationSpec.accurate(), fix_rate=2.0,
        fix_regions=(FixRegion(1.0, -1.0, math.inf, 1.0, rate_scale=0.0),),
    )
    rows = _straight_run(spec)  # x from 0 to 3 m
    inside = rows[:, 0] >= 1.0
    assert rows[inside, 1].sum() == 0
    assert rows[~inside, 1].sum() >= 2.0 * 5.0 - 1  # ~2 Hz for the 5 s before x = 1
    tr = rows[inside, 2]
    assert np.all(np.diff(tr) > 0)
    assert tr[-1] > 5 * rows[~inside, 2].max()


def test_degraded_region_rate_and_std():
    region = FixRegion(-math.inf, -math.inf, math.inf, math.inf, rate_scale=0.25, std_scale=3.0)
    spec = dataclasses.replace(LocalizationSpec.accurate(), fix_rate=4.0, fix_regions=(region,))
    rows = _straight_run(spec, T=20.0)
    assert abs(rows[:, 1].sum() - 4.0 * 0.25 * 20.0) <= 1
    # a degraded fix leaves a larger covariance than a normal one (same history otherwise)
    normal = _straight_run(dataclasses.replace(spec, fix_regions=()), T=20.0)
    assert rows[-1, 2] > normal[-1, 2]


def test_fix_rate_and_slip_rate_statistics():
    spec = LocalizationSpec(slip_rate=0.8, fix_rate=3.0)
    loc = Localizer(spec, R_WHEEL, BASE, np.zeros(3), np.random.default_rng(7))
    n = 5000
    for k in range(n):
        loc.step(_wheels(0.2, 0.1, DT), np.zeros(3), (k + 1) * DT, DT)
    st = loc.stats
    assert st["steps"] == n
    assert abs(st["fixes"] - 3.0 * n * DT) <= 1
    p = 1 - math.exp(-0.8 * DT)
    lo, hi = binom.interval(0.999, 2 * n, p)
    assert lo <= st["slip_events"] <= hi


@pytest.mark.parametrize(
    "cmds",
    [lambda k: (0.05, 0.6),  # several full turns, crossing the seam repeatedly
     lambda k: (0.05, -0.05 if (k // 5) % 2 else 0.05)],  # dithering across the seam
    ids=["turning", "on_seam"],
)
def test_yaw_wrap_around_with_fixes(cmds):
    spec = dataclasses.replace(LocalizationSpec.accurate(), fix_rate=5.0, **IDEAL)
    start = np.array([0.0, 0.0, math.pi - 0.0125])
    e, P, truth, loc = _run(spec, 3, T=30.0, cmds=cmds, start=start)
    assert np.any(truth[:, 2] > 3.1) and np.any(truth[:, 2] < -3.1)
    assert loc.stats["fixes"] >= 140
    assert np.all(np.abs(e[:, 2]) < 5 * np.sqrt(P[:, 2, 2]))
    assert np.all(np.abs(e[:, 2]) < 0.1)
    assert -math.pi < loc.pose[2] <= math.pi


def test_pose_yaw_stays_in_half_open_interval():
    spec = dataclasses.replace(LocalizationSpec.drifting(), fix_regions=())
    loc = Localizer(spec, R_WHEEL, BASE, np.array([0.0, 0.0, math.pi]), np.random.default_rng(0))
    for k in range(300):
        loc.step(_wheels(0.0, 3.0, DT), np.array([0.0, 0.0, wrap_angle(3.0 * k * DT)]),
                 (k + 1) * DT, DT)
        assert -math.pi < loc.pose[2] <= math.pi


def test_wrap_angle():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    xs = np.linspace(-20, 20, 1001)
    w = np.array([wrap_angle(x) for x in xs])
    assert np.all((w > -math.pi) & (w <= math.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(xs), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(xs), atol=1e-12)


def test_covariance_symmetric_psd():
    _e, P, _, _ = _run(LocalizationSpec.drifting(), 5, T=20.0)
    np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
    assert np.linalg.eigvalsh(P).min() > 0


def test_deterministic_per_seed():
    a = _run(LocalizationSpec.drifting(), 11)
    b = _run(LocalizationSpec.drifting(), 11)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    spec = LocalizationSpec.drifting()
    pose = np.zeros(3)
    la = Localizer(spec, R_WHEEL, BASE, pose, np.random.default_rng(1))
    lb = Localizer(spec, R_WHEEL, BASE, pose, np.random.default_rng(2))
    for loc in (la, lb):
        for k in range(20):
            loc.step(_wheels(0.3, 0.2, DT), pose, (k + 1) * DT, DT)
    assert not np.array_equal(la.pose, lb.pose)


def test_initial_belief_matches_initial_std():
    spec = LocalizationSpec(initial_std=(0.1, 0.2, 0.05))
    p0 = np.array([1.0, 2.0, 0.5])
    e = np.array([Localizer(spec, R_WHEEL, BASE, p0, np.random.default_rng(s)).pose - p0
                  for s in range(400)])
    loc = Localizer(spec, R_WHEEL, BASE, p0, np.random.default_rng(0))
    np.testing.assert_allclose(loc.cov, np.diag([0.01, 0.04, 0.0025]))
    nees = np.einsum("ki,ij,kj->k", e, np.linalg.inv(loc.cov), e).mean()
    lo, hi = chi2.ppf([0.005, 0.995], 3 * 400) / 400
    assert lo <= nees <= hi


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"encoder_noise": -0.1}, "encoder_noise"),
        ({"encoder_floor": math.nan}, "encoder_floor"),
        ({"slip_rate": math.inf}, "slip_rate"),
        ({"slip_std": -1.0}, "slip_std"),
        ({"unmodelled_slip": "0.1"}, "unmodelled_slip"),
        ({"fix_rate": -2.0}, "fix_rate"),
        ({"fix_std": (0.1, 0.0, 0.1)}, "fix_std"),
        ({"fix_std": (0.1, 0.1)}, "fix_std"),
        ({"initial_std": (0.1, -0.1, 0.1)}, "initial_std"),
        ({"initial_std": (0.1, 0.1, math.nan)}, "initial_std"),
        ({"fix_regions": FixRegion(0, 0, 1, 1)}, "fix_regions"),
        ({"fix_regions": ((0, 0, 1, 1),)}, "fix_regions"),
    ],
)
def test_invalid_spec_raises(kwargs, field):
    with pytest.raises(ValueError, match=field) as exc:
        LocalizationSpec(**kwargs)
    value = next(iter(kwargs.values()))
    if not isinstance(value, (list, tuple)):
        assert repr(value) in str(exc.value) or str(value) in str(exc.value)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((1.0, 0.0, 1.0, 1.0), "xmin"),
        ((0.0, 2.0, 1.0, 1.0), "ymin"),
        ((math.nan, 0.0, 1.0, 1.0), "xmin"),
        ((0.0, 0.0, 1.0, 1.0, -0.5), "rate_scale"),
        ((0.0, 0.0, 1.0, 1.0, 1.0, 0.0), "std_scale"),
    ],
)
def test_invalid_region_raises(args, field):
    with pytest.raises(ValueError, match=field):
        FixRegion(*args)


def test_bad_step_input_raises_and_keeps_state():
    loc = Localizer(LocalizationSpec(), R_WHEEL, BASE, np.zeros(3), np.random.default_rng(0))
    loc.step(_wheels(0.2, 0.1, DT), np.zeros(3), 0.1, DT)
    pose, cov, stats = loc.pose, loc.cov, loc.stats
    bad = [
        ((np.array([np.nan, 0.0]), np.zeros(3), 0.2, DT), "wheel_dphi"),
        ((np.zeros(3), np.zeros(3), 0.2, DT), "wheel_dphi"),
        ((np.zeros(2), np.array([0.0, np.inf, 0.0]), 0.2, DT), "true_pose"),
        ((np.zeros(2), np.zeros(3), math.nan, DT), "t"),
        ((np.zeros(2), np.zeros(3), 0.05, DT), "t must not decrease"),
        ((np.zeros(2), np.zeros(3), 0.2, 0.0), "dt"),
        ((np.zeros(2), np.zeros(3), 0.2, -0.1), "dt"),
    ]
    for args, field in bad:
        with pytest.raises(ValueError, match=field):
            loc.step(*args)
    np.testing.assert_array_equal(loc.pose, pose)
    np.testing.assert_array_equal(loc.cov, cov)
    assert loc.stats == stats
    # properties are copies: mutating them does not touch the filter
    loc.pose[0] = 99.0
    loc.cov[0, 0] = 99.0
    np.testing.assert_array_equal(loc.pose, pose)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"wheel_radius": 0.0}, "wheel_radius"), ({"wheel_base": math.inf}, "wheel_base"),
     ({"initial_pose": np.zeros(2)}, "initial_pose"),
     ({"initial_pose": np.array([0.0, np.nan, 0.0])}, "initial_pose")],
)
def test_bad_constructor_raises(kwargs, field):
    args = {"spec": LocalizationSpec(), "wheel_radius": R_WHEEL, "wheel_base": BASE,
            "initial_pose": np.zeros(3), "rng": np.random.default_rng(0)} | kwargs
    with pytest.raises(ValueError, match=field):
        Localizer(**args)


def test_presets_are_frozen_and_distinct():
    d, a = LocalizationSpec.drifting(), LocalizationSpec.accurate()
    assert a == LocalizationSpec()
    assert d.fix_rate < a.fix_rate and d.encoder_noise > a.encoder_noise
    assert any(r.rate_scale == 0 for r in d.fix_regions)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.fix_rate = 1.0  # type: ignore[misc]
    custom = LocalizationSpec.drifting(fix_regions=())
    assert custom.fix_regions == ()
    listed = LocalizationSpec(fix_regions=[FixRegion(0, 0, 1, 1)])
    assert listed.fix_regions == (FixRegion(0, 0, 1, 1),)
    hash(listed)


def test_compiled_wrap_is_the_ieee_remainder():
    """The compiled wrap (fmod-based) equals math.remainder bit for bit, at multiples of pi,
    their neighbours, signed zeros and huge angles."""
    pts = [k * math.pi for k in range(-40, 41)] + [0.0, -0.0, 1e300, -1e300, 5e-324, -5e-324]
    pts += [float(np.nextafter(k * math.pi, d)) for k in range(-9, 10) for d in (-10.0, 10.0)]
    pts += np.random.default_rng(0).normal(0.0, 50.0, 20000).tolist()
    for a in pts:
        w = math.remainder(a, 2.0 * math.pi)
        ref = math.pi if w == -math.pi else w
        assert math.copysign(1.0, wrap_angle(a)) == math.copysign(1.0, ref)
        assert wrap_angle(a) == ref, a


def _reference_ekf(spec, p0, rng, steps):
    """The filter written with numpy matrices (F, G, Joseph form), drawing the generator in the
    documented order; yields (pose, P, odom) after each step."""
    from dkcf_env.world.localization import FIX_CHUNK, STEP_CHUNK

    std = np.array(spec.initial_std)
    x = p0 + std * rng.standard_normal(3)
    x[2] = _wrap(x[2])
    P = np.diag(std**2)
    phase = rng.random()
    noise, fixes = [], []
    for dphi, true, dt in steps:
        if not noise:
            u, g = rng.random((STEP_CHUNK, 2)), rng.standard_normal((STEP_CHUNK, 4))
            noise = list(zip(u, g))[::-1]
        u, g = noise.pop()
        p_slip = -math.expm1(-spec.slip_rate * dt)
        m = dphi + np.sqrt(spec.encoder_noise**2 * np.abs(dphi) + spec.encoder_floor**2) * g[:2]
        m += np.where(u < p_slip, spec.slip_std * g[2:] * dphi, 0.0)
        var = (spec.encoder_noise**2 * np.abs(m) + spec.encoder_floor**2
               + (p_slip * spec.slip_std**2 + spec.unmodelled_slip**2) * m**2)
        ds, dth = 0.5 * R_WHEEL * m.sum(), R_WHEEL * (m[1] - m[0]) / BASE
        h = 0.5 * dth
        k = np.sinc(h / np.pi)
        dk = -h / 6.0 if abs(h) < 1e-4 else 0.5 * (h * np.cos(h) - np.sin(h)) / h**2
        a = x[2] + h
        d = ds * k * np.array([np.cos(a), np.sin(a)])
        J = np.array([[k * np.cos(a), ds * dk * np.cos(a) - 0.5 * d[1]],
                      [k * np.sin(a), ds * dk * np.sin(a) + 0.5 * d[0]], [0.0, 1.0]])
        G = J @ np.array([[0.5 * R_WHEEL, 0.5 * R_WHEEL], [-R_WHEEL / BASE, R_WHEEL / BASE]])
        F = np.eye(3)
        F[:2, 2] = -d[1], d[0]
        x = np.array([x[0] + d[0], x[1] + d[1], _wrap(x[2] + dth)])
        P = F @ P @ F.T + G @ np.diag(var) @ G.T
        phase += spec.fix_rate * dt
        if phase >= 1.0:
            n = math.floor(phase)
            phase -= n
            if not fixes:
                fixes = list(rng.standard_normal((FIX_CHUNK, 3)))[::-1]
            Rf = np.diag((np.array(spec.fix_std) / math.sqrt(n)) ** 2)
            zf = true + np.sqrt(np.diag(Rf)) * fixes.pop()
            y = zf - x
            y[2] = _wrap(y[2])
            K = P @ np.linalg.inv(P + Rf)
            x = x + K @ y
            x[2] = _wrap(x[2])
            A = np.eye(3) - K
            P = A @ P @ A.T + K @ Rf @ K.T
        yield x, P, np.array([ds / dt, dth / dt])


def test_filter_equals_a_numpy_matrix_ekf_over_many_chunks():
    """Against the EKF written with numpy matrices from the documented draws: every step of
    600 periods (3 noise chunks, more than one fix-noise chunk at 3 fixes per period)."""
    spec = dataclasses.replace(LocalizationSpec.drifting(), fix_regions=(), fix_rate=25.0)
    p0 = np.array([0.5, -1.0, 3.0])
    rng = np.random.default_rng(7)
    steps = [(np.array([0.3 + 0.2 * math.sin(0.05 * k), 0.4]), np.array([0.1 * k, 0.0, 0.2]),
              [0.1, 0.12][k % 2]) for k in range(600)]
    loc = Localizer(spec, R_WHEEL, BASE, p0, np.random.default_rng(7))
    t = 0.0
    for (dphi, true, dt), (x, P, odom) in zip(steps, _reference_ekf(spec, p0, rng, steps)):
        t += dt
        loc.step(dphi, true, t, dt)
        np.testing.assert_allclose(loc.pose[:2], x[:2], rtol=0, atol=1e-9)
        assert abs(_wrap(loc.pose[2] - x[2])) < 1e-9
        np.testing.assert_allclose(loc.cov, P, rtol=1e-7, atol=1e-15)
        np.testing.assert_allclose(loc.odom, odom, rtol=1e-12, atol=1e-15)
    assert loc.stats["fixes"] == 600 and loc.stats["steps"] == 600


def test_step_and_step_validated_agree():
    a, b = (Localizer(LocalizationSpec.drifting(), R_WHEEL, BASE, np.zeros(3),
                      np.random.default_rng(2)) for _ in range(2))
    for k in range(300):
        dphi, true = np.array([0.2, 0.25]), np.array([0.01 * k, -0.02 * k, 0.1])
        a.step(dphi, true, 0.1 * (k + 1), 0.1)
        b.step_trusted(0.2, 0.25, 0.01 * k, -0.02 * k, 0.1, 0.1 * (k + 1), 0.1)
        assert a.belief() == b.belief()
    assert a.stats == b.stats and a.stats["slip_events"] > 0
    np.testing.assert_array_equal(a.belief_view, np.array(a.belief()))
    assert not a.belief_view.flags.writeable
