"""The flat observation mode (``obs_mode="flat"``): one float32 vector per robot, the same
space for every robot, for RL libraries and SuperSuit wrappers that need a ``Box``.

Layout of the vector (``B`` = the largest ``n_beams`` of the team):

==============  ===========  =================================================================
entries         key          meaning
==============  ===========  =================================================================
``[0, B)``      scan         the robot's ranges (m); entries past its own ``n_beams`` hold the
                             team's largest ``range_max`` (no return), so robots with
                             different lidars share one space
``[B, B+3)``    pose         believed ``[x, y, yaw]`` in the map frame (m, rad)
``[B+3, B+12)`` pose_cov     the pose covariance, row-major
``[B+12, B+14)`` odom        measured ``[v, omega]`` (m/s, rad/s)
==============  ===========  =================================================================

Bounds are the Dict mode's, widened to the team's largest range.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from gymnasium import spaces

__all__ = ["OBS_MODES", "FlatLayout"]

#: ``obs_mode`` values of the env.
OBS_MODES = ("dict", "flat")


class FlatLayout:
    """Where each part of a robot's observation goes in the flat vector (see the module
    docstring).

    Args:
        n_beams: per robot, its lidar's beam count.
        range_max: per robot, its lidar's maximum range (m).
        pose_bound, cov_bound, odom_bound: the Dict mode's bounds of pose x/y, pose_cov, odom.
    """

    def __init__(self, n_beams: Sequence[int], range_max: Sequence[float], pose_bound: float,
                 cov_bound: float, odom_bound: float) -> None:
        self.beams = max(n_beams)
        self.pad = float(max(range_max))
        b = self.beams
        hi = np.concatenate([np.full(b, self.pad), [pose_bound, pose_bound, np.pi],
                             np.full(9, cov_bound), np.full(2, odom_bound)]).astype(np.float32)
        lo = -hi
        lo[:b] = 0.0
        #: the observation space of every robot
        self.space = spaces.Box(lo, hi, dtype=np.float32)

    @property
    def size(self) -> int:
        return self.beams + 14

    def flatten(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """One robot's Dict observation as a fresh ``(size,)`` float32 vector."""
        out = np.empty(self.size, np.float32)
        scan = obs["scan"]
        n = len(scan)
        out[:n] = scan
        out[n:self.beams] = self.pad
        b = self.beams
        out[b:b + 3] = obs["pose"]
        out[b + 3:b + 12] = obs["pose_cov"].reshape(9)
        out[b + 12:] = obs["odom"]
        return out
