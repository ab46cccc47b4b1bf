"""What a simulated world is: the :class:`Scenario` (its parts from :mod:`dkcf_env.world.specs`,
re-exported here), its TOML / dict forms and the presets.

Frames and units: the arena is centred on the world origin, x east, y north, z up; metres,
radians, seconds of simulated time, yaw in (-pi, pi]. Every dataclass validates itself on
construction and raises ValueError naming the offending field; :class:`Scenario` also checks the
parts against each other (everything inside the arena, no overlaps).

Build scenarios from a preset (:func:`get_scenario`), a TOML file (:meth:`Scenario.from_toml`;
:meth:`Scenario.to_toml` writes one, see docs/scenario_format.md), a plain mapping
(:meth:`Scenario.from_dict`) or by overriding dotted paths of another scenario
(:meth:`Scenario.with_overrides`, used by the Monte Carlo sweep).
"""

# Every invalid scenario value, a wrong type included, raises ValueError naming the field (the
# scenario contract), so ruff's "prefer TypeError" does not apply here.
# ruff: noqa: TRY004

from __future__ import annotations

import dataclasses
import math
import sys
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dkcf_env.world.localization import FixRegion, LocalizationSpec
from dkcf_env.world.network import NetworkSpec
from dkcf_env.world.scenario_toml import scenario_to_toml
from dkcf_env.world.specs import (
    MAX_ARENA_SIZE,
    MAX_BEAMS,
    MAX_LIDAR_RANGE,
    ROBOT_BODY_RADIUS,
    Arena,
    BoxObstacle,
    CylinderObstacle,
    LidarSpec,
    ObjectPath,
    PhysicsSpec,
    RobotSpec,
    check_number,
    point_segment_distance,
    set_field,
)
from trackers.numerics.checks import is_real

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

#: Longest episode (s of simulated time): a year, far beyond any experiment, and a bound
#: that keeps ``max_cycles`` an exact integer.
MAX_SECONDS = 365 * 24 * 3600.0

__all__ = [
    "MAX_ARENA_SIZE",
    "MAX_BEAMS",
    "MAX_LIDAR_RANGE",
    "MAX_SECONDS",
    "PRESETS",
    "ROBOT_BODY_RADIUS",
    "Arena",
    "BoxObstacle",
    "CylinderObstacle",
    "FixRegion",
    "LidarSpec",
    "LocalizationSpec",
    "NetworkSpec",
    "ObjectPath",
    "PhysicsSpec",
    "RobotSpec",
    "Scenario",
    "get_scenario",
]

