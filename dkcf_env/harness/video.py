"""Episode videos: top-down MuJoCo frames with every robot's tracks drawn over them."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dkcf_env.harness import plots
from dkcf_env.harness.rollout import EpisodeResult, run_episode
from dkcf_env.world.render import write_video

#: What to install for ``.mp4`` videos (an ffmpeg encoder).
MP4_HINT = "writing .mp4 needs an ffmpeg encoder: pip install imageio-ffmpeg (or write a .gif)"


def overlaid_frames(result: EpisodeResult, view: str = "global",
                    progress: bool = False) -> list[np.ndarray]:
    """The captured frames of ``result`` with truth, robots and ``view`` tracks overlaid
    (``progress``: a tqdm bar on stderr).

    Returns one (H, W, 3) uint8 image per captured frame, in frame order.
    """
    if not result.frames:
        raise ValueError("overlaid_frames: the episode captured no frames (pass capture=...)")
    from tqdm.auto import tqdm

    out = []
    for k in tqdm(sorted(result.frames), desc="draw overlays", unit="frame", file=sys.stderr,
                  disable=not progress, dynamic_ncols=True):  # fmt: skip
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
    progress: bool = False,
) -> Path:
    """Simulate one episode and write it as a video with track overlays to ``path``.

    ``scenario``: a preset name or a :class:`~dkcf_env.world.scenario.Scenario`. ``every``:
    render every k-th control period (the video plays at control rate / every, so it runs in
    real time). The format follows the suffix: ``.gif``, or ``.mp4``, which needs an ffmpeg
    encoder (imageio-ffmpeg): without one, RuntimeError (:data:`MP4_HINT`) before anything is
    simulated. ``overrides`` (scenario) and ``agent_overrides`` (variant parts) are dotted
    paths, as :func:`dkcf_env.harness.rollout.run_episode` takes them. ``progress``: tqdm bars
    on stderr (the simulation, then the overlays).
    """
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"write_episode_video: every must be a positive int, got {every!r}")
    path = Path(path)
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"write_episode_video: expected a .mp4 or .gif path, got {str(path)!r}")
    if path.suffix.lower() == ".mp4" and not has_mp4_encoder():
        raise RuntimeError(f"write_episode_video: {MP4_HINT}")
    from tqdm.auto import tqdm

    bar = None

    def capture(k: int, n: int) -> bool:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=n, desc="simulate", unit="frame", file=sys.stderr,
                       disable=not progress, dynamic_ncols=True)  # fmt: skip
        bar.update(1)
        return k % every == 0 or k == n - 1

    try:
        res = run_episode(scenario, variant, seed=seed, seconds=seconds, overrides=overrides,
                          agent_overrides=agent_overrides, capture=capture)  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    fps = 1.0 / (res.recording.dt * every)
    frames = overlaid_frames(res, view, progress)
    return write_video(frames, path, fps)


def has_mp4_encoder() -> bool:
    """Whether ``.mp4`` can be written here (imageio-ffmpeg importable, with its ffmpeg)."""
    return _has_ffmpeg()


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return False
