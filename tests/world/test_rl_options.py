"""RL-facing options of the env: the reward kinds and the collision penalty (checked against the
infos' visibility and MuJoCo's contacts), the flat observation mode (one Box per robot, padded
for heterogeneous lidars) and SuperSuit's wrappers and vector env on it."""

from __future__ import annotations

import numpy as np
import pytest
import supersuit as ss
from pettingzoo.test import parallel_api_test

import dkcf_env
from dkcf_env.world.rewards import RewardSpec
from dkcf_env.world.scenario import get_scenario


def _rollout(env, steps, seed=0, action=None):
    obs, infos = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        acts = {a: (env.action_space(a).sample() if action is None else action) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        out.append((obs, rew, infos))
    return out


def test_default_reward_is_v0s_visible_count():
    for _, rew, infos in _rollout(dkcf_env.parallel_env("paper"), 30):
        assert all(rew[a] == float(len(infos[a]["visible"])) for a in rew)


def test_team_coverage_is_the_union_of_what_the_robots_see():
    env = dkcf_env.parallel_env("paper", reward="team_coverage")
    env.action_space("robot_0").seed(1)
    for _, rew, infos in _rollout(env, 40):
        union = set().union(*(set(infos[a]["visible"].tolist()) for a in infos))
        assert set(rew.values()) == {float(len(union))}


def test_new_coverage_pays_only_what_the_team_did_not_see_the_step_before():
    env = dkcf_env.parallel_env("paper", reward="new_coverage")
    _, infos = env.reset(seed=2)
    before = set().union(*(set(infos[a]["visible"].tolist()) for a in infos))
    for _ in range(60):
        _, rew, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        for a in rew:
            assert rew[a] == float(len(set(infos[a]["visible"].tolist()) - before))
        before = set().union(*(set(infos[a]["visible"].tolist()) for a in infos))


def test_collision_penalty_follows_the_contacts():
    """Driving at full speed for 20 s, the robots meet a wall or an obstacle; the penalised
    reward is the plain one minus the penalty exactly in the steps that end in collision."""
    plain = dkcf_env.parallel_env("paper", reward="visible")
    hit = dkcf_env.parallel_env("paper", reward=RewardSpec("visible", collision_penalty=2.5))
    full = np.array([0.5, 0.0], np.float32)
    a, b = _rollout(plain, 200, action=full), _rollout(hit, 200, action=full)
    n_hit = 0
    for (_, ra, _), (_, rb, _) in zip(a, b):
        for agent in ra:
            assert rb[agent] in (ra[agent], ra[agent] - 2.5)
            n_hit += rb[agent] != ra[agent]
    assert n_hit > 0
    # and collisions() is MuJoCo's contacts with something other than the floor
    env = hit.unwrapped
    contacts = [(int(c.geom1), int(c.geom2)) for c in env.data.contact[:env.data.ncon]]
    robot_geoms = {int(g): i for i, gs in enumerate(env.scene.robot_geoms) for g in gs}
    floor = env._floor
    expect = np.zeros(2, bool)
    for g1, g2 in contacts:
        if floor not in (g1, g2):
            for x, y in ((g1, g2), (g2, g1)):
                if x in robot_geoms and robot_geoms.get(y) != robot_geoms[x]:
                    expect[robot_geoms[x]] = True
    got = env.collisions()
    assert np.all(got >= expect)


@pytest.mark.parametrize("bad", ["coverage", RewardSpec, 3])
def test_bad_reward_names_the_options(bad):
    with pytest.raises(ValueError, match="(?i)reward"):
        dkcf_env.parallel_env("paper", reward=bad)
    with pytest.raises(ValueError, match="collision_penalty"):
        RewardSpec("visible", collision_penalty=-1.0)
    with pytest.raises(ValueError, match="obs_mode"):
        dkcf_env.parallel_env("paper", obs_mode="image")


def test_flat_observation_holds_the_dict_observation():
    d = dkcf_env.parallel_env("paper")
    f = dkcf_env.parallel_env("paper", obs_mode="flat")
    od, _ = d.reset(seed=4)
    of, _ = f.reset(seed=4)
    for a in d.agents:
        n = len(od[a]["scan"])
        v = of[a]
        assert v.dtype == np.float32 and f.observation_space(a).contains(v)
        assert np.array_equal(v[:n], od[a]["scan"])
        assert np.array_equal(v[n:n + 3], od[a]["pose"])
        assert np.array_equal(v[n + 3:n + 12], od[a]["pose_cov"].ravel())
        assert np.array_equal(v[n + 12:], od[a]["odom"])


def test_heterogeneous_lidars_share_one_padded_space():
    sc = get_scenario("paper").with_overrides({"robots.0.lidar.n_beams": 180,
                                               "robots.1.lidar.range_max": 6.0})
    env = dkcf_env.parallel_env(sc, obs_mode="flat")
    obs, _ = env.reset(seed=0)
    space = env.observation_space("robot_0")
    assert env.observation_space("robot_1") == space
    assert space.shape == (360 + 14,) and space.high[0] == 8.0
    assert np.all(obs["robot_0"][180:360] == 8.0)  # padding: no return at the team's range
    for _ in range(5):
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(space.contains(o) for o in obs.values())


def test_flat_env_passes_the_pettingzoo_api_test():
    parallel_api_test(dkcf_env.parallel_env("paper", obs_mode="flat", max_cycles=30,
                                            reward="team_coverage"), num_cycles=30)


def test_supersuit_wrappers_and_vector_env_on_the_flat_env():
    env = dkcf_env.parallel_env("paper", obs_mode="flat", max_cycles=20)
    env = ss.dtype_v0(ss.flatten_v0(env), np.float32)
    env = ss.frame_stack_v1(env, 3)
    obs, _ = env.reset(seed=0)
    space = env.observation_space("robot_0")
    assert obs["robot_0"].shape == space.shape == (3 * 374,)
    obs, rew, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert space.contains(obs["robot_1"])

    vec = ss.pettingzoo_env_to_vec_env_v1(dkcf_env.parallel_env("paper", obs_mode="flat",
                                                                max_cycles=20))
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2, 374)
    actions = np.zeros((2, 2), np.float32)
    for _ in range(25):  # past the truncation: the vector env resets by itself
        obs, rew, term, trunc, _ = vec.step(actions)
    assert obs.shape == (2, 374) and rew.shape == (2,)
