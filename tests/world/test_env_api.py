"""PettingZoo API conformance, spaces, infos, truncation, bad actions, pickling, seeding helpers."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

import dkcf_env
from dkcf_env.world.localization import Localizer
from dkcf_env.world.network import Network
from dkcf_env.world.seeding import network_rng

# PettingZoo's checkers warn that Dict observations are not plain arrays; the Dict is the
# documented contract. Any other warning fails these tests.
DICT_OBS_WARNINGS = (
    pytest.mark.filterwarnings("error"),
    pytest.mark.filterwarnings("ignore:Observation is not a NumPy array"),
    pytest.mark.filterwarnings("ignore:Observation space for each agent probably should be"),
)


def _strict(test):
    for mark in DICT_OBS_WARNINGS:
        test = mark(test)
    return test


@_strict
def test_parallel_api():
    parallel_api_test(dkcf_env.parallel_env("paper"), num_cycles=1000)


@_strict
def test_aec_api():
    api_test(parallel_to_aec(dkcf_env.parallel_env("paper")), num_cycles=300)


@_strict
def test_pettingzoo_seed_tests():
    seed_test(lambda: dkcf_env.env("paper"), num_cycles=200)
    parallel_seed_test(lambda: dkcf_env.parallel_env("paper"), num_cycles=200)


def test_metadata_and_constructors():
    env = dkcf_env.parallel_env()
    assert isinstance(env, ParallelEnv) and isinstance(dkcf_env.env(), AECEnv)
    md = env.metadata
    assert md["name"] == "dkcf_tracking_v0" and md["render_modes"] == ["rgb_array"]
    assert md["is_parallelizable"] is True
    assert md["render_fps"] == pytest.approx(1.0 / env.scenario.physics.control_period)
    fast = env.scenario.with_overrides({"physics.control_period": 0.05})
    assert dkcf_env.parallel_env(fast).metadata["render_fps"] == pytest.approx(20.0)
    u = env.unwrapped
    assert u.model.opt.timestep == pytest.approx(0.005) and u.frame_skip == 20
    assert u.scenario == dkcf_env.get_scenario("paper")
    assert env.possible_agents == ["robot_0", "robot_1"]
    for bad in ({"render_mode": "human"}, {"max_cycles": 0}, {"max_cycles": 2.5},
                {"scenario": 3}, {"scenario": "nowhere"}):
        with pytest.raises(ValueError):
            dkcf_env.parallel_env(**bad)


def test_spaces_are_cached_finite_and_contain_observations():
    env = dkcf_env.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        space = env.observation_space(a)
        assert set(space.spaces) == {"scan", "pose", "pose_cov", "odom"}
        for key, box in space.spaces.items():
            assert box.dtype == np.float32 and np.isfinite(box.low).all()
            assert np.isfinite(box.high).all()
            assert obs[a][key].dtype == np.float32 and obs[a][key].shape == box.shape
        np.testing.assert_allclose(env.action_space(a).high, [0.5, 1.5])
    with pytest.raises(ValueError, match="robot_9"):
        env.observation_space("robot_9")
    for _ in range(50):
        obs, _, terms, truncs, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        for a in env.agents:
            assert env.observation_space(a).contains(obs[a])
            assert type(terms[a]) is bool and type(truncs[a]) is bool
    st = env.state()
    assert st.shape == env.state_space.shape == (2 * 6 + 4 * 4 + 1,)
    assert env.state_space.contains(st) and np.isfinite(env.state_space.high).all()
    assert st[-1] == pytest.approx(5.0)


def test_infos_rewards_and_state_are_ground_truth():
    env = dkcf_env.parallel_env("paper")
    _, infos = env.reset(seed=1)
    u = env.unwrapped
    for k in range(1, 30):
        _, rewards, _, _, infos = env.step({a: np.array([0.3, 0.5]) for a in env.agents})
        st = env.state()
        for i, a in enumerate(env.agents):
            info = infos[a]
            assert info["t"] == pytest.approx(0.1 * k)
            base = u.scene.robot_body[i]
            np.testing.assert_allclose(info["true_pose"][:2], u.data.xpos[base, :2], atol=1e-12)
            xmat = u.data.xmat[base]
            assert info["true_pose"][2] == pytest.approx(math.atan2(xmat[3], xmat[0]), abs=1e-9)
            np.testing.assert_array_equal(info["objects"]["ids"], np.arange(4))
            np.testing.assert_allclose(info["objects"]["pos"],
                                       u.data.mocap_pos[u.scene.object_mocap, :2])
            vis = info["visible"]
            assert set(vis.tolist()) <= {0, 1, 2, 3} and np.all(np.diff(vis) > 0)
            assert rewards[a] == float(len(vis))
            # visible == hit by a noise-free beam (independent recast)
            _, geoms = u.lidars[i].cast(u.data)
            assert set(vis.tolist()) == {int(np.flatnonzero(u.scene.object_geom == g)[0])
                                         for g in geoms if g in u.scene.object_geom}
            np.testing.assert_allclose(st[6 * i:6 * i + 3], info["true_pose"], atol=1e-5)
        np.testing.assert_allclose(st[12:28].reshape(4, 4)[:, :2], infos["robot_0"]["objects"]["pos"],
                                   atol=1e-5)
    env.close()


def test_truncation_exactly_at_max_cycles():
    env = dkcf_env.parallel_env("paper", max_cycles=7)
    env.reset(seed=0)
    for k in range(1, 8):
        _, _, terms, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
        assert truncs == {a: k == 7 for a in env.possible_agents}
        assert terms == {a: False for a in env.possible_agents}
    assert env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})
    env.reset(seed=0)
    assert env.agents == env.possible_agents
    default = dkcf_env.parallel_env(dkcf_env.get_scenario("paper").with_overrides({"seconds": 0.5}))
    default.reset(seed=0)
    assert default.max_cycles == 5


@pytest.mark.parametrize("action, agent, what", [
    ({"robot_0": [float("nan"), 0.0]}, "robot_0", "finite"),
    ({"robot_1": np.array([0.1, np.inf])}, "robot_1", "finite"),
    ({"robot_0": [0.1, 0.2, 0.3]}, "robot_0", "shape"),
    ({"robot_1": 0.5}, "robot_1", "shape"),
    ({"robot_0": "fast"}, "robot_0", "numeric"),
    ({"robot_7": [0.0, 0.0]}, "robot_7", "unknown agent"),
    ({3: [0.0, 0.0]}, "3", "unknown agent"),
])
def test_bad_actions_raise_naming_the_agent_and_change_nothing(action, agent, what):
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=0)
    env.step({a: np.array([0.3, 0.1]) for a in env.agents})
    u = env.unwrapped
    before = (u.data.qpos.copy(), u.data.ctrl.copy(), u.data.time, u.t)
    good = {"robot_0": np.array([0.2, 0.0]), "robot_1": np.array([0.2, 0.0])}
    with pytest.raises(ValueError) as err:
        env.step({**good, **action})
    assert agent in str(err.value) and what in str(err.value)
    np.testing.assert_array_equal(u.data.qpos, before[0])
    np.testing.assert_array_equal(u.data.ctrl, before[1])
    assert (u.data.time, u.t) == before[2:]
    env.step(good)  # still usable


def test_missing_agent_action_means_stop():
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=0)
    for _ in range(10):
        _, _, _, _, infos = env.step({"robot_0": np.array([0.4, 0.0])})
    u = env.unwrapped
    np.testing.assert_allclose(u.data.ctrl[u.scene.wheel_actuator[1]], 0.0)
    assert np.hypot(*(infos["robot_1"]["true_pose"][:2] - [3.8, 0.5])) < 1e-3


def test_pickle_round_trip_reproduces_the_episode():
    env = dkcf_env.parallel_env("paper", max_cycles=40)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.scenario == env.scenario and clone.max_cycles == 40
    outs = []
    for e in (env, clone):
        obs, _ = e.reset(seed=11)
        for _ in range(10):
            obs, *_ = e.step({a: np.array([0.2, 0.3]) for a in e.agents})
        outs.append(obs["robot_1"]["scan"])
    np.testing.assert_array_equal(*outs)


def test_localizer_gets_the_true_wheel_increments():
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=0)
    u = env.unwrapped
    assert all(isinstance(loc, Localizer) for loc in u.localizers)
    seen = []
    original = Localizer.step_trusted  # the env's (trusted, float) entry point

    def spy(self, tl, tr, tx, ty, tyaw, t, dt):
        assert all(type(v) is float for v in (tl, tr, tx, ty, tyaw, t, dt))
        seen.append((self, np.array([tl, tr]), np.array([tx, ty, tyaw]), t, dt))
        return original(self, tl, tr, tx, ty, tyaw, t, dt)

    q0 = u.data.qpos[u.scene.wheel_qpos].copy()
    Localizer.step_trusted = spy
    try:
        _, _, _, _, infos = env.step({a: np.array([0.4, 0.5]) for a in env.agents})
    finally:
        Localizer.step_trusted = original
    q1 = u.data.qpos[u.scene.wheel_qpos]
    assert [s[0] for s in seen] == list(u.localizers)
    for i, (_, dphi, pose, t, dt) in enumerate(seen):
        np.testing.assert_array_equal(dphi, q1[i] - q0[i])
        np.testing.assert_array_equal(pose, infos[env.possible_agents[i]]["true_pose"])
        assert t == pytest.approx(0.1) and dt == pytest.approx(0.1)
    assert np.all(np.abs(q1 - q0) > 0.1)  # the wheels did turn


def test_network_and_policy_streams():
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=5)
    u = env.unwrapped
    sc = u.scenario
    net_a, net_b = u.make_network(), Network(sc.network, sc.agents, network_rng(5, len(sc.robots)))
    assert isinstance(net_a, Network) and net_a.agents == ("robot_0", "robot_1")
    for net in (net_a, net_b):
        for k in range(50):
            net.send("robot_0", k, 0.1 * k)
    assert net_a.deliver("robot_1", 10.0) == net_b.deliver("robot_1", 10.0)
    r0 = u.policy_rng("robot_0").random(5)
    np.testing.assert_array_equal(r0, u.policy_rng("robot_0").random(5))
    assert not np.array_equal(r0, u.policy_rng("robot_1").random(5))
    env.reset(seed=6)
    assert not np.array_equal(r0, u.policy_rng("robot_0").random(5))
    with pytest.raises(ValueError, match="robot_3"):
        u.policy_rng("robot_3")


def test_streams_are_independent_of_each_other():
    """Changing the lidar noise must not change localization, objects or network draws."""
    base = dkcf_env.get_scenario("paper")
    quiet = base.with_overrides({"robots.0.lidar.noise_std": 0.0, "robots.1.lidar.dropout": 0.3})
    runs = []
    for sc in (base, quiet):
        env = dkcf_env.parallel_env(sc)
        obs, _ = env.reset(seed=9)
        u = env.unwrapped
        for _ in range(5):
            obs, *_ = env.step({a: np.array([0.2, 0.1]) for a in env.agents})
        net = u.make_network()
        runs.append((obs, u.object_motion.phase.copy(), [net.send("robot_0", 1, 0.0)
                                                         for _ in range(20)]))
    (o1, p1, n1), (o2, p2, n2) = runs
    for a in o1:
        np.testing.assert_array_equal(o1[a]["pose"], o2[a]["pose"])
        np.testing.assert_array_equal(o1[a]["pose_cov"], o2[a]["pose_cov"])
    np.testing.assert_array_equal(p1, p2)
    assert n1 == n2
    assert not np.array_equal(o1["robot_0"]["scan"], o2["robot_0"]["scan"])


def test_visible_and_belief_kernels():
    """Visible ids per robot are the sorted objects some beam hit (other geoms and misses
    ignored); the belief buffer is the float32 clip of the filter's 14 floats, NaN kept."""
    import importlib

    envmod = importlib.import_module("dkcf_env.world.sensing")
    geom_object = np.array([3, 0, 3, 2, 1, 3, 3])  # 3 objects; 3 = not an object
    geom = np.array([[-1, 4, 4, 1, 5], [-1, -1, -1, -1, -1], [3, 2, 0, 6, 1]], dtype=np.int32)
    ids, counts = np.full((3, 3), -7, np.int64), np.full(3, -7, np.int64)
    envmod.visible_objects(geom, geom_object, ids, counts)
    got = [ids[i, :counts[i]].tolist() for i in range(3)]
    assert got == [[0, 1], [], [0, 2]]
    hi = np.array([1.0, 2.0, 3.0], np.float32)
    out = np.zeros(3, np.float32)
    envmod.pack_belief(np.array([5.0, -5.0, np.nan]), -hi, hi, out)
    assert out[0] == 1.0 and out[1] == -2.0 and np.isnan(out[2])
    x = np.array([0.1, -1.5, 2.999999999])
    envmod.pack_belief(x, -hi, hi, out)
    np.testing.assert_array_equal(out, x.astype(np.float32))
    # both in one call, one buffer row per robot
    beliefs = (np.array([5.0, -5.0, np.nan]), x, np.array([-0.5, 9.0, 1.0]))
    ids2, counts2, buf = np.empty((3, 3), np.int64), np.empty(3, np.int64), np.empty((3, 3),
                                                                                     np.float32)
    envmod.observe_bank(geom, geom_object, ids2, counts2, beliefs, -hi, hi, buf)
    assert [ids2[i, :counts2[i]].tolist() for i in range(3)] == got
    np.testing.assert_array_equal(
        buf, np.clip(np.array(beliefs), -hi.astype(float), hi.astype(float)).astype(np.float32))


