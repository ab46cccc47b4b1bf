"""The environment in PettingZoo's versioned-module convention::

    from dkcf_env import dkcf_tracking_v0

    env = dkcf_tracking_v0.parallel_env(scenario="paper")   # ParallelEnv
    aec = dkcf_tracking_v0.env()                             # AECEnv
    raw = dkcf_tracking_v0.raw_env()                         # the unwrapped DkcfTrackingEnv

The version in the name is ``metadata["name"]``'s and changes when the observation, action or
reward semantics change incompatibly, as PettingZoo's own environments do.
"""

from __future__ import annotations

from dkcf_env.world.env import DkcfTrackingEnv, env, parallel_env

__all__ = ["env", "parallel_env", "raw_env"]

#: The unwrapped parallel environment class (PettingZoo's ``raw_env``).
raw_env = DkcfTrackingEnv
