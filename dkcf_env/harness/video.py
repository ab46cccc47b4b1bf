"""Episode videos: top-down MuJoCo frames with every robot's tracks drawn over them."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dkcf_env.harness import plots
from dkcf_env.harness.rollout import EpisodeResult, run_episode
from dkcf_env.world.render import write_video


def overlaid_frames(result: EpisodeResult, view: str = "global") -> list[np.ndarray]:
    """The captured frames of ``result`` with truth, robots and ``view`` tracks overlaid.

    Returns one (H, W, 3) uint8 image per captured frame, in frame order.
    """
    if not result.frames:
        raise ValueError("overlaid_frames: the episode captured no frames (pass capture=...)")
    out = []
    for k in sorted(result.frames):
        fig = plots.scene_frame_figure(result.frames[k], result.world_to_pixel, result.recording,
                                       k, view=view)  # fmt: skip
        fig.canvas.draw()
        out.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    return out


def write_episode_video(
    path: str | os.PathLike,
    scenario: str = "paper",
    variant: str = "dkcf-adaptive",
    seed: int = 0,
    seconds: float | None = 20.0,
    every: int = 1,
    view: str = "global",
    overrides: Mapping[str, Any] | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
) -> Path:
    """Simulate one episode and write it as a video with track overlays to ``path``.

    ``every``: render every k-th control period (the video plays at control rate / every, so it
    runs in real time). ``path`` ending in ``.mp4`` needs an ffmpeg encoder (imageio-ffmpeg);
    when none is available the video is written as ``.gif`` beside it instead, and that path is
    returned. ``overrides`` (scenario) and ``agent_overrides`` (variant parts) are dotted
    paths, as :func:`dkcf_env.harness.rollout.run_episode` takes them.
    """
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"write_episode_video: every must be a positive int, got {every!r}")
    res = run_episode(scenario, variant, seed=seed, seconds=seconds, overrides=overrides,
                      agent_overrides=agent_overrides,
                      capture=lambda k, n: k % every == 0 or k == n - 1)  # fmt: skip
    fps = 1.0 / (res.recording.dt * every)
    frames = overlaid_frames(res, view)
    path = Path(path)
    if path.suffix.lower() == ".mp4" and not _has_ffmpeg():
        path = path.with_suffix(".gif")
    return write_video(frames, path, fps)


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return False
