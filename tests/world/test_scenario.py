"""Scenario dataclasses, presets, TOML loading, overrides and validation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from dkcf_env.world.scenario import (
    Arena,
    BoxObstacle,
    CylinderObstacle,
    LidarSpec,
    LocalizationSpec,
    NetworkSpec,
    ObjectPath,
    PhysicsSpec,
    RobotSpec,
    Scenario,
    get_scenario,
)


def _box_boundary(b: BoxObstacle, n: int = 2000) -> np.ndarray:
    """Dense points on a box footprint's outline (independent of BoxObstacle's geometry code)."""
    hx, hy = b.half_size
    u = np.linspace(-1.0, 1.0, n // 4)
    local = np.concatenate([
        np.stack([u * hx, np.full_like(u, hy)], 1), np.stack([u * hx, np.full_like(u, -hy)], 1),
        np.stack([np.full_like(u, hx), u * hy], 1), np.stack([np.full_like(u, -hx), u * hy], 1)])
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array(b.center)


def _gap(path: ObjectPath, obstacle) -> float:
    """Brute-force clearance (m) between an object's swept disc and an obstacle."""
    seg = np.array(path.start) + np.linspace(0, 1, 1500)[:, None] * (
        np.array(path.end) - np.array(path.start))
    if isinstance(obstacle, BoxObstacle):
        pts = _box_boundary(obstacle)
        d = np.min(np.linalg.norm(seg[:, None, :] - pts[None, :, :], axis=2))
    else:
        d = np.min(np.linalg.norm(seg - np.array(obstacle.center), axis=1)) - obstacle.radius
    return float(d - path.radius)


def test_paper_preset_matches_the_paper_setting():
    sc = get_scenario("paper")
    assert sc.agents == ("robot_0", "robot_1")
    assert len(sc.objects) == 4
    assert len(sc.arena.boxes) + len(sc.arena.cylinders) >= 2
    # robot_0 drifts, robot_1 is well localized
    assert sc.robots[0].localization == LocalizationSpec.drifting()
    assert sc.robots[1].localization == LocalizationSpec.accurate()
    assert sc.robots[0].localization.fix_rate < sc.robots[1].localization.fix_rate
    # all four objects move on straight segments
    assert all(o.speed > 0 and o.length > 1.0 for o in sc.objects)
    # some paths pass close to a static obstacle (checked by brute force, not by the module)
    gaps = [min(_gap(o, ob) for ob in (*sc.arena.boxes, *sc.arena.cylinders)) for o in sc.objects]
    assert all(g > 0 for g in gaps)
    assert sum(g < 0.35 for g in gaps) >= 2
    assert sc.max_cycles == 1200 and sc.physics.frame_skip == 20
    assert sc.physics.control_rate == pytest.approx(10.0)


def test_empty_preset_has_no_obstacles():
    sc = get_scenario("empty")
    assert sc.arena.boxes == () and sc.arena.cylinders == ()
    assert len(sc.robots) == 2


def test_unknown_preset_raises():
    with pytest.raises(ValueError, match="nope"):
        get_scenario("nope")


def test_dict_roundtrip_through_json():
    sc = get_scenario("paper")
    again = Scenario.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert again == sc


