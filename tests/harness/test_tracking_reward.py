"""The tracking-quality reward wrapper: its agents track exactly as an episode does (the same
global tracks as run_episode when driven by the same explorers), its quality term matches a
brute-force assignment, and it adds that term to the env's reward."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import dkcf_env
from dkcf_env.harness.rollout import make_scenario, run_episode
from dkcf_env.harness.tracking_reward import TrackingRewardWrapper, tracking_quality
from dkcf_env.world.policies import ExplorerPolicy


def _brute(tracks, objects, threshold, false_weight):
    k, m = len(tracks), len(objects)
    best = 0
    for perm in itertools.permutations(range(max(k, m)), k):
        best = max(best, sum(1 for i, j in enumerate(perm)
                             if j < m and np.linalg.norm(tracks[i] - objects[j]) <= threshold))
    return best - false_weight * (k - best)


def test_quality_is_the_best_one_to_one_matching():
    rng = np.random.default_rng(0)
    for _ in range(200):
        k, m = rng.integers(0, 5), rng.integers(0, 5)
        tracks, objects = rng.uniform(0, 3, (k, 2)), rng.uniform(0, 3, (m, 2))
        got = tracking_quality(tracks, objects, 1.0, 0.5)
        assert got == pytest.approx(_brute(tracks, objects, 1.0, 0.5))


def test_wrapped_agents_track_as_the_episode_does():
    """Driven by the explorers an episode uses, the wrapper's agents produce run_episode's
    global tracks frame by frame, and the reward is the env's plus the quality term."""
    seed, seconds, variant = 1, 6.0, "dkcf-adaptive"
    sc = make_scenario("paper", seconds)
    env = TrackingRewardWrapper(dkcf_env.parallel_env(sc), variant, weight=2.0)
    plain = dkcf_env.parallel_env(sc)
    obs, infos = env.reset(seed=seed)
    plain_obs, _ = plain.reset(seed=seed)
    u = env.unwrapped
    explorers = {a: ExplorerPolicy(sc, a, u.policy_rng(a)) for a in env.possible_agents}
    rec = run_episode(sc, variant, seed=seed).recording
    log = rec.tracks[("robot_0", "global")]
    for k in range(sc.max_cycles):
        got = env.agents_by_name["robot_0"].global_tracks()
        rows = log.frame == k
        assert np.array_equal(log.ids[rows], got.ids) and np.array_equal(log.x[rows], got.x)
        assert "tracking_quality" in infos["robot_0"]
        if k + 1 == sc.max_cycles:
            break
        actions = {a: explorers[a](obs[a]) for a in env.agents}
        obs, rew, _, _, infos = env.step(actions)
        _, plain_rew, _, _, _ = plain.step(actions)
        for a in rew:
            assert rew[a] == plain_rew[a] + 2.0 * infos[a]["tracking_quality"]


def test_bad_arguments_fail_before_any_episode():
    with pytest.raises(ValueError, match="unknown variant"):
        TrackingRewardWrapper(dkcf_env.parallel_env("paper"), "nope")
    with pytest.raises(ValueError, match="weight"):
        TrackingRewardWrapper(dkcf_env.parallel_env("paper"), weight=-1.0)
    with pytest.raises(ValueError, match="obs_mode='dict'"):
        TrackingRewardWrapper(dkcf_env.parallel_env("paper", obs_mode="flat"))


def test_wrapper_passes_the_pettingzoo_api_test():
    parallel_api_test(TrackingRewardWrapper(dkcf_env.parallel_env("paper", max_cycles=25)),
                      num_cycles=25)
