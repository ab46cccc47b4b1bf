"""LocalAgent and the variant registry on analytic lidar scans of moving cylinders."""

import dataclasses

import numpy as np
import pytest
from synthetic import StreamSpec, make_stream, mot_summary, synthetic_scan

import trackers
from trackers.perception.agent import LocalAgent
from trackers.perception.detection import DetectorConfig
from trackers.perception.tracker import TrackerConfig
from trackers.protocol import TrackingAgent
from trackers.variants import VARIANTS, VariantConfig, configure, make_agent, variant_names

N_BEAMS = 360
ANGLES = np.linspace(-np.pi, np.pi, N_BEAMS, endpoint=False)
RANGE_MAX = 8.0
RADIUS = 0.2
POSE_COV = np.diag([1e-4, 1e-4, 1e-5])


def obs_for(pose, circles, rng, n_beams=N_BEAMS):
    _, r = synthetic_scan(pose, circles, RADIUS, n_beams=n_beams, range_max=RANGE_MAX,
                          noise=0.01, rng=rng)
    return {
        "scan": r.astype(np.float32),
        "pose": np.asarray(pose, np.float32),
        "pose_cov": POSE_COV.astype(np.float32),
        "odom": np.zeros(2, np.float32),
    }


def episode(agent, seconds=40.0, seed=0):
    """Cylinders moving on lines in a 10 m room, robot circling slowly and turning."""
    rng = np.random.default_rng(seed)
    spec = StreamSpec(n_targets=3, duration=seconds, area=(-4.0, 4.0, -4.0, 4.0),
                      length=(2.0, 4.0), clearance=1.2, speed=(0.2, 0.5), clutter_rate=0.0)
    stream = make_stream(spec, rng)
    frames = []
    for k, t in enumerate(stream.t):
        pose = (0.5 * np.cos(0.05 * t), 0.5 * np.sin(0.05 * t), np.angle(np.exp(0.3j * t)))
        frames.append(agent.observe(obs_for(pose, stream.truth_pos(k), rng), float(t)))
    return stream, frames


def test_registry_and_factory():
    assert "local" in variant_names()
    assert variant_names() == list(VARIANTS)
    with pytest.raises(TypeError):
        VARIANTS["mine"] = VARIANTS["local"]  # read-only registry
    agent = make_agent("local", "robot_0", beam_angles=ANGLES, range_max=RANGE_MAX)
    assert isinstance(agent, TrackingAgent) and isinstance(agent, LocalAgent)
    assert trackers.make_agent is make_agent
    a2 = make_agent("local", "robot_1", beam_angles=ANGLES, range_max=RANGE_MAX,
                    overrides={"tracker.max_misses": 9, "detector": DetectorConfig(eps=0.2)})
    assert a2.tracker.config.max_misses == 9 and a2.detector_config.eps == 0.2
    assert a2.detector_config.range_max == RANGE_MAX
    cfg = configure("local", {"tracker": TrackerConfig(confirm_hits=2)})
    assert cfg.tracker.confirm_hits == 2 and VARIANTS["local"].tracker.confirm_hits == 3
    custom = dataclasses.replace(VARIANTS["local"], description="mine")
    assert isinstance(make_agent(custom, "r", beam_angles=ANGLES, range_max=5.0), LocalAgent)
    bad = [
        {"variant": "nope"},
        {"tracker.no_such_field": 1},
        {"sensor": 1},
        {"tracker": DetectorConfig()},
        {"aligner.x": 1},
        {"tracker.max_misses": 0},
        {"tracker.max_misses.x": 1},
    ]
    for kw in bad:
        variant = kw.pop("variant", "local")
        with pytest.raises(ValueError):
            make_agent(variant, "r", beam_angles=ANGLES, range_max=RANGE_MAX, overrides=kw)
    # the keyword spelling of earlier versions is refused, naming the dotted path to use
    with pytest.raises(ValueError, match=r"'tracker__max_misses'.*'tracker\.max_misses'"):
        configure("local", {"tracker__max_misses": 9})
    for args in [{"beam_angles": np.array([np.nan]), "range_max": 8.0},
                 {"beam_angles": ANGLES, "range_max": 0.0}]:
        with pytest.raises(ValueError, match="robot_9"):
            make_agent("local", "robot_9", **args)
    assert isinstance(VARIANTS["local"], VariantConfig)


