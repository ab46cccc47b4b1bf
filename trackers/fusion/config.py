"""How a fusion agent is configured: its consensus and weight parts (frozen, validated).

What this module is for: the two configuration parts of
:class:`~trackers.fusion.agent.FusionAgent` that a variant of :mod:`trackers.variants` names
besides the perception and alignment ones -- :class:`ConsensusConfig` (the fusion rule and
message handling) and :class:`WeightConfig` (the adaptive DKCF's neighbour weights) -- and
the names they accept, :data:`RULES` and :data:`WEIGHT_RULES`. The frame alignment's part is
:class:`trackers.fusion.alignment.AlignerConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from trackers.fusion.cross_association import CrossAssociationConfig
from trackers.fusion.messages import MessageLimits

__all__ = ["RULES", "WEIGHT_RULES", "ConsensusConfig", "WeightConfig"]

#: Consensus rules: local only, the paper's standard and adaptive DKCF, covariance intersection.
RULES = ("none", "dkcf", "adaptive", "ci")
#: Weight rules of the adaptive DKCF (``trackers.fusion.weights``).
WEIGHT_RULES = ("inverse_sigma", "inverse_trace", "exponential")


@dataclass(frozen=True)
class ConsensusConfig:
    """How an agent fuses its neighbours' messages (the variant's ``consensus`` part).

    Attributes:
        rule: one of :data:`RULES` (default ``"dkcf"``, the paper's standard consensus).
        time_compensation: predict a neighbour's estimates and measurements from the message
            stamp to the receiver's time with F(dt), Q(dt) before fusion (default False: fuse
            as received, as in the paper).
        use_information: add the neighbours' measurement information u_j, U_j in the DKCF
            rules (default True, the paper).
        weight_information: with ``rule="adaptive"``, let the weights also discount the
            neighbours' information (:func:`trackers.fusion.consensus.adaptive_dkcf_weighted_information`,
            an extension; default False: the paper's rule, weights in the consensus term only).
        extension_min_weight: the field-of-view extension (neighbour-only tracks in the
            global view) takes a neighbour's tracks only while that neighbour's inverse-sigma
            weight ``w_j = (1/sigma_j) / (1/sigma_i + sum_k 1/sigma_k)`` over self and the
            current neighbours is at least this; the tracks of a less trusted neighbour are
            left out (counted in ``extension_tracks_rejected``). This is the adaptive scheme's
            "conservative rejection" the paper describes for its well-localized robot: it
            protects the global view from a drifting neighbour's ghosts at the cost of the
            neighbour's valid extensions. Default 0.0 (every neighbour-only track is taken,
            the standard DKCF).
        limits: what a received message must satisfy (max age etc.).
        association: cross-robot association parameters.
    """

    rule: str = "dkcf"
    time_compensation: bool = False
    use_information: bool = True
    weight_information: bool = False
    extension_min_weight: float = 0.0
    limits: MessageLimits = field(default_factory=MessageLimits)
    association: CrossAssociationConfig = field(default_factory=CrossAssociationConfig)

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"ConsensusConfig.rule must be one of {RULES}, got {self.rule!r}")
        for name in ("time_compensation", "use_information", "weight_information"):
            if type(getattr(self, name)) is not bool:
                raise ValueError(f"ConsensusConfig.{name} must be a bool, got "
                                 f"{getattr(self, name)!r}")
        w = self.extension_min_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
            raise ValueError(
                f"ConsensusConfig.extension_min_weight must be in [0, 1], got {w!r}"
            )
        if type(self.limits) is not MessageLimits:
            raise ValueError(f"ConsensusConfig.limits must be a MessageLimits, got "
                             f"{self.limits!r}")
        if type(self.association) is not CrossAssociationConfig:
            raise ValueError("ConsensusConfig.association must be a CrossAssociationConfig, "
                             f"got {self.association!r}")


@dataclass(frozen=True)
class WeightConfig:
    """Neighbour weights of the adaptive DKCF (the variant's ``weights`` part).

    Attributes:
        rule: one of :data:`WEIGHT_RULES` (default ``"inverse_sigma"``, the paper's).
        tau: temperature (m^2) of the ``"exponential"`` rule (default 0.05).
    """

    rule: str = "inverse_sigma"
    tau: float = 0.05

    def __post_init__(self) -> None:
        if self.rule not in WEIGHT_RULES:
            raise ValueError(f"WeightConfig.rule must be one of {WEIGHT_RULES}, got "
                             f"{self.rule!r}")
        if not (isinstance(self.tau, (int, float)) and math.isfinite(self.tau)
                and self.tau > 0):
            raise ValueError(f"WeightConfig.tau must be finite and > 0, got {self.tau!r}")
