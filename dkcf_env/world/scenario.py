"""What a simulated world is made of: frozen configuration dataclasses and presets.

Frames and units: the arena is centred on the world origin, x east, y north, z up; metres,
radians, seconds of simulated time, yaw in (-pi, pi]. Every dataclass validates itself on
construction and raises ValueError naming the offending field; :class:`Scenario` also checks the
parts against each other (everything inside the arena, no overlaps).

Build scenarios from a preset (:func:`get_scenario`), a TOML file (:meth:`Scenario.from_toml`),
a plain mapping (:meth:`Scenario.from_dict`) or by overriding dotted paths of another scenario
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
from trackers.numerics.angles import wrap_exact
from trackers.numerics.checks import is_real

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

__all__ = [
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

#: Radius (m) of the robot's chassis in assets/robot.xml; the footprint also includes the wheels.
ROBOT_BODY_RADIUS = 0.14


# ---------------------------------------------------------------------------- validation helpers
def _num(name: str, value: object, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, allow_inf: bool = False) -> float:
    """Check a real number (finite unless allow_inf) inside [lo, hi] (lo open if lo_open)."""
    if not is_real(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {value!r}")
    return v


def _vec(name: str, value: object, n: int) -> tuple[float, ...]:
    """Check a length-n sequence of finite numbers; return it as a float tuple."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ValueError(f"{name} must have {n} entries, got {value!r}")
    return tuple(_num(f"{name}[{i}]", v) for i, v in enumerate(value))


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


