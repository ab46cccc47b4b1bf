"""The distributed agent on synthetic two-robot scenes (no MuJoCo): alignment + DKCF against
local-only tracking, adaptive weights under localisation drift, field-of-view extension with
global ids, cross-robot association, and late / out-of-order delivery through
``dkcf_env.world.network``."""

from __future__ import annotations

import dataclasses
import itertools

import motmetrics as mm
import numpy as np
import pytest
from synthetic import RobotSpec, SceneSpec, make_scene, position_rmse, synthetic_scan

from dkcf_env.world.network import Network, NetworkSpec
from trackers.fusion import consensus as cs
from trackers.fusion.agent import FusionAgent
from trackers.fusion.alignment import AlignerConfig
from trackers.fusion.config import ConsensusConfig, WeightConfig
from trackers.fusion.cross_association import (
    CrossAssociationConfig,
    CrossAssociator,
    track_distance2,
)
from trackers.fusion.messages import MessageLimits
from trackers.protocol import TrackingAgent
from trackers.variants import VARIANTS, make_agent, variant_names

ANGLES = np.linspace(-np.pi, np.pi, 360, endpoint=False)
IDEAL = NetworkSpec(latency_mean=0.0, latency_jitter=0.0, drop_prob=0.0)


def _agents(variant, n, overrides=None, **parts):
    """Agents of a registered variant for robots r0, r1, ... (``aligner=None``: no aligner):
    ``parts`` replace whole parts, ``overrides`` are dotted agent overrides."""
    cfg = VARIANTS[variant]
    overrides = {**parts, **(overrides or {})}
    if "aligner" in overrides and overrides["aligner"] is None:  # the TF-tree mode
        cfg = dataclasses.replace(cfg, aligner=overrides.pop("aligner"))
    return [make_agent(cfg, f"r{i}", beam_angles=ANGLES, range_max=8.0, overrides=overrides)
            for i in range(n)]


def run(scene, agents, net=IDEAL, seed=0, inspect=None):
    """Drive agents through the scene like the rollout: observe, send, deliver, fuse.

    Returns per agent the local (after fusion) and global track sets of every period."""
    names = [a.name for a in agents]
    network = Network(net, names, np.random.default_rng(seed))
    local = [[] for _ in agents]
    glob = [[] for _ in agents]
    for k, t in enumerate(scene.t):
        for a, rd in zip(agents, scene.robots):
            a.observe_detections(t, rd.z[k], rd.R[k], float(rd.sigma[k]))
            network.send(a.name, a.outbox(t), t)
        for i, a in enumerate(agents):
            msgs = network.deliver(a.name, t)
            if inspect is not None:
                inspect(i, t, msgs)
            glob[i].append(a.fuse(msgs, t))
            local[i].append(a.local_tracks())
    return local, glob


def rmse(frames, scene, i, start=50):
    return position_rmse(frames[i], scene.robots[i].truth_pos, start=start)


# ---------------------------------------------------------------------- registry
def test_variants_are_registered_and_satisfy_the_protocol():
    assert {"local", "dkcf", "dkcf-adaptive", "dkcf-adaptive-tc", "ci"} <= set(variant_names())
    for name in variant_names():
        a = make_agent(name, "robot_0", beam_angles=ANGLES, range_max=8.0)
        assert isinstance(a, TrackingAgent)
    assert VARIANTS["dkcf-adaptive-tc"].consensus.time_compensation
    assert VARIANTS["dkcf-adaptive"].weights.rule == "inverse_sigma"
    assert VARIANTS["ci"].consensus.rule == "ci"


def test_bad_configuration_raises_value_error():
    with pytest.raises(ValueError, match="rule"):
        ConsensusConfig(rule="magic")
    with pytest.raises(ValueError, match="tau"):
        WeightConfig(rule="exponential", tau=-1.0)
    with pytest.raises(ValueError, match="aligner"):
        FusionAgent("r0", beam_angles=ANGLES, range_max=8.0, aligner=ConsensusConfig())


