"""Named tracking variants: each name maps to a frozen configuration of parts.

A variant is data (:class:`VariantConfig`): the factory of its agent (usually the agent class
itself) and the frozen configs of its parts (detector, tracker, aligner, consensus rule, weight
rule). Adding a variant is one entry in :data:`VARIANTS`, not a subclass. The registry builds
agents, the agents know nothing of it: :func:`make_agent` calls
``factory(name, beam_angles=..., range_max=..., **parts)`` with the parts the variant sets
(those that are not None) as keyword arguments, and gets a
:class:`~trackers.protocol.TrackingAgent`.

Researchers add variants without editing this module: :func:`register_variant` (a
:class:`VariantConfig`, or a base variant plus overrides) or :func:`load_variants_file` (a TOML
file of such tables, ``dkcf ... --variants-file``). Built-in variants cannot be replaced. A
factory may be any importable callable with the factory signature (``"pkg.module:callable"``,
:func:`import_factory`), e.g. a researcher's own agent class.

Overrides given to :func:`configure` and :func:`make_agent` change parts without touching the
registry. They are one mapping of dotted paths, the grammar of the scenario overrides
(``network.latency_mean``), whose first segment is a part (:data:`PARTS`):

* ``{"detector": DetectorConfig(eps=0.2)}`` replaces a whole part;
* ``{"tracker.max_misses": 10, "detector.eps": 0.2}`` replaces one field of a part (a whole
  part given in the same mapping is replaced first, then its fields);
* ``{"consensus.limits.max_age": 2.0}`` reaches into a nested config.

The keyword spelling of earlier versions (``tracker__max_misses``) is refused with a
ValueError that names the dotted path to use.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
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

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

__all__ = ["BUILTIN_VARIANTS", "PARTS", "VARIANTS", "VariantConfig", "VariantImportError",
           "configure", "factory_path", "import_factory", "load_variants_file", "make_agent",
           "register_variant", "unregister_variant", "variant_from_data", "variant_names",
           "variant_to_data", "with_factory"]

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
        name: the name it is registered under ("" for an unregistered configuration);
            :func:`configure` keeps it, so a recording of ``configure("dkcf", ...)`` still
            says which variant it started from.
    """

    factory: Callable[..., TrackingAgent]
    detector: DetectorConfig = dataclasses.field(default_factory=DetectorConfig)
    tracker: TrackerConfig = dataclasses.field(default_factory=lambda: VARIANT_TRACKER)
    aligner: Any = None
    consensus: Any = None
    weights: Any = None
    description: str = ""
    name: str = ""


