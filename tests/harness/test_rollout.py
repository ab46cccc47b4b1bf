"""Episodes and recordings: pairing across variants, persistence, replay."""

from __future__ import annotations

import numpy as np
import pytest

from dkcf_env.harness.recording import FORMAT_VERSION, Recording
from dkcf_env.harness.rollout import (
    replay,
    run_episode,
    run_variants,
    simulate,
    split_overrides,
    static_map_of,
    track,
    track_variants,
)
from dkcf_env.harness.scoring import score
from trackers.variants import make_agent, variant_names

SECONDS = 4.0


@pytest.fixture(scope="module")
def episodes():
    """One short paper episode per variant, same seed."""
    return {v: run_episode("paper", v, seed=3, seconds=SECONDS) for v in variant_names()}


def test_every_variant_sees_identical_scans_and_poses(episodes):
    ref = episodes["local"].recording
    assert ref.n_frames == round(SECONDS / ref.dt)
    assert ref.scans.shape == (ref.n_frames, 2, 360)
    assert ref.n_beams.tolist() == [360, 360] and not np.isnan(ref.scans).any()  # no padding
    for v, res in episodes.items():
        rec = res.recording
        for name in ("scans", "true_pose", "pose", "pose_cov", "object_pos", "visible"):
            assert np.array_equal(getattr(rec, name), getattr(ref, name)), (v, name)
        for a in rec.agents:  # detections depend on scan and pose only
            assert np.array_equal(rec.detections[a].z, ref.detections[a].z), (v, a)


def test_metrics_rows_cover_every_robot_and_view(episodes):
    for v, res in episodes.items():
        keys = {(r["robot"], r["view"]) for r in res.metrics}
        assert keys == {(a, view) for a in ("robot_0", "robot_1") for view in ("local", "global")}
        for r in res.metrics:
            assert r["variant"] == v and r["seed"] == 3
            assert r["gt"] == 4 * res.recording.n_frames  # gt_set "all": 4 objects per frame
            for k in ("mota", "motp", "idf1", "gospa"):
                assert k in r


def test_local_variant_global_view_equals_local_view(episodes):
    rec = episodes["local"].recording
    for a in rec.agents:
        loc, glo = rec.tracks[(a, "local")], rec.tracks[(a, "global")]
        assert np.array_equal(loc.x, glo.x) and np.array_equal(loc.ids, glo.ids)


def test_messages_flow_only_for_distributed_variants(episodes):
    assert episodes["local"].recording.messages["sent"].sum() == 0
    rec = episodes["dkcf"].recording
    sent, delivered = rec.messages["sent"].sum(), rec.messages["delivered"].sum()
    assert sent > 0 and 0 < delivered <= sent


def test_recording_round_trip_gives_identical_metrics(episodes, tmp_path):
    res = episodes["dkcf-adaptive"]
    path = tmp_path / "sub" / "episode.npz"
    path.parent.mkdir()
    written = res.recording.save(path)
    assert written == path and path.is_file()
    assert sorted(p.name for p in path.parent.iterdir()) == ["episode.npz"]  # no temp files left
    loaded = Recording.load(path)
    assert loaded.version == FORMAT_VERSION and loaded.agents == res.recording.agents
    for (a, view), log in res.recording.tracks.items():
        other = loaded.tracks[(a, view)]
        assert np.array_equal(log.x, other.x) and np.array_equal(log.P, other.P)
    rows = score(loaded)
    expected = [{k: v for k, v in r.items() if k not in ("variant", "seed")} for r in res.metrics]
    assert rows == expected


def test_load_rejects_other_files(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, a=np.zeros(3))
    with pytest.raises((ValueError, KeyError)):
        Recording.load(path)


