"""An agent class of your own: ``MovingOnlyAgent``, a ``LocalAgent`` whose global view leaves
out tracks slower than ``min_speed`` (the objects move at 0.3-0.45 m/s; a ghost of a wall seen
through a drifting pose tends to stand still). It is registered as the variant ``local-moving``
(the ``local`` variant's parts, this class as the factory) and run beside ``local`` on one
episode: the local views agree, the global views show the filter.

In a variants TOML file the same variant is ``base = "local"`` with
``factory = "my_package.my_module:MovingOnlyAgent"`` (the class must then be importable).

    python scripts/examples/custom_agent.py --seconds 60 --min-speed 0.1
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import numpy as np

from dkcf_env.harness.cli import TABLE_COLUMNS, format_table
from dkcf_env.harness.rollout import run_variants
from trackers import TrackSet
from trackers.perception.agent import LocalAgent
from trackers.perception.detection import DEFAULT_DETECTOR
from trackers.perception.tracker import DEFAULT_TRACKER
from trackers.variants import configure, register_variant


class MovingOnlyAgent(LocalAgent):
    """A :class:`LocalAgent` whose global tracks are its local tracks faster than
    ``min_speed`` (m/s). The factory signature is ``LocalAgent``'s plus ``min_speed`` (the
    parts are named: a factory taking ``**kwargs`` is also handed ``team``)."""

    def __init__(self, name, *, beam_angles, range_max, detector=DEFAULT_DETECTOR,
                 tracker=DEFAULT_TRACKER, min_speed: float = 0.1):
        super().__init__(name, beam_angles=beam_angles, range_max=range_max,
                         detector=detector, tracker=tracker)
        self.min_speed = float(min_speed)

    def global_tracks(self) -> TrackSet:
        tracks = self.local_tracks()
        keep = np.hypot(tracks.x[:, 1], tracks.x[:, 3]) >= self.min_speed  # x = [x, vx, y, vy]
        return TrackSet(tracks.ids[keep], tracks.x[keep], tracks.P[keep])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    p.add_argument("--min-speed", type=float, default=0.1, help="m/s")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    factory = functools.partial(MovingOnlyAgent, min_speed=args.min_speed)
    config = dataclasses.replace(configure("local"), factory=factory,
                                 description=f"local, global view: tracks >= {args.min_speed} m/s")
    register_variant("local-moving", config, replace=True)

    results = run_variants("paper", ["local", "local-moving"], seed=args.seed,
                           seconds=args.seconds)
    rows = sorted((r for res in results.values() for r in res.metrics),
                  key=lambda r: (r["robot"], r["view"] != "local"))
    print(format_table(rows, TABLE_COLUMNS))
    return 0


if __name__ == "__main__":
    main()
