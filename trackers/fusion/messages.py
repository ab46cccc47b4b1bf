"""The message one robot broadcasts each control period, and its validation on receipt.

What this module is for: the wire format between robots -- the schema (:class:`Message`, the
one declaration of the fields), what a receiver accepts (:class:`MessageLimits`), building a
message (:func:`make_message`) and validating a received one (:func:`validate_message`,
:func:`validate_for_fusion`). The compiled per-entry checks are :mod:`~.message_checks`.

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
fields and the array types are checked in Python, every entry by
:func:`~trackers.fusion.message_checks.validate_arrays`,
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

from trackers.fusion.message_checks import (
    ARRAY_NAMES,
    ASYMMETRIC,
    DUPLICATE_IDS,
    INFO_IDS,
    INFO_STRUCTURE,
    NONFINITE,
    OUT_OF_RANGE,
    PD_UNDECIDED,
    SHAPE,
    recover_measurement,
    validate_arrays,
)
from trackers.numerics.checks import is_real
from trackers.numerics.jit import fma, jit
from trackers.numerics.linalg import inv_2x2_parts
from trackers.tracks import TrackSet

__all__ = [
    "REJECTION_REASONS",
    "Message",
    "MessageLimits",
    "MIN_POSITION_SIGMA",
    "MessageRejected",
    "Validated",
    "floor_sigma",
    "information_from_measurements",
    "make_message",
    "make_message_trusted",
    "measurements_from_information",
    "position_sigma",
    "sigma_from_variance",
    "validate_for_fusion",
    "validate_message",
    "validate_message_measurements",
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
    "sigma",  # sigma not a finite positive real number (a sender floors its own at
    #           MIN_POSITION_SIGMA, so only a foreign or broken sender sends 0)
    "shape",  # an array of the wrong shape or dtype kind
    "nonfinite",  # NaN or inf in ids, x, P, u or U
    "out_of_range",  # magnitude beyond the configured bounds (also of z = U^-1 u, R = U^-1)
    "ids",  # duplicate track ids, or info ids that are not track ids
    "asymmetric",  # P or U not symmetric
    "not_pd",  # P not positive definite, or U's position block not positive definite
    "info_structure",  # u or U not of the form H^T R^-1 z, H^T R^-1 H
    # The receiving agent's check after validation (validate_message never raises it): a
    # valid message from a sender outside the agent's team, or, without a team, from one more
    # sender than MessageLimits.max_senders while that many others are active.
    "unknown_sender",
)

#: Smallest position standard deviation (m) a sender puts in its message: a robot whose
#: localization reports no position uncertainty at all (all-zero noise, a perfect fix) would
#: send ``sigma = 0``, which every receiver must reject (inverse-sigma weights become
#: infinite), silently turning fusion into local tracking. A position std below a millimetre
#: is not physical for a mobile robot (wheel slip, lidar range noise and the map alone are
#: larger), so the sender floors its sigma here (:func:`floor_sigma`). The presets' sigmas are
#: centimetres and more, far above it: no episode changes.
MIN_POSITION_SIGMA = 1e-3


def floor_sigma(sigma: float) -> float:
    """The position std (m) a sender puts in its message: ``max(sigma, MIN_POSITION_SIGMA)``
    (NaN stays NaN, and is rejected by the receiver)."""
    return sigma if not sigma < MIN_POSITION_SIGMA else MIN_POSITION_SIGMA

class MessageRejected(ValueError):
    """A received payload failed validation; ``reason`` is one of :data:`REJECTION_REASONS`."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"message rejected ({reason}): {detail}")
        self.reason = reason


@dataclass(frozen=True, eq=False)
class Message:
    """One robot's broadcast for one control period (see the module docstring).

    A wire payload: the constructor stores what it is given unchanged and checks nothing,
    so a receiver must pass it through :func:`validate_message` before use. These fields are
    the schema's one declaration: a validated message is a :class:`Message` too
    (:attr:`Validated.message`).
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
        max_senders: most distinct senders a receiver without a team keeps state for
            (alignment window, association links, counters); default 64. A valid message from
            a further sender is rejected as ``unknown_sender`` unless a known sender has been
            silent (no accepted message) for longer than ``max_age``: its state is dropped to
            make room. An agent with a team admits exactly its team instead.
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
    max_senders: int = 64

    def __post_init__(self) -> None:
        for name in ("max_age", "future_tolerance", "max_abs_state", "max_abs_cov",
                     "max_abs_info", "symmetry_rtol", "pd_rtol", "structure_atol"):
            v = getattr(self, name)
            if not is_real(v) or math.isnan(v) or v < 0:
                raise ValueError(f"MessageLimits.{name} must be a number >= 0, got {v!r}")
        for name in ("max_tracks", "max_senders"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"MessageLimits.{name} must be an int >= 0, got {v!r}")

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
def _measurements(u: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = len(u)
    z = np.empty((m, 2))
    R = np.empty((m, 2, 2))
    for q in range(m):
        recover_measurement(u, U, q, z, R)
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
    ``z (m, 2)``, ``R (m, 2, 2)`` that updated the tracks ``info_ids (m,)`` this period;
    ``sigma`` (m) is floored at :data:`MIN_POSITION_SIGMA` (:func:`floor_sigma`)."""
    u, U = information_from_measurements(z, R)
    return _new_message(str(sender), float(stamp), floor_sigma(float(sigma)), tracks.ids.copy(),
                        tracks.x.copy(), tracks.P.copy(),
                        np.array(info_ids, dtype=np.int64).reshape(-1), u, U)


