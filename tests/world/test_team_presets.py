"""Team presets beside the paper's: team4 (four robots, mixed localization and lidars, a larger
and more occluded arena) and team8 run end to end through the env and an episode."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import dkcf_env
from dkcf_env.harness.rollout import run_episode
from dkcf_env.world.scenario import PRESETS, get_scenario


@pytest.mark.parametrize(("name", "n_robots", "n_objects"), [("team4", 4, 7), ("team8", 8, 10)])
def test_team_presets_have_mixed_teams(name, n_robots, n_objects):
    sc = get_scenario(name)
    assert name in PRESETS and sc.name == name
    assert len(sc.robots) == n_robots and len(sc.objects) == n_objects
    drift = [r.localization.fix_rate for r in sc.robots]
    assert len(set(drift)) == 2  # drifting and accurate robots both present
    assert len({(r.lidar.n_beams, r.lidar.fov, r.lidar.range_max) for r in sc.robots}) == 2
    assert sc.arena.size[0] > get_scenario("paper").arena.size[0]


def test_team4_env_passes_the_api_test():
    parallel_api_test(dkcf_env.parallel_env("team4", max_cycles=20), num_cycles=20)


def test_a_team4_episode_scores_every_robot():
    res = run_episode("team4", "dkcf-adaptive", seed=0, seconds=5.0)
    rows = {(r["robot"], r["view"]) for r in res.metrics}
    assert rows == {(f"robot_{i}", v) for i in range(4) for v in ("local", "global")}
    rec = res.recording
    assert rec.n_beams.tolist() == [360, 360, 360, 180]
    assert np.isnan(rec.scans[:, 3, 180:]).all()
    assert all(np.isfinite(r["mota"]) for r in res.metrics)
