"""Frame alignment between two robots' map frames from objects both of them track (MOTLEE).

Each robot's map frame drifts with its localisation error, so a neighbour's estimates must be
brought into the own frame by a transform that is itself estimated. After MOTLEE, dynamic
objects seen by both robots serve as transient landmarks: at each instant, the positions of
the same object measured by the two robots are one correspondence of the rigid transform

    p_own = R(theta) p_nbr + t,        params = (tx, ty, theta)   (m, m, rad)

from the neighbour's frame to the own frame. :class:`FrameAligner` keeps a sliding window of
candidate correspondences (every own detection paired with every neighbour detection of the
same instant; which pairs are true is unknown, in particular before any alignment exists) and
estimates the transform robustly:

1. hypotheses from minimal samples: two candidate pairs of one instant whose inter-object
   distances agree in both frames (rigid motion preserves distances: the pairwise-consistency
   check), plus the last accepted transform;
2. MSAC scoring over the whole window (truncated squared residual), best hypothesis wins;
3. inliers (residual below ``inlier_distance``, one partner per object and instant) refined by
   weighted least squares (:func:`kabsch_2d`: Arun/Kabsch in 2D with the reflection fix),
   weights the inverse of the pair's position variance;
4. uncertainty: the Gauss-Newton covariance ``(sum J_k^T J_k / s_k)^-1`` of the parameters,
   scaled by the a-posteriori variance factor (when residuals exceed their covariances) and by
   ``n_pairs / n_independent`` (consecutive detections of one object are correlated through the
   robots' localisation errors, so only one pair per object and ``decorrelation_time`` counts
   as independent);
5. acceptance: enough inlier pairs (``min_pairs``), at least ``min_objects`` distinct objects,
   a spread of at least ``min_spread`` along the minor principal axis of the inlier positions
   (collinear geometry is rejected: it leaves the correspondence search a symmetric
   ambiguity and the rotation rests on a single direction), and consistency with the previous
   transform (Mahalanobis test with the growth allowed by the drift rates). A rejected
   estimate keeps the previous one; the reason is counted in :attr:`FrameAligner.stats`.
   After ``max_inconsistent`` consecutive well-conditioned estimates that contradict the
   previous one but agree with each other, and rest on at least ``reset_min_objects`` objects,
   the new one is accepted anyway (``alignment_reset``): the previous was wrong or the frames
   jumped.

Temporal support guards against coincidental fits (two straight trajectories can be mapped
onto each other by some rigid motion): a correspondence (own object, neighbour object) stays
an inlier only if it is one at no less than ``min_pair_support`` of the instants at which both
objects were seen; a true correspondence holds at (nearly) all of them.

:func:`transform_states` and :func:`transform_measurements` apply a transform to means and
covariances, adding the alignment uncertainty through the Jacobian w.r.t. (tx, ty, theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

__all__ = [
    "ALIGNMENT_STATUSES",
    "AlignerConfig",
    "Alignment",
    "FrameAligner",
    "kabsch_2d",
    "rotation",
    "transform_from_two_pairs",
    "transform_measurements",
    "transform_states",
    "wrap_angle",
]

#: Outcomes of :meth:`FrameAligner.update` (each counted as ``alignment_<status>``).
ALIGNMENT_STATUSES = ("accepted", "reset", "few_objects", "few_pairs", "collinear",
                      "inconsistent")

_J2 = np.array([[0.0, -1.0], [1.0, 0.0]])  # d R(theta) / d theta = R(theta) @ _J2


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` of angles ``theta (...)`` in rad."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty(np.shape(c) + (2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    return out


def kabsch_2d(p: np.ndarray, q: np.ndarray, w: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """Weighted least-squares rigid transform with ``p ~ R q + t`` (Arun et al. / Kabsch).

    Args:
        p: ``(N, 2)`` target points (own frame).
        q: ``(N, 2)`` source points (neighbour frame), N >= 2, not all coincident.
        w: ``(N,)`` non-negative weights (default 1), not all 0.

    Returns:
        ``params (3,)`` = (tx, ty, theta) minimising ``sum w |p - R q - t|^2`` over proper
        rotations (det R = +1: the SVD solution is corrected when it is a reflection), and the
        weighted sum of squared residuals.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"p and q must both be (N >= 2, 2), got {p.shape}, {q.shape}")
    w = np.ones(len(p)) if w is None else np.asarray(w, dtype=np.float64)
    if w.shape != (len(p),) or (w < 0).any() or not w.sum() > 0:
        raise ValueError("w must be (N,) non-negative with a positive sum")
    wn = w / w.sum()
    pc = wn @ p
    qc = wn @ q
    C = (q - qc).T @ ((p - pc) * wn[:, None])  # sum w q' p'^T
    U, _, Vt = np.linalg.svd(C)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    Rm = Vt.T @ np.diag([1.0, d]) @ U.T
    theta = math.atan2(Rm[1, 0], Rm[0, 0])
    Rm = rotation(theta)
    t = pc - Rm @ qc
    r = p - q @ Rm.T - t
    return np.array([t[0], t[1], theta]), float(w @ np.einsum("ni,ni->n", r, r))


