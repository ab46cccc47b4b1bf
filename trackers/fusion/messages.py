"""The message one robot broadcasts each control period, and its validation on receipt.

A :class:`Message` is a plain wire payload: it is built by the sender (:func:`make_message`)
and travels through a network that may delay, reorder or (in tests) corrupt it. The receiver
never trusts it: :func:`validate_message` checks every field and returns a normalised private
copy (float64 / int64 arrays, covariances symmetrised) or raises :class:`MessageRejected`
whose ``reason`` is a short tag the agent counts as ``messages_rejected_<reason>``.

Contents (frames and units as in ``trackers.tracks``):

* ``sender`` (str), ``stamp`` (s of simulated time of the sender's observation),
* ``sigma`` (m): the sender's position standard deviation from its pose covariance,
  ``sqrt(trace(pose_cov[:2, :2]) / 2)`` (the RMS per-axis std, see :func:`position_sigma`),
* its confirmed tracks ``ids (n,)``, ``x (n, 4)``, ``P (n, 4, 4)`` in the sender's map frame,
* its measurement information for the confirmed tracks it updated this period:
  ``info_ids (m,)`` (a subset of ``ids``), ``u = H^T R^-1 z (m, 4)``, ``U = H^T R^-1 H (m, 4, 4)``
  with ``z``, ``R`` the detection and its covariance in the sender's map frame.

Validation is one compiled pass over the arrays (numba, :mod:`trackers.numerics.jit`): the scalar
fields and the array types are checked in Python, every entry by :func:`_validate_arrays`,
which also makes the private copies and recovers the measurements; a rejection is named from
its result, and only the rare message whose positive definiteness the fast proof cannot show
goes through the exact eigenvalue test. The products round as numpy's did (``fma`` where the
earlier version's BLAS used one), so the results are the earlier ones bit for bit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from trackers.numerics.checks import is_real
from trackers.numerics.jit import fma, jit
from trackers.numerics.linalg import cholesky_succeeds, inv_2x2_parts
from trackers.numerics.reductions import argsort_stable
from trackers.tracks import TrackSet

__all__ = [
    "REJECTION_REASONS",
    "Message",
    "MessageLimits",
    "MessageRejected",
    "Validated",
    "information_from_measurements",
    "make_message",
    "measurements_from_information",
    "position_sigma",
    "sigma_from_variance",
    "validate_message",
    "validate_message_measurements",
    "validated",
]

#: Every tag :func:`validate_message` can reject with (the agent counts
#: ``messages_rejected_<tag>``).
REJECTION_REASONS = (
    "not_message",  # payload is not a Message
    "sender",  # sender not a non-empty str
    "self",  # the receiver's own message
    "stamp",  # stamp not a finite real number
    "future",  # stamp later than the receiver's time
    "stale",  # stamp older than max_age
    "sigma",  # sigma not a finite positive real number
    "shape",  # an array of the wrong shape or dtype kind
    "nonfinite",  # NaN or inf in ids, x, P, u or U
    "out_of_range",  # magnitude beyond the configured bounds (also of z = U^-1 u, R = U^-1)
    "ids",  # duplicate track ids, or info ids that are not track ids
    "asymmetric",  # P or U not symmetric
    "not_pd",  # P not positive definite, or U's position block not positive definite
    "info_structure",  # u or U not of the form H^T R^-1 z, H^T R^-1 H
)

class MessageRejected(ValueError):
    """A received payload failed validation; ``reason`` is one of :data:`REJECTION_REASONS`."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"message rejected ({reason}): {detail}")
        self.reason = reason


@dataclass(frozen=True, eq=False)
class Message:
    """One robot's broadcast for one control period (see the module docstring).

    A wire payload: the constructor stores what it is given unchanged and checks nothing,
    so a receiver must pass it through :func:`validate_message` before use.
    """

    sender: str
    stamp: float
    sigma: float
    ids: np.ndarray
    x: np.ndarray
    P: np.ndarray
    info_ids: np.ndarray
    u: np.ndarray
    U: np.ndarray

    @property
    def tracks(self) -> TrackSet:
        """The sender's confirmed tracks (only meaningful on a validated message)."""
        return TrackSet(self.ids, self.x, self.P)