# ---------------------------------------------------------------------- alignment + DKCF
FRAMES = SceneSpec(robots=(RobotSpec((-2.5, 0.0)), RobotSpec((2.5, 0.0), frame=(1.5, -2.0, 0.6))),
                   duration=25.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_dkcf_with_alignment_beats_local_only_for_each_robot(seed):
    scene = make_scene(FRAMES, np.random.default_rng(seed))
    loc_local, _ = run(scene, _agents("local", 2))
    agents = _agents("dkcf", 2, aligner=AlignerConfig(prior=None))
    loc_dkcf, glob = run(scene, agents)
    for i in range(2):
        assert rmse(loc_dkcf, scene, i) < 0.9 * rmse(loc_local, scene, i)
        # one global track per target once aligned (no duplicates from the other frame; the
        # local tracker itself may briefly split a track at a reversal)
        assert np.mean([len(g) == 4 for g in glob[i][-100:]]) >= 0.9
    assert agents[0].stats["alignment_accepted"] > 0
    assert agents[0].stats["tracks_fused"] > 0


def test_without_alignment_frames_do_not_match_and_little_is_fused():
    """With a 2.5 m / 34 deg frame offset and no aligner, neighbour tracks rarely gate: they
    stay separate (duplicates in the global set) and almost nothing is fused."""
    scene = make_scene(FRAMES, np.random.default_rng(0))
    aligned = _agents("dkcf", 2, aligner=AlignerConfig(prior=None))
    run(scene, aligned)
    agents = _agents("dkcf", 2, aligner=None)
    _, glob = run(scene, agents)
    assert agents[0].stats["tracks_fused"] < 0.05 * aligned[0].stats["tracks_fused"]
    assert np.mean([len(g) for g in glob[0][-50:]]) > 6


@pytest.mark.parametrize("variant", ["dkcf-adaptive", "ci"])
def test_other_rules_also_improve_on_local(variant):
    scene = make_scene(FRAMES, np.random.default_rng(2))
    loc_local, _ = run(scene, _agents("local", 2))
    loc, _ = run(scene, _agents(variant, 2, aligner=AlignerConfig(prior=None)))
    for i in range(2):
        assert rmse(loc, scene, i) < rmse(loc_local, scene, i)


# ---------------------------------------------------------------------- drift + adaptive
def _drift_scene(seed):
    """Robot 0's pose drifts (0.15 m per axis, correlated over 5 s; its detection R is the
    sensor noise only, its reported sigma is honest); robot 1 is well localised."""
    spec = SceneSpec(robots=(RobotSpec((-2.5, 0.0), pose_error_std=0.15, pose_error_tau=5.0),
                             RobotSpec((2.5, 0.0))), duration=30.0)
    return make_scene(spec, np.random.default_rng(seed))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adaptive_weights_favour_the_well_localised_neighbour(seed):
    """Frames from the TF tree (no alignment), as in the paper's experiments."""
    scene = _drift_scene(seed)
    loc_local, _ = run(scene, _agents("local", 2))
    std = _agents("dkcf", 2, aligner=None)
    loc_std, _ = run(scene, std)
    paper = _agents("dkcf-adaptive", 2, aligner=None)
    run(scene, paper)
    info = _agents("dkcf-adaptive-info", 2, aligner=None)
    loc_info, _ = run(scene, info)
    # weights shift toward the well-localised robot: (1/0.02) / (1/0.15 + 1/0.02) = 0.88
    for agents in (paper, info):
        assert agents[0].stats["neighbour_weight_mean"] == pytest.approx(0.15 / 0.17)
        assert agents[1].stats["neighbour_weight_mean"] == pytest.approx(0.02 / 0.17)
    local0, std0, info0 = (rmse(f, scene, 0) for f in (loc_local, loc_std, loc_info))
    assert local0 - info0 > local0 - std0 > 0  # the drifting robot gains more
    # ... because the stable robot is no longer contaminated by the drifting one
    assert rmse(loc_info, scene, 1) < rmse(loc_std, scene, 1)
    assert rmse(loc_info, scene, 1) < 1.1 * rmse(loc_local, scene, 1)


# ---------------------------------------------------------------------- field of view, ids
def _fov_scene(seed):
    """Short sensor ranges: each robot sees part of the area; targets cross between."""
    spec = SceneSpec(robots=(RobotSpec((-3.0, 0.0), sensor_range=4.5),
                             RobotSpec((3.0, 0.0), sensor_range=4.5)),
                     n_targets=4, duration=30.0, area=(-6.0, 6.0, -3.0, 3.0))
    return make_scene(spec, np.random.default_rng(seed))


def _mot(frames, truth_pos, start=30):
    acc = mm.MOTAccumulator(auto_id=True)
    for k in range(start, len(frames)):
        d = mm.distances.norm2squared_matrix(truth_pos[k], frames[k].pos, max_d2=0.5 ** 2)
        acc.update(list(range(truth_pos.shape[1])), frames[k].ids.tolist(), d)
    return mm.metrics.create().compute(acc, metrics=["mota", "num_switches", "recall"],
                                       name="x").iloc[0]


def test_global_tracks_extend_the_field_of_view_with_stable_ids():
    scene = _fov_scene(3)
    agents = _agents("dkcf", 2)
    loc, glob = run(scene, agents)
    truth = scene.robots[0].truth_pos  # frames coincide: world
    local = _mot(loc[0], truth)
    fused = _mot(glob[0], truth)
    assert fused["recall"] > local["recall"] + 0.15
    assert fused["mota"] > local["mota"]
    assert fused["num_switches"] <= 4
    for g in glob[0]:
        assert len(np.unique(g.ids)) == len(g.ids)
    assert agents[0].stats["neighbour_only_tracks"] >= 0


# ---------------------------------------------------------------------- association unit
def _pos_cov(var, n):
    return np.broadcast_to(var * np.eye(2), (n, 2, 2)).copy()


def _own(pos, var=0.01):
    pos = np.asarray(pos, dtype=float)
    x = np.zeros((len(pos), 4))
    x[:, [0, 2]] = pos
    P = np.broadcast_to(np.diag([var, 0.1, var, 0.1]), (len(pos), 4, 4)).copy()
    return x, P


def test_track_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    x, P = _own(rng.normal(size=(3, 2)))
    P[:, 0, 2] = P[:, 2, 0] = 0.003
    pb, Pb = rng.normal(size=(4, 2)), _pos_cov(0.02, 4)
    d2 = track_distance2(x, P, pb, Pb)
    for i in range(3):
        for j in range(4):
            dp = x[i, [0, 2]] - pb[j]
            S = P[i][np.ix_([0, 2], [0, 2])] + Pb[j]
            assert d2[i, j] == pytest.approx(dp @ np.linalg.solve(S, dp))


def test_association_is_persistent_and_hungarian():
    ca = CrossAssociator()
    x, P = _own([[0.0, 0.0], [1.0, 0.0]])
    # neighbour track 7 is between the two but closer to own 1; track 8 sits on own 0
    r = ca.associate("n", np.array([10, 11]), x, P, np.array([7, 8]),
                     np.array([[0.7, 0.0], [0.05, 0.0]]), _pos_cov(0.01, 2))
    np.testing.assert_array_equal(r.nbr_to_own, [1, 0])
    g = r.own_gids.copy()
    np.testing.assert_array_equal(r.nbr_gids, g[[1, 0]])
    # next period the neighbour estimates wander but stay in the wide re-check gate: kept
    r = ca.associate("n", np.array([10, 11]), x, P, np.array([7, 8]),
                     np.array([[0.6, 0.2], [0.2, 0.1]]), _pos_cov(0.01, 2))
    np.testing.assert_array_equal(r.nbr_to_own, [1, 0])
    np.testing.assert_array_equal(r.own_gids, g)


@pytest.mark.parametrize("seed", range(6))
def test_first_association_is_the_optimal_gated_assignment_brute_force(seed):
    """Fresh links: as many gated pairs as possible, then the least total d^2 (enumerated)."""
    rng = np.random.default_rng(seed)
    n, m = 3, 4
    x, P = _own(rng.uniform(0, 0.6, size=(n, 2)), var=0.02)  # close: pairs compete
    pb = rng.uniform(0, 0.6, size=(m, 2))
    pb[-1] += 5.0  # out of every gate
    Pb = _pos_cov(0.02, m)
    ca = CrossAssociator()
    r = ca.associate("n", np.arange(n), x, P, np.arange(m), pb, Pb)
    d2 = track_distance2(x, P, pb, Pb)
    gate = ca._gate
    best = None
    for cols in itertools.product(range(-1, m), repeat=n):  # own i -> nbr col (-1: none)
        used = [c for c in cols if c >= 0]
        if len(set(used)) < len(used) or any(c >= 0 and d2[i, c] > gate
                                              for i, c in enumerate(cols)):
            continue
        key = (-len(used), sum(d2[i, c] for i, c in enumerate(cols) if c >= 0))
        if best is None or key < best[0]:
            best = (key, cols)
    want = [-1] * m
    for i, c in enumerate(best[1]):
        if c >= 0:
            want[c] = i
    assert r.nbr_to_own.tolist() == want


def test_new_own_track_takes_the_global_id_of_a_neighbour_only_track():
    ca = CrossAssociator()
    x, P = _own([[5.0, 5.0]])
    r = ca.associate("n", np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 4, 4)),
                     np.array([3]), np.array([[0.0, 0.0]]), _pos_cov(0.01, 1))
    assert r.nbr_to_own.tolist() == [-1]
    gid = int(r.nbr_gids[0])
    x, P = _own([[0.02, -0.01], [5.0, 5.0]])
    r = ca.associate("n", np.array([0, 1]), x, P, np.array([3]), np.array([[0.0, 0.0]]),
                     _pos_cov(0.01, 1))
    assert r.nbr_to_own.tolist() == [0] and r.own_gids[0] == gid
    assert r.own_gids[1] != gid