_BUILTIN: dict[str, VariantConfig] = {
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
_REGISTRY: dict[str, VariantConfig] = {
    name: dataclasses.replace(cfg, name=name) for name, cfg in _BUILTIN.items()}
#: The registry: variant name -> configuration, the built-ins first, then what
#: :func:`register_variant` added, in order. A read-only view.
VARIANTS: Mapping[str, VariantConfig] = MappingProxyType(_REGISTRY)
#: The names of the built-in variants (they cannot be replaced).
BUILTIN_VARIANTS: frozenset[str] = frozenset(_BUILTIN)


def variant_names() -> list[str]:
    """Names of the registered variants, in registry order."""
    return list(VARIANTS)


def configure(variant: str | VariantConfig,
              overrides: Mapping[str, Any] | None = None) -> VariantConfig:
    """The variant's configuration with ``overrides`` applied (dotted paths, see the module
    docstring): ``configure("dkcf", {"detector.eps": 0.2, "consensus.limits.max_age": 2.0})``.
    A path may reach into nested configs at any depth (``consensus.limits.max_age``).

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
        elif not field or "" in field.split("."):
            raise ValueError(f"agent override {key!r}: expected 'part' or 'part.field[.field]'")
        else:
            per_part.setdefault(part, {})[field] = value
    for part, fields in per_part.items():
        base = changes.get(part, getattr(cfg, part))
        if base is None or not dataclasses.is_dataclass(base):
            raise ValueError(f"agent override {part}.{next(iter(fields))}: variant has no "
                             f"{part} config to modify")
        changes[part] = _replace_nested(base, fields, part)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def _replace_nested(base: Any, fields: Mapping[str, Any], prefix: str) -> Any:
    """``base`` (a dataclass) with ``fields`` (dotted paths below it) replaced, nested
    dataclasses rebuilt the same way (each validates itself on construction)."""
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for path, value in fields.items():
        head, dot, rest = path.partition(".")
        (nested.setdefault(head, {}).__setitem__(rest, value) if dot
         else direct.__setitem__(head, value))
    known = {f.name for f in dataclasses.fields(base)}
    for head in (*direct, *nested):
        if head not in known:
            raise ValueError(f"agent override {prefix}.{head}: {type(base).__name__} has no "
                             f"field {head!r}")
    for head, sub in nested.items():
        inner = direct.get(head, getattr(base, head))
        if not dataclasses.is_dataclass(inner):
            raise ValueError(f"agent override {prefix}.{head}.{next(iter(sub))}: "
                             f"{prefix}.{head} is not a config with fields")
        direct[head] = _replace_nested(inner, sub, f"{prefix}.{head}")
    return dataclasses.replace(base, **direct)


_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


def register_variant(name: str, config: VariantConfig | Mapping[str, Any], *,
                     replace: bool = False) -> VariantConfig:
    """Add a variant to the registry without editing this module; returns it as registered.

    Args:
        name: letters, digits and ``_.+-`` (no commas or spaces: the CLI takes comma lists).
        config: a :class:`VariantConfig`, or a mapping ``{"base": "<variant>", "description":
            "...", "factory": "pkg.module:callable", <dotted overrides>...}`` (``base``
            required; the overrides as :func:`configure` takes them).
        replace: allow replacing a variant registered earlier (never a built-in).

    Raises:
        ValueError: naming the variant: a built-in or taken name, a bad name, a bad base,
            override or factory.
    """
    if not isinstance(name, str) or not _NAME_OK.match(name):
        raise ValueError(f"variant name {name!r}: use letters, digits and _ . + - only")
    if name in BUILTIN_VARIANTS:
        raise ValueError(f"variant {name!r} is built in and cannot be replaced; pick another "
                         "name")
    if name in _REGISTRY and not replace:
        raise ValueError(f"variant {name!r} is already registered (replace=True to replace it)")
    if isinstance(config, Mapping):
        config = _from_table(name, config)
    if not isinstance(config, VariantConfig):
        raise ValueError(f"variant {name!r}: config must be a VariantConfig or a mapping, "  # noqa: TRY004
                         f"got {type(config).__name__}")
    if not callable(config.factory):
        raise ValueError(f"variant {name!r}: factory {config.factory!r} is not callable")
    cfg = dataclasses.replace(config, name=name)
    _REGISTRY[name] = cfg
    return cfg


def unregister_variant(name: str) -> None:
    """Remove a variant added by :func:`register_variant` (ValueError for a built-in or an
    unknown name)."""
    if name in BUILTIN_VARIANTS or name not in _REGISTRY:
        raise ValueError(f"variant {name!r} is not a registered user variant")
    del _REGISTRY[name]


def _from_table(name: str, table: Mapping[str, Any]) -> VariantConfig:
    """A variant from a ``{"base", "description", "factory", overrides...}`` mapping; nested
    tables (``{"detector": {"eps": 0.2}}``, as TOML gives them) become dotted paths."""
    table = dict(table)
    base = table.pop("base", None)
    if not isinstance(base, str) or base not in VARIANTS:
        raise ValueError(f"variant {name!r}: 'base' must name a registered variant "
                         f"({', '.join(VARIANTS)}), got {base!r}")
    description = table.pop("description", None)
    factory = table.pop("factory", None)
    overrides = dict(_dotted(table))
    try:
        cfg = configure(base, overrides)
    except ValueError as e:
        raise ValueError(f"variant {name!r}: {e}") from None
    changes: dict[str, Any] = {}
    if description is not None:
        if not isinstance(description, str):
            raise ValueError(f"variant {name!r}: description must be a string")  # noqa: TRY004
        changes["description"] = description
    else:
        changes["description"] = f"{base} with {', '.join(sorted(overrides)) or 'no changes'}"
    if factory is not None:
        changes["factory"] = import_factory(factory, f"variant {name!r}")
    return dataclasses.replace(cfg, **changes)


def _dotted(table: Mapping[str, Any], prefix: str = ""):
    """``(dotted path, value)`` of the leaves of nested mappings; lists become tuples (TOML has
    no tuples, the configs hold them)."""
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from _dotted(value, path + ".")
        else:
            yield path, tuple(value) if isinstance(value, list) else value


class VariantImportError(ValueError):
    """What :func:`import_factory` (and so :func:`variant_from_data`) raises when an import
    path is well formed but does not import here (its module is not installed, or lacks the
    name): the code is missing, not the data wrong."""


def import_factory(spec: str, what: str = "factory") -> Callable[..., TrackingAgent]:
    """The callable named by ``"pkg.module:qualname"`` (an agent class or a function with the
    factory signature of :class:`VariantConfig`). ValueError naming ``what`` and ``spec`` when
    it cannot be imported or is not callable."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"{what}: factory must be 'pkg.module:callable', got {spec!r}")
    module_name, qualname = spec.split(":")
    if not all(s.isidentifier() for seg in (module_name, qualname) for s in seg.split(".")):
        raise ValueError(f"{what}: factory must be 'pkg.module:callable' (dotted names), got "
                         f"{spec!r}")
    try:
        obj: Any = importlib.import_module(module_name)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except Exception as e:  # noqa: BLE001 - a module's import may raise anything: name it
        raise VariantImportError(f"{what}: cannot import factory {spec!r} "
                                 f"({type(e).__name__}: {e})") from None
    if not callable(obj):
        raise ValueError(f"{what}: factory {spec!r} is not callable")
    return obj


def factory_path(factory: Callable[..., Any]) -> str:
    """``"pkg.module:qualname"`` of an importable factory (what :func:`import_factory` reads);
    ValueError for a lambda, a local function or anything else that cannot be imported back."""
    module, qualname = getattr(factory, "__module__", None), getattr(factory, "__qualname__", "")
    if not module or "<" in qualname:
        raise ValueError(f"factory {factory!r} cannot be imported back by name (define it at "
                         "module level)")
    path = f"{module}:{qualname}"
    if import_factory(path) is not factory:
        raise ValueError(f"factory {factory!r} is not what {path!r} imports")
    return path


def load_variants_file(path: str | os.PathLike) -> list[str]:
    """Register every variant of a TOML file and return their names, in file order.

    Each top-level table is one variant: ``base`` (a registered variant, required),
    optionally ``description`` and ``factory = "pkg.module:callable"``, and the parts to change
    as dotted keys (``"detector.eps" = 0.2``) or sub-tables (``[my-variant.detector]`` with
    ``eps = 0.2``; ``[my-variant.consensus.limits]`` for nested configs). A variant may use an
    earlier one of the same file as its base. Nothing is registered unless every variant of
    the file is valid.

    Raises:
        ValueError: naming the file and the variant.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read the variants file: {e}") from None
    if not data or not all(isinstance(v, Mapping) for v in data.values()):
        raise ValueError(f"{path}: every top-level entry must be a [variant] table")
    added: list[str] = []
    try:
        for name, table in data.items():
            register_variant(name, table)
            added.append(name)
    except ValueError as e:
        for name in added:
            unregister_variant(name)
        raise ValueError(f"{path}: {e}") from None
    return added


def with_factory(variant: str | VariantConfig, factory: Callable[..., Any] | None
                 ) -> tuple[str | VariantConfig, str]:
    """``variant`` with its agents built by ``factory`` (when given: any callable with the
    factory signature of :class:`VariantConfig`, e.g. an agent class of the protocol) and the
    name its results carry: the variant's name (a configuration's ``name``, or "custom"), plus
    ``+module.qualname`` of the factory. ValueError for an unknown variant or a factory that
    is not callable."""
    label = (variant.name or "custom") if isinstance(variant, VariantConfig) else variant
    if factory is None:
        return variant, label
    if not callable(factory):
        raise ValueError(f"agent_factory must be callable, got {factory!r}")
    cfg = dataclasses.replace(configure(variant), factory=factory)
    tag = f"{getattr(factory, '__module__', '')}.{getattr(factory, '__qualname__', 'factory')}"
    label = f"{label}+{tag.strip('.')}"
    return dataclasses.replace(cfg, name=label), label


def make_agent(
    variant: str | VariantConfig,
    name: str,
    *,
    beam_angles: np.ndarray,
    range_max: float,
    overrides: Mapping[str, Any] | None = None,
    team: Sequence[str] | None = None,
) -> TrackingAgent:
    """Build the agent of ``variant`` for robot ``name``.

    Args:
        variant: a name from :func:`variant_names` or a :class:`VariantConfig`.
        name: the robot/agent name (e.g. ``"robot_0"``).
        beam_angles: (n_beams,) lidar beam angles in the laser frame, rad.
        range_max: lidar maximum range, m.
        overrides: dotted-path part overrides, e.g. ``{"detector.eps": 0.2}`` or
            ``{"detector": DetectorConfig(eps=0.2)}``; see the module docstring.
        team: the agent names of the robot's team, its own included. Passed to a factory
            that takes a ``team`` keyword or ``**kwargs`` (both built-in agents do; the fusion
            agent then rejects messages from outside the team); a factory without one is
            built as before.

    Raises:
        ValueError: on an unknown variant or a bad override (see :func:`configure`), or bad
            sensor arguments (from the agent).
    """
    cfg = configure(variant, overrides)
    parts = {p: getattr(cfg, p) for p in PARTS if getattr(cfg, p) is not None}
    if team is not None and _takes_team(cfg.factory):
        parts["team"] = tuple(team)
    return cfg.factory(name, beam_angles=beam_angles, range_max=range_max, **parts)


@functools.lru_cache(maxsize=64)
def _takes_team(factory: Callable[..., Any]) -> bool:
    """Whether ``factory`` accepts a ``team`` keyword (or any keyword)."""
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "team" or p.kind is p.VAR_KEYWORD for p in params)


# ---------------------------------------------------------------------- plain data
_DATA_KEYS = ("name", "factory", "description", "parts")


def variant_to_data(cfg: VariantConfig) -> dict[str, Any]:
    """``cfg`` as plain JSON-able data that :func:`variant_from_data` rebuilds (equal):
    ``{"name", "factory": "pkg.module:qualname", "description", "parts": {part: None or
    {"type": "pkg.module:qualname", "fields": {...}}}}``, every part's fields as values (None,
    bool, int, float, str; tuples as lists; nested dataclasses as ``{"type", "fields"}``).

    Raises:
        ValueError: naming the field (``factory``, ``detector.static_map``, ...) that cannot
            be written so: a factory or dataclass that cannot be imported back by name, or a
            value of another type (an array, a map: a detector's ``static_map`` must be None,
            the rollout records the map apart).
    """
    if not isinstance(cfg, VariantConfig):
        raise ValueError(f"variant_to_data: expected a VariantConfig, got "  # noqa: TRY004
                         f"{type(cfg).__name__}")
    try:
        factory = factory_path(cfg.factory)
    except ValueError as e:
        raise ValueError(f"variant {cfg.name!r}: factory: {e}") from None
    parts: dict[str, Any] = {}
    for part in PARTS:
        value = getattr(cfg, part)
        if value is not None and not _is_instance(value):
            raise ValueError(f"variant {cfg.name!r}: {part}: a config dataclass or None, got "
                             f"{type(value).__name__}")
        parts[part] = None if value is None else _value_to_data(value, part, cfg.name)
    return {"name": cfg.name, "factory": factory, "description": cfg.description,
            "parts": parts}


def _is_instance(value: Any) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def _value_to_data(value: Any, path: str, variant: str) -> Any:
    """One field's value as plain data (see :func:`variant_to_data`)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":
        return value.item()
    if isinstance(value, (tuple, list)):
        return [_value_to_data(v, f"{path}[{i}]", variant) for i, v in enumerate(value)]
    if _is_instance(value) and path != "detector.static_map":
        cls = type(value)
        type_path = f"{cls.__module__}:{cls.__qualname__}"
        try:
            ok = "<" not in cls.__qualname__ and import_factory(type_path) is cls
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"variant {variant!r}: {path}: {cls.__name__} cannot be imported "
                             f"back by name as {type_path!r} (define it at module level)")
        return {"type": type_path,
                "fields": {f.name: _value_to_data(getattr(value, f.name), f"{path}.{f.name}",
                                                  variant)
                           for f in dataclasses.fields(value) if f.init}}
    hint = (" (the map is not stored: give the configuration without it; the rollout records "
            "whether it was the scenario's)" if path == "detector.static_map" else "")
    raise ValueError(f"variant {variant!r}: {path}: a {type(value).__name__} cannot be stored "
                     f"as plain data{hint}")


