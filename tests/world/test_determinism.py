"""An episode is a function of (scenario, seed): bit-identical reruns, different seeds differ."""

from __future__ import annotations

import numpy as np

import dkcf_env
from dkcf_env.world.policies import make_explorers


def _equal(a, b) -> bool:
    """Exact, recursive equality of nested dicts / arrays / scalars (dtype and shape too)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and np.array_equal(a, b))
    return type(a) is type(b) and a == b


def _episode(seed: int, steps: int = 1000, env=None):
    env = env or dkcf_env.parallel_env("paper")
    obs, infos = env.reset(seed=seed)
    policies = make_explorers(env)
    out = [(obs, infos)]
    for _ in range(steps):
        obs, rewards, terms, truncs, infos = env.step({a: policies[a](obs[a]) for a in env.agents})
        out.append((obs, rewards, terms, truncs, infos))
    return out, env


def test_same_seed_is_bit_identical_and_other_seeds_differ():
    first, env = _episode(42)
    second, _ = _episode(42)
    assert len(first) == len(second) == 1001
    for a, b in zip(first, second):
        assert all(_equal(x, y) for x, y in zip(a, b))
    # the same env object, reset with the same seed, replays the episode too
    again, _ = _episode(42, env=env)
    assert all(_equal(x, y) for a, b in zip(first, again) for x, y in zip(a, b))

    other, _ = _episode(43)
    scans_differ = [not np.array_equal(a[0]["robot_0"]["scan"], b[0]["robot_0"]["scan"])
                    for a, b in zip(first, other)]
    assert all(scans_differ)
    final_a, final_b = first[-1][-1]["robot_0"], other[-1][-1]["robot_0"]
    assert not np.allclose(final_a["true_pose"], final_b["true_pose"])
    assert not np.array_equal(final_a["objects"]["pos"], final_b["objects"]["pos"])


def test_unseeded_resets_continue_deterministically():
    runs = []
    for _ in range(2):
        env = dkcf_env.parallel_env("paper", max_cycles=5)
        env.reset(seed=7)
        scans = []
        for _ in range(3):
            obs, _ = env.reset()
            scans.append(obs["robot_1"]["scan"])
        runs.append(scans)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[0][0], runs[0][1])
