"""Named tracking variants: each name maps to a frozen configuration of parts.

A variant is data (:class:`VariantConfig`): the factory of its agent (usually the agent class
itself) and the frozen configs of its parts (detector, tracker, aligner, consensus rule, weight
rule). Adding a variant is one entry in :data:`VARIANTS`, not a subclass. The registry builds
agents, the agents know nothing of it: :func:`make_agent` calls
``factory(name, beam_angles=..., range_max=..., **parts)`` with the parts the variant sets
(those that are not None) as keyword arguments, and gets a
:class:`~trackers.protocol.TrackingAgent`.

Overrides given to :func:`configure` and :func:`make_agent` change parts without touching the
registry. They are one mapping of dotted paths, the grammar of the scenario overrides
(``network.latency_mean``), whose first segment is a part (:data:`PARTS`):

* ``{"detector": DetectorConfig(eps=0.2)}`` replaces a whole part;
* ``{"tracker.max_misses": 10, "detector.eps": 0.2}`` replaces one field of a part (a whole
  part given in the same mapping is replaced first, then its fields).

The keyword spelling of earlier versions (``tracker__max_misses``) is refused with a
ValueError that names the dotted path to use.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from trackers.fusion.agent import FusionAgent
from trackers.fusion.alignment import AlignerConfig
from trackers.fusion.config import ConsensusConfig, WeightConfig
from trackers.perception.agent import LocalAgent
from trackers.perception.detection import DetectorConfig
from trackers.perception.tracker import TrackerConfig
from trackers.protocol import TrackingAgent

__all__ = ["PARTS", "VARIANTS", "VariantConfig", "configure", "make_agent", "variant_names"]

#: Names of the replaceable parts of a variant (fields of :class:`VariantConfig`).
PARTS = ("detector", "tracker", "aligner", "consensus", "weights")


#: The tracker of every registered variant: the default thresholds plus the moving-object gate
#: (a track is confirmed once it has moved 0.4 m from its birth position), so static structure
#: that leaks through the detector (walls seen by a drifting robot, whose believed pose jumps by
#: up to ~0.2 m at a map-matching fix) is never confirmed as an object.
VARIANT_TRACKER = TrackerConfig(min_confirm_displacement=0.4)

#: Adaptive variants leave a neighbour's tracks out of the field-of-view extension while its
#: inverse-sigma weight is below this (with two robots: while its position sigma is more than
#: three times one's own), the paper's "conservative rejection" by the well-localized robot.
ADAPTIVE_EXTENSION_WEIGHT = 0.25


@dataclass(frozen=True)
class VariantConfig:
    """One tracking pipeline.

    Attributes:
        factory: builds the agent: ``factory(name, *, beam_angles, range_max, **parts)``
            with the parts set below (not None) as keywords; an agent class is one.
        detector: scan -> detections parameters.
        tracker: local tracker thresholds.
        aligner: frame-alignment config (fusion variants), None when unused.
        consensus: fusion-rule config (fusion variants), None when unused.
        weights: neighbour-weight rule config (fusion variants), None when unused.
        description: one line for listings and reports.
    """

    factory: Callable[..., TrackingAgent]
    detector: DetectorConfig = dataclasses.field(default_factory=DetectorConfig)
    tracker: TrackerConfig = dataclasses.field(default_factory=lambda: VARIANT_TRACKER)
    aligner: Any = None
    consensus: Any = None
    weights: Any = None
    description: str = ""


#: The registry: variant name -> configuration. Read-only; one entry per variant.
VARIANTS: Mapping[str, VariantConfig] = MappingProxyType(
    {
        "local": VariantConfig(
            factory=LocalAgent,
            description="single-robot detection + KF/GNN tracking, no communication",
        ),
        "dkcf": VariantConfig(
            factory=FusionAgent,
            aligner=AlignerConfig(),
            consensus=ConsensusConfig(rule="dkcf"),
            description="standard DKCF (paper) with MOTLEE frame alignment",
        ),
        "dkcf-adaptive": VariantConfig(
            factory=FusionAgent,
            aligner=AlignerConfig(),
            consensus=ConsensusConfig(rule="adaptive",
                                      extension_min_weight=ADAPTIVE_EXTENSION_WEIGHT),
            weights=WeightConfig(rule="inverse_sigma"),
            description="adaptive DKCF (paper): inverse-sigma weights in the consensus term, "
            "untrusted neighbours left out of the field-of-view extension",
        ),
        "dkcf-adaptive-tc": VariantConfig(
            factory=FusionAgent,
            aligner=AlignerConfig(),
            consensus=ConsensusConfig(rule="adaptive", time_compensation=True,
                                      extension_min_weight=ADAPTIVE_EXTENSION_WEIGHT),
            weights=WeightConfig(rule="inverse_sigma"),
            description="adaptive DKCF with neighbour estimates predicted to the receive time",
        ),
        "dkcf-adaptive-info": VariantConfig(
            factory=FusionAgent,
            aligner=AlignerConfig(),
            consensus=ConsensusConfig(rule="adaptive", weight_information=True,
                                      extension_min_weight=ADAPTIVE_EXTENSION_WEIGHT),
            weights=WeightConfig(rule="inverse_sigma"),
            description="extension: adaptive DKCF whose weights also discount the information "
            "of less trusted neighbours",
        ),
        "ci": VariantConfig(
            factory=FusionAgent,
            aligner=AlignerConfig(),
            consensus=ConsensusConfig(rule="ci"),
            description="covariance intersection of own and aligned neighbour tracks (baseline)",
        ),
    }
)


def variant_names() -> list[str]:
    """Names of the registered variants, in registry order."""
    return list(VARIANTS)


def configure(variant: str | VariantConfig,
              overrides: Mapping[str, Any] | None = None) -> VariantConfig:
    """The variant's configuration with ``overrides`` applied (dotted paths, see the module
    docstring): ``configure("dkcf", {"detector.eps": 0.2, "tracker.max_misses": 10})``.

    Raises:
        ValueError: on an unknown variant, part or field, a part of the wrong type, an invalid
            field value (from the part's own validation) or a ``part__field`` key.
    """
    if isinstance(variant, VariantConfig):
        cfg = variant
    elif variant in VARIANTS:
        cfg = VARIANTS[variant]
    else:
        raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ValueError(f"agent overrides must be a mapping of dotted paths, got "  # noqa: TRY004
                         f"{type(overrides).__name__}")
    changes: dict[str, Any] = {}
    per_part: dict[str, dict[str, Any]] = {}
    for key, value in (overrides or {}).items():
        if not isinstance(key, str):
            raise ValueError(f"agent override key {key!r} is not a string")  # noqa: TRY004
        if "__" in key:
            raise ValueError(f"agent override {key!r}: overrides are dotted paths now, use "
                             f"{key.replace('__', '.')!r}")
        part, dot, field = key.partition(".")
        if part not in PARTS:
            raise ValueError(f"unknown agent override {key!r}; its first segment must be a "
                             f"part: {', '.join(PARTS)}")
        if not dot:
            current = getattr(cfg, part)
            if current is not None and not isinstance(value, type(current)):
                raise ValueError(f"agent override {key!r} must be a {type(current).__name__}, "
                                 f"got {type(value).__name__}")
            changes[part] = value
        elif not field or "." in field:
            raise ValueError(f"agent override {key!r}: expected 'part' or 'part.field'")
        else:
            per_part.setdefault(part, {})[field] = value
    for part, kw in per_part.items():
        base = changes.get(part, getattr(cfg, part))
        if base is None or not dataclasses.is_dataclass(base):
            raise ValueError(f"agent override {part}.{next(iter(kw))}: variant has no {part} "
                             f"config to modify")
        known = {f.name for f in dataclasses.fields(base)}
        for field in kw:
            if field not in known:
                raise ValueError(
                    f"agent override {part}.{field}: {type(base).__name__} has no field {field!r}"
                )
        changes[part] = dataclasses.replace(base, **kw)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def make_agent(
    variant: str | VariantConfig,
    name: str,
    *,
    beam_angles: np.ndarray,
    range_max: float,
    overrides: Mapping[str, Any] | None = None,
) -> TrackingAgent:
    """Build the agent of ``variant`` for robot ``name``.

    Args:
        variant: a name from :func:`variant_names` or a :class:`VariantConfig`.
        name: the robot/agent name (e.g. ``"robot_0"``).
        beam_angles: (n_beams,) lidar beam angles in the laser frame, rad.
        range_max: lidar maximum range, m.
        overrides: dotted-path part overrides, e.g. ``{"detector.eps": 0.2}`` or
            ``{"detector": DetectorConfig(eps=0.2)}``; see the module docstring.

    Raises:
        ValueError: on an unknown variant or a bad override (see :func:`configure`), or bad
            sensor arguments (from the agent).
    """
    cfg = configure(variant, overrides)
    parts = {p: getattr(cfg, p) for p in PARTS if getattr(cfg, p) is not None}
    return cfg.factory(name, beam_angles=beam_angles, range_max=range_max, **parts)
