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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackers.kalman import ADJ_SIGN, inv_2x2
from trackers.tracks import TrackSet

__all__ = [
    "REJECTION_REASONS",
    "Message",
    "MessageLimits",
    "MessageRejected",
    "information_from_measurements",
    "make_message",
    "measurements_from_information",
    "position_sigma",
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
    "sigma",  # sigma not a finite positive real number
    "shape",  # an array of the wrong shape or dtype kind
    "nonfinite",  # NaN or inf in ids, x, P, u or U
    "out_of_range",  # magnitude beyond the configured bounds (also of z = U^-1 u, R = U^-1)
    "ids",  # duplicate track ids, or info ids that are not track ids
    "asymmetric",  # P or U not symmetric
    "not_pd",  # P not positive definite, or U's position block not positive definite
    "info_structure",  # u or U not of the form H^T R^-1 z, H^T R^-1 H
)

_POS = np.array([0, 2])
_VEL = np.array([1, 3])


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
            if not _is_real(v) or math.isnan(v) or v < 0:
                raise ValueError(f"MessageLimits.{name} must be a number >= 0, got {v!r}")
        if not isinstance(self.max_tracks, int) or self.max_tracks < 0:
            raise ValueError(f"MessageLimits.max_tracks must be an int >= 0, got "
                             f"{self.max_tracks!r}")


def _new_message(sender: str, stamp: float, sigma: float, ids: np.ndarray, x: np.ndarray,
                 P: np.ndarray, info_ids: np.ndarray, u: np.ndarray, U: np.ndarray) -> Message:
    """``Message(...)`` of fields this module built or checked, without the frozen
    dataclass's per-field ``__init__`` (the same object)."""
    msg = object.__new__(Message)
    msg.__dict__.update(sender=sender, stamp=stamp, sigma=sigma, ids=ids, x=x, P=P,
                        info_ids=info_ids, u=u, U=U)
    return msg


def _is_real(v: object) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def position_sigma(pose_cov: np.ndarray) -> float:
    """Position std (m) of a robot from its (3, 3) pose covariance over [x, y, yaw]:
    ``sqrt(trace(pose_cov[:2, :2]) / 2)``, the RMS of the x and y standard deviations."""
    c = np.asarray(pose_cov, dtype=np.float64)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"pose_cov must be a finite (3, 3) array, got shape {c.shape}")
    var = 0.5 * (c[0, 0] + c[1, 1])
    if var < 0:
        raise ValueError(f"pose_cov has negative position variance {var!r}")
    return float(math.sqrt(var))


