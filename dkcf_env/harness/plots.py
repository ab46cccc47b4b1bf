"""The paper's figures as PNG files, drawn with matplotlib's Agg canvas (no pyplot, no display).

Every figure has a ``*_figure(...) -> Figure`` function that builds it (tests and notebooks
inspect it) and a writer ``name(..., path) -> Path`` that saves it as PNG at exactly ``path``.

Frames: tracks live in each robot's map frame, which coincides with the world frame at t = 0;
like the metrics, the figures draw them as they are ("world coordinates as the robot believes
them"), so a robot's localisation drift is visible as an offset between dashed and solid lines.

Artists carry a ``gid`` naming what they show (``truth:<object id>``, ``track:<track id>``,
``robot:<agent>``, ``error:<object id>``, ``median:<variant>:<robot>:<view>``, ...), so what a
figure shows can be checked against the data it was given.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon, Rectangle
from scipy.optimize import linear_sum_assignment

from dkcf_env.harness.metrics import DEFAULT_THRESHOLD
from dkcf_env.harness.plots_style import (
    OBSTACLE_COLOR,
    OBSTACLE_EDGE,
    PALETTE,
    ROBOT_PALETTE,
    UNASSIGNED_COLOR,
    WALL_COLOR,
    natural_key,
    new_figure,
    object_colors,
    robot_colors,
    save_png,
)
from dkcf_env.harness.plots_sweep import metric_boxplot, metric_boxplot_figure, mota_boxplot

__all__ = [
    "PALETTE", "ROBOT_PALETTE", "UNASSIGNED_COLOR", "VIEWS", "assign_tracks", "error_over_time",
    "error_over_time_figure", "metric_boxplot", "metric_boxplot_figure", "mota_boxplot",
    "nearest_errors", "object_colors", "overlay_array", "overlay_figure", "position_errors",
    "robot_colors", "save_png", "scene_frame", "scene_frame_figure", "tracks_vs_truth",
    "tracks_vs_truth_figure", "world_to_pixel_fn",
]  # fmt: skip

VIEWS = ("local", "global")
_new_figure = new_figure  # the old private names
_natural_key = natural_key


def _agents_views(recording, agents, views) -> list[tuple[str, str]]:
    agents = list(recording.agents) if agents is None else list(agents)
    for a in agents:
        recording.agent_index(a)  # ValueError naming an unknown agent
    pairs = [(a, v) for a in agents for v in views if (a, v) in recording.tracks]
    if not pairs:
        raise ValueError(
            f"plots: the recording has no tracks for agents {agents} and views {list(views)}"
        )
    return pairs


def _robot_color(recording) -> dict[str, str]:
    return dict(zip(recording.agents, robot_colors(len(recording.agents))))

# ---------------------------------------------------------------------------- assignment
def _frame_slices(frames: np.ndarray, n_frames: int) -> np.ndarray:
    """(T + 1,) offsets: rows of frame k are ``bounds[k]:bounds[k+1]`` (frames non-decreasing)."""
    return np.searchsorted(frames, np.arange(n_frames + 1))


def assign_tracks(
    recording, agent: str, view: str, gate: float = DEFAULT_THRESHOLD
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame one-to-one assignment of tracks to ground-truth objects.

    At every frame the tracks of (``agent``, ``view``) are matched to all objects by the
    Hungarian algorithm on Euclidean distance (track position as the robot believes it vs the
    object's world position): the most pairs within the gate, and among those the least total
    distance; pairs farther than ``gate`` metres (default: the metrics' match threshold) are left
    unmatched.

    Returns:
        track_of: (T, M) int64, the matched track id of object m at frame k, or -1.
        error: (T, M) float64, the distance to that track (m), NaN when unmatched.
    """
    if not gate > 0:
        raise ValueError(f"assign_tracks: gate must be > 0, got {gate!r}")
    log = recording.tracks[(agent, view)]
    T, M = recording.object_pos.shape[:2]
    track_of = np.full((T, M), -1, np.int64)
    error = np.full((T, M), np.nan)
    bounds = _frame_slices(log.frame, T)
    pos = log.x[:, [0, 2]]
    for k in np.flatnonzero(np.diff(bounds)):
        lo, hi = bounds[k], bounds[k + 1]
        d = np.linalg.norm(recording.object_pos[k][:, None, :] - pos[None, lo:hi], axis=-1)
        # Out-of-gate pairs cost more than any set of in-gate pairs, so the solver maximises
        # the number of in-gate pairs first, then minimises their total distance.
        cost = np.where(d <= gate, d, gate * (min(d.shape) + 1.0))
        rows, cols = linear_sum_assignment(cost)
        ok = d[rows, cols] <= gate
        track_of[k, rows[ok]] = log.ids[lo + cols[ok]]
        error[k, rows[ok]] = d[rows[ok], cols[ok]]
    return track_of, error


