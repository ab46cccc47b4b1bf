"""Local multi-object tracker of one robot: CV Kalman filter, GNN association, track life cycle.

One :meth:`LocalTracker.step` per scan:

1. predict every track to the scan time (``dt`` from the previous step's time);
2. associate by global nearest neighbour on the gated squared Mahalanobis cost
   (:func:`trackers.perception.association.assign`) with confirmed tracks preferred: the assignment
   matches as many confirmed tracks as possible, then as many tentative ones, then has the
   least total cost;
3. Joseph-form update of the matched tracks; unmatched tracks coast on their prediction, so
   their covariance grows by ``Q`` every period;
4. life cycle: a tentative track is confirmed once it has ``confirm_hits`` hits (M) within its
   first ``confirm_window`` scans (N) and deleted as soon as it can no longer get there; a
   confirmed track is deleted after ``max_misses`` (K) consecutive misses; any track is
   deleted when the largest eigenvalue of its position covariance exceeds
   ``max_position_var``;
5. every detection left unmatched starts a tentative track at its position with zero velocity,
   position covariance ``R`` and velocity variance ``init_velocity_var`` per axis.

Track ids come from a counter and are never reused. All state lives in a few preallocated
arrays (no per-track Python objects) that the tracker grows by doubling; ids stay sorted
ascending because tracks are only appended or removed.

Compiled: steps 1-5 and the output (confirmed tracks, measured tracks) are one numba call
(:func:`_step_kernel`) on those arrays, with the assignment solved in the same call by
:func:`trackers.perception.association.solve_lsap`, a port of scipy's solver that gives the same answer
(ties included). A few tracks and detections per scan are far too small for numpy's per-call
overhead, which dominated the earlier numpy version.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from trackers.numerics.jit import jit
from trackers.numerics.linalg import symmetric_positive_definite_2x2
from trackers.perception.association import assign_core, cost_into, gate_threshold
from trackers.perception.kalman import predict_track, update_track
from trackers.tracks import TrackSet

__all__ = ["DEFAULT_TRACKER", "LocalTracker", "TrackerConfig"]

# columns of LocalTracker._meta; HIST holds a sentinel bit at the track's age followed by its
# hit (1) / miss (0) history, newest in bit 0, masked to confirm_window + 1 bits
_ID, _HIST, _MISS, _CONF = range(4)
# life-cycle codes of a tentative track's HIST value
_KEEP, _CONFIRM, _DROP = 0, 1, 2
# entries of LocalTracker._counts (written by the compiled step)
_NEXT_ID, _BORN, _DELETED, _CONFIRMED = range(4)
# entries of the float / int parameter vectors handed to the compiled step
_P_ACCEL, _P_GATE, _P_MAX_VAR, _P_DISP2, _P_VEL_VAR = range(5)
_I_MASK, _I_MAX_MISSES, _I_BORN_CONFIRMED = range(3)


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds of the local tracker (all SI).

    Attributes:
        accel_var: variance ``q`` of the white-noise acceleration of the CV model per axis,
            m^2/s^4 (see :mod:`trackers.perception.kalman`). Default 4.0 (2 m/s^2 standard deviation):
            large enough to follow the instant reversals of objects at up to ~1 m/s without
            losing the gate, which matters more for MOTA than smoothing on straight stretches.
        gate_probability: chi-square gate probability (2 dof) of the association. Default
            0.9999 (gate 18.4), permissive because reversals produce large innovations.
        confirm_hits: M of the M-of-N confirmation. Default 3.
        confirm_window: N of the M-of-N confirmation, scans counted from the track's birth
            (the birth detection is the first hit); at most 16. Default 5.
        max_misses: K, consecutive scans without a detection after which a confirmed track is
            deleted. Default 5 (0.5 s of coasting at 10 Hz).
        max_position_var: bound on the largest eigenvalue of a track's position covariance,
            m^2; a track beyond it is deleted. Default 1.0 (1 m standard deviation).
        init_velocity_var: velocity variance per axis of a new track, (m/s)^2. Default 1.0.
        min_confirm_displacement: moving-object gate, m. When > 0, a tentative track that has
            its M hits is confirmed only once its position estimate is at least this far from
            where it was born; until then it stays tentative (it keeps absorbing the detections
            of static structure, so no new tracks are born there, and it is never reported).
            A confirmed track stays confirmed when it stops (objects reverse). A displacement
            is used rather than the velocity estimate because the CV filter's velocity std stays
            near 0.27 m/s at the default ``accel_var``, as large as the objects' speed.
            Default 0.0 (off: every cluster is a candidate moving object, as in the paper).
    """

    accel_var: float = 4.0
    gate_probability: float = 0.9999
    confirm_hits: int = 3
    confirm_window: int = 5
    max_misses: int = 5
    max_position_var: float = 1.0
    init_velocity_var: float = 1.0
    min_confirm_displacement: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"TrackerConfig.{f.name} must be a finite number, got {v!r}")
        for name in ("accel_var", "max_position_var", "init_velocity_var"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrackerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.min_confirm_displacement < 0:
            raise ValueError(
                "TrackerConfig.min_confirm_displacement must be >= 0, got "
                f"{self.min_confirm_displacement!r}"
            )
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(
                f"TrackerConfig.gate_probability must be in (0, 1), got {self.gate_probability!r}"
            )
        for name in ("confirm_hits", "confirm_window", "max_misses"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"TrackerConfig.{name} must be an integer >= 1, got {v!r}")
        if self.confirm_window > 16:
            raise ValueError(
                f"TrackerConfig.confirm_window must be <= 16, got {self.confirm_window!r}"
            )
        if self.confirm_hits > self.confirm_window:
            raise ValueError(
                "TrackerConfig.confirm_hits must be <= confirm_window, got "
                f"{self.confirm_hits!r} > {self.confirm_window!r}"
            )


#: The default configuration (frozen, so safe to share).
DEFAULT_TRACKER = TrackerConfig()


def _life_cycle_table(hits_needed: int, window: int) -> np.ndarray:
    """Code (_KEEP, _CONFIRM, _DROP) of every tentative-track HIST value (2**(window+1),)."""
    v = np.arange(1 << (window + 1))
    bits = np.stack([(v >> b) & 1 for b in range(window + 1)])
    age = np.where(v > 0, window - np.argmax(bits[::-1], axis=0), 0)  # sentinel position
    hits = bits.sum(axis=0) - (v > 0)
    code = np.full(len(v), _KEEP, np.int8)
    code[(age - hits > window - hits_needed) & (v > 0)] = _DROP
    code[(hits >= hits_needed) & (v > 0)] = _CONFIRM
    return code



def _check_measurements(z, R) -> tuple[np.ndarray, np.ndarray]:
    """Read-only float64 copies of ``z`` (k, 2) and ``R`` (k, 2, 2), or ValueError naming the
    fault."""
    z = np.array(z, dtype=np.float64)
    R = np.array(R, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != 2:
        raise ValueError(f"z must have shape (k, 2), got {z.shape}")
    if R.shape != (len(z), 2, 2):
        raise ValueError(f"R must have shape ({len(z)}, 2, 2), got {R.shape}")
    if len(z):
        if not (np.isfinite(z).all() and np.isfinite(R).all()):
            raise ValueError("z and R must be finite")
        if not symmetric_positive_definite_2x2(R):
            raise ValueError("R must be symmetric positive definite")
    z.flags.writeable = False
    R.flags.writeable = False
    return z, R


@jit
def _step_kernel(x, P, x0, meta, n, z, R, dt, fpar, ipar, code, counts, m_ids, m_z, m_R):
    """Steps 1-5 of the module docstring on the tracker's arrays, in place.

    Args:
        x (cap, 4), P (cap, 4, 4), x0 (cap, 2), meta (cap, 4) int64: the state, rows ``< n``
            alive; ``cap >= n + len(z)``.
        z (k, 2), R (k, 2, 2): the detections; dt: time since the last step (s), 0 for no
            prediction; fpar, ipar: the ``_P_*`` / ``_I_*`` parameters; code: the life-cycle
            table; counts (4,) int64: the ``_NEXT_ID, ...`` counters, updated.
        m_ids (cap,), m_z (cap, 2), m_R (cap, 2, 2): buffers that receive, in their first
            ``n_measured`` rows, the confirmed tracks a detection updated (ids ascending) and
            that detection (written here rather than returned: each returned array costs
            about as much as the call itself).

    Returns:
        ``(n_alive, n_measured, ids, x, P)``: ``ids, x, P`` fresh arrays of the confirmed
        tracks.
    """
    k = z.shape[0]
    work = np.empty((4, 4))
    if n > 0 and dt > 0:
        q = fpar[_P_ACCEL]
        t2 = dt * dt
        q11 = q * t2 * t2 / 4.0
        q12 = q * t2 * dt / 2.0
        q22 = q * t2
        F = np.empty((4, 4))
        Q = np.empty((4, 4))
        for r in range(4):
            for c in range(4):
                F[r, c] = 1.0 if r == c else 0.0
                Q[r, c] = 0.0
        F[0, 1] = dt
        F[2, 3] = dt
        Q[0, 0] = Q[2, 2] = q11
        Q[0, 1] = Q[1, 0] = Q[2, 3] = Q[3, 2] = q12
        Q[1, 1] = Q[3, 3] = q22
        for i in range(n):
            predict_track(x, P, i, F, Q, work)

    det_of = np.empty(n, np.int64)  # detection matched to each track, -1 for none
    det_of[:] = -1
    used = np.zeros(k, np.bool_)
    if n > 0 and k > 0:
        cost = np.empty((n, k))
        cost_into(x, P, z, R, cost)
        preferred = np.empty(n, np.bool_)
        for i in range(n):
            preferred[i] = meta[i, _CONF] == 1
        ti, di = assign_core(cost, fpar[_P_GATE], preferred, True)
        for q in range(len(ti)):
            update_track(x, P, ti[q], z, R, di[q], work)
            det_of[ti[q]] = di[q]
            used[di[q]] = True

    # life cycle
    mask = ipar[_I_MASK]
    max_var = fpar[_P_MAX_VAR]
    disp2 = fpar[_P_DISP2]
    dead = np.zeros(n, np.bool_)
    n_new = 0
    over = False
    for i in range(n):
        hit = det_of[i] >= 0
        hist = ((meta[i, _HIST] << 1) | (1 if hit else 0)) & mask
        miss = 0 if hit else meta[i, _MISS] + 1
        c = code[hist]
        conf = meta[i, _CONF] == 1
        if c == _CONFIRM and not conf:
            newly = True
            if disp2 > 0:  # the moving-object gate
                d0 = x[i, 0] - x0[i, 0]
                d1 = x[i, 2] - x0[i, 1]
                newly = d0 * d0 + d1 * d1 >= disp2
            if newly:
                n_new += 1
                conf = True
        dead[i] = miss >= ipar[_I_MAX_MISSES] if conf else c == _DROP
        meta[i, _HIST] = hist
        meta[i, _MISS] = miss
        meta[i, _CONF] = 1 if conf else 0
        over = over or P[i, 0, 0] + P[i, 2, 2] > max_var  # trace >= lambda_max
    if over:
        for i in range(n):
            pa = P[i, 0, 0]
            pc = P[i, 2, 2]
            half_diff = 0.5 * (pa - pc)
            p02 = P[i, 0, 2]
            if 0.5 * (pa + pc) + np.sqrt(half_diff * half_diff + p02 * p02) > max_var:
                dead[i] = True

    q = 0
    for i in range(n):
        if det_of[i] >= 0 and meta[i, _CONF] == 1 and not dead[i]:
            j = det_of[i]
            m_ids[q] = meta[i, _ID]
            m_z[q, 0] = z[j, 0]
            m_z[q, 1] = z[j, 1]
            m_R[q, 0, 0] = R[j, 0, 0]
            m_R[q, 0, 1] = R[j, 0, 1]
            m_R[q, 1, 0] = R[j, 1, 0]
            m_R[q, 1, 1] = R[j, 1, 1]
            q += 1
    n_meas = q

    # remove the dead (order kept), then append the births in detection order
    n_keep = 0
    for i in range(n):
        if not dead[i]:
            if n_keep != i:
                _copy_row(x, P, x0, meta, i, n_keep)
            n_keep += 1
    counts[_DELETED] += n - n_keep
    counts[_CONFIRMED] += n_new
    n_alive = n_keep
    vel_var = fpar[_P_VEL_VAR]
    born_confirmed = ipar[_I_BORN_CONFIRMED]
    for j in range(k):
        if used[j]:
            continue
        b = n_alive
        x[b, 0] = z[j, 0]
        x[b, 1] = 0.0
        x[b, 2] = z[j, 1]
        x[b, 3] = 0.0
        for r in range(4):
            for c in range(4):
                P[b, r, c] = 0.0
        P[b, 0, 0] = R[j, 0, 0]
        P[b, 0, 2] = R[j, 0, 1]
        P[b, 2, 0] = R[j, 1, 0]
        P[b, 2, 2] = R[j, 1, 1]
        P[b, 1, 1] = vel_var
        P[b, 3, 3] = vel_var
        x0[b, 0] = z[j, 0]
        x0[b, 1] = z[j, 1]
        meta[b, _ID] = counts[_NEXT_ID]
        meta[b, _HIST] = 0b11  # sentinel at age 1, one hit
        meta[b, _MISS] = 0
        meta[b, _CONF] = born_confirmed
        counts[_NEXT_ID] += 1
        counts[_BORN] += 1
        counts[_CONFIRMED] += born_confirmed
        n_alive += 1
    ids, xc, Pc = _gather_confirmed(x, P, meta, n_alive)
    return n_alive, n_meas, ids, xc, Pc


@jit
def _copy_row(x, P, x0, meta, src, dst) -> None:
    """Row ``src`` of every state array to row ``dst``."""
    for r in range(4):
        x[dst, r] = x[src, r]
        meta[dst, r] = meta[src, r]
        for c in range(4):
            P[dst, r, c] = P[src, r, c]
    x0[dst, 0] = x0[src, 0]
    x0[dst, 1] = x0[src, 1]


@jit
def _gather_confirmed(x, P, meta, n):
    """Fresh ``(ids, x, P)`` of the confirmed tracks among rows ``< n``."""
    m = 0
    for i in range(n):
        m += meta[i, _CONF]
    ids = np.empty(m, np.int64)
    xc = np.empty((m, 4))
    Pc = np.empty((m, 4, 4))
    _fill_confirmed(x, P, meta, n, ids, xc, Pc)
    return ids, xc, Pc


@jit
def _fill_confirmed(x, P, meta, n, ids, xc, Pc) -> None:
    """Rows of the confirmed tracks among rows ``< n`` into ``ids``, ``xc``, ``Pc`` (in row
    order, as many rows as there are confirmed tracks)."""
    q = 0
    for i in range(n):
        if meta[i, _CONF] == 1:
            ids[q] = meta[i, _ID]
            for r in range(4):
                xc[q, r] = x[i, r]
                for c in range(4):
                    Pc[q, r, c] = P[i, r, c]
            q += 1


@jit
def _write_estimates(x, P, meta, n, ids, xn, Pn, m):
    """``x[r] = xn[q]``, ``P[r] = Pn[q]`` for the row ``r < n`` holding ``ids[q]`` (every id
    alive; the id column ascends, so a binary search finds it); returns fresh ``(x, P)`` of
    the ``m`` confirmed tracks afterwards (the ids of the confirmed tracks do not change)."""
    for q in range(ids.shape[0]):
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if meta[mid, _ID] < ids[q]:
                lo = mid + 1
            else:
                hi = mid
        for r in range(4):
            x[lo, r] = xn[q, r]
            for c in range(4):
                P[lo, r, c] = Pn[q, r, c]
    xc = np.empty((m, 4))
    Pc = np.empty((m, 4, 4))
    _fill_confirmed(x, P, meta, n, np.empty(m, np.int64), xc, Pc)
    return xc, Pc


class LocalTracker:
    """Tentative/confirmed/deleted multi-object tracker in one robot's map frame.

    Not thread-safe; one instance per robot. See the module docstring for the algorithm.
    """

    def __init__(self, config: TrackerConfig = DEFAULT_TRACKER) -> None:
        if not isinstance(config, TrackerConfig):
            raise ValueError(  # noqa: TRY004 - the team contract: bad input raises ValueError
                f"config must be a TrackerConfig, got {type(config).__name__}"
            )
        self.config = config
        self._code = _life_cycle_table(config.confirm_hits, config.confirm_window)
        fpar = np.zeros(5)
        fpar[_P_ACCEL] = config.accel_var
        fpar[_P_GATE] = gate_threshold(config.gate_probability, 2)
        fpar[_P_MAX_VAR] = config.max_position_var
        fpar[_P_DISP2] = config.min_confirm_displacement**2
        fpar[_P_VEL_VAR] = config.init_velocity_var
        ipar = np.zeros(3, np.int64)
        ipar[_I_MASK] = (1 << (config.confirm_window + 1)) - 1
        ipar[_I_MAX_MISSES] = config.max_misses
        ipar[_I_BORN_CONFIRMED] = int(config.confirm_hits <= 1)
        self._fpar, self._ipar = fpar, ipar
        self._t: float | None = None
        self._n = 0  # tracks alive: rows < _n of the arrays below
        self._n_measured = 0  # rows < _n_measured of _mids, _mz, _mR: measured()
        self._alloc(64)
        self._counts = np.zeros(4, np.int64)
        self._out: TrackSet | None = TrackSet.empty()

    def _alloc(self, cap: int) -> None:
        """State arrays of capacity ``cap`` holding the current tracks (and the measured
        buffers, holding the last step's measured tracks)."""
        n, m = self._n, self._n_measured
        x, P, x0, meta = np.zeros((cap, 4)), np.zeros((cap, 4, 4)), np.zeros((cap, 2)), \
            np.zeros((cap, 4), np.int64)
        mids, mz, mR = np.zeros(cap, np.int64), np.zeros((cap, 2)), np.zeros((cap, 2, 2))
        if n:
            x[:n], P[:n], x0[:n], meta[:n] = self._x[:n], self._P[:n], self._x0[:n], \
                self._meta[:n]
        if m:
            mids[:m], mz[:m], mR[:m] = self._mids[:m], self._mz[:m], self._mR[:m]
        self._x, self._P, self._x0, self._meta = x, P, x0, meta
        self._mids, self._mz, self._mR = mids, mz, mR

    # ------------------------------------------------------------------ queries
    @property
    def t(self) -> float | None:
        """Time (s) of the last :meth:`step`, None before the first."""
        return self._t

    @property
    def born(self) -> int:
        """Tracks born so far."""
        return int(self._counts[_BORN])

    @property
    def deleted(self) -> int:
        """Tracks deleted so far (life cycle and :meth:`delete`)."""
        return int(self._counts[_DELETED])

    @property
    def confirmations(self) -> int:
        """Tracks confirmed so far."""
        return int(self._counts[_CONFIRMED])

    def confirmed(self) -> TrackSet:
        """Confirmed tracks after the last step.

        Copies of the state, shared by every call until the next step and therefore read-only
        (copy before modifying).
        """
        out = self._out
        if out is None:
            ids, x, P = _gather_confirmed(self._x, self._P, self._meta, self._n)
            ids.setflags(write=False)
            x.setflags(write=False)
            P.setflags(write=False)
            out = self._out = TrackSet.trusted(ids, x, P)
        return out

    def tracks(self) -> TrackSet:
        """All tracks, tentative ones included (copies)."""
        n = self._n
        return TrackSet(self._meta[:n, _ID].copy(), self._x[:n].copy(), self._P[:n].copy())

    def measured(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Confirmed tracks a detection updated in the last step, with that detection.

        Returns:
            ``(ids (m,), z (m, 2), R (m, 2, 2))``, ids ascending (fresh arrays).
        """
        m = self._n_measured
        return self._mids[:m].copy(), self._mz[:m].copy(), self._mR[:m].copy()

    @property
    def stats(self) -> dict[str, int]:
        """Counters: tracks born, deleted and confirmed so far, tracks alive now."""
        return {
            "tracks_born": self.born,
            "tracks_deleted": self.deleted,
            "tracks_confirmed": self.confirmations,
            "tracks_alive": self._n,
        }

    # ------------------------------------------------------------------ step
    def step(self, t: float, z: np.ndarray, R: np.ndarray) -> TrackSet:
        """Process the detections of one scan taken at time ``t``.

        Args:
            t: scan time in seconds, not earlier than the previous step's.
            z: (k, 2) detections in the map frame (k may be 0).
            R: (k, 2, 2) their covariances, symmetric positive definite.

        Returns:
            The confirmed tracks after the step (as :meth:`confirmed`).

        Raises:
            ValueError: on a non-finite or earlier ``t`` or malformed ``z``/``R``; the tracker
                is left unchanged.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._t is not None and t < self._t:
            raise ValueError(f"t must not decrease: {t!r} < previous {self._t!r}")
        z, R = _check_measurements(z, R)
        return self.step_trusted(t, z, R)

    def step_trusted(self, t: float, z: np.ndarray, R: np.ndarray) -> TrackSet:
        """:meth:`step` for callers that validated their input (an agent with its own
        detector's output): ``t`` a float not before :attr:`t`, ``z`` (k, 2) finite float64,
        ``R`` (k, 2, 2) finite float64 symmetric positive definite. Nothing is checked here;
        rows of ``z`` and ``R`` are copied (into :meth:`measured`), not kept."""
        n = self._n
        if n + len(z) > len(self._x):
            self._alloc(max(2 * len(self._x), n + len(z)))
        last = self._t
        self._n, self._n_measured, ids, x, P = _step_kernel(
            self._x, self._P, self._x0, self._meta, n, z, R,
            0.0 if last is None else t - last,
            self._fpar, self._ipar, self._code, self._counts, self._mids, self._mz, self._mR,
        )
        self._t = t
        # setflags: half the cost of assigning .flags.writeable
        ids.setflags(write=False)
        x.setflags(write=False)
        P.setflags(write=False)
        out = self._out = TrackSet.trusted(ids, x, P)
        return out

    # ------------------------------------------------------------------ external edits
    def _index_of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions of ``ids`` in the (ascending) id column and a mask of those present."""
        own = self._meta[: self._n, _ID]
        pos = np.searchsorted(own, ids)
        pos_c = np.minimum(pos, max(len(own) - 1, 0))
        present = (pos < len(own)) & (own[pos_c] == ids) if len(own) else np.zeros(len(ids), bool)
        return pos_c, present

    def set_estimates(self, ids, x, P) -> None:
        """Overwrite the state of existing tracks (e.g. after consensus).

        Args:
            ids: (m,) ids of tracks alive in this tracker, unique.
            x: (m, 4) new states; P: (m, 4, 4) new covariances, symmetric positive definite.

        Raises:
            ValueError: on an unknown or repeated id, a shape mismatch, a non-finite value or a
                covariance that is not symmetric positive definite; nothing is changed then.
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        x = np.asarray(x, dtype=np.float64)
        P = np.asarray(P, dtype=np.float64)
        m = len(ids)
        if x.shape != (m, 4) or P.shape != (m, 4, 4):
            raise ValueError(
                f"set_estimates: expected x ({m}, 4) and P ({m}, 4, 4), got {x.shape}, {P.shape}"
            )
        if m == 0:
            return
        if m > 1 and not (ids[1:] > ids[:-1]).all() and len(np.unique(ids)) != m:
            raise ValueError("set_estimates: ids must be unique")
        _pos, present = self._index_of(ids)
        if not present.all():
            raise ValueError(f"set_estimates: unknown track ids {ids[~present].tolist()}")
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise ValueError("set_estimates: x and P must be finite")
        PT = P.swapaxes(-1, -2)
        if not (P == PT).all() and not np.allclose(P, PT, rtol=1e-9, atol=1e-12):
            raise ValueError("set_estimates: P must be symmetric")
        try:
            np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            raise ValueError("set_estimates: P must be positive definite") from None
        self.set_estimates_trusted(ids, np.ascontiguousarray(x), 0.5 * (P + PT))

    def set_estimates_trusted(self, ids: np.ndarray, x: np.ndarray, P: np.ndarray) -> None:
        """:meth:`set_estimates` for callers that guarantee its preconditions (the fusion
        agent writing back results for ids of :meth:`confirmed`): ``ids (m,)`` int64 ids of
        tracks alive now (distinct, any order), ``x (m, 4)`` finite float64, ``P (m, 4, 4)``
        finite float64, exactly symmetric and positive definite. Nothing is checked (the
        result is what :meth:`set_estimates` stores for such input)."""
        out = self._out
        if out is None:  # after delete(): confirmed() gathers everything anew
            _write_estimates(self._x, self._P, self._meta, self._n, ids, x, P, 0)
            return
        # the confirmed set keeps its ids: rebuild its states in the same call
        xc, Pc = _write_estimates(self._x, self._P, self._meta, self._n, ids, x, P,
                                  len(out.ids))
        xc.setflags(write=False)
        Pc.setflags(write=False)
        self._out = TrackSet.trusted(out.ids, xc, Pc)

    def delete(self, ids) -> None:
        """Remove the tracks with these ids (ids not alive are ignored); ids are not reused."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        n = self._n
        if len(ids) == 0 or n == 0:
            return
        pos, present = self._index_of(ids)
        if not present.any():
            return
        keep = np.ones(n, bool)
        keep[pos[present]] = False
        n_keep = int(keep.sum())
        for a in (self._x, self._P, self._x0, self._meta):
            a[:n_keep] = a[:n][keep]
        self._n = n_keep
        self._counts[_DELETED] += n - n_keep
        m = self._n_measured
        if m:
            ok = ~np.isin(self._mids[:m], ids)
            m = self._n_measured = int(ok.sum())
            for a in (self._mids, self._mz, self._mR):
                a[:m] = a[:len(ok)][ok]
        self._out = None
