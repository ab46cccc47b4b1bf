"""Top-down rgb_array frames and overlays."""

from __future__ import annotations

import numpy as np
import pytest

import dkcf_env
from dkcf_env.world.render import draw_points, write_video
from dkcf_env.world.scene import OBJECT_COLOR, ROBOT_COLORS


@pytest.fixture(scope="module")
def rendered():
    env = dkcf_env.parallel_env("paper", render_mode="rgb_array")
    _, infos = env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, infos = env.step({a: np.array([0.3, 0.3]) for a in env.agents})
    frame = env.render()
    yield env, frame, infos
    env.close()


def _near(frame, px, radius):
    col, row = np.round(px).astype(int)
    return frame[row - radius:row + radius + 1, col - radius:col + radius + 1].reshape(-1, 3)


def _like(pixels, rgba, tol=60):
    target = np.array(rgba[:3]) * 255.0
    return np.abs(pixels.astype(float) - target).max(axis=1) < tol


def test_frame_shape_dtype_and_content(rendered):
    _, frame, _ = rendered
    assert frame.shape == (640, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 10


def test_robots_and_objects_are_where_the_truth_says(rendered):
    env, frame, infos = rendered
    r = env.unwrapped.renderer
    rows, cols = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    for i, a in enumerate(env.possible_agents):
        pose = infos[a]["true_pose"]
        c = r.world_to_pixel(pose[:2])
        dist_m = np.hypot(cols - c[0], rows - c[1]) * r.metres_per_pixel
        colored = _like(frame.reshape(-1, 3), ROBOT_COLORS[i]).reshape(dist_m.shape)
        # the chassis (radius 0.14 m) shows in the robot's colour around the lidar housing ...
        ring = (dist_m > 0.08) & (dist_m < 0.12)
        assert colored[ring].mean() > 0.7, a
        # ... and that colour appears nowhere else
        assert not colored[dist_m > 0.2].any(), a
    for p in infos["robot_0"]["objects"]["pos"]:
        assert _like(_near(frame, r.world_to_pixel(p), 2), OBJECT_COLOR).all()


def test_render_without_mode_returns_none():
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=0)
    assert env.render() is None


def test_overlays_land_on_the_world_positions(rendered):
    env, frame, _ = rendered
    r = env.unwrapped.renderer
    canvas = frame.copy()
    xy = np.array([[1.0, -2.0], [-3.0, 3.5]])
    r.overlay_points(canvas, xy, (0.0, 1.0, 0.0), radius=3)
    for p in r.world_to_pixel(xy):
        assert np.all(_near(canvas, p, 2) == [0, 255, 0])
    # a 2-sigma circle of std 0.25 m has a 0.5 m radius
    ring = frame.copy()
    r.overlay_ellipses(ring, xy[:1], np.eye(2)[None] * 0.25 ** 2, (0.0, 0.0, 1.0))
    changed = np.argwhere(np.any(ring != frame, axis=2))
    centre = r.world_to_pixel(xy[0])
    dist_m = np.hypot(changed[:, 1] - centre[0], changed[:, 0] - centre[1]) * r.metres_per_pixel
    assert len(changed) > 50 and np.all(np.abs(dist_m - 0.5) < 3 * r.metres_per_pixel)
    line = frame.copy()
    r.overlay_polyline(line, np.array([[-4.0, 0.0], [4.0, 0.0]]), (1.0, 1.0, 0.0))
    row = round(r.world_to_pixel([0.0, 0.0])[1])
    assert (np.all(line[row] == [255, 255, 0], axis=1)).sum() >= 0.75 * (8.0 / r.metres_per_pixel)


def test_draw_points_clips_at_the_border_and_video_writes(tmp_path):
    img = np.zeros((20, 30, 3), np.uint8)
    draw_points(img, np.array([[-5.0, -5.0], [29.0, 19.0]]), (255, 0, 0), radius=3)
    assert img[19, 29, 0] == 255 and img[0, 0, 0] == 0
    for name in ("v.gif", "v.mp4"):
        path = write_video([np.full((32, 32, 3), k * 20, np.uint8) for k in range(5)],
                           tmp_path / name, fps=10)
        assert path.stat().st_size > 0
