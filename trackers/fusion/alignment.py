"""Frame alignment between two robots' map frames from objects both of them track (MOTLEE).

What this module is for: the aligner's public API -- its parameters (:class:`AlignerConfig`),
one estimate of a neighbour's frame (:class:`Alignment`) and the estimator that keeps the
window of correspondences and the accepted transform (:class:`FrameAligner`). The SE(2)
algebra it estimates in is :mod:`trackers.fusion.se2`; the compiled kernels it wraps are
:mod:`trackers.fusion.alignment_kernels` (window and estimate) and :mod:`trackers.fusion.msac`
(hypotheses and scoring).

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

:func:`trackers.fusion.se2.transform_states` and :func:`~trackers.fusion.se2.transform_measurements`
apply a transform to means and covariances, adding the alignment uncertainty through the
Jacobian w.r.t. (tx, ty, theta).

Compiled (numba, :mod:`trackers.numerics.jit`): adding pairs, the whole estimation (trim,
hypotheses, scoring, refinement, tests, covariance), the consistency test and the transforms
are one kernel call each, on the aligner's own buffers. The MSAC costs equal numpy's
``np.minimum(r2, d2).sum()`` bit for bit (same terms, numpy's pairwise summation order); dot products numpy
handed to BLAS are plain loops here (equal up to rounding).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from trackers.fusion.alignment_kernels import (
    EST,
    EST_INV,
    KERNEL_STATUSES,
    add_rows,
    disagreement,
    kernel_parameters,
    update_kernel,
    window_arrays,
    window_buffers,
)

__all__ = ["ALIGNMENT_STATUSES", "AlignerConfig", "Alignment", "FrameAligner"]

#: Outcomes of :meth:`FrameAligner.update` (each counted as ``alignment_<status>``).
ALIGNMENT_STATUSES = ("accepted", "reset", "few_objects", "few_pairs", "collinear",
                      "inconsistent")
_STAT_KEYS = {s: f"alignment_{s}" for s in ALIGNMENT_STATUSES}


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
        self._lo = self._hi = 0
        self._F, self._I = window_buffers(256)
        self._cf, self._ci = kernel_parameters(config)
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
        F, I = window_buffers(cap)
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
        return window_arrays(self._F, self._I, self._lo, self._hi)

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
        hi = add_rows(self._F, self._I, self._hi, t, own_ids, own_z, own_R, nbr_ids, nbr_z,
                       nbr_R)
        if hi < 0:  # buffers too short: grow (rare), then write
            self._alloc(max(256, 2 * (-hi - self._lo)))
            hi = add_rows(self._F, self._I, self._hi, t, own_ids, own_z, own_R, nbr_ids,
                           nbr_z, nbr_R)
        self._hi = hi

    def current(self, t: float) -> Alignment | None:
        """The accepted transform with its covariance aged to ``t`` (s); the prior (aged from
        the first data) before any estimate, or None without a prior."""
        if self._accepted is None:
            return None
        return self._accepted.aged(t, self._rate)

    def update_current(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`update` then :meth:`current` at ``t`` (s, a float not earlier than the
        aligner's previous call): the accepted neighbour -> own transform as ``(params (3,),
        cov (3, 3))`` -- ``params`` (tx, ty, theta) in m, m, rad, ``cov`` its covariance aged
        to ``t`` -- or None while there is none (no estimate yet and no prior). Counts the
        update's status in :attr:`stats` as :meth:`update` does.

        The fusion agent's per-message call: no :class:`Alignment` is built, and
        :meth:`update` is called only when it would do something. ``params`` is the accepted
        estimate's own array (read it, do not modify it); ``cov`` is a new array."""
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
        code, self._lo, self._hi, n, n_obj = update_kernel(
            self._F, self._I, self._lo, self._hi, float(t), self._cf, self._ci,
            _NO_PARAMS if prev is None else prev.params, prev is not None, out)
        if code == EST:
            cov = out[3:12].reshape(3, 3).copy()
        elif code == EST_INV:  # degenerate information: numpy's inverse, as a fallback
            cov = np.linalg.inv(out[3:12].reshape(3, 3)) * out[12]
            cov = 0.5 * (cov + cov.T)
        else:
            status = KERNEL_STATUSES[code]
            self.stats[_STAT_KEYS[status]] += 1
            return status
        status = self._gate(t, _alignment(out[:3].copy(), cov, float(t), n, n_obj))
        self.stats[_STAT_KEYS[status]] += 1
        return status

    def _consistent(self, a: Alignment, b: Alignment, t: float) -> bool:
        """Whether two estimates agree (chi-square(3) test on their difference, each aged)."""
        m2 = disagreement(a.params, a.cov, a.stamp, b.params, b.cov, b.stamp, float(t),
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
