"""Reward options of the environment: what a robot is paid per control period.

The env's default, ``"visible"``, pays each robot the number of objects its own lidar sees (the
reward of v0). The other kinds serve other research questions:

* ``"team_coverage"`` -- the number of objects seen by at least one robot of the team, paid to
  every robot alike (a cooperative coverage objective: standing still next to a teammate earns
  nothing extra);
* ``"new_coverage"`` -- the number of objects a robot sees that no robot of the team saw in the
  previous control period (a discovery objective: re-looking at what the team already has pays
  nothing);
* a collision penalty (``collision_penalty >= 0``, any kind) subtracted from a robot's reward in
  every period that ends with it touching a wall, an obstacle or another robot (a MuJoCo contact
  of its geoms with anything but the floor), or with a moving object's cylinder within its
  footprint (the cylinders are kinematic and do not collide physically).

A tracking-quality reward needs the agents' tracks, which the env does not run: the harness
adds it on top of the env (:class:`dkcf_env.harness.tracking_reward.TrackingRewardWrapper`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackers.numerics.checks import is_real

__all__ = ["REWARD_KINDS", "RewardSpec", "TeamReward"]

#: The reward kinds (see the module docstring).
REWARD_KINDS = ("visible", "team_coverage", "new_coverage")


@dataclass(frozen=True)
class RewardSpec:
    """Which reward the env pays.

    Attributes:
        kind: one of :data:`REWARD_KINDS`. Default ``"visible"`` (v0's reward).
        collision_penalty: subtracted per period in collision (>= 0, finite). Default 0.
    """

    kind: str = "visible"
    collision_penalty: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in REWARD_KINDS:
            raise ValueError(f"RewardSpec.kind must be one of {REWARD_KINDS}, got {self.kind!r}")
        p = self.collision_penalty
        if not is_real(p) or not math.isfinite(p) or p < 0:
            raise ValueError(f"RewardSpec.collision_penalty must be finite and >= 0, got {p!r}")
        object.__setattr__(self, "collision_penalty", float(p))

    @property
    def is_default(self) -> bool:
        """Whether this is v0's reward (the count of visible objects, no penalty)."""
        return self.kind == "visible" and self.collision_penalty == 0.0


class TeamReward:
    """The rewards of one episode under a :class:`RewardSpec` (keeps what the team saw in the
    previous period for ``"new_coverage"``).

    Args:
        spec: the reward.
        n_objects: M, the number of moving objects.
    """

    def __init__(self, spec: RewardSpec, n_objects: int) -> None:
        self.spec = spec
        self._seen_before = np.zeros(n_objects, bool)

    def reset(self) -> None:
        """Forget the previous period (at the start of an episode)."""
        self._seen_before[:] = False

    def __call__(self, visible: list[np.ndarray], collided: np.ndarray) -> list[float]:
        """Rewards of the robots, in order.

        Args:
            visible: per robot the ids (indices into the objects, int) it sees this period.
            collided: (N,) bool, whether each robot ends the period in a collision.
        """
        seen = np.zeros_like(self._seen_before)
        for ids in visible:
            seen[ids] = True
        kind = self.spec.kind
        if kind == "visible":
            out = [float(len(ids)) for ids in visible]
        elif kind == "team_coverage":
            out = [float(seen.sum())] * len(visible)
        else:  # new_coverage
            fresh = ~self._seen_before
            out = [float(fresh[ids].sum()) for ids in visible]
        self._seen_before = seen
        p = self.spec.collision_penalty
        if p:
            out = [r - p if c else r for r, c in zip(out, collided.tolist())]
        return out