def test_replay_with_the_same_variant_reproduces_the_episode(episodes):
    """By name, or with no variant: the recording's own configuration."""
    for v in ("local", "dkcf-adaptive"):
        res = episodes[v]
        assert res.recording.variant_config.name == v
        for again in (replay(res.recording, v), replay(res.recording)):
            assert again.variant == v
            for key, log in res.recording.tracks.items():
                other = again.recording.tracks[key]
                assert np.array_equal(log.ids, other.ids), (v, key)
                assert np.array_equal(log.x, other.x), (v, key)
            assert again.metrics == res.metrics


def test_replay_other_variant_matches_its_simulated_episode(episodes):
    """Replaying dkcf on the local episode's recording equals simulating dkcf."""
    again = replay(episodes["local"].recording, "dkcf")
    assert again.metrics == episodes["dkcf"].metrics


def test_run_variants_simulates_once_and_equals_each_variants_own_episode(episodes):
    """run_variants replays the variants after the first on its recording: same tracks and
    metrics as each variant's own simulated episode, and the shared world frames."""
    names = list(episodes)
    seed, seconds = episodes[names[0]].seed, episodes[names[0]].recording.n_frames * 0.1
    results = run_variants("paper", names, seed=seed, seconds=seconds,
                           capture=lambda k, n: k == n - 1)
    assert list(results) == names
    for v in names:
        assert results[v].metrics == episodes[v].metrics, v
        for key, log in episodes[v].recording.tracks.items():
            again = results[v].recording.tracks[key]
            assert np.array_equal(again.ids, log.ids) and np.array_equal(again.x, log.x), (v, key)
        assert results[v].frames.keys() == {results[v].recording.n_frames - 1}
        assert results[v].frames is results[names[0]].frames


def _interleaved(variant: str, seed: int, seconds: float) -> dict:
    """The episode stepped the interleaved way, from public parts only: each period every
    agent observes, messages are sent, delivered and fused, then the explorers act and the
    env steps. Returns per (robot, view) the list of (ids, x) per frame, detections per robot
    and the delivered counts."""
    from dkcf_env.harness.rollout import make_scenario
    from dkcf_env.world.env import parallel_env
    from dkcf_env.world.lidar import beam_angles
    from dkcf_env.world.policies import ExplorerPolicy

    sc = make_scenario("paper", seconds)
    env = parallel_env(scenario=sc)
    obs, infos = env.reset(seed=seed)
    u = env.unwrapped
    network = u.make_network()
    names = env.possible_agents
    explorers = {a: ExplorerPolicy(sc, a, u.policy_rng(a)) for a in names}
    agents = {a: make_agent(variant, a, beam_angles=beam_angles(sc.robots[i].lidar),
                            range_max=sc.robots[i].lidar.range_max,
                            overrides={"detector.static_map": static_map_of(sc)})
              for i, a in enumerate(names)}
    out = {"tracks": {(a, v): [] for a in names for v in ("local", "global")},
           "z": {a: [] for a in names}, "delivered": []}
    for k in range(sc.max_cycles):
        t = float(infos[names[0]]["t"])
        for a in names:
            agents[a].observe(obs[a], t)
        network.update_positions({a: infos[a]["true_pose"][:2] for a in names})
        for a in names:
            msg = agents[a].outbox(t)
            if msg is not None:
                network.send(a, msg, t)
        delivered = []
        for a in names:
            inbox = network.deliver(a, t)
            agents[a].fuse(inbox, t)
            delivered.append(len(inbox))
        out["delivered"].append(delivered)
        for a in names:
            out["z"][a].append(np.asarray(agents[a].last_detections()[0], float).reshape(-1, 2))
            for view, ts in (("local", agents[a].local_tracks()),
                             ("global", agents[a].global_tracks())):
                out["tracks"][(a, view)].append((np.asarray(ts.ids), np.asarray(ts.x)))
        if k + 1 < sc.max_cycles:
            obs, _, _, _, infos = env.step({a: explorers[a](obs[a]) for a in names})
    env.close()
    return out