def test_tracks_moving_cylinders_from_scans():
    agent = make_agent("local", "robot_0", beam_angles=ANGLES, range_max=RANGE_MAX,
                       overrides={"detector.cylinder_radius": RADIUS})
    stream, frames = episode(agent)
    summary = mot_summary(stream, frames, max_distance=0.3)
    assert summary["mota"] >= 0.9, summary
    assert summary["num_false_positives"] <= 0.01 * summary["num_objects"]
    # global tracks are the local ones, no messages are produced
    assert agent.global_tracks() is agent.local_tracks()
    assert agent.outbox(stream.t[-1]) is None
    assert agent.fuse(["m1", "m2"], stream.t[-1]) is agent.local_tracks()
    s = agent.stats
    assert s["scans"] == len(stream.t) and s["messages_ignored"] == 2
    assert s["clusters_rejected"] >= len(stream.t)  # the walls, every scan
    z, R = agent.last_detections()
    assert z.shape[1:] == (2,) and R.shape == (len(z), 2, 2)


def test_uncorrected_centroids_are_biased_toward_the_sensor():
    agent = make_agent("local", "robot_0", beam_angles=ANGLES, range_max=RANGE_MAX)
    stream, frames = episode(agent, seconds=10.0)
    errs = []
    for k, f in enumerate(frames[20:], start=20):
        truth = stream.truth_pos(k)
        for p in f.pos:
            d = np.linalg.norm(truth - p, axis=1)
            errs.append(d.min())
    errs = np.array(errs)
    assert len(errs) > 0
    # arc centroid: between 0.3 r and r from the centre (noise-free value ~0.6-0.8 r)
    assert 0.3 * RADIUS < np.median(errs) < RADIUS


def test_edge_observations():
    rng = np.random.default_rng(0)
    agent = make_agent("local", "robot_0", beam_angles=ANGLES, range_max=RANGE_MAX)
    circles = np.array([[2.0, 0.0], [-2.0, 1.0]])
    base = obs_for((0.0, 0.0, 0.0), circles, rng)
    t = 0.0
    cases = []
    cases.append(dict(base, scan=np.full(N_BEAMS, RANGE_MAX, np.float32)))  # all no return
    one = np.full(N_BEAMS, RANGE_MAX, np.float32)
    one[0] = 1.0
    cases.append(dict(base, scan=one))  # one point
    nan_scan = base["scan"].copy()
    nan_scan[:40] = np.nan
    nan_scan[40:60] = np.inf
    cases.append(dict(base, scan=nan_scan))  # NaN / inf ranges
    cases.append(base)
    invalid_before = agent.stats["beams_invalid"]
    for obs in cases:
        t += 0.1
        out = agent.observe(obs, t)
        assert np.isfinite(out.x).all() and np.isfinite(out.P).all()
        z, R = agent.last_detections()
        assert np.isfinite(z).all() and np.isfinite(R).all()
    assert agent.stats["beams_invalid"] - invalid_before == 60
    big = np.linspace(-np.pi, np.pi, 10_000, endpoint=False)
    # static cylinders: the variants' moving-object gate would (rightly) never confirm them
    agent_big = make_agent("local", "robot_1", beam_angles=big, range_max=RANGE_MAX,
                           overrides={"tracker.min_confirm_displacement": 0.0})
    for k in range(3):
        out = agent_big.observe(obs_for((0.0, 0.0, 0.0), circles, rng, n_beams=10_000), 0.1 * k)
    assert len(out) == 2 and np.isfinite(out.P).all()


