"""Tracking and fusion agents for dkcf-env. Imports neither mujoco nor dkcf_env."""

from trackers.agent import LocalAgent, TrackingAgent
from trackers.detection import DetectorConfig, Detections, detect
from trackers.tracker import LocalTracker, TrackerConfig
from trackers.tracks import H, TrackSet
from trackers.variants import VARIANTS, VariantConfig, make_agent, variant_names

__all__ = [
    "H",
    "TrackSet",
    "DetectorConfig",
    "Detections",
    "detect",
    "LocalTracker",
    "TrackerConfig",
    "TrackingAgent",
    "LocalAgent",
    "VARIANTS",
    "VariantConfig",
    "make_agent",
    "variant_names",
]
