"""dkcf-env: a MuJoCo world of lidar robots and moving cylinders as a PettingZoo environment.

``parallel_env(scenario="paper")`` is the parallel environment, ``env(...)`` its AEC version;
scenarios come from ``get_scenario(name)`` or :class:`Scenario` (``from_toml``,
``with_overrides``).
"""

import os

# Headless rendering by default (this must precede the first `import mujoco`); a value the user
# set, e.g. MUJOCO_GL=osmesa or glfw, is kept.
os.environ.setdefault("MUJOCO_GL", "egl")

from dkcf_env.env import DkcfTrackingEnv, env, parallel_env
from dkcf_env.scenario import Scenario, get_scenario

__all__ = ["DkcfTrackingEnv", "Scenario", "env", "get_scenario", "parallel_env"]