@dataclass(frozen=True)
class Scenario:
    """A whole world: arena, robots, objects, physics, network and episode length.

    Attributes:
        name: label. Default "custom".
        arena: default :class:`Arena()` (empty 10 m x 10 m).
        robots: at least one robot, unique names. Default one :class:`RobotSpec()`.
        objects: moving cylinders. Default none.
        physics: default :class:`PhysicsSpec()`.
        network: default :class:`NetworkSpec()`.
        seconds: episode length in simulated s, in [one control period, MAX_SECONDS];
            ``max_cycles`` control periods. Default 120.

    Cross-checks (ValueError naming the field): robots start inside the arena clear of walls,
    obstacles, each other and every object's path; object paths stay inside the arena and
    clear of static obstacles.
    """

    name: str = "custom"
    arena: Arena = field(default_factory=Arena)
    robots: tuple[RobotSpec, ...] = field(default_factory=lambda: (RobotSpec(),))
    objects: tuple[ObjectPath, ...] = ()
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    network: NetworkSpec = field(default_factory=NetworkSpec)
    seconds: float = 120.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a string, got {self.name!r}")
        for fname, kind in (("arena", Arena), ("physics", PhysicsSpec), ("network", NetworkSpec)):
            if not isinstance(getattr(self, fname), kind):
                raise ValueError(f"Scenario.{fname} must be a {kind.__name__}, "
                                 f"got {getattr(self, fname)!r}")
        for fname, kind in (("robots", RobotSpec), ("objects", ObjectPath)):
            items = getattr(self, fname)
            if not isinstance(items, (tuple, list)) or not all(isinstance(o, kind) for o in items):
                raise ValueError(f"Scenario.{fname} must be a tuple of {kind.__name__}, "
                                 f"got {items!r}")
            set_field(self, fname, tuple(items))
        if not self.robots:
            raise ValueError("Scenario.robots must hold at least one robot")
        secs = check_number("Scenario.seconds", self.seconds, lo=0.0, lo_open=True,
                            hi=MAX_SECONDS)
        if secs < self.physics.control_period:
            raise ValueError(f"Scenario.seconds must be >= one control period "
                             f"({self.physics.control_period}), got {self.seconds!r}")
        set_field(self, "seconds", secs)
        self._check_layout()

    def _check_layout(self) -> None:
        arena = self.arena
        names = [r.name for r in self.robots]
        for i, r in enumerate(self.robots):
            if names.index(r.name) != i:
                raise ValueError(f"robots[{i}].name {r.name!r} is already used by "
                                 f"robots[{names.index(r.name)}]")
            p = r.start[:2]
            if not arena.inside(p, r.radius):
                raise ValueError(f"robots[{i}].start {r.start} is outside the arena (robot "
                                 f"radius {r.radius:.3f} m, half size {arena.half_extent})")
            if arena.obstacle_clearance(p) <= r.radius:
                raise ValueError(f"robots[{i}].start {r.start} overlaps a static obstacle")
            for j in range(i):
                q = self.robots[j]
                if math.dist(p, q.start[:2]) <= r.radius + q.radius:
                    raise ValueError(f"robots[{i}].start {r.start} overlaps robots[{j}].start "
                                     f"{q.start}")
        for k, o in enumerate(self.objects):
            for end in ("start", "end"):
                if not arena.inside(getattr(o, end), o.radius):
                    raise ValueError(f"objects[{k}].{end} {getattr(o, end)}: the path leaves the "
                                     f"arena (radius {o.radius} m, half size {arena.half_extent})")
            for kind, obs in (("boxes", arena.boxes), ("cylinders", arena.cylinders)):
                for m, ob in enumerate(obs):
                    if ob.segment_distance(o.start, o.end) <= o.radius:
                        raise ValueError(f"objects[{k}] path {o.start}->{o.end} runs through "
                                         f"arena.{kind}[{m}]")
            for i, r in enumerate(self.robots):
                if point_segment_distance(r.start[:2], o.start, o.end) <= o.radius + r.radius:
                    raise ValueError(f"robots[{i}].start {r.start} overlaps the path of "
                                     f"objects[{k}]")

    # ------------------------------------------------------------------ derived
    @property
    def max_cycles(self) -> int:
        """Control periods per episode: round(seconds / control_period)."""
        return max(1, round(self.seconds / self.physics.control_period))

    @property
    def agents(self) -> tuple[str, ...]:
        """Agent names in robot order."""
        return tuple(r.name for r in self.robots)

    # ------------------------------------------------------------------ construction
    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict of the scenario (tuples stay tuples); ``from_dict`` inverts it."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Build a scenario from nested mappings (the TOML layout, see :meth:`from_toml`).

        Missing keys take their defaults; an unknown key, a wrong type or an invalid value
        raises ValueError naming the dotted path of the field.
        """
        return _build(cls, data, "scenario")

    def to_toml(self) -> str:
        """The scenario as a complete TOML document that :meth:`from_toml` reads back equal.

        Every field is written (a comment above each gives its meaning and unit, from the
        dataclass docstrings), floats exactly (``repr``; ``inf`` / ``-inf`` are TOML floats),
        tuples as arrays, each robot's localization as a full table of fields.
        """
        return scenario_to_toml(self)

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read a scenario from a TOML file.

        Layout: top-level keys are :class:`Scenario` fields; ``[arena]``, ``[[arena.boxes]]``,
        ``[[arena.cylinders]]``, ``[[robots]]`` (with ``[robots.lidar]`` and
        ``[robots.localization]``), ``[[objects]]``, ``[physics]``, ``[network]`` tables are the
        nested dataclasses. ``localization`` may be the string ``"accurate"`` or ``"drifting"``,
        or a table with ``preset = "drifting"`` plus fields to change. Two extra top-level keys:
        ``base = "<preset>"`` starts from that preset (tables merge into it, arrays replace),
        and an ``[overrides]`` table of dotted paths is applied last (:meth:`with_overrides`).
        """
        path = Path(path)
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from None
        base_name = data.pop("base", None)
        overrides = data.pop("overrides", {})
        if not isinstance(overrides, Mapping):
            raise ValueError(f"{path}: overrides must be a table of dotted paths")
        if base_name is not None:
            if base_name not in PRESETS:
                raise ValueError(f"{path}: unknown base preset {base_name!r}; "
                                 f"choose from {sorted(PRESETS)}")
            data = _merge(get_scenario(base_name).to_dict(), data)
        scenario = cls.from_dict(data)
        return scenario.with_overrides(overrides) if overrides else scenario

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A new scenario with the dotted paths in ``overrides`` replaced, all at once.

        Paths name fields and tuple indices, e.g. ``"network.latency_mean"``,
        ``"robots.0.lidar.noise_std"``, ``"objects.2.speed"``, ``"seconds"``; a value may
        also be a whole dataclass (``"robots.0.localization": LocalizationSpec.drifting()``)
        or its mapping. An unknown path raises ValueError naming it; the combined result is
        validated like any scenario.
        """
        data = self.to_dict()
        for dotted, value in overrides.items():
            if not isinstance(dotted, str) or not dotted:
                raise ValueError(f"override path must be a non-empty string, got {dotted!r}")
            parts = dotted.split(".")
            node: Any = data
            for depth, part in enumerate(parts):
                where = ".".join(parts[: depth + 1])
                last = depth == len(parts) - 1
                if isinstance(node, Mapping):
                    if part not in node:
                        raise ValueError(f"unknown override path {dotted!r} (no field {where!r})")
                    if last:
                        node[part] = value
                    else:
                        node[part] = _mutable(node[part])
                        node = node[part]
                elif isinstance(node, list):
                    if not part.isdigit() or int(part) >= len(node):
                        raise ValueError(f"unknown override path {dotted!r} (no index {where!r}, "
                                         f"length {len(node)})")
                    if last:
                        node[int(part)] = value
                    else:
                        node[int(part)] = _mutable(node[int(part)])
                        node = node[int(part)]
                else:
                    raise ValueError(f"unknown override path {dotted!r} ({where!r} is not a "
                                     f"table or list)")
        return Scenario.from_dict(data)


# ---------------------------------------------------------------------------- dict <-> dataclass
_LOCALIZATION_PRESETS = {
    "accurate": LocalizationSpec.accurate,
    "drifting": LocalizationSpec.drifting,
}


def _mutable(node: Any) -> Any:
    """A copy of one level that with_overrides can assign into."""
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        return {f.name: getattr(node, f.name) for f in dataclasses.fields(node)}
    if isinstance(node, Mapping):
        return dict(node)
    if isinstance(node, (tuple, list)):
        return list(node)
    return node


def _merge(base: dict[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: mappings merge key by key, everything else (arrays too) replaces."""
    out = dict(base)
    for k, v in new.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def _build(cls: type, data: Any, path: str) -> Any:
    """Instantiate dataclass ``cls`` from a mapping, naming ``path`` in every error."""
    if isinstance(data, cls):
        return data
    if cls is LocalizationSpec:
        if isinstance(data, str):
            if data not in _LOCALIZATION_PRESETS:
                raise ValueError(f"{path}: unknown localization preset {data!r}; choose from "
                                 f"{sorted(_LOCALIZATION_PRESETS)}")
            return _LOCALIZATION_PRESETS[data]()
        if isinstance(data, Mapping) and "preset" in data:
            data = dict(data)
            base = _build(cls, data.pop("preset"), f"{path}.preset")
            data = _merge(dataclasses.asdict(base), data)
    if not isinstance(data, Mapping):
        raise ValueError(f"{path} must be a table of {cls.__name__} fields, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key in data:
        if key not in names:
            raise ValueError(f"unknown key {path}.{key} (fields of {cls.__name__}: "
                             f"{', '.join(names)})")
    kwargs = {k: _convert(hints[k], v, f"{path}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def _convert(hint: Any, value: Any, path: str) -> Any:
    """Coerce a plain value to the annotated field type (recursing into dataclasses)."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _build(hint, value, path)
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
            raise ValueError(f"{path} must be an array, got {value!r}")
        items = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(items))
        if len(items) != len(args):
            raise ValueError(f"{path} must have {len(args)} entries, got {value!r}")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, items)))
    if hint is float:
        if not is_real(value):
            raise ValueError(f"{path} must be a number, got {value!r}")
        try:
            return float(value)  # the field's own check bounds it (NaN, inf, range)
        except OverflowError:  # an int beyond float range
            raise ValueError(f"{path} must be finite, got {value!r}") from None
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path} must be an integer, got {value!r}")
        return value
    if hint is str and not isinstance(value, str):
        raise ValueError(f"{path} must be a string, got {value!r}")
    return value


# ---------------------------------------------------------------------------- presets
def _paper() -> Scenario:
    """The paper's setting: walled 10 m x 10 m arena, 3 static obstacles, 2 robots (robot_0
    drifting, robot_1 accurate), 4 cylinders shuttling on straight paths, two of them passing
    within 0.3 m of an obstacle and two crossing each other's path."""
    arena = Arena(
        size=(10.0, 10.0),
        boxes=(
            BoxObstacle(center=(-2.0, 2.0), half_size=(0.6, 0.4)),
            BoxObstacle(center=(2.4, -2.0), half_size=(0.4, 0.8), yaw=0.3),
        ),
        cylinders=(CylinderObstacle(center=(3.2, 3.4), radius=0.35),),
    )
    robots = (
        RobotSpec(name="robot_0", start=(-3.5, -0.5, 0.0),
                  localization=LocalizationSpec.drifting()),
        RobotSpec(name="robot_1", start=(3.8, 0.5, math.pi),
                  localization=LocalizationSpec.accurate()),
    )
    objects = (
        # along the north side of box 0, 0.25 m gap
        ObjectPath(start=(-4.2, 2.85), end=(0.8, 2.85), speed=0.4, phase=0.0, phase_jitter=0.1),
        # north-south past box 1's west face
        ObjectPath(start=(1.3, -4.2), end=(1.3, 1.6), speed=0.35, phase=0.25, phase_jitter=0.1),
        # diagonal through the south-west quadrant, crossing object 1's path
        ObjectPath(start=(-4.0, -4.0), end=(2.0, -0.6), speed=0.45, phase=0.5, phase_jitter=0.1),
        # diagonal in the north-east past the pillar
        ObjectPath(start=(0.8, 4.2), end=(4.2, 1.9), speed=0.3, phase=0.75, phase_jitter=0.1),
    )
    return Scenario(name="paper", arena=arena, robots=robots, objects=objects, seconds=120.0)


def _empty() -> Scenario:
    """The paper's robots and objects in the same arena without static obstacles."""
    p = _paper()
    return dataclasses.replace(p, name="empty", arena=Arena(size=p.arena.size))


def _team4() -> Scenario:
    """A team of four in a larger, more occluded arena: 16 m x 12 m, six obstacles, two
    drifting and two accurate robots (robot_3 with a 180-beam, 270-degree, 6 m lidar), seven
    cylinders on crossing paths."""
    arena = Arena(
        size=(16.0, 12.0),
        boxes=(
            BoxObstacle(center=(-4.0, 2.5), half_size=(0.8, 0.4)),
            BoxObstacle(center=(3.5, -2.5), half_size=(0.4, 1.0), yaw=0.3),
            BoxObstacle(center=(0.0, 0.2), half_size=(1.0, 0.35), yaw=-0.2),
            BoxObstacle(center=(5.5, 3.0), half_size=(0.5, 0.5)),
        ),
        cylinders=(CylinderObstacle(center=(-5.5, -3.0), radius=0.4),
                   CylinderObstacle(center=(2.0, 3.8), radius=0.35)),
    )
    short = LidarSpec(n_beams=180, fov=1.5 * math.pi, range_max=6.0)
    robots = (
        RobotSpec(name="robot_0", start=(-6.5, 0.0, 0.0),
                  localization=LocalizationSpec.drifting()),
        RobotSpec(name="robot_1", start=(6.5, 0.0, math.pi),
                  localization=LocalizationSpec.accurate()),
        RobotSpec(name="robot_2", start=(0.0, -4.8, 0.5 * math.pi),
                  localization=LocalizationSpec.drifting()),
        RobotSpec(name="robot_3", start=(0.0, 4.8, -0.5 * math.pi), lidar=short,
                  localization=LocalizationSpec.accurate()),
    )
    objects = (
        ObjectPath(start=(-7.0, 4.0), end=(-1.0, 4.0), speed=0.4, phase=0.0, phase_jitter=0.1),
        ObjectPath(start=(-2.0, -5.0), end=(-2.0, 1.5), speed=0.35, phase=0.2, phase_jitter=0.1),
        ObjectPath(start=(0.8, -5.2), end=(6.8, -4.6), speed=0.45, phase=0.4, phase_jitter=0.1),
        ObjectPath(start=(1.0, 1.8), end=(7.0, 1.8), speed=0.3, phase=0.6, phase_jitter=0.1),
        ObjectPath(start=(-7.2, -4.6), end=(-3.0, -4.6), speed=0.4, phase=0.8, phase_jitter=0.1),
        ObjectPath(start=(-3.5, 1.35), end=(3.0, 1.35), speed=0.5, phase=0.1, phase_jitter=0.1),
        ObjectPath(start=(4.5, 5.0), end=(7.2, 5.0), speed=0.25, phase=0.5, phase_jitter=0.1),
    )
    return Scenario(name="team4", arena=arena, robots=robots, objects=objects, seconds=120.0)


def _team8() -> Scenario:
    """A team of eight: team4's arena grown to 20 m x 16 m with four more robots (drifting and
    accurate alternating, the odd ones with the short 270-degree lidar) and three more
    cylinders."""
    base = _team4()
    hx, hy = 10.0, 8.0
    arena = dataclasses.replace(base.arena, size=(2 * hx, 2 * hy))
    short = base.robots[3].lidar
    extra = (
        RobotSpec(name="robot_4", start=(-9.0, 6.5, 0.0),
                  localization=LocalizationSpec.drifting()),
        RobotSpec(name="robot_5", start=(9.0, 6.5, math.pi), lidar=short,
                  localization=LocalizationSpec.accurate()),
        RobotSpec(name="robot_6", start=(-9.0, -6.5, 0.0),
                  localization=LocalizationSpec.drifting()),
        RobotSpec(name="robot_7", start=(9.0, -6.5, math.pi), lidar=short,
                  localization=LocalizationSpec.accurate()),
    )
    objects = base.objects + (
        ObjectPath(start=(-9.0, 7.2), end=(-2.0, 7.2), speed=0.4, phase=0.3, phase_jitter=0.1),
        ObjectPath(start=(2.0, -7.2), end=(9.0, -7.2), speed=0.4, phase=0.7, phase_jitter=0.1),
        ObjectPath(start=(8.5, -5.0), end=(8.5, 4.0), speed=0.35, phase=0.9, phase_jitter=0.1),
    )
    return Scenario(name="team8", arena=arena, robots=base.robots + extra, objects=objects,
                    seconds=120.0)


#: Preset name -> factory.
PRESETS: dict[str, typing.Callable[[], Scenario]] = {"paper": _paper, "empty": _empty,
                                                     "team4": _team4, "team8": _team8}


def get_scenario(name: str | Scenario = "paper") -> Scenario:
    """The preset ``name`` ("paper" or "empty"); a Scenario passes through unchanged."""
    if isinstance(name, Scenario):
        return name
    if name not in PRESETS:
        raise ValueError(f"unknown scenario {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]()