def test_bad_observations_raise_naming_agent_and_leave_state():
    rng = np.random.default_rng(1)
    agent = make_agent("local", "robot_7", beam_angles=ANGLES, range_max=RANGE_MAX)
    good = obs_for((0.0, 0.0, 0.0), np.array([[2.0, 0.0]]), rng)
    for k in range(4):
        agent.observe(good, 0.1 * k)
    before = (agent.local_tracks(), agent.tracker.t, agent.stats)
    bad = [
        ({k: v for k, v in good.items() if k != "pose"}, 0.5, "pose"),
        (dict(good, scan=good["scan"][:-1]), 0.5, "scan"),
        (dict(good, pose=np.array([0.0, np.nan, 0.0])), 0.5, "pose"),
        (dict(good, pose_cov=np.full((3, 3), np.inf)), 0.5, "pose_cov"),
        (dict(good, pose_cov=-np.eye(3)), 0.5, "pose_cov"),
        (dict(good, pose_cov=np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]])), 0.5,
         "pose_cov"),
        (good, 0.1, "t"),
        ([1, 2, 3], 0.5, "mapping"),
    ]
    for obs, t, field in bad:
        with pytest.raises(ValueError, match="robot_7") as e:
            agent.observe(obs, t)
        assert field in str(e.value)
        assert agent.local_tracks() is before[0] and agent.tracker.t == before[1]
        assert agent.stats == before[2]


@pytest.mark.parametrize("t", [None, "0.5", b"0.5", True, [0.5], np.nan, np.inf, 0.1])
def test_a_bad_time_raises_value_error_naming_the_agent_everywhere(t):
    """observe, observe_detections and fuse refuse None, non-numbers, NaN, inf and an earlier
    time with a ValueError naming the agent (None used to raise TypeError) and change
    nothing."""
    rng = np.random.default_rng(2)
    agent = make_agent("local", "robot_3", beam_angles=ANGLES, range_max=RANGE_MAX)
    good = obs_for((0.0, 0.0, 0.0), np.array([[2.0, 0.0]]), rng)
    for k in range(4):
        agent.observe(good, 0.1 * k)
    before = (agent.local_tracks(), agent.tracker.t, agent.stats)
    z, R = np.array([[2.0, 0.0]]), 0.01 * np.eye(2)[None]
    for call in (lambda: agent.observe(good, t),
                 lambda: agent.observe_detections(t, z, R, 0.05),
                 lambda: agent.fuse([], t)):
        with pytest.raises(ValueError, match="robot_3.*t must"):
            call()
        assert agent.local_tracks() is before[0] and agent.tracker.t == before[1]
        assert agent.stats == before[2]
    agent.observe(good, np.float64(0.4))  # numpy numbers are numbers
    agent.fuse([], 0.4)


def _parse_reference(cov):
    """The contract of parse_observation for pose_cov, by a full eigendecomposition."""
    scale = max(float(np.abs(cov).max()), 1e-300)
    if np.abs(cov - cov.T).max() > 1e-6 * scale:
        return "symmetric"
    cov = 0.5 * (cov + cov.T)
    w, v = np.linalg.eigh(cov)
    if w[0] < -1e-6 * scale:
        return "semi-definite"
    return (v * np.maximum(w, 0.0)) @ v.T if w[0] < 0 else cov


@pytest.mark.parametrize("seed", range(40))
def test_parse_observation_pose_cov_matches_the_eigen_contract(seed):
    from trackers.perception.observation import parse_observation

    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    kind = seed % 4
    w = rng.uniform(1e-4, 1.0, 3) * 10.0 ** rng.integers(-6, 2)
    if kind == 1:
        w[0] = 0.0  # rank-deficient: eigh may find a tiny negative eigenvalue -> clipped
    elif kind == 2:
        w[0] = -1e-9 * w.max()  # negative at rounding level: clipped
    elif kind == 3:
        w[0] = -1e-3 * w.max()  # indefinite: rejected
    cov = (q * w) @ q.T
    obs = {"scan": np.ones(4), "pose": np.zeros(3), "pose_cov": cov}
    want = _parse_reference(np.asarray(cov, np.float64))
    if isinstance(want, str):
        with pytest.raises(ValueError, match=want):
            parse_observation(obs, 4, "robot_0")
    else:
        got = parse_observation(obs, 4, "robot_0")[2]
        np.testing.assert_array_equal(got, want)


