"""The per-robot tracking pipeline: the :class:`TrackingAgent` protocol and :class:`LocalAgent`.

A rollout drives every agent the same way each control period::

    local = agent.observe(obs, t)          # scan -> detections -> local tracker
    msg = agent.outbox(t)                  # Message for the network, or None
    fused = agent.fuse(received, t)        # fold neighbours' messages in -> global tracks

``obs`` is the environment's observation of one robot (float32 arrays): ``scan (n_beams,)``
ranges in metres (no return reads ``range_max``), ``pose (3,)`` believed ``[x, y, yaw]`` in the
robot's map frame, ``pose_cov (3, 3)`` and ``odom (2,)``. All tracks are in the robot's map
frame, state ``[x, vx, y, vy]``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, Protocol, runtime_checkable

import numpy as np

from trackers.detection import DEFAULT_DETECTOR, Detections, DetectorConfig, detect_validated
from trackers.jit import jit
from trackers.messages import Message  # re-export: the protocol's message type
from trackers.tracker import (
    DEFAULT_TRACKER,
    LocalTracker,
    TrackerConfig,
    symmetric_positive_definite_2x2,
)
from trackers.tracks import TrackSet

if TYPE_CHECKING:
    from trackers.variants import VariantConfig

__all__ = ["LocalAgent", "ParsedObservation", "TrackingAgent", "parse_observation",
           "parse_observations", "parsed_frames"]


@runtime_checkable
class TrackingAgent(Protocol):
    """What the rollout needs from a robot's tracking pipeline.

    Implementations never let bad input corrupt their state: a malformed observation or a
    decreasing ``t`` raises ValueError naming the agent and field; a malformed, stale or
    non-finite message is rejected and counted in ``stats`` (``messages_rejected_<reason>``).
    """

    name: str

    def observe(self, obs: Mapping[str, np.ndarray], t: float) -> TrackSet:
        """Process one observation taken at time ``t`` (s); return the local tracks."""
        ...

    def outbox(self, t: float) -> Message | None:
        """The message to broadcast at time ``t``, or None when there is nothing to send."""
        ...

    def fuse(self, messages: Sequence[Message], t: float) -> TrackSet:
        """Fold the neighbours' messages received at ``t`` in; return the global tracks."""
        ...

    def local_tracks(self) -> TrackSet:
        """Tracks from this robot's own sensing after the last ``observe``."""
        ...

    def global_tracks(self) -> TrackSet:
        """Tracks after the last ``fuse`` (the local tracks for a non-communicating agent)."""
        ...

    def last_detections(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z (k, 2), R (k, 2, 2))`` of the last ``observe``, map frame."""
        ...

    @property
    def stats(self) -> dict[str, int | float]:
        """Counters since construction (scans, detections, invalid beams, messages, ...)."""
        ...


def parse_observation(
    obs: Mapping[str, Any], n_beams: int, agent: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float64 ``(scan (n_beams,), pose (3,), pose_cov (3, 3))`` of an observation.

    The scan may hold NaN/inf (counted as invalid beams by the detector). The pose must be
    finite; ``pose_cov`` finite, symmetric (to 1e-6 relative) and positive semi-definite up to
    rounding (eigenvalues >= -1e-6 of its scale); it is returned symmetrised with negative
    rounding-level eigenvalues clipped to zero.

    Raises:
        ValueError: naming the agent and the field at fault.
    """
    return _parse_observation(obs, n_beams, agent)[:3]


