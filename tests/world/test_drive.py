"""The differential drive: held commands follow the unicycle, limits clip, whole episodes run
without MuJoCo warnings, and the explorer keeps the robots moving."""

from __future__ import annotations

import math

import numpy as np
import pytest

import dkcf_env
from dkcf_env.world.policies import make_explorers
from dkcf_env.world.scenario import Arena, RobotSpec, Scenario


def _one_robot(yaw: float = 0.3, **robot) -> Scenario:
    return Scenario(arena=Arena(size=(14.0, 14.0)),
                    robots=(RobotSpec(start=(0.0, 0.0, yaw), **robot),), seconds=60.0)


def _unicycle(pose, v, w, t):
    """Closed-form pose after holding (v, w) for t seconds from pose [x, y, yaw]."""
    x, y, th = pose
    if abs(w) < 1e-12:
        return np.array([x + v * t * math.cos(th), y + v * t * math.sin(th), th])
    th1 = th + w * t
    return np.array([x + v / w * (math.sin(th1) - math.sin(th)),
                     y - v / w * (math.cos(th1) - math.cos(th)), th1])


@pytest.mark.parametrize("v, w", [(0.4, 0.0), (0.4, 0.3), (0.2, -1.0), (0.5, 1.2),
                                  (-0.3, 0.5), (0.0, 1.5)])
def test_held_command_follows_the_unicycle_arc(v, w):
    env = dkcf_env.parallel_env(_one_robot())
    env.reset(seed=0)
    act = {"robot_0": np.array([v, w])}
    for _ in range(10):  # 1 s to spin the wheels up
        _, _, _, _, infos = env.step(act)
    start = infos["robot_0"]["true_pose"].copy()
    yaw_travel = 0.0
    prev = start[2]
    for _ in range(50):  # then 5 s held
        _, _, _, _, infos = env.step(act)
        yaw = infos["robot_0"]["true_pose"][2]
        yaw_travel += math.remainder(yaw - prev, 2 * math.pi)
        prev = yaw
    end = infos["robot_0"]["true_pose"]
    expect = _unicycle(start, v, w, 5.0)
    path = abs(v) * 5.0
    assert np.hypot(*(end[:2] - expect[:2])) <= 0.03 * max(path, 0.1)
    assert abs(math.degrees(start[2] + yaw_travel - expect[2])) <= 3.0
    # the wheel servos hold the kinematic wheel speeds (v -+ w b / 2) / r
    u = env.unwrapped
    r, b = u.scenario.robots[0].wheel_radius, u.scenario.robots[0].wheel_base
    wheel_speed = u.data.qvel[u.scene.wheel_dof[0]]
    np.testing.assert_allclose(wheel_speed, [(v - w * b / 2) / r, (v + w * b / 2) / r],
                               rtol=0.01, atol=0.02)
    env.close()


def test_out_of_range_commands_are_clipped():
    runs = []
    for act in ([0.5, 1.5], [9.0, 40.0]):  # v_max = 0.5, omega_max = 1.5
        env = dkcf_env.parallel_env(_one_robot())
        env.reset(seed=0)
        for _ in range(20):
            _, _, _, _, infos = env.step({"robot_0": np.array(act)})
        runs.append(infos["robot_0"]["true_pose"])
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_wheel_geometry_comes_from_the_spec():
    env = dkcf_env.parallel_env(_one_robot(yaw=0.0, wheel_radius=0.04, wheel_base=0.4))
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, infos = env.step({"robot_0": np.array([0.3, 0.0])})
    start = infos["robot_0"]["true_pose"].copy()
    for _ in range(30):
        _, _, _, _, infos = env.step({"robot_0": np.array([0.3, 0.0])})
    assert np.hypot(*(infos["robot_0"]["true_pose"][:2] - start[:2])) == pytest.approx(0.9, rel=0.03)
    env.close()


