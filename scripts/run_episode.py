"""Step one episode of a scenario with the scripted explorer and print a summary.

    python scripts/run_episode.py [--scenario paper] [--seed 0] [--max-cycles N]
"""

from __future__ import annotations

import argparse

from dkcf_env.world.policies import run_explorer_episode


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper", help="preset name (paper, empty)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=None,
                        help="control periods (default: the scenario's episode length)")
    args = parser.parse_args(argv)
    s = run_explorer_episode(args.scenario, seed=args.seed, max_cycles=args.max_cycles)
    print(f"scenario {s['scenario']} seed {s['seed']}: {s['cycles']} control periods, "
          f"{s['seconds']:.1f} s simulated in {s['wall_seconds']:.2f} s wall "
          f"({s['seconds'] / max(s['wall_seconds'], 1e-9):.0f}x real time), "
          f"MuJoCo warnings: {s['mujoco_warnings']}")
    for name, a in s["agents"].items():
        print(f"  {name}: drove {a['distance']:.1f} m, saw {a['mean_visible']:.2f} objects/step, "
              f"pose error mean {a['pose_error_mean']:.3f} m max {a['pose_error_max']:.3f} m, "
              f"{a['waypoints']} waypoints, {a['escapes']} escapes")


if __name__ == "__main__":
    main()