def test_persistently_inconsistent_link_is_removed_as_mistrack():
    ca = CrossAssociator(CrossAssociationConfig(mistrack_patience=3))
    x, P = _own([[0.0, 0.0], [3.0, 0.0]])
    ids = np.array([1, 2])
    r = ca.associate("n", ids, x, P, np.array([9]), np.array([[0.0, 0.0]]), _pos_cov(0.01, 1))
    assert r.nbr_to_own.tolist() == [0]
    for _ in range(2):  # far from own 0, near own 1: still linked until patience runs out
        r = ca.associate("n", ids, x, P, np.array([9]), np.array([[3.0, 0.0]]),
                         _pos_cov(0.01, 1))
        assert r.nbr_to_own.tolist() == [0]
    r = ca.associate("n", ids, x, P, np.array([9]), np.array([[3.0, 0.0]]), _pos_cov(0.01, 1))
    assert ca.stats["mistracks_removed"] == 1
    assert r.nbr_to_own.tolist() == [1]  # re-associated with the track it now matches


@pytest.mark.parametrize("variant", ["dkcf-adaptive", "dkcf", "dkcf-adaptive-info"])
def test_agent_fusion_is_the_paper_rule_on_its_inputs(variant):
    """One fuse() of an agent (identity frames) against the public information-form rules
    applied by hand: paired tracks get dkcf / adaptive_dkcf (/ the weighted-information
    extension) of the own posterior, the neighbour's estimate and measurement information and
    the inverse-sigma weight; the own track the neighbour does not see is untouched."""
    a, b = _agents(variant, 2, aligner=None)
    objs = np.array([[1.0, 2.0], [4.0, -1.0], [-3.0, 0.5]])
    R = np.array([[[0.02, 0.004], [0.004, 0.03]]] * 3)
    rng = np.random.default_rng(3)
    sa, sb = 0.05, 0.2
    vel = np.array([[1.0, 0.0], [0.0, -1.0], [-0.7, 0.7]])  # moving: tracks get confirmed
    for k in range(8):
        t = 0.1 * k
        pos = objs + t * vel
        a.observe_detections(t, pos + rng.normal(0, 0.05, (3, 2)), R, sa)
        b.observe_detections(t, pos[:2] + rng.normal(0, 0.05, (2, 2)), R[:2], sb)
    own = a.local_tracks()
    x0, P0 = own.x.copy(), own.P.copy()
    msg = b.outbox(t)
    assert len(own) == 3 and len(msg.ids) == 2 and len(msg.info_ids) == 2
    a.fuse([msg], t)
    fused = a.local_tracks()
    np.testing.assert_array_equal(fused.ids, own.ids)
    # pair by object: nearest neighbour track
    d = np.linalg.norm(x0[:, None, ::2] - msg.x[None, :, ::2], axis=2)
    rows = [i for i in range(3) if d[i].min() < 0.5]
    assert len(rows) == 2
    cols = [int(d[i].argmin()) for i in rows]
    info = {int(g): q for q, g in enumerate(msg.info_ids)}
    y = np.array([msg.u[info[int(msg.ids[c])]] for c in cols])
    Y = np.array([msg.U[info[int(msg.ids[c])]] for c in cols])
    w = (1 / sb) / (1 / sa + 1 / sb)
    args = (x0[rows], P0[rows], y, Y, msg.x[cols][:, None], np.ones((2, 1), bool))
    if variant == "dkcf":
        ref = cs.dkcf(*args)
    elif variant == "dkcf-adaptive":
        ref = cs.adaptive_dkcf(*args, np.full((2, 1), w))
    else:
        ref = cs.adaptive_dkcf_weighted_information(
            x0[rows], P0[rows], y[:, None], Y[:, None], np.ones((2, 1), bool),
            msg.x[cols][:, None], np.ones((2, 1), bool), np.tile([1 - w, w], (2, 1)))
    np.testing.assert_allclose(fused.x[rows], ref.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fused.P[rows], ref.M, rtol=1e-9, atol=1e-12)
    other = [i for i in range(3) if i not in rows]
    np.testing.assert_array_equal(fused.x[other], x0[other])
    np.testing.assert_array_equal(fused.P[other], P0[other])
    assert a.stats["tracks_fused"] == 2
    if variant != "dkcf":
        assert a.stats["neighbour_weight_mean"] == pytest.approx(w, rel=1e-15)