def nearest_errors(recording, agent: str, view: str) -> np.ndarray:
    """(T, M) distance from each object to the nearest track of (agent, view); NaN if none."""
    log = recording.tracks[(agent, view)]
    T, M = recording.object_pos.shape[:2]
    out = np.full((T, M), np.nan)
    if len(log.frame) == 0:
        return out
    d = np.linalg.norm(recording.object_pos[log.frame] - log.x[:, None, [0, 2]], axis=-1)  # (K, M)
    np.fmin.at(out, log.frame, d)
    return out


def position_errors(
    recording, agent: str, view: str, method: str = "assigned", gate: float = DEFAULT_THRESHOLD
) -> np.ndarray:
    """(T, M) position error of each object over time for one robot and view (m).

    ``method="assigned"``: distance to the track assigned by :func:`assign_tracks` (NaN when
    no track within ``gate``); ``"nearest"``: distance to the nearest track, no gate.
    """
    if method == "assigned":
        return assign_tracks(recording, agent, view, gate)[1]
    if method == "nearest":
        return nearest_errors(recording, agent, view)
    raise ValueError(f"position_errors: method must be 'assigned' or 'nearest', got {method!r}")


def _majority_object(recording, agent, view, gate) -> dict[int, int]:
    """Track id -> index of the object it was assigned to most often (tracks never assigned: absent)."""
    track_of, _ = assign_tracks(recording, agent, view, gate)
    k, m = np.nonzero(track_of >= 0)
    if len(k) == 0:
        return {}
    pairs, counts = np.unique(np.stack([track_of[k, m], m], axis=1), axis=0, return_counts=True)
    out: dict[int, int] = {}
    best: dict[int, int] = {}
    for (tid, obj), c in zip(pairs.tolist(), counts.tolist()):
        if c > best.get(tid, 0):
            best[tid], out[tid] = c, obj
    return out


def _track_polylines(log) -> list[tuple[int, np.ndarray]]:
    """``[(track id, (n, 2) xy with NaN rows at frame gaps)]`` sorted by id."""
    if len(log.frame) == 0:
        return []
    order = np.lexsort((log.frame, log.ids))
    ids, frames, xy = log.ids[order], log.frame[order], log.x[order][:, [0, 2]]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    out = []
    for lo, hi in zip(starts, np.r_[starts[1:], len(ids)]):
        f, p = frames[lo:hi], xy[lo:hi]
        gaps = np.flatnonzero(np.diff(f) > 1) + 1
        if len(gaps):
            p = np.insert(p, gaps, np.nan, axis=0)
        out.append((int(ids[lo]), p))
    return out