@pytest.mark.parametrize("seed", [0, 5])
def test_explorer_episode_moves_without_warnings(seed):
    env = dkcf_env.parallel_env("paper")
    obs, infos = env.reset(seed=seed)
    policies = make_explorers(env)
    track = {a: [infos[a]["true_pose"][:2].copy()] for a in env.agents}
    steps = 0
    while env.agents:
        obs, _, _, _, infos = env.step({a: policies[a](obs[a]) for a in env.agents})
        steps += 1
        for a in infos:
            track[a].append(infos[a]["true_pose"][:2].copy())
    assert steps == 1200
    data = env.unwrapped.data
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.isfinite(data.qpos).all()
    for a, xy in track.items():
        xy = np.array(xy)
        step_len = np.hypot(*np.diff(xy, axis=0).T)
        assert step_len.sum() > 20.0, a  # covers ground: >= 1/3 of its top speed on average
        # never stuck: every 5 s window contains real motion
        window = np.convolve(step_len, np.ones(50), mode="valid")
        assert window.min() > 0.1, (a, window.min())
        assert np.all(np.abs(xy) < 5.0)
    env.close()


def test_explorer_backs_out_when_the_scan_freezes():
    """A frozen scan (wheels spinning against something) triggers the escape manoeuvre."""
    from dkcf_env.world.policies import ExplorerPolicy

    sc = dkcf_env.get_scenario("paper")
    pol = ExplorerPolicy(sc, "robot_1", np.random.default_rng(0))
    obs = {"scan": np.full(360, 3.0, np.float32), "pose": np.array([3.8, 0.5, 3.1], np.float32),
           "pose_cov": np.eye(3, dtype=np.float32) * 1e-4, "odom": np.zeros(2, np.float32)}
    acts = np.array([pol(obs) for _ in range(40)])
    assert acts[0, 0] > 0.0  # drives while it cannot tell yet
    assert pol.n_escapes >= 1 and (acts[:, 0] < 0).sum() >= 10  # then backs up
    assert pol.n_waypoints >= 2  # and picked a new waypoint


def test_explorer_turns_away_from_a_wall_ahead():
    from dkcf_env.world.policies import ExplorerPolicy

    sc = dkcf_env.get_scenario("empty")
    pol = ExplorerPolicy(sc, 0, np.random.default_rng(1))
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    # a wall 0.4 m ahead across the whole front, open elsewhere
    scan = np.where(np.abs(angles) < 1.2, 0.4 / np.maximum(np.cos(angles), 0.36), 8.0)
    pol.waypoint = np.array([3.0, -0.5])  # straight through the wall
    obs = {"scan": scan.astype(np.float32), "pose": np.array([-3.5, -0.5, 0.0], np.float32),
           "pose_cov": np.eye(3, dtype=np.float32), "odom": np.zeros(2, np.float32)}
    v, w = pol(obs)
    assert abs(w) > 1.0 and v < 0.1


def _brute_free(pol, scan):
    """Free distance per heading by testing every (heading, beam) pair with numpy."""
    rel = pol._angles[None, :] - pol._heads[:, None]
    r = scan[None, :].astype(float)
    fwd = r * np.cos(rel)
    blocked = (np.abs(r * np.sin(rel)) < pol._half_width) & (fwd > 0.0) & (np.cos(rel) > 0.0)
    rmax = pol.spec.lidar.range_max
    return np.where(blocked, fwd, rmax).min(axis=1, initial=rmax)


@pytest.mark.parametrize("fov", [2.0 * math.pi, 1.0])
def test_free_distance_equals_every_pair_tested(fov):
    """The sorted per-beam walk of the compiled corridor test finds exactly the brute-force
    minimum (bit for bit), also with r = 0, no-return beams and a narrow lidar whose outer
    headings see no beam."""
    from dkcf_env.world.policies import ExplorerPolicy
    from dkcf_env.world.scenario import LidarSpec

    sc = _one_robot(lidar=LidarSpec(fov=fov, n_beams=90))
    pol = ExplorerPolicy(sc, 0, np.random.default_rng(0))
    rng = np.random.default_rng(3)
    rmax = sc.robots[0].lidar.range_max
    for k in range(200):
        scan = rng.uniform(0.0, rmax, 90) if k % 2 else rng.choice([0.0, 0.1, 0.3, 2.0, rmax], 90)
        np.testing.assert_array_equal(pol._free_distance(scan), _brute_free(pol, scan))
    assert (pol._free_distance(np.full(90, 0.2)) < rmax).any()


