"""Validated env observations for the agents: one robot's scan, believed pose and pose
covariance checked and converted once (per frame, or for a whole recorded episode at once).

Every check raises ValueError naming the agent and the field; see :func:`parse_observation`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NoReturn

import numpy as np

from trackers.numerics.jit import jit
from trackers.numerics.linalg import clearly_positive_definite_3x3, symmetric_positive_definite_2x2

__all__ = ["ParsedObservation", "check_detections", "check_time", "parse_observation",
           "parse_observations", "parse_observation_with_variance", "parsed_frames"]


def check_time(t: object, last: float | None, agent: str) -> float:
    """``t`` (s) as a float, provided it is a finite number (a Python or numpy float or int,
    or anything else ``float()`` takes except str, bytes and bool) not before ``last`` (None:
    no earlier time).

    Raises:
        ValueError: naming the agent, for ``None``, a non-number, NaN, inf or a ``t`` before
            ``last`` (never TypeError: a bad time is bad input like any other).
    """
    if type(t) is not float:
        if isinstance(t, (str, bytes, bool)):
            raise ValueError(f"agent {agent!r}: t must be a finite number, got {t!r}")
        try:
            t = float(t)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(f"agent {agent!r}: t must be a finite number, got {t!r}") from None
    if not math.isfinite(t) or (last is not None and t < last):
        raise ValueError(f"agent {agent!r}: t must be finite and not decrease, got {t!r}"
                         + ("" if last is None else f" (previous {last!r})"))
    return t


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
    return parse_observation_with_variance(obs, n_beams, agent)[:3]


def parse_observation_with_variance(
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
_OBS_FIELDS_ODOM = (*_OBS_FIELDS, "odom")


class ParsedObservation(Mapping):
    """One frame's observation after :func:`parse_observation`, made only by
    :func:`parse_observations`: the mapping ``scan (n_beams,)``, ``pose (3,)``, ``pose_cov
    (3, 3)`` of the parsed float64 arrays, and ``odom (2,)`` (float64, not checked: the
    trackers do not read it) when the frames were given odometry, plus ``position_variance``
    of the covariance as given. ``observe`` takes it without parsing it again (the same arrays
    parsing would return); its arrays must not be changed."""

    __slots__ = ("odom", "pose", "pose_cov", "position_variance", "scan")

    def __new__(cls, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("ParsedObservation is made by parse_observations() only")

    def __getitem__(self, key: str) -> np.ndarray:
        if key in _OBS_FIELDS:
            return getattr(self, key)
        if key == "odom" and self.odom is not None:
            return self.odom
        raise KeyError(key)

    def __iter__(self):
        return iter(_OBS_FIELDS if self.odom is None else _OBS_FIELDS_ODOM)

    def __len__(self) -> int:
        return len(_OBS_FIELDS) + (self.odom is not None)


def parse_observations(
    scans: np.ndarray, poses: np.ndarray, pose_covs: np.ndarray, n_beams: int, agent: str,
    odom: np.ndarray | None = None,
) -> list[ParsedObservation]:
    """:func:`parse_observation` of every frame ``k`` of one robot's recorded observations
    ``scans (T, n_beams)``, ``poses (T, 3)``, ``pose_covs (T, 3, 3)`` at once (one compiled
    pass over the frames instead of one parse per frame): ``T`` observations that
    ``observe`` takes as parsed. With ``odom (T, 2)`` each also holds ``obs["odom"]``, as the
    env's observations do.

    Raises:
        ValueError: naming the agent and the field at fault: the message
            :func:`parse_observation` gives for the first bad frame.
    """
    frame = parsed_frames(scans, poses, pose_covs, n_beams, agent, odom)
    return [frame(k) for k in range(len(pose_covs))]


def parsed_frames(
    scans: np.ndarray, poses: np.ndarray, pose_covs: np.ndarray, n_beams: int, agent: str,
    odom: np.ndarray | None = None,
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
    if odom is not None:
        try:
            odom = np.array(odom, dtype=np.float64, order="C")
        except (TypeError, ValueError) as e:
            raise ValueError(f"agent {agent!r}: odometry is not numeric: {e}") from None
        if odom.shape != (T, 2):
            raise ValueError(f"agent {agent!r}: recorded odometry must have shape (T, 2), "
                             f"got {odom.shape}")
        odom.setflags(write=False)
    out = np.empty((T, 3, 3))
    code = np.empty(T, np.int64)
    var = np.empty(T)
    _pose_checks_frames(pose, cov, out, code, var)
    for k in np.flatnonzero(code).tolist():  # raises as parse_observation, or decides eigh
        obs = {"scan": scan[k], "pose": pose[k], "pose_cov": cov[k]}
        _, _, out[k], var[k] = parse_observation_with_variance(obs, n_beams, agent)
    for a in (scan, pose, out):  # what the frames hand out was checked: keep it so
        a.setflags(write=False)
    variances = var.tolist()
    new, cls = object.__new__, ParsedObservation

    if odom is None:
        def frame(k: int) -> ParsedObservation:
            p = new(cls)
            p.scan, p.pose, p.pose_cov, p.position_variance = (scan[k], pose[k], out[k],
                                                               variances[k])
            p.odom = None
            return p
    else:
        def frame(k: int) -> ParsedObservation:
            p = new(cls)
            p.scan, p.pose, p.pose_cov, p.position_variance = (scan[k], pose[k], out[k],
                                                               variances[k])
            p.odom = odom[k]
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
    positive definite: :func:`~trackers.numerics.linalg.clearly_positive_definite_3x3`), ``_BAD_POSE`` (not finite),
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
    if not clearly_positive_definite_3x3(c00, s01, s02, c11, s12, c22, scale):
        return _UNDECIDED_COV, var
    return 0, var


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


def check_detections(z: np.ndarray, R: np.ndarray, agent: str) -> None:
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
