"""Local multi-object tracker of one robot: CV Kalman filter, GNN association, track life cycle.

One :meth:`LocalTracker.step` per scan:

1. predict every track to the scan time (``dt`` from the previous step's time);
2. associate by global nearest neighbour on the gated squared Mahalanobis cost
   (:func:`trackers.association.assign`) with confirmed tracks preferred: the assignment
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

Track ids come from a counter and are never reused. All state lives in a few arrays (no
per-track Python objects); ids stay sorted ascending because tracks are only appended or
removed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from trackers import kalman
from trackers.association import assign, gate_threshold, mahalanobis_cost
from trackers.tracks import TrackSet

__all__ = ["DEFAULT_TRACKER", "LocalTracker", "TrackerConfig"]

# columns of LocalTracker._meta; HIST holds a sentinel bit at the track's age followed by its
# hit (1) / miss (0) history, newest in bit 0, masked to confirm_window + 1 bits
_ID, _HIST, _MISS, _CONF = range(4)
# life-cycle codes of a tentative track's HIST value
_KEEP, _CONFIRM, _DROP = 0, 1, 2
_NONE = np.zeros(0, np.intp)
_NONE.flags.writeable = False
_NO_MEASURED = (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2)))
for _a in _NO_MEASURED:
    _a.flags.writeable = False


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds of the local tracker (all SI).

    Attributes:
        accel_var: variance ``q`` of the white-noise acceleration of the CV model per axis,
            m^2/s^4 (see :mod:`trackers.kalman`). Default 4.0 (2 m/s^2 standard deviation):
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
    """Copies of ``z`` (k, 2) and ``R`` (k, 2, 2) as float64, or ValueError naming the fault."""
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
    return z, R


def symmetric_positive_definite_2x2(R: np.ndarray) -> bool:
    """Whether every finite float64 ``R (k, 2, 2)`` is exactly symmetric with positive leading
    minors (a minor that overflows counts as a failure, quietly)."""
    r00, r01 = R[:, 0, 0], R[:, 0, 1]
    with np.errstate(over="ignore", invalid="ignore"):
        return bool((np.minimum(r00, r00 * R[:, 1, 1] - r01 * r01) > 0).all()
                    and (r01 == R[:, 1, 0]).all())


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
        self._gate = gate_threshold(config.gate_probability, 2)
        self._hist_mask = (1 << (config.confirm_window + 1)) - 1
        self._code = _life_cycle_table(config.confirm_hits, config.confirm_window)
        self._F = np.eye(4)
        self._Q = np.zeros((4, 4))
        self._model_dt: float | None = None
        self._t: float | None = None
        self._next_id = 0
        self._meta = np.zeros((0, 4), np.int64)
        self._x = np.zeros((0, 4))
        self._P = np.zeros((0, 4, 4))
        self._x0 = np.zeros((0, 2))  # birth positions, for the moving-object gate
        self._measured_src: tuple | None = None
        self._out: TrackSet | None = TrackSet.empty()
        self._grow_birth_templates(64)
        self.born = 0
        self.deleted = 0
        self.confirmations = 0

    # ------------------------------------------------------------------ queries
    @property
    def t(self) -> float | None:
        """Time (s) of the last :meth:`step`, None before the first."""
        return self._t

    def confirmed(self) -> TrackSet:
        """Confirmed tracks after the last step.

        Copies of the state, shared by every call until the next step and therefore read-only
        (copy before modifying).
        """
        if self._out is None:
            c = self._meta[:, _CONF].nonzero()[0]
            ids = self._meta[:, _ID].take(c)
            x = self._x.take(c, axis=0)
            P = self._P.take(c, axis=0)
            ids.flags.writeable = x.flags.writeable = P.flags.writeable = False
            self._out = TrackSet.trusted(ids, x, P)
        return self._out

    def tracks(self) -> TrackSet:
        """All tracks, tentative ones included (copies)."""
        return TrackSet(self._meta[:, _ID].copy(), self._x.copy(), self._P.copy())

    def measured(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Confirmed tracks a detection updated in the last step, with that detection.

        Returns:
            ``(ids (m,), z (m, 2), R (m, 2, 2))``, ids ascending (fresh arrays).
        """
        if self._measured_src is None:
            return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2))
        ids, ok, di, z, R = self._measured_src
        d = di[ok]
        return ids[ok], z[d], R[d]

    @property
    def stats(self) -> dict[str, int]:
        """Counters: tracks born, deleted and confirmed so far, tracks alive now."""
        return {
            "tracks_born": self.born,
            "tracks_deleted": self.deleted,
            "tracks_confirmed": self.confirmations,
            "tracks_alive": len(self._meta),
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
        return self.step_validated(t, z, R)

    def step_validated(self, t: float, z: np.ndarray, R: np.ndarray) -> TrackSet:
        """:meth:`step` for callers that validated their input (an agent with its own
        detector's output): ``t`` a float not before :attr:`t`, ``z`` (k, 2) finite float64,
        ``R`` (k, 2, 2) finite float64 symmetric positive definite. Nothing is checked here;
        ``z`` and ``R`` are kept by reference (for :meth:`measured`) and must not be modified
        afterwards."""
        cfg = self.config
        meta, x, P, x0 = self._meta, self._x, self._P, self._x0
        n = len(meta)
        k = len(z)

        if n and self._t is not None and t > self._t:
            self._set_model(t - self._t)
            x, P = kalman.predict(x, P, self._F, self._Q)

        conf = meta[:, _CONF] == 1
        ti = di = _NONE
        if n and k:
            ti, di = assign(mahalanobis_cost(x, P, z, R), self._gate, conf)
            if len(ti):
                if x is self._x:  # no prediction happened: do not write into the old arrays
                    x, P = x.copy(), P.copy()
                x[ti], P[ti] = kalman.update(x[ti], P[ti], z[di], R[di])

        # life cycle (nothing below can raise: the state may now be written in place)
        hist = meta[:, _HIST] << 1
        hist[ti] |= 1  # the hits
        hist &= self._hist_mask
        miss = meta[:, _MISS] + 1
        miss[ti] = 0
        code = self._code[hist]
        newly = (code == _CONFIRM) & ~conf
        n_new = np.count_nonzero(newly)
        if cfg.min_confirm_displacement > 0 and n_new:
            d = x[newly][:, ::2] - self._x0[newly]
            newly[newly] = (d * d).sum(1) >= cfg.min_confirm_displacement**2
            n_new = np.count_nonzero(newly)
        conf |= newly
        dead = np.where(conf, miss >= cfg.max_misses, code == _DROP)
        pa = P[:, 0, 0]
        pc = P[:, 2, 2]
        if n and np.count_nonzero(pa + pc > cfg.max_position_var):  # trace >= lambda_max
            half_diff = 0.5 * (pa - pc)
            lam_max = 0.5 * (pa + pc) + np.sqrt(half_diff * half_diff + P[:, 0, 2] ** 2)
            dead |= lam_max > cfg.max_position_var
        meta[:, _HIST] = hist
        meta[:, _MISS] = miss
        meta[:, _CONF] = conf
        # rows of ti ascend (solver order), so the ids of the measured tracks do too
        self._measured_src = (meta[ti, _ID], conf[ti] & ~dead[ti], di, z, R) if len(ti) else None

        n_dead = np.count_nonzero(dead)
        if n_dead:
            keep = ~dead
            meta, x, P = meta[keep], x[keep], P[keep]
            x0 = x0[keep]
            self.deleted += n_dead
        self.confirmations += n_new

        nb = k - len(di)
        if nb:
            if nb > len(self._birth_P):
                self._grow_birth_templates(nb)
            free = np.ones(k, bool)
            free[di] = False
            zb = z[free]
            xb = np.zeros((nb, 4))
            xb[:, ::2] = zb
            Pb = self._birth_P[:nb].copy()
            Pb[:, ::2, ::2] = R[free]
            mb = self._birth_meta[:nb].copy()
            mb[:, _ID] += self._next_id
            self._next_id += nb
            self.born += nb
            if cfg.confirm_hits <= 1:
                self.confirmations += nb
            meta = np.concatenate((meta, mb))
            x = np.concatenate((x, xb))
            P = np.concatenate((P, Pb))
            x0 = np.concatenate((x0, zb))

        self._meta, self._x, self._P, self._x0 = meta, x, P, x0
        self._t = t
        self._out = None
        return self.confirmed()

    def _grow_birth_templates(self, nb: int) -> None:
        """Templates for ``nb`` or more new tracks: covariance and metadata rows."""
        cap = max(64, 1 << (nb - 1).bit_length())
        Pb = np.zeros((cap, 4, 4))
        Pb[:, 1, 1] = Pb[:, 3, 3] = self.config.init_velocity_var
        mb = np.zeros((cap, 4), np.int64)
        mb[:, _ID] = np.arange(cap)
        mb[:, _HIST] = 0b11  # sentinel at age 1, one hit
        mb[:, _CONF] = int(self.config.confirm_hits <= 1)
        self._birth_P, self._birth_meta = Pb, mb

    def _set_model(self, dt: float) -> None:
        """Write F and Q for period ``dt`` into the preallocated arrays (no allocation)."""
        if dt == self._model_dt:
            return
        q = self.config.accel_var
        self._F[0, 1] = self._F[2, 3] = dt
        t2 = dt * dt
        q11, q12, q22 = q * t2 * t2 / 4.0, q * t2 * dt / 2.0, q * t2
        Q = self._Q
        Q[0, 0] = Q[2, 2] = q11
        Q[0, 1] = Q[1, 0] = Q[2, 3] = Q[3, 2] = q12
        Q[1, 1] = Q[3, 3] = q22
        self._model_dt = dt

    # ------------------------------------------------------------------ external edits
    def _index_of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions of ``ids`` in the (ascending) id column and a mask of those present."""
        own = self._meta[:, _ID]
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
        pos, present = self._index_of(ids)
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
        xn = self._x.copy()
        Pn = self._P.copy()
        xn[pos] = x
        Pn[pos] = 0.5 * (P + P.swapaxes(-1, -2))
        self._x, self._P = xn, Pn
        self._out = None

    def set_estimates_validated(self, ids: np.ndarray, x: np.ndarray, P: np.ndarray) -> None:
        """:meth:`set_estimates` for callers that guarantee its preconditions (the fusion
        agent writing back results for ids of :meth:`confirmed`): ``ids (m,)`` int64 ids of
        tracks alive now (distinct, any order), ``x (m, 4)`` finite float64, ``P (m, 4, 4)``
        finite float64, exactly symmetric and positive definite. Nothing is checked (the
        result is what :meth:`set_estimates` stores for such input)."""
        pos = np.searchsorted(self._meta[:, _ID], ids)
        xn = self._x.copy()
        Pn = self._P.copy()
        xn[pos] = x
        Pn[pos] = P
        self._x, self._P = xn, Pn
        self._out = None

    def delete(self, ids) -> None:
        """Remove the tracks with these ids (ids not alive are ignored); ids are not reused."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        if len(ids) == 0 or len(self._meta) == 0:
            return
        pos, present = self._index_of(ids)
        if not present.any():
            return
        keep = np.ones(len(self._meta), bool)
        keep[pos[present]] = False
        self.deleted += int((~keep).sum())
        self._meta, self._x, self._P = self._meta[keep], self._x[keep], self._P[keep]
        self._x0 = self._x0[keep]
        if self._measured_src is not None:
            mids, ok, di, z, R = self._measured_src
            self._measured_src = (mids, ok & ~np.isin(mids, ids), di, z, R)
        self._out = None
