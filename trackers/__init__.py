"""Tracking and fusion agents for dkcf-env. Imports neither mujoco nor dkcf_env."""

from trackers.agent import LocalAgent, TrackingAgent
from trackers.detection import Detections, DetectorConfig, detect
from trackers.tracker import LocalTracker, TrackerConfig
from trackers.tracks import H, TrackSet
from trackers.variants import VARIANTS, VariantConfig, make_agent, variant_names

__all__ = [
    "VARIANTS",
    "Detections",
    "DetectorConfig",
    "H",
    "LocalAgent",
    "LocalTracker",
    "TrackSet",
    "TrackerConfig",
    "TrackingAgent",
    "VariantConfig",
    "detect",
    "make_agent",
    "variant_names",
]
