"""What robots share: messages, frame alignment, cross-robot association, consensus.

Contract: :class:`trackers.fusion.agent.FusionAgent` implements
:class:`trackers.protocol.TrackingAgent` on top of a perception
:class:`~trackers.perception.agent.LocalAgent`; :mod:`~.messages` is the wire format between
robots. Imports :mod:`trackers.numerics`, :mod:`trackers.tracks`, :mod:`trackers.protocol` and
:mod:`trackers.perception`; never :mod:`trackers.variants` (the registry builds agents, not the
other way round).

Modules: :mod:`~.messages` (schema, limits, construction and validation) with
:mod:`~.message_checks` (its compiled checks), :mod:`~.se2` (the SE(2) algebra of frames),
:mod:`~.alignment` (the frame aligner) with :mod:`~.alignment_kernels` (its window and
estimate) and :mod:`~.msac` (its hypotheses and scoring), :mod:`~.cross_association` (global
ids across robots), :mod:`~.weights` and :mod:`~.consensus` (the DKCF rules and covariance
intersection) with :mod:`~.ci_kernels` (the compiled covariance intersection),
:mod:`~.senders` (which senders a receiver keeps state for, and its per-sender counts),
:mod:`~.config` (the agent's consensus and weight parts), :mod:`~.agent` (the agent).
"""