def test_trusted_write_back_equals_set_estimates():
    from trackers.perception.tracker import LocalTracker

    trackers = [LocalTracker(), LocalTracker()]
    z = np.array([[0.0, 0.0], [2.0, 1.0], [5.0, 5.0]])
    R = np.array([np.eye(2) * 0.01] * 3)
    for tr in trackers:
        for k in range(4):
            tr.step(0.1 * k, z + 0.01 * k, R)
    ids = trackers[0].confirmed().ids[[2, 0]]  # any order
    x = np.arange(8.0).reshape(2, 4)
    A = np.random.default_rng(0).normal(size=(2, 4, 4))
    P = A @ A.transpose(0, 2, 1) + np.eye(4)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    trackers[0].set_estimates(ids, x, P)
    trackers[1].set_estimates_trusted(ids, x, P)
    t0, t1 = (tr.tracks() for tr in trackers)
    for f in ("ids", "x", "P"):
        np.testing.assert_array_equal(getattr(t0, f), getattr(t1, f))


# ---------------------------------------------------------------------- latency
def test_stale_and_out_of_order_messages_are_rejected_and_counted():
    scene = make_scene(FRAMES, np.random.default_rng(4))
    limits = MessageLimits(max_age=0.5)
    cons = dataclasses.replace(VARIANTS["dkcf"].consensus, limits=limits)
    agents = _agents("dkcf", 2, aligner=AlignerConfig(prior=None), consensus=cons)
    net = NetworkSpec(latency_mean=0.4, latency_jitter=0.35, drop_prob=0.0)
    expect = {"stale": 0, "out_of_order": 0, "superseded": 0, "accepted": 0}
    newest: dict[int, float] = {}

    def inspect(i, t, msgs):
        if i != 0:
            return
        fresh = [m for m in msgs if t - m.stamp <= limits.max_age]
        expect["stale"] += len(msgs) - len(fresh)
        ok = [m for m in fresh if m.stamp > newest.get(i, -np.inf)]
        expect["out_of_order"] += len(fresh) - len(ok)
        if ok:
            expect["accepted"] += 1
            expect["superseded"] += len(ok) - 1
            newest[i] = max(m.stamp for m in ok)

    loc, _ = run(scene, agents, net=net, inspect=inspect)
    s = agents[0].stats
    assert expect["stale"] > 0 and expect["out_of_order"] > 0
    assert s["messages_rejected_stale"] == expect["stale"]
    assert s["messages_rejected_out_of_order"] == expect["out_of_order"]
    assert s["messages_superseded"] == expect["superseded"]
    assert s["messages_accepted"] == expect["accepted"]
    assert np.isfinite(rmse(loc, scene, 0))


