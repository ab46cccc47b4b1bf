"""Speed of :func:`dkcf_env.harness.metrics.score` against py-motmetrics on one episode.

Not a test: it prints lines and returns the numbers. The episode is a real one from
``dkcf_env.harness.rollout.run_episode`` when that module can run (its simulation time is then measured
too), otherwise a synthetic :class:`~dkcf_env.harness.recording.Recording` of the same size (objects
reversing on straight segments, two drifting robots with occlusions, track drop-outs, id changes
and ghosts).
"""

from __future__ import annotations

import time

import numpy as np

from dkcf_env.harness import metrics
from dkcf_env.harness.recording import DetectionLog, Recording, TrackLog

_MM_METRICS = [
    "mota", "motp", "idf1", "idtp", "idfp", "idfn", "num_switches", "num_fragmentations",
    "mostly_tracked", "partially_tracked", "mostly_lost", "num_false_positives", "num_misses",
]


def synthetic_recording(
    seconds: float = 120.0, dt: float = 0.1, n_robots: int = 2, n_objects: int = 4, seed: int = 0
) -> Recording:
    """A Recording shaped like a paper-scenario episode, with genuine tracking errors.

    Objects shuttle along straight segments at 0.3-0.8 m/s in a 10 m x 10 m arena; robot n
    sees objects within 5 m of its (slowly moving) position; its tracks are the visible objects
    plus noise, a drift that grows with n, 10 % drop-outs, a new id after every gap, 3 % ghost
    tracks; its global tracks cover what the team sees.
    """
    rng = np.random.default_rng(seed)
    T = round(seconds / dt)
    t = np.arange(T) * dt
    a = rng.uniform(1, 9, (n_objects, 2))
    b = rng.uniform(1, 9, (n_objects, 2))
    speed = rng.uniform(0.3, 0.8, n_objects)
    length = np.linalg.norm(b - a, axis=1)
    phase = (t[:, None] * speed / length) % 2.0
    s = np.where(phase > 1.0, 2.0 - phase, phase)[..., None]
    obj = a + s * (b - a)
    obj_vel = np.gradient(obj, dt, axis=0)
    robot = rng.uniform(2, 8, (n_robots, 2)) + np.sin(t[:, None, None] / 20.0 + np.arange(2))
    visible = np.linalg.norm(obj[:, None] - robot[:, :, None], axis=-1) < 5.0
    agents = [f"robot_{n}" for n in range(n_robots)]
    tracks = {}
    next_id = 1
    for n, agent in enumerate(agents):
        drift = np.cumsum(rng.normal(0, 0.004 * (n + 1), (T, 2)), axis=0)
        for view, seen in (("local", visible[:, n]), ("global", visible.any(axis=1))):
            keep = seen & (rng.random((T, n_objects)) < 0.9)
            frame, ids, x, P = [], [], [], []
            current = np.full(n_objects, -1)
            for k in range(T):
                for m in range(n_objects):
                    if not keep[k, m]:
                        current[m] = -1
                        continue
                    if current[m] < 0:
                        current[m], next_id = next_id, next_id + 1
                    p = obj[k, m] + drift[k] + rng.normal(0, 0.08, 2)
                    frame.append(k)
                    ids.append(current[m])
                    x.append([p[0], obj_vel[k, m, 0], p[1], obj_vel[k, m, 1]])
                    P.append(np.diag([0.01, 0.05, 0.01, 0.05]))
                if rng.random() < 0.03:
                    frame.append(k)
                    ids.append(next_id)
                    next_id += 1
                    x.append([rng.uniform(0, 10), 0.0, rng.uniform(0, 10), 0.0])
                    P.append(np.eye(4) * 0.1)
            tracks[(agent, view)] = TrackLog(np.array(frame), np.array(ids), np.array(x),
                                             np.array(P).reshape(-1, 4, 4))
    poses = np.concatenate([robot, np.zeros((T, n_robots, 1))], axis=-1)
    return Recording(
        scenario_name="synthetic", variant="synthetic", seed=seed, dt=dt, agents=agents, t=t,
        object_ids=np.arange(n_objects, dtype=np.int64), object_pos=obj, object_vel=obj_vel,
        visible=visible, true_pose=poses, pose=poses.copy(),
        pose_cov=np.tile(np.eye(3) * 1e-4, (T, n_robots, 1, 1)),
        detections={a: DetectionLog.from_frames([], []) for a in agents}, tracks=tracks,
    )


def _motmetrics_rows(recording: Recording, threshold: float) -> list[dict]:
    """CLEAR MOT + IDF1 of every (robot, view) with py-motmetrics, fed frame by frame from the
    same long-format arrays (Euclidean distances, nan beyond the threshold)."""
    import motmetrics as mm

    mh = mm.metrics.create()
    n_frames = len(recording.t)
    rows = []
    for agent in recording.agents:
        gf, gi, gp = metrics.ground_truth(recording, agent, "all")
        g_lo = np.searchsorted(gf, np.arange(n_frames + 1))
        for view in ("local", "global"):
            log = recording.tracks[(agent, view)]
            hp = log.x[:, [0, 2]]
            h_lo = np.searchsorted(log.frame, np.arange(n_frames + 1))
            acc = mm.MOTAccumulator()
            for f in range(n_frames):
                g0, g1, h0, h1 = g_lo[f], g_lo[f + 1], h_lo[f], h_lo[f + 1]
                d2 = mm.distances.norm2squared_matrix(gp[g0:g1], hp[h0:h1], max_d2=threshold**2)
                acc.update(gi[g0:g1], log.ids[h0:h1], np.sqrt(d2), frameid=f)
            summary = mh.compute(acc, metrics=_MM_METRICS, name="x").iloc[0].to_dict()
            rows.append({"robot": agent, "view": view, **summary})
    return rows