def test_absurd_pose_covariance_is_refused_and_loses_nothing():
    """A finite but absurd yaw variance makes the detections' R overflow: the agent raises
    ValueError naming pose_cov, before its tracker changes."""
    from trackers.variants import make_agent

    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    agent = make_agent("local", "robot_0", beam_angles=angles, range_max=8.0)
    scan = np.full(360, 8.0, np.float32)
    scan[10:16] = 2.0  # a small object ahead-left
    good = {"scan": scan, "pose": np.zeros(3, np.float32),
            "pose_cov": np.diag([1e-4, 1e-4, 1e-5]).astype(np.float32),
            "odom": np.zeros(2, np.float32)}
    agent.observe(good, 0.0)
    before = agent.tracker._x.copy(), agent.stats["scans"]
    bad = {**good, "pose_cov": np.diag([1e-4, 1e-4, 1e307])}
    with pytest.raises(ValueError, match="robot_0.*pose_cov"):
        agent.observe(bad, 0.1)
    assert np.array_equal(agent.tracker._x, before[0]) and agent.stats["scans"] == before[1]
    agent.observe(good, 0.1)  # and it goes on


@pytest.mark.parametrize("scale", [1e-120, 1e-3, 1e150])
def test_parse_observation_rejects_indefinite_pose_cov_at_any_scale(scale):
    from trackers.perception.observation import parse_observation

    cov = scale * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -2e-6]])
    obs = {"scan": np.ones(8), "pose": np.zeros(3), "pose_cov": cov, "odom": np.zeros(2)}
    with pytest.raises(ValueError, match="pose_cov.*positive semi-definite"):
        parse_observation(obs, 8, "robot_0")
    ok = {**obs, "pose_cov": scale * np.diag([1.0, 2.0, 3.0])}
    assert np.array_equal(parse_observation(ok, 8, "robot_0")[2], ok["pose_cov"])


def _random_covs(rng, n):
    """``n`` symmetric 3x3 covariances: definite, rank-deficient and rounding-level negative
    ones (the eigen-decided cases) and a few slightly asymmetric float32 ones."""
    out = []
    for k in range(n):
        q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        w = rng.uniform(1e-4, 1.0, 3) * 10.0 ** rng.integers(-6, 2)
        if k % 3 == 1:
            w[0] = 0.0
        elif k % 3 == 2:
            w[0] = -1e-9 * w.max()
        out.append((q * w) @ q.T)
    return np.array(out)


def test_parse_observations_equals_parse_observation_frame_by_frame():
    """The batch parse gives every frame exactly what the per-frame parse gives (arrays and the
    position variance of the covariance as given), and observe() of the parsed frames drives
    an agent to the same tracks and counters bit for bit as observe() of the raw dicts."""
    from trackers.perception.observation import (
        ParsedObservation,
        parse_observation_with_variance,
        parse_observations,
    )

    rng = np.random.default_rng(5)
    n = 60
    covs = _random_covs(rng, n).astype(np.float32)
    scans = rng.uniform(0.2, RANGE_MAX, (n, N_BEAMS)).astype(np.float32)
    scans[3, :5] = np.nan  # invalid beams pass through
    poses = rng.uniform(-1.0, 1.0, (n, 3))
    parsed = parse_observations(scans, poses, covs, N_BEAMS, "robot_0")
    assert len(parsed) == n
    for k, p in enumerate(parsed):
        assert isinstance(p, ParsedObservation) and set(p) == {"scan", "pose", "pose_cov"}
        want = parse_observation_with_variance({"scan": scans[k], "pose": poses[k], "pose_cov": covs[k]},
                                  N_BEAMS, "robot_0")
        for got, exp in zip((p["scan"], p["pose"], p["pose_cov"]), want[:3]):
            assert got.dtype == exp.dtype and np.array_equal(got, exp, equal_nan=True)
        assert p.position_variance == want[3]
    with pytest.raises(TypeError):
        ParsedObservation()

    # an episode: the same agent fed raw dicts and parsed frames
    stream_rng = np.random.default_rng(1)
    raw = []
    for k in range(80):
        pose = (0.3 * np.cos(0.1 * k), 0.2, 0.05 * k)
        circles = [(2.0 + 0.02 * k, 1.0), (-1.5, -2.0 + 0.03 * k)]
        raw.append(obs_for(pose, circles, stream_rng))
    parsed = parse_observations(np.array([o["scan"] for o in raw]),
                                np.array([o["pose"] for o in raw]),
                                np.array([o["pose_cov"] for o in raw]), N_BEAMS, "robot_0")
    a1 = LocalAgent("robot_0", beam_angles=ANGLES, range_max=RANGE_MAX)
    a2 = LocalAgent("robot_0", beam_angles=ANGLES, range_max=RANGE_MAX)
    for k in range(80):
        t1, t2 = a1.observe(raw[k], 0.1 * k), a2.observe(parsed[k], 0.1 * k)
        assert np.array_equal(t1.ids, t2.ids) and np.array_equal(t1.x, t2.x)
        assert np.array_equal(t1.P, t2.P)
        assert a1.position_variance == a2.position_variance
    assert a1.stats == a2.stats and a1.stats["tracks_confirmed"] > 0
    # a parsed frame of another beam count is parsed as any observation: the same error
    other = LocalAgent("robot_0", beam_angles=ANGLES[:10], range_max=RANGE_MAX)
    with pytest.raises(ValueError, match=r"robot_0.*scan.*\(10,\)"):
        other.observe(parsed[0], 0.0)


