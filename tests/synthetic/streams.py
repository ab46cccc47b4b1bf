"""Detection streams of targets with known truth, for tracker tests and benchmarks.

No MuJoCo: targets move analytically, detections are drawn from an ``np.random.Generator`` the
caller passes, so a stream is a pure function of (spec, seed).

* :func:`make_stream` -- detections of targets that move back and forth on straight segments
  (instant reversal at the ends), or follow the discrete white-noise acceleration model, with
  probability of detection ``pd``, Poisson clutter uniform over an area and Gaussian noise.
* :func:`mota` / :func:`mot_summary` -- CLEAR MOT scoring of per-frame tracks with
  py-motmetrics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from trackers.tracks import TrackSet

__all__ = [
    "MotionSpec",
    "Stream",
    "StreamSpec",
    "make_stream",
    "mot_summary",
    "mota",
    "segment_distance",
]


@dataclass(frozen=True, kw_only=True)
class MotionSpec:
    """How the targets move, shared by :class:`StreamSpec` and
    :class:`synthetic.scenes.SceneSpec` (which only changes some defaults).

    Attributes:
        n_targets: number of targets, all present for the whole stream.
        duration: seconds of stream; scans at ``t = k / rate`` for ``k = 0 .. duration*rate - 1``.
        rate: scan rate, Hz.
        area: (xmin, xmax, ymin, ymax) m: segment end points (and clutter) are drawn in it.
        speed: (min, max) target speed, m/s, uniform.
        length: (min, max) segment length, m, uniform ("lines" motion).
    """

    n_targets: int = 4
    duration: float = 120.0
    rate: float = 10.0
    area: tuple[float, float, float, float] = (-10.0, 10.0, -10.0, 10.0)
    speed: tuple[float, float] = (0.3, 0.8)
    length: tuple[float, float] = (3.0, 8.0)

    def motion(self) -> dict[str, object]:
        """The :class:`MotionSpec` fields of this spec, as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in fields(MotionSpec)}


@dataclass(frozen=True, kw_only=True)
class StreamSpec(MotionSpec):
    """What to simulate: the target motion (:class:`MotionSpec`) and the detections.

    Attributes:
        pd: probability that a target yields a detection in a scan.
        clutter_rate: mean number of false detections per scan (Poisson), uniform over ``area``.
        sigma: standard deviation of the detection noise per axis, m (R = sigma^2 I).
        clearance: minimum distance between any two segments, m ("lines" motion).
        accel_std: 0 -> "lines" motion; > 0 -> targets follow the discrete white-noise
            acceleration model of :mod:`trackers.perception.kalman` with this acceleration standard
            deviation (m/s^2), starting at random positions in ``area`` and random headings.
    """

    pd: float = 0.9
    clutter_rate: float = 1.0
    sigma: float = 0.05
    clearance: float = 1.5
    accel_std: float = 0.0


@dataclass(frozen=True)
class Stream:
    """A generated stream.

    Attributes:
        t: (T,) scan times, s.
        truth_ids: (M,) target ids (0 .. M-1).
        truth_x: (T, M, 4) true states ``[x, vx, y, vy]``.
        z: per scan, (k, 2) detections (targets and clutter, shuffled).
        R: per scan, (k, 2, 2) their covariances (sigma^2 I).
        origin: per scan, (k,) index of the target a detection came from, -1 for clutter.
        segments: (M, 2, 2) end points of the targets' segments ("lines" motion), else empty.
    """

    t: np.ndarray
    truth_ids: np.ndarray
    truth_x: np.ndarray
    z: tuple[np.ndarray, ...]
    R: tuple[np.ndarray, ...]
    origin: tuple[np.ndarray, ...]
    segments: np.ndarray

    def truth_pos(self, k: int) -> np.ndarray:
        """(M, 2) true positions at scan k."""
        return self.truth_x[k][:, ::2]


def segment_distance(a0, a1, b0, b1) -> float:
    """Minimum Euclidean distance between the 2D segments [a0, a1] and [b0, b1]."""
    a0, a1, b0, b1 = (np.asarray(v, dtype=float) for v in (a0, a1, b0, b1))

    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    da, db = a1 - a0, b1 - b0
    d0, d1 = cross(da, b0 - a0), cross(da, b1 - a0)
    e0, e1 = cross(db, a0 - b0), cross(db, a1 - b0)
    if d0 * d1 < 0 and e0 * e1 < 0:
        return 0.0

    def point_seg(p, s0, s1):
        d = s1 - s0
        u = np.clip(np.dot(p - s0, d) / max(np.dot(d, d), 1e-300), 0.0, 1.0)
        return float(np.hypot(*(s0 + u * d - p)))

    return min(point_seg(a0, b0, b1), point_seg(a1, b0, b1),
               point_seg(b0, a0, a1), point_seg(b1, a0, a1))