def test_true_poses_follow_the_quaternion():
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=1)
    for _ in range(20):
        _, _, _, _, infos = env.step({a: np.array([0.3, 0.8]) for a in env.agents})
    u = env.unwrapped
    for i, a in enumerate(env.possible_agents):
        q = u.data.qpos[u.scene.root_qpos[i]:u.scene.root_qpos[i] + 7]
        w, x, y, z = q[3:]
        R00, R10 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)  # body x axis in the world
        pose = infos[a]["true_pose"]
        np.testing.assert_allclose(pose[:2], q[:2], rtol=0, atol=0)
        assert abs(pose[2] - math.atan2(R10, R00)) < 1e-12


def test_step_validated_equals_step_and_clips_like_it():
    """The harness's trusted path gives the same episode as step() with the same actions,
    out-of-box commands included (both clip to the action box)."""
    a = dkcf_env.parallel_env("paper", max_cycles=6)
    b = dkcf_env.parallel_env("paper", max_cycles=6)
    a.reset(seed=3)
    b.reset(seed=3)
    agents = a.possible_agents
    cmds = [np.array([0.3, -0.2], np.float32), np.array([9.0, 9.0], np.float32)]
    for k in range(6):
        acts = [np.roll(c, k % 2) for c in cmds]
        out_a = a.step(dict(zip(agents, acts)))
        out_b = b.unwrapped.step_trusted(acts)
        for ag in agents:
            for key in out_a[0][ag]:
                np.testing.assert_array_equal(out_a[0][ag][key], out_b[0][ag][key])
            np.testing.assert_array_equal(out_a[4][ag]["true_pose"], out_b[4][ag]["true_pose"])
        assert out_a[1:4] == out_b[1:4]
    np.testing.assert_array_equal(a.unwrapped.data.qpos, b.unwrapped.data.qpos)
    assert a.agents == b.agents == []
    with pytest.raises(RuntimeError):
        b.unwrapped.step_trusted(cmds)


