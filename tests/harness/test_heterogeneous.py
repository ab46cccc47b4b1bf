"""Robots with different lidars (beam count, field of view, range) end to end: the env, each
robot's agent, the recording (scans padded to the team's widest lidar), saving and loading,
replay, the interleaved loop of the README, and the figures and video frames."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import dkcf_env
from dkcf_env.harness import plots, rollout, video
from dkcf_env.harness.recorder import Recorder
from dkcf_env.harness.recording import Recording
from dkcf_env.harness.rollout import make_scenario, replay, run_episode, static_map_of
from dkcf_env.world.policies import make_explorers
from trackers.variants import make_agent

SEED, SECONDS = 1, 3.0
#: label -> scenario overrides of a team of unequal lidars
TEAMS = {
    "robot1-180": {"robots.1.lidar.n_beams": 180},
    "robot0-180": {"robots.0.lidar.n_beams": 180},
    "fov-range": {"robots.1.lidar.fov": 3.0, "robots.1.lidar.range_max": 4.0},
    "range-only": {"robots.1.lidar.range_max": 5.0},  # one lidar bank, unequal ranges
    "all-three": {"robots.0.lidar.n_beams": 240, "robots.0.lidar.fov": 4.5,
                  "robots.1.lidar.range_max": 5.0},
}
README = Path(__file__).resolve().parents[2] / "README.md"


def expected_angles(lidar) -> np.ndarray:
    """Beam angles from LidarSpec's documented rule, written out independently."""
    n, fov = lidar.n_beams, lidar.fov
    if math.isclose(fov, 2 * math.pi):
        return np.array([-math.pi + i * 2 * math.pi / n for i in range(n)])
    return np.array([-fov / 2 + (i + 0.5) * fov / n for i in range(n)])


@pytest.fixture(scope="module", params=list(TEAMS))
def team(request):
    """(label, scenario, run_episode result with the last frame captured)."""
    sc = make_scenario("paper", SECONDS, TEAMS[request.param])
    res = run_episode(sc, "dkcf", SEED, capture=lambda k, n: k in (0, n - 1))
    return request.param, sc, res


def test_the_env_observes_each_robot_with_its_own_lidar():
    sc = make_scenario("paper", SECONDS, TEAMS["all-three"])
    env = dkcf_env.parallel_env(sc)
    obs, _ = env.reset(seed=SEED)
    u = env.unwrapped
    for i, a in enumerate(env.possible_agents):
        lidar = sc.robots[i].lidar
        np.testing.assert_allclose(u.beam_angles[a], expected_angles(lidar), atol=1e-12)
        space = env.observation_space(a)["scan"]
        assert space.shape == obs[a]["scan"].shape == (lidar.n_beams,)
        assert float(space.high.max()) == np.float32(lidar.range_max)
        assert obs[a]["scan"].max() <= np.float32(lidar.range_max)
    assert u.lidar_angles is u.beam_angles[env.possible_agents[0]]  # robot 0's, kept
    assert len(u.beam_angles["robot_0"]) == 240 and len(u.beam_angles["robot_1"]) == 360
    env.close()


def test_every_recorded_scan_is_what_the_env_observed(team):
    """Step the env directly with the explorers and the same seed: every robot's recorded scan,
    pose and covariance are its observation, the padding is NaN and n_beams its lidar's."""
    label, sc, res = team
    rec = res.recording
    beams = [r.lidar.n_beams for r in sc.robots]
    assert rec.n_beams.tolist() == beams
    assert rec.scans.shape == (rec.n_frames, 2, max(beams)) and rec.scans.dtype == np.float32
    env = dkcf_env.parallel_env(sc)
    obs, infos = env.reset(seed=SEED)
    pol = make_explorers(env)
    for k in range(rec.n_frames):
        for i, a in enumerate(rec.agents):
            assert obs[a]["scan"].shape == (beams[i],)
            np.testing.assert_array_equal(rec.scans_of(a)[k], obs[a]["scan"])
            np.testing.assert_array_equal(rec.scans[k, i, : beams[i]], obs[a]["scan"])
            assert np.isnan(rec.scans[k, i, beams[i]:]).all()
            np.testing.assert_array_equal(rec.pose[k, i], obs[a]["pose"])
            np.testing.assert_array_equal(rec.pose_cov[k, i], obs[a]["pose_cov"])
            np.testing.assert_array_equal(rec.true_pose[k, i], infos[a]["true_pose"])
        if k + 1 < rec.n_frames:
            obs, _, _, _, infos = env.step({a: pol[a](obs[a]) for a in env.agents})
    env.close()
    for i, a in enumerate(rec.agents):  # a lidar's own range bounds its readings
        assert np.nanmax(rec.scans_of(a)) <= np.float32(sc.robots[i].lidar.range_max)
        assert len(rec.detections[a]) > 0, (label, a)


