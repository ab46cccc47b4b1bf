"""Env-level localization honesty: the believed pose against MuJoCo's true pose.

The unit tests of dkcf_env.world.localization check the EKF against exact kinematics; here the
truth is the simulated chassis, whose wheels really slip a little, so this checks that the
filter's noise model (its ``unmodelled_slip`` term included) covers the physics too.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from dkcf_env import parallel_env
from dkcf_env.world.policies import ExplorerPolicy
from dkcf_env.world.scenario import get_scenario

N_RUNS = 50
SECONDS = 20.0


def _final_errors(seed: int, sc) -> tuple[np.ndarray, np.ndarray]:
    """Per robot: pose error [dx, dy, dyaw] (yaw wrapped) and the reported covariance at the
    end of one explorer episode."""
    env = parallel_env(scenario=sc)
    obs, infos = env.reset(seed=seed)
    u = env.unwrapped
    pol = {a: ExplorerPolicy(sc, a, u.policy_rng(a)) for a in env.possible_agents}
    while env.agents:
        obs, _, _, _, infos = env.step({a: pol[a](obs[a]) for a in env.agents})
    err, cov = [], []
    for a in env.possible_agents:
        e = obs[a]["pose"].astype(np.float64) - infos[a]["true_pose"]
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        err.append(e)
        cov.append(obs[a]["pose_cov"].astype(np.float64))
    env.close()
    return np.array(err), np.array(cov)


def test_env_pose_nees_inside_chi_square_bounds_and_drift_costs():
    sc = get_scenario("paper").with_overrides({"seconds": SECONDS})
    runs = [_final_errors(seed, sc) for seed in range(N_RUNS)]
    err = np.stack([r[0] for r in runs])  # (runs, robots, 3)
    cov = np.stack([r[1] for r in runs])
    nees = np.einsum("rni,rnij,rnj->rn", err, np.linalg.inv(cov), err)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * N_RUNS) / N_RUNS  # mean of N_RUNS chi2(3) draws
    for n, agent in enumerate(sc.agents):
        assert lo <= nees[:, n].mean() <= hi, (agent, nees[:, n].mean(), (lo, hi))
    pos_err = np.linalg.norm(err[:, :, :2], axis=2).mean(axis=0)
    assert pos_err[0] > 2.0 * pos_err[1]  # robot_0 drifts, robot_1 is well localized