# ---------------------------------------------------------------------------- geometry helpers
def _point_segment_dist(p: tuple[float, float], a: tuple[float, float],
                        b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    ll = dx * dx + dy * dy
    u = 0.0 if ll == 0.0 else min(1.0, max(0.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / ll))
    return math.hypot(p[0] - ax - u * dx, p[1] - ay - u * dy)


def _segments_intersect(a, b, c, d) -> bool:
    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    d1, d2 = cross(c, d, a), cross(c, d, b)
    d3, d4 = cross(a, b, c), cross(a, b, d)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


# ---------------------------------------------------------------------------- the dataclasses
@dataclass(frozen=True)
class BoxObstacle:
    """A static box standing on the floor.

    Attributes:
        center: (x, y) of its centre in m.
        half_size: (half length along its own x, half width along its own y) in m, each > 0.
        yaw: rotation about z in rad. Default 0.
        height: in m (> 0). Default 0.5.
    """

    center: tuple[float, float]
    half_size: tuple[float, float]
    yaw: float = 0.0
    height: float = 0.5

    def __post_init__(self) -> None:
        _set(self, "center", _vec("BoxObstacle.center", self.center, 2))
        hs = _vec("BoxObstacle.half_size", self.half_size, 2)
        for i, v in enumerate(hs):
            _num(f"BoxObstacle.half_size[{i}]", v, lo=0.0, lo_open=True)
        _set(self, "half_size", hs)
        _set(self, "yaw", wrap_exact(_num("BoxObstacle.yaw", self.yaw)))
        _set(self, "height", _num("BoxObstacle.height", self.height, lo=0.0, lo_open=True))

    def corners(self) -> tuple[tuple[float, float], ...]:
        """The four footprint corners (x, y) in m, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half_size
        return tuple(
            (self.center[0] + c * u - s * v, self.center[1] + s * u + c * v)
            for u, v in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
        )

    def distance(self, p: tuple[float, float]) -> float:
        """Distance in m from the point p to the footprint (0 inside)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = p[0] - self.center[0], p[1] - self.center[1]
        u, v = c * dx + s * dy, -s * dx + c * dy
        ex = max(abs(u) - self.half_size[0], 0.0)
        ey = max(abs(v) - self.half_size[1], 0.0)
        return math.hypot(ex, ey)

    def segment_distance(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Distance in m from the segment a-b to the footprint (0 when they touch or cross)."""
        cs = self.corners()
        edges = [(cs[i], cs[(i + 1) % 4]) for i in range(4)]
        if self.distance(a) == 0.0 or any(_segments_intersect(a, b, e0, e1) for e0, e1 in edges):
            return 0.0
        return min(self.distance(a), self.distance(b),
                   *(_point_segment_dist(cn, a, b) for cn in cs))


@dataclass(frozen=True)
class CylinderObstacle:
    """A static upright cylinder (a pillar).

    Attributes:
        center: (x, y) in m.
        radius: in m (> 0).
        height: in m (> 0). Default 0.5.
    """

    center: tuple[float, float]
    radius: float
    height: float = 0.5

    def __post_init__(self) -> None:
        _set(self, "center", _vec("CylinderObstacle.center", self.center, 2))
        _set(self, "radius", _num("CylinderObstacle.radius", self.radius, lo=0.0, lo_open=True))
        _set(self, "height", _num("CylinderObstacle.height", self.height, lo=0.0, lo_open=True))

    def distance(self, p: tuple[float, float]) -> float:
        """Distance in m from the point p to the footprint (0 inside)."""
        return max(math.hypot(p[0] - self.center[0], p[1] - self.center[1]) - self.radius, 0.0)

    def segment_distance(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Distance in m from the segment a-b to the footprint (0 when they touch or cross)."""
        return max(_point_segment_dist(self.center, a, b) - self.radius, 0.0)


@dataclass(frozen=True)
class Arena:
    """The bounded floor: walls around a rectangle centred on the origin, plus static obstacles.

    Attributes:
        size: interior (width along x, depth along y) in m, each > 0. Default 10 m x 10 m.
        wall_thickness: in m (> 0). Default 0.1.
        wall_height: in m (> 0). Default 0.5.
        boxes: static boxes. Default none.
        cylinders: static pillars. Default none.
    """

    size: tuple[float, float] = (10.0, 10.0)
    wall_thickness: float = 0.1
    wall_height: float = 0.5
    boxes: tuple[BoxObstacle, ...] = ()
    cylinders: tuple[CylinderObstacle, ...] = ()

    def __post_init__(self) -> None:
        size = _vec("Arena.size", self.size, 2)
        for i, v in enumerate(size):
            _num(f"Arena.size[{i}]", v, lo=0.0, lo_open=True)
        _set(self, "size", size)
        _set(self, "wall_thickness",
             _num("Arena.wall_thickness", self.wall_thickness, lo=0.0, lo_open=True))
        _set(self, "wall_height", _num("Arena.wall_height", self.wall_height, lo=0.0, lo_open=True))
        for name, kind in (("boxes", BoxObstacle), ("cylinders", CylinderObstacle)):
            items = getattr(self, name)
            if not isinstance(items, (tuple, list)) or not all(isinstance(o, kind) for o in items):
                raise ValueError(f"Arena.{name} must be a tuple of {kind.__name__}, got {items!r}")
            _set(self, name, tuple(items))
        for i, b in enumerate(self.boxes):
            for cx, cy in b.corners():
                if not self.inside((cx, cy), 0.0):
                    raise ValueError(f"Arena.boxes[{i}] sticks out of the arena (corner "
                                     f"({cx:.3f}, {cy:.3f}), half size {self.half_extent})")
        for i, c in enumerate(self.cylinders):
            if not self.inside(c.center, c.radius):
                raise ValueError(f"Arena.cylinders[{i}] sticks out of the arena (center "
                                 f"{c.center}, radius {c.radius})")

    @property
    def half_extent(self) -> tuple[float, float]:
        """Half the interior size (m): the interior is [-hx, hx] x [-hy, hy]."""
        return (0.5 * self.size[0], 0.5 * self.size[1])

    def inside(self, p: tuple[float, float], margin: float) -> bool:
        """True when the disc of radius ``margin`` (m) at p lies in the interior."""
        hx, hy = self.half_extent
        return abs(p[0]) <= hx - margin and abs(p[1]) <= hy - margin

    def obstacle_clearance(self, p: tuple[float, float]) -> float:
        """Distance in m from p to the nearest static obstacle (inf if there are none)."""
        return min((o.distance(p) for o in (*self.boxes, *self.cylinders)), default=math.inf)

    def free(self, p: tuple[float, float], margin: float) -> bool:
        """True when a disc of radius ``margin`` at p touches neither a wall nor an obstacle."""
        return self.inside(p, margin) and self.obstacle_clearance(p) > margin


@dataclass(frozen=True)
class LidarSpec:
    """A planar (2D) scanning lidar; one scan per control period.

    Beam ``i`` points at ``-fov/2 + (i + 0.5) * fov / n_beams`` rad in the robot frame, or at
    ``-pi + i * 2 pi / n_beams`` when the scan is a full circle (fov == 2 pi).

    Attributes:
        n_beams: number of beams (>= 1). Default 360.
        fov: field of view in rad, (0, 2 pi]. Default 2 pi.
        range_min: m, >= 0; shorter true ranges read range_min. Default 0.12.
        range_max: m, > range_min; no return (nothing within range_max, or a dropout) reads
            exactly range_max. Default 8.0.
        noise_std: std in m of the additive Gaussian range noise on every return. Default 0.01.
        dropout: probability in [0, 1) that a beam gives no return. Default 0.01.
    """

    n_beams: int = 360
    fov: float = 2.0 * math.pi
    range_min: float = 0.12
    range_max: float = 8.0
    noise_std: float = 0.01
    dropout: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.n_beams, int) or isinstance(self.n_beams, bool) or self.n_beams < 1:
            raise ValueError(f"LidarSpec.n_beams must be an int >= 1, got {self.n_beams!r}")
        _set(self, "fov", _num("LidarSpec.fov", self.fov, lo=0.0, lo_open=True,
                               hi=2.0 * math.pi + 1e-12))
        _set(self, "range_min", _num("LidarSpec.range_min", self.range_min, lo=0.0))
        rmax = _num("LidarSpec.range_max", self.range_max, lo=0.0, lo_open=True)
        if rmax <= self.range_min:
            raise ValueError(f"LidarSpec.range_max must be > range_min ({self.range_min}), "
                             f"got {self.range_max!r}")
        _set(self, "range_max", rmax)
        _set(self, "noise_std", _num("LidarSpec.noise_std", self.noise_std, lo=0.0))
        d = _num("LidarSpec.dropout", self.dropout, lo=0.0)
        if d >= 1.0:
            raise ValueError(f"LidarSpec.dropout must be < 1, got {self.dropout!r}")
        _set(self, "dropout", d)


@dataclass(frozen=True)
class RobotSpec:
    """One differential-drive robot (geometry of assets/robot.xml, resized by the wheel fields).

    Attributes:
        name: agent name, unique in the scenario. Default "robot_0".
        start: true start pose (x m, y m, yaw rad); the robot's map frame equals the world
            frame at t = 0. Default (0, 0, 0).
        wheel_radius: m, in (0, 0.09] (the wheel stays below the lidar plane). Default 0.05.
        wheel_base: distance between the wheel centres in m, in [0.1, 1]. Default 0.32.
        v_max: forward speed limit |v| in m/s (> 0). Default 0.5.
        omega_max: turn rate limit |omega| in rad/s (> 0). Default 1.5.
        lidar: the lidar. Default :class:`LidarSpec()`.
        localization: localization quality. Default :meth:`LocalizationSpec.accurate`.
    """

    name: str = "robot_0"
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wheel_radius: float = 0.05
    wheel_base: float = 0.32
    v_max: float = 0.5
    omega_max: float = 1.5
    lidar: LidarSpec = field(default_factory=LidarSpec)
    localization: LocalizationSpec = field(default_factory=LocalizationSpec.accurate)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"RobotSpec.name must be an identifier string, got {self.name!r}")
        x, y, yaw = _vec("RobotSpec.start", self.start, 3)
        _set(self, "start", (x, y, wrap_exact(yaw)))
        _set(self, "wheel_radius",
             _num("RobotSpec.wheel_radius", self.wheel_radius, lo=0.0, lo_open=True, hi=0.09))
        _set(self, "wheel_base", _num("RobotSpec.wheel_base", self.wheel_base, lo=0.1, hi=1.0))
        _set(self, "v_max", _num("RobotSpec.v_max", self.v_max, lo=0.0, lo_open=True))
        _set(self, "omega_max", _num("RobotSpec.omega_max", self.omega_max, lo=0.0, lo_open=True))
        if not isinstance(self.lidar, LidarSpec):
            raise ValueError(f"RobotSpec.lidar must be a LidarSpec, got {self.lidar!r}")
        if not isinstance(self.localization, LocalizationSpec):
            raise ValueError(f"RobotSpec.localization must be a LocalizationSpec, "
                             f"got {self.localization!r}")

    @property
    def radius(self) -> float:
        """Radius in m of the disc around the robot origin that holds chassis and wheels (the
        wheels collide as spheres of ``wheel_radius`` centred on the axle)."""
        return max(ROBOT_BODY_RADIUS, 0.5 * self.wheel_base + self.wheel_radius)