def _parse_observation(
    obs: Mapping[str, Any], n_beams: int, agent: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """:func:`parse_observation` and the position variance ``(c00 + c11) / 2`` (m^2) of the
    pose covariance as given (before any clipping). A :class:`ParsedObservation` of
    ``n_beams`` beams went through this already (:func:`parse_observations`): its parts are
    returned as they are."""
    if type(obs) is ParsedObservation and obs.scan.shape[0] == n_beams:
        return obs.scan, obs.pose, obs.pose_cov, obs.position_variance
    if not isinstance(obs, Mapping):
        raise ValueError(  # noqa: TRY004 - the team contract: bad input raises ValueError
            f"agent {agent!r}: observation must be a mapping, got {type(obs).__name__}"
        )
    for key in ("scan", "pose", "pose_cov"):
        if key not in obs:
            raise ValueError(f"agent {agent!r}: observation lacks field {key!r}")
    try:
        scan = np.asarray(obs["scan"], dtype=np.float64)
        pose = np.ascontiguousarray(obs["pose"], dtype=np.float64)
        cov = np.ascontiguousarray(obs["pose_cov"], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"agent {agent!r}: observation field is not numeric: {e}") from None
    if scan.shape != (n_beams,):
        raise ValueError(
            f"agent {agent!r}: obs['scan'] must have shape ({n_beams},), got {scan.shape}"
        )
    bad_pose = f"agent {agent!r}: obs['pose'] must be 3 finite numbers, got {{!r}}"
    if pose.shape != (3,):
        raise ValueError(bad_pose.format(pose))
    if cov.shape != (3, 3):
        if not all(map(math.isfinite, pose.tolist())):
            raise ValueError(bad_pose.format(pose))
        raise ValueError(f"agent {agent!r}: obs['pose_cov'] must be a finite (3, 3) array")
    out = np.empty((3, 3))
    code, var = _pose_checks(pose, cov, out)
    if code == _BAD_POSE:
        raise ValueError(bad_pose.format(pose))
    if code == _BAD_COV:
        raise ValueError(f"agent {agent!r}: obs['pose_cov'] must be a finite (3, 3) array")
    if code == _ASYMMETRIC_COV:
        raise ValueError(f"agent {agent!r}: obs['pose_cov'] is not symmetric")
    if code == _UNDECIDED_COV:
        scale = max(float(np.abs(cov).max()), 1e-300)
        w, v = np.linalg.eigh(out)
        if w[0] < -1e-6 * scale:
            raise ValueError(
                f"agent {agent!r}: obs['pose_cov'] is not positive semi-definite "
                f"(eigenvalue {w[0]:g})"
            )
        if w[0] < 0:
            out = (v * np.maximum(w, 0.0)) @ v.T
    return scan, pose, out, var


_BAD_POSE, _BAD_COV, _ASYMMETRIC_COV, _UNDECIDED_COV = 1, 2, 3, 4
_OBS_FIELDS = ("scan", "pose", "pose_cov")


class ParsedObservation(Mapping):
    """One frame's observation after :func:`parse_observation`, made only by
    :func:`parse_observations`: the mapping ``scan (n_beams,)``, ``pose (3,)``, ``pose_cov
    (3, 3)`` of the parsed float64 arrays, plus ``position_variance`` of the covariance as
    given. ``observe`` takes it without parsing it again (the same arrays parsing would
    return); its arrays must not be changed."""

    __slots__ = ("pose", "pose_cov", "position_variance", "scan")

    def __new__(cls, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("ParsedObservation is made by parse_observations() only")

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in _OBS_FIELDS:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self):
        return iter(_OBS_FIELDS)

    def __len__(self) -> int:
        return len(_OBS_FIELDS)


def parse_observations(
    scans: np.ndarray, poses: np.ndarray, pose_covs: np.ndarray, n_beams: int, agent: str
) -> list[ParsedObservation]:
    """:func:`parse_observation` of every frame ``k`` of one robot's recorded observations
    ``scans (T, n_beams)``, ``poses (T, 3)``, ``pose_covs (T, 3, 3)`` at once (one compiled
    pass over the frames instead of one parse per frame): ``T`` observations that
    ``observe`` takes as parsed.

    Raises:
        ValueError: naming the agent and the field at fault: the message
            :func:`parse_observation` gives for the first bad frame.
    """
    frame = parsed_frames(scans, poses, pose_covs, n_beams, agent)
    return [frame(k) for k in range(len(pose_covs))]


def parsed_frames(
    scans: np.ndarray, poses: np.ndarray, pose_covs: np.ndarray, n_beams: int, agent: str
) -> Callable[[int], ParsedObservation]:
    """:func:`parse_observations` made on demand: every frame is parsed at once, and
    ``frame(k)`` returns the :class:`ParsedObservation` of frame ``k`` (a new one per call,
    on the same arrays). Nothing per frame is kept as a Python object, so a long episode
    leaves the garbage collector no thousands of long-lived objects to scan.

    Raises:
        ValueError: as :func:`parse_observations`.
    """
    try:
        scan = np.array(scans, dtype=np.float64, order="C")
        pose = np.array(poses, dtype=np.float64, order="C")
        cov = np.array(pose_covs, dtype=np.float64, order="C")
    except (TypeError, ValueError) as e:
        raise ValueError(f"agent {agent!r}: observation field is not numeric: {e}") from None
    T = len(scan)
    if scan.shape != (T, n_beams) or pose.shape != (T, 3) or cov.shape != (T, 3, 3):
        raise ValueError(
            f"agent {agent!r}: recorded observations must have shapes (T, {n_beams}), "
            f"(T, 3), (T, 3, 3), got {scan.shape}, {pose.shape}, {cov.shape}"
        )
    out = np.empty((T, 3, 3))
    code = np.empty(T, np.int64)
    var = np.empty(T)
    _pose_checks_frames(pose, cov, out, code, var)
    for k in np.flatnonzero(code).tolist():  # raises as parse_observation, or decides eigh
        obs = {"scan": scan[k], "pose": pose[k], "pose_cov": cov[k]}
        _, _, out[k], var[k] = _parse_observation(obs, n_beams, agent)
    for a in (scan, pose, out):  # what the frames hand out was checked: keep it so
        a.setflags(write=False)
    variances = var.tolist()
    new, cls = object.__new__, ParsedObservation

    def frame(k: int) -> ParsedObservation:
        p = new(cls)
        p.scan, p.pose, p.pose_cov, p.position_variance = scan[k], pose[k], out[k], variances[k]
        return p

    return frame


@jit
def _pose_checks_frames(pose, cov, out, code, var) -> None:
    """:func:`_pose_checks` of every frame ``k`` of ``pose (T, 3)``, ``cov (T, 3, 3)`` into
    ``out[k]``, ``code[k]``, ``var[k]``."""
    for k in range(pose.shape[0]):
        code[k], var[k] = _pose_checks(pose[k], cov[k], out[k])


@jit
def _pose_checks(pose: np.ndarray, cov: np.ndarray, out: np.ndarray) -> tuple[int, float]:
    """The value checks of :func:`parse_observation` on float64 ``pose (3,)`` and
    ``cov (3, 3)``, compiled: ``(code, var)`` with ``code`` 0 (``cov`` symmetric and clearly
    positive definite: :func:`_clearly_positive_definite`), ``_BAD_POSE`` (not finite),
    ``_BAD_COV`` (not finite), ``_ASYMMETRIC_COV`` (beyond 1e-6 of its largest entry) or
    ``_UNDECIDED_COV`` (symmetric, positive definiteness for the eigenvalue test to decide);
    ``out`` receives the symmetrised ``cov`` (0.5 (a + a) == a exactly, so the diagonal is
    kept as it is) unless the code is one of the first three, and ``var`` is
    ``(cov[0, 0] + cov[1, 1]) / 2``."""
    for i in range(3):
        if not math.isfinite(pose[i]):
            return _BAD_POSE, 0.0
    scale = 1e-300
    for i in range(3):
        for j in range(3):
            if not math.isfinite(cov[i, j]):
                return _BAD_COV, 0.0
            scale = max(scale, abs(cov[i, j]))
    c00, c01, c02 = cov[0, 0], cov[0, 1], cov[0, 2]
    c10, c11, c12 = cov[1, 0], cov[1, 1], cov[1, 2]
    c20, c21, c22 = cov[2, 0], cov[2, 1], cov[2, 2]
    if max(abs(c01 - c10), abs(c02 - c20), abs(c12 - c21)) > 1e-6 * scale:
        return _ASYMMETRIC_COV, 0.0
    s01, s02, s12 = 0.5 * (c01 + c10), 0.5 * (c02 + c20), 0.5 * (c12 + c21)
    out[0, 0], out[0, 1], out[0, 2] = c00, s01, s02
    out[1, 0], out[1, 1], out[1, 2] = s01, c11, s12
    out[2, 0], out[2, 1], out[2, 2] = s02, s12, c22
    var = 0.5 * (c00 + c11)
    if not _clearly_positive_definite(c00, s01, s02, c11, s12, c22, scale):
        return _UNDECIDED_COV, var
    return 0, var


@jit
def _clearly_positive_definite(
    a: float, b: float, c: float, d: float, e: float, f: float, scale: float
) -> bool:
    """Whether the symmetric 3x3 matrix ``[[a, b, c], [b, d, e], [c, e, f]]`` is positive
    definite with its smallest eigenvalue above ~1e-8 ``scale`` (``scale`` = its largest
    absolute entry), so far above rounding that an eigendecomposition cannot find a negative
    one; False means "undecided", not "indefinite".

    Sylvester's criterion with margins far above the rounding of the minors makes it positive
    definite, and then ``lambda_min = det / (lambda_2 lambda_3) >= 4 det / trace^2``.
    """
    # on the matrix divided by its scale (entries in [-1, 1]), so that no product underflows
    # or overflows whatever the units
    a, b, c, d, e, f = a / scale, b / scale, c / scale, d / scale, e / scale, f / scale
    minor2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    tr = a + d + f
    return a > 1e-8 and minor2 > 1e-8 and det > 1e-8 and 4.0 * det > 1e-8 * tr * tr


@jit
def _finite_sums(z: np.ndarray, R: np.ndarray) -> bool:
    """Whether the sums of all entries of ``z`` and of ``R`` are finite (so every entry is,
    and no sum overflows)."""
    sz, sr = 0.0, 0.0
    for v in z.ravel():
        sz += v
    for v in R.ravel():
        sr += v
    return math.isfinite(sz) and math.isfinite(sr)


@jit
def _valid_detections(z: np.ndarray, R: np.ndarray) -> bool:
    """Whether ``z`` and ``R`` are finite and ``R`` symmetric positive definite (one compiled
    call for :func:`_check_detections`)."""
    return _finite_sums(z, R) and symmetric_positive_definite_2x2(R)


def _check_detections(z: np.ndarray, R: np.ndarray, agent: str) -> None:
    """ValueError unless the detector's ``z`` (k, 2) is finite and ``R`` (k, 2, 2) finite,
    symmetric positive definite: a valid but extreme ``pose_cov`` (e.g. a yaw variance of
    1e307) can push R out of range, and the tracker's trusted path would not notice."""
    if len(z) == 0:
        return
    if not _valid_detections(z, R):
        raise ValueError(
            f"agent {agent!r}: obs['pose_cov'] makes the detections' covariances R non-finite "
            "or not positive definite (is the pose covariance absurdly large?)"
        )


class LocalAgent:
    """Detection + local tracking only: no messages; global tracks are the local tracks.

    Args:
        name: the agent's name (e.g. ``"robot_0"``), used in error messages.
        beam_angles: (n_beams,) beam angles in the laser frame, rad.
        range_max: the lidar's maximum range, m: readings at or beyond it are no return.
        detector: detection parameters (its ``range_max`` is replaced by the argument).
        tracker: local tracker thresholds.
    """

    def __init__(
        self,
        name: str,
        *,
        beam_angles: np.ndarray,
        range_max: float,
        detector: DetectorConfig = DEFAULT_DETECTOR,
        tracker: TrackerConfig = DEFAULT_TRACKER,
    ) -> None:
        angles = np.array(beam_angles, dtype=np.float64).reshape(-1)
        if len(angles) == 0 or not np.isfinite(angles).all():
            raise ValueError(f"agent {name!r}: beam_angles must be a non-empty finite array")
        range_max = float(range_max)
        if not (math.isfinite(range_max) and range_max > 0):
            raise ValueError(f"agent {name!r}: range_max must be finite and > 0, got {range_max!r}")
        if not isinstance(detector, DetectorConfig):
            raise ValueError(f"agent {name!r}: detector must be a DetectorConfig")  # noqa: TRY004
        angles.flags.writeable = False
        self.name = name
        self.beam_angles = angles
        self.range_max = range_max
        self.detector_config = dataclasses.replace(detector, range_max=range_max)
        self.tracker = LocalTracker(tracker)
        self._detections: Detections | None = None
        self._replayed: tuple[np.ndarray, np.ndarray] | None = None
        self._local = TrackSet.empty()
        #: ``(pose_cov[0, 0] + pose_cov[1, 1]) / 2`` (m^2) of the last observe()'s observation
        #: as given (NaN before the first)
        self.position_variance = math.nan
        self._counts = {
            "scans": 0,
            "detections": 0,
            "beams_invalid": 0,
            "beams_no_return": 0,
            "clusters_rejected": 0,
            "points_static": 0,
            "messages_received": 0,
            "messages_ignored": 0,
        }

    @classmethod
    def from_variant(
        cls, name: str, variant: VariantConfig, *, beam_angles: np.ndarray, range_max: float
    ) -> LocalAgent:
        """Factory used by :func:`trackers.variants.make_agent`."""
        return cls(
            name,
            beam_angles=beam_angles,
            range_max=range_max,
            detector=variant.detector,
            tracker=variant.tracker,
        )

    def observe(self, obs: Mapping[str, np.ndarray], t: float) -> TrackSet:
        """Detect objects in ``obs['scan']`` and run the local tracker at time ``t``."""
        t = float(t)
        last = self.tracker.t
        if not math.isfinite(t) or (last is not None and t < last):
            raise ValueError(f"agent {self.name!r}: t must be finite and not decrease, got {t!r}")
        scan, pose, cov, var = _parse_observation(obs, len(self.beam_angles), self.name)
        # the inputs are validated (here and in __init__), the detections are ours: skip the
        # public entry points' checks; z and R are shared with the tracker, so read-only
        det = detect_validated(scan, self.beam_angles, pose, cov, self.detector_config)
        z, R = det.z, det.R
        _check_detections(z, R, self.name)
        z.setflags(write=False)  # setflags: half the cost of assigning .flags.writeable
        R.setflags(write=False)
        self._local = self.tracker.step_validated(t, z, R)
        self._detections = det
        self.position_variance = var
        c = self._counts
        c["scans"] += 1
        c["detections"] += len(z)
        c["beams_invalid"] += det.n_invalid
        c["beams_no_return"] += det.n_no_return
        c["clusters_rejected"] += det.n_rejected
        c["points_static"] += det.n_static
        return self._local

    def observe_detections(self, t: float, z: np.ndarray, R: np.ndarray, sigma: float) -> TrackSet:
        """:meth:`observe` from detections instead of a scan (replays, synthetic data): step the
        tracker with ``z (k, 2)``, ``R (k, 2, 2)`` (map frame) at ``t`` (s). ``sigma`` (the
        robot's position std, m) is accepted for protocol symmetry with fusion agents, which
        put it in their messages; a local agent sends none. Lidar counters are not touched."""
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"agent {self.name!r}: sigma must be finite and > 0, got {sigma!r}")
        z = np.asarray(z, np.float64).reshape(-1, 2)
        R = np.asarray(R, np.float64).reshape(-1, 2, 2)
        try:
            self._local = self.tracker.step(float(t), z, R)
        except ValueError as e:
            raise ValueError(f"agent {self.name!r}: {e}") from None
        self._detections = None
        self._replayed = (z.copy(), R.copy())
        return self._local

    def outbox(self, t: float) -> None:
        """A local agent sends nothing."""
        return

    def fuse(self, messages: Sequence[Message], t: float) -> TrackSet:
        """Messages are counted and ignored; returns the local tracks."""
        n = len(messages)
        self._counts["messages_received"] += n
        self._counts["messages_ignored"] += n
        return self._local

    def local_tracks(self) -> TrackSet:
        return self._local

    def global_tracks(self) -> TrackSet:
        return self._local

    def last_detections(self) -> tuple[np.ndarray, np.ndarray]:
        if self._detections is not None:
            return self._detections.z.copy(), self._detections.R.copy()
        if self._replayed is not None:
            return self._replayed[0].copy(), self._replayed[1].copy()
        return np.zeros((0, 2)), np.zeros((0, 2, 2))

    def last_detection_result(self) -> Detections | None:
        """Everything the detector produced for the last scan (points, labels, counts); its
        ``z`` and ``R`` are read-only (the tracker holds them)."""
        return self._detections

    @property
    def stats(self) -> dict[str, int | float]:
        return {**self._counts, **self.tracker.stats}