# ---------------------------------------------------------------------------- tracks vs truth
def _draw_arena(ax, scenario: Mapping[str, Any]) -> bool:
    """Walls, boxes and pillars of a scenario's plain data (``Recording.scenario``) as patches
    under everything else; False (nothing drawn) when the data has no arena."""
    arena = scenario.get("arena") if isinstance(scenario, Mapping) else None
    if not isinstance(arena, Mapping) or "size" not in arena:
        return False
    w, h = (float(v) for v in arena["size"])
    th = float(arena.get("wall_thickness", 0.1))
    style = {"facecolor": WALL_COLOR, "edgecolor": "none", "zorder": 0.6}
    for i, (x0, y0, dx, dy) in enumerate([
        (-w / 2 - th, -h / 2 - th, w + 2 * th, th), (-w / 2 - th, h / 2, w + 2 * th, th),
        (-w / 2 - th, -h / 2, th, h), (w / 2, -h / 2, th, h),
    ]):  # fmt: skip
        ax.add_patch(Rectangle((x0, y0), dx, dy, gid=f"wall:{i}", **style))
    style = {"facecolor": OBSTACLE_COLOR, "edgecolor": OBSTACLE_EDGE, "lw": 0.8, "zorder": 0.6}
    for i, box in enumerate(arena.get("boxes") or ()):
        (cx, cy), (hx, hy), yaw = box["center"], box["half_size"], float(box.get("yaw", 0.0))
        c, s = math.cos(yaw), math.sin(yaw)
        corners = [(cx + c * a - s * b, cy + s * a + c * b)
                   for a, b in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]  # fmt: skip
        ax.add_patch(Polygon(corners, closed=True, gid=f"obstacle:box:{i}", **style))
    for i, cyl in enumerate(arena.get("cylinders") or ()):
        ax.add_patch(Circle(tuple(cyl["center"]), float(cyl["radius"]),
                            gid=f"obstacle:cylinder:{i}", **style))  # fmt: skip
    return True  # the patches count in the autoscaled limits, with every line