def test_parsed_frames_makes_each_frame_on_demand_as_parse_observations_does():
    from trackers.perception.observation import parse_observations, parsed_frames

    rng = np.random.default_rng(9)
    n = 12
    covs = _random_covs(rng, n)
    scans = rng.uniform(0.2, RANGE_MAX, (n, N_BEAMS)).astype(np.float32)
    poses = rng.uniform(-1.0, 1.0, (n, 3))
    listed = parse_observations(scans, poses, covs, N_BEAMS, "robot_0")
    frame = parsed_frames(scans, poses, covs, N_BEAMS, "robot_0")
    for k in (0, 5, 11, 5):
        a, b = frame(k), listed[k]
        assert a is not frame(k)  # made per call
        for key in ("scan", "pose", "pose_cov"):
            assert np.array_equal(a[key], b[key])
        assert a.position_variance == b.position_variance
    with pytest.raises(ValueError, match="robot_0"):
        parsed_frames(scans[:, :5], poses, covs, N_BEAMS, "robot_0")
    # what was checked cannot be changed afterwards (observe takes it as checked)
    for key in ("scan", "pose", "pose_cov"):
        with pytest.raises(ValueError, match="read-only"):
            frame(0)[key][0] = np.nan


@pytest.mark.parametrize("fault", ["nan_pose", "nan_cov", "asymmetric", "indefinite", "shape"])
def test_parse_observations_raises_parse_observations_message(fault):
    """A bad frame among good ones raises the ValueError parse_observation raises for it."""
    from trackers.perception.observation import parse_observation, parse_observations

    n = 6
    scans = np.ones((n, 4), np.float32)
    poses = np.zeros((n, 3))
    covs = np.tile(np.diag([1e-3, 1e-3, 1e-4]), (n, 1, 1))
    if fault == "nan_pose":
        poses[4, 1] = np.nan
    elif fault == "nan_cov":
        covs[4, 2, 2] = np.inf
    elif fault == "asymmetric":
        covs[4, 0, 1] = 1e-4
    elif fault == "indefinite":
        covs[4] = np.diag([1.0, 1.0, -1e-3])
    else:
        with pytest.raises(ValueError, match="robot_3.*shapes"):
            parse_observations(scans, poses[:, :2], covs, 4, "robot_3")
        return
    with pytest.raises(ValueError) as want:
        parse_observation({"scan": scans[4], "pose": poses[4], "pose_cov": covs[4]}, 4,
                          "robot_3")
    with pytest.raises(ValueError) as got:
        parse_observations(scans, poses, covs, 4, "robot_3")
    assert str(got.value) == str(want.value) and "robot_3" in str(got.value)
