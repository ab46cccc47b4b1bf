"""Scenario -> MuJoCo model, built with ``mujoco.MjSpec`` from the MJCF parts in ``assets/``.

The arena part (``arena.xml``: options, floor, light) gets the walls, the static obstacles and an
orthographic top-down camera ``"top"``; each robot is a copy of ``robot.xml`` attached under the
prefix ``"<name>/"`` and resized from its :class:`~dkcf_env.world.scenario.RobotSpec`; each moving
object a copy of ``object.xml`` under ``"object_<k>/"``. :class:`Scene` holds the compiled model
and the ids of everything the env, the lidar and the renderer address, as int arrays, so no
name lookup happens on the hot path.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dkcf_env.world.paths import asset_path
from dkcf_env.world.scenario import Scenario

__all__ = ["GROUP_COLLISION", "GROUP_FLOOR_WHEELS", "GROUP_OBJECTS", "GROUP_ROBOTS", "GROUP_STATIC",
           "LIDAR_GEOMGROUP", "ROBOT_COLORS", "Scene", "build_scene"]

#: Geom groups (see assets/arena.xml). The lidar sees 0-2, never 3 (floor, wheel visuals,
#: casters) or 4 (wheel collision spheres); the renderer shows 0-3.
GROUP_STATIC, GROUP_OBJECTS, GROUP_ROBOTS, GROUP_FLOOR_WHEELS, GROUP_COLLISION = 0, 1, 2, 3, 4
#: geomgroup mask passed to mj_multiRay.
LIDAR_GEOMGROUP = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
#: Chassis colours (RGBA) of robot 0, 1, ... (cycled).
ROBOT_COLORS = ((0.15, 0.35, 0.85, 1.0), (0.95, 0.55, 0.05, 1.0), (0.15, 0.65, 0.25, 1.0),
                (0.60, 0.20, 0.70, 1.0))
#: Colour of the moving objects.
OBJECT_COLOR = (0.85, 0.15, 0.15, 1.0)
#: Height (m) of the top-down camera above the floor.
CAMERA_HEIGHT = 20.0


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]


@dataclass(frozen=True)
class Scene:
    """A compiled world and the ids the simulation needs (robots in scenario order).

    Attributes:
        model: the MjModel.
        scenario: what it was built from.
        robot_body: (N,) body id of each robot's chassis (the freejoint body).
        lidar_site: (N,) site id of each robot's lidar.
        root_qpos: (N,) qpos address of each freejoint (x, y, z, qw, qx, qy, qz).
        root_dof: (N,) dof address of each freejoint (vx, vy, vz, wx, wy, wz world frame).
        wheel_qpos: (N, 2) qpos address of the [left, right] wheel hinge.
        wheel_dof: (N, 2) dof address of the [left, right] wheel hinge.
        wheel_actuator: (N, 2) actuator id driving the [left, right] wheel (velocity servo).
        robot_geoms: per robot, the ids of all geoms of its subtree (chassis, wheels, casters).
        object_body: (M,) body id of each moving object.
        object_mocap: (M,) mocap index of each moving object.
        object_geom: (M,) geom id of each moving object's cylinder.
        camera: id of the top-down orthographic camera "top".
    """

    model: mujoco.MjModel
    scenario: Scenario
    robot_body: np.ndarray
    lidar_site: np.ndarray
    root_qpos: np.ndarray
    root_dof: np.ndarray
    wheel_qpos: np.ndarray
    wheel_dof: np.ndarray
    wheel_actuator: np.ndarray
    robot_geoms: tuple[np.ndarray, ...]
    object_body: np.ndarray
    object_mocap: np.ndarray
    object_geom: np.ndarray
    camera: int

    @property
    def n_robots(self) -> int:
        return len(self.robot_body)

    @property
    def n_objects(self) -> int:
        return len(self.object_body)


def _add_static(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    arena = scenario.arena
    hx, hy = arena.half_extent
    t, h = arena.wall_thickness, arena.wall_height
    floor = spec.geom("floor")
    floor.size = [hx + t + 1.0, hy + t + 1.0, 0.1]
    wb = spec.worldbody
    walls = (
        ("wall_east", [hx + t / 2, 0.0], [t / 2, hy + t]),
        ("wall_west", [-hx - t / 2, 0.0], [t / 2, hy + t]),
        ("wall_north", [0.0, hy + t / 2], [hx + t, t / 2]),
        ("wall_south", [0.0, -hy - t / 2], [hx + t, t / 2]),
    )
    for name, (x, y), (sx, sy) in walls:
        wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx, sy, h / 2],
                    pos=[x, y, h / 2], material="wall", group=GROUP_STATIC)
    for i, b in enumerate(arena.boxes):
        wb.add_geom(name=f"box_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[b.half_size[0], b.half_size[1], b.height / 2],
                    pos=[b.center[0], b.center[1], b.height / 2], quat=_yaw_quat(b.yaw),
                    material="obstacle", group=GROUP_STATIC)
    for i, c in enumerate(arena.cylinders):
        wb.add_geom(name=f"pillar_{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                    size=[c.radius, c.height / 2, 0.0], pos=[c.center[0], c.center[1], c.height / 2],
                    material="obstacle", group=GROUP_STATIC)
    # Orthographic, looking straight down (camera -z = world -z), image up = world +y;
    # fovy is the visible height in metres.
    wb.add_camera(name="top", pos=[0.0, 0.0, CAMERA_HEIGHT], quat=[1.0, 0.0, 0.0, 0.0],
                  proj=mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC,
                  fovy=2.0 * max(hx, hy) + 2.0 * t + 0.2)


def _add_robot(spec: mujoco.MjSpec, robot_xml: str, index: int, scenario: Scenario) -> None:
    r = scenario.robots[index]
    child = mujoco.MjSpec.from_string(robot_xml)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        child.body(f"wheel_{side}").pos = [0.0, sign * 0.5 * r.wheel_base, r.wheel_radius]
        child.geom(f"wheel_{side}").size = [r.wheel_radius, 0.0, 0.0]
        visual = child.geom(f"wheel_{side}_visual")
        visual.size = [r.wheel_radius, visual.size[1], 0.0]
    child.geom("chassis").rgba = list(ROBOT_COLORS[index % len(ROBOT_COLORS)])
    frame = spec.worldbody.add_frame(pos=[r.start[0], r.start[1], 0.0], quat=_yaw_quat(r.start[2]))
    spec.attach(child, prefix=f"{r.name}/", frame=frame)


def _add_object(spec: mujoco.MjSpec, object_xml: str, index: int, scenario: Scenario) -> None:
    o = scenario.objects[index]
    child = mujoco.MjSpec.from_string(object_xml)
    geom = child.geom("geom")
    geom.size = [o.radius, o.height / 2, 0.0]
    geom.pos = [0.0, 0.0, o.height / 2]
    geom.rgba = list(OBJECT_COLOR)
    frame = spec.worldbody.add_frame(pos=[o.start[0], o.start[1], 0.0])
    spec.attach(child, prefix=f"object_{index}/", frame=frame)


def build_scene(scenario: Scenario) -> Scene:
    """Compile ``scenario`` into a MuJoCo model; robots and objects stand at their start.

    The last few scenarios' compiled scenes are kept (a scenario is a frozen value, so equal
    scenarios compile to the same model): each call returns a :class:`Scene` with a model of
    its own (a copy), so no env sees another's changes to its model. The id arrays, shared,
    are read-only.
    """
    compiled = _compiled_scene(scenario)
    return dataclasses.replace(compiled, model=copy.copy(compiled.model))


@functools.lru_cache(maxsize=8)
def _compiled_scene(scenario: Scenario) -> Scene:
    """:func:`build_scene` without the cache and the copy."""
    spec = mujoco.MjSpec.from_file(str(asset_path("arena.xml")))
    spec.option.timestep = scenario.physics.timestep
    _add_static(spec, scenario)
    robot_xml = asset_path("robot.xml").read_text()
    object_xml = asset_path("object.xml").read_text()
    for i in range(len(scenario.robots)):
        _add_robot(spec, robot_xml, i, scenario)
    for k in range(len(scenario.objects)):
        _add_object(spec, object_xml, k, scenario)
    model = spec.compile()

    def oid(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:  # the asset files and this module disagree
            raise RuntimeError(f"model has no {kind.name} named {name!r}")
        return i

    B, J, S, A, G = (mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE,
                     mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_GEOM)
    names = [r.name for r in scenario.robots]
    robot_body = np.array([oid(B, f"{n}/base") for n in names], dtype=np.int32)
    roots = [oid(J, f"{n}/root") for n in names]
    wheels = [[oid(J, f"{n}/wheel_{s}") for s in ("left", "right")] for n in names]
    # Subtree membership: a geom belongs to robot i when its body's root-most robot body is i.
    body_robot = np.full(model.nbody, -1)
    for i, b in enumerate(robot_body):
        body_robot[b] = i
    for b in range(model.nbody):  # parents precede children in MuJoCo's body order
        if body_robot[b] < 0 and b > 0 and body_robot[model.body_parentid[b]] >= 0:
            body_robot[b] = body_robot[model.body_parentid[b]]
    geom_robot = body_robot[model.geom_bodyid]
    object_body = np.array([oid(B, f"object_{k}/body") for k in range(len(scenario.objects))],
                           dtype=np.int32)
    scene = Scene(
        model=model,
        scenario=scenario,
        robot_body=robot_body,
        lidar_site=np.array([oid(S, f"{n}/lidar") for n in names], dtype=np.int32),
        root_qpos=model.jnt_qposadr[roots].astype(np.int64),
        root_dof=model.jnt_dofadr[roots].astype(np.int64),
        wheel_qpos=model.jnt_qposadr[np.array(wheels)].astype(np.int64),
        wheel_dof=model.jnt_dofadr[np.array(wheels)].astype(np.int64),
        wheel_actuator=np.array(
            [[oid(A, f"{n}/wheel_{s}") for s in ("left", "right")] for n in names], dtype=np.int64),
        robot_geoms=tuple(np.flatnonzero(geom_robot == i) for i in range(len(names))),
        object_body=object_body,
        object_mocap=model.body_mocapid[object_body].astype(np.int64),
        object_geom=np.array([oid(G, f"object_{k}/geom") for k in range(len(scenario.objects))],
                             dtype=np.int64),
        camera=oid(mujoco.mjtObj.mjOBJ_CAMERA, "top"),
    )
    for value in vars(scene).values():
        for a in value if isinstance(value, tuple) else (value,):
            if isinstance(a, np.ndarray):
                a.setflags(write=False)
    return scene