def tracks_vs_truth_figure(
    recording,
    agents: Sequence[str] | None = None,
    views: Sequence[str] = VIEWS,
    gate: float = DEFAULT_THRESHOLD,
    show_robots: bool = True,
    dpi: float = 100,
) -> Figure:
    """Estimated tracks (dashed) vs ground truth (solid) in the world/map frame (paper Fig. 1).

    One panel per (robot, view) present in the recording (rows: robots, columns: views; the
    panels of the figure's visible axes come in that order), every panel on the same x and y
    scale, in metres: the arena's walls and obstacles (from ``recording.scenario``, when it
    has them) at the bottom, then, with ``show_robots``, the panel robot's true path dotted in
    its colour, one solid line per object over the whole episode, and on top one dashed line
    per track id (coloured like the object it was assigned to most often, grey if never).
    Every panel has a legend (objects, track style, robot path, obstacles).
    """
    pairs = _agents_views(recording, agents, views)
    row_of = {a: i for i, a in enumerate(dict.fromkeys(a for a, _ in pairs))}
    col_of = {v: j for j, v in enumerate(v for v in views if any(v == w for _, w in pairs))}
    fig = new_figure(6.2 * len(col_of), 4.5 * len(row_of), dpi)
    axes = fig.subplots(len(row_of), len(col_of), squeeze=False, sharex=True, sharey=True)
    for ax in axes.flat:  # a panel without tracks stays hidden
        ax.set_visible(False)
    obj_color = object_colors(len(recording.object_ids))
    rob_color = _robot_color(recording)
    for agent, view in pairs:
        ax = axes[row_of[agent], col_of[view]]
        ax.set_visible(True)
        has_arena = _draw_arena(ax, recording.scenario)
        handles = []
        if show_robots:
            xy = recording.true_pose[:, recording.agent_index(agent), :2]
            (h,) = ax.plot(xy[:, 0], xy[:, 1], ":", lw=1.4, color=rob_color[agent], zorder=1.0,
                           gid=f"robot:{agent}", label=f"{agent} path (true)")  # fmt: skip
            handles.append(h)
        for m, oid in enumerate(recording.object_ids.tolist()):
            xy = recording.object_pos[:, m]
            (h,) = ax.plot(xy[:, 0], xy[:, 1], "-", lw=2.0, alpha=0.6, color=obj_color[m],
                           zorder=2.0, gid=f"truth:{oid}", label=f"object {oid}")  # fmt: skip
            handles.append(h)
        owner = _majority_object(recording, agent, view, gate)
        unassigned = False
        for tid, xy in _track_polylines(recording.tracks[(agent, view)]):
            m = owner.get(tid)
            unassigned |= m is None
            color = UNASSIGNED_COLOR if m is None else obj_color[m]
            ax.plot(xy[:, 0], xy[:, 1], "--", lw=1.2, color=color, zorder=3.0, gid=f"track:{tid}")
        handles.append(Line2D([], [], ls="--", lw=1.2, color="k", label="track (object colour)"))
        if unassigned:
            handles.append(Line2D([], [], ls="--", lw=1.2, color=UNASSIGNED_COLOR,
                                  label="track, no object"))  # fmt: skip
        if has_arena:
            handles.append(Rectangle((0, 0), 1, 1, facecolor=OBSTACLE_COLOR,
                                     edgecolor=OBSTACLE_EDGE, label="obstacle / wall"))  # fmt: skip
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
                  borderaxespad=0.0, frameon=False)  # fmt: skip
        ax.set_title(f"{agent} ({view})")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("x (m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("y (m)")
    fig.suptitle(
        f"{recording.variant}, seed {recording.seed}: tracks (dashed) vs ground truth (solid)"
    )
    fig.subplots_adjust(left=0.07, right=0.84, wspace=0.5, bottom=0.08, top=0.9)
    return fig


def tracks_vs_truth(recording, path: str | os.PathLike, **kwargs: Any) -> Path:
    """Write :func:`tracks_vs_truth_figure` as PNG to ``path``; returns ``path``."""
    return save_png(tracks_vs_truth_figure(recording, **kwargs), path)


# ---------------------------------------------------------------------------- error vs time
def error_over_time_figure(
    recording,
    agents: Sequence[str] | None = None,
    views: Sequence[str] = VIEWS,
    method: str = "assigned",
    gate: float = DEFAULT_THRESHOLD,
    dpi: float = 100,
) -> Figure:
    """Position error over time per object (paper Fig. 2): one panel per (robot, view).

    One line per object (:func:`position_errors`), coloured as in :func:`tracks_vs_truth`;
    gaps where no track is assigned. The panels share their time and error axes, and each
    has a legend naming the objects.
    """
    pairs = _agents_views(recording, agents, views)
    fig = new_figure(9.2, 2.4 * len(pairs) + 0.6, dpi)
    axes = fig.subplots(len(pairs), 1, squeeze=False, sharex=True, sharey=True)[:, 0]
    obj_color = object_colors(len(recording.object_ids))
    for ax, (agent, view) in zip(axes, pairs):
        err = position_errors(recording, agent, view, method=method, gate=gate)
        for m, oid in enumerate(recording.object_ids.tolist()):
            ax.plot(recording.t, err[:, m], lw=1.0, color=obj_color[m],
                    label=f"object {oid}", gid=f"error:{oid}")  # fmt: skip
        ax.set_ylabel("error (m)")
        ax.set_title(f"{agent} ({view})", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False,
                  borderaxespad=0.0)  # fmt: skip
    axes[0].set_ylim(bottom=0.0)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{recording.variant}, seed {recording.seed}: position error ({method} track)")
    fig.subplots_adjust(left=0.09, right=0.84)
    return fig


def error_over_time(recording, path: str | os.PathLike, **kwargs: Any) -> Path:
    """Write :func:`error_over_time_figure` as PNG to ``path``; returns ``path``."""
    return save_png(error_over_time_figure(recording, **kwargs), path)


# ---------------------------------------------------------------------------- scene overlay
WorldToPixel = Callable[[np.ndarray], np.ndarray] | np.ndarray


def world_to_pixel_fn(world_to_pixel: WorldToPixel) -> Callable[[np.ndarray], np.ndarray]:
    """Normalise a world -> pixel mapping to a callable ``(n, 2) xy (m) -> (n, 2) (col, row)``.

    Accepts a callable (returned as is, e.g. the camera mapping of ``dkcf_env.world.render``) or an
    affine matrix, (2, 3) or (3, 3) acting on homogeneous ``[x, y, 1]``.
    """
    if callable(world_to_pixel):
        return world_to_pixel
    A = np.asarray(world_to_pixel, dtype=float)
    if A.shape not in ((2, 3), (3, 3)) or not np.all(np.isfinite(A)):
        raise ValueError(
            f"world_to_pixel must be callable or a finite (2,3)/(3,3) affine matrix, got shape "
            f"{A.shape}"
        )
    if A.shape == (3, 3) and not np.allclose(A[2], [0.0, 0.0, 1.0]):
        raise ValueError("world_to_pixel: a (3,3) matrix must be affine (last row [0, 0, 1])")
    A = A[:2]
    return lambda xy: np.asarray(xy, float) @ A[:, :2].T + A[:, 2]


def _ellipse(mean: np.ndarray, cov: np.ndarray, sigma: float, n: int = 48) -> np.ndarray:
    """(n + 1, 2) closed polygon of the ``sigma`` contour of N(mean, cov) (cov 2x2)."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    circle = np.stack([np.cos(a), np.sin(a)], axis=1)
    return mean + sigma * (circle * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def overlay_figure(
    rgb: np.ndarray,
    world_to_pixel: WorldToPixel,
    tracks: Mapping[str, Any],
    objects: np.ndarray | None = None,
    robots: Mapping[str, np.ndarray] | None = None,
    sigma: float = 2.0,
    dpi: float = 100,
    time: float | None = None,
    scale_bar: bool = True,
    legend: bool = True,
) -> Figure:
    """A top-down frame with truth and tracks drawn on it, at the frame's exact pixel size.

    Args:
        rgb: (H, W, 3) or (H, W, 4) uint8 image (e.g. a ``dkcf_env.world.render`` frame).
        world_to_pixel: see :func:`world_to_pixel_fn`; pixel (col, row) with row 0 at the top.
        tracks: ``{agent: TrackSet}`` (anything with ``ids``, ``x (n,4)``, ``P (n,4,4)``), drawn
            as crosses with their ``sigma`` position-covariance ellipses, one colour per agent.
        objects: (M, 2) true object positions (world), drawn as open white circles outlined
            in black (visible on light and dark floors).
        robots: ``{agent: (3,) [x, y, yaw]}`` true poses, drawn as a dot and a heading stick.
        time: the frame's time (s), written in the top-left corner (None: not written).
        scale_bar: a bar of a round length in metres in the bottom-left corner.
        legend: a legend of the robots' colours and the truth marker, bottom right.

    Robots take :func:`robot_colors` in the order of ``robots`` then ``tracks`` (never red,
    the colour of the scene's objects).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.shape[0] < 2 or rgb.shape[1] < 2:
        raise ValueError(f"overlay: rgb must be an (H, W, 3|4) image, got shape {rgb.shape}")
    to_px = world_to_pixel_fn(world_to_pixel)
    H, W = rgb.shape[:2]
    fig = new_figure(W / dpi, H / dpi, dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.imshow(rgb, interpolation="nearest", origin="upper")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_axis_off()
    agent_names = list(dict.fromkeys([*(robots or {}), *tracks]))
    color = dict(zip(agent_names, robot_colors(len(agent_names))))
    marker_size = max(4.0, min(H, W) / 60)
    font = max(5.0, min(H, W) / 60)  # points
    halo = [patheffects.withStroke(linewidth=2.5, foreground="k")]
    if objects is not None and len(objects):
        uv = to_px(np.asarray(objects, float).reshape(-1, 2))
        (ring,) = ax.plot(uv[:, 0], uv[:, 1], "o", mfc="none", mec="w", mew=1.5,
                          ms=marker_size * 1.6, ls="none", gid="objects")  # fmt: skip
        ring.set_path_effects([patheffects.withStroke(linewidth=3.5, foreground="k")])
    for agent, pose in (robots or {}).items():
        pose = np.asarray(pose, float)
        tip = pose[:2] + 0.4 * np.array([np.cos(pose[2]), np.sin(pose[2])])
        uv = to_px(np.stack([pose[:2], tip]))
        ax.plot(uv[:, 0], uv[:, 1], "-", color=color[agent], lw=2, gid=f"robot:{agent}")
        ax.plot(uv[:1, 0], uv[:1, 1], "o", color=color[agent], ms=marker_size,
                gid=f"robot_dot:{agent}")  # fmt: skip
    for agent, ts in tracks.items():
        x = np.asarray(ts.x, float).reshape(-1, 4)
        if not len(x):
            continue
        P = np.asarray(ts.P, float).reshape(-1, 4, 4)[:, [0, 2]][:, :, [0, 2]]
        uv = to_px(x[:, [0, 2]])
        ax.plot(uv[:, 0], uv[:, 1], "x", color=color[agent], mew=2, ms=marker_size, ls="none",
                gid=f"tracks:{agent}")  # fmt: skip
        for tid, mean, cov in zip(np.asarray(ts.ids).tolist(), x[:, [0, 2]], P):
            e = to_px(_ellipse(mean, cov, sigma))
            ax.plot(e[:, 0], e[:, 1], "-", color=color[agent], lw=1, gid=f"ellipse:{agent}:{tid}")
    pad = 0.03 * min(H, W)
    if time is not None:
        ax.text(pad, pad, f"t = {time:.1f} s", color="w", fontsize=font * 1.2, ha="left",
                va="top", path_effects=halo, gid="timestamp")  # fmt: skip
    if scale_bar:
        _scale_bar(ax, to_px, W, H, pad, font, halo)
    if legend and agent_names:
        handles = [Line2D([], [], color=color[a], marker="x", mew=2, ms=marker_size, lw=1,
                          label=f"{a} (tracks, {sigma:g}\u03c3)") for a in agent_names]
        if objects is not None and len(objects):
            handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="k", mew=1.5,
                                  ms=marker_size * 1.2, label="object (truth)"))
        leg = ax.legend(handles=handles, loc="lower right", fontsize=font, framealpha=0.75,
                        borderaxespad=0.4, handlelength=1.5)
        leg.set_gid("legend")
    return fig


def _scale_bar(ax, to_px, W: int, H: int, pad: float, font: float, halo) -> None:
    """A bar of 1, 2 or 5 x 10^k metres (at most a fifth of the width), bottom left."""
    uv = to_px(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    px_per_m = float(np.mean(np.linalg.norm(uv[1:] - uv[0], axis=1)))
    if not (math.isfinite(px_per_m) and px_per_m > 0):
        return
    top = 0.2 * W / px_per_m
    k = math.floor(math.log10(top))
    length = max(m * 10.0**k for m in (1, 2, 5) if m * 10.0**k <= top)
    x0, y0 = pad, H - 1 - pad
    (bar,) = ax.plot([x0, x0 + length * px_per_m], [y0, y0], "-", color="w", lw=max(2.0, H / 200),
                     solid_capstyle="butt", gid=f"scale_bar:{length:g}")  # fmt: skip
    bar.set_path_effects([patheffects.withStroke(linewidth=max(2.0, H / 200) + 2, foreground="k")])
    ax.text(x0 + 0.5 * length * px_per_m, y0 - 0.01 * H, f"{length:g} m", color="w",
            fontsize=font, ha="center", va="bottom", path_effects=halo)  # fmt: skip


def overlay_array(rgb: np.ndarray, world_to_pixel: WorldToPixel, tracks, **kwargs) -> np.ndarray:
    """:func:`overlay_figure` rendered to an (H, W, 3) uint8 array (e.g. a video frame)."""
    fig = overlay_figure(rgb, world_to_pixel, tracks, **kwargs)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def scene_frame_figure(
    rgb: np.ndarray,
    world_to_pixel: WorldToPixel,
    recording,
    frame: int,
    view: str = "global",
    agents: Sequence[str] | None = None,
    **kwargs: Any,
) -> Figure:
    """:func:`overlay_figure` of one recorded frame: truth, true robot poses, and each robot's
    ``view`` tracks at ``frame`` (as the robot believes them)."""
    T = len(recording.t)
    if not (isinstance(frame, (int, np.integer)) and -T <= frame < T):
        raise ValueError(f"scene_frame: frame must be an int in [0, {T}), got {frame!r}")
    frame = int(frame) % T
    agents = list(recording.agents) if agents is None else list(agents)
    idx = {a: recording.agent_index(a) for a in agents}
    tracks = {
        a: recording.tracks[(a, view)].at(frame) for a in agents if (a, view) in recording.tracks
    }
    robots = {a: recording.true_pose[frame, i] for a, i in idx.items()}
    kwargs.setdefault("time", float(recording.t[frame]))
    return overlay_figure(
        rgb, world_to_pixel, tracks, objects=recording.object_pos[frame], robots=robots, **kwargs
    )


def scene_frame(
    rgb: np.ndarray,
    world_to_pixel: WorldToPixel,
    recording,
    frame: int,
    path: str | os.PathLike,
    **kwargs: Any,
) -> Path:
    """Write :func:`scene_frame_figure` as a PNG of the frame's pixel size to ``path``."""
    fig = scene_frame_figure(rgb, world_to_pixel, recording, frame, **kwargs)
    return save_png(fig, path, dpi=fig.dpi)