def test_true_poses_are_the_infos_true_poses():
    e = dkcf_env.parallel_env("paper")
    _, infos = e.reset(seed=1)
    for _ in range(3):
        poses = e.unwrapped.true_poses
        assert poses.shape == (len(e.possible_agents), 3)
        for i, ag in enumerate(e.possible_agents):
            np.testing.assert_array_equal(poses[i], infos[ag]["true_pose"])
        _, _, _, _, infos = e.step({})


def test_kept_observations_and_infos_never_change():
    """A user keeping step k's obs and infos never sees them change: every array handed out
    is fresh each step or read-only."""
    e = dkcf_env.parallel_env("paper")
    obs, infos = e.reset(seed=2)
    kept = [(obs, infos)]
    for _ in range(4):
        obs, _, _, _, infos = e.step({a: np.array([0.4, 0.5]) for a in e.agents})
        kept.append((obs, infos))
    snap = [({a: {k: v.copy() for k, v in o[a].items()} for a in o},
             {a: {"true_pose": i[a]["true_pose"].copy(), "visible": i[a]["visible"].copy(),
                  "pos": i[a]["objects"]["pos"].copy()} for a in i}) for o, i in kept]
    for _ in range(300):  # past an object-trajectory chunk boundary, too
        e.step({a: np.array([0.4, 0.5]) for a in e.agents})
    for (o, i), (so, si) in zip(kept, snap):
        for a in o:
            for k in o[a]:
                np.testing.assert_array_equal(o[a][k], so[a][k])
            np.testing.assert_array_equal(i[a]["true_pose"], si[a]["true_pose"])
            np.testing.assert_array_equal(i[a]["visible"], si[a]["visible"])
            np.testing.assert_array_equal(i[a]["objects"]["pos"], si[a]["pos"])
            for arr in i[a]["objects"].values():
                assert not arr.flags.writeable


