"""The single-robot tracking agent :class:`LocalAgent` (the :class:`trackers.protocol.TrackingAgent`
protocol without communication): scan -> DBSCAN detections -> local Kalman/GNN tracks.

Observations are validated by :mod:`trackers.perception.observation`; the global tracks are
the local tracks. :class:`trackers.fusion.agent.FusionAgent` builds on it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from trackers.perception.detection import (
    DEFAULT_DETECTOR,
    Detections,
    DetectorConfig,
    detect_trusted,
)
from trackers.perception.observation import (
    check_detections,
    check_time,
    parse_observation_with_variance,
)
from trackers.perception.tracker import DEFAULT_TRACKER, LocalTracker, TrackerConfig
from trackers.tracks import TrackSet

if TYPE_CHECKING:
    from trackers.fusion.messages import Message

__all__ = ["LocalAgent"]


class LocalAgent:
    """Detection + local tracking only: no messages; global tracks are the local tracks.

    Args:
        name: the agent's name (e.g. ``"robot_0"``), used in error messages.
        beam_angles: (n_beams,) beam angles in the laser frame, rad.
        range_max: the lidar's maximum range, m: readings at or beyond it are no return.
        detector: detection parameters (its ``range_max`` is replaced by the argument).
        tracker: local tracker thresholds.
        team: accepted for the factory contract every agent shares (``make_agent`` passes the
            team); a local agent fuses nothing, so it is not used.
    """

    def __init__(
        self,
        name: str,
        *,
        beam_angles: np.ndarray,
        range_max: float,
        detector: DetectorConfig = DEFAULT_DETECTOR,
        tracker: TrackerConfig = DEFAULT_TRACKER,
        team: Sequence[str] | None = None,
    ) -> None:
        angles = np.array(beam_angles, dtype=np.float64).reshape(-1)
        if len(angles) == 0 or not np.isfinite(angles).all():
            raise ValueError(f"agent {name!r}: beam_angles must be a non-empty finite array")
        range_max = float(range_max)
        if not (math.isfinite(range_max) and range_max > 0):
            raise ValueError(f"agent {name!r}: range_max must be finite and > 0, got {range_max!r}")
        if not isinstance(detector, DetectorConfig):
            raise ValueError(f"agent {name!r}: detector must be a DetectorConfig")  # noqa: TRY004
        angles.flags.writeable = False
        self.name = name
        self.beam_angles = angles
        self.range_max = range_max
        self.detector_config = dataclasses.replace(detector, range_max=range_max)
        self.tracker = LocalTracker(tracker)
        self._detections: Detections | None = None
        self._replayed: tuple[np.ndarray, np.ndarray] | None = None
        self._local = TrackSet.empty()
        #: ``(pose_cov[0, 0] + pose_cov[1, 1]) / 2`` (m^2) of the last observe()'s observation
        #: as given (NaN before the first)
        self.position_variance = math.nan
        self._counts = {
            "scans": 0,
            "detections": 0,
            "beams_invalid": 0,
            "beams_no_return": 0,
            "clusters_rejected": 0,
            "points_static": 0,
            "messages_received": 0,
            "messages_ignored": 0,
        }

    def observe(self, obs: Mapping[str, np.ndarray], t: float) -> TrackSet:
        """Detect objects in ``obs['scan']`` and run the local tracker at time ``t``."""
        t = check_time(t, self.tracker.t, self.name)
        scan, pose, cov, var = parse_observation_with_variance(obs, len(self.beam_angles), self.name)
        # the inputs are validated (here and in __init__), the detections are ours: skip the
        # public entry points' checks; z and R are shared with the tracker, so read-only
        det = detect_trusted(scan, self.beam_angles, pose, cov, self.detector_config)
        z, R = det.z, det.R
        check_detections(z, R, self.name)
        z.setflags(write=False)  # setflags: half the cost of assigning .flags.writeable
        R.setflags(write=False)
        self._local = self.tracker.step_trusted(t, z, R)
        self._detections = det
        self.position_variance = var
        c = self._counts
        c["scans"] += 1
        c["detections"] += len(z)
        c["beams_invalid"] += det.n_invalid
        c["beams_no_return"] += det.n_no_return
        c["clusters_rejected"] += det.n_rejected
        c["points_static"] += det.n_static
        return self._local

    def observe_detections(self, t: float, z: np.ndarray, R: np.ndarray, sigma: float) -> TrackSet:
        """:meth:`observe` from detections instead of a scan (replays, synthetic data): step the
        tracker with ``z (k, 2)``, ``R (k, 2, 2)`` (map frame) at ``t`` (s). ``sigma`` (the
        robot's position std, m) is accepted for protocol symmetry with fusion agents, which
        put it in their messages; a local agent sends none. Lidar counters are not touched."""
        t = check_time(t, self.tracker.t, self.name)
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"agent {self.name!r}: sigma must be finite and > 0, got {sigma!r}")
        z = np.asarray(z, np.float64).reshape(-1, 2)
        R = np.asarray(R, np.float64).reshape(-1, 2, 2)
        try:
            self._local = self.tracker.step(t, z, R)
        except ValueError as e:
            raise ValueError(f"agent {self.name!r}: {e}") from None
        self._detections = None
        self._replayed = (z.copy(), R.copy())
        return self._local

    def outbox(self, t: float) -> None:
        """A local agent sends nothing."""
        return

    def fuse(self, messages: Sequence[Message], t: float) -> TrackSet:
        """Messages are counted and ignored; returns the local tracks. ``t`` (s) must be a finite
        number not before the last observation (ValueError naming the agent otherwise)."""
        check_time(t, self.tracker.t, self.name)
        n = len(messages)
        self._counts["messages_received"] += n
        self._counts["messages_ignored"] += n
        return self._local

    def local_tracks(self) -> TrackSet:
        return self._local

    def global_tracks(self) -> TrackSet:
        return self._local

    def last_detections(self) -> tuple[np.ndarray, np.ndarray]:
        if self._detections is not None:
            return self._detections.z.copy(), self._detections.R.copy()
        if self._replayed is not None:
            return self._replayed[0].copy(), self._replayed[1].copy()
        return np.zeros((0, 2)), np.zeros((0, 2, 2))

    def last_detection_result(self) -> Detections | None:
        """Everything the detector produced for the last scan (points, labels, counts); its
        ``z`` and ``R`` are read-only (the tracker holds them)."""
        return self._detections

    @property
    def stats(self) -> dict[str, int | float]:
        return {**self._counts, **self.tracker.stats}
