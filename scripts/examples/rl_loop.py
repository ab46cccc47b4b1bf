"""An RL-style loop: the flat-observation env with the team-coverage reward
(``dkcf_tracking_v0.parallel_env(obs_mode="flat", reward="team_coverage")``), SuperSuit's
``frame_stack_v1`` and ``pettingzoo_env_to_vec_env_v1`` (one row per robot, automatic resets),
driven by a simple heuristic (forward, turn away from what is close ahead, a little noise);
prints the mean reward. ``--tracking`` also runs the tracking-quality reward
(``TrackingRewardWrapper``) on the Dict env with the same heuristic.

    python scripts/examples/rl_loop.py --steps 1000 --tracking
"""

from __future__ import annotations

import argparse

import numpy as np
import supersuit as ss

from dkcf_env import dkcf_tracking_v0
from dkcf_env.harness.tracking_reward import TrackingRewardWrapper


def heuristic(scans: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) [v, omega] for (n, B) full-circle scans (beam B/2 points straight ahead)."""
    b = scans.shape[1]
    ahead = scans[:, b // 2 - b // 12: b // 2 + b // 12].min(axis=1)
    v = np.where(ahead < 0.6, 0.0, 0.4)
    omega = np.where(ahead < 0.6, 1.2, rng.normal(0.0, 0.3, len(scans)))
    return np.stack([v, omega], axis=1).astype(np.float32)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000, help="vector-env steps")
    p.add_argument("--max-cycles", type=int, default=300, help="episode length (periods)")
    p.add_argument("--stack", type=int, default=4, help="frames stacked")
    p.add_argument("--tracking", action="store_true", help="also the tracking-quality reward")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)

    env = dkcf_tracking_v0.parallel_env(obs_mode="flat", reward="team_coverage",
                                        max_cycles=args.max_cycles)
    beams = max(r.lidar.n_beams for r in env.unwrapped.scenario.robots)  # scan = first B
    frame = env.observation_space(env.possible_agents[0]).shape[0]  # B + 14
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.frame_stack_v1(env, args.stack))
    obs, _ = vec.reset(seed=args.seed)
    print(f"vector env: {vec.num_envs} robots, observation {obs.shape[1]} = {args.stack} x "
          f"{frame}")
    total = 0.0
    for _ in range(args.steps):
        newest = obs[:, -frame:]  # frame_stack appends the newest frame at the end
        obs, rewards, _, _, _ = vec.step(heuristic(newest[:, :beams], rng))
        total += float(rewards.mean())
    print(f"mean team_coverage reward over {args.steps} steps: {total / args.steps:.3f} "
          f"objects seen by the team per step")

    if args.tracking:
        tenv = TrackingRewardWrapper(dkcf_tracking_v0.parallel_env(max_cycles=args.max_cycles),
                                     "dkcf-adaptive", weight=1.0)
        obs, _ = tenv.reset(seed=args.seed)
        quality, n = 0.0, 0
        while tenv.agents and n < args.steps:
            scans = np.stack([obs[a]["scan"] for a in tenv.agents])
            actions = dict(zip(tenv.agents, heuristic(scans, rng)))
            obs, rewards, _, _, infos = tenv.step(actions)
            quality += float(np.mean([i["tracking_quality"] for i in infos.values()]))
            n += 1
        print(f"mean tracking quality (tracked - false tracks) over {n} steps: "
              f"{quality / max(n, 1):.3f}")
    return 0


if __name__ == "__main__":
    main()
