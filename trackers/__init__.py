"""Tracking and fusion agents for dkcf-env. Imports neither mujoco nor dkcf_env.

Blocks, lowest first (see ``docs/ARCHITECTURE.md``); each imports only the ones before it:

* :mod:`trackers.numerics` -- compile settings and bit-exact numeric helpers (numpy + numba
  only), shared with the world modules of :mod:`dkcf_env`;
* :mod:`trackers.tracks` and :mod:`trackers.protocol` -- the track set and the agent protocol,
  the contract between the blocks;
* :mod:`trackers.perception` -- one robot alone: static map, DBSCAN detection, Kalman filter,
  association, the local tracker and :class:`LocalAgent`;
* :mod:`trackers.fusion` -- what robots share: messages, frame alignment, cross-robot
  association, consensus rules, weights and :class:`FusionAgent`;
* :mod:`trackers.variants` -- the registry of named variants, which builds agents.

Importing this package is cheap: the names below are loaded on first use.
"""

#: public name -> the module that defines it (loaded on first access, PEP 562)
_LAZY = {
    "TrackingAgent": "trackers.protocol",
    "LocalAgent": "trackers.perception.agent",
    "FusionAgent": "trackers.fusion.agent",
    "Detections": "trackers.perception.detection",
    "DetectorConfig": "trackers.perception.detection",
    "detect": "trackers.perception.detection",
    "LocalTracker": "trackers.perception.tracker",
    "TrackerConfig": "trackers.perception.tracker",
    "H": "trackers.tracks",
    "TrackSet": "trackers.tracks",
    "VARIANTS": "trackers.variants",
    "VariantConfig": "trackers.variants",
    "make_agent": "trackers.variants",
    "variant_names": "trackers.variants",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'trackers' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