def information_from_measurements(z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``u = H^T R^-1 z (m, 4)`` and ``U = H^T R^-1 H (m, 4, 4)`` for ``z (m, 2)``, ``R (m, 2, 2)``
    (R symmetric positive definite; an asymmetry is averaged out first)."""
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 2, 2)
    m = len(z)
    if m != len(R):
        raise ValueError(f"z and R disagree in length ({m}, {len(R)})")
    u = np.zeros((m, 4))
    U = np.zeros((m, 4, 4))
    if m:
        if np.count_nonzero(R[:, 0, 1] - R[:, 1, 0]):
            R = 0.5 * (R + R.transpose(0, 2, 1))
        Ri = inv_2x2(R)
        # H only selects, so H^T R^-1 z and H^T R^-1 H are R^-1 z and R^-1 placed at the
        # position entries and exact zeros elsewhere (their other terms are products with 0).
        u[:, ::2] = (Ri @ z[:, :, None])[:, :, 0]
        U[:, ::2, ::2] = Ri
    return u, U


def _measurements(u: np.ndarray, U: np.ndarray, out: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`measurements_from_information` of float64 ``u (m, 4)``, ``U (m, 4, 4)`` with
    m >= 1 and exactly symmetric position blocks, without converting its inputs; ``out``
    (6 m,) optionally receives ``R`` (first 4 m entries) and ``z`` (the rest)."""
    m = len(u)
    if out is None:
        out = np.empty(6 * m)
    R = out[:4 * m].reshape(m, 2, 2)
    z = out[4 * m:].reshape(m, 2, 1)
    Up = U[:, ::2, ::2]
    det = Up[:, 0, 0] * Up[:, 1, 1] - Up[:, 0, 1] * Up[:, 0, 1]
    np.divide(Up[:, ::-1, ::-1] * ADJ_SIGN, det[:, None, None], out=R)
    np.matmul(R, u[:, ::2, None], out=z)
    return z[:, :, 0], R


def measurements_from_information(u: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`information_from_measurements`: ``z (m, 2)``, ``R (m, 2, 2)`` from
    ``u (m, 4)`` and ``U (m, 4, 4)`` whose position block is positive definite (and symmetric;
    an asymmetry is averaged out first)."""
    u = np.asarray(u, dtype=np.float64).reshape(-1, 4)
    U = np.asarray(U, dtype=np.float64).reshape(-1, 4, 4)
    if len(u) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    if np.count_nonzero(U[:, 0, 2] - U[:, 2, 0]):
        U = 0.5 * (U + U.transpose(0, 2, 1))
    return _measurements(u, U)


def make_message(sender: str, stamp: float, sigma: float, tracks: TrackSet,
                 info_ids: np.ndarray, z: np.ndarray, R: np.ndarray) -> Message:
    """Build a well-formed message from the sender's confirmed ``tracks`` and the detections
    ``z (m, 2)``, ``R (m, 2, 2)`` that updated the tracks ``info_ids (m,)`` this period."""
    u, U = information_from_measurements(z, R)
    return _new_message(str(sender), float(stamp), float(sigma), tracks.ids.copy(),
                        tracks.x.copy(), tracks.P.copy(),
                        np.array(info_ids, dtype=np.int64).reshape(-1), u, U)


_INT64_MAX = np.iinfo(np.int64).max


def _check_array(name: str, value: object, shape_tail: tuple[int, ...], n: int | None,
                 kind: str) -> np.ndarray:
    """``value`` itself if it is a numeric ndarray of shape ``(n, *shape_tail)`` (integer for
    ``kind == "i"``), else MessageRejected("shape") (``n`` None: any leading length)."""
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
    return value


def _int_array(name: str, value: object) -> np.ndarray:
    """``value (n,)`` as a new int64 array (see :func:`_check_array`)."""
    v = _check_array(name, value, (), None, "i")
    if v.dtype.kind == "u" and v.size and v.max() > _INT64_MAX:
        raise MessageRejected("out_of_range", f"{name} exceeds int64")
    return v.astype(np.int64, copy=True)


def _array(name: str, value: object, shape_tail: tuple[int, ...], n: int | None,
           kind: str) -> np.ndarray:
    """``value`` as a float64/int64 array of shape ``(n, *shape_tail)``; MessageRejected("shape")
    if it is not a numeric array of that shape (``n`` None: any leading length)."""
    if kind == "i":
        return _int_array(name, value)
    return _check_array(name, value, shape_tail, n, kind).astype(np.float64, copy=True)


def _check_symmetric(name: str, A: np.ndarray, rtol: float) -> np.ndarray:
    if not len(A):
        return A
    D = A - np.swapaxes(A, 1, 2)
    if not D.any():  # exactly symmetric (the common case): 0.5 (A + A^T) == A
        return A
    # every scale is >= 1, so a largest asymmetry below rtol passes every matrix
    if np.abs(D).max() > rtol:
        scale = 1.0 + np.abs(A).max(axis=(1, 2))
        asym = np.abs(D).max(axis=(1, 2))
        bad = np.flatnonzero(asym > rtol * scale)
        if len(bad):
            raise MessageRejected("asymmetric", f"{name}[{bad[0]}] is not symmetric "
                                  f"(max |A - A^T| = {asym[bad[0]]:.3g})")
    return 0.5 * (A + np.swapaxes(A, 1, 2))


#: Safety margin (relative to the largest eigenvalue) of the fast positive-definiteness
#: acceptance in :func:`_check_pd`: far above the rounding of either computation.
_PD_FAST_MARGIN = 1e-9
_DIAG4 = np.arange(4)


def _clearly_pd(A: np.ndarray, rtol: float) -> bool:
    """True only if every symmetric ``A (n, d, d)`` has smallest eigenvalue above
    ``(rtol + margin) * trace`` (trace >= largest eigenvalue of a PSD matrix), proven by a
    Cholesky factorisation of ``A - c I``: then the eigenvalue test of :func:`_check_pd` passes
    too. False means "not shown", never "not PD"."""
    tr = np.trace(A, axis1=1, axis2=2)
    if not (tr > 0).all():
        return False
    c = (rtol + _PD_FAST_MARGIN) * tr
    if A.shape[1] == 2:  # closed form: lam_min >= det / trace, so det > c * trace suffices
        a, b, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]
        return bool(((a > 0) & (a * d - b * b > c * tr)).all())
    shifted = A - c[:, None, None] * np.eye(A.shape[1])
    try:
        np.linalg.cholesky(shifted)
    except np.linalg.LinAlgError:
        return False
    return True


_POS_BLOCK = np.zeros((4, 4))
_POS_BLOCK[::2, ::2] = 1.0
_POS_BLOCK.flags.writeable = False


def _clearly_pd_pair(PU: np.ndarray, n: int, rtol: float) -> bool:
    """:func:`_clearly_pd` of the symmetric ``P = PU[:n]`` and of the position blocks
    ``U[:, ::2, ::2]`` of ``U = PU[n:]`` together (``PU (n + k, 4, 4)``, n + k >= 1), with one
    Cholesky factorisation: each position block is embedded as ``U_pos - c I`` on the position
    entries and the identity on the velocity ones, which has a Cholesky factorisation exactly
    when ``U_pos - c I`` is positive definite."""
    S = PU.copy()
    S[n:] *= _POS_BLOCK
    diag = S.reshape(-1, 16)[:, ::5]  # a view of the diagonals
    tr = diag.sum(axis=1)  # the position block's trace for the U rows
    if not tr.min() > 0:
        return False
    diag -= ((rtol + _PD_FAST_MARGIN) * tr)[:, None]
    diag[n:, 1::2] = 1.0
    try:
        np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return False
    return True


def _check_pd(name: str, A: np.ndarray, rtol: float) -> None:
    if not len(A) or _clearly_pd(A, rtol):
        return
    _check_pd_exact(name, A, rtol)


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


def _distinct(ids: list[int]) -> bool:
    """No repeated value in ``ids``."""
    return len(set(ids)) == len(ids)


def _subset(a: list[int], b: list[int]) -> bool:
    """Every value of ``a`` occurs in ``b``."""
    return set(a).issubset(b)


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
    if not isinstance(payload, Message):
        raise MessageRejected("not_message", f"payload is a {type(payload).__name__}")
    m = payload
    if not isinstance(m.sender, str) or not m.sender:
        raise MessageRejected("sender", f"sender {m.sender!r} is not a non-empty str")
    if m.sender == receiver:
        raise MessageRejected("self", f"message from the receiver {receiver!r} itself")
    if not _is_real(m.stamp) or not math.isfinite(float(m.stamp)):
        raise MessageRejected("stamp", f"stamp {m.stamp!r} from {m.sender!r} is not finite")
    stamp = float(m.stamp)
    if stamp > now + limits.future_tolerance:
        raise MessageRejected("future", f"stamp {stamp!r} from {m.sender!r} is after now={now!r}")
    if now - stamp > limits.max_age:
        raise MessageRejected("stale", f"stamp {stamp!r} from {m.sender!r} is "
                              f"{now - stamp:.3g} s old (max_age {limits.max_age})")
    if not _is_real(m.sigma) or not math.isfinite(float(m.sigma)) or not float(m.sigma) > 0:
        raise MessageRejected("sigma", f"sigma {m.sigma!r} from {m.sender!r} is not finite > 0")

    ids = _int_array("ids", m.ids)
    n = len(ids)
    if n > limits.max_tracks:
        raise MessageRejected("shape", f"{n} tracks exceed max_tracks={limits.max_tracks}")
    x = _check_array("x", m.x, (4,), n, "f")
    P = _check_array("P", m.P, (4, 4), n, "f")
    info_ids = _int_array("info_ids", m.info_ids)
    k = len(info_ids)
    u = _check_array("u", m.u, (4,), k, "f")
    U = _check_array("U", m.U, (4, 4), k, "f")
    # One float64 buffer holds private copies of P, U, x, u (in this order, so P and U form
    # one stack of 4x4 matrices for the checks below).
    nU, nx = 16 * (n + k), 16 * (n + k) + 4 * n
    buf = np.concatenate((P.reshape(-1), U.reshape(-1), x.reshape(-1), u.reshape(-1)),
                         dtype=np.float64)
    PU = buf[:nU].reshape(n + k, 4, 4)
    P, U = PU[:n], PU[n:]
    x, u = buf[nU:nx].reshape(n, 4), buf[nx:].reshape(k, 4)

    # The largest |entry| is NaN or inf exactly when an array holds a NaN or an inf; one
    # maximum over every entry decides the common case, each array is checked on its own
    # (in the documented order) only when that maximum exceeds the smallest bound.
    peak = float(np.abs(buf).max()) if len(buf) else 0.0
    if not peak <= min(limits.max_abs_state, limits.max_abs_cov, limits.max_abs_info) or (
            peak == math.inf):
        arrays = (("x", x, limits.max_abs_state), ("P", P, limits.max_abs_cov),
                  ("u", u, limits.max_abs_info), ("U", U, limits.max_abs_cov))
        peaks = [float(np.abs(a).max()) if a.size else 0.0 for _, a, _ in arrays]
        for (name, _, _), p in zip(arrays, peaks):
            if not math.isfinite(p):
                raise MessageRejected("nonfinite", f"{name} from {m.sender!r} has NaN or inf")
        for (name, _, bound), p in zip(arrays, peaks):
            if p > bound:
                raise MessageRejected("out_of_range",
                                      f"|{name}| from {m.sender!r} exceeds {bound:g}")

    id_list = ids.tolist()
    if not _distinct(id_list):
        raise MessageRejected("ids", f"duplicate track ids from {m.sender!r}")
    info_list = info_ids.tolist()
    if not _distinct(info_list) or not _subset(info_list, id_list):
        raise MessageRejected("ids", f"info_ids from {m.sender!r} are duplicated or not among "
                              "its track ids")

    if n + k and np.count_nonzero(PU - PU.transpose(0, 2, 1)):  # not exactly symmetric
        P = _check_symmetric("P", P, limits.symmetry_rtol)
        U = _check_symmetric("U", U, limits.symmetry_rtol)
        PU[:n], PU[n:] = P, U
        P, U = PU[:n], PU[n:]
    if n + k and not _clearly_pd_pair(PU, n, limits.pd_rtol):
        _check_pd_exact("P", P, limits.pd_rtol)
        _check_pd_exact("U[pos]", U[:, ::2, ::2], limits.pd_rtol)

    if k:
        # entries that must be 0 usually are exactly 0 (make_message builds them with H);
        # U is exactly symmetric here, so its rows 1 and 3 hold every off-block entry
        if np.count_nonzero(u[:, 1::2]) or np.count_nonzero(U[:, 1::2]):
            scale_u = np.abs(u).max(axis=1)
            scale_U = np.abs(U).max(axis=(1, 2))
            off = np.ones((4, 4), dtype=bool)
            off[np.ix_(_POS, _POS)] = False
            bad_u = np.abs(u[:, _VEL]).max(axis=1) > limits.structure_atol * scale_u
            bad_U = np.abs(U[:, off]).max(axis=1) > limits.structure_atol * scale_U
            if bad_u.any() or bad_U.any():
                raise MessageRejected("info_structure", f"u/U from {m.sender!r} are not of "
                                      "the form H^T R^-1 z, H^T R^-1 H (velocity entries must "
                                      "be 0)")
        zR = np.empty(6 * k)  # R then z, so that one maximum bounds both in the common case
        z, R = _measurements(u, U, zR)
        peak = float(np.abs(zR).max())
        if not (peak <= min(limits.max_abs_state, limits.max_abs_cov) or (
                float(np.abs(z).max()) <= limits.max_abs_state
                and float(np.abs(R).max()) <= limits.max_abs_cov)):
            raise MessageRejected("out_of_range", f"measurements z = U^-1 u from {m.sender!r} "
                                  f"exceed {limits.max_abs_state:g} (or R = U^-1 exceeds "
                                  f"{limits.max_abs_cov:g})")
    else:
        z, R = np.zeros((0, 2)), np.zeros((0, 2, 2))
    return _new_message(m.sender, stamp, float(m.sigma), ids, x, P, info_ids, u, U), z, R
