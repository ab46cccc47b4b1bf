"""What the agents of an episode observe, frame by frame: the recorded scans with their robots'
believed or true poses, or the recorded detections (a replay).

``localization`` chooses the poses (:data:`~dkcf_env.harness.recording.LOCALIZATIONS`):

* ``"estimated"``: what each robot believes, the recorded ``pose`` and ``pose_cov`` (the
  observations of the env);
* ``"true"``: the recorded ``true_pose`` (world frame, which is every robot's map frame at
  t = 0) with :data:`TRUE_POSE_COV`, on the same scans: the variant under perfect
  localization, paired with its estimated-pose run.

Both observers take the recording's arrays (a :class:`~dkcf_env.harness.recorder.Recorder`
or a :class:`~dkcf_env.harness.recording.Recording`: ``agents``, ``scans``, ``n_beams``,
``true_pose``, ``pose``, ``pose_cov``, ``odom``, ``detections``) and never write them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from dkcf_env.harness.recording import LOCALIZATIONS
from trackers.fusion.messages import position_sigma
from trackers.perception.observation import parsed_frames

__all__ = ["TRUE_POSE_COV", "check_localization", "detection_observer", "scan_observer"]

#: The pose covariance over ``[x, y, yaw]`` the agents get with ``localization="true"``:
#: (1e-4 m)^2 in x and y, (1e-5 rad)^2 in yaw, uncorrelated. Near-certainty that stays valid
#: everywhere downstream, which zero would not be (agents refuse a pose covariance that is
#: not positive definite, messages a position sigma of 0): it adds at most ~1e-8 m^2 to a
#: detection's covariance within a lidar's range (its range noise alone is ~1e-4 m^2), every
#: robot's position sigma is 1e-4 m (so the inverse-sigma weights are equal), and it is
#: clearly positive definite (the agents' fast check decides it, no eigendecomposition).
TRUE_POSE_COV = np.diag([1e-4**2, 1e-4**2, 1e-5**2])
TRUE_POSE_COV.setflags(write=False)

Observer = Callable[[int, float], None]


def check_localization(localization: object) -> str:
    """``localization`` if it is one of :data:`~dkcf_env.harness.recording.LOCALIZATIONS`;
    ValueError naming the argument and the choices otherwise."""
    if not (isinstance(localization, str) and localization in LOCALIZATIONS):
        raise ValueError(f"localization must be one of {', '.join(map(repr, LOCALIZATIONS))}, "
                         f"got {localization!r}")
    return localization


def _poses(rec: Any, localization: str) -> tuple[np.ndarray, np.ndarray]:
    """(T, N, 3) poses and (T, N, 3, 3) covariances the agents are given."""
    if localization == "true":
        return rec.true_pose, np.broadcast_to(TRUE_POSE_COV, rec.pose_cov.shape)
    return rec.pose, rec.pose_cov


def scan_observer(agents: Mapping, rec: Any, localization: str) -> Observer:
    """``observe(k, t)``: every agent observes its robot's recorded scan of frame ``k`` with
    the poses of ``localization`` and its odometry, the env's observation (``scan``, ``pose``,
    ``pose_cov``, ``odom``; ``odom`` left out for a recording without it) parsed
    (``agents`` by name; ``rec`` must hold scans)."""
    poses, covs = _poses(rec, localization)
    # the observations, parsed once as a whole (the same arrays observe() would parse from
    # each frame; observe() takes a ParsedObservation as parsed); robot i's scans are its own
    # n_beams[i] beams (a team's lidars may differ)
    odom = getattr(rec, "odom", None)  # None: a recording written before odometry
    rows = [(agents[a].observe,
             parsed_frames(rec.scans[:, i, :b], poses[:, i], covs[:, i], b, a,
                           None if odom is None else odom[:, i]))
            for i, (a, b) in enumerate(zip(rec.agents, rec.n_beams.tolist()))]

    def observe(k: int, t: float) -> None:
        for agent_observe, frame in rows:
            agent_observe(frame(k), t)

    return observe


def detection_observer(agents: Mapping, rec: Any, localization: str) -> Observer:
    """``observe(k, t)``: every agent observes its robot's recorded detections of frame ``k``
    (``observe_detections``) with the position sigma of the pose covariance of
    ``localization``, which must be the one the detections were computed with."""
    _, covs = _poses(rec, localization)
    rows = [(agents[a], rec.detections[a].at, covs[:, i]) for i, a in enumerate(rec.agents)]

    def observe(k: int, t: float) -> None:
        for agent, detections_at, pose_cov in rows:
            z, R = detections_at(k)
            agent.observe_detections(t, z, R, position_sigma(pose_cov[k]))

    return observe