def test_scenes_are_compiled_once_per_scenario_but_each_env_owns_its_model():
    """build_scene keeps compiled scenes per scenario: equal scenarios give equal models, yet
    each call a copy of its own, and the shared ids read-only."""
    import mujoco

    from dkcf_env.world.scenario import get_scenario
    from dkcf_env.world.scene import build_scene

    sc = get_scenario("paper")
    a, b = build_scene(sc), build_scene(sc.with_overrides({"seconds": sc.seconds}))
    assert a.model is not b.model
    for name in ("geom_size", "geom_pos", "body_pos", "body_mass", "jnt_qposadr", "opt"):
        va, vb = getattr(a.model, name), getattr(b.model, name)
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb), name
    assert a.model.opt.timestep == b.model.opt.timestep
    a.model.geom_size[0, 0] += 1.0  # a change to one env's model stays in it
    assert a.model.geom_size[0, 0] != b.model.geom_size[0, 0]
    assert not a.robot_body.flags.writeable and not a.robot_geoms[0].flags.writeable
    other = build_scene(sc.with_overrides({"physics.timestep": 0.004}))
    assert other.model.opt.timestep == 0.004 and b.model.opt.timestep != 0.004
    # stepping two envs of one scenario side by side gives the same as stepping one alone
    d1, d2 = mujoco.MjData(b.model), mujoco.MjData(build_scene(sc).model)
    mujoco.mj_step(b.model, d1, 50)
    mujoco.mj_step(build_scene(sc).model, d2, 50)
    assert np.array_equal(d1.qpos, d2.qpos)