@dataclass(frozen=True)
class MessageLimits:
    """What a receiver accepts.

    Attributes:
        max_age: oldest accepted ``now - stamp`` in s (default 1.0 s: ten control periods at
            10 Hz, several times the default network latency of 0.15 +- 0.05 s).
        future_tolerance: a stamp up to this many s after ``now`` is still accepted (float
            round-off between robots sharing the simulation clock); default 1e-6 s.
        max_abs_state: bound on ``|x|`` entries (m, m/s); default 1e6.
        max_abs_cov: bound on ``|P|`` and ``|U|`` entries (m^2 and m^-2 ...); default 1e12.
        max_abs_info: bound on ``|u|`` entries; default 1e15.
        symmetry_rtol: ``|A - A^T| <= symmetry_rtol * (1 + max|A|)`` counts as symmetric;
            default 1e-6.
        pd_rtol: smallest eigenvalue must exceed ``pd_rtol * max(|eig|)`` (and 0); default 1e-12.
        structure_atol: entries of u (velocity) and U (outside the position block) that must
            be zero may be off by this much relative to the largest entry; default 1e-9.
        max_tracks: most tracks one message may carry; default 10000.
    """

    max_age: float = 1.0
    future_tolerance: float = 1e-6
    max_abs_state: float = 1e6
    max_abs_cov: float = 1e12
    max_abs_info: float = 1e15
    symmetry_rtol: float = 1e-6
    pd_rtol: float = 1e-12
    structure_atol: float = 1e-9
    max_tracks: int = 10000

    def __post_init__(self) -> None:
        for name in ("max_age", "future_tolerance", "max_abs_state", "max_abs_cov",
                     "max_abs_info", "symmetry_rtol", "pd_rtol", "structure_atol"):
            v = getattr(self, name)
            if not is_real(v) or math.isnan(v) or v < 0:
                raise ValueError(f"MessageLimits.{name} must be a number >= 0, got {v!r}")
        if not isinstance(self.max_tracks, int) or self.max_tracks < 0:
            raise ValueError(f"MessageLimits.max_tracks must be an int >= 0, got "
                             f"{self.max_tracks!r}")

    @functools.cached_property
    def _kernel_bounds(self) -> np.ndarray:
        """The bounds as the validation kernel takes them (read-only float64): max_abs_state,
        max_abs_cov, max_abs_info, symmetry_rtol, pd_rtol, structure_atol."""
        b = np.array([self.max_abs_state, self.max_abs_cov, self.max_abs_info,
                      self.symmetry_rtol, self.pd_rtol, self.structure_atol], dtype=np.float64)
        b.flags.writeable = False
        return b


def _new_message(sender: str, stamp: float, sigma: float, ids: np.ndarray, x: np.ndarray,
                 P: np.ndarray, info_ids: np.ndarray, u: np.ndarray, U: np.ndarray) -> Message:
    """``Message(...)`` of fields this module built or checked, without the frozen
    dataclass's per-field ``__init__`` (the same object)."""
    msg = object.__new__(Message)
    msg.__dict__.update(sender=sender, stamp=stamp, sigma=sigma, ids=ids, x=x, P=P,
                        info_ids=info_ids, u=u, U=U)
    return msg


def position_sigma(pose_cov: np.ndarray) -> float:
    """Position std (m) of a robot from its (3, 3) pose covariance over [x, y, yaw]:
    ``sqrt(trace(pose_cov[:2, :2]) / 2)``, the RMS of the x and y standard deviations."""
    c = np.asarray(pose_cov, dtype=np.float64)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"pose_cov must be a finite (3, 3) array, got shape {c.shape}")
    return sigma_from_variance(float(0.5 * (c[0, 0] + c[1, 1])))


def sigma_from_variance(var: float) -> float:
    """:func:`position_sigma` of a finite pose covariance whose position variance
    ``(pose_cov[0, 0] + pose_cov[1, 1]) / 2`` is ``var`` (m^2): ``sqrt(var)``; ValueError if
    ``var < 0``."""
    if var < 0:
        raise ValueError(f"pose_cov has negative position variance {var!r}")
    return math.sqrt(var)