def transform_from_two_pairs(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Exact rigid transforms from minimal samples: ``p (K, 2, 2)``, ``q (K, 2, 2)`` hold two
    corresponding points per sample; returns ``params (K, 3)`` mapping the q's onto the p's
    (rotation from the directions of the two segments, translation through their midpoints)."""
    dp = p[:, 1] - p[:, 0]
    dq = q[:, 1] - q[:, 0]
    theta = np.arctan2(dp[:, 1], dp[:, 0]) - np.arctan2(dq[:, 1], dq[:, 0])
    theta = wrap_angle(theta)
    Rm = rotation(theta)
    t = p.mean(axis=1) - np.einsum("kij,kj->ki", Rm, q.mean(axis=1))
    return np.column_stack([t, theta])


def _jacobian_rows(params: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``d(R q + t)/d(tx, ty, theta)`` for points ``q (N, 2)`` -> ``(N, 2, 3)``."""
    Rm = rotation(params[2])
    J = np.zeros((len(q), 2, 3))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    J[:, :, 2] = q @ (Rm @ _J2).T
    return J


def transform_states(params: np.ndarray, cov: np.ndarray | None, x: np.ndarray,
                     P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring track states from the neighbour frame into the own frame.

    Positions map by ``R p + t``, velocities by ``R v``; the covariance is
    ``G P G^T + J cov J^T`` with ``G`` the rotation acting on [x, vx, y, vy] and ``J`` the
    (4, 3) Jacobian of the mapped state w.r.t. (tx, ty, theta).

    Args:
        params: (3,) transform (tx, ty, theta) neighbour -> own.
        cov: (3, 3) its covariance, or None for an exact transform.
        x: (n, 4) states; P: (n, 4, 4) covariances, in the neighbour frame.

    Returns:
        ``x' (n, 4)``, ``P' (n, 4, 4)`` in the own frame.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 4)
    P = np.asarray(P, dtype=np.float64).reshape(-1, 4, 4)
    Rm = rotation(params[2])
    G = np.zeros((4, 4))
    G[::2, ::2] = Rm
    G[1::2, 1::2] = Rm
    xo = x @ G.T
    xo[:, 0] += params[0]
    xo[:, 2] += params[1]
    Po = G @ P @ G.T
    if cov is not None and len(x):
        dR = Rm @ _J2
        J = np.zeros((len(x), 4, 3))
        J[:, 0, 0] = 1.0
        J[:, 2, 1] = 1.0
        J[:, [0, 2], 2] = x[:, [0, 2]] @ dR.T
        J[:, [1, 3], 2] = x[:, [1, 3]] @ dR.T
        Po = Po + J @ np.asarray(cov, dtype=np.float64) @ np.swapaxes(J, 1, 2)
    return xo, 0.5 * (Po + np.swapaxes(Po, 1, 2))


def transform_measurements(params: np.ndarray, cov: np.ndarray | None, z: np.ndarray,
                           R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring position measurements ``z (m, 2)``, ``R (m, 2, 2)`` from the neighbour frame into
    the own frame: ``R(theta) z + t`` and ``Rot R Rot^T + J cov J^T`` (J = d(Rot z + t)/d params).
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 2, 2)
    Rm = rotation(params[2])
    zo = z @ Rm.T + params[:2]
    Ro = Rm @ R @ Rm.T
    if cov is not None and len(z):
        J = _jacobian_rows(params, z)
        Ro = Ro + J @ np.asarray(cov, dtype=np.float64) @ np.swapaxes(J, 1, 2)
    return zo, 0.5 * (Ro + np.swapaxes(Ro, 1, 2))


def _pair_keys(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dense int64 keys, equal exactly where both ``a`` and ``b`` are equal."""
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    return ia.reshape(-1) * (int(ib.max(initial=0)) + 1) + ib.reshape(-1)


@dataclass(frozen=True)
class AlignerConfig:
    """Parameters of :class:`FrameAligner` (m, rad, s).

    Attributes:
        window: length in s of the sliding window of correspondences (default 10 s).
        max_samples: most candidate pairs kept (newest first; default 3000).
        update_interval: re-estimate at most every this many s (default 0.5 s).
        min_pairs: fewest inlier pairs to accept (default 10).
        min_objects: fewest distinct objects among the inliers (default 2).
        min_spread: least std (m) of the inlier positions along their minor principal axis
            (default 0.5 m); below it the geometry counts as collinear.
        inlier_distance: residual (m) below which a pair is an inlier (default 0.4 m).
        distance_tolerance: two pairs of one instant form a hypothesis only if their
            inter-object distances in both frames differ by less than this (default 0.3 m).
        min_baseline: ... and the two objects are at least this far apart (default 0.5 m).
        hypothesis_instants: instants of the window that minimal samples are drawn from
            (evenly spread, newest included; default 8).
        max_hypotheses: cap on scored hypotheses (default 150).
        score_samples: hypotheses are scored on at most this many pairs of the window,
            evenly spread (default 1000); the refinement uses all of them.
        decorrelation_time: s after which two pairs of one object count as independent for
            the covariance (default 1 s).
        drift_translation_std: m/sqrt(s) random-walk rate of the transform's translation
            (default 0.02): how fast the relative frame may drift, used both to age the
            covariance of the current transform and in the consistency test.
        drift_rotation_std: rad/sqrt(s) same for the rotation (default 0.005).
        consistency_probability: chi-square(3) probability of the consistency gate
            (default 0.999).
        max_inconsistent: consecutive mutually consistent estimates that contradict the
            accepted one after which the newest is accepted (default 5).
        reset_min_objects: fewest distinct objects such an overriding estimate needs
            (default 3).
        min_pair_support: least fraction of co-observed instants at which a correspondence
            must be an inlier to count (default 0.7).
        prior: transform assumed before any estimate (default identity: the map frames all
            start as the world frame); None for none (nothing is fused until aligned).
        prior_std: (translation m, rotation rad) std of the prior (default 0.2 m, 0.02 rad).
    """

    window: float = 10.0
    max_samples: int = 3000
    update_interval: float = 0.5
    min_pairs: int = 10
    min_objects: int = 2
    min_spread: float = 0.5
    inlier_distance: float = 0.4
    distance_tolerance: float = 0.3
    min_baseline: float = 0.5
    hypothesis_instants: int = 8
    max_hypotheses: int = 150
    score_samples: int = 1000
    decorrelation_time: float = 1.0
    drift_translation_std: float = 0.02
    drift_rotation_std: float = 0.005
    consistency_probability: float = 0.999
    max_inconsistent: int = 5
    reset_min_objects: int = 3
    min_pair_support: float = 0.7
    prior: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
    prior_std: tuple[float, float] = (0.2, 0.02)

    def __post_init__(self) -> None:
        pos = ("window", "update_interval", "min_spread", "inlier_distance",
               "distance_tolerance", "decorrelation_time")
        for name in pos:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"AlignerConfig.{name} must be finite and >= 0, got {v!r}")
        for name in ("window", "inlier_distance", "distance_tolerance", "decorrelation_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AlignerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("drift_translation_std", "drift_rotation_std", "min_baseline"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"AlignerConfig.{name} must be finite and >= 0, got {v!r}")
        for name, lo in (("max_samples", 2), ("min_pairs", 2), ("min_objects", 2),
                         ("hypothesis_instants", 1), ("max_hypotheses", 1), ("score_samples", 10),
                         ("max_inconsistent", 1), ("reset_min_objects", 2)):
            v = getattr(self, name)
            if not isinstance(v, int) or v < lo:
                raise ValueError(f"AlignerConfig.{name} must be an int >= {lo}, got {v!r}")
        if not 0 <= self.min_pair_support <= 1:
            raise ValueError("AlignerConfig.min_pair_support must be in [0, 1], got "
                             f"{self.min_pair_support!r}")
        if not 0 < self.consistency_probability < 1:
            raise ValueError("AlignerConfig.consistency_probability must be in (0, 1), got "
                             f"{self.consistency_probability!r}")
        if self.prior is not None and (len(self.prior) != 3
                                       or not all(math.isfinite(v) for v in self.prior)):
            raise ValueError(f"AlignerConfig.prior must be None or 3 finite numbers, got "
                             f"{self.prior!r}")
        if len(self.prior_std) != 2 or not all(math.isfinite(v) and v > 0
                                               for v in self.prior_std):
            raise ValueError(f"AlignerConfig.prior_std must be 2 finite numbers > 0, got "
                             f"{self.prior_std!r}")

    @property
    def drift_cov_rate(self) -> np.ndarray:
        """(3, 3) covariance growth per second of (tx, ty, theta)."""
        return np.diag([self.drift_translation_std ** 2, self.drift_translation_std ** 2,
                        self.drift_rotation_std ** 2])


@dataclass(frozen=True)
class Alignment:
    """One estimate of the neighbour -> own transform.

    Attributes:
        params: (3,) (tx, ty, theta) in m, m, rad.
        cov: (3, 3) covariance of params at ``stamp`` (use :meth:`aged` for a later time).
        stamp: s, when it was estimated (the prior: the first time the aligner saw data).
        n_pairs: inlier pairs it rests on (0 for the prior).
        n_objects: distinct objects among them.
    """

    params: np.ndarray
    cov: np.ndarray
    stamp: float
    n_pairs: int = 0
    n_objects: int = 0

    def aged(self, t: float, drift_cov_rate: np.ndarray) -> Alignment:
        """The same transform with its covariance grown by the drift over ``t - stamp``."""
        dt = max(0.0, t - self.stamp)
        return Alignment(self.params, self.cov + dt * drift_cov_rate, self.stamp,
                         self.n_pairs, self.n_objects)


class FrameAligner:
    """Sliding-window robust estimator of one neighbour's frame relative to the own frame.

    Use: :meth:`add_pairs` with the detections of both robots at one instant, then
    :meth:`update` (re-estimates when due) and :meth:`current` (the accepted transform with its
    aged covariance, or None before any when the config has no prior).
    """

    def __init__(self, config: AlignerConfig = AlignerConfig()):
        self.config = config
        self._t = np.zeros(0)
        self._a = np.zeros(0, np.int64)
        self._b = np.zeros(0, np.int64)
        self._p = np.zeros((0, 2))
        self._q = np.zeros((0, 2))
        self._s = np.zeros(0)
        self._key_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._triu: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # np.triu_indices(n, 1)
        self._accepted: Alignment | None = None
        self._inconsistent = 0
        self._candidate: Alignment | None = None
        self._last_update: float | None = None
        self.stats: dict[str, int] = {f"alignment_{s}": 0 for s in ALIGNMENT_STATUSES}

    @property
    def n_samples(self) -> int:
        """Candidate pairs currently in the window."""
        return len(self._t)

    def add_pairs(self, t: float, own_ids: np.ndarray, own_z: np.ndarray, own_R: np.ndarray,
                  nbr_ids: np.ndarray, nbr_z: np.ndarray, nbr_R: np.ndarray) -> None:
        """Add every (own detection, neighbour detection) combination of instant ``t`` (s).

        Args:
            own_ids, own_z, own_R: ``(m,)`` own track ids, ``(m, 2)`` own-frame positions and
                ``(m, 2, 2)`` covariances of the own detections at ``t``.
            nbr_ids, nbr_z, nbr_R: the same for the neighbour's detections (neighbour frame).
        """
        own_z = np.asarray(own_z, dtype=np.float64).reshape(-1, 2)
        nbr_z = np.asarray(nbr_z, dtype=np.float64).reshape(-1, 2)
        own_R = np.asarray(own_R, dtype=np.float64).reshape(-1, 2, 2)
        nbr_R = np.asarray(nbr_R, dtype=np.float64).reshape(-1, 2, 2)
        own_ids = np.asarray(own_ids, dtype=np.int64).reshape(-1)
        nbr_ids = np.asarray(nbr_ids, dtype=np.int64).reshape(-1)
        if not (len(own_ids) == len(own_z) == len(own_R)) or not (
                len(nbr_ids) == len(nbr_z) == len(nbr_R)):
            raise ValueError("add_pairs: ids, z and R must have equal lengths")
        if not (np.isfinite(own_z).all() and np.isfinite(nbr_z).all() and math.isfinite(t)):
            raise ValueError("add_pairs: t and positions must be finite")
        m, k = len(own_ids), len(nbr_ids)
        if m == 0 or k == 0:
            return
        ia, ib = np.repeat(np.arange(m), k), np.tile(np.arange(k), m)
        s = 0.5 * (np.trace(own_R, axis1=1, axis2=2)[ia] + np.trace(nbr_R, axis1=1, axis2=2)[ib])
        self._t = np.concatenate([self._t, np.full(m * k, float(t))])
        self._a = np.concatenate([self._a, own_ids[ia]])
        self._b = np.concatenate([self._b, nbr_ids[ib]])
        self._p = np.concatenate([self._p, own_z[ia]])
        self._q = np.concatenate([self._q, nbr_z[ib]])
        self._s = np.concatenate([self._s, np.maximum(s, 1e-12)])
        self._key_cache = None

    def _trim(self, t: float) -> None:
        keep = self._t >= t - self.config.window
        if keep.sum() > self.config.max_samples:
            keep &= np.arange(len(keep)) >= len(keep) - self.config.max_samples
        if not keep.all():
            self._t, self._a, self._b = self._t[keep], self._a[keep], self._b[keep]
            self._p, self._q, self._s = self._p[keep], self._q[keep], self._s[keep]
            self._key_cache = None

    def current(self, t: float) -> Alignment | None:
        """The accepted transform with its covariance aged to ``t`` (s); the prior (aged from
        the first data) before any estimate, or None without a prior."""
        if self._accepted is None:
            return None
        return self._accepted.aged(t, self.config.drift_cov_rate)

    def _ensure_prior(self, t: float) -> None:
        c = self.config
        if self._accepted is None and c.prior is not None:
            ts, rs = c.prior_std
            self._accepted = Alignment(np.array(c.prior, dtype=np.float64),
                                       np.diag([ts ** 2, ts ** 2, rs ** 2]), float(t))

    def update(self, t: float) -> str | None:
        """Re-estimate from the window at time ``t`` (s) if ``update_interval`` has passed.

        Returns:
            None when not due, else the status (one of :data:`ALIGNMENT_STATUSES`), which is
            also counted in :attr:`stats`.
        """
        self._ensure_prior(t)
        c = self.config
        if self._last_update is not None and t - self._last_update < c.update_interval:
            return None
        self._last_update = t
        self._trim(t)
        status, est = self._estimate(t)
        if est is not None:
            status = self._gate(t, est)
        self.stats[f"alignment_{status}"] += 1
        return status

    def _consistent(self, a: Alignment, b: Alignment, t: float) -> bool:
        """Whether two estimates agree (chi-square(3) test on their difference, each aged)."""
        rate = self.config.drift_cov_rate
        a, b = a.aged(t, rate), b.aged(t, rate)
        d = b.params - a.params
        d[2] = wrap_angle(d[2])
        m2 = float(d @ np.linalg.solve(a.cov + b.cov, d))
        return m2 <= chi2.ppf(self.config.consistency_probability, 3)

    def _gate(self, t: float, est: Alignment) -> str:
        c = self.config
        prev = self._accepted
        if prev is None or self._consistent(prev, est, t):
            self._inconsistent = 0
            self._candidate = None
            self._accepted = est
            return "accepted"
        if self._candidate is not None and self._consistent(self._candidate, est, t):
            self._inconsistent += 1
        else:
            self._candidate, self._inconsistent = est, 1
        if self._inconsistent >= c.max_inconsistent and est.n_objects >= c.reset_min_objects:
            self._inconsistent = 0
            self._candidate = None
            self._accepted = est
            return "reset"
        return "inconsistent"

    def _hypotheses(self) -> np.ndarray:
        """Candidate transforms (K, 3) from distance-consistent minimal samples."""
        c = self.config
        times = np.unique(self._t)
        if len(times) > c.hypothesis_instants:
            pick = np.unique(np.round(np.linspace(0, len(times) - 1,
                                                  c.hypothesis_instants)).astype(int))
            times = times[pick]
        # candidate pairs of every instant, newest instant first (they survive the cap),
        # then the tests and the minimal-sample transforms on all of them at once
        ii, jj = [], []
        for tau in times[::-1]:
            idx = np.flatnonzero(self._t == tau)
            if len(idx) < 2:
                continue
            tri = self._triu.get(len(idx))
            if tri is None:
                tri = self._triu[len(idx)] = np.triu_indices(len(idx), 1)
            ii.append(idx[tri[0]])
            jj.append(idx[tri[1]])
        out = []
        if ii:
            i, j = np.concatenate(ii), np.concatenate(jj)
            ok = (self._a[i] != self._a[j]) & (self._b[i] != self._b[j])
            dp = np.linalg.norm(self._p[i] - self._p[j], axis=1)
            dq = np.linalg.norm(self._q[i] - self._q[j], axis=1)
            ok &= (np.abs(dp - dq) < c.distance_tolerance) & (dp >= c.min_baseline)
            i, j = i[ok], j[ok]
            if len(i):
                out.append(transform_from_two_pairs(np.stack([self._p[i], self._p[j]], 1),
                                                    np.stack([self._q[i], self._q[j]], 1)))
        hyp = np.concatenate(out) if out else np.zeros((0, 3))
        if len(hyp) > c.max_hypotheses:
            hyp = hyp[np.unique(np.round(np.linspace(0, len(hyp) - 1,
                                                     c.max_hypotheses)).astype(int))]
        if self._accepted is not None:
            hyp = np.vstack([self._accepted.params[None], hyp])
        return hyp

    def _residuals2(self, params: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """(K, N) squared residual distances of the pairs ``idx`` (default all) under every
        transform of ``params (K, 3)``."""
        p, q = (self._p, self._q) if idx is None else (self._p[idx], self._q[idx])
        c = np.cos(params[:, 2:3])
        s = np.sin(params[:, 2:3])
        q0, q1 = q[:, 0], q[:, 1]
        # ex = p_x - (c q_x - s q_y + t_x), ey = p_y - (s q_x + c q_y + t_y), evaluated in
        # place (same operations in the same order; (K, N) temporaries are large)
        ex = np.multiply(c, q0)
        tmp = np.multiply(s, q1)
        ex -= tmp
        ex += params[:, 0:1]
        np.subtract(p[:, 0], ex, out=ex)
        ey = np.multiply(s, q0, out=tmp)
        ey += np.multiply(c, q1)
        ey += params[:, 1:2]
        np.subtract(p[:, 1], ey, out=ey)
        ex *= ex
        ey *= ey
        ex += ey
        return ex

    def _keys(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pair keys of (instant, own object), (instant, neighbour object) and (own object,
        neighbour object) of the window, computed once per window state."""
        if self._key_cache is None:
            self._key_cache = (_pair_keys(self._t, self._a), _pair_keys(self._t, self._b),
                               _pair_keys(self._a, self._b))
        return self._key_cache

    def _one_to_one(self, inl: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Keep, per instant and object (on either side), only the inlier of least residual."""
        idx = np.flatnonzero(inl)
        idx = idx[np.argsort(r[idx], kind="stable")]
        for key in self._keys()[:2]:
            _, first = np.unique(key[idx], return_index=True)
            idx = idx[np.sort(first)]
        out = np.zeros_like(inl)
        out[idx] = True
        return out

    def _inliers(self, params: np.ndarray) -> np.ndarray:
        """Inlier mask under ``params``: residual below ``inlier_distance``, one partner per
        object and instant, and temporal support of the correspondence."""
        c = self.config
        r = self._residuals2(params[None])[0]
        inl = self._one_to_one(r < c.inlier_distance ** 2, r)
        if c.min_pair_support > 0 and inl.any():
            key = self._keys()[2]
            total = np.bincount(key)
            hits = np.bincount(key[inl], minlength=len(total))
            frac = np.divide(hits, total, out=np.zeros(len(total)), where=total > 0)
            inl &= frac[key] >= c.min_pair_support
        return inl

    def _estimate(self, t: float) -> tuple[str, Alignment | None]:
        c = self.config
        if min(len(np.unique(self._a)), len(np.unique(self._b))) < c.min_objects:
            return "few_objects", None
        hyp = self._hypotheses()
        if len(hyp) == 0:
            return "few_objects", None
        d2 = c.inlier_distance ** 2
        n = len(self._t)
        score = None if n <= c.score_samples else np.unique(
            np.round(np.linspace(0, n - 1, c.score_samples)).astype(np.int64))
        r2 = self._residuals2(hyp, score)
        cost = np.minimum(r2, d2, out=r2).sum(axis=1)
        params = hyp[int(np.argmin(cost))]
        for _ in range(3):
            inl = self._inliers(params)
            if inl.sum() < 2:
                return "few_pairs", None
            params, _ = kabsch_2d(self._p[inl], self._q[inl], 1.0 / self._s[inl])
        inl = self._inliers(params)
        n = int(inl.sum())
        n_obj = min(len(np.unique(self._a[inl])), len(np.unique(self._b[inl])))
        if n_obj < c.min_objects:
            return "few_objects", None
        if n < c.min_pairs:
            return "few_pairs", None
        q, w = self._q[inl], 1.0 / self._s[inl]
        qc = (w / w.sum()) @ q
        scatter = ((q - qc) * (w / w.sum())[:, None]).T @ (q - qc)
        if math.sqrt(max(np.linalg.eigvalsh(scatter)[0], 0.0)) < c.min_spread:
            return "collinear", None
        J = _jacobian_rows(params, q)
        info = np.einsum("nki,nkj,n->ij", J, J, w)
        res = self._p[inl] - (q @ rotation(params[2]).T + params[:2])
        var_factor = float(np.einsum("ni,ni,n->", res, res, w)) / max(1, 2 * n - 3)
        blocks = np.column_stack([self._a[inl], np.floor(self._t[inl] / c.decorrelation_time)])
        n_indep = len(np.unique(blocks, axis=0))
        cov = np.linalg.inv(info) * max(1.0, var_factor) * (n / n_indep)
        return "accepted", Alignment(params, 0.5 * (cov + cov.T), float(t), n, n_obj)