def variant_from_data(data: Mapping[str, Any]) -> VariantConfig:
    """The :class:`VariantConfig` that :func:`variant_to_data` wrote as ``data``.

    Every import path is checked before use: the factory must import to a callable taking the
    factory's arguments (``name, *, beam_angles, range_max`` and the parts set), a part or
    nested config's ``type`` to a dataclass, whose fields the data may name (a field it leaves
    out keeps its default) and whose own validation then runs; lists become tuples.

    Raises:
        ValueError: naming the field at fault (``factory``, ``parts.detector.eps``, ...): a
            missing or unknown key, a value of the wrong JSON type, a path that does not
            import (:class:`VariantImportError`, a ValueError: the code is not installed here)
            or names no dataclass, a value the dataclass refuses.
    """
    if not isinstance(data, Mapping):
        raise ValueError(  # noqa: TRY004
            f"variant data must be a mapping, got {type(data).__name__}")
    unknown = [k for k in data if k not in _DATA_KEYS]
    if unknown or any(k not in data for k in _DATA_KEYS):
        raise ValueError(f"variant data: keys must be {', '.join(_DATA_KEYS)}, got "
                         f"{', '.join(map(repr, data))}")
    for key in ("name", "factory", "description"):
        if not isinstance(data[key], str):
            raise ValueError(f"variant data: {key}: a string, got {data[key]!r}")  # noqa: TRY004
    parts = data["parts"]
    if not isinstance(parts, Mapping) or set(parts) != set(PARTS):
        raise ValueError(f"variant data: parts: a mapping of exactly {', '.join(PARTS)}, got "
                         f"{parts!r}"[:300])
    built = {p: None if parts[p] is None else _config_from_data(parts[p], f"parts.{p}")
             for p in PARTS}
    factory = import_factory(data["factory"], "variant data: factory")
    used = {p: None for p, v in built.items() if v is not None}
    try:
        inspect.signature(factory).bind("agent", beam_angles=None, range_max=None, **used)
    except (TypeError, ValueError):
        raise ValueError(f"variant data: factory: {data['factory']!r} does not take the "
                         f"factory's arguments (name, *, beam_angles, range_max, "
                         f"{', '.join(used) or 'no parts'})") from None
    return VariantConfig(factory=factory, description=data["description"], name=data["name"],
                         **built)