def _disjoint_scene(seed):
    """Robots far apart with short range: most targets are seen by one robot only."""
    spec = SceneSpec(robots=(RobotSpec((-4.0, 0.0), sensor_range=3.5),
                             RobotSpec((4.0, 0.0), sensor_range=3.5)),
                     n_targets=4, duration=25.0, area=(-7.0, 7.0, -3.0, 3.0),
                     speed=(0.6, 1.0))
    return make_scene(spec, np.random.default_rng(seed))


def _neighbour_only_errors(glob, loc, truth, start=30):
    """Distances (m) of the global tracks that are not own tracks (the late neighbour
    estimates) to the nearest true target, pairs beyond 1 m left out."""
    out = []
    for k in range(start, len(glob)):
        nb = glob[k].pos[len(loc[k]):]
        if len(nb):
            d = np.linalg.norm(truth[k][:, None] - nb[None], axis=2).min(axis=0)
            out.extend(d[d < 1.0].tolist())
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1])
def test_time_compensation_reduces_the_error_of_late_estimates(seed):
    """0.3 s latency, targets at 0.6-1 m/s: as received, a neighbour estimate lags by about
    0.2-0.3 m; predicted to the receive time it does not (except right after reversals,
    where the constant-velocity prediction overshoots)."""
    scene = _disjoint_scene(seed)
    net = NetworkSpec(latency_mean=0.3, latency_jitter=0.0, drop_prob=0.0)
    truth = scene.robots[0].truth_pos
    err = {}
    for variant in ("dkcf-adaptive", "dkcf-adaptive-tc"):
        loc, glob = run(scene, _agents(variant, 2, aligner=None), net=net)
        err[variant] = _neighbour_only_errors(glob[0], loc[0], truth)
    late, comp = err["dkcf-adaptive"], err["dkcf-adaptive-tc"]
    assert len(late) > 100 and len(comp) > 100
    assert np.median(comp) < 0.6 * np.median(late)
    assert np.sqrt(np.mean(comp ** 2)) < np.sqrt(np.mean(late ** 2))


