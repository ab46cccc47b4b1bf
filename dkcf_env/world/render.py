"""Top-down pictures of the world, overlays of tracks on them, and videos.

Frames come from ``mujoco.Renderer`` through the scene's orthographic camera ``"top"``, which
looks straight down at the arena centre, so world and pixel coordinates are related by one
scale and offset (:meth:`TopDownRenderer.world_to_pixel`). Overlays are drawn with numpy into
the (H, W, 3) uint8 frame: filled discs for points, outlines for covariance ellipses,
polylines for trajectories.

Headless OpenGL: MuJoCo picks its backend from ``MUJOCO_GL`` when it is first imported. This
module does not change it; set ``MUJOCO_GL=egl`` before importing mujoco (the tests do; on a
machine without a GPU, EGL runs on Mesa's software renderer), or ``MUJOCO_GL=osmesa`` where
only OSMesa is installed.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from dkcf_env.world.scene import GROUP_COLLISION, Scene

__all__ = ["TopDownRenderer", "draw_ellipses", "draw_points", "draw_polyline", "world_cov_to_pixel",
           "write_video"]


class TopDownRenderer:
    """Renders a :class:`~dkcf_env.world.scene.Scene` from its top-down camera.

    Args:
        scene: the compiled scene (its model must be the one of the MjData passed to render).
        width, height: frame size in pixels (at most the model's offscreen buffer, 1280).
    """

    def __init__(self, scene: Scene, width: int = 640, height: int = 640) -> None:
        model = scene.model
        for name, v, cap in (("width", width, model.vis.global_.offwidth),
                             ("height", height, model.vis.global_.offheight)):
            if not isinstance(v, int) or not 16 <= v <= cap:
                raise ValueError(f"{name} must be an int in [16, {cap}], got {v!r}")
        self.scene = scene
        self.width, self.height = width, height
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as e:  # noqa: BLE001 - any GL failure: say what to try
            backend = os.environ.get("MUJOCO_GL", "<unset>")
            raise RuntimeError(
                f"rendering needs a working OpenGL backend; MUJOCO_GL={backend} failed "
                f"({type(e).__name__}: {e}). Try MUJOCO_GL=egl (GPU or Mesa), "
                "MUJOCO_GL=osmesa (software; apt-get install libosmesa6) or MUJOCO_GL=glfw "
                "(a display), set before mujoco is first imported") from e
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 1
        self._option.geomgroup[GROUP_COLLISION] = 0  # wheel collision spheres: not visual
        self._option.sitegroup[:] = 0
        # Orthographic camera: fovy is the visible height in metres; the camera sits above
        # the world origin, so the image centre is (0, 0).
        self._m_per_px = float(model.cam_fovy[scene.camera]) / height
        self._center = np.array(model.cam_pos0[scene.camera][:2], dtype=float)

    @property
    def metres_per_pixel(self) -> float:
        return self._m_per_px

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """(…, 2) world (x, y) in m -> (…, 2) pixel (column, row) as floats (row 0 at top)."""
        xy = np.asarray(xy, dtype=float)
        col = 0.5 * self.width + (xy[..., 0] - self._center[0]) / self._m_per_px
        row = 0.5 * self.height - (xy[..., 1] - self._center[1]) / self._m_per_px
        return np.stack([col, row], axis=-1)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """A new (height, width, 3) uint8 RGB frame of ``data``'s current state."""
        self._renderer.update_scene(data, camera=self.scene.camera, scene_option=self._option)
        return self._renderer.render().copy()

    def overlay_points(self, frame: np.ndarray, xy: np.ndarray, color: Sequence[float],
                       radius: float = 4.0) -> np.ndarray:
        """Draw discs at world positions ``xy`` (k, 2) m into ``frame`` in place."""
        return draw_points(frame, self.world_to_pixel(np.reshape(xy, (-1, 2))), color, radius)

    def overlay_ellipses(self, frame: np.ndarray, xy: np.ndarray, cov: np.ndarray,
                         color: Sequence[float], n_sigma: float = 2.0) -> np.ndarray:
        """Draw ``n_sigma`` ellipses of world covariances ``cov`` (k, 2, 2) m^2 at ``xy``."""
        return draw_ellipses(frame, self.world_to_pixel(np.reshape(xy, (-1, 2))),
                             world_cov_to_pixel(cov, self._m_per_px), color, n_sigma)

    def overlay_polyline(self, frame: np.ndarray, xy: np.ndarray, color: Sequence[float],
                         width: float = 1.5) -> np.ndarray:
        """Draw the polyline through world positions ``xy`` (k, 2) m into ``frame``."""
        return draw_polyline(frame, self.world_to_pixel(np.reshape(xy, (-1, 2))), color, width)

    def close(self) -> None:
        """Release the OpenGL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _color(color: Sequence[float]) -> np.ndarray:
    c = np.asarray(color, dtype=float)
    if c.shape != (3,):
        raise ValueError(f"color must be (r, g, b), got {color!r}")
    if c.max() <= 1.0:  # floats in [0, 1]
        c = c * 255.0
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def draw_points(frame: np.ndarray, px: np.ndarray, color: Sequence[float],
                radius: float = 4.0) -> np.ndarray:
    """Draw filled discs of ``radius`` pixels at pixel positions ``px`` (k, 2) in place."""
    px = np.asarray(px, dtype=float).reshape(-1, 2)
    c = _color(color)
    h, w = frame.shape[:2]
    r = int(np.ceil(radius))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = dx * dx + dy * dy <= radius * radius
    for col, row in np.round(px).astype(int):
        rows, cols = row + dy[disc], col + dx[disc]
        ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        frame[rows[ok], cols[ok]] = c
    return frame


def draw_polyline(frame: np.ndarray, px: np.ndarray, color: Sequence[float],
                  width: float = 1.5) -> np.ndarray:
    """Draw the polyline through pixel positions ``px`` (k, 2) in place."""
    px = np.asarray(px, dtype=float).reshape(-1, 2)
    pts: list[np.ndarray] = []
    for a, b in itertools.pairwise(px):
        n = max(2, int(np.ceil(np.hypot(*(b - a)))) + 1)
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    if pts:
        draw_points(frame, np.concatenate(pts), color, radius=0.5 * width)
    return frame


def draw_ellipses(frame: np.ndarray, px: np.ndarray, cov_px: np.ndarray,
                  color: Sequence[float], n_sigma: float = 2.0,
                  width: float = 1.5) -> np.ndarray:
    """Draw the ``n_sigma`` outlines of 2D Gaussians in place.

    Args:
        px: (k, 2) centres in pixels.
        cov_px: (k, 2, 2) covariances in pixel units (see :func:`world_cov_to_pixel`).
    """
    px = np.asarray(px, dtype=float).reshape(-1, 2)
    cov_px = np.asarray(cov_px, dtype=float).reshape(-1, 2, 2)
    th = np.linspace(0.0, 2.0 * np.pi, 64)
    circle = np.stack([np.cos(th), np.sin(th)], axis=1)
    for c, S in zip(px, cov_px):
        vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
        axes = vecs * (n_sigma * np.sqrt(np.maximum(vals, 0.0)))
        draw_polyline(frame, c + circle @ axes.T, color, width)
    return frame


def world_cov_to_pixel(cov: np.ndarray, metres_per_pixel: float) -> np.ndarray:
    """(…, 2, 2) world covariances (m^2) -> pixel covariances (row axis flipped)."""
    flip = np.diag([1.0, -1.0]) / metres_per_pixel
    return flip @ np.asarray(cov, dtype=float) @ flip


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write (H, W, 3) uint8 RGB frames to ``path`` at ``fps`` frames per second; the format
    follows the suffix (.mp4 through imageio-ffmpeg, .gif through Pillow). Returns the path."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # GIF (Pillow) takes a per-frame duration in ms, video (ffmpeg) a frame rate.
    options = {"duration": 1000.0 / fps, "loop": 0} if path.suffix.lower() == ".gif" else {
        "fps": fps}
    with imageio.get_writer(path, **options) as writer:
        for f in frames:
            writer.append_data(np.asarray(f, dtype=np.uint8))
    return path
