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

Compiled (numba, :mod:`trackers.numerics.jit`): adding pairs, the whole estimation (trim, hypotheses,
scoring, refinement, tests, covariance), the consistency test and the transforms are one kernel
call each, on the aligner's own buffers. The MSAC costs equal numpy's ``np.minimum(r2,
d2).sum()`` bit for bit (same terms, numpy's pairwise summation order); dot products numpy
handed to BLAS are plain loops here (equal up to rounding).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from trackers.numerics.angles import wrap_mod_jit
from trackers.numerics.jit import jit
from trackers.numerics.reductions import (
    argsort_stable,
    leaf_sum,
    pairwise_plan,
    pairwise_sum,
    run_plan,
)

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
]

#: Outcomes of :meth:`FrameAligner.update` (each counted as ``alignment_<status>``).
ALIGNMENT_STATUSES = ("accepted", "reset", "few_objects", "few_pairs", "collinear",
                      "inconsistent")
_STAT_KEYS = {s: f"alignment_{s}" for s in ALIGNMENT_STATUSES}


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
        fix up to rounding), and the weighted sum of squared residuals. Compiled: the
        aligner's own fit (:func:`_kabsch_fit`).
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"p and q must both be (N >= 2, 2), got {p.shape}, {q.shape}")
    w = np.ones(len(p)) if w is None else np.ascontiguousarray(w, dtype=np.float64)
    if w.shape != (len(p),) or (w < 0).any() or not w.sum() > 0:
        raise ValueError("w must be (N,) non-negative with a positive sum")
    params, sse = _kabsch_sse(p, q, w)
    return params, float(sse)


def transform_from_two_pairs(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Exact rigid transforms from minimal samples: ``p (K, 2, 2)``, ``q (K, 2, 2)`` hold two
    corresponding points per sample; returns ``params (K, 3)`` mapping the q's onto the p's
    (rotation from the directions of the two segments, translation through their midpoints;
    the aligner's hypotheses, compiled)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 3 or p.shape[1:] != (2, 2):
        raise ValueError(f"p and q must both be (K, 2, 2), got {p.shape}, {q.shape}")
    return _two_pair_transforms(p, q)


@jit
def _two_pair_transforms(p, q):
    out = np.empty((p.shape[0], 3))
    for k in range(p.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = _two_pair_params(
            p[k, 0, 0], p[k, 0, 1], q[k, 0, 0], q[k, 0, 1], p[k, 1, 0], p[k, 1, 1], q[k, 1, 0],
            q[k, 1, 1])
    return out


_NO_COV = np.zeros((3, 3))
_NO_COV.flags.writeable = False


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
    x = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, 4))
    P = np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(-1, 4, 4))
    xo, Po, _, _ = _transform_states_and_measurements(
        np.ascontiguousarray(params, dtype=np.float64),
        None if cov is None else np.ascontiguousarray(cov, dtype=np.float64), x, P,
        _NO_Z, _NO_R)
    return xo, Po


