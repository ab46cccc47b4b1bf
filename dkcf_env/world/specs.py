"""The parts a world is made of: obstacles, the arena, lidars, robots, object paths, physics.

Frozen dataclasses that validate themselves on construction and raise ValueError naming the
offending field; :class:`dkcf_env.world.scenario.Scenario` assembles them, checks them against
each other and is their public face (it re-exports every part). Frames and units as in
:mod:`dkcf_env.world.scenario`: metres, radians, seconds; the arena centred on the world origin.
"""

# Every invalid value, a wrong type included, raises ValueError naming the field (the scenario
# contract), so ruff's "prefer TypeError" does not apply here.
# ruff: noqa: TRY004

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from dkcf_env.world.localization import LocalizationSpec
from trackers.numerics.angles import wrap_exact
from trackers.numerics.checks import is_real

__all__ = ["MAX_ARENA_SIZE", "MAX_BEAMS", "MAX_LIDAR_RANGE", "ROBOT_BODY_RADIUS", "Arena", "BoxObstacle", "CylinderObstacle", "LidarSpec",
           "ObjectPath", "PhysicsSpec", "RobotSpec", "check_number", "check_vector",
           "point_segment_distance", "segments_intersect", "set_field"]

#: Radius (m) of the robot's chassis in assets/robot.xml; the footprint also includes the wheels.
ROBOT_BODY_RADIUS = 0.14

# Documented bounds of values that would otherwise fail late inside MuJoCo, gymnasium or numpy
# (a camera that cannot frame the arena, an observation Box beyond float32, a scan buffer that
# does not fit in memory): far above any lab or field setup this bench models.
#: Largest arena side (m).
MAX_ARENA_SIZE = 1000.0
#: Largest lidar range (m).
MAX_LIDAR_RANGE = 1000.0
#: Most beams per lidar.
MAX_BEAMS = 8192