@pytest.mark.parametrize("variant", ["dkcf", "dkcf-adaptive"])
def test_two_phase_episode_equals_the_interleaved_loop(variant):
    """run_episode simulates first and tracks after: every frame's detections, local and
    global tracks and deliveries are those of the interleaved observe-fuse-step loop, bit for
    bit (the explorer never sees tracks)."""
    seed, seconds = 2, 8.0
    ref = _interleaved(variant, seed, seconds)
    rec = run_episode("paper", variant, seed=seed, seconds=seconds).recording
    assert rec.n_frames == len(ref["delivered"])
    assert np.array_equal(rec.messages["delivered"], np.array(ref["delivered"]))
    assert rec.messages["delivered"].sum() > 0
    for a in rec.agents:
        for k, z in enumerate(ref["z"][a]):
            assert np.array_equal(rec.detections[a].at(k)[0], z), (a, k)
    for key, frames in ref["tracks"].items():
        log = rec.tracks[key]
        for k, (ids, x) in enumerate(frames):
            rows = log.frame == k
            assert np.array_equal(log.ids[rows], ids), (key, k)
            assert np.array_equal(log.x[rows], x), (key, k)


def test_one_simulation_tracked_twice_gives_the_same_result_and_is_not_changed():
    sim = simulate("paper", seed=4, seconds=3.0)
    scans = sim._recorder.scans.copy()
    a = track(sim, "dkcf-adaptive")
    b = track(sim, "dkcf-adaptive")
    c = track(sim, "local")
    assert a.metrics == b.metrics == run_episode("paper", "dkcf-adaptive", seed=4,
                                                 seconds=3.0).metrics
    assert c.metrics == run_episode("paper", "local", seed=4, seconds=3.0).metrics
    assert np.array_equal(sim._recorder.scans, scans)
    for rec in (a.recording, c.recording):  # the shared truth cannot be changed through one
        with pytest.raises(ValueError, match="read-only"):
            rec.pose[0, 0, 0] = 1.0
        with pytest.raises(ValueError, match="read-only"):
            rec.scans[0, 0, 0] = 1.0
    assert a.recording.messages["sent"].sum() > 0 and c.recording.messages["sent"].sum() == 0
    assert sim.n_frames == a.recording.n_frames == 30


def test_a_bad_variant_or_agent_override_fails_before_simulating(monkeypatch):
    from dkcf_env.harness import rollout

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated")

    monkeypatch.setattr(rollout, "simulate", no_simulation)
    with pytest.raises(ValueError, match="nope"):
        run_episode("paper", "nope", seed=0, seconds=1.0)
    with pytest.raises((TypeError, ValueError), match="no_such_field"):
        run_episode("paper", "dkcf", seed=0, seconds=1.0, agent_overrides={"no_such_field": 1})
    with pytest.raises(ValueError, match="nope"):
        run_variants("paper", ["dkcf", "nope"], seed=0, seconds=1.0)
    with pytest.raises(ValueError, match=r"'detector__eps'.*'detector\.eps'"):  # old spelling
        run_variants("paper", ["dkcf"], seed=0, seconds=1.0,
                     agent_overrides={"detector__eps": 0.3})
    with pytest.raises(ValueError, match="no_such_field"):
        run_episode("paper", "dkcf", seed=0, seconds=1.0,
                    agent_overrides={"tracker.no_such_field": 1})


def test_split_overrides_by_first_segment():
    scenario, agents = split_overrides({"network.latency_mean": 0.3, "detector.eps": 0.2,
                                        "robots.0.lidar.n_beams": 90, "tracker.max_misses": 4,
                                        "weights": None, "consensus__rule": "ci"})
    assert scenario == {"network.latency_mean": 0.3, "robots.0.lidar.n_beams": 90}
    assert agents == {"detector.eps": 0.2, "tracker.max_misses": 4, "weights": None,
                      "consensus__rule": "ci"}  # the old spelling goes where it is refused
    assert split_overrides(None) == ({}, {})