def test_stuck_test_equals_the_median_rule():
    """_changed decides median(|a - b|) > 0.01 as np.median does: odd and even lengths, exactly
    half of the changes above the threshold, ties, NaN and the empty scan."""
    from dkcf_env.world.policies import _changed as changed

    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 6, 7, 360):
        for _ in range(300):
            a = rng.uniform(0, 1, n)
            b = a + rng.choice([0.0, 0.005, 0.01, 0.02, rng.uniform(0.0, 0.03)], n)
            assert changed(a, b) == (np.median(np.abs(a - b)) > 0.01)
    a = np.zeros(4)
    assert not changed(a, np.array([0.0, 0.0, 0.02, 0.03]))  # median 0.01: not above
    assert changed(a, np.array([0.0, 0.0101, 0.02, 0.03]))
    assert not changed(a, np.array([0.0, np.nan, 0.02, 0.03]))
    assert not changed(np.zeros(0), np.zeros(0))


def test_float32_and_float64_observations_give_the_same_commands():
    """The env's float32 scan and pose, read by the kernel as they are, steer exactly as their
    float64 conversions (the float64 path) over an episode with waypoints and escapes."""
    from dkcf_env.world.policies import ExplorerPolicy

    sc = dkcf_env.get_scenario("empty")
    pols = [ExplorerPolicy(sc, 0, np.random.default_rng(5)) for _ in range(2)]
    rng = np.random.default_rng(11)
    rmax = sc.robots[0].lidar.range_max
    scan = rng.uniform(0.2, rmax, 360).astype(np.float32)
    pose = np.array([-1.0, 0.5, 0.3], np.float32)
    for k in range(400):
        if k % 80 < 30:  # moving; then a still stretch that triggers the stuck test
            scan = rng.uniform(0.2, rmax, 360).astype(np.float32)
            pose = (pose + rng.normal(0.0, 0.05, 3)).astype(np.float32)
        obs32 = {"scan": scan, "pose": pose}
        obs64 = {"scan": scan.astype(float), "pose": pose.astype(float).tolist()}
        a32, a64 = pols[0](obs32), pols[1](obs64)
        np.testing.assert_array_equal(a32, a64)
        np.testing.assert_array_equal(pols[0]._free, pols[1]._free)
    assert pols[0].n_escapes >= 2 and pols[0].n_waypoints == pols[1].n_waypoints
    np.testing.assert_array_equal(pols[0]._free_distance(scan), _brute_free(pols[0], scan))


def test_command_is_the_call_of_a_trusted_caller():
    """ExplorerPolicy.command(scan, x, y, yaw) gives the commands of __call__ on the same
    observations (and keeps the same state: waypoints, escapes) over an env episode."""
    from dkcf_env.world.policies import ExplorerPolicy

    env = dkcf_env.parallel_env("paper", max_cycles=300)
    obs, _ = env.reset(seed=2)
    a = [ExplorerPolicy(env.scenario, i, env.unwrapped.policy_rng(n))
         for i, n in enumerate(env.possible_agents)]
    b = [ExplorerPolicy(env.scenario, i, env.unwrapped.policy_rng(n))
         for i, n in enumerate(env.possible_agents)]
    while env.agents:
        acts = {}
        for i, n in enumerate(env.possible_agents):
            o = obs[n]
            acts[n] = a[i](o)
            np.testing.assert_array_equal(acts[n], b[i].command(o["scan"], *o["pose"].tolist()))
        obs, *_ = env.step(acts)
    for p, q in zip(a, b):
        assert (p.n_waypoints, p.n_escapes) == (q.n_waypoints, q.n_escapes)
        np.testing.assert_array_equal(p.waypoint, q.waypoint)