# ---------------------------------------------------------------------------- validation helpers
# (shared with dkcf_env.world.scenario, which validates the whole against its parts)
def check_number(name: str, value: object, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, allow_inf: bool = False) -> float:
    """Check a real number (finite unless allow_inf) inside [lo, hi] (lo open if lo_open)."""
    if not is_real(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond float range
        raise ValueError(f"{name} must be finite, got {value!r}") from None
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {value!r}")
    return v


def check_vector(name: str, value: object, n: int) -> tuple[float, ...]:
    """Check a length-n sequence (list, tuple or 1-D array) of finite numbers; return it as a
    float tuple. Mappings and sets are refused: their order is not the field's order."""
    if isinstance(value, (str, bytes, Mapping, set, frozenset)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ValueError(f"{name} must have {n} entries, got {value!r}")
    return tuple(check_number(f"{name}[{i}]", v) for i, v in enumerate(value))


def set_field(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


# ---------------------------------------------------------------------------- geometry helpers
def point_segment_distance(p: tuple[float, float], a: tuple[float, float],
                        b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    ll = dx * dx + dy * dy
    u = 0.0 if ll == 0.0 else min(1.0, max(0.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / ll))
    return math.hypot(p[0] - ax - u * dx, p[1] - ay - u * dy)


def segments_intersect(a, b, c, d) -> bool:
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
        set_field(self, "center", check_vector("BoxObstacle.center", self.center, 2))
        hs = check_vector("BoxObstacle.half_size", self.half_size, 2)
        for i, v in enumerate(hs):
            check_number(f"BoxObstacle.half_size[{i}]", v, lo=0.0, lo_open=True)
        set_field(self, "half_size", hs)
        set_field(self, "yaw", wrap_exact(check_number("BoxObstacle.yaw", self.yaw)))
        set_field(self, "height", check_number("BoxObstacle.height", self.height, lo=0.0, lo_open=True))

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
        if self.distance(a) == 0.0 or any(segments_intersect(a, b, e0, e1) for e0, e1 in edges):
            return 0.0
        return min(self.distance(a), self.distance(b),
                   *(point_segment_distance(cn, a, b) for cn in cs))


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
        set_field(self, "center", check_vector("CylinderObstacle.center", self.center, 2))
        set_field(self, "radius", check_number("CylinderObstacle.radius", self.radius, lo=0.0, lo_open=True))
        set_field(self, "height", check_number("CylinderObstacle.height", self.height, lo=0.0, lo_open=True))

    def distance(self, p: tuple[float, float]) -> float:
        """Distance in m from the point p to the footprint (0 inside)."""
        return max(math.hypot(p[0] - self.center[0], p[1] - self.center[1]) - self.radius, 0.0)

    def segment_distance(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Distance in m from the segment a-b to the footprint (0 when they touch or cross)."""
        return max(point_segment_distance(self.center, a, b) - self.radius, 0.0)


@dataclass(frozen=True)
class Arena:
    """The bounded floor: walls around a rectangle centred on the origin, plus static obstacles.

    Attributes:
        size: interior (width along x, depth along y) in m, each in (0, MAX_ARENA_SIZE].
            Default 10 m x 10 m.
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
        size = check_vector("Arena.size", self.size, 2)
        for i, v in enumerate(size):
            check_number(f"Arena.size[{i}]", v, lo=0.0, lo_open=True, hi=MAX_ARENA_SIZE)
        set_field(self, "size", size)
        set_field(self, "wall_thickness",
             check_number("Arena.wall_thickness", self.wall_thickness, lo=0.0, lo_open=True))
        set_field(self, "wall_height", check_number("Arena.wall_height", self.wall_height, lo=0.0, lo_open=True))
        for name, kind in (("boxes", BoxObstacle), ("cylinders", CylinderObstacle)):
            items = getattr(self, name)
            if not isinstance(items, (tuple, list)) or not all(isinstance(o, kind) for o in items):
                raise ValueError(f"Arena.{name} must be a tuple of {kind.__name__}, got {items!r}")
            set_field(self, name, tuple(items))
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
        n_beams: number of beams, in [1, MAX_BEAMS]. Default 360.
        fov: field of view in rad, (0, 2 pi]. Default 2 pi.
        range_min: m, >= 0; shorter true ranges read range_min. Default 0.12.
        range_max: m, > range_min and <= MAX_LIDAR_RANGE; no return (nothing within range_max, or a dropout) reads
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
        n = self.n_beams
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_BEAMS:
            raise ValueError(f"LidarSpec.n_beams must be an int in [1, {MAX_BEAMS}], got {n!r}")
        set_field(self, "fov", check_number("LidarSpec.fov", self.fov, lo=0.0, lo_open=True,
                               hi=2.0 * math.pi + 1e-12))
        set_field(self, "range_min", check_number("LidarSpec.range_min", self.range_min, lo=0.0))
        rmax = check_number("LidarSpec.range_max", self.range_max, lo=0.0, lo_open=True,
                            hi=MAX_LIDAR_RANGE)
        if rmax <= self.range_min:
            raise ValueError(f"LidarSpec.range_max must be > range_min ({self.range_min}), "
                             f"got {self.range_max!r}")
        set_field(self, "range_max", rmax)
        set_field(self, "noise_std", check_number("LidarSpec.noise_std", self.noise_std, lo=0.0))
        d = check_number("LidarSpec.dropout", self.dropout, lo=0.0)
        if d >= 1.0:
            raise ValueError(f"LidarSpec.dropout must be < 1, got {self.dropout!r}")
        set_field(self, "dropout", d)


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
        x, y, yaw = check_vector("RobotSpec.start", self.start, 3)
        set_field(self, "start", (x, y, wrap_exact(yaw)))
        set_field(self, "wheel_radius",
             check_number("RobotSpec.wheel_radius", self.wheel_radius, lo=0.0, lo_open=True, hi=0.09))
        set_field(self, "wheel_base", check_number("RobotSpec.wheel_base", self.wheel_base, lo=0.1, hi=1.0))
        set_field(self, "v_max", check_number("RobotSpec.v_max", self.v_max, lo=0.0, lo_open=True))
        set_field(self, "omega_max", check_number("RobotSpec.omega_max", self.omega_max, lo=0.0, lo_open=True))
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
        set_field(self, "start", check_vector("ObjectPath.start", self.start, 2))
        set_field(self, "end", check_vector("ObjectPath.end", self.end, 2))
        if self.length == 0.0:
            raise ValueError(f"ObjectPath.end must differ from start, both are {self.start}")
        set_field(self, "speed", check_number("ObjectPath.speed", self.speed, lo=0.0))
        set_field(self, "radius", check_number("ObjectPath.radius", self.radius, lo=0.0, lo_open=True))
        set_field(self, "height", check_number("ObjectPath.height", self.height, lo=0.0, lo_open=True))
        ph = check_number("ObjectPath.phase", self.phase, lo=0.0)
        if ph >= 1.0:
            raise ValueError(f"ObjectPath.phase must be in [0, 1), got {self.phase!r}")
        set_field(self, "phase", ph)
        set_field(self, "phase_jitter",
             check_number("ObjectPath.phase_jitter", self.phase_jitter, lo=0.0, hi=0.5))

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
        set_field(self, "timestep", check_number("PhysicsSpec.timestep", self.timestep, lo=0.0, lo_open=True,
                                    hi=0.02))
        cp = check_number("PhysicsSpec.control_period", self.control_period, lo=0.0, lo_open=True)
        ratio = cp / self.timestep
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"PhysicsSpec.control_period must be an integer multiple of the "
                             f"timestep ({self.timestep}), got {self.control_period!r}")
        set_field(self, "control_period", cp)

    @property
    def frame_skip(self) -> int:
        """MuJoCo steps per control period."""
        return round(self.control_period / self.timestep)

    @property
    def control_rate(self) -> float:
        """Control (and lidar) rate in Hz."""
        return 1.0 / self.control_period