@jit
def _information(z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`information_from_measurements` of float64 ``z (m, 2)``, ``R (m, 2, 2)``."""
    m = len(z)
    u = np.zeros((m, 4))
    U = np.zeros((m, 4, 4))
    for q in range(m):
        r00, r01, r10, r11 = R[q, 0, 0], R[q, 0, 1], R[q, 1, 0], R[q, 1, 1]
        if r01 != r10:
            r01 = r10 = 0.5 * (r01 + r10)
        i00, i01, i10, i11 = inv_2x2_parts(r00, r01, r10, r11)
        # H only selects, so H^T R^-1 z and H^T R^-1 H are R^-1 z and R^-1 placed at the
        # position entries and exact zeros elsewhere (their other terms are products with 0).
        # rounded as numpy's matrix product of the earlier version
        u[q, 0] = fma(i00, z[q, 0], i01 * z[q, 1])
        u[q, 2] = fma(i10, z[q, 0], i11 * z[q, 1])
        U[q, 0, 0], U[q, 0, 2], U[q, 2, 0], U[q, 2, 2] = i00, i01, i10, i11
    return u, U


def information_from_measurements(z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u = H^T R^-1 z (m, 4)`` and ``U = H^T R^-1 H (m, 4, 4)`` for ``z (m, 2)``, ``R (m, 2, 2)``
    (R symmetric positive definite; an asymmetry is averaged out first). Compiled: one call
    per message."""
    z = np.ascontiguousarray(z, dtype=np.float64).reshape(-1, 2)
    R = np.ascontiguousarray(R, dtype=np.float64).reshape(-1, 2, 2)
    if len(z) != len(R):
        raise ValueError(f"z and R disagree in length ({len(z)}, {len(R)})")
    return _information(z, R)


@jit
def _measurement(u: np.ndarray, U: np.ndarray, q: int, z: np.ndarray, R: np.ndarray) -> None:
    """``z[q] = R[q] u_pos``, ``R[q] = U_pos^-1`` of row ``q`` of ``u (m, 4)``, ``U (m, 4, 4)``
    (the position block's off-diagonal averaged when it is not exactly symmetric)."""
    a, b, c, d = U[q, 0, 0], U[q, 0, 2], U[q, 2, 0], U[q, 2, 2]
    if b != c:
        b = 0.5 * (b + c)
    r00, r01, r10, r11 = inv_2x2_parts(a, b, b, d)
    R[q, 0, 0], R[q, 0, 1], R[q, 1, 0], R[q, 1, 1] = r00, r01, r10, r11
    z[q, 0] = fma(r00, u[q, 0], r01 * u[q, 2])  # rounded as numpy's matmul was
    z[q, 1] = fma(r10, u[q, 0], r11 * u[q, 2])


@jit
def _measurements(u: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = len(u)
    z = np.empty((m, 2))
    R = np.empty((m, 2, 2))
    for q in range(m):
        _measurement(u, U, q, z, R)
    return z, R


def measurements_from_information(u: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`information_from_measurements`: ``z (m, 2)``, ``R (m, 2, 2)`` from
    ``u (m, 4)`` and ``U (m, 4, 4)`` whose position block is positive definite (and symmetric;
    an asymmetry is averaged out first)."""
    u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 4)
    U = np.ascontiguousarray(U, dtype=np.float64).reshape(-1, 4, 4)
    if len(u) != len(U):
        raise ValueError(f"u and U disagree in length ({len(u)}, {len(U)})")
    return _measurements(u, U)


def make_message(sender: str, stamp: float, sigma: float, tracks: TrackSet,
                 info_ids: np.ndarray, z: np.ndarray, R: np.ndarray) -> Message:
    """Build a well-formed message from the sender's confirmed ``tracks`` and the detections
    ``z (m, 2)``, ``R (m, 2, 2)`` that updated the tracks ``info_ids (m,)`` this period."""
    u, U = information_from_measurements(z, R)
    return _new_message(str(sender), float(stamp), float(sigma), tracks.ids.copy(),
                        tracks.x.copy(), tracks.P.copy(),
                        np.array(info_ids, dtype=np.int64).reshape(-1), u, U)


def _outgoing_message(sender: str, stamp: float, sigma: float, tracks: TrackSet,
                      info_ids: np.ndarray, z: np.ndarray, R: np.ndarray) -> Message:
    """:func:`make_message` of trusted arguments (the fusion agent's own): a str, floats, an
    int64 ``info_ids (m,)`` and C-contiguous float64 ``z (m, 2)``, ``R (m, 2, 2)``.
    ``tracks`` must be read-only arrays nobody modifies (the local tracker's snapshots): the
    message shares them instead of copying."""
    u, U = _information(z, R)
    return _new_message(sender, stamp, sigma, tracks.ids, tracks.x, tracks.P, info_ids.copy(),
                        u, U)


_INT64_MAX = np.iinfo(np.int64).max
_I64 = np.dtype(np.int64)
_F64 = np.dtype(np.float64)



def _check_array(name: str, value: object, shape_tail: tuple[int, ...], n: int | None,
                 kind: str) -> np.ndarray:
    """``value`` as a C-contiguous float64 (int64 for ``kind == "i"``) array, converted only
    if it is not one already, provided it is a numeric ndarray of shape ``(n, *shape_tail)``
    (integer for ``kind == "i"``, whose values must fit int64); else MessageRejected("shape")
    (or "out_of_range" for too large unsigned ids). ``n`` None: any leading length."""
    if not isinstance(value, np.ndarray):
        raise MessageRejected("shape", f"{name} is a {type(value).__name__}, not an ndarray")
    dk = value.dtype.kind
    if dk not in ("f", "i", "u") or (kind == "i" and dk == "f"):
        raise MessageRejected("shape", f"{name} has dtype {value.dtype}")
    shape = value.shape
    if len(shape) != 1 + len(shape_tail) or shape[1:] != shape_tail or (
            n is not None and shape[0] != n):
        want = ("n" if n is None else str(n),) + tuple(str(s) for s in shape_tail)
        raise MessageRejected("shape", f"{name} has shape {shape}, want ({', '.join(want)})")
    if kind == "i":
        if dk == "u" and value.size and value.max() > _INT64_MAX:
            raise MessageRejected("out_of_range", f"{name} exceeds int64")
        return np.ascontiguousarray(value, dtype=np.int64)
    return np.ascontiguousarray(value, dtype=np.float64)


#: Safety margin (relative to the largest eigenvalue) of the fast positive-definiteness
#: acceptance of the validation kernel: far above the rounding of either computation.
_PD_FAST_MARGIN = 1e-9

# Outcomes of _validate_arrays (0: valid); "which" names the array of the first failure.
_OK, _SHAPE, _NONFINITE, _OUT_OF_RANGE, _DUPLICATE_IDS, _INFO_IDS, _ASYMMETRIC, \
    _PD_UNDECIDED, _INFO_STRUCTURE, _MEASUREMENT_RANGE = range(10)
_ARRAY_NAMES = ("x", "P", "u", "U")


@jit
def _peak(a: np.ndarray) -> tuple[float, bool]:
    """Largest ``|entry|`` of ``a`` (NaN if one is NaN, as ``np.abs(a).max()``; 0 if empty) and
    whether every entry is finite."""
    peak, finite = 0.0, True
    for v in a.ravel():
        if not math.isfinite(v):
            finite = False
            if math.isnan(v):
                return math.nan, False
        peak = max(peak, abs(v))
    return peak, finite


@jit
def _symmetrise(A: np.ndarray, rtol: float) -> tuple[int, float]:
    """Check ``A (q, 4, 4)`` for symmetry, ``max |A - A^T| <= rtol (1 + max |A|)`` per matrix,
    and make it exactly symmetric, ``(A + A^T) / 2``, in place when some entry differs.
    Returns the first failing matrix and its asymmetry, or ``(-1, 0)``."""
    exact = True
    for i in range(len(A)):
        asym, scale = 0.0, 0.0
        for a in range(4):
            for b in range(4):
                scale = max(scale, abs(A[i, a, b]))
                asym = max(asym, abs(A[i, a, b] - A[i, b, a]))
        if asym > rtol * (1.0 + scale):
            return i, asym
        exact = exact and asym == 0.0
    if not exact:
        for i in range(len(A)):
            for a in range(4):
                for b in range(a + 1, 4):
                    A[i, a, b] = A[i, b, a] = 0.5 * (A[i, a, b] + A[i, b, a])
            for a in range(4):  # (A + A^T) / 2 on the diagonal too (a + a may overflow)
                A[i, a, a] = 0.5 * (A[i, a, a] + A[i, a, a])
    return -1, 0.0


@jit
def _clearly_pd(P: np.ndarray, U: np.ndarray, rtol: float, work: np.ndarray) -> bool:
    """True only if every symmetric ``P (n, 4, 4)`` and every position block of ``U (k, 4, 4)``
    has smallest eigenvalue above ``(rtol + margin) * trace`` (trace >= largest eigenvalue of
    a PSD matrix), proven by a Cholesky factorisation of the matrix minus that multiple of
    the identity: then the eigenvalue test of :func:`_check_pd_exact` passes too. False means
    "not shown", never "not PD". ``work``: (4, 4) scratch."""
    f = rtol + _PD_FAST_MARGIN
    for i in range(len(P)):
        tr = P[i, 0, 0] + P[i, 1, 1] + P[i, 2, 2] + P[i, 3, 3]
        if not (tr > 0.0 and cholesky_succeeds(P[i], f * tr, work)):
            return False
    block = work[2:, 2:]
    L = work[:2, :2]
    for i in range(len(U)):
        block[0, 0], block[1, 0], block[1, 1] = U[i, 0, 0], U[i, 2, 0], U[i, 2, 2]
        tr = U[i, 0, 0] + U[i, 2, 2]
        if not (tr > 0.0 and cholesky_succeeds(block, f * tr, L)):
            return False
    return True


@jit
def _distinct_and_rows(ids: np.ndarray, info_ids: np.ndarray, rows: np.ndarray) -> int:
    """0 if ``ids`` are distinct, ``info_ids`` distinct and among them (then ``rows`` receives
    the row of ``ids`` of each), 1 for repeated ``ids``, 2 for bad ``info_ids``."""
    n, k = len(ids), len(info_ids)
    if n <= 32 and k <= 32:  # a handful of tracks: pairwise comparisons beat sorting
        for i in range(n):
            for j in range(i + 1, n):
                if ids[i] == ids[j]:
                    return 1
        for q in range(k):
            for p in range(q + 1, k):
                if info_ids[q] == info_ids[p]:
                    return 2
            rows[q] = -1
            for i in range(n):
                if ids[i] == info_ids[q]:
                    rows[q] = i
                    break
            if rows[q] < 0:
                return 2
        return 0
    order = argsort_stable(ids)
    for i in range(n - 1):
        if ids[order[i]] == ids[order[i + 1]]:
            return 1
    info_order = argsort_stable(info_ids)
    for q in range(k - 1):
        if info_ids[info_order[q]] == info_ids[info_order[q + 1]]:
            return 2
    for q in range(k):  # binary search of each info id among the sorted ids
        v, lo, hi = info_ids[q], 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if ids[order[mid]] < v:
                lo = mid + 1
            else:
                hi = mid
        if lo >= n or ids[order[lo]] != v:
            return 2
        rows[q] = order[lo]
    return 0




@jit
def _copy(src: np.ndarray, dst: np.ndarray, start: int) -> None:
    """``dst[start:start + len(src)] = src`` (1-D float64; a loop is quicker to compile)."""
    for i in range(len(src)):
        dst[start + i] = src[i]


@jit
def _validate_arrays(ids: np.ndarray, x: np.ndarray, P: np.ndarray, info_ids: np.ndarray,
                     u: np.ndarray, U: np.ndarray, bounds: np.ndarray, pd_shown: bool,
                     ints: np.ndarray, floats: np.ndarray) -> int:
    """The array checks of :func:`validated` in one compiled pass, in the order of
    :data:`REJECTION_REASONS`, on int64 ``ids (n,)``, ``info_ids (k,)``, float64 ``x (n, 4)``,
    ``P (n, 4, 4)``, ``u (k, 4)``, ``U (k, 4, 4)`` (those dtypes and dimensions; the lengths are
    checked here) and ``bounds`` (:attr:`MessageLimits._kernel_bounds`).

    ``ints`` (``n + 2 k + 2``, int64) and ``floats`` (``20 n + 26 k + 17``, float64) receive
    private copies of ``[ids (n), info_ids (k), rows of info_ids in ids (k)]`` and of
    ``[P (16 n), U (16 k), x (4 n), u (4 k)]`` (P and U made exactly symmetric) followed by
    the measurements ``[R = U_pos^-1 (4 k), z = R u_pos (2 k)]`` and scratch.

    Returns 0 (valid) or the first failure: ``_SHAPE`` (a length: the exact checks must name
    it), ``_NONFINITE`` / ``_OUT_OF_RANGE`` with ``ints[-2]`` the array of
    :data:`_ARRAY_NAMES`, ``_DUPLICATE_IDS``, ``_INFO_IDS``, ``_ASYMMETRIC`` with ``ints[-2]``
    0 / 1 for P / U and ``ints[-1]``, ``floats[-1]`` the first asymmetric matrix and its
    asymmetry, ``_PD_UNDECIDED`` when the fast proof of positive definiteness failed and the
    exact test must decide (then call again with ``pd_shown``), ``_INFO_STRUCTURE``,
    ``_MEASUREMENT_RANGE``.
    """
    max_state, max_cov, max_info = bounds[0], bounds[1], bounds[2]
    n, k = len(ids), len(info_ids)
    ints[-2], ints[-1], floats[-1] = 0, 0, 0.0
    if (x.shape[0] != n or x.shape[1] != 4 or P.shape[0] != n
            or P.shape[1] != 4 or P.shape[2] != 4 or u.shape[0] != k or u.shape[1] != 4
            or U.shape[0] != k or U.shape[1] != 4 or U.shape[2] != 4):
        return _SHAPE
    nP, nU = 16 * n, 16 * (n + k)
    nx, nu = nU + 4 * n, nU + 4 * (n + k)
    Pc = floats[:nP].reshape(n, 4, 4)
    Uc = floats[nP:nU].reshape(k, 4, 4)
    uc = floats[nx:nu].reshape(k, 4)
    R = floats[nu:nu + 4 * k].reshape(k, 2, 2)
    z = floats[nu + 4 * k:nu + 6 * k].reshape(k, 2)
    work = floats[nu + 6 * k:nu + 6 * k + 16].reshape(4, 4)
    _copy(P.ravel(), floats, 0)
    _copy(U.ravel(), floats, nP)
    _copy(x.ravel(), floats, nU)
    _copy(u.ravel(), floats, nx)
    for i in range(n):
        ints[i] = ids[i]
    for q in range(k):
        ints[n + q] = info_ids[q]

    peaks = (_peak(x), _peak(P), _peak(u), _peak(U))
    for a in range(4):
        if not peaks[a][1]:
            ints[-2] = a
            return _NONFINITE
    for a in range(4):
        if peaks[a][0] > (max_state, max_cov, max_info, max_cov)[a]:
            ints[-2] = a
            return _OUT_OF_RANGE

    bad = _distinct_and_rows(ids, info_ids, ints[n + k:n + 2 * k])
    if bad:
        return _DUPLICATE_IDS if bad == 1 else _INFO_IDS

    for a in range(2):
        i, asym = _symmetrise(Pc if a == 0 else Uc, bounds[3])
        if i >= 0:
            ints[-2], ints[-1], floats[-1] = a, i, asym
            return _ASYMMETRIC
    if not pd_shown and not _clearly_pd(Pc, Uc, bounds[4], work):
        return _PD_UNDECIDED

    atol = bounds[5]
    for q in range(k):
        # entries that must be 0 usually are exactly 0 (make_message builds them with H)
        scale_u = max(abs(uc[q, 0]), abs(uc[q, 1]), abs(uc[q, 2]), abs(uc[q, 3]))
        if max(abs(uc[q, 1]), abs(uc[q, 3])) > atol * scale_u:
            return _INFO_STRUCTURE
        scale_U, off = 0.0, 0.0
        for a in range(4):
            for b in range(4):
                v = abs(Uc[q, a, b])
                scale_U = max(scale_U, v)
                if a % 2 or b % 2:
                    off = max(off, v)
        if off > atol * scale_U:
            return _INFO_STRUCTURE

    for q in range(k):
        _measurement(uc, Uc, q, z, R)
    # NaN fails the comparisons (an infinity passes only an infinite bound)
    if not (_peak(z)[0] <= max_state and _peak(R)[0] <= max_cov):
        return _MEASUREMENT_RANGE
    return _OK


def _check_pd_exact(name: str, A: np.ndarray, rtol: float) -> None:
    """The definition: every smallest eigenvalue above ``rtol`` times the largest |eigenvalue|
    (MessageRejected("not_pd") naming the first matrix that fails)."""
    if not len(A):
        return
    eig = np.linalg.eigvalsh(A)
    bad = np.flatnonzero(eig[:, 0] <= rtol * np.abs(eig).max(axis=1))
    if len(bad):
        raise MessageRejected("not_pd", f"{name}[{bad[0]}] is not positive definite "
                              f"(smallest eigenvalue {eig[bad[0], 0]:.3g})")


class Validated(NamedTuple):
    """A received message after validation: private float64 / int64 arrays (``P`` and ``U``
    exactly symmetric), the measurements ``z = U_pos^-1 u_pos (k, 2)``, ``R = U_pos^-1
    (k, 2, 2)`` in the sender's frame, and ``info_rows (k,)``: the row of ``ids`` each
    ``info_ids`` entry is. ``u`` and ``U`` are views of ``buffer`` made on access (the fusion
    agent needs only the measurements)."""

    sender: str
    stamp: float
    sigma: float
    ids: np.ndarray
    x: np.ndarray
    P: np.ndarray
    info_ids: np.ndarray
    z: np.ndarray
    R: np.ndarray
    info_rows: np.ndarray
    buffer: np.ndarray  # the float copies, laid out as :func:`_validate_arrays` writes them

    @property
    def u(self) -> np.ndarray:
        """``(k, 4)`` information vectors."""
        n, k = len(self.ids), len(self.info_ids)
        return self.buffer[20 * n + 16 * k:20 * (n + k)].reshape(k, 4)

    @property
    def U(self) -> np.ndarray:
        """``(k, 4, 4)`` information matrices."""
        n, k = len(self.ids), len(self.info_ids)
        return self.buffer[16 * n:16 * (n + k)].reshape(k, 4, 4)


def validate_message(payload: object, *, receiver: str, now: float,
                     limits: MessageLimits = MessageLimits()) -> Message:
    """Check a received payload and return a normalised private copy of it.

    Args:
        payload: whatever the network delivered.
        receiver: the receiving agent's name (its own messages are rejected as ``self``).
        now: the receiver's current time in s.
        limits: what is accepted.

    Returns:
        A new :class:`Message` with float64/int64 arrays owned by the caller, ``P`` and ``U``
        exactly symmetric, ``stamp`` and ``sigma`` plain floats.

    Raises:
        MessageRejected: with ``reason`` in :data:`REJECTION_REASONS`; checks run in the order
        of that tuple and the first failure is reported. Nothing is modified.
    """
    return validate_message_measurements(payload, receiver=receiver, now=now, limits=limits)[0]


def validate_message_measurements(payload: object, *, receiver: str, now: float,
                                  limits: MessageLimits = MessageLimits()
                                  ) -> tuple[Message, np.ndarray, np.ndarray]:
    """:func:`validate_message`, also returning the measurements the validation recovered,
    ``z (k, 2)``, ``R (k, 2, 2)`` = :func:`measurements_from_information` of the message's
    ``u``, ``U`` (so a receiver need not compute them again).

    Args:
        payload: whatever the network delivered.
        receiver: the receiving agent's name (its own messages are rejected as ``self``).
        now: the receiver's current time in s.
        limits: what is accepted.

    Returns:
        ``(message, z, R)``: the message as :func:`validate_message` returns it and its
        measurements in the sender's frame (empty arrays when it carries no information).

    Raises:
        MessageRejected: with ``reason`` in :data:`REJECTION_REASONS`; checks run in the order
        of that tuple and the first failure is reported. Nothing is modified.
    """
    v = validated(payload, receiver=receiver, now=now, limits=limits)
    return _new_message(v.sender, v.stamp, v.sigma, v.ids, v.x, v.P, v.info_ids, v.u,
                        v.U), v.z, v.R


def validated(payload: object, *, receiver: str, now: float, limits: MessageLimits
              ) -> Validated:
    """:func:`validate_message_measurements` as a :class:`Validated` record (the fusion
    agent's entry point). The scalar fields and the array types are checked here, the
    lengths and every array entry in one compiled pass (:func:`_validate_arrays`); arrays of
    other types take the exact one-by-one checks and conversions of :func:`_checked_arrays`
    first, and only a message whose positive definiteness the fast proof cannot show goes
    through the exact eigenvalue test.

    Raises:
        MessageRejected: as :func:`validate_message_measurements`.
    """
    if type(payload) is not Message and not isinstance(payload, Message):
        raise MessageRejected("not_message", f"payload is a {type(payload).__name__}")
    m = payload
    sender, stamp, sigma = m.sender, m.stamp, m.sigma
    if type(sender) is not str and not isinstance(sender, str) or not sender:
        raise MessageRejected("sender", f"sender {sender!r} is not a non-empty str")
    if sender == receiver:
        raise MessageRejected("self", f"message from the receiver {receiver!r} itself")
    if type(stamp) is not float and not is_real(stamp) or not math.isfinite(stamp):
        raise MessageRejected("stamp", f"stamp {stamp!r} from {sender!r} is not finite")
    stamp = float(stamp)
    if stamp > now + limits.future_tolerance:
        raise MessageRejected("future", f"stamp {stamp!r} from {sender!r} is after now={now!r}")
    if now - stamp > limits.max_age:
        raise MessageRejected("stale", f"stamp {stamp!r} from {sender!r} is "
                              f"{now - stamp:.3g} s old (max_age {limits.max_age})")
    if type(sigma) is not float and not is_real(sigma) or not (
            math.isfinite(sigma) and sigma > 0):
        raise MessageRejected("sigma", f"sigma {sigma!r} from {sender!r} is not finite > 0")
    sigma = float(sigma)

    ids, x, P, info_ids, u, U = m.ids, m.x, m.P, m.info_ids, m.u, m.U
    # (the dtypes of numba's arrays are equal to, but rarely the same object as, _F64)
    if not (type(ids) is np.ndarray and type(x) is np.ndarray and type(P) is np.ndarray
            and type(info_ids) is np.ndarray and type(u) is np.ndarray
            and type(U) is np.ndarray and ids.ndim == 1 and info_ids.ndim == 1
            and x.ndim == 2 and u.ndim == 2 and P.ndim == 3 and U.ndim == 3
            and ids.dtype == _I64 and info_ids.dtype == _I64 and x.dtype == _F64
            and P.dtype == _F64 and u.dtype == _F64 and U.dtype == _F64):
        ids, x, P, info_ids, u, U = _checked_arrays(m, limits)
    n, k = len(ids), len(info_ids)
    if n > limits.max_tracks:  # before allocating for them
        _checked_arrays(m, limits)  # raises, naming the limit
    ints = np.empty(n + 2 * k + 2, np.int64)
    floats = np.empty(20 * n + 26 * k + 17)
    code = _validate_arrays(ids, x, P, info_ids, u, U, limits._kernel_bounds, False, ints,
                            floats)
    nP, nU = 16 * n, 16 * (n + k)
    if code:
        if code == _SHAPE:
            _checked_arrays(m, limits)  # raises, naming the array
            raise AssertionError("the validation kernel and _checked_arrays disagree")
        if code == _PD_UNDECIDED:
            _check_pd_exact("P", floats[:nP].reshape(n, 4, 4), limits.pd_rtol)
            _check_pd_exact("U[pos]", floats[nP:nU].reshape(k, 4, 4)[:, ::2, ::2],
                            limits.pd_rtol)
            code = _validate_arrays(ids, x, P, info_ids, u, U, limits._kernel_bounds, True,
                                    ints, floats)
        if code:
            _reject(code, int(ints[-2]), int(ints[-1]), float(floats[-1]), sender, limits)
    nu = nU + 4 * (n + k)
    # tuple.__new__: the NamedTuple's fields in order, without its keyword-handling __new__
    return tuple.__new__(Validated, (
        sender, stamp, sigma, ints[:n], floats[nU:nU + 4 * n].reshape(n, 4),
        floats[:nP].reshape(n, 4, 4), ints[n:n + k], floats[nu + 4 * k:nu + 6 * k].reshape(k, 2),
        floats[nu:nu + 4 * k].reshape(k, 2, 2), ints[n + k:n + 2 * k], floats))


def _checked_arrays(m: Message, limits: MessageLimits) -> tuple[np.ndarray, ...]:
    """The array fields of ``m`` checked one by one in the documented order and converted
    to C-contiguous int64 / float64 (MessageRejected on the first failure): the path of
    payloads whose arrays are not already of the kernel's types, and of the exact error."""
    ids = _check_array("ids", m.ids, (), None, "i")
    n = len(ids)
    if n > limits.max_tracks:
        raise MessageRejected("shape", f"{n} tracks exceed max_tracks={limits.max_tracks}")
    x = _check_array("x", m.x, (4,), n, "f")
    P = _check_array("P", m.P, (4, 4), n, "f")
    info_ids = _check_array("info_ids", m.info_ids, (), None, "i")
    k = len(info_ids)
    return (ids, x, P, info_ids, _check_array("u", m.u, (4,), k, "f"),
            _check_array("U", m.U, (4, 4), k, "f"))


def _reject(code: int, which: int, index: int, value: float, sender: str,
            limits: MessageLimits) -> None:
    """Raise the MessageRejected of a failed :func:`_validate_arrays`."""
    name = _ARRAY_NAMES[which]
    if code == _NONFINITE:
        raise MessageRejected("nonfinite", f"{name} from {sender!r} has NaN or inf")
    if code == _OUT_OF_RANGE:
        bound = (limits.max_abs_state, limits.max_abs_cov, limits.max_abs_info,
                 limits.max_abs_cov)[which]
        raise MessageRejected("out_of_range", f"|{name}| from {sender!r} exceeds {bound:g}")
    if code == _DUPLICATE_IDS:
        raise MessageRejected("ids", f"duplicate track ids from {sender!r}")
    if code == _INFO_IDS:
        raise MessageRejected("ids", f"info_ids from {sender!r} are duplicated or not among "
                              "its track ids")
    if code == _ASYMMETRIC:
        raise MessageRejected("asymmetric", f"{'PU'[which]}[{index}] is not symmetric "
                              f"(max |A - A^T| = {value:.3g})")
    if code == _INFO_STRUCTURE:
        raise MessageRejected("info_structure", f"u/U from {sender!r} are not of the form "
                              "H^T R^-1 z, H^T R^-1 H (velocity entries must be 0)")
    raise MessageRejected("out_of_range", f"measurements z = U^-1 u from {sender!r} exceed "
                          f"{limits.max_abs_state:g} (or R = U^-1 exceeds "
                          f"{limits.max_abs_cov:g})")