# ---------------------------------------------------------------------- lidar path
def test_observe_from_lidar_scans_end_to_end():
    """The protocol path (scan -> detection -> tracker -> message -> fusion) with exact scans
    of two static cylinders seen by both robots (walls out of lidar range)."""
    circles = np.array([[0.5, 1.5], [1.0, -1.5]])
    poses = [np.array([-3.0, 0.0, 0.0]), np.array([3.0, 0.5, np.pi])]
    rng = np.random.default_rng(0)
    # the cylinders stand still: switch the variants' moving-object gate off
    agents = _agents("dkcf", 2, {"tracker.min_confirm_displacement": 0.0})
    net = Network(IDEAL, [a.name for a in agents], rng)
    for k in range(15):
        t = 0.1 * k
        for a, pose in zip(agents, poses):
            _, ranges = synthetic_scan(pose, circles, 0.2, room=(-12, 12, -12, 12), range_max=8.0,
                                       n_beams=360, noise=0.01, rng=rng)
            obs = {"scan": ranges.astype(np.float32), "pose": pose.astype(np.float32),
                   "pose_cov": (1e-4 * np.eye(3)).astype(np.float32),
                   "odom": np.zeros(2, np.float32)}
            a.observe(obs, t)
            net.send(a.name, a.outbox(t), t)
        for a in agents:
            g = a.fuse(net.deliver(a.name, t), t)
    assert agents[0].stats["scans"] == 15 and agents[0].stats["tracks_fused"] > 0
    assert len(g) == 2
    d = np.linalg.norm(g.pos[:, None] - circles[None], axis=2).min(axis=1)
    assert np.all(d < 0.25)
    with pytest.raises(ValueError, match="r0"):
        agents[0].observe({"scan": np.zeros(3), "pose": np.zeros(3), "pose_cov": np.eye(3)}, 2.0)