def make_message_trusted(sender: str, stamp: float, sigma: float, tracks: TrackSet,
                         info_ids: np.ndarray, z: np.ndarray, R: np.ndarray) -> Message:
    """:func:`make_message` without its conversions and copies (the fusion agent's outgoing
    message, once per period).

    The caller guarantees what :func:`make_message` would otherwise ensure: ``sender`` a str,
    ``stamp`` (s) and ``sigma`` (m) floats (``sigma`` already floored: :func:`floor_sigma`),
    ``info_ids (m,)`` int64, ``z (m, 2)`` (m) and ``R (m, 2, 2)`` (m^2, symmetric positive
    definite) C-contiguous float64 in the sender's map frame; nothing is checked. ``tracks`` must hold read-only arrays nobody modifies (the
    local tracker's snapshots): the message shares them instead of copying (``info_ids`` is
    copied, ``u``, ``U`` are new)."""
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
    """A received message after :func:`validate_for_fusion`: the message and what its
    validation found on the way.

    Attributes:
        message: the normalised private copy :func:`validate_message` returns (float64 /
            int64 arrays, ``P`` and ``U`` exactly symmetric, plain float ``stamp`` and
            ``sigma``; its arrays are views of one buffer the validation filled).
        z: ``(k, 2)`` measurements ``U_pos^-1 u_pos`` (m), sender's frame.
        R: ``(k, 2, 2)`` their covariances ``U_pos^-1`` (m^2).
        info_rows: ``(k,)`` int64, the row of ``message.ids`` each ``message.info_ids`` entry
            is.
    """

    message: Message
    z: np.ndarray
    R: np.ndarray
    info_rows: np.ndarray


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
    v = validate_for_fusion(payload, receiver=receiver, now=now, limits=limits)
    return v.message, v.z, v.R


def validate_for_fusion(payload: object, *, receiver: str, now: float, limits: MessageLimits
                        ) -> Validated:
    """Validate a received payload as :func:`validate_message_measurements` does (every check,
    the same result) and return it as a :class:`Validated` record, with the rows of the info
    ids among the track ids (the fusion agent's entry point, once per delivered message).

    The scalar fields and the array types are checked here, the lengths and every array
    entry in one compiled pass (:func:`~trackers.fusion.message_checks.validate_arrays`);
    arrays of other types take the exact one-by-one checks and conversions of
    :func:`_checked_arrays` first, and only a message whose positive definiteness the fast
    proof cannot show goes through the exact eigenvalue test.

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
    code = validate_arrays(ids, x, P, info_ids, u, U, limits._kernel_bounds, False, ints,
                           floats)
    nP, nU = 16 * n, 16 * (n + k)
    if code:
        if code == SHAPE:
            _checked_arrays(m, limits)  # raises, naming the array
            raise AssertionError("the validation kernel and _checked_arrays disagree")
        if code == PD_UNDECIDED:
            _check_pd_exact("P", floats[:nP].reshape(n, 4, 4), limits.pd_rtol)
            _check_pd_exact("U[pos]", floats[nP:nU].reshape(k, 4, 4)[:, ::2, ::2],
                            limits.pd_rtol)
            code = validate_arrays(ids, x, P, info_ids, u, U, limits._kernel_bounds, True,
                                   ints, floats)
        if code:
            _reject(code, int(ints[-2]), int(ints[-1]), float(floats[-1]), sender, limits)
    nx, nu = nU + 4 * n, nU + 4 * (n + k)
    # the layout of validate_arrays: floats [P, U, x, u, R, z, scratch], ints [ids, info_ids,
    # info rows, scratch]
    msg = _new_message(sender, stamp, sigma, ints[:n], floats[nU:nx].reshape(n, 4),
                       floats[:nP].reshape(n, 4, 4), ints[n:n + k],
                       floats[nx:nu].reshape(k, 4), floats[nP:nU].reshape(k, 4, 4))
    # tuple.__new__: the NamedTuple's fields in order, without its keyword-handling __new__
    return tuple.__new__(Validated, (
        msg, floats[nu + 4 * k:nu + 6 * k].reshape(k, 2), floats[nu:nu + 4 * k].reshape(k, 2, 2),
        ints[n + k:n + 2 * k]))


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
    """Raise the MessageRejected of a failed :func:`validate_arrays`."""
    name = ARRAY_NAMES[which]
    if code == NONFINITE:
        raise MessageRejected("nonfinite", f"{name} from {sender!r} has NaN or inf")
    if code == OUT_OF_RANGE:
        bound = (limits.max_abs_state, limits.max_abs_cov, limits.max_abs_info,
                 limits.max_abs_cov)[which]
        raise MessageRejected("out_of_range", f"|{name}| from {sender!r} exceeds {bound:g}")
    if code == DUPLICATE_IDS:
        raise MessageRejected("ids", f"duplicate track ids from {sender!r}")
    if code == INFO_IDS:
        raise MessageRejected("ids", f"info_ids from {sender!r} are duplicated or not among "
                              "its track ids")
    if code == ASYMMETRIC:
        raise MessageRejected("asymmetric", f"{'PU'[which]}[{index}] is not symmetric "
                              f"(max |A - A^T| = {value:.3g})")
    if code == INFO_STRUCTURE:
        raise MessageRejected("info_structure", f"u/U from {sender!r} are not of the form "
                              "H^T R^-1 z, H^T R^-1 H (velocity entries must be 0)")
    raise MessageRejected("out_of_range", f"measurements z = U^-1 u from {sender!r} exceed "
                          f"{limits.max_abs_state:g} (or R = U^-1 exceeds "
                          f"{limits.max_abs_cov:g})")