def test_from_toml_full_layout(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
name = "mine"
seconds = 30

[arena]
size = [8.0, 6.0]

[[arena.boxes]]
center = [1.0, 1.0]
half_size = [0.5, 0.25]
yaw = 0.5

[[arena.cylinders]]
center = [-2.0, 1.5]
radius = 0.3

[[robots]]
name = "a"
start = [-3.0, -2.0, 0.0]
localization = "drifting"
[robots.lidar]
n_beams = 180
noise_std = 0.0

[[robots]]
name = "b"
start = [3.0, -2.0, 3.14159]
[robots.localization]
preset = "accurate"
fix_rate = 4.0

[[objects]]
start = [-3.0, 2.5]
end = [3.0, 2.5]
speed = 0.5

[physics]
timestep = 0.004
control_period = 0.08

[network]
latency_mean = 0.3
""")
    sc = Scenario.from_toml(path)
    expected = Scenario(
        name="mine", seconds=30.0,
        arena=Arena(size=(8.0, 6.0), boxes=(BoxObstacle((1.0, 1.0), (0.5, 0.25), yaw=0.5),),
                    cylinders=(CylinderObstacle((-2.0, 1.5), 0.3),)),
        robots=(RobotSpec("a", (-3.0, -2.0, 0.0), lidar=LidarSpec(n_beams=180, noise_std=0.0),
                          localization=LocalizationSpec.drifting()),
                RobotSpec("b", (3.0, -2.0, 3.14159),
                          localization=dataclasses.replace(LocalizationSpec.accurate(),
                                                           fix_rate=4.0))),
        objects=(ObjectPath((-3.0, 2.5), (3.0, 2.5), speed=0.5),),
        physics=PhysicsSpec(timestep=0.004, control_period=0.08),
        network=NetworkSpec(latency_mean=0.3),
    )
    assert sc == expected
    assert sc.physics.frame_skip == 20 and sc.max_cycles == 375


def test_from_toml_base_and_overrides(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
base = "paper"
seconds = 20
[network]
drop_prob = 0.5
[overrides]
"robots.1.lidar.noise_std" = 0.0
""")
    sc = Scenario.from_toml(path)
    paper = get_scenario("paper")
    assert sc.seconds == 20.0 and sc.max_cycles == 200
    assert sc.network.drop_prob == 0.5 and sc.network.latency_mean == paper.network.latency_mean
    assert sc.robots[1].lidar.noise_std == 0.0
    assert sc.robots[0] == paper.robots[0] and sc.objects == paper.objects


