"""What robots share: messages, frame alignment, cross-robot association, consensus.

Contract: :class:`trackers.fusion.agent.FusionAgent` implements
:class:`trackers.protocol.TrackingAgent` on top of a perception
:class:`~trackers.perception.agent.LocalAgent`; :mod:`~.messages` is the wire format between
robots. Imports :mod:`trackers.numerics`, :mod:`trackers.tracks`, :mod:`trackers.protocol` and
:mod:`trackers.perception`; never :mod:`trackers.variants` (the registry builds agents, not the
other way round).

Modules: :mod:`~.messages` (schema and validation), :mod:`~.alignment` (SE(2) frame alignment),
:mod:`~.cross_association` (global ids across robots), :mod:`~.weights` and :mod:`~.consensus`
(the DKCF rules and covariance intersection), :mod:`~.agent` (the agent).
"""