@pytest.mark.parametrize("fov", [None, 4.0])
def test_step_frame_holds_the_arrays_step_hands_out(fov):
    """step_frame (the harness's episode loop, no dicts) advances exactly as step_trusted and
    returns the arrays behind its obs / infos / rewards, in one bank or in two (robot 1 with
    another fov); it truncates like step and refuses to step after."""
    sc = dkcf_env.get_scenario("paper")
    if fov is not None:
        sc = sc.with_overrides({"robots.1.lidar.fov": fov})
    a = dkcf_env.parallel_env(sc, max_cycles=7)
    b = dkcf_env.parallel_env(sc, max_cycles=7)
    a.reset(seed=8)
    b.reset(seed=8)
    ua, ub = a.unwrapped, b.unwrapped
    assert len(ub.lidar_banks) == (1 if fov is None else 2)
    cmds = [np.array([0.4, 0.3], np.float32), np.array([-9.0, 2.0], np.float32)]
    for k in range(7):
        acts = [np.roll(c, k % 2) for c in cmds]
        obs, rewards, _, trunc, infos = ua.step_trusted(acts)
        t, poses, banks, ids, pos, vel = ub.step_frame([c.tolist() for c in acts])
        assert t == infos["robot_0"]["t"] == ub.t
        np.testing.assert_array_equal(pos, infos["robot_0"]["objects"]["pos"])
        np.testing.assert_array_equal(vel, infos["robot_0"]["objects"]["vel"])
        np.testing.assert_array_equal(ids, infos["robot_0"]["objects"]["ids"])
        seen = set()
        for members, ranges, buf, vis, counts in banks:
            for j, i in enumerate(members):
                ag = a.possible_agents[i]
                seen.add(ag)
                np.testing.assert_array_equal(ranges[j], obs[ag]["scan"])
                np.testing.assert_array_equal(buf[j, :3], obs[ag]["pose"])
                np.testing.assert_array_equal(buf[j, 3:12].reshape(3, 3), obs[ag]["pose_cov"])
                np.testing.assert_array_equal(buf[j, 12:], obs[ag]["odom"])
                np.testing.assert_array_equal(poses[i], infos[ag]["true_pose"])
                np.testing.assert_array_equal(vis[j, :counts[j]], infos[ag]["visible"])
                assert rewards[ag] == float(counts[j])
        assert seen == set(a.possible_agents)
    np.testing.assert_array_equal(ua.data.qpos, ub.data.qpos)
    assert all(trunc.values()) and a.agents == b.agents == []
    with pytest.raises(RuntimeError):
        ub.step_frame([c.tolist() for c in cmds])


def test_versioned_module_matches_metadata_name():
    """PettingZoo's convention: ``from dkcf_env import dkcf_tracking_v0`` gives env,
    parallel_env and raw_env, and the module's name is the env's ``metadata["name"]``."""
    from dkcf_env import dkcf_tracking_v0

    par = dkcf_tracking_v0.parallel_env(scenario="paper")
    assert isinstance(par, ParallelEnv) and isinstance(dkcf_tracking_v0.env(), AECEnv)
    assert isinstance(dkcf_tracking_v0.raw_env(), dkcf_tracking_v0.raw_env)
    assert dkcf_tracking_v0.__name__.rsplit(".", 1)[1] == par.metadata["name"]
    parallel_api_test(dkcf_tracking_v0.parallel_env("paper", max_cycles=20), num_cycles=20)