@pytest.mark.parametrize("text, field", [
    ('bogus = 1', "bogus"),
    ('[arena]\nsizes = [1, 2]', "arena.sizes"),
    ('[[robots]]\nname = "r"\nwheel = 3', "robots[0].wheel"),
    ('[network]\nlatency = 0.1', "network.latency"),
    ('base = "nowhere"', "nowhere"),
    ('seconds = "long"', "seconds"),
    ('[arena]\nsize = [-1.0, 5.0]', "Arena.size[0]"),
    ('this is not toml', "invalid TOML"),
])
def test_from_toml_rejects_bad_files(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        Scenario.from_toml(path)


def test_with_overrides_changes_only_the_named_fields():
    paper = get_scenario("paper")
    sc = paper.with_overrides({"network.latency_mean": 0.3, "robots.0.lidar.noise_std": 0.0,
                               "seconds": 10, "objects.2.speed": 0.1,
                               "robots.1.localization": LocalizationSpec.drifting()})
    assert sc.network.latency_mean == 0.3 and sc.robots[0].lidar.noise_std == 0.0
    assert sc.seconds == 10.0 and sc.max_cycles == 100 and sc.objects[2].speed == 0.1
    assert sc.robots[1].localization == LocalizationSpec.drifting()
    assert sc.robots[0].lidar.n_beams == paper.robots[0].lidar.n_beams
    assert sc.objects[0] == paper.objects[0] and sc.arena == paper.arena
    assert paper == get_scenario("paper")  # the original is untouched (frozen)


@pytest.mark.parametrize("path", ["network.latency", "robots.2.name", "robots.x.name",
                                  "seconds.value", "arena.boxes.7", "physics.frame_skip", ""])
def test_with_overrides_unknown_path_raises(path):
    with pytest.raises(ValueError, match="override path"):
        get_scenario("paper").with_overrides({path: 1.0})


def test_with_overrides_applies_all_at_once():
    # moving an object's path in two steps would pass through an invalid state
    sc = get_scenario("empty").with_overrides({"objects.0.start": (-4.0, -4.5),
                                               "objects.0.end": (4.0, -4.5)})
    assert sc.objects[0].start == (-4.0, -4.5)


def _paper_with(**kw):
    return get_scenario("paper").with_overrides(kw)


@pytest.mark.parametrize("overrides, field", [
    ({"arena.size": (-10.0, 10.0)}, "Arena.size[0]"),
    ({"arena.size": (0.0, 10.0)}, "Arena.size[0]"),
    ({"arena.wall_thickness": -0.1}, "Arena.wall_thickness"),
    ({"arena.wall_height": float("nan")}, "Arena.wall_height"),
    ({"arena.boxes.0.half_size": (0.0, 1.0)}, "BoxObstacle.half_size[0]"),
    ({"arena.boxes.0.center": (4.9, 0.0)}, "Arena.boxes[0]"),
    ({"arena.cylinders.0.radius": -1.0}, "CylinderObstacle.radius"),
    ({"objects.0.end": (6.0, 2.85)}, "objects[0].end"),
    ({"objects.0.start": (-5.5, 2.85)}, "objects[0].start"),
    ({"objects.0.end": (-4.2, 2.85)}, "ObjectPath.end"),
    ({"objects.0.start": (-2.0, 1.0), "objects.0.end": (-2.0, 3.0)}, "arena.boxes[0]"),
    ({"objects.1.speed": -0.1}, "ObjectPath.speed"),
    ({"objects.1.radius": 0.0}, "ObjectPath.radius"),
    ({"objects.1.phase": 1.0}, "ObjectPath.phase"),
    ({"objects.1.phase_jitter": 0.6}, "ObjectPath.phase_jitter"),
    ({"robots.1.start": (-3.5, -0.5, 0.0)}, "robots[1].start"),
    ({"robots.1.start": (-3.3, -0.4, 0.0)}, "robots[1].start"),
    ({"robots.0.start": (-2.0, 2.0, 0.0)}, "robots[0].start"),
    ({"robots.0.start": (4.95, 0.0, 0.0)}, "robots[0].start"),
    ({"robots.0.start": (-1.0, 2.85, 0.0)}, "robots[0].start"),
    ({"robots.1.name": "robot_0"}, "robots[1].name"),
    ({"robots.1.name": "robot 1"}, "RobotSpec.name"),
    ({"robots.0.wheel_radius": 0.0}, "RobotSpec.wheel_radius"),
    ({"robots.0.wheel_base": 5.0}, "RobotSpec.wheel_base"),
    ({"robots.0.v_max": float("inf")}, "RobotSpec.v_max"),
    ({"robots.0.omega_max": True}, "omega_max"),
    ({"robots.0.lidar.n_beams": 0}, "LidarSpec.n_beams"),
    ({"robots.0.lidar.range_max": 0.1}, "LidarSpec.range_max"),
    ({"robots.0.lidar.range_min": -0.1}, "LidarSpec.range_min"),
    ({"robots.0.lidar.noise_std": -0.01}, "LidarSpec.noise_std"),
    ({"robots.0.lidar.dropout": 1.0}, "LidarSpec.dropout"),
    ({"robots.0.lidar.fov": 7.0}, "LidarSpec.fov"),
    ({"robots.0.localization.fix_rate": -1.0}, "fix_rate"),
    ({"robots.0.localization": "sloppy"}, "sloppy"),
    ({"physics.timestep": 0.0}, "PhysicsSpec.timestep"),
    ({"physics.control_period": 0.0123}, "PhysicsSpec.control_period"),
    ({"network.drop_prob": 2.0}, "drop_prob"),
    ({"seconds": 0.0}, "Scenario.seconds"),
    ({"seconds": 0.01}, "Scenario.seconds"),
    ({"robots": ()}, "Scenario.robots"),
])
def test_invalid_values_raise_naming_the_field(overrides, field):
    with pytest.raises(ValueError) as err:
        _paper_with(**overrides)
    assert field in str(err.value)


def test_direct_construction_validates_too():
    with pytest.raises(ValueError, match="RobotSpec.start"):
        RobotSpec(start=(0.0, 0.0))
    with pytest.raises(ValueError, match="Scenario.arena"):
        Scenario(arena="big")
    with pytest.raises(ValueError, match="robots\\[0\\].start"):
        Scenario(arena=Arena(size=(2.0, 2.0)), robots=(RobotSpec(start=(0.9, 0.0, 0.0)),))