def test_track_variants_isolates_a_failed_variant_and_replays_the_rest():
    """With ``isolate``, a bad variant or override yields its error in its place; variants of
    one detector are replayed on the first's recording, another detector tracks the scans;
    each equals its own run_episode. Nothing is simulated when no variant configures."""
    sim = simulate("paper", 6, 2.0)
    items = ["dkcf", ("dkcf", {"detector.cylinder_radius": 0.2}), "nope",
             ("local", {"tracker.nope": 1}), ("local", {"tracker.max_misses": 3})]
    results = list(track_variants(sim, items, record=False, isolate=True))
    assert isinstance(results[2], ValueError) and "nope" in str(results[2])
    assert isinstance(results[3], ValueError) and "tracker.nope" in str(results[3])
    for item, res in zip(items, results):
        if isinstance(res, Exception):
            continue
        variant, agent_overrides = (item, None) if isinstance(item, str) else item
        assert res.recording is None and res.variant == variant
        assert res.metrics == run_episode("paper", variant, seed=6, seconds=2.0, record=False,
                                          agent_overrides=agent_overrides).metrics, item

    def no_simulation():
        raise AssertionError("simulated")

    (only,) = track_variants(no_simulation, ["nope"], isolate=True)
    assert isinstance(only, ValueError)


def test_episode_is_deterministic_and_seed_dependent():
    a = run_episode("paper", "dkcf", seed=11, seconds=2.0, record=True)
    b = run_episode("paper", "dkcf", seed=11, seconds=2.0, record=True)
    c = run_episode("paper", "dkcf", seed=12, seconds=2.0, record=True)
    assert a.metrics == b.metrics
    assert np.array_equal(a.recording.scans, b.recording.scans)
    assert not np.array_equal(a.recording.scans, c.recording.scans)


def test_capture_renders_requested_frames_without_changing_the_episode():
    plain = run_episode("paper", "local", seed=5, seconds=1.0)
    shot = run_episode("paper", "local", seed=5, seconds=1.0, capture=lambda k, n: k == n - 1)
    assert list(shot.frames) == [shot.recording.n_frames - 1]
    frame = shot.frames[shot.recording.n_frames - 1]
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 1.0
    assert shot.metrics == plain.metrics
    assert np.array_equal(shot.recording.scans, plain.recording.scans)


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="variant|nope"):
        run_episode("paper", "nope", seed=0, seconds=1.0)
    with pytest.raises(ValueError, match="seconds"):
        run_episode("paper", "local", seed=0, seconds=-1.0)
    with pytest.raises(ValueError, match="latency_mean|network"):
        run_episode("paper", "local", seed=0, seconds=1.0, overrides={"network.latency_mean": -1})


def test_recording_holds_what_the_env_handed_out():
    """The recorder's truth arrays equal the env's own obs / infos of the same seed, step by
    step (the explorer never sees tracks, so an env-only run reproduces them)."""
    import dkcf_env
    from dkcf_env.world.policies import make_explorers

    rec = run_episode("paper", "local", seed=4, seconds=3.0).recording
    env = dkcf_env.parallel_env(rec.scenario_name, max_cycles=rec.n_frames)
    obs, infos = env.reset(seed=4)
    pol = make_explorers(env)
    for k in range(rec.n_frames):
        for i, a in enumerate(rec.agents):
            np.testing.assert_array_equal(rec.scans[k, i], obs[a]["scan"])
            np.testing.assert_array_equal(rec.pose[k, i], obs[a]["pose"])
            np.testing.assert_array_equal(rec.pose_cov[k, i], obs[a]["pose_cov"])
            np.testing.assert_array_equal(rec.odom[k, i], obs[a]["odom"])
            np.testing.assert_array_equal(rec.true_pose[k, i], infos[a]["true_pose"])
            np.testing.assert_array_equal(np.flatnonzero(rec.visible[k, i]), infos[a]["visible"])
        np.testing.assert_array_equal(rec.object_pos[k], infos[a]["objects"]["pos"])
        assert rec.t[k] == infos[a]["t"]
        if k + 1 < rec.n_frames:
            obs, _, _, _, infos = env.step({a: pol[a](obs[a]) for a in env.agents})
    assert rec.visible.any()