def test_same_inputs_give_bit_identical_output():
    scene = make_scene(dataclasses.replace(FRAMES, duration=8.0), np.random.default_rng(7))
    outs = []
    for _ in range(2):
        _, glob = run(scene, _agents("dkcf-adaptive-tc", 2, aligner=AlignerConfig(prior=None)),
                      net=NetworkSpec(latency_mean=0.15, latency_jitter=0.05, drop_prob=0.1))
        outs.append(b"".join(g.ids.tobytes() + g.x.tobytes() + g.P.tobytes() for g in glob[0]))
    assert outs[0] == outs[1]


def test_adaptive_extension_leaves_out_an_untrusted_neighbour():
    """The well-localized robot (sigma 0.02 m) takes no field-of-view extension from a
    drifting one (sigma ~0.3 m, inverse-sigma weight ~0.06 < 0.25); the drifting robot still
    takes the trusted robot's tracks (weight ~0.94). The standard DKCF takes both."""
    spec = SceneSpec(robots=(RobotSpec((-4.0, 0.0), sensor_range=3.5, pose_error_std=0.3),
                             RobotSpec((4.0, 0.0), sensor_range=3.5)),
                     n_targets=4, duration=20.0, area=(-7.0, 7.0, -3.0, 3.0), speed=(0.6, 1.0))
    scene = make_scene(spec, np.random.default_rng(3))
    counts = {}
    for variant in ("dkcf", "dkcf-adaptive"):
        agents = _agents(variant, 2, aligner=None)
        loc, glob = run(scene, agents)
        extension = [sum(len(g) - len(lo) for g, lo in zip(glob[i], loc[i])) for i in (0, 1)]
        rejected = [a.stats["extension_tracks_rejected"] for a in agents]
        counts[variant] = (extension, rejected)
    (std_ext, std_rej), (ada_ext, ada_rej) = counts["dkcf"], counts["dkcf-adaptive"]
    assert std_rej == [0, 0] and std_ext[0] > 50 and std_ext[1] > 50
    assert ada_ext[1] == 0 and ada_rej[1] > 50  # the stable robot: conservative rejection
    assert ada_ext[0] > 50 and ada_rej[0] == 0  # the drifting robot: anchored to its neighbour
    with pytest.raises(ValueError, match="extension_min_weight"):
        ConsensusConfig(extension_min_weight=1.5)