@dataclass(frozen=True)
class ObjectPath:
    """A moving cylinder that shuttles along a straight segment, reversing at both ends.

    Its arc length from ``start`` is a triangle wave of time (see :mod:`dkcf_env.world.objects`):
    with ``L = |end - start|`` and the cycle ``T = 2 L / speed``, at time t it is at
    ``L * tri(t / T + phase)`` with ``tri(u) = 1 - |1 - 2 (u mod 1)|``.

    Attributes:
        start, end: segment end points (x, y) in m, distinct.
        speed: m/s (>= 0; 0 = standing still at the phase's point). Default 0.4.
        radius: m (> 0). Default 0.2.
        height: m (> 0). Default 1.0.
        phase: fraction of a cycle in [0, 1) at t = 0 (0 = at start, heading to end). Default 0.
        phase_jitter: half width of a uniform random offset of the phase drawn at every reset
            from the objects' generator, in [0, 0.5]. Default 0 (deterministic motion).
    """

    start: tuple[float, float]
    end: tuple[float, float]
    speed: float = 0.4
    radius: float = 0.2
    height: float = 1.0
    phase: float = 0.0
    phase_jitter: float = 0.0

    def __post_init__(self) -> None:
        _set(self, "start", _vec("ObjectPath.start", self.start, 2))
        _set(self, "end", _vec("ObjectPath.end", self.end, 2))
        if self.length == 0.0:
            raise ValueError(f"ObjectPath.end must differ from start, both are {self.start}")
        _set(self, "speed", _num("ObjectPath.speed", self.speed, lo=0.0))
        _set(self, "radius", _num("ObjectPath.radius", self.radius, lo=0.0, lo_open=True))
        _set(self, "height", _num("ObjectPath.height", self.height, lo=0.0, lo_open=True))
        ph = _num("ObjectPath.phase", self.phase, lo=0.0)
        if ph >= 1.0:
            raise ValueError(f"ObjectPath.phase must be in [0, 1), got {self.phase!r}")
        _set(self, "phase", ph)
        _set(self, "phase_jitter",
             _num("ObjectPath.phase_jitter", self.phase_jitter, lo=0.0, hi=0.5))

    @property
    def length(self) -> float:
        """Segment length in m."""
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])


