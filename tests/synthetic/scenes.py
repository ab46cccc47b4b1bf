"""Two (or more) synthetic robots observing the same moving targets from different frames.

No MuJoCo. Targets move on straight segments with reversals (:func:`synthetic.streams.make_stream`
truth). Robot ``i`` stands still at ``position`` in the world and detects the targets within
``sensor_range`` with probability ``pd``; each detection is placed in the robot's *map frame*,
which differs from the world in two ways:

* a constant injected frame offset ``frame`` = (tx, ty, theta): ``p_map = T_frame(p_world)``
  (the robots' maps do not share an origin; this is what the aligner must recover);
* a time-varying pose error (``pose_error_std`` m per axis and ``yaw_error_std`` rad, an
  Ornstein-Uhlenbeck process with correlation time ``pose_error_tau`` s): the robot believes
  it is at its true pose plus the error, so a detection lands at
  ``R(eps) (p - r) + r + delta`` before the frame offset (the localisation "drift").

The reported ``sigma`` is the robot's honest position std (the pose error's std, or the
``sigma_floor`` when it has none); the detection covariance ``R`` is the sensor noise only,
or additionally the pose error's contribution when ``r_includes_pose`` is set. Ground truth
of robot i is ``T_frame(p_world)`` (its nominal map frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synthetic.streams import MotionSpec, StreamSpec, make_stream
from trackers.fusion.se2 import rotation
from trackers.tracks import TrackSet


@dataclass(frozen=True)
class RobotSpec:
    """One synthetic robot (world frame, m, rad, s)."""

    position: tuple[float, float] = (0.0, 0.0)
    sensor_range: float = 8.0
    frame: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pose_error_std: float = 0.0
    yaw_error_std: float = 0.0
    pose_error_tau: float = 5.0
    sigma_floor: float = 0.02
    r_includes_pose: bool = False


@dataclass(frozen=True, kw_only=True)
class SceneSpec(MotionSpec):
    """Targets and sensing of the scene: the target motion (:class:`MotionSpec`, a shorter
    scene in a smaller area by default) and the robots.

    Attributes:
        robots: the robots, each detecting the targets in its own map frame.
        pd: probability that a robot detects a target within its sensor range in a scan.
        sensor_sigma: detection noise per axis, m.
        stream: draw the targets' motion from this spec instead of the :class:`MotionSpec`
            fields (its detections are drawn too, from the same generator, and dropped).
    """

    duration: float = 30.0  # MotionSpec fields whose scene default differs
    area: tuple[float, float, float, float] = (-5.0, 5.0, -4.0, 4.0)
    length: tuple[float, float] = (3.0, 6.0)
    robots: tuple[RobotSpec, ...] = (RobotSpec((-2.5, 0.0)), RobotSpec((2.5, 0.0)))
    pd: float = 0.95
    sensor_sigma: float = 0.05
    stream: StreamSpec | None = None


@dataclass(frozen=True)
class RobotData:
    """Per-robot detections and truth (all in the robot's nominal map frame)."""

    z: tuple[np.ndarray, ...]
    R: tuple[np.ndarray, ...]
    origin: tuple[np.ndarray, ...]
    sigma: np.ndarray  # (T,)
    truth_pos: np.ndarray  # (T, M, 2)
    pose_error: np.ndarray  # (T, 3)


@dataclass(frozen=True)
class Scene:
    t: np.ndarray
    truth_world: np.ndarray  # (T, M, 4)
    robots: tuple[RobotData, ...]


def se2_apply(frame, p: np.ndarray) -> np.ndarray:
    """``R(theta) p + t`` for points ``p (..., 2)``."""
    return p @ rotation(frame[2]).T + np.asarray(frame[:2])


def _ou(rng: np.random.Generator, n: int, dt: float, std: float, tau: float) -> np.ndarray:
    out = np.zeros(n)
    if std == 0:
        return out
    a = np.exp(-dt / tau)
    out[0] = rng.normal(0.0, std)
    e = rng.normal(0.0, std * np.sqrt(1 - a * a), n)
    for k in range(1, n):
        out[k] = a * out[k - 1] + e[k]
    return out


def make_scene(spec: SceneSpec, rng: np.random.Generator) -> Scene:
    """Draw a scene (pure function of ``spec`` and the generator's state)."""
    st = spec.stream or StreamSpec(**spec.motion(), pd=1.0, clutter_rate=0.0, sigma=0.0,
                                   clearance=1.0)
    truth = make_stream(st, rng).truth_x
    T, M = truth.shape[:2]
    t = np.arange(T) / spec.rate
    dt = 1.0 / spec.rate
    robots = []
    for rs in spec.robots:
        err = np.stack([_ou(rng, T, dt, rs.pose_error_std, rs.pose_error_tau),
                        _ou(rng, T, dt, rs.pose_error_std, rs.pose_error_tau),
                        _ou(rng, T, dt, rs.yaw_error_std, rs.pose_error_tau)], axis=1)
        r = np.asarray(rs.position)
        sigma = np.full(T, max(rs.sigma_floor, rs.pose_error_std))
        zs, Rs, origins = [], [], []
        for k in range(T):
            p = truth[k][:, ::2]
            seen = np.flatnonzero((np.linalg.norm(p - r, axis=1) <= rs.sensor_range)
                                  & (rng.random(M) < spec.pd))
            q = (p[seen] - r) @ rotation(err[k, 2]).T + r + err[k, :2]
            q = q + rng.normal(0.0, spec.sensor_sigma, size=q.shape)
            zs.append(se2_apply(rs.frame, q))
            var = spec.sensor_sigma ** 2
            if rs.r_includes_pose:
                lever = np.linalg.norm(p[seen] - r, axis=1)
                var = var + rs.pose_error_std ** 2 + (rs.yaw_error_std * lever) ** 2
            Rs.append(np.eye(2)[None] * np.reshape(var, (-1, 1, 1)) * np.ones((len(seen), 1, 1)))
            origins.append(seen)
        robots.append(RobotData(tuple(zs), tuple(Rs), tuple(origins), sigma,
                                se2_apply(rs.frame, truth[..., ::2]), err))
    return Scene(t, truth, tuple(robots))


def position_rmse(frames: list[TrackSet], truth_pos: np.ndarray, *, start: int = 0,
                  max_distance: float = 1.0) -> float:
    """RMSE (m) of track positions against truth over frames ``start..``: per frame every truth
    target is paired with at most one track (Hungarian, pairs beyond ``max_distance`` dropped)."""
    from scipy.optimize import linear_sum_assignment

    sq = []
    for k in range(start, len(frames)):
        tr = frames[k]
        if not len(tr):
            continue
        d = np.linalg.norm(truth_pos[k][:, None] - tr.pos[None], axis=2)
        r, c = linear_sum_assignment(np.where(d <= max_distance, d, 1e6))
        ok = d[r, c] <= max_distance
        sq.extend((d[r, c][ok] ** 2).tolist())
    return float(np.sqrt(np.mean(sq))) if sq else float("nan")
