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
        rotations (det R = +1; in closed form, equal to the SVD solution with the reflection
        fix up to rounding), and the weighted sum of squared residuals.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"p and q must both be (N >= 2, 2), got {p.shape}, {q.shape}")
    w = np.ones(len(p)) if w is None else np.asarray(w, dtype=np.float64)
    if w.shape != (len(p),) or (w < 0).any() or not w.sum() > 0:
        raise ValueError("w must be (N,) non-negative with a positive sum")
    params = _kabsch_params(p, q, w)
    Rm = rotation(params[2])
    r = p - q @ Rm.T - params[:2]
    return params, float(w @ np.einsum("ni,ni->n", r, r))


def _kabsch_params(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """:func:`kabsch_2d`'s params without validation: ``p, q (N, 2)`` float64, ``w (N,)``
    valid (the aligner's own arrays)."""
    X = np.empty((5, len(p)))
    X[:2] = p.T
    X[2:4] = q.T
    X[4] = w
    return _kabsch_columns(X)[0]


def _kabsch_columns(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted 2D Kabsch in closed form on the columns ``X (5, N)`` = (p_x, p_y, q_x, q_y,
    w): returns ``params (3,)``, the normalised weights ``wn (N,)`` and the weighted
    centred source coordinates ``wn * (q - q_c)`` as ``(2, N)`` (reused by the caller).

    With ``p', q'`` centred on the weighted centroids, ``sum w |p' - R q'|^2`` is least where
    ``cos(theta) A + sin(theta) B`` is largest, ``A = sum w p'.q'``, ``B = sum w q' x p'``:
    ``theta = atan2(B, A)``, the proper rotation the SVD solution with the reflection fix
    gives (equal up to rounding)."""
    wt = X[4]
    wn = wt / wt.sum()
    cen = X[:4] @ wn
    D = X[:4] - cen[:, None]
    Dq = D[2:] * wn
    (m00, m01), (m10, m11) = (Dq @ D[:2].T).tolist()  # m_ab = sum wn q'_a p'_b
    theta = math.atan2(m01 - m10, m00 + m11)
    c, s = math.cos(theta), math.sin(theta)
    pcx, pcy, qcx, qcy = cen.tolist()
    return (np.array([pcx - (c * qcx - s * qcy), pcy - (s * qcx + c * qcy), theta]), wn,
            np.stack((Dq, D[2:])))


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


def _transform_parts(params: np.ndarray) -> tuple[float, float, float, float]:
    """``(tx, ty, cos theta, sin theta)`` of a transform ``params (3,)`` as Python floats."""
    tx, ty, th = params.tolist()
    return tx, ty, math.cos(th), math.sin(th)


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
        ``x' (n, 4)``, ``P' (n, 4, 4)`` in the own frame (``P'`` exactly symmetric).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 4)
    P = np.asarray(P, dtype=np.float64).reshape(-1, 4, 4)
    tx, ty, c, s = _transform_parts(np.asarray(params, dtype=np.float64))
    G = np.array([[c, 0.0, -s, 0.0], [0.0, c, 0.0, -s], [s, 0.0, c, 0.0], [0.0, s, 0.0, c]])
    xo = x @ G.T
    xo[:, 0] += tx
    xo[:, 2] += ty
    W = G @ P @ G.T
    if cov is not None and len(x):
        # J = [e_x, e_y, g] with g = dG/dtheta x, so J cov J^T = K0 + g a^T + a g^T
        # + c22 g g^T (K0: cov's translation block on the position entries, a: its
        # translation-rotation column there); written as sym(g w^T) + K0, w = 2 a + c22 g.
        (c00, c01, c02), (_, c11, c12), (_, _, c22) = np.asarray(cov, np.float64).tolist()
        dG = np.array([[-s, 0.0, -c, 0.0], [0.0, -s, 0.0, -c], [c, 0.0, -s, 0.0],
                       [0.0, c, 0.0, -s]])
        g = x @ dG.T
        w = c22 * g + np.array([2.0 * c02, 0.0, 2.0 * c12, 0.0])
        W += g[:, :, None] * w[:, None, :]
        Po = 0.5 * (W + W.transpose(0, 2, 1))
        Po += np.array([[c00, 0.0, c01, 0.0], [0.0, 0.0, 0.0, 0.0], [c01, 0.0, c11, 0.0],
                        [0.0, 0.0, 0.0, 0.0]])
        return xo, Po
    return xo, 0.5 * (W + W.transpose(0, 2, 1))


def _transform_states_and_measurements(
        params: np.ndarray, cov: np.ndarray | None, x: np.ndarray, P: np.ndarray,
        z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`transform_states` of float64 ``x (n, 4)``, ``P (n, 4, 4)`` and
    :func:`transform_measurements` of float64 ``z (k, 2)``, ``R (k, 2, 2)`` in one pass: a
    measurement maps like a state of zero velocity whose covariance is ``R`` on the position
    entries (the same formulas, up to rounding). Returns ``x' (n, 4)``, ``P' (n, 4, 4)``,
    ``z' (k, 2)``, ``R' (k, 2, 2)`` (views of shared arrays)."""
    n = len(x)
    X = np.zeros((n + len(z), 4))
    X[:n] = x
    X[n:, ::2] = z
    PP = np.zeros((n + len(z), 4, 4))
    PP[:n] = P
    PP[n:, ::2, ::2] = R
    xo, Po = transform_states(params, cov, X, PP)
    return xo[:n], Po[:n], xo[n:, ::2], Po[n:, ::2, ::2]


def transform_measurements(params: np.ndarray, cov: np.ndarray | None, z: np.ndarray,
                           R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring position measurements ``z (m, 2)``, ``R (m, 2, 2)`` from the neighbour frame into
    the own frame: ``R(theta) z + t`` and ``Rot R Rot^T + J cov J^T`` (J = d(Rot z + t)/d params;
    the result exactly symmetric). A measurement maps like a state of zero velocity, so this is
    :func:`transform_states` on those states.
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 2, 2)
    _, _, zo, Ro = _transform_states_and_measurements(params, cov, np.zeros((0, 4)),
                                                      np.zeros((0, 4, 4)), z, R)
    return np.ascontiguousarray(zo), np.ascontiguousarray(Ro)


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
        out = object.__new__(Alignment)  # the frozen dataclass's fields, set as __init__ would
        out.__dict__.update(params=self.params, cov=self.cov + dt * drift_cov_rate,
                            stamp=self.stamp, n_pairs=self.n_pairs, n_objects=self.n_objects)
        return out


def _even_positions(n: int, num: int) -> np.ndarray:
    """``np.round(np.linspace(0, n - 1, num)).astype(np.int64)`` (the same operations,
    without the generic overhead); for ``n > num`` the positions are distinct (spacing
    > 1), so ``np.unique`` of them would be a no-op."""
    if num == 1:
        return np.zeros(1, np.int64)
    y = np.arange(num, dtype=np.float64)
    y *= np.float64(n - 1) / (num - 1)
    y[-1] = n - 1
    return np.rint(y).astype(np.int64)


def _dense_ranks(ids: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of distinct values of the int64 ``ids (n,)`` and each one's rank among them
    (``np.unique``'s inverse), through a table when their span is small."""
    if len(ids) == 0:
        return 0, np.zeros(0, np.int64)
    lo, hi = int(ids.min()), int(ids.max())
    if hi - lo > 4 * len(ids) + 4096:
        u, inv = np.unique(ids, return_inverse=True)
        return len(u), inv.reshape(-1)
    rel = ids - lo
    present = np.zeros(hi - lo + 1, np.int64)
    present[rel] = 1
    rank = np.cumsum(present)
    return int(rank[-1]), rank[rel] - 1


class _Window:
    """Arrays of one window state that the estimation derives once and reuses: the pairs,
    contiguous coordinate columns, dense object indices, instants and grouping keys."""

    __slots__ = ("X", "a", "b", "inv_a", "inv_b", "k_ab", "k_ta", "k_tb", "p", "p0",
                 "p1", "q", "q0", "q1", "s", "starts", "stops", "t", "times", "total_ab")


_F_SCALE = np.array([-2.0, -2.0, -2.0, -2.0, 2.0, 2.0])  # of the features c, s, t, ...
_F_SCALE.flags.writeable = False

#: Elements per (hypotheses x pairs) block of the MSAC scoring: small enough that the block's
#: temporaries stay in cache (the rows are independent, so blocking does not change results).
_SCORE_BLOCK = 32768


class FrameAligner:
    """Sliding-window robust estimator of one neighbour's frame relative to the own frame.

    Use: :meth:`add_pairs` with the detections of both robots at one instant, then
    :meth:`update` (re-estimates when due) and :meth:`current` (the accepted transform with its
    aged covariance, or None before any when the config has no prior).
    """

    def __init__(self, config: AlignerConfig = AlignerConfig()):
        self.config = config
        # window rows [lo, hi) of preallocated buffers, in insertion order (oldest first)
        self._lo = self._hi = 0
        self._alloc(256)
        self._triu: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # np.triu_indices(n, 1)
        self._gate_m2 = float(chi2.ppf(config.consistency_probability, 3))
        self._rate = config.drift_cov_rate  # computed once: the property builds it anew
        self._accepted: Alignment | None = None
        self._inconsistent = 0
        self._candidate: Alignment | None = None
        self._last_update: float | None = None
        self.stats: dict[str, int] = {f"alignment_{s}": 0 for s in ALIGNMENT_STATUSES}

    def _alloc(self, cap: int) -> None:
        """Move the window rows to the front of fresh buffers of ``cap`` rows."""
        lo, hi = self._lo, self._hi
        bufs = []
        for name, shape, dtype in (("_bt", (), np.float64), ("_ba", (), np.int64),
                                   ("_bb", (), np.int64), ("_bp", (2,), np.float64),
                                   ("_bq", (2,), np.float64), ("_bs", (), np.float64)):
            new = np.empty((cap, *shape), dtype)
            if hi > lo:
                new[:hi - lo] = getattr(self, name)[lo:hi]
            bufs.append((name, new))
        for name, new in bufs:
            setattr(self, name, new)
        self._lo, self._hi = 0, hi - lo

    @property
    def n_samples(self) -> int:
        """Candidate pairs currently in the window."""
        return self._hi - self._lo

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
        self._add_pairs_trusted(float(t), own_ids, own_z, own_R, nbr_ids, nbr_z, nbr_R)

    def _add_pairs_trusted(self, t: float, own_ids: np.ndarray, own_z: np.ndarray,
                           own_R: np.ndarray, nbr_ids: np.ndarray, nbr_z: np.ndarray,
                           nbr_R: np.ndarray) -> None:
        """:meth:`add_pairs` of arrays its checks would accept unchanged: int64 ids ``(m,)``,
        ``(k,)``, finite float64 ``(m, 2)``, ``(k, 2)`` positions and ``(m, 2, 2)``,
        ``(k, 2, 2)`` covariances, finite ``t`` (the fusion agent's own and validated
        arrays)."""
        m, k = len(own_ids), len(nbr_ids)
        if m == 0 or k == 0:
            return
        mk = m * k
        if self._hi + mk > len(self._bt):
            n = self._hi - self._lo
            self._alloc(max(256, 2 * (n + mk)))
        h0, h1 = self._hi, self._hi + mk
        # own-major order: row i * k + j pairs own detection i with neighbour detection j
        self._bt[h0:h1] = t
        self._ba[h0:h1].reshape(m, k)[:] = own_ids[:, None]
        self._bb[h0:h1].reshape(m, k)[:] = nbr_ids[None, :]
        self._bp[h0:h1].reshape(m, k, 2)[:] = own_z[:, None, :]
        self._bq[h0:h1].reshape(m, k, 2)[:] = nbr_z[None, :, :]
        # mean of the two traces (R_00 + R_11: np.trace's sum of two terms)
        s = 0.5 * ((own_R[:, 0, 0] + own_R[:, 1, 1])[:, None]
                   + (nbr_R[:, 0, 0] + nbr_R[:, 1, 1])[None, :])
        np.maximum(s, 1e-12, out=self._bs[h0:h1].reshape(m, k))
        self._hi = h1

    def _trim(self, t: float) -> None:
        lo, hi = self._lo, self._hi
        n = hi - lo
        if n == 0:
            return
        keep = self._bt[lo:hi] >= t - self.config.window
        cnt = int(np.count_nonzero(keep))
        if cnt > self.config.max_samples:
            keep[:n - self.config.max_samples] = False
            cnt = int(np.count_nonzero(keep))
        if cnt == n:
            return
        if keep[n - cnt:].all():  # the oldest rows go (always so when t never decreases)
            self._lo = hi - cnt
            return
        for name in ("_bt", "_ba", "_bb", "_bp", "_bq", "_bs"):
            buf = getattr(self, name)
            buf[lo:lo + cnt] = buf[lo:hi][keep]
        self._hi = lo + cnt

    def current(self, t: float) -> Alignment | None:
        """The accepted transform with its covariance aged to ``t`` (s); the prior (aged from
        the first data) before any estimate, or None without a prior."""
        if self._accepted is None:
            return None
        return self._accepted.aged(t, self._rate)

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
        rate = self._rate
        a, b = a.aged(t, rate), b.aged(t, rate)
        d = b.params - a.params
        d[2] = wrap_angle(d[2])
        m2 = float(d @ np.linalg.solve(a.cov + b.cov, d))
        return m2 <= self._gate_m2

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

    def _window(self) -> _Window | None:
        """The current window's arrays, or None when it holds fewer than ``min_objects``
        distinct objects on either side."""
        lo, hi = self._lo, self._hi
        w = _Window()
        w.a, w.b = self._ba[lo:hi], self._bb[lo:hi]
        na, w.inv_a = _dense_ranks(w.a)
        nb, w.inv_b = _dense_ranks(w.b)
        if min(na, nb) < self.config.min_objects:
            return None
        t = w.t = self._bt[lo:hi]
        w.p, w.q, w.s = self._bp[lo:hi], self._bq[lo:hi], self._bs[lo:hi]
        # contiguous rows p_x, p_y, q_x, q_y, weight 1 / s; object ids a, b
        X = w.X = np.empty((5, len(t)))
        X[:2] = w.p.T
        X[2:4] = w.q.T
        np.divide(1.0, w.s, out=X[4])
        w.p0, w.p1, w.q0, w.q1 = X[0], X[1], X[2], X[3]
        if (t[1:] >= t[:-1]).all():
            # instants are runs of equal t, already in increasing order
            new = np.flatnonzero(t[1:] != t[:-1]) + 1
            w.starts = np.concatenate(([0], new))
            w.stops = np.concatenate((new, [len(t)]))
            w.times = None
            inst = np.zeros(len(t), np.int64)
            inst[new] = 1
            np.cumsum(inst, out=inst)
        else:
            w.starts = w.stops = None
            w.times, inst = np.unique(t, return_inverse=True)
        w.k_ta = inst * na + w.inv_a  # (instant, own object)
        w.k_tb = inst * nb + w.inv_b  # (instant, neighbour object)
        w.k_ab = w.inv_a * nb + w.inv_b  # (own object, neighbour object)
        w.total_ab = np.bincount(w.k_ab, minlength=na * nb)
        return w

    def _hypotheses(self, w: _Window) -> np.ndarray:
        """Candidate transforms (K, 3) from distance-consistent minimal samples."""
        c = self.config
        n_inst = len(w.starts) if w.times is None else len(w.times)
        pick = np.arange(n_inst)
        if n_inst > c.hypothesis_instants:
            pick = _even_positions(n_inst, c.hypothesis_instants)
        # candidate pairs of every instant, newest instant first (they survive the cap),
        # then the tests and the minimal-sample transforms on all of them at once
        ii, jj = [], []
        if w.times is None:
            starts = w.starts[pick[::-1]]
            offsets, counts = [], []
            for s0, m in zip(starts.tolist(), (w.stops[pick[::-1]] - starts).tolist()):
                if m >= 2:
                    tri = self._triu_indices(m)
                    ii.append(tri[0])
                    jj.append(tri[1])
                    offsets.append(s0)
                    counts.append(len(tri[0]))
            if ii:
                off = np.repeat(offsets, counts)
                ii, jj = [np.concatenate(ii) + off], [np.concatenate(jj) + off]
        else:
            for tau in w.times[pick[::-1]]:
                idx = np.flatnonzero(w.t == tau)
                if len(idx) >= 2:
                    tri = self._triu_indices(len(idx))
                    ii.append(idx[tri[0]])
                    jj.append(idx[tri[1]])
        if not ii:
            hyp = np.zeros((0, 3))
        else:
            i, j = np.concatenate(ii), np.concatenate(jj)
            ok = (w.a[i] != w.a[j]) & (w.b[i] != w.b[j])  # distinct objects on both sides
            # (take along axis 1: much cheaper than X[:4, i] on small arrays)
            X4 = w.X[:4]
            Xi, Xj = X4.take(i, axis=1), X4.take(j, axis=1)
            # segment vectors j - i (rows p_x, p_y, q_x, q_y) and their lengths (np.linalg
            # .norm's sqrt of the sum of squares, same operations)
            D = Xj - Xi
            D2 = D * D
            dp, dq = np.sqrt(D2[0::2] + D2[1::2])
            ok &= (np.abs(dp - dq) < c.distance_tolerance) & (dp >= c.min_baseline)
            # transform_from_two_pairs on the passing samples, the same operations per row
            sel = np.flatnonzero(ok)
            D = D.take(sel, axis=1)
            theta = np.arctan2(D[1], D[0]) - np.arctan2(D[3], D[2])
            theta = np.pi - np.mod(np.pi - theta, 2.0 * np.pi)
            cs, sn = np.cos(theta), np.sin(theta)
            mpx, mpy, mqx, mqy = (Xi.take(sel, axis=1) + Xj.take(sel, axis=1)) / 2
            hyp = np.empty((len(theta), 3))
            np.subtract(mpx, cs * mqx - sn * mqy, out=hyp[:, 0])
            np.subtract(mpy, sn * mqx + cs * mqy, out=hyp[:, 1])
            hyp[:, 2] = theta
            if len(hyp) > c.max_hypotheses:
                hyp = hyp[_even_positions(len(hyp), c.max_hypotheses)]
        if self._accepted is not None:
            out = np.empty((len(hyp) + 1, 3))
            out[0] = self._accepted.params
            out[1:] = hyp
            hyp = out
        return hyp

    def _triu_indices(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """``np.triu_indices(m, 1)``, cached."""
        tri = self._triu.get(m)
        if tri is None:
            tri = self._triu[m] = np.triu_indices(m, 1)
        return tri

    @staticmethod
    def _msac_costs(params: np.ndarray, cs: np.ndarray, sn: np.ndarray, p0: np.ndarray,
                    p1: np.ndarray, q0: np.ndarray, q1: np.ndarray, d2: float) -> np.ndarray:
        """``(K,)`` sums over the pairs (coordinate columns ``p0, p1, q0, q1 (N,)``) of the
        squared residual distance truncated at ``d2`` (m^2), for every transform of
        ``params (K, 3)`` with ``cs, sn (K, 1)`` the cos and sin of its angle; computed in
        blocks of hypotheses (rows are independent: blocking does not change them)."""
        K, N = len(params), len(p0)
        cost = np.empty(K)
        rows = max(1, min(K, _SCORE_BLOCK // max(N, 1)))
        bx, by, bt = np.empty((rows, N)), np.empty((rows, N)), np.empty((rows, N))
        for k0 in range(0, K, rows):
            k1 = min(K, k0 + rows)
            c, s = cs[k0:k1], sn[k0:k1]
            ex, ey, tmp = bx[:k1 - k0], by[:k1 - k0], bt[:k1 - k0]
            # ex = p_x - (c q_x - s q_y + t_x), ey = p_y - (s q_x + c q_y + t_y): the
            # operations and their order of _residuals2
            np.multiply(c, q0, out=ex)
            np.multiply(s, q1, out=tmp)
            ex -= tmp
            ex += params[k0:k1, 0:1]
            np.subtract(p0, ex, out=ex)
            np.multiply(s, q0, out=ey)
            np.multiply(c, q1, out=tmp)
            ey += tmp
            ey += params[k0:k1, 1:2]
            np.subtract(p1, ey, out=ey)
            ex *= ex
            ey *= ey
            ex += ey
            np.minimum(ex, d2, out=ex)
            ex.sum(axis=1, out=cost[k0:k1])
        return cost

    @classmethod
    def _best_hypothesis(cls, params: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                         q0: np.ndarray, q1: np.ndarray, d2: float) -> int:
        """Index of the first hypothesis of least MSAC cost (:meth:`_msac_costs`), exactly.

        The costs of all hypotheses are first bounded cheaply: the squared residual is a
        bilinear form ``F_k . G_i`` of 8 hypothesis and 8 pair features (one matrix
        product). Its error against the exact-arithmetic value is at most ``a u S^2`` per
        pair (``u`` the unit round-off, ``S`` a bound on |p| + |q| + |t|, ``a`` = 64 covers
        the product and the features), that of the reference evaluation is smaller where
        either is below ``d2`` and 0 where both are clipped, and each sum adds at most
        ``N u N d2``. With ``B`` the sum of those, only hypotheses within ``2 B`` of the
        least bounded cost can have the least exact cost (or tie with it); only they are
        evaluated exactly, in their original order, so the result is the argmin of
        :meth:`_msac_costs` over all of them.
        """
        cs = np.cos(params[:, 2:3])
        sn = np.sin(params[:, 2:3])
        K, N = len(params), len(p0)
        if K <= 2:
            return int(np.argmin(cls._msac_costs(params, cs, sn, p0, p1, q0, q1, d2)))
        tx, ty, c, s = params[:, 0], params[:, 1], cs[:, 0], sn[:, 0]
        # |p - R q - t|^2 = |p|^2 + |q|^2 + |t|^2 - 2 p.(R q) - 2 p.t + 2 t.(R q)
        F = np.empty((K, 8))
        F[:, 0] = 1.0
        F[:, 1] = tx * tx + ty * ty
        F[:, 2] = c
        F[:, 3] = s
        F[:, 4:6] = params[:, :2]
        F[:, 6] = c * tx + s * ty
        F[:, 7] = c * ty - s * tx
        F[:, 2:] *= _F_SCALE  # powers of two: exact
        G = np.empty((8, N))
        G[4], G[5], G[6], G[7] = p0, p1, q0, q1
        sq = G[4:] * G[4:]
        G[0] = sq[0] + sq[1] + sq[2] + sq[3]
        G[1] = 1.0
        G[2] = p0 * q0 + p1 * q1
        G[3] = p1 * q0 - p0 * q1
        approx = np.empty(K)
        rows = max(1, min(K, _SCORE_BLOCK // max(N, 1)))
        buf = np.empty((rows, N))
        for k0 in range(0, K, rows):
            k1 = min(K, k0 + rows)
            r2 = np.matmul(F[k0:k1], G, out=buf[:k1 - k0])
            np.minimum(r2, d2, out=r2).sum(axis=1, out=approx[k0:k1])
        ab = np.abs(G[4:])
        S = (float((ab[0] + ab[1]).max()) + float((ab[2] + ab[3]).max())
             + float(np.max(np.abs(tx) + np.abs(ty))) + 1.0)
        u = 2.0 ** -53
        bound = N * (64.0 * u * S * S) + 2.0 * N * N * u * d2
        if not math.isfinite(bound + float(approx.min())):
            return int(np.argmin(cls._msac_costs(params, cs, sn, p0, p1, q0, q1, d2)))
        cand = np.flatnonzero(approx <= float(approx.min()) + 4.0 * bound)
        if len(cand) == 1:  # the only hypothesis that can have the least exact cost
            return int(cand[0])
        exact = cls._msac_costs(params[cand], cs[cand], sn[cand], p0, p1, q0, q1, d2)
        return int(cand[int(np.argmin(exact))])

    @staticmethod
    def _residuals2(params: np.ndarray, w: _Window) -> np.ndarray:
        """``(N,)`` squared residual distances of the window's pairs under ``params (3,)``."""
        c = np.cos(params[2:3])
        s = np.sin(params[2:3])
        ex = np.multiply(c, w.q0)
        tmp = np.multiply(s, w.q1)
        ex -= tmp
        ex += params[0:1]
        np.subtract(w.p0, ex, out=ex)
        ey = np.multiply(s, w.q0, out=tmp)
        ey += np.multiply(c, w.q1)
        ey += params[1:2]
        np.subtract(w.p1, ey, out=ey)
        ex *= ex
        ey *= ey
        ex += ey
        return ex

    @staticmethod
    def _first_per_key(idx: np.ndarray, key: np.ndarray) -> np.ndarray:
        """The entries of ``idx`` whose ``key`` value occurs first in ``idx``, in order."""
        kk = key[idx]
        o = np.argsort(kk, kind="stable")
        ks = kk[o]
        head = np.empty(len(ks), dtype=bool)
        head[:1] = True
        np.not_equal(ks[1:], ks[:-1], out=head[1:])
        return idx[np.sort(o[head])]

    def _inliers(self, params: np.ndarray, w: _Window) -> np.ndarray:
        return self._inliers_r2(params, w)[0]

    def _inliers_r2(self, params: np.ndarray, w: _Window) -> tuple[np.ndarray, np.ndarray]:
        """Sorted window indices of the inliers under ``params (3,)``: residual below
        ``inlier_distance``; per instant and object (own side first, then neighbour side)
        only the one of least residual (ties: the older pair); and a correspondence (own
        object, neighbour object) only if it is an inlier at no less than
        ``min_pair_support`` of the pairs it forms in the window. (``_inliers_r2`` also
        returns the squared residuals ``(N,)`` of all pairs.)"""
        c = self.config
        r = self._residuals2(params, w)
        idx = np.flatnonzero(r < c.inlier_distance ** 2)
        idx = idx[np.argsort(r[idx], kind="stable")]
        idx = self._first_per_key(idx, w.k_ta)
        idx = self._first_per_key(idx, w.k_tb)
        if c.min_pair_support > 0 and len(idx):
            key = w.k_ab[idx]
            hits = np.bincount(key, minlength=len(w.total_ab))
            idx = idx[hits[key] / w.total_ab[key] >= c.min_pair_support]
        idx.sort()
        return idx, r

    def _estimate(self, t: float) -> tuple[str, Alignment | None]:
        c = self.config
        w = self._window()
        if w is None:
            return "few_objects", None
        hyp = self._hypotheses(w)
        if len(hyp) == 0:
            return "few_objects", None
        d2 = c.inlier_distance ** 2
        n = len(w.t)
        if n <= c.score_samples:
            best = self._best_hypothesis(hyp, w.p0, w.p1, w.q0, w.q1, d2)
        else:  # evenly spread pairs (spacing > 1: distinct, increasing)
            score = _even_positions(n, c.score_samples)
            Xs = w.X[:4].take(score, axis=1)
            best = self._best_hypothesis(hyp, Xs[0], Xs[1], Xs[2], Xs[3], d2)
        params = hyp[best]
        # three refinements; once the inliers repeat, further ones reproduce them exactly
        inl, r2 = self._inliers_r2(params, w)
        fit = None  # (inliers, normalised weights, (2, 2, n) weighted / centred q) of params
        for _ in range(3):
            if len(inl) < 2:
                return "few_pairs", None
            params, wn, dq = _kabsch_columns(w.X.take(inl, axis=1))
            fit = (inl, wn, dq)
            prev, (inl, r2) = inl, self._inliers_r2(params, w)
            if np.array_equal(inl, prev):
                break
        n = len(inl)
        n_obj = min(np.count_nonzero(np.bincount(w.inv_a[inl])),
                    np.count_nonzero(np.bincount(w.inv_b[inl])))
        if n_obj < c.min_objects:
            return "few_objects", None
        if n < c.min_pairs:
            return "few_pairs", None
        Xi = w.X.take(inl, axis=1)
        if fit[0] is not inl and not np.array_equal(fit[0], inl):
            wt = Xi[4]
            wn = wt / wt.sum()
            Dq = Xi[2:4] - (Xi[2:4] @ wn)[:, None]
            dq = np.stack((Dq * wn, Dq))
        else:
            wn, dq = fit[1], fit[2]
        # weighted scatter of the source points; its smaller eigenvalue in closed form
        (s00, s01), (_, s11) = (dq[0] @ dq[1].T).tolist()
        lam = 0.5 * (s00 + s11) - math.hypot(0.5 * (s00 - s11), s01)
        if math.sqrt(max(lam, 0.0)) < c.min_spread:
            return "collinear", None
        # Gauss-Newton information sum_k w_k J_k^T J_k with J_k = [I, dR/dtheta q_k]: the
        # rotation column g = R J2 q has sum w g = R J2 sum w q and |g| = |q|
        wt = Xi[4]
        S = float(wt.sum())
        sq0, sq1 = (Xi[2:4] @ wt).tolist()
        H = float(wt @ (Xi[2] * Xi[2] + Xi[3] * Xi[3]))
        ct, st = math.cos(params[2]), math.sin(params[2])
        g0, g1 = -st * sq0 - ct * sq1, ct * sq0 - st * sq1
        # r2: the squared residuals under the final params (the last inlier search)
        var_factor = float(wt @ r2[inl]) / max(1, 2 * n - 3)
        # distinct (own object, decorrelation block) rows, compared as float64 like a
        # column_stack of the two
        obj = w.a[inl].astype(np.float64)
        blk = np.floor(w.t[inl] / c.decorrelation_time)
        o = np.lexsort((blk, obj))
        obj, blk = obj[o], blk[o]
        n_indep = 1 + int(np.count_nonzero((obj[1:] != obj[:-1]) | (blk[1:] != blk[:-1])))
        scale = max(1.0, var_factor) * (n / n_indep)
        # inverse of [[S, 0, g0], [0, S, g1], [g0, g1, H]] by its adjugate (exactly symmetric)
        det = S * (S * H - g0 * g0 - g1 * g1)
        if not (det > 0 and math.isfinite(det)):
            info = np.array([[S, 0.0, g0], [0.0, S, g1], [g0, g1, H]])
            cov = np.linalg.inv(info) * scale
            cov = 0.5 * (cov + cov.T)
        else:
            f = scale / det
            c01, c02, c12 = g0 * g1 * f, -S * g0 * f, -S * g1 * f
            cov = np.array([[(S * H - g1 * g1) * f, c01, c02], [c01, (S * H - g0 * g0) * f, c12],
                            [c02, c12, S * S * f]])
        return "accepted", Alignment(params, cov, float(t), n, n_obj)
