"""Speed of :func:`dkcf_env.harness.scoring.score` against py-motmetrics on one episode.

It prints lines and returns the numbers. The episode is a real one from
``dkcf_env.harness.rollout.run_episode`` when that module can run (its simulation time is then
measured too), otherwise :func:`synthetic.synthetic_recording` (a Recording of the same size:
objects reversing on straight segments, two drifting robots with occlusions, track drop-outs,
id changes and ghosts).
"""

from __future__ import annotations

import time

import motmetrics as mm
import numpy as np
from synthetic import synthetic_recording

from dkcf_env.harness import metrics, scoring
from dkcf_env.harness.recording import Recording

__all__ = ["scoring_vs_motmetrics"]

_MM_METRICS = [
    "mota", "motp", "idf1", "idtp", "idfp", "idfn", "num_switches", "num_fragmentations",
    "mostly_tracked", "partially_tracked", "mostly_lost", "num_false_positives", "num_misses",
]


def _motmetrics_rows(recording: Recording, threshold: float) -> list[dict]:
    """CLEAR MOT + IDF1 of every (robot, view) with py-motmetrics, fed frame by frame from the
    same long-format arrays (Euclidean distances, nan beyond the threshold)."""
    mh = mm.metrics.create()
    n_frames = len(recording.t)
    rows = []
    for agent in recording.agents:
        gf, gi, gp = scoring.ground_truth(recording, agent, "all")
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
    """Time ``scoring.score`` and py-motmetrics on one episode; print and return the numbers.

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
        lambda: scoring.score(recording, threshold=threshold, robot_ignore_radius=0.0), repeats
    )

    def clear_idf1():
        out = []
        for agent in recording.agents:
            gf, gi, gp = scoring.ground_truth(recording, agent, "all")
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
    for label, seconds in (
        ("dkcf_env.harness.scoring.score (CLEAR+IDF1+GOSPA+NEES, all rows):", score_s),
        ("dkcf_env.harness.metrics CLEAR MOT + IDF1 only:", clear_s),
        ("py-motmetrics CLEAR MOT + IDF1 (accumulate + compute):", mm_s),
    ):
        print(f"{label:<68}{1e3 * seconds:8.1f} ms")
    print(f"speed-up vs py-motmetrics: {result['speedup_score']:.0f}x (full score), "
          f"{result['speedup_clear_idf1']:.0f}x (same metrics); results agree: {agree}")
    if np.isfinite(sim_s):
        print(f"simulating the episode: {sim_s:.2f} s; scoring / simulating = "
              f"{result['score_over_simulate']:.4f}")
    else:
        print("simulating the episode: not measured (no dkcf_env.harness.rollout)")
    return result
