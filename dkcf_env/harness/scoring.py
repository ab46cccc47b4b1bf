"""Scoring a :class:`dkcf_env.harness.recording.Recording`: one row of metrics per (robot, view).

:func:`score` builds each robot's ground truth (:func:`ground_truth`), removes the tracks that sit
on teammate robots (distractors, see :class:`~dkcf_env.harness.metrics.ScoreOptions`) and applies
:func:`dkcf_env.harness.metrics.score_sequence` to every track log of the recording.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from dkcf_env.harness.metrics import GT_SETS, ScoreOptions, score_sequence

__all__ = ["ScoreOptions", "ground_truth", "score"]


def ground_truth(recording, agent: str, gt_set: str = "all"):
    """Ground truth of ``recording`` in long format for scoring robot ``agent``.

    Returns ``(frame (G,), ids (G,), pos (G, 2))`` in world coordinates, frame-major, object
    order within a frame as in ``recording.object_ids``. ``gt_set`` as in :class:`ScoreOptions`.
    Objects with a non-finite position at a frame are taken as absent there.
    """
    pos = np.asarray(recording.object_pos, np.float64)
    present = np.all(np.isfinite(pos), axis=-1)
    if gt_set == "robot":
        present &= np.asarray(recording.visible, bool)[:, recording.agents.index(agent)]
    elif gt_set == "team":
        present &= np.asarray(recording.visible, bool).any(axis=1)
    elif gt_set != "all":
        raise ValueError(f"gt_set must be one of {GT_SETS}, got {gt_set!r}")
    f, m = np.nonzero(present)
    return f, np.asarray(recording.object_ids, np.int64)[m], pos[f, m]


def _not_distractor(recording, agent: str, frame, pos, o: ScoreOptions, others=None) -> np.ndarray:
    """(K,) bool: track rows kept for scoring; False for rows on a teammate robot (within
    ``o.robot_ignore_radius`` of another robot's true position) that are not within
    ``o.threshold`` of any object (see :class:`ScoreOptions`). ``others`` (T, R - 1, 2), the
    teammates' true positions, may be passed in when already computed."""
    n = len(frame)
    if o.robot_ignore_radius <= 0 or n == 0 or len(recording.agents) < 2:
        return np.ones(n, bool)
    if others is None:
        others = _teammates(recording, agent)
    px, py = pos[:, 0], pos[:, 1]
    # min over partners of sqrt(dx^2 + dy^2) == sqrt of the min (sqrt is monotonic), the same
    # floats as np.linalg.norm; np.minimum propagates nan like .min().
    d2 = _min_sq_dist(px, py, others, frame)
    cand = np.flatnonzero(np.sqrt(d2) <= o.robot_ignore_radius)
    on_robot = np.zeros(n, bool)
    if len(cand):
        obj = np.asarray(recording.object_pos, np.float64)
        hit = np.ones(len(cand), bool)
        if obj.shape[1]:
            d_obj = np.sqrt(_min_sq_dist(px[cand], py[cand], obj, frame[cand]))
            hit = d_obj > o.threshold
        on_robot[cand[hit]] = True
    return ~on_robot


def _teammates(recording, agent: str) -> np.ndarray:
    """(T, R - 1, 2) true positions of the robots other than ``agent``."""
    me = recording.agent_index(agent)
    return np.delete(np.asarray(recording.true_pose, np.float64)[:, :, :2], me, axis=1)


def _min_sq_dist(px, py, pts, frame) -> np.ndarray:
    """(K,) min over j of (px - pts[frame, j, 0])^2 + (py - pts[frame, j, 1])^2 (nan if any is)."""
    best = None
    for j in range(pts.shape[1]):
        dx = px - pts[:, j, 0].take(frame)
        dy = py - pts[:, j, 1].take(frame)
        d2 = dx * dx + dy * dy
        best = d2 if best is None else np.minimum(best, d2)
    return best


def score(recording, options: ScoreOptions | None = None, **overrides) -> list[dict]:
    """One row of metrics per (robot, view) of a recording, robots in ``recording.agents`` order.

    Tracks are scored as the robot believes them: their map-frame positions are compared with the
    world-frame truth directly (map and world coincide at t = 0), so localisation drift costs the
    robot. ``overrides`` replace fields of ``options`` (e.g. ``threshold=0.5, gt_set="robot"``).
    Tracks on teammate robots are distractors (removed, counted in ``n_ignored``), see
    :class:`ScoreOptions`. Each row has ``robot``, ``view``, ``threshold``, ``gt_set``,
    ``n_ignored`` and the keys of :func:`score_sequence`. A (robot, view) absent from ``recording.tracks`` raises ValueError.
    """
    base = options or ScoreOptions()
    unknown = set(overrides) - {f.name for f in fields(ScoreOptions)}
    if unknown:
        raise ValueError(f"score: unknown option(s) {sorted(unknown)}")
    o = replace(base, **overrides)
    n_frames = len(recording.t)
    rows = []
    gt = None
    for agent in recording.agents:
        if gt is None or o.gt_set == "robot":  # "all" and "team" do not depend on the robot
            gt = ground_truth(recording, agent, o.gt_set)
        gf, gi, gp = gt
        others = _teammates(recording, agent) if len(recording.agents) > 1 else None
        for view in o.views:
            log = recording.tracks.get((agent, view))
            if log is None:
                raise ValueError(f"score: recording has no {view!r} tracks for {agent!r}")
            res = _score_log(recording, agent, view, log, gf, gi, gp, n_frames, o, others)
            rows.append({"robot": agent, "view": view, "threshold": o.threshold,
                         "gt_set": o.gt_set, **res})  # fmt: skip
    return rows


def _score_log(recording, agent, view, log, gf, gi, gp, n_frames, o, others) -> dict:
    """``n_ignored`` and the :func:`score_sequence` keys of one (robot, view) track log."""
    frame, ids = log.frame, log.ids
    x = np.asarray(log.x, np.float64)
    P = np.asarray(log.P, np.float64)
    pos = x[:, 0::2]  # [x, y] of the [x, vx, y, vy] state (a view)
    cov = P[:, 0::2, 0::2]
    keep = _not_distractor(recording, agent, frame, pos, o, others)
    n_ignored = int(len(keep) - np.count_nonzero(keep))
    if n_ignored:
        i = np.flatnonzero(keep)
        frame, ids = np.asarray(frame).take(i), np.asarray(ids).take(i)
        pos, cov = x.take(i, axis=0)[:, 0::2], P.take(i, axis=0)[:, 0::2, 0::2]
    res = {"n_ignored": n_ignored}
    try:
        res.update(score_sequence(gf, gi, gp, frame, ids, pos, n_frames, hyp_cov=cov, options=o))
    except ValueError as exc:
        raise ValueError(f"score: {agent} {view} tracks: {exc}") from exc
    return res