def test_recorder_copies_each_frame_and_maps_object_ids_to_columns():
    """Frames are copied when recorded (later writes to the caller's arrays don't reach the
    recording) and visible ids map to the first frame's columns, also when ids != 0..M-1."""
    from dkcf_env.harness.recorder import Recorder

    agents = ["r0", "r1"]
    rec = Recorder(agents, 3, 3, 4)
    ids = np.array([7, 2, 5])
    for k in range(3):
        obs = {a: {"scan": np.full(4, k + i, np.float32), "pose": np.full(3, 10.0 * k + i),
                   "pose_cov": np.eye(3) * (k + 1), "odom": np.full(2, k - i, np.float32)}
               for i, a in enumerate(agents)}
        objects = {"ids": ids, "pos": np.full((3, 2), float(k)), "vel": np.zeros((3, 2))}
        infos = {a: {"t": 0.1 * k, "true_pose": np.full(3, -1.0 * k - i), "objects": objects,
                     "visible": np.array([5, 7][: k + i], np.int64)}
                 for i, a in enumerate(agents)}
        rec.truth(k, 0.1 * k, obs, infos)
        for a in agents:  # the caller reuses its arrays: the recording must not follow
            obs[a]["scan"][:] = -9.0
            obs[a]["odom"][:] = -9.0
            infos[a]["true_pose"][:] = -9.0
    np.testing.assert_array_equal(rec.scans[:, 1], [[1] * 4, [2] * 4, [3] * 4])
    np.testing.assert_array_equal(rec.odom[:, 1], [[-1] * 2, [0] * 2, [1] * 2])
    np.testing.assert_array_equal(rec.true_pose[2, 0], [-2.0] * 3)
    np.testing.assert_array_equal(rec.object_pos[:, 0, 0], [0.0, 1.0, 2.0])
    expected = np.zeros((3, 2, 3), bool)
    for k in range(3):
        for i in range(2):
            for o in [5, 7][: k + i]:
                expected[k, i, [7, 2, 5].index(o)] = True
    np.testing.assert_array_equal(rec.visible, expected)


def test_static_map_is_made_once_per_scenario():
    from dkcf_env.world.scenario import get_scenario

    sc = get_scenario("paper")
    same = static_map_of(sc.with_overrides({"seconds": 7.0}))  # equal arena, other scenario
    assert static_map_of(sc) is static_map_of(get_scenario("paper"))
    assert len(static_map_of(sc).segments) == len(same.segments) > 4
    assert len(static_map_of(get_scenario("empty")).segments) == 4  # only the walls