def test_each_robots_agent_gets_its_own_lidar(monkeypatch):
    made = {}

    def spy(variant, name, *, beam_angles, range_max, **kw):
        made[name] = (np.array(beam_angles), range_max)
        return make_agent(variant, name, beam_angles=beam_angles, range_max=range_max, **kw)

    monkeypatch.setattr(rollout, "make_agent", spy)
    sc = make_scenario("paper", 1.0, TEAMS["all-three"])
    run_episode(sc, "dkcf", SEED)
    assert len(made["robot_0"][0]) == 240 and len(made["robot_1"][0]) == 360
    for i, a in enumerate(sc.agents):
        lidar = sc.robots[i].lidar
        np.testing.assert_allclose(made[a][0], expected_angles(lidar), atol=1e-12)
        assert made[a][1] == lidar.range_max
    assert made["robot_0"][1] == 8.0 and made["robot_1"][1] == 5.0


def test_save_load_and_replay(team, tmp_path):
    label, sc, res = team
    rec = res.recording
    back = Recording.load(rec.save(tmp_path / f"{label}.npz"))
    assert back.scans.dtype == np.float32
    assert np.array_equal(back.scans, rec.scans, equal_nan=True)
    assert np.array_equal(back.n_beams, rec.n_beams)
    for a in rec.agents:
        assert np.array_equal(back.scans_of(a), rec.scans_of(a))
    again = replay(back, "dkcf")  # its own variant: the same tracks and metrics
    assert again.metrics == res.metrics
    for key, log in rec.tracks.items():
        assert np.array_equal(again.recording.tracks[key].x, log.x), key
    assert np.array_equal(again.recording.n_beams, rec.n_beams)
    other = replay(back, "dkcf-adaptive")  # another variant: its own run_episode's
    assert other.metrics == run_episode(sc, "dkcf-adaptive", SEED).metrics


def _interleaved(sc, variant: str, seed: int) -> dict:
    """The README's loop (each agent built from ``beam_angles[a]``, its own range and the static
    map) with the explorers acting: per (robot, view) the (ids, x) of each frame, and each
    robot's detections."""
    env = dkcf_env.parallel_env(scenario=sc)
    obs, infos = env.reset(seed=seed)
    u = env.unwrapped
    net = u.make_network()
    static = {"detector.static_map": static_map_of(u.scenario)}
    agents = {a: make_agent(variant, a, beam_angles=u.beam_angles[a],
                            range_max=u.scenario.robots[i].lidar.range_max, overrides=static)
              for i, a in enumerate(env.possible_agents)}
    pol = make_explorers(env)
    out = {"tracks": {(a, v): [] for a in agents for v in ("local", "global")},
           "z": {a: [] for a in agents}}
    while env.agents:
        t = infos["robot_0"]["t"]
        net.update_positions({a: infos[a]["true_pose"][:2] for a in agents})
        for a, agent in agents.items():
            agent.observe(obs[a], t)
            if (msg := agent.outbox(t)) is not None:
                net.send(a, msg, t)
        for a, agent in agents.items():
            agent.fuse(net.deliver(a, t), t)
        for a, agent in agents.items():
            out["z"][a].append(np.asarray(agent.last_detections()[0], float).reshape(-1, 2))
            for view, ts in (("local", agent.local_tracks()), ("global", agent.global_tracks())):
                out["tracks"][(a, view)].append((np.asarray(ts.ids), np.asarray(ts.x)))
        if len(out["z"]["robot_0"]) == sc.max_cycles:
            break  # run_episode records max_cycles frames: the truncating step is not taken
        obs, _, _, _, infos = env.step({a: pol[a](obs[a]) for a in env.agents})
    env.close()
    return out


def test_two_phase_episode_equals_the_readme_loop(team):
    """run_episode on unequal lidars gives the detections and tracks of the README's
    interleaved loop, frame by frame, bit for bit."""
    label, sc, res = team
    rec = res.recording
    ref = _interleaved(sc, "dkcf", SEED)
    for a in rec.agents:
        assert len(ref["z"][a]) == rec.n_frames
        for k, z in enumerate(ref["z"][a]):
            assert np.array_equal(rec.detections[a].at(k)[0], z), (label, a, k)
    for key, frames in ref["tracks"].items():
        log = rec.tracks[key]
        for k, (ids, x) in enumerate(frames):
            rows = log.frame == k
            assert np.array_equal(log.ids[rows], ids), (label, key, k)
            assert np.array_equal(log.x[rows], x), (label, key, k)