@dataclass(frozen=True)
class PhysicsSpec:
    """Simulation clock.

    Attributes:
        timestep: MuJoCo step in s, in (0, 0.02]. Default 0.005.
        control_period: one env step (one action, one scan) in s, an integer multiple of the
            timestep. Default 0.1 (10 Hz).
    """

    timestep: float = 0.005
    control_period: float = 0.1

    def __post_init__(self) -> None:
        _set(self, "timestep", _num("PhysicsSpec.timestep", self.timestep, lo=0.0, lo_open=True,
                                    hi=0.02))
        cp = _num("PhysicsSpec.control_period", self.control_period, lo=0.0, lo_open=True)
        ratio = cp / self.timestep
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"PhysicsSpec.control_period must be an integer multiple of the "
                             f"timestep ({self.timestep}), got {self.control_period!r}")
        _set(self, "control_period", cp)

    @property
    def frame_skip(self) -> int:
        """MuJoCo steps per control period."""
        return round(self.control_period / self.timestep)

    @property
    def control_rate(self) -> float:
        """Control (and lidar) rate in Hz."""
        return 1.0 / self.control_period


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
        seconds: episode length in simulated s (> 0); ``max_cycles`` control periods.
            Default 120.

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
            _set(self, fname, tuple(items))
        if not self.robots:
            raise ValueError("Scenario.robots must hold at least one robot")
        secs = _num("Scenario.seconds", self.seconds, lo=0.0, lo_open=True)
        if secs < self.physics.control_period:
            raise ValueError(f"Scenario.seconds must be >= one control period "
                             f"({self.physics.control_period}), got {self.seconds!r}")
        _set(self, "seconds", secs)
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
                if _point_segment_dist(r.start[:2], o.start, o.end) <= o.radius + r.radius:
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
        except tomllib.TOMLDecodeError as exc:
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
        return float(value)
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


#: Preset name -> factory.
PRESETS: dict[str, typing.Callable[[], Scenario]] = {"paper": _paper, "empty": _empty}


def get_scenario(name: str | Scenario = "paper") -> Scenario:
    """The preset ``name`` ("paper" or "empty"); a Scenario passes through unchanged."""
    if isinstance(name, Scenario):
        return name
    if name not in PRESETS:
        raise ValueError(f"unknown scenario {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]()
