"""One robot alone: from a lidar scan to local tracks, no communication.

Contract: :class:`trackers.perception.agent.LocalAgent` implements
:class:`trackers.protocol.TrackingAgent`; everything here is in the robot's map frame with
states ``[x, vx, y, vy]`` (:mod:`trackers.tracks`). Imports :mod:`trackers.numerics`,
:mod:`trackers.tracks` and :mod:`trackers.protocol` only (never :mod:`trackers.fusion`).

Pipeline: :mod:`~.static_map` (the map's structure) -> :mod:`~.dbscan` and :mod:`~.detection`
(scan -> clusters -> centroids with covariances) -> :mod:`~.kalman` and :mod:`~.association`
(constant-velocity filter, gated Hungarian assignment) -> :mod:`~.tracker` (track life cycle)
-> :mod:`~.observation` (validated env observations) and :mod:`~.agent` (the agent).
"""
