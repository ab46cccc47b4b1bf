"""Lidar against analytic ray geometry; clipping, no-return, self-exclusion and noise."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import dkcf_env
from dkcf_env.world.lidar import NOISE_CHUNK, Lidar, beam_angles
from dkcf_env.world.scenario import (
    Arena,
    CylinderObstacle,
    LidarSpec,
    ObjectPath,
    RobotSpec,
    Scenario,
)
from dkcf_env.world.scene import build_scene

EXACT = LidarSpec(noise_std=0.0, dropout=0.0, range_max=20.0, range_min=0.05)


def _world(robots, arena=None, objects=()):
    arena = Arena(size=(10.0, 8.0)) if arena is None else arena
    scene = build_scene(Scenario(arena=arena, robots=tuple(robots), objects=objects))
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    lidars = [Lidar(scene.model, scene.lidar_site[i], scene.robot_body[i], r.lidar)
              for i, r in enumerate(robots)]
    return scene, data, lidars


def _ray_box_interior(p, phi, hx, hy):
    """Distance from p (inside) along world angle phi to the rectangle |x|<=hx, |y|<=hy."""
    c, s = np.cos(phi), np.sin(phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (hx - p[0]) / c, np.where(c < 0, (-hx - p[0]) / c, np.inf))
        ty = np.where(s > 0, (hy - p[1]) / s, np.where(s < 0, (-hy - p[1]) / s, np.inf))
    return np.minimum(tx, ty)


def _ray_circle(p, phi, center, r):
    """Distance along world angle phi from p (outside) to a circle, inf where the ray misses."""
    d = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    m = np.asarray(center) - np.asarray(p)
    b = d @ m
    disc = b * b - (m @ m - r * r)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _site_xy(scene, data, i=0):
    return data.site_xpos[scene.lidar_site[i], :2].copy()


def test_beam_angles():
    a = beam_angles(LidarSpec())
    assert a.shape == (360,) and a[0] == -math.pi
    np.testing.assert_allclose(np.diff(a), math.radians(1.0))
    p = beam_angles(LidarSpec(n_beams=4, fov=math.pi))
    np.testing.assert_allclose(p, [-3 * math.pi / 8, -math.pi / 8, math.pi / 8, 3 * math.pi / 8])


def test_ranges_equal_analytic_wall_distances():
    yaw = 0.4
    scene, data, (lidar,) = _world([RobotSpec(start=(1.3, -0.7, yaw), lidar=EXACT)])
    ranges, geoms = lidar.cast(data)
    p = _site_xy(scene, data)
    truth = _ray_box_interior(p, yaw + lidar.angles, 5.0, 4.0)
    np.testing.assert_allclose(ranges, truth, atol=1e-6)
    walls = {mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, f"wall_{s}")
             for s in ("east", "west", "north", "south")}
    assert set(geoms.tolist()) == walls


def test_ranges_equal_analytic_cylinder_distances():
    pillar = CylinderObstacle(center=(2.5, 0.5), radius=0.4)
    arena = Arena(size=(10.0, 8.0), cylinders=(pillar,))
    obj = ObjectPath(start=(-3.0, 2.0), end=(-1.0, 2.0), radius=0.25, speed=0.0)
    scene, data, (lidar,) = _world([RobotSpec(start=(0.0, 0.0, -0.3), lidar=EXACT)], arena,
                                   objects=(obj,))
    data.mocap_pos[scene.object_mocap[0], :2] = (-2.0, 2.0)
    mujoco.mj_kinematics(scene.model, data)
    ranges, _ = lidar.cast(data)
    p = _site_xy(scene, data)
    phi = -0.3 + lidar.angles
    walls = _ray_box_interior(p, phi, 5.0, 4.0)
    to_pillar = _ray_circle(p, phi, pillar.center, pillar.radius)
    to_object = _ray_circle(p, phi, (-2.0, 2.0), 0.25)
    truth = np.minimum(walls, np.minimum(to_pillar, to_object))
    assert np.isfinite(to_pillar).sum() >= 5 and np.isfinite(to_object).sum() >= 5
    np.testing.assert_allclose(ranges, truth, atol=1e-6)


def test_robot_sees_others_but_never_itself():
    r0 = RobotSpec(name="a", start=(0.0, 0.0, 0.0), lidar=EXACT)
    r1 = RobotSpec(name="b", start=(1.5, 0.3, 2.0), lidar=EXACT)
    r2 = RobotSpec(name="c", start=(4.6, 3.6, 0.7), lidar=EXACT)  # close to a corner
    scene, data, lidars = _world([r0, r1, r2])
    for i, lidar in enumerate(lidars):
        ranges, geoms = lidar.cast(data)
        assert not np.isin(geoms, scene.robot_geoms[i]).any()
        assert ranges.min() > 0.2  # nothing closer than the robot's own footprint
    # robot a sees robot b's chassis (a cylinder of radius 0.14 about b's origin)
    ranges, geoms = lidars[0].cast(data)
    p = _site_xy(scene, data, 0)
    phi = lidars[0].angles
    b_xy = data.xpos[scene.robot_body[1], :2]
    to_b = _ray_circle(p, phi, b_xy, 0.14)
    hits = np.isfinite(to_b)
    assert hits.sum() >= 5
    np.testing.assert_allclose(ranges[hits], to_b[hits], atol=1e-6)
    assert np.isin(geoms[hits], scene.robot_geoms[1]).all()


def test_clipping_and_no_return():
    short = LidarSpec(noise_std=0.0, dropout=0.0, range_min=0.05, range_max=2.0)
    scene, data, (lidar,) = _world([RobotSpec(start=(0.0, 0.0, 0.0), lidar=short)])
    ranges, geoms = lidar.cast(data)
    assert np.all(ranges == 2.0) and np.all(geoms == -1)  # walls are >= 4 m away
    noisy = LidarSpec(noise_std=0.5, dropout=0.0, range_min=0.05, range_max=2.0)
    _, data2, (lidar2,) = _world([RobotSpec(start=(0.0, 0.0, 0.0), lidar=noisy)])
    lidar2.reset(np.random.default_rng(0))
    out, _ = lidar2.scan(data2)
    assert np.all(out == 2.0)  # no return stays exactly range_max, noise or not

    near = LidarSpec(noise_std=0.0, dropout=0.0, range_min=0.5, range_max=20.0)
    scene, data, (lidar,) = _world([RobotSpec(start=(4.7, 0.0, 0.0), lidar=near)])
    ranges, _ = lidar.cast(data)
    p = _site_xy(scene, data)
    truth = _ray_box_interior(p, lidar.angles, 5.0, 4.0)
    assert (truth < 0.5).sum() >= 10
    np.testing.assert_allclose(ranges, np.maximum(truth, 0.5), atol=1e-6)


def test_noise_std_and_dropout_match_the_spec():
    spec = LidarSpec(noise_std=0.05, dropout=0.2, range_min=0.05, range_max=20.0)
    _, data, (lidar,) = _world([RobotSpec(start=(0.3, 0.2, 0.1), lidar=spec)])
    truth, _ = lidar.cast(data)
    truth = truth.copy()
    lidar.reset(np.random.default_rng(7))
    scans = np.stack([lidar.scan(data)[0] for _ in range(300)])
    dropped = scans == spec.range_max
    n = dropped.size
    assert abs(dropped.mean() - 0.2) < 5 * math.sqrt(0.2 * 0.8 / n)
    resid = (scans - truth)[~dropped]
    assert abs(resid.std() / 0.05 - 1.0) < 0.03
    assert abs(resid.mean()) < 5 * 0.05 / math.sqrt(resid.size)


def test_env_scan_is_the_noise_free_cast_when_noise_is_off():
    sc = dkcf_env.get_scenario("paper").with_overrides(
        {"robots.0.lidar.noise_std": 0.0, "robots.0.lidar.dropout": 0.0})
    env = dkcf_env.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    np.testing.assert_array_equal(u.lidar_angles, beam_angles(sc.robots[0].lidar))
    for _ in range(20):
        obs, *_ = env.step({a: np.array([0.3, 0.4]) for a in env.agents})
        ranges, _ = u.lidars[0].cast(u.data)
        np.testing.assert_array_equal(obs["robot_0"]["scan"], ranges.astype(np.float32))
        assert obs["robot_0"]["scan"].max() <= np.float32(sc.robots[0].lidar.range_max)
    env.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_never_sees_itself_during_an_episode(seed):
    from dkcf_env.world.policies import make_explorers

    env = dkcf_env.parallel_env("paper", max_cycles=300)
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    pols = make_explorers(env)
    while env.agents:
        obs, *_ = env.step({a: pols[a](obs[a]) for a in env.agents})
        for i, lidar in enumerate(u.lidars):
            _, geoms = lidar.cast(u.data)
            assert not np.isin(geoms, u.scene.robot_geoms[i]).any()
    env.close()


def test_bank_matches_single_lidars_and_keeps_noise_per_robot():
    from dkcf_env.world.lidar import LidarBank

    specs = [LidarSpec(range_max=3.0, noise_std=0.02, dropout=0.1),
             LidarSpec(range_max=6.0, range_min=0.3, noise_std=0.0, dropout=0.0)]
    robots = [RobotSpec(name="a", start=(-1.0, 0.5, 0.2), lidar=specs[0]),
              RobotSpec(name="b", start=(2.0, -1.0, 2.5), lidar=specs[1])]
    scene, data, singles = _world(robots)
    bank = LidarBank(scene.model, scene.lidar_site, scene.robot_body, specs)
    ranges, geoms = bank.cast(data)
    for i, single in enumerate(singles):
        r1, g1 = single.cast(data)
        np.testing.assert_array_equal(ranges[i], r1)
        np.testing.assert_array_equal(geoms[i], g1)
    bank.reset([np.random.default_rng(1), np.random.default_rng(2)])
    singles[0].reset(np.random.default_rng(1))
    for _ in range(NOISE_CHUNK + 3):  # across a noise refill
        noisy, _ = bank.scan(data)
        np.testing.assert_array_equal(noisy[0], singles[0].scan(data)[0])
        np.testing.assert_array_equal(noisy[1], bank.cast(data)[0][1].astype(np.float32))
    with pytest.raises(ValueError, match="n_beams"):
        LidarBank(scene.model, scene.lidar_site, scene.robot_body,
                  [specs[0], LidarSpec(n_beams=90)])


def test_ray_directions_are_the_rotated_beams_with_one_rounding_per_product():
    """Each component is fma(lb, +-s, la * c) (the exact rational value rounded once), within
    an ulp of the rotation, for many headings."""
    from fractions import Fraction

    from dkcf_env.world.lidar import _ray_directions

    rng = np.random.default_rng(0)
    ang = beam_angles(LidarSpec(n_beams=36))
    local = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    yaw = rng.uniform(-math.pi, math.pi, 8)
    cs = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    vec = np.zeros((8, 36, 3))
    _ray_directions(local, cs, vec)
    for i in range(8):
        c, s = cs[i]
        for j in range(36):
            la, lb = local[j]
            assert vec[i, j, 0] == float(Fraction(lb) * Fraction(-s) + Fraction(la * c))
            assert vec[i, j, 1] == float(Fraction(lb) * Fraction(c) + Fraction(la * s))
    world = ang[None, :] + yaw[:, None]
    np.testing.assert_allclose(vec[:, :, 0], np.cos(world), atol=1e-15)
    np.testing.assert_allclose(vec[:, :, 1], np.sin(world), atol=1e-15)
    assert np.all(vec[:, :, 2] == 0.0)


def test_hit_classification_and_noise_kernel():
    """Misses (-1, beyond the cutoff) read range_max with geom -1, short hits range_min; the
    noisy float32 ranges are clip(float32(d) + noise) except on misses and dropouts."""
    from dkcf_env.world.lidar import _clean_hits, _noisy_ranges

    rmin, rmax = np.array([0.1, 0.2]), np.array([5.0, 8.0])
    dist = np.array([[-1.0, 0.05, 2.0, 5.0, 5.5, 0.0], [-1.0, 0.1, 7.9, 8.0, 8.1, 3.0]])
    geom = np.arange(12, dtype=np.int32).reshape(2, 6)
    d, g = dist.copy(), geom.copy()
    miss = _clean_hits(d, g, rmin, rmax)
    want_miss = (dist < 0) | (dist > rmax[:, None])
    np.testing.assert_array_equal(miss, want_miss)
    np.testing.assert_array_equal(g, np.where(want_miss, -1, geom))
    np.testing.assert_array_equal(
        d, np.maximum(np.where(want_miss, rmax[:, None], dist), rmin[:, None]))
    noise = np.random.default_rng(0).normal(0, 0.3, (2, 3, 6)).astype(np.float32)
    dropped = np.zeros((2, 3, 6), bool)
    dropped[1, 1, 5] = True
    d2, g2 = dist.copy(), geom.copy()
    out = _noisy_ranges(d2, g2, rmin, rmax, rmin.astype(np.float32), rmax.astype(np.float32),
                        noise, dropped, 1)
    r32, R32 = rmin.astype(np.float32)[:, None], rmax.astype(np.float32)[:, None]
    want = np.minimum(np.maximum(d.astype(np.float32) + noise[:, 1], r32), R32)
    want = np.where(want_miss | dropped[:, 1], R32, want)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(g2, g)


def test_noise_is_the_documented_stream_across_refills():
    """Scan k of a bank is the noise-free cast plus chunk (k // NOISE_CHUNK)'s row of
    ``standard_normal((NOISE_CHUNK, n), float32) * noise_std`` and dropouts
    ``random((NOISE_CHUNK, n), float32) < dropout``, drawn per robot in that order."""
    from dkcf_env.world.lidar import LidarBank

    specs = [LidarSpec(range_max=4.0, noise_std=0.03, dropout=0.15),
             LidarSpec(range_max=6.0, range_min=0.2, noise_std=0.01, dropout=0.05)]
    robots = [RobotSpec(name="a", start=(-1.0, 0.5, 0.2), lidar=specs[0]),
              RobotSpec(name="b", start=(2.0, -1.0, 2.5), lidar=specs[1])]
    scene, data, _ = _world(robots)
    bank = LidarBank(scene.model, scene.lidar_site, scene.robot_body, specs)
    truth = bank.cast(data)[0].astype(np.float32)
    bank.reset([np.random.default_rng(21), np.random.default_rng(22)])
    refs = [np.random.default_rng(21), np.random.default_rng(22)]
    n = specs[0].n_beams
    for chunk in range(3):
        want = []
        for spec, rng in zip(specs, refs):
            noise = rng.standard_normal((NOISE_CHUNK, n), dtype=np.float32) * spec.noise_std
            drop = rng.random((NOISE_CHUNK, n), dtype=np.float32) < spec.dropout
            want.append((noise, drop))
        for k in range(NOISE_CHUNK):
            got, _ = bank.scan(data)
            for i, spec in enumerate(specs):
                noise, drop = want[i]
                lo, hi = np.float32(spec.range_min), np.float32(spec.range_max)
                r = np.minimum(np.maximum(truth[i] + noise[k], lo), hi)
                r = np.where(drop[k] | (truth[i] == hi), hi, r)
                np.testing.assert_array_equal(got[i], r, err_msg=f"chunk {chunk} scan {k}")