def _lines(spec: StreamSpec, t: np.ndarray, rng: np.random.Generator):
    xmin, xmax, ymin, ymax = spec.area
    segs: list[np.ndarray] = []
    for _ in range(100000):
        if len(segs) == spec.n_targets:
            break
        a = rng.uniform((xmin, ymin), (xmax, ymax))
        ang = rng.uniform(-np.pi, np.pi)
        b = a + rng.uniform(*spec.length) * np.array([np.cos(ang), np.sin(ang)])
        if not (xmin <= b[0] <= xmax and ymin <= b[1] <= ymax):
            continue
        if all(segment_distance(a, b, s[0], s[1]) >= spec.clearance for s in segs):
            segs.append(np.stack([a, b]))
    else:
        raise ValueError(
            f"StreamSpec: cannot place {spec.n_targets} segments with clearance "
            f"{spec.clearance} in area {spec.area}"
        )
    seg = np.stack(segs)  # (M, 2, 2)
    vec = seg[:, 1] - seg[:, 0]
    length = np.hypot(vec[:, 0], vec[:, 1])
    unit = vec / length[:, None]
    speed = rng.uniform(*spec.speed, size=spec.n_targets)
    phase = rng.uniform(0.0, 2.0 * length)
    u = np.mod(phase[None, :] + speed[None, :] * t[:, None], 2.0 * length[None, :])
    forward = u < length[None, :]
    s = np.where(forward, u, 2.0 * length[None, :] - u)
    v = np.where(forward, speed[None, :], -speed[None, :])
    pos = seg[None, :, 0] + s[:, :, None] * unit[None]
    vel = v[:, :, None] * unit[None]
    x = np.stack([pos[..., 0], vel[..., 0], pos[..., 1], vel[..., 1]], axis=-1)
    return x, seg


def _dwna(spec: StreamSpec, t: np.ndarray, rng: np.random.Generator):
    xmin, xmax, ymin, ymax = spec.area
    m = spec.n_targets
    dt = 1.0 / spec.rate
    pos = rng.uniform((xmin, ymin), (xmax, ymax), size=(m, 2))
    ang = rng.uniform(-np.pi, np.pi, m)
    speed = rng.uniform(*spec.speed, size=m)
    x = np.empty((len(t), m, 4))
    x[0] = np.stack([pos[:, 0], speed * np.cos(ang), pos[:, 1], speed * np.sin(ang)], axis=1)
    acc = rng.normal(0.0, spec.accel_std, size=(len(t), m, 2))
    for k in range(1, len(t)):
        p = x[k - 1]
        a = acc[k - 1]
        x[k, :, 0] = p[:, 0] + dt * p[:, 1] + 0.5 * dt * dt * a[:, 0]
        x[k, :, 1] = p[:, 1] + dt * a[:, 0]
        x[k, :, 2] = p[:, 2] + dt * p[:, 3] + 0.5 * dt * dt * a[:, 1]
        x[k, :, 3] = p[:, 3] + dt * a[:, 1]
    return x, np.zeros((0, 2, 2))


def make_stream(spec: StreamSpec, rng: np.random.Generator) -> Stream:
    """Generate truth and detections for ``spec`` from ``rng`` (see :class:`StreamSpec`)."""
    n_scans = round(spec.duration * spec.rate)
    t = np.arange(n_scans) / spec.rate
    if spec.accel_std > 0:
        truth, seg = _dwna(spec, t, rng)
    else:
        truth, seg = _lines(spec, t, rng)
    xmin, xmax, ymin, ymax = spec.area
    zs, Rs, origins = [], [], []
    eye = spec.sigma**2 * np.eye(2)
    for k in range(n_scans):
        seen = np.flatnonzero(rng.random(spec.n_targets) < spec.pd)
        zt = truth[k, seen][:, ::2] + rng.normal(0.0, spec.sigma, size=(len(seen), 2))
        nc = rng.poisson(spec.clutter_rate)
        zc = rng.uniform((xmin, ymin), (xmax, ymax), size=(nc, 2))
        z = np.concatenate([zt, zc])
        origin = np.concatenate([seen, np.full(nc, -1)])
        perm = rng.permutation(len(z))
        zs.append(z[perm])
        origins.append(origin[perm])
        Rs.append(np.broadcast_to(eye, (len(z), 2, 2)).copy())
    return Stream(t, np.arange(spec.n_targets), truth, tuple(zs), tuple(Rs), tuple(origins), seg)


def mot_summary(stream: Stream, frames: Sequence[TrackSet], max_distance: float = 0.5):
    """py-motmetrics summary (pandas row) of per-scan tracks against the stream's truth.

    A track matches a target within ``max_distance`` metres (Euclidean). Metrics: mota, motp,
    num_switches, num_false_positives, num_misses, num_objects.
    """
    import motmetrics as mm

    if len(frames) != len(stream.t):
        raise ValueError(f"need one TrackSet per scan: {len(frames)} != {len(stream.t)}")
    acc = mm.MOTAccumulator(auto_id=True)
    for k, tracks in enumerate(frames):
        d = mm.distances.norm2squared_matrix(
            stream.truth_pos(k), tracks.pos, max_d2=max_distance**2
        )
        acc.update(stream.truth_ids.tolist(), tracks.ids.tolist(), d)
    mh = mm.metrics.create()
    return mh.compute(
        acc,
        metrics=["mota", "motp", "num_switches", "num_false_positives", "num_misses",
                 "num_objects"],
        name="stream",
    ).iloc[0]


def mota(stream: Stream, frames: Sequence[TrackSet], max_distance: float = 0.5) -> float:
    """CLEAR MOTA of per-scan tracks (py-motmetrics), see :func:`mot_summary`."""
    return float(mot_summary(stream, frames, max_distance)["mota"])