def test_track_log_from_frames_equals_from_sets():
    from dkcf_env.harness.recording import TrackLog
    from trackers.tracks import TrackSet

    rng = np.random.default_rng(3)
    sets = [TrackSet(np.arange(k, dtype=np.int64) + 10 * k, rng.normal(size=(k, 4)),
                     np.broadcast_to(np.eye(4), (k, 4, 4)).copy()) for k in (2, 0, 3, 1)]
    a = TrackLog.from_sets(sets)
    b = TrackLog.from_frames([(s.ids, s.x, s.P) for s in sets])
    for name in ("frame", "ids", "x", "P"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.frame.tolist() == [0, 0, 2, 2, 2, 3]
    assert len(TrackLog.from_frames([])) == 0


@pytest.mark.parametrize("object_ids", [[0, 1, 2], [7, 2, 5]])
def test_recorder_frame_path_equals_dict_path(object_ids):
    """truth() from a step_frame tuple records what truth() from the equivalent obs / infos
    dicts records: one bank (rows in agent order) or two (members out of order), ids that are
    or are not the columns."""
    from dkcf_env.harness.recorder import Recorder

    rng = np.random.default_rng(3)
    agents = ["r0", "r1", "r2"]
    ids = np.array(object_ids)
    a, b = Recorder(agents, 4, 3, 5), Recorder(agents, 4, 3, 5)
    for k in range(4):
        poses = rng.normal(size=(3, 3))
        pos, vel = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
        layout = [[0, 1, 2]] if k % 2 == 0 else [[2, 0], [1]]
        banks, obs, infos = [], {}, {}
        for members in layout:
            n = len(members)
            ranges = rng.uniform(0, 8, (n, 5)).astype(np.float32)
            buf = rng.normal(size=(n, 14)).astype(np.float32)
            vis = np.empty((n, 3), np.int64)
            counts = []
            for j, i in enumerate(members):
                seen = np.sort(rng.choice(ids, size=rng.integers(0, 4), replace=False))
                vis[j, :len(seen)] = seen
                counts.append(len(seen))
                obs[agents[i]] = {"scan": ranges[j], "pose": buf[j, :3],
                                  "pose_cov": buf[j, 3:12].reshape(3, 3), "odom": buf[j, 12:]}
                infos[agents[i]] = {"true_pose": poses[i], "visible": seen,
                                    "objects": {"ids": ids, "pos": pos, "vel": vel}}
            banks.append((members, ranges, buf, vis, counts))
        a.truth(k, 0.1 * k, obs, infos)
        b.truth(k, 0.1 * k, None, None, (0.1 * k, poses, banks, ids, pos, vel))
        for members, ranges, buf, _, _ in banks:  # the caller's arrays change afterwards
            ranges[:] = -1.0
            buf[:] = -1.0
    for name in ("t", "object_pos", "object_vel", "visible", "true_pose", "pose", "pose_cov",
                 "odom", "scans"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.odom.any()
    assert a.visible.any()


def test_an_episode_names_the_links_whose_messages_were_all_rejected():
    """Messages that are all stale on arrival (max_age below the network's latency) never
    reach fusion: the result says so per receiver (dkcf run prints it) instead of passing off
    local tracking as fusion; a working episode names none."""
    bad = run_episode("paper", "dkcf", seed=0, seconds=4.0,
                      agent_overrides={"consensus.limits.max_age": 1e-3})
    assert bad.silent_senders == {"robot_0": ["robot_1"], "robot_1": ["robot_0"]}
    assert bad.agent_stats["robot_0"]["messages_rejected_stale"] > 0
    assert run_episode("paper", "dkcf", seed=0, seconds=4.0).silent_senders == {}
    assert run_episode("paper", "local", seed=0, seconds=2.0).silent_senders == {}


def test_run_episode_takes_an_agent_factory():
    """``agent_factory=`` builds every robot's agent with a class of the protocol (here one in
    the test helpers), on the variant's parts; rows and recording carry a readable name."""
    from synthetic.agents import SilentLocalAgent

    res = run_episode("paper", "local", seed=0, seconds=3.0, agent_factory=SilentLocalAgent)
    assert res.variant == "local+synthetic.agents.SilentLocalAgent"
    assert {r["variant"] for r in res.metrics} == {res.variant}
    assert res.recording.variant == res.variant
    plain = run_episode("paper", "local", seed=0, seconds=3.0)
    local_rows = [r for r in res.metrics if r["view"] == "local"]
    plain_local = [r for r in plain.metrics if r["view"] == "local"]
    assert [r["mota"] for r in local_rows] == [r["mota"] for r in plain_local]
    with pytest.raises(ValueError, match="agent_factory"):
        run_episode("paper", "local", seed=0, seconds=1.0, agent_factory=3)
