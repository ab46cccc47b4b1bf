"""The agent protocol: what the rollout needs from a robot's tracking pipeline.

A rollout drives every agent the same way each control period::

    local = agent.observe(obs, t)          # scan -> detections -> local tracker
    msg = agent.outbox(t)                  # Message for the network, or None
    fused = agent.fuse(received, t)        # fold neighbours' messages in -> global tracks

``obs`` is the environment's observation of one robot (float32 arrays): ``scan (n_beams,)``
ranges in metres (no return reads ``range_max``), ``pose (3,)`` believed ``[x, y, yaw]`` in the
robot's map frame, ``pose_cov (3, 3)`` and ``odom (2,)``. All tracks are in the robot's map
frame, state ``[x, vx, y, vy]`` (:class:`trackers.tracks.TrackSet`). Messages are
:class:`trackers.fusion.messages.Message` (a type only here: this module loads no fusion code).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from trackers.tracks import TrackSet

if TYPE_CHECKING:
    from trackers.fusion.messages import Message

__all__ = ["TrackingAgent"]


@runtime_checkable
class TrackingAgent(Protocol):
    """What the rollout needs from a robot's tracking pipeline.

    Implementations never let bad input corrupt their state: a malformed observation or a
    decreasing ``t`` raises ValueError naming the agent and field; a malformed, stale or
    non-finite message is rejected and counted in ``stats`` (``messages_rejected_<reason>``).
    """

    name: str

    def observe(self, obs: Mapping[str, np.ndarray], t: float) -> TrackSet:
        """Process one observation taken at time ``t`` (s); return the local tracks."""
        ...

    def outbox(self, t: float) -> Message | None:
        """The message to broadcast at time ``t``, or None when there is nothing to send."""
        ...

    def fuse(self, messages: Sequence[Message], t: float) -> TrackSet:
        """Fold the neighbours' messages received at ``t`` in; return the global tracks."""
        ...

    def local_tracks(self) -> TrackSet:
        """Tracks from this robot's own sensing after the last ``observe``."""
        ...

    def global_tracks(self) -> TrackSet:
        """Tracks after the last ``fuse`` (the local tracks for a non-communicating agent)."""
        ...

    def last_detections(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z (k, 2), R (k, 2, 2))`` of the last ``observe``, map frame."""
        ...

    @property
    def stats(self) -> dict[str, int | float]:
        """Counters since construction (scans, detections, invalid beams, messages, ...)."""
        ...
