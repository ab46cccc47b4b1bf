"""A scenario of your own: a TOML file (here ``team3.toml``: the paper preset plus a third robot
with another lidar and an extra pillar, see docs/scenario_format.md), loaded with
``Scenario.from_toml`` and run for one episode with ``run_episode``; prints the metric table.

    python scripts/examples/custom_scenario.py --seconds 60 --variant dkcf-adaptive
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dkcf_env.harness.cli import TABLE_COLUMNS, format_table
from dkcf_env.harness.rollout import run_episode
from dkcf_env.world.scenario import Scenario

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(HERE / "team3.toml"), help="a scenario TOML file")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    p.add_argument("--variant", default="dkcf-adaptive")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    scenario = Scenario.from_toml(args.scenario)  # validated: a bad field names its path
    print(f"scenario {scenario.name!r}: {len(scenario.robots)} robots "
          f"({', '.join(f'{r.name}: {r.lidar.n_beams} beams' for r in scenario.robots)}), "
          f"{len(scenario.objects)} objects, {len(scenario.arena.cylinders)} pillars, "
          f"{len(scenario.arena.boxes)} boxes")
    result = run_episode(scenario, args.variant, seed=args.seed, seconds=args.seconds)
    print(format_table(result.metrics, TABLE_COLUMNS))
    return 0


if __name__ == "__main__":
    main()