def _best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def scoring_vs_motmetrics(
    recording: Recording | None = None,
    *,
    seconds: float = 120.0,
    seed: int = 0,
    repeats: int = 3,
    threshold: float = metrics.DEFAULT_THRESHOLD,
    simulate: bool = True,
) -> dict:
    """Time ``metrics.score`` and py-motmetrics on one episode; print and return the numbers.

    Uses ``recording`` if given; otherwise simulates ``seconds`` of the paper scenario with
    ``dkcf_env.harness.rollout.run_episode`` when ``simulate`` and that module imports, else builds
    :func:`synthetic_recording`. Times are the best of ``repeats`` (motmetrics: one run).
    Returns seconds for: score (all metrics, every robot and view), clear_idf1 (our CLEAR MOT +
    IDF1 alone), motmetrics, simulate (nan when not simulated), the speed-ups, the episode size
    and whether both libraries agree on MOTA / IDSW / FP / FN / IDF1 for every row.
    """
    sim_s = float("nan")
    source, missing = "given recording", ""
    if recording is None and simulate:
        try:
            from dkcf_env.harness.rollout import run_episode
        except ImportError as exc:
            run_episode, missing = None, str(exc)
        if run_episode is not None:
            t0 = time.perf_counter()
            recording = run_episode(scenario="paper", seed=seed, seconds=seconds).recording
            sim_s = time.perf_counter() - t0
            source = f"paper scenario, {seconds:g} s simulated by dkcf_env.harness.rollout (seed {seed})"
    if recording is None:
        recording = synthetic_recording(seconds=seconds, seed=seed)
        why = f"dkcf_env.harness.rollout not importable: {missing}" if simulate else "simulate=False"
        source = f"synthetic recording ({why})"

    n_frames = len(recording.t)
    n_rows = len(recording.agents) * 2
    # every track scored (teammate-distractor rule off) so both libraries see the same rows
    score_s, rows = _best_of(
        lambda: metrics.score(recording, threshold=threshold, robot_ignore_radius=0.0), repeats
    )

    def clear_idf1():
        out = []
        for agent in recording.agents:
            gf, gi, gp = metrics.ground_truth(recording, agent, "all")
            for view in ("local", "global"):
                log = recording.tracks[(agent, view)]
                args = (gf, gi, gp, log.frame, log.ids, log.x[:, [0, 2]], n_frames, threshold)
                out.append((metrics.clear_mot(*args), metrics.id_scores(*args)))
        return out

    clear_s, _ = _best_of(clear_idf1, repeats)
    mm_s, mm_rows = _best_of(lambda: _motmetrics_rows(recording, threshold), 1)
    agree = all(
        r["mota"] == m["mota"] and r["idsw"] == m["num_switches"]
        and r["fp"] == m["num_false_positives"] and r["fn"] == m["num_misses"]
        and r["frag"] == m["num_fragmentations"] and abs(r["idf1"] - m["idf1"]) <= 1e-9
        for r, m in zip(rows, mm_rows)
    )
    result = {
        "source": source,
        "n_frames": n_frames,
        "n_objects": int(recording.object_pos.shape[1]),
        "n_rows": n_rows,
        "n_track_rows": int(sum(len(recording.tracks[(a, v)]) for a in recording.agents
                                for v in ("local", "global"))),
        "score_s": score_s,
        "clear_idf1_s": clear_s,
        "motmetrics_s": mm_s,
        "simulate_s": sim_s,
        "speedup_score": mm_s / score_s,
        "speedup_clear_idf1": mm_s / clear_s,
        "score_over_simulate": score_s / sim_s if np.isfinite(sim_s) else float("nan"),
        "agree": agree,
    }
    print(f"episode: {source}; {n_frames} frames, {result['n_objects']} objects, "
          f"{n_rows} (robot, view) rows, {result['n_track_rows']} track rows")
    print(f"dkcf_env.harness.metrics.score (CLEAR+IDF1+GOSPA+NEES, all rows): {1e3 * score_s:8.1f} ms")
    print(f"dkcf_env.harness.metrics CLEAR MOT + IDF1 only:                  {1e3 * clear_s:8.1f} ms")
    print(f"py-motmetrics CLEAR MOT + IDF1 (accumulate + compute):   {1e3 * mm_s:8.1f} ms")
    print(f"speed-up vs py-motmetrics: {result['speedup_score']:.0f}x (full score), "
          f"{result['speedup_clear_idf1']:.0f}x (same metrics); results agree: {agree}")
    if np.isfinite(sim_s):
        print(f"simulating the episode: {sim_s:.2f} s; scoring / simulating = "
              f"{result['score_over_simulate']:.4f}")
    else:
        print("simulating the episode: not measured (no dkcf_env.harness.rollout)")
    return result


if __name__ == "__main__":
    scoring_vs_motmetrics()
