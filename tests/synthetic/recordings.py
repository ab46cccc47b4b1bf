"""A synthetic :class:`~dkcf_env.harness.recording.Recording` shaped like a paper-scenario episode,
for scoring tests and the scoring benchmark when no episode is simulated."""

from __future__ import annotations

import numpy as np

from dkcf_env.harness.recording import DetectionLog, Recording, TrackLog

__all__ = ["synthetic_recording"]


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
