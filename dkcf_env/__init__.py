"""dkcf-env: a MuJoCo world of lidar robots and moving cylinders as a PettingZoo environment.

``parallel_env(scenario="paper")`` is the parallel environment, ``env(...)`` its AEC version;
scenarios come from ``get_scenario(name)`` or :class:`Scenario` (``from_toml``,
``with_overrides``).

The package has two blocks (see ``docs/ARCHITECTURE.md``):

* :mod:`dkcf_env.world` -- the simulated world: scenario, MuJoCo scene, objects, lidar,
  localization, network, the PettingZoo env, scripted policies and rendering. It imports no
  tracking code except the low-level :mod:`trackers.numerics`.
* :mod:`dkcf_env.harness` -- episodes, recordings, metrics, sweeps, plots and the ``dkcf``
  command: it drives the world and the :mod:`trackers` agents.

Importing this package is cheap: the names below are loaded on first use.
"""

import os

# Headless rendering by default (this must precede the first `import mujoco`); a value the user
# set, e.g. MUJOCO_GL=osmesa or glfw, is kept.
os.environ.setdefault("MUJOCO_GL", "egl")

#: public name -> the module that defines it (loaded on first access, PEP 562)
_LAZY = {
    "DkcfTrackingEnv": "dkcf_env.world.env",
    "env": "dkcf_env.world.env",
    "parallel_env": "dkcf_env.world.env",
    "Scenario": "dkcf_env.world.scenario",
    "get_scenario": "dkcf_env.world.scenario",
}

__all__ = ["DkcfTrackingEnv", "Scenario", "env", "get_scenario", "parallel_env"]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'dkcf_env' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