def _config_from_data(data: Any, path: str) -> Any:
    """The dataclass written as ``{"type", "fields"}`` (see :func:`variant_from_data`)."""
    if not (isinstance(data, Mapping) and set(data) == {"type", "fields"}
            and isinstance(data["type"], str) and isinstance(data["fields"], Mapping)):
        raise ValueError(f"variant data: {path}: a config must be {{'type': "
                         f"'pkg.module:qualname', 'fields': {{...}}}}, got {data!r}"[:300])
    spec = data["type"]
    cls = import_factory(spec, f"variant data: {path}.type")
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ValueError(f"variant data: {path}.type: {spec!r} is not a dataclass")
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for name, value in data["fields"].items():
        if name not in known:
            raise ValueError(f"variant data: {path}.{name}: {cls.__name__} has no field "
                             f"{name!r}")
        kwargs[name] = _value_from_data(value, f"{path}.{name}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, ArithmeticError) as e:  # the dataclass's own validation
        raise ValueError(f"variant data: {path}: {cls.__name__}: {e}") from None


def _value_from_data(value: Any, path: str) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, list):
        return tuple(_value_from_data(v, f"{path}[{i}]") for i, v in enumerate(value))
    if isinstance(value, Mapping):
        return _config_from_data(value, path)
    raise ValueError(f"variant data: {path}: unsupported value {value!r}")