@pytest.mark.parametrize("variant", ["dkcf-adaptive", "dkcf"])
def test_agent_fusion_with_two_neighbours_is_the_paper_rule(variant):
    """One fuse() of two messages (identity frames): every own track gets the rule of the
    neighbours that see it (both, one, or none: untouched) with the summed information of
    those neighbours and inverse-sigma weights over self and them."""
    a, b, c = _agents(variant, 3, aligner=None)
    objs = np.array([[1.0, 2.0], [4.0, -1.0], [-3.0, 0.5], [0.0, -4.0]])
    vel = np.array([[1.0, 0.0], [0.0, -1.0], [-0.7, 0.7], [0.5, 0.5]])
    R = np.array([[[0.02, 0.004], [0.004, 0.03]]] * 4)
    sig = {"a": 0.05, "b": 0.2, "c": 0.1}
    seen = {"b": [0, 1, 3], "c": [1, 2, 3]}
    rng = np.random.default_rng(5)
    for k in range(8):
        t = 0.1 * k
        pos = objs + t * vel
        a.observe_detections(t, pos[:3] + rng.normal(0, 0.05, (3, 2)), R[:3], sig["a"])
        for agent, key in ((b, "b"), (c, "c")):
            s = seen[key]
            agent.observe_detections(t, pos[s] + rng.normal(0, 0.05, (len(s), 2)), R[s],
                                     sig[key])
    own = a.local_tracks()
    x0, P0 = own.x.copy(), own.P.copy()
    msgs = [b.outbox(t), c.outbox(t)]
    a.fuse(msgs, t)
    fused = a.local_tracks()
    assert len(own) == 3
    xn = np.zeros((3, 2, 4))
    mask = np.zeros((3, 2), bool)
    y, Y = np.zeros((3, 4)), np.zeros((3, 4, 4))
    for j, m in enumerate(msgs):
        d = np.linalg.norm(x0[:, None, ::2] - m.x[None, :, ::2], axis=2)
        info = {int(g): q for q, g in enumerate(m.info_ids)}
        for i in range(3):
            col = int(d[i].argmin())
            if d[i, col] < 0.5:
                xn[i, j], mask[i, j] = m.x[col], True
                y[i] += m.u[info[int(m.ids[col])]]
                Y[i] += m.U[info[int(m.ids[col])]]
    assert mask.tolist() == [[True, False], [True, True], [False, True]]
    if variant == "dkcf":
        ref = cs.dkcf(x0, P0, y, Y, xn, mask)
    else:
        inv = np.array([1 / sig["a"], 1 / sig["b"], 1 / sig["c"]])
        full = np.concatenate([np.ones((3, 1), bool), mask], axis=1)
        w = np.where(full, inv, 0.0) / np.where(full, inv, 0.0).sum(axis=1, keepdims=True)
        ref = cs.adaptive_dkcf(x0, P0, y, Y, xn, mask, w[:, 1:])
        assert a.stats["neighbour_weight_mean"] == pytest.approx(w[:, 1:][mask].mean(),
                                                                 rel=1e-12)
    np.testing.assert_allclose(fused.x, ref.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fused.P, ref.M, rtol=1e-9, atol=1e-12)
    assert a.stats["tracks_fused"] == 3 and a.stats["messages_accepted"] == 2


@pytest.mark.parametrize("variant", ["dkcf", "dkcf-adaptive"])
def test_without_information_only_the_consensus_term_moves_the_estimate(variant):
    """``use_information=False``: the rule with y = Y = 0 (M = P, the consensus term alone)."""
    a, b = _agents(variant, 2, {"consensus.use_information": False}, aligner=None)
    z = np.array([[1.0, 1.0], [3.0, -1.0]])
    R = np.broadcast_to(0.01 * np.eye(2), (2, 2, 2))
    for k in range(10):
        t = 0.1 * k
        a.observe_detections(t, z + [0.6 * t, 0.0], R, 0.05)
        b.observe_detections(t, z + [0.6 * t + 0.01, 0.0], R, 0.1)
    own = a.local_tracks()
    x0, P0 = own.x.copy(), own.P.copy()
    m = b.outbox(t)
    assert len(own) == len(m.ids) == 2 and len(m.info_ids) == 2
    a.fuse([m], t)
    args = (x0, P0, np.zeros((2, 4)), np.zeros((2, 4, 4)), m.x[:, None], np.ones((2, 1), bool))
    if variant == "dkcf":
        ref = cs.dkcf(*args)
    else:
        ref = cs.adaptive_dkcf(*args, np.full((2, 1), (1 / 0.1) / (1 / 0.05 + 1 / 0.1)))
    np.testing.assert_allclose(a.local_tracks().x, ref.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(a.local_tracks().P, P0)