def _readme_loop() -> str:
    text = README.read_text()
    section = text[text.index("## API in a few lines"):]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.DOTALL)[:1]
    return code


def test_the_readme_loop_runs_on_unequal_lidars():
    """The README's API loop, exec'd as written on a team of unequal lidars (a short episode)."""
    code = _readme_loop()
    assert "beam_angles=u.beam_angles[a]" in code and "static_map_of" in code
    call = 'dkcf_env.parallel_env(scenario="paper")'
    assert call in code
    sc = make_scenario("paper", None, TEAMS["all-three"])
    code = code.replace(call, "dkcf_env.parallel_env(scenario=SCENARIO, max_cycles=12)")
    ns = {"SCENARIO": sc}
    exec(compile(code, str(README), "exec"), ns)  # noqa: S102 -- the README's own code
    agents, u = ns["agents"], ns["u"]
    assert not ns["env"].agents  # ran to the truncation
    for i, a in enumerate(sc.agents):
        assert len(u.beam_angles[a]) == sc.robots[i].lidar.n_beams
        assert ns["obs"][a]["scan"].shape == (sc.robots[i].lidar.n_beams,)
        assert agents[a].stats  # observed and fused every period without an error


def test_figures_and_video_frames_of_unequal_lidars(team, tmp_path):
    res = team[2]
    rec = res.recording
    plots.tracks_vs_truth(rec, tmp_path / "tracks.png")
    plots.error_over_time(rec, tmp_path / "errors.png")
    last = rec.n_frames - 1
    assert set(res.frames) == {0, last}
    plots.scene_frame(res.frames[last], res.world_to_pixel, rec, last, tmp_path / "scene.png")
    frames = video.overlaid_frames(res)
    assert len(frames) == 2
    assert all(f.dtype == np.uint8 and f.shape == res.frames[last].shape for f in frames)
    for name in ("tracks.png", "errors.png", "scene.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_the_recorder_pads_each_robot_to_the_widest_lidar():
    """Both ways in: the obs / infos dicts and step_frame's arrays of two lidar banks."""
    agents = ["r0", "r1", "r2"]
    rec = Recorder(agents, 2, 1, [4, 2, 3])
    assert rec.scans.shape == (2, 3, 4) and rec.n_beams.tolist() == [4, 2, 3]
    beams = (4, 2, 3)
    obs = {a: {"scan": np.arange(b, dtype=np.float32) + 10 * i, "pose": np.zeros(3),
               "pose_cov": np.eye(3)} for i, (a, b) in enumerate(zip(agents, beams))}
    objects = {"ids": np.array([0]), "pos": np.zeros((1, 2)), "vel": np.zeros((1, 2))}
    infos = {a: {"t": 0.0, "true_pose": np.zeros(3), "objects": objects,
                 "visible": np.zeros(0, np.int64)} for a in agents}
    rec.truth(0, 0.0, obs, infos)
    buf, ids = np.zeros((1, 14), np.float32), np.zeros((1, 1), np.int64)
    # one bank per beam count: (members, ranges, beliefs, visible ids, counts)
    banks = [([1], np.full((1, 2), 7.0, np.float32), buf, ids, [0]),
             ([0], np.full((1, 4), 8.0, np.float32), buf, ids, [0]),
             ([2], np.full((1, 3), 9.0, np.float32), buf, ids, [0])]
    rec.truth(1, 0.1, None, None, (0.1, np.zeros((3, 3)), banks, np.array([0]),
                                   np.zeros((1, 2)), np.zeros((1, 2))))
    rec.seal()
    out = rec.finish(make_scenario("empty", 0.2), "local", 0)
    nan = np.nan
    np.testing.assert_array_equal(out.scans[0], [[0, 1, 2, 3], [10, 11, nan, nan],
                                                 [20, 21, 22, nan]])
    np.testing.assert_array_equal(out.scans[1], [[8, 8, 8, 8], [7, 7, nan, nan],
                                                 [9, 9, 9, nan]])
    assert [out.scans_of(a).shape for a in agents] == [(2, 4), (2, 2), (2, 3)]
    equal = Recorder(agents, 2, 1, 5)  # equal lidars: no padding, zeros until written
    assert equal.n_beams.tolist() == [5, 5, 5] and not np.isnan(equal.scans).any()