def _transform_states_and_measurements(
        params: np.ndarray, cov: np.ndarray | None, x: np.ndarray, P: np.ndarray,
        z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`transform_states` of float64 ``x (n, 4)``, ``P (n, 4, 4)`` and
    :func:`transform_measurements` of float64 ``z (k, 2)``, ``R (k, 2, 2)`` in one compiled
    pass (the fusion agent's per-period call, on its own contiguous arrays): a measurement
    maps like a state of zero velocity whose covariance is ``R`` on the position entries (the
    same formulas). Returns new ``x' (n, 4)``, ``P' (n, 4, 4)``, ``z' (k, 2)``,
    ``R' (k, 2, 2)``."""
    if cov is None:
        return _transform_kernel(params, _NO_COV, False, x, P, z, R)
    return _transform_kernel(params, cov, True, x, P, z, R)


_NO_X, _NO_P = np.zeros((0, 4)), np.zeros((0, 4, 4))
_NO_Z, _NO_R = np.zeros((0, 2)), np.zeros((0, 2, 2))
for _a in (_NO_X, _NO_P, _NO_Z, _NO_R):
    _a.flags.writeable = False


def transform_measurements(params: np.ndarray, cov: np.ndarray | None, z: np.ndarray,
                           R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring position measurements ``z (m, 2)``, ``R (m, 2, 2)`` from the neighbour frame into
    the own frame: ``R(theta) z + t`` and ``Rot R Rot^T + J cov J^T`` (J = d(Rot z + t)/d params;
    the result exactly symmetric). A measurement maps like a state of zero velocity, so this is
    :func:`transform_states` on those states.
    """
    z = np.ascontiguousarray(np.asarray(z, dtype=np.float64).reshape(-1, 2))
    R = np.ascontiguousarray(np.asarray(R, dtype=np.float64).reshape(-1, 2, 2))
    _, _, zo, Ro = _transform_states_and_measurements(
        np.ascontiguousarray(params, dtype=np.float64),
        None if cov is None else np.ascontiguousarray(cov, dtype=np.float64), _NO_X, _NO_P,
        z, R)
    return zo, Ro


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
        return _alignment(self.params, _aged_cov(self, t, drift_cov_rate), self.stamp,
                          self.n_pairs, self.n_objects)


def _aged_cov(a: Alignment, t: float, drift_cov_rate: np.ndarray) -> np.ndarray:
    """``a.cov`` grown by the drift over ``max(0, t - a.stamp)`` (a new array)."""
    dt = t - a.stamp
    if not dt > 0.0:  # max(0.0, dt), without the call
        dt = 0.0
    return a.cov + dt * drift_cov_rate


def _alignment(params: np.ndarray, cov: np.ndarray, stamp: float, n_pairs: int,
               n_objects: int) -> Alignment:
    """``Alignment(params, cov, stamp, n_pairs, n_objects)`` of fields already of their types:
    the frozen dataclass's fields set as ``__init__`` would, at a fraction of its cost."""
    out = object.__new__(Alignment)
    d = out.__dict__
    d["params"] = params
    d["cov"] = cov
    d["stamp"] = stamp
    d["n_pairs"] = n_pairs
    d["n_objects"] = n_objects
    return out


# --------------------------------------------------------------------------- compiled kernels
# Everything below that is decorated @jit runs as machine code (see trackers.numerics.jit): per period
# the aligner adds a few dozen pairs and the fusion agent transforms a handful of estimates,
# and every 0.5 s the whole estimation below runs on ~1000 pairs and ~100 hypotheses; as numpy
# that is a few hundred calls of ~1 us overhead each, compiled it is one call. Sums that numpy
# computes with ``.sum()`` use the same pairwise order (:func:`pairwise_sum`), so the MSAC
# costs equal the numpy ones bit for bit; dot products that numpy hands to BLAS are plain loops
# here (equal up to rounding).

#: Statuses of :func:`_update_kernel` (indices into _KERNEL_STATUSES).
_EST, _EST_INV, _FEW_OBJECTS, _FEW_PAIRS, _COLLINEAR = 0, 1, 2, 3, 4
_KERNEL_STATUSES = ("accepted", "accepted", "few_objects", "few_pairs", "collinear")

# rows of the float window buffer and of the id buffer
_T, _PX, _PY, _QX, _QY, _W = 0, 1, 2, 3, 4, 5
_A, _B = 0, 1

# entries of the kernel parameter vectors (floats, ints)
_CF_WINDOW, _CF_SPREAD, _CF_D2, _CF_TOL, _CF_BASE, _CF_DECOR, _CF_SUPPORT = range(7)
_CI_MAX_SAMPLES, _CI_MIN_PAIRS, _CI_MIN_OBJECTS, _CI_INSTANTS, _CI_MAX_HYP, _CI_SCORE = range(6)






@jit
def _residual2(tx, ty, c, s, p0, p1, q0, q1):
    """Squared distance ``|p - (R q + t)|^2`` of one pair, in a fixed order of operations."""
    ex = p0 - ((c * q0 - s * q1) + tx)
    ey = p1 - ((s * q0 + c * q1) + ty)
    return ex * ex + ey * ey


@jit
def _msac_costs(hyp, p0, p1, q0, q1, d2):
    """``(K,)`` MSAC costs of the transforms ``hyp (K, 3)`` on the pairs with coordinate
    columns ``p0, p1, q0, q1 (N,)``: sums of the squared residual distances truncated at
    ``d2`` (m^2), by numpy's pairwise summation (``np.minimum(r2, d2).sum()``)."""
    C, S = _cos_sin(hyp)
    return _msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def _cos_sin(hyp):
    """``cos, sin (K,)`` of the angles ``hyp[:, 2]``."""
    K = hyp.shape[0]
    C, S = np.empty(K), np.empty(K)
    for k in range(K):
        C[k], S[k] = math.cos(hyp[k, 2]), math.sin(hyp[k, 2])
    return C, S


@jit
def _msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_msac_costs` with ``C, S = _cos_sin(hyp)`` given (the hypotheses' own)."""
    K, n = hyp.shape[0], len(p0)
    out = np.empty(K)
    starts, sizes, prog = pairwise_plan(n)
    terms = np.empty(n)
    sums = np.empty(len(starts))
    for k in range(K):
        tx, ty, c, s = hyp[k, 0], hyp[k, 1], C[k], S[k]
        for i in range(n):
            r = _residual2(tx, ty, c, s, p0[i], p1[i], q0[i], q1[i])
            terms[i] = d2 if r > d2 else r  # noqa: FURB136  (np.minimum: a NaN stays NaN)
        for b in range(len(starts)):
            sums[b] = leaf_sum(terms, starts[b], sizes[b])
        out[k] = run_plan(prog, sums)
    return out


@jit
def _approx_costs(hyp, p0, p1, q0, q1, d2):
    """:func:`_msac_costs` with the same terms summed in another order (four pairs at a time,
    vectorised across hypotheses): each differs from the exact cost by at most
    ``gamma_N`` times the true sum (``gamma_N = N u / (1 - N u)``, terms non-negative)."""
    C, S = _cos_sin(hyp)
    return _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_approx_costs` with ``C, S = _cos_sin(hyp)`` given."""
    K, n = hyp.shape[0], len(p0)
    TX, TY = np.empty(K), np.empty(K)
    acc = np.zeros(K)
    for k in range(K):
        TX[k], TY[k] = hyp[k, 0], hyp[k, 1]
    n4 = n - n % 4
    for i in range(0, n4, 4):
        a0, a1, b0, b1 = p0[i], p1[i], q0[i], q1[i]
        c0, c1, e0, e1 = p0[i + 1], p1[i + 1], q0[i + 1], q1[i + 1]
        f0, f1, g0, g1 = p0[i + 2], p1[i + 2], q0[i + 2], q1[i + 2]
        h0, h1, j0, j1 = p0[i + 3], p1[i + 3], q0[i + 3], q1[i + 3]
        for k in range(K):
            c, s, tx, ty = C[k], S[k], TX[k], TY[k]
            r = _residual2(tx, ty, c, s, a0, a1, b0, b1)
            t = d2 if r > d2 else r  # noqa: FURB136  (as np.minimum)
            r = _residual2(tx, ty, c, s, c0, c1, e0, e1)
            t += d2 if r > d2 else r  # noqa: FURB136
            r = _residual2(tx, ty, c, s, f0, f1, g0, g1)
            t += d2 if r > d2 else r  # noqa: FURB136
            r = _residual2(tx, ty, c, s, h0, h1, j0, j1)
            t += d2 if r > d2 else r  # noqa: FURB136
            acc[k] += t
    for i in range(n4, n):
        for k in range(K):
            r = _residual2(TX[k], TY[k], C[k], S[k], p0[i], p1[i], q0[i], q1[i])
            acc[k] += d2 if r > d2 else r  # noqa: FURB136
    return acc


@jit
def _first_argmin(costs):
    """``np.argmin``: the first least entry, or the first NaN."""
    best = 0
    for k in range(len(costs)):
        if np.isnan(costs[k]):
            return k
        if costs[k] < costs[best]:
            best = k
    return best


@jit
def _best_hypothesis(hyp, p0, p1, q0, q1, d2):
    """Index of the first hypothesis of least MSAC cost (``np.argmin`` of
    :func:`_msac_costs`), exactly.

    All costs are first computed in a cheaper order (:func:`_approx_costs`). Both that and
    the exact pairwise sum of the same ``N`` non-negative terms lie within ``gamma_N`` (relative)
    of the true sum, so a hypothesis whose approximate cost exceeds the least one by more than
    the factor ``((1 + gamma) / (1 - gamma))^2`` can neither have the least exact cost nor tie
    with it; only the others are evaluated exactly, in their original order."""
    C, S = _cos_sin(hyp)
    return _best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2)


@jit
def _best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2):
    """:func:`_best_hypothesis` with ``C, S = _cos_sin(hyp)`` given (as :func:`_hypotheses_cs`
    returns them)."""
    K, n = hyp.shape[0], len(p0)
    if K <= 2:
        return _first_argmin(_msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2))
    approx = _approx_costs_cs(hyp, C, S, p0, p1, q0, q1, d2)
    lo = approx[_first_argmin(approx)]
    if np.isnan(lo):
        return _first_argmin(_msac_costs_cs(hyp, C, S, p0, p1, q0, q1, d2))
    nu = (n + 1) * 2.0 ** -53
    gamma = nu / (1.0 - nu)
    limit = lo * (1.0 + 8.0 * gamma)  # > lo ((1 + gamma) / (1 - gamma))^2, rounding included
    cand = np.empty(K, np.int64)
    m = 0
    for k in range(K):
        if approx[k] <= limit:
            cand[m] = k
            m += 1
    if m == 1:
        return cand[0]
    sub = np.empty((m, 3))
    Cs, Ss = np.empty(m), np.empty(m)
    for r in range(m):
        for j in range(3):
            sub[r, j] = hyp[cand[r], j]
        Cs[r], Ss[r] = C[cand[r]], S[cand[r]]
    return cand[_first_argmin(_msac_costs_cs(sub, Cs, Ss, p0, p1, q0, q1, d2))]


@jit
def _even_positions(n, num):
    """``np.round(np.linspace(0, n - 1, num)).astype(np.int64)`` (the same operations); for
    ``n > num`` the positions are distinct (spacing > 1)."""
    out = np.zeros(num, np.int64)
    if num == 1:
        return out
    step = np.float64(n - 1) / (num - 1)
    for i in range(num - 1):
        out[i] = np.int64(np.rint(np.float64(i) * step))
    out[num - 1] = n - 1
    return out



@jit
def _dense_ranks(ids):
    """Distinct values of the int64 ``ids (n,)`` and each one's rank among them:
    ``np.unique(ids, return_inverse=True)``, through a table when their span is small."""
    n = len(ids)
    ranks = np.empty(n, np.int64)
    if n == 0:
        return np.empty(0, np.int64), ranks
    lo = hi = ids[0]
    for v in ids:  # independent min and max: a vectorisable reduction
        lo = min(lo, v)
        hi = max(hi, v)
    span = np.uint64(hi) - np.uint64(lo)  # exact for any int64 pair with hi >= lo
    if span > np.uint64(4 * n + 4096):
        order = argsort_stable(ids)
        uniq = np.empty(n, np.int64)
        r = 0
        uniq[0], ranks[order[0]] = ids[order[0]], 0
        for k in range(1, n):
            if ids[order[k]] != ids[order[k - 1]]:
                r += 1
                uniq[r] = ids[order[k]]
            ranks[order[k]] = r
        return uniq[:r + 1], ranks
    present = np.zeros(np.int64(span) + 1, np.int64)
    for i in range(n):
        present[ids[i] - lo] = 1
    for v in range(1, len(present)):
        present[v] += present[v - 1]
    uniq = np.empty(present[-1], np.int64)
    for i in range(n):
        ranks[i] = present[ids[i] - lo] - 1
        uniq[ranks[i]] = ids[i]
    return uniq, ranks


@jit
def _instants(t):
    """The rows ``0..n-1`` of the stamps ``t (n,)`` grouped by instant, instants in increasing
    time: ``rows[starts[g]:starts[g + 1]]`` are the rows of instant ``g`` (the rows whose stamp
    has rank ``g`` among the distinct stamps, as ``np.unique``'s inverse), in window order;
    ``len(starts) - 1`` instants. Also whether the stamps never decrease (then ``rows`` is
    ``0..n-1``)."""
    n = len(t)
    ordered = True
    n_inst = 1 if n else 0
    for i in range(1, n):
        if t[i] < t[i - 1]:
            ordered = False
            break
        if t[i] != t[i - 1]:
            n_inst += 1
    if ordered:
        starts = np.empty(n_inst + 1, np.int64)
        g = 0
        for i in range(n):
            if i == 0 or t[i] != t[i - 1]:
                starts[g] = i
                g += 1
        starts[n_inst] = n
        return starts, np.arange(n), True
    inst = np.empty(n, np.int64)
    order = argsort_stable(t)
    r = 0
    inst[order[0]] = 0
    for k in range(1, n):
        if t[order[k]] != t[order[k - 1]]:
            r += 1
        inst[order[k]] = r
    n_inst = r + 1
    starts = np.zeros(n_inst + 1, np.int64)
    for i in range(n):
        starts[inst[i] + 1] += 1
    for g in range(n_inst):
        starts[g + 1] += starts[g]
    fill = starts[:n_inst].copy()
    rows = np.empty(n, np.int64)
    for i in range(n):
        rows[fill[inst[i]]] = i
        fill[inst[i]] += 1
    return starts, rows, False


@jit
def _two_pair_params(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1):
    """Exact rigid transform (tx, ty, theta) mapping the two source points ``q_i, q_j`` onto
    ``p_i, p_j``: rotation from the directions of the segments i -> j, translation through
    their midpoints."""
    tx, ty, theta, _, _ = _two_pair_params_cs(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1)
    return tx, ty, theta


@jit
def _two_pair_params_cs(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1):
    """:func:`_two_pair_params` and ``cos, sin`` of its angle."""
    theta = (math.atan2(pj1 - pi1, pj0 - pi0) - math.atan2(qj1 - qi1, qj0 - qi0))
    theta = wrap_mod_jit(theta)
    c, s = math.cos(theta), math.sin(theta)
    mpx, mpy = (pi0 + pj0) / 2, (pi1 + pj1) / 2
    mqx, mqy = (qi0 + qj0) / 2, (qi1 + qj1) / 2
    return mpx - (c * mqx - s * mqy), mpy - (s * mqx + c * mqy), theta, c, s


@jit
def _hypotheses(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol, min_baseline,
                n_pick, max_hyp):
    """:func:`_hypotheses_cs` without the cosines and sines."""
    hyp, _, _ = _hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol,
                               min_baseline, n_pick, max_hyp)
    return hyp


@jit
def _hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev, tol, min_baseline,
                   n_pick, max_hyp):
    """Candidate transforms ``(K, 3)``: ``prev`` first if ``has_prev``, then the minimal-sample
    transforms of every two pairs of one instant with distinct objects on both sides whose
    inter-object distances agree within ``tol`` and are at least ``min_baseline``, from
    ``n_pick`` instants evenly spread over the window (newest instant first, the rows of an
    instant in ``np.triu_indices`` order); at most ``max_hyp`` of these, evenly spread (the
    samples are tested first, and only the kept ones turned into transforms). Also ``C, S
    (K,)``: the cosines and sines of the angles (as :func:`_cos_sin` gives them)."""
    n_inst = len(starts) - 1
    pick = _even_positions(n_inst, n_pick) if n_inst > n_pick else np.arange(n_inst)
    total = 0
    for g in pick:
        m = starts[g + 1] - starts[g]
        total += m * (m - 1) // 2
    si, sj = np.empty(total, np.int64), np.empty(total, np.int64)
    k = 0
    for gi in range(len(pick) - 1, -1, -1):
        g = pick[gi]
        g0, g1 = starts[g], starts[g + 1]
        for u in range(g0, g1):
            i = rows[u]
            for v in range(u + 1, g1):
                j = rows[v]
                if a[i] == a[j] or b[i] == b[j]:
                    continue
                d0, d1 = p0[j] - p0[i], p1[j] - p1[i]
                d2, d3 = q0[j] - q0[i], q1[j] - q1[i]
                dp = math.sqrt(d0 * d0 + d1 * d1)
                dq = math.sqrt(d2 * d2 + d3 * d3)
                if abs(dp - dq) < tol and dp >= min_baseline:
                    si[k], sj[k] = i, j
                    k += 1
    sel = _even_positions(k, max_hyp) if k > max_hyp else np.arange(k)
    off = 1 if has_prev else 0
    out = np.empty((len(sel) + off, 3))
    C, S = np.empty(len(sel) + off), np.empty(len(sel) + off)
    if has_prev:
        out[0, 0], out[0, 1], out[0, 2] = prev[0], prev[1], prev[2]
        C[0], S[0] = math.cos(prev[2]), math.sin(prev[2])
    for r in range(len(sel)):
        i, j = si[sel[r]], sj[sel[r]]
        (out[r + off, 0], out[r + off, 1], out[r + off, 2], C[r + off],
         S[r + off]) = _two_pair_params_cs(p0[i], p1[i], q0[i], q1[i], p0[j], p1[j], q0[j],
                                           q1[j])
    return out, C, S


@jit
def _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered, k_ab,
             total_ab, d2, support, r2, keep):
    """Sorted row indices of the inliers under ``params (3,)``: residual below ``sqrt(d2)``;
    per instant and object (own side first, then neighbour side) only the one of least
    residual (ties: the older pair); and a correspondence (own object, neighbour object) only
    if it is an inlier at no less than the fraction ``support`` of the pairs it forms in the
    window (``total_ab`` per ``k_ab = inv_a * nb + inv_b``). Instants as from
    :func:`_instants` (``ordered``: ``rows`` is ``0..N-1``). Writes the squared residuals of
    all pairs into ``r2 (N,)`` and the inlier mask into ``keep (N,)``."""
    n = len(p0)
    th = params[2]
    c, s = math.cos(th), math.sin(th)
    tx, ty = params[0], params[1]
    for i in range(n):
        r2[i] = _residual2(tx, ty, c, s, p0[i], p1[i], q0[i], q1[i])
        keep[i] = False
    # pairs below the distance, instant by instant (rows ascending within one: ties keep the
    # older); cand[cs[g]:cs[g + 1]] those of instant g
    n_inst = len(starts) - 1
    cand = np.empty(n, np.int64)
    cs = np.empty(n_inst + 1, np.int64)
    m = 0
    for g in range(n_inst):
        cs[g] = m
        for u in range(starts[g], starts[g + 1]):
            if r2[rows[u]] < d2:
                cand[m] = rows[u]
                m += 1
    cs[n_inst] = m
    best_a = np.empty(na, np.int64)
    seen_a = np.full(na, -1, np.int64)  # instant that wrote best_a[key] last
    best_b = np.empty(nb, np.int64)
    seen_b = np.full(nb, -1, np.int64)
    count = 0
    for g in range(n_inst):
        c0, c1 = cs[g], cs[g + 1]
        for u in range(c0, c1):  # least residual per own object in this instant
            i = cand[u]
            key = inv_a[i]
            if seen_a[key] != g or r2[i] < r2[best_a[key]]:
                seen_a[key], best_a[key] = g, i
        for u in range(c0, c1):  # of those, least residual per neighbour object
            i = cand[u]
            if best_a[inv_a[i]] == i:
                key = inv_b[i]
                if seen_b[key] != g or r2[i] < r2[best_b[key]]:
                    seen_b[key], best_b[key] = g, i
        for u in range(c0, c1):
            i = cand[u]
            if seen_b[inv_b[i]] == g and best_b[inv_b[i]] == i:
                keep[i] = True
                count += 1
    if support > 0 and count:
        hits = np.zeros(len(total_ab), np.int64)
        for u in range(m):
            if keep[cand[u]]:
                hits[k_ab[cand[u]]] += 1
        for u in range(m):
            i = cand[u]
            if keep[i] and not (hits[k_ab[i]] / total_ab[k_ab[i]] >= support):
                keep[i] = False
                count -= 1
    out = np.empty(count, np.int64)
    k = 0
    if ordered:  # the candidates are in row order
        for u in range(m):
            if keep[cand[u]]:
                out[k] = cand[u]
                k += 1
        return out
    for i in range(n):
        if keep[i]:
            out[k] = i
            k += 1
    return out


@jit
def _gather(x, idx):
    out = np.empty(len(idx))
    for k in range(len(idx)):
        out[k] = x[idx[k]]
    return out


@jit
def _dot(x, y):
    acc = 0.0
    for k in range(len(x)):
        acc += x[k] * y[k]
    return acc


@jit
def _kabsch_fit(p0, p1, q0, q1, w):
    """Weighted least-squares rigid transform with ``p ~ R q + t`` in closed form, on the
    coordinate columns ``p0, p1, q0, q1`` and weights ``w (N,)``: returns ``(tx, ty, theta)``
    and the weighted scatter ``(s00, s01, s11)`` of the source points about their weighted
    centroid (weights normalised).

    With ``p', q'`` centred on the weighted centroids, ``sum w |p' - R q'|^2`` is least where
    ``cos(theta) A + sin(theta) B`` is largest, ``A = sum w p'.q'``, ``B = sum w q' x p'``:
    ``theta = atan2(B, A)``, the proper rotation the SVD solution with the reflection fix
    gives (equal up to rounding)."""
    wsum = pairwise_sum(w, 0, len(w))
    wn = np.empty(len(w))
    for k in range(len(w)):
        wn[k] = w[k] / wsum
    pcx, pcy, qcx, qcy = _dot(p0, wn), _dot(p1, wn), _dot(q0, wn), _dot(q1, wn)
    m00 = m01 = m10 = m11 = s00 = s01 = s11 = 0.0
    for k in range(len(w)):
        dpx, dpy, dqx, dqy = p0[k] - pcx, p1[k] - pcy, q0[k] - qcx, q1[k] - qcy
        wx, wy = dqx * wn[k], dqy * wn[k]
        m00 += wx * dpx
        m01 += wx * dpy
        m10 += wy * dpx
        m11 += wy * dpy
        s00 += wx * dqx
        s01 += wx * dqy
        s11 += wy * dqy
    theta = math.atan2(m01 - m10, m00 + m11)
    c, s = math.cos(theta), math.sin(theta)
    return (pcx - (c * qcx - s * qcy), pcy - (s * qcx + c * qcy), theta), (s00, s01, s11)


@jit
def _kabsch_sse(p, q, w):
    """:func:`kabsch_2d` on validated float64 ``p, q (N, 2)``, ``w (N,)``: ``params (3,)`` and
    the weighted sum of squared residuals."""
    p0, p1 = p[:, 0].copy(), p[:, 1].copy()
    q0, q1 = q[:, 0].copy(), q[:, 1].copy()
    (tx, ty, th), _ = _kabsch_fit(p0, p1, q0, q1, w)
    c, s = math.cos(th), math.sin(th)
    sse = 0.0
    for k in range(len(w)):
        sse += w[k] * _residual2(tx, ty, c, s, p0[k], p1[k], q0[k], q1[k])
    return np.array([tx, ty, th]), sse


@jit
def _trim(F, I, lo, hi, tmin, max_samples):
    """Drop the window columns older than ``tmin`` and, beyond ``max_samples``, the oldest
    insertions; returns the new ``(lo, hi)`` (columns stay in insertion order)."""
    n = hi - lo
    if n == 0:
        return lo, hi
    keep = np.empty(n, np.bool_)
    cnt = 0
    for k in range(n):
        keep[k] = F[_T, lo + k] >= tmin
        if keep[k]:
            cnt += 1
    if cnt > max_samples:
        cnt = 0
        for k in range(n):
            if k < n - max_samples:
                keep[k] = False
            elif keep[k]:
                cnt += 1
    if cnt == n:
        return lo, hi
    suffix = True
    for k in range(n - cnt, n):
        if not keep[k]:
            suffix = False
            break
    if suffix:  # the oldest columns go (always so when t never decreases)
        return hi - cnt, hi
    dst = lo
    for k in range(n):
        if keep[k]:
            for r in range(F.shape[0]):
                F[r, dst] = F[r, lo + k]
            for r in range(I.shape[0]):
                I[r, dst] = I[r, lo + k]
            dst += 1
    return lo, dst


@jit
def _add_rows(F, I, hi, t, own_ids, own_z, own_R, nbr_ids, nbr_z, nbr_R):
    """Write every (own, neighbour) detection pair of instant ``t`` into the window buffers
    from column ``hi`` on (own-major: column ``hi + i k + j`` pairs own ``i`` with neighbour
    ``j``), weight ``1 / max(mean of the two covariance traces, 1e-12)``; returns the new end
    column, or ``-(columns needed)`` without writing when the buffers are too short."""
    m, k = len(own_ids), len(nbr_ids)
    end = hi + m * k
    if end > F.shape[1]:
        return -end
    col = hi
    for i in range(m):
        tr_a = own_R[i, 0, 0] + own_R[i, 1, 1]
        for j in range(k):
            s = 0.5 * (tr_a + (nbr_R[j, 0, 0] + nbr_R[j, 1, 1]))
            if s < 1e-12:  # noqa: PLR1730  (np.maximum: a NaN stays NaN)
                s = 1e-12
            F[_T, col] = t
            F[_PX, col] = own_z[i, 0]
            F[_PY, col] = own_z[i, 1]
            F[_QX, col] = nbr_z[j, 0]
            F[_QY, col] = nbr_z[j, 1]
            F[_W, col] = 1.0 / s
            I[_A, col] = own_ids[i]
            I[_B, col] = nbr_ids[j]
            col += 1
    return end


@jit
def _count_distinct(ranks, idx, n_values):
    """Distinct values among ``ranks[idx]`` (each in ``[0, n_values)``)."""
    mark = np.zeros(n_values, np.bool_)
    cnt = 0
    for i in idx:
        if not mark[ranks[i]]:
            mark[ranks[i]] = True
            cnt += 1
    return cnt


@jit
def _independent(uniq_a, inv_a, t, starts, rows, inl_mask, decorrelation_time):
    """Distinct (own object, decorrelation block) pairs among the rows of ``inl_mask``: the
    block ``floor(t / decorrelation_time)``, the objects compared as float64 (equal ids, and
    ids above 2^53 that round to the same float). Instants ``g`` ascend in time, so blocks
    never decrease along them and each pair's rows are met in one run per object."""
    # float64 classes of the distinct ids (ascending, so equal floats are consecutive)
    cls = np.empty(len(uniq_a), np.int64)
    r = 0
    for u in range(len(uniq_a)):
        if u and np.float64(uniq_a[u]) != np.float64(uniq_a[u - 1]):
            r += 1
        cls[u] = r
    last = np.full(r + 1, -1, np.int64)  # last block rank met per class
    blk_rank, prev_blk, cnt = -1, 0.0, 0
    for g in range(len(starts) - 1):
        g0, g1 = starts[g], starts[g + 1]
        if g0 == g1:
            continue
        blk = np.floor(t[rows[g0]] / decorrelation_time)
        if blk_rank < 0 or blk != prev_blk:
            blk_rank, prev_blk = blk_rank + 1, blk
        for u in range(g0, g1):
            i = rows[u]
            if inl_mask[i]:
                k = cls[inv_a[i]]
                if last[k] != blk_rank:
                    last[k] = blk_rank
                    cnt += 1
    return cnt


@jit
def _estimate(F, I, lo, hi, cf, ci, prev, has_prev, out):
    """One robust estimate from the window columns ``[lo, hi)`` (see the module docstring,
    steps 1-5 up to the consistency test): returns ``(status, n_pairs, n_objects)`` and, for
    ``_EST``, ``out[:3]`` the params and ``out[3:12]`` their covariance (row-major); for
    ``_EST_INV`` (a non-finite or non-positive information determinant) ``out[3:12]`` the
    information matrix and ``out[12]`` the scale of its inverse."""
    n = hi - lo
    a, b = I[_A, lo:hi], I[_B, lo:hi]
    uniq_a, inv_a = _dense_ranks(a)
    uniq_b, inv_b = _dense_ranks(b)
    na, nb = len(uniq_a), len(uniq_b)
    if min(na, nb) < ci[_CI_MIN_OBJECTS]:
        return _FEW_OBJECTS, 0, 0
    t = F[_T, lo:hi]
    p0, p1, q0, q1, w = F[_PX, lo:hi], F[_PY, lo:hi], F[_QX, lo:hi], F[_QY, lo:hi], F[_W, lo:hi]
    starts, rows, ordered = _instants(t)
    hyp, C, S = _hypotheses_cs(a, b, p0, p1, q0, q1, starts, rows, prev, has_prev,
                               cf[_CF_TOL], cf[_CF_BASE], ci[_CI_INSTANTS], ci[_CI_MAX_HYP])
    if len(hyp) == 0:
        return _FEW_OBJECTS, 0, 0
    d2 = cf[_CF_D2]
    if n <= ci[_CI_SCORE]:
        best = _best_hypothesis_cs(hyp, C, S, p0, p1, q0, q1, d2)
    else:  # evenly spread pairs (spacing > 1: distinct, increasing)
        pos = _even_positions(n, ci[_CI_SCORE])
        best = _best_hypothesis_cs(hyp, C, S, _gather(p0, pos), _gather(p1, pos),
                                   _gather(q0, pos), _gather(q1, pos), d2)
    k_ab = np.empty(n, np.int64)
    total_ab = np.zeros(na * nb, np.int64)
    for i in range(n):
        k_ab[i] = inv_a[i] * nb + inv_b[i]
        total_ab[k_ab[i]] += 1
    support = cf[_CF_SUPPORT]
    r2 = np.empty(n)
    keep = np.empty(n, np.bool_)
    params = np.empty(3)
    for j in range(3):
        params[j] = hyp[best, j]
    # three refinements; once the inliers repeat, further ones reproduce them exactly
    inl = _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered, k_ab,
                   total_ab, d2, support, r2, keep)
    for _ in range(3):
        if len(inl) < 2:
            return _FEW_PAIRS, 0, 0
        fit, _ = _kabsch_fit(_gather(p0, inl), _gather(p1, inl), _gather(q0, inl),
                             _gather(q1, inl), _gather(w, inl))
        params[0], params[1], params[2] = fit
        prev_inl = inl
        inl = _inliers(params, p0, p1, q0, q1, inv_a, inv_b, na, nb, starts, rows, ordered,
                       k_ab, total_ab, d2, support, r2, keep)
        if len(inl) == len(prev_inl):
            same = True
            for k in range(len(inl)):
                if inl[k] != prev_inl[k]:
                    same = False
                    break
            if same:
                break
    m = len(inl)
    n_obj = min(_count_distinct(inv_a, inl, na), _count_distinct(inv_b, inl, nb))
    if n_obj < ci[_CI_MIN_OBJECTS]:
        return _FEW_OBJECTS, 0, 0
    if m < ci[_CI_MIN_PAIRS]:
        return _FEW_PAIRS, 0, 0
    q0i, q1i, wi = _gather(q0, inl), _gather(q1, inl), _gather(w, inl)
    # weighted scatter of the source points; its smaller eigenvalue in closed form
    _, (s00, s01, s11) = _kabsch_fit(_gather(p0, inl), _gather(p1, inl), q0i, q1i, wi)
    lam = 0.5 * (s00 + s11) - math.hypot(0.5 * (s00 - s11), s01)
    if math.sqrt(max(lam, 0.0)) < cf[_CF_SPREAD]:
        return _COLLINEAR, 0, 0
    # Gauss-Newton information sum_k w_k J_k^T J_k with J_k = [I, dR/dtheta q_k]: the
    # rotation column g = R J2 q has sum w g = R J2 sum w q and |g| = |q|
    S = pairwise_sum(wi, 0, m)
    sq0, sq1 = _dot(q0i, wi), _dot(q1i, wi)
    H = 0.0
    wr = 0.0  # weighted squared residuals under the final params (the last inlier search)
    for k in range(m):
        H += wi[k] * (q0i[k] * q0i[k] + q1i[k] * q1i[k])
        wr += wi[k] * r2[inl[k]]
    ct, st = math.cos(params[2]), math.sin(params[2])
    g0, g1 = -st * sq0 - ct * sq1, ct * sq0 - st * sq1
    var_factor = wr / max(1, 2 * m - 3)
    n_indep = _independent(uniq_a, inv_a, t, starts, rows, keep, cf[_CF_DECOR])
    scale = (var_factor if var_factor > 1.0 else 1.0) * (m / n_indep)  # noqa: FURB136
    out[0], out[1], out[2] = params[0], params[1], params[2]
    # inverse of [[S, 0, g0], [0, S, g1], [g0, g1, H]] by its adjugate (exactly symmetric)
    det = S * (S * H - g0 * g0 - g1 * g1)
    if not (det > 0 and math.isfinite(det)):
        out[3], out[4], out[5] = S, 0.0, g0
        out[6], out[7], out[8] = 0.0, S, g1
        out[9], out[10], out[11] = g0, g1, H
        out[12] = scale
        return _EST_INV, m, n_obj
    f = scale / det
    c01, c02, c12 = g0 * g1 * f, -S * g0 * f, -S * g1 * f
    out[3], out[4], out[5] = (S * H - g1 * g1) * f, c01, c02
    out[6], out[7], out[8] = c01, (S * H - g0 * g0) * f, c12
    out[9], out[10], out[11] = c02, c12, S * S * f
    return _EST, m, n_obj


@jit
def _disagreement(pa, ca, sa, pb, cb, sb, t, rate):
    """``d^T (C_a + C_b)^-1 d`` of two estimates (params ``(3,)``, covariance ``(3, 3)``,
    stamp s), each covariance aged to ``t`` by ``max(0, t - stamp) rate``; ``d = p_b - p_a``
    with the angle wrapped (solved by Gaussian elimination with partial pivoting)."""
    dta, dtb = max(0.0, t - sa), max(0.0, t - sb)
    A = np.empty((3, 4))
    for i in range(3):
        for j in range(3):
            A[i, j] = (ca[i, j] + dta * rate[i, j]) + (cb[i, j] + dtb * rate[i, j])
    d = np.empty(3)
    for i in range(3):
        d[i] = pb[i] - pa[i]
    d[2] = wrap_mod_jit(d[2])
    for i in range(3):
        A[i, 3] = d[i]
    for j in range(3):
        piv = j
        for i in range(j + 1, 3):
            if abs(A[i, j]) > abs(A[piv, j]):
                piv = i
        if piv != j:
            for k in range(4):
                A[j, k], A[piv, k] = A[piv, k], A[j, k]
        for i in range(j + 1, 3):
            f = A[i, j] / A[j, j]
            for k in range(j, 4):
                A[i, k] -= f * A[j, k]
    y = np.empty(3)
    for i in range(2, -1, -1):
        acc = A[i, 3]
        for k in range(i + 1, 3):
            acc -= A[i, k] * y[k]
        y[i] = acc / A[i, i]
    return d[0] * y[0] + d[1] * y[1] + d[2] * y[2]


@jit
def _update_kernel(F, I, lo, hi, t, cf, ci, prev, has_prev, out):
    """Trim the window at ``t`` (s) and estimate from it (:func:`_trim`, :func:`_estimate`):
    returns ``(status, lo, hi, n_pairs, n_objects)``."""
    lo, hi = _trim(F, I, lo, hi, t - cf[_CF_WINDOW], ci[_CI_MAX_SAMPLES])
    status, m, n_obj = _estimate(F, I, lo, hi, cf, ci, prev, has_prev, out)
    return status, lo, hi, m, n_obj


@jit
def _transform_kernel(params, cov, has_cov, x, P, z, R):
    """:func:`_transform_states_and_measurements` on float64 arrays: returns new ``x' (n, 4)``,
    ``P' (n, 4, 4)``, ``z' (k, 2)``, ``R' (k, 2, 2)``."""
    tx, ty, th = params[0], params[1], params[2]
    c, s = math.cos(th), math.sin(th)
    c00, c01, c02 = cov[0, 0], cov[0, 1], cov[0, 2]
    c11, c12, c22 = cov[1, 1], cov[1, 2], cov[2, 2]
    n, k = x.shape[0], z.shape[0]
    xo, Po = np.empty((n, 4)), np.empty((n, 4, 4))
    zo, Ro = np.empty((k, 2)), np.empty((k, 2, 2))
    GP = np.empty((4, 4))
    W = np.empty((4, 4))
    g, wv = np.empty(4), np.empty(4)
    for r in range(n):
        x0, x1, x2, x3 = x[r, 0], x[r, 1], x[r, 2], x[r, 3]
        xo[r, 0] = (c * x0 - s * x2) + tx
        xo[r, 1] = c * x1 - s * x3
        xo[r, 2] = (s * x0 + c * x2) + ty
        xo[r, 3] = s * x1 + c * x3
        # W = G P G^T, G the rotation acting on [x, vx, y, vy]
        for j in range(4):
            GP[0, j] = c * P[r, 0, j] - s * P[r, 2, j]
            GP[1, j] = c * P[r, 1, j] - s * P[r, 3, j]
            GP[2, j] = s * P[r, 0, j] + c * P[r, 2, j]
            GP[3, j] = s * P[r, 1, j] + c * P[r, 3, j]
        for i in range(4):
            W[i, 0] = c * GP[i, 0] - s * GP[i, 2]
            W[i, 1] = c * GP[i, 1] - s * GP[i, 3]
            W[i, 2] = s * GP[i, 0] + c * GP[i, 2]
            W[i, 3] = s * GP[i, 1] + c * GP[i, 3]
        if has_cov:
            # J = [e_x, e_y, g] with g = dG/dtheta x, so J cov J^T = K0 + g a^T + a g^T
            # + c22 g g^T (K0: cov's translation block on the position entries, a: its
            # translation-rotation column there); written as sym(g w^T) + K0, w = 2 a + c22 g
            g[0], g[1] = -s * x0 - c * x2, -s * x1 - c * x3
            g[2], g[3] = c * x0 - s * x2, c * x1 - s * x3
            wv[0], wv[1] = c22 * g[0] + 2.0 * c02, c22 * g[1] + 0.0
            wv[2], wv[3] = c22 * g[2] + 2.0 * c12, c22 * g[3] + 0.0
            for i in range(4):
                for j in range(4):
                    W[i, j] += g[i] * wv[j]
        for i in range(4):
            for j in range(4):
                Po[r, i, j] = 0.5 * (W[i, j] + W[j, i])
        if has_cov:
            Po[r, 0, 0] += c00
            Po[r, 0, 2] += c01
            Po[r, 2, 0] += c01
            Po[r, 2, 2] += c11
    for r in range(k):
        # a measurement maps like a state of zero velocity with R on the position entries:
        # the position entries of the formulas above, in the same order
        z0, z1 = z[r, 0], z[r, 1]
        zo[r, 0] = (c * z0 - s * z1) + tx
        zo[r, 1] = (s * z0 + c * z1) + ty
        for j in range(2):
            GP[0, j] = c * R[r, 0, j] - s * R[r, 1, j]
            GP[1, j] = s * R[r, 0, j] + c * R[r, 1, j]
        for i in range(2):
            W[i, 0] = c * GP[i, 0] - s * GP[i, 1]
            W[i, 1] = s * GP[i, 0] + c * GP[i, 1]
        if has_cov:
            g[0], g[1] = -s * z0 - c * z1, c * z0 - s * z1
            wv[0], wv[1] = c22 * g[0] + 2.0 * c02, c22 * g[1] + 2.0 * c12
            for i in range(2):
                for j in range(2):
                    W[i, j] += g[i] * wv[j]
        for i in range(2):
            for j in range(2):
                Ro[r, i, j] = 0.5 * (W[i, j] + W[j, i])
        if has_cov:
            Ro[r, 0, 0] += c00
            Ro[r, 0, 1] += c01
            Ro[r, 1, 0] += c01
            Ro[r, 1, 1] += c11
    return xo, Po, zo, Ro


class FrameAligner:
    """Sliding-window robust estimator of one neighbour's frame relative to the own frame.

    Use: :meth:`add_pairs` with the detections of both robots at one instant, then
    :meth:`update` (re-estimates when due) and :meth:`current` (the accepted transform with its
    aged covariance, or None before any when the config has no prior).

    The window lives in two preallocated buffers, columns ``[lo, hi)`` in insertion order:
    floats (stamp, own x, y, neighbour x, y, weight) and ids (own, neighbour); adding pairs and
    the whole estimation (trim, hypotheses, scoring, refinement, tests, covariance) are one
    compiled call each.
    """

    def __init__(self, config: AlignerConfig = AlignerConfig()):
        self.config = config
        c = config
        self._lo = self._hi = 0
        self._F = np.empty((6, 256))
        self._I = np.empty((2, 256), np.int64)
        cf = np.empty(7)
        cf[_CF_WINDOW], cf[_CF_SPREAD], cf[_CF_D2] = c.window, c.min_spread, c.inlier_distance ** 2
        cf[_CF_TOL], cf[_CF_BASE] = c.distance_tolerance, c.min_baseline
        cf[_CF_DECOR], cf[_CF_SUPPORT] = c.decorrelation_time, c.min_pair_support
        self._cf = cf
        self._ci = np.array([c.max_samples, c.min_pairs, c.min_objects, c.hypothesis_instants,
                             c.max_hypotheses, c.score_samples], dtype=np.int64)
        self._out = np.empty(13)
        self._gate_m2 = float(chi2.ppf(config.consistency_probability, 3))
        self._rate = config.drift_cov_rate  # computed once: the property builds it anew
        self._interval = config.update_interval
        self._accepted: Alignment | None = None
        self._inconsistent = 0
        self._candidate: Alignment | None = None
        self._last_update: float | None = None
        self.stats: dict[str, int] = {f"alignment_{s}": 0 for s in ALIGNMENT_STATUSES}

    def _alloc(self, cap: int) -> None:
        """Move the window columns to the front of fresh buffers of ``cap`` columns."""
        lo, hi = self._lo, self._hi
        F, I = np.empty((6, cap)), np.empty((2, cap), np.int64)
        F[:, :hi - lo] = self._F[:, lo:hi]
        I[:, :hi - lo] = self._I[:, lo:hi]
        self._F, self._I = F, I
        self._lo, self._hi = 0, hi - lo

    @property
    def n_samples(self) -> int:
        """Candidate pairs currently in the window."""
        return self._hi - self._lo

    def window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                              np.ndarray]:
        """Copies of the window's pairs, oldest insertion first: stamps ``t (N,)`` (s), own and
        neighbour ids ``a, b (N,)``, own-frame positions ``p (N, 2)``, neighbour-frame
        positions ``q (N, 2)`` and weights ``w (N,)`` (1 / m^2)."""
        lo, hi = self._lo, self._hi
        F, I = self._F[:, lo:hi], self._I[:, lo:hi]
        return (F[_T].copy(), I[_A].copy(), I[_B].copy(), F[_PX:_PY + 1].T.copy(),
                F[_QX:_QY + 1].T.copy(), F[_W].copy())

    def add_pairs(self, t: float, own_ids: np.ndarray, own_z: np.ndarray, own_R: np.ndarray,
                  nbr_ids: np.ndarray, nbr_z: np.ndarray, nbr_R: np.ndarray) -> None:
        """Add every (own detection, neighbour detection) combination of instant ``t`` (s).

        Args:
            own_ids, own_z, own_R: ``(m,)`` own track ids, ``(m, 2)`` own-frame positions and
                ``(m, 2, 2)`` covariances of the own detections at ``t``.
            nbr_ids, nbr_z, nbr_R: the same for the neighbour's detections (neighbour frame).
        """
        own_z = np.ascontiguousarray(np.asarray(own_z, dtype=np.float64).reshape(-1, 2))
        nbr_z = np.ascontiguousarray(np.asarray(nbr_z, dtype=np.float64).reshape(-1, 2))
        own_R = np.ascontiguousarray(np.asarray(own_R, dtype=np.float64).reshape(-1, 2, 2))
        nbr_R = np.ascontiguousarray(np.asarray(nbr_R, dtype=np.float64).reshape(-1, 2, 2))
        own_ids = np.ascontiguousarray(np.asarray(own_ids, dtype=np.int64).reshape(-1))
        nbr_ids = np.ascontiguousarray(np.asarray(nbr_ids, dtype=np.int64).reshape(-1))
        if not (len(own_ids) == len(own_z) == len(own_R)) or not (
                len(nbr_ids) == len(nbr_z) == len(nbr_R)):
            raise ValueError("add_pairs: ids, z and R must have equal lengths")
        if not (np.isfinite(own_z).all() and np.isfinite(nbr_z).all() and math.isfinite(t)):
            raise ValueError("add_pairs: t and positions must be finite")
        self.add_pairs_trusted(float(t), own_ids, own_z, own_R, nbr_ids, nbr_z, nbr_R)

    def add_pairs_trusted(self, t: float, own_ids: np.ndarray, own_z: np.ndarray,
                           own_R: np.ndarray, nbr_ids: np.ndarray, nbr_z: np.ndarray,
                           nbr_R: np.ndarray) -> None:
        """:meth:`add_pairs` of arrays its checks would accept unchanged: C-contiguous int64
        ids ``(m,)``, ``(k,)``, finite float64 ``(m, 2)``, ``(k, 2)`` positions and
        ``(m, 2, 2)``, ``(k, 2, 2)`` covariances, finite float ``t`` (the fusion agent's own
        and validated arrays)."""
        hi = _add_rows(self._F, self._I, self._hi, t, own_ids, own_z, own_R, nbr_ids, nbr_z,
                       nbr_R)
        if hi < 0:  # buffers too short: grow (rare), then write
            self._alloc(max(256, 2 * (-hi - self._lo)))
            hi = _add_rows(self._F, self._I, self._hi, t, own_ids, own_z, own_R, nbr_ids,
                           nbr_z, nbr_R)
        self._hi = hi

    def current(self, t: float) -> Alignment | None:
        """The accepted transform with its covariance aged to ``t`` (s); the prior (aged from
        the first data) before any estimate, or None without a prior."""
        if self._accepted is None:
            return None
        return self._accepted.aged(t, self._rate)

    def _update_current(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`update` then :meth:`current` at ``t`` (s), the transform as ``(params (3,),
        aged cov (3, 3))`` (the fusion agent's per-message call: no :class:`Alignment` is
        built, and update is called only when it would do something)."""
        last = self._last_update
        if self._accepted is None or last is None or not t - last < self._interval:
            self.update(t)
        acc = self._accepted
        if acc is None:
            return None
        return acc.params, _aged_cov(acc, t, self._rate)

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
        if self._accepted is None:
            self._ensure_prior(t)
        last = self._last_update
        if last is not None and t - last < self._interval:
            return None
        self._last_update = t
        prev = self._accepted
        out = self._out
        code, self._lo, self._hi, n, n_obj = _update_kernel(
            self._F, self._I, self._lo, self._hi, float(t), self._cf, self._ci,
            _NO_PARAMS if prev is None else prev.params, prev is not None, out)
        if code == _EST:
            cov = out[3:12].reshape(3, 3).copy()
        elif code == _EST_INV:  # degenerate information: numpy's inverse, as a fallback
            cov = np.linalg.inv(out[3:12].reshape(3, 3)) * out[12]
            cov = 0.5 * (cov + cov.T)
        else:
            status = _KERNEL_STATUSES[code]
            self.stats[_STAT_KEYS[status]] += 1
            return status
        status = self._gate(t, _alignment(out[:3].copy(), cov, float(t), n, n_obj))
        self.stats[_STAT_KEYS[status]] += 1
        return status

    def _consistent(self, a: Alignment, b: Alignment, t: float) -> bool:
        """Whether two estimates agree (chi-square(3) test on their difference, each aged)."""
        m2 = _disagreement(a.params, a.cov, a.stamp, b.params, b.cov, b.stamp, float(t),
                           self._rate)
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


_NO_PARAMS = np.zeros(3)
_NO_PARAMS.flags.writeable = False
