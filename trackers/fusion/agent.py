"""The distributed tracking agent: local tracker + messages + alignment + association + consensus.

One :class:`FusionAgent` per robot implements the ``TrackingAgent`` protocol of
``trackers.perception.agent``. Per control period (the rollout's order):

1. :meth:`FusionAgent.observe` -- lidar scan -> detections (``trackers.perception.detection``) ->
   :class:`~trackers.perception.tracker.LocalTracker` step; the result is x_i^+, P_i^+ (predicted to the
   scan time and updated with the robot's own detections). The outgoing message is built here,
   so it carries exactly x_i^+ and this period's measurement information u_i, U_i.
2. :meth:`FusionAgent.outbox` -- that message.
3. :meth:`FusionAgent.fuse` -- for the messages the network delivered: validate
   (``trackers.fusion.messages``; rejects are counted, never raised), keep the newest per sender
   (older copies of one delivery are ``messages_superseded``, a stamp not newer than one already
   fused from that sender is rejected as ``out_of_order``, a sender outside the team or beyond
   ``limits.max_senders`` as ``unknown_sender``: ``trackers.fusion.senders``), feed the aligner
   with pairs of raw detections of the same instant, bring the neighbour's tracks and
   measurements into the own frame with the current alignment (covariances include its
   uncertainty), optionally predict them from their stamp to now (``time_compensation``), associate them with the own tracks
   (``trackers.fusion.cross_association``), apply the consensus rule and write the result back into the
   local tracker.

What is fed to the DKCF equations, and why. ``LocalTracker.step`` has already applied the
robot's own detection, so the tracker's state *is* x_i^+ (posterior). By the information form
of the Kalman update, ``P_post^-1 = P_prior^-1 + U_i + sum_j U_j`` can be reached either from
(prior, all u including u_i) or from (posterior, neighbours' u only). The agent uses the second:
x_plus, P_plus = the tracker's posterior, and y_i = sum_{j in N_i} u_j, Y_i = sum_{j in N_i} U_j
(neighbours only). Feeding the paper's y_i including u_i on top of the posterior would count the
own detection twice; the prior is not exposed by the tracker, and the two are algebraically
equal. The consensus functions themselves take exactly the paper's inputs.

Where the paper's ``P_i = A M_i A^T + Q`` happens. The fused state and M_i are written back with
``LocalTracker.set_estimates``; the tracker's next step predicts with its F (= A) and Q, which
is exactly that equation. (For CI the written-back covariance is the intersected one.)

Per-period cost. Message validation (:func:`trackers.fusion.messages.validate_for_fusion`),
the consensus rules (:func:`trackers.fusion.consensus.fuse_paired`), the outgoing message's
information and the global view's stacking are compiled kernels, one call each per message
or period; the Python here only routes arrays between them and the aligner, transform and
association.

Global tracks (:meth:`FusionAgent.global_tracks`): the own confirmed tracks after fusion plus
the neighbours' tracks that match no own track, brought into the own frame (the field-of-view
extension), all with global ids from the :class:`~trackers.fusion.cross_association.CrossAssociator`.
Neighbour-only tracks come from the newest accepted message of each sender while it is younger
than ``limits.max_age`` (predicted to now when ``time_compensation`` is on).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from trackers.fusion import consensus
from trackers.fusion import weights as weight_rules
from trackers.fusion.alignment import AlignerConfig, Alignment, FrameAligner
from trackers.fusion.ci_kernels import paired_estimates
from trackers.fusion.config import ConsensusConfig, WeightConfig
from trackers.fusion.consensus import STANDARD
from trackers.fusion.cross_association import CrossAssociator
from trackers.fusion.global_view import extend_tracks
from trackers.fusion.messages import (
    REJECTION_REASONS,
    Message,
    MessageRejected,
    Validated,
    floor_sigma,
    make_message_trusted,
    sigma_from_variance,
    validate_for_fusion,
)
from trackers.fusion.se2 import transform_states_and_measurements_trusted
from trackers.fusion.senders import SenderTable
from trackers.perception.agent import LocalAgent
from trackers.perception.detection import DetectorConfig
from trackers.perception.kalman import predict, process_noise, transition
from trackers.perception.observation import check_time
from trackers.perception.tracker import TrackerConfig
from trackers.tracks import TrackSet

__all__ = ["FusionAgent"]

_POS = np.array([0, 2])


class _Neighbour(NamedTuple):
    """One sender's contribution this period, in the own frame."""

    sender: str
    stamp: float
    t_x: float  # time x refers to: the receiver's time with time compensation, else stamp
    sigma: float
    x: np.ndarray  # (m, 4)
    P: np.ndarray  # (m, 4, 4)
    gids: np.ndarray  # (m,)
    to_own: np.ndarray  # (m,) own index or -1
    info_rows: np.ndarray  # (k,) rows of x that carry information
    z: np.ndarray  # (k, 2) their measurements in the own frame (information H^T R^-1 z)
    R: np.ndarray  # (k, 2, 2) and covariances (information H^T R^-1 H)
    only: list[int]  # rows of x without an own partner (to_own < 0)


_IDENTITY = Alignment(np.zeros(3), np.zeros((3, 3)), 0.0)

# the consensus kernel's empty measurement arguments (read only)
_NO_ROWS, _NO_Z, _NO_R = np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2))
for _a in (_NO_ROWS, _NO_Z, _NO_R):
    _a.flags.writeable = False

_WEIGHT_CODES = {"inverse_sigma": weight_rules.INVERSE_SIGMA,
                 "inverse_trace": weight_rules.INVERSE_TRACE,
                 "exponential": weight_rules.EXPONENTIAL}


class FusionAgent:
    """A robot's tracking agent with distributed fusion (``TrackingAgent`` protocol).

    Detection and local tracking are a :class:`~trackers.perception.agent.LocalAgent` (its tracker is
    :attr:`tracker`); this class adds messages, alignment, association and consensus.

    Args:
        name: the robot's agent name (e.g. ``"robot_0"``); its own messages are ignored.
        beam_angles: ``(n_beams,)`` lidar beam angles in the laser frame (rad).
        range_max: lidar range (m); readings at or beyond it are no return.
        detector, tracker: the local pipeline's parts (None: defaults).
        aligner: frame alignment (None: the map frames are trusted to coincide, the paper's TF
            tree: identity transform without uncertainty).
        consensus: fusion rule and message handling (None: the default standard DKCF).
        weights: weight rule of the adaptive DKCF (None: the paper's inverse sigma).
        team: the agent names of the team, this agent's own included: a message from anyone
            else is rejected as ``unknown_sender``. None (the default): any sender, at most
            ``consensus.limits.max_senders`` at a time (:mod:`trackers.fusion.senders`).

    Raises:
        ValueError: naming the agent, for a bad part or team.
    """

    def __init__(self, name: str, *, beam_angles: np.ndarray, range_max: float,
                 detector: DetectorConfig | None = None, tracker: TrackerConfig | None = None,
                 aligner: AlignerConfig | None = None, consensus: ConsensusConfig | None = None,
                 weights: WeightConfig | None = None, team: Sequence[str] | None = None):
        consensus = ConsensusConfig() if consensus is None else consensus
        weights = WeightConfig() if weights is None else weights
        for what, v, cls in (("aligner", aligner, AlignerConfig),
                             ("consensus", consensus, ConsensusConfig),
                             ("weights", weights, WeightConfig)):
            if v is not None and type(v) is not cls:
                raise ValueError(f"agent {name!r}: {what} must be a {cls.__name__}, got {v!r}")
        self._local = LocalAgent(name, beam_angles=beam_angles, range_max=range_max,
                                 detector=DetectorConfig() if detector is None else detector,
                                 tracker=TrackerConfig() if tracker is None else tracker)
        self.name = name
        self.tracker = self._local.tracker
        self.aligner = aligner
        self.consensus = consensus
        self.weights = weights
        self._assoc = CrossAssociator(consensus.association)
        self._aligners: dict[str, FrameAligner] = {}
        self._senders = SenderTable(name, team, consensus.limits.max_senders,
                                    consensus.limits.max_age, self._forget)
        self._latest: dict[str, _Neighbour] = {}
        self._history: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._outgoing: Message | None = None
        self._fused_t = -math.inf  # the time of the last fuse()
        self._sigma = math.nan
        self._det = (np.zeros((0, 2)), np.zeros((0, 2, 2)))
        self._global = TrackSet.empty()
        self._gauges: dict[str, float] = {"neighbour_weight_mean": 0.0}
        self._counters: dict[str, int] = {
            "messages_received": 0, "messages_accepted": 0, "messages_superseded": 0,
            "messages_unaligned": 0, "tracks_fused": 0, "fusion_rejected": 0,
            "extension_tracks_rejected": 0,
            **{f"messages_rejected_{r}": 0 for r in (*REJECTION_REASONS, "out_of_order")},
        }
        self._rejected = 0  # sum of the messages_rejected_<reason> counters
        # the configuration as the per-period code reads it (the configs are frozen)
        self._max_age = consensus.limits.max_age
        self._time_compensation = consensus.time_compensation
        self._weight_code = (STANDARD if consensus.rule == "dkcf" else
                             _WEIGHT_CODES[weights.rule])
        self._tau = float(weights.tau)
        self._fusing = consensus.rule != "none"
        self._ci = consensus.rule == "ci"
        self._use_information = consensus.use_information
        self._weight_information = consensus.weight_information
        self._limits = consensus.limits
        self._w_min = consensus.extension_min_weight
        # reused per-period kernel arguments of the one-neighbour consensus (the kernel only
        # reads offsets and sigma; the tracker copies the results out of the buffers)
        self._offsets1 = np.zeros(4, np.int64)
        self._sigma1 = np.zeros(2)
        self._fused = (np.empty(0, np.int64), np.empty((0, 4)), np.empty((0, 4, 4)))

    # ------------------------------------------------------------------ protocol
    def observe(self, obs: Mapping[str, np.ndarray], t: float) -> TrackSet:
        """Detect objects in this period's scan and step the local tracker.

        Args:
            obs: the env observation: ``scan (n_beams,)`` ranges (m), ``pose (3,)`` believed
                [x, y, yaw] in the map frame, ``pose_cov (3, 3)``.
            t: time of the scan (s), not earlier than the previous one.

        Returns:
            The confirmed local tracks x_i^+ (map frame, local ids).

        Raises:
            ValueError: naming this agent and the field, for a malformed observation or a
                decreasing ``t`` (nothing is changed then).
        """
        local = self._local
        tracks = local.observe(obs, t)  # validates obs and t
        # the detections are read-only (the tracker holds them), so they are kept as they are;
        # the position sigma is messages.position_sigma of obs["pose_cov"] (from its parsed
        # diagonal)
        det = local.last_detection_result()
        self._after_step(local.tracker.t, sigma_from_variance(local.position_variance), det.z,
                         det.R, tracks)
        return tracks

    def observe_detections(self, t: float, z: np.ndarray, R: np.ndarray,
                           sigma: float) -> TrackSet:
        """:meth:`observe` from detections instead of a scan (synthetic data, replays): step the
        tracker with ``z (k, 2)``, ``R (k, 2, 2)`` (map frame) at ``t`` (s); ``sigma`` (m, > 0)
        is the robot's position std for its message. The lidar counters of :attr:`stats`
        (scans, beams, ...) count :meth:`observe` only. ValueError as :meth:`observe`."""
        t = check_time(t, self.tracker.t, self.name)
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"agent {self.name!r}: sigma must be finite and > 0, got {sigma!r}")
        try:
            tracks = self.tracker.step(t, z, R)
        except ValueError as e:
            raise ValueError(f"agent {self.name!r}: {e}") from None
        self._after_step(t, float(sigma), np.array(z, np.float64).reshape(-1, 2),
                         np.array(R, np.float64).reshape(-1, 2, 2), tracks)
        return tracks

    def _after_step(self, t: float, sigma: float, z: np.ndarray, R: np.ndarray,
                    tracks: TrackSet) -> None:
        """Keep this period's detections ``z``, ``R`` (private or read-only arrays, stored as
        they are) and build the outgoing message of the step's confirmed ``tracks``; the
        position std ``sigma`` (m) is floored at ``messages.MIN_POSITION_SIGMA``, for the
        message and the own weight alike."""
        self._sigma = sigma = floor_sigma(sigma)
        self._det = (z, R)
        ids, zm, Rm = self.tracker.measured()
        oldest = t - (self._max_age + 1e-6)
        history = self._history  # ascending in time (t never decreases)
        while history and history[0][0] < oldest:
            del history[0]
        history.append((t, ids, zm, Rm))
        # trusted: the tracker's confirmed tracks and its fresh float64 measurements
        self._outgoing = make_message_trusted(self.name, t, sigma, tracks, ids, zm, Rm)
        # Global ids are assigned in fuse(), after association: a new own track may take the
        # global id of a neighbour-only track of the same object.

    def outbox(self, t: float) -> Message | None:
        """The message of the last observation (x_i^+, u_i, U_i stamped with its time), or None
        before the first observation."""
        return self._outgoing

    def local_tracks(self) -> TrackSet:
        """The robot's own confirmed tracks (after fusion once :meth:`fuse` ran), local ids."""
        return self.tracker.confirmed()

    def global_tracks(self) -> TrackSet:
        """Own fused tracks (first, in local-track order) plus neighbour-only tracks in the own
        frame, with global ids, as of the last :meth:`fuse`."""
        return self._global

    def last_detections(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z (k, 2), R (k, 2, 2))`` of the last observation, map frame."""
        return self._det[0].copy(), self._det[1].copy()

    @property
    def stats(self) -> dict[str, int | float]:
        """Counters: messages (received, accepted, ``messages_rejected_<reason>``, superseded,
        unaligned), tracks fused, fusion results refused as non-finite or not positive
        definite (``fusion_rejected``), alignment outcomes summed over neighbours, association
        (links, merges, mistracks removed), the local tracker's counters, the current
        numbers of global and neighbour-only tracks, and ``neighbour_weight_mean``: the mean
        neighbour weight of the last adaptive fusion (0 before any)."""
        out: dict[str, int | float] = dict(self._local.stats)
        for k in ("messages_received", "messages_ignored"):
            out.pop(k, None)
        out.update(self._counters)
        out.update(self._gauges)
        align = {f"alignment_{s}": 0 for s in ("accepted", "reset", "few_objects", "few_pairs",
                                                "collinear", "inconsistent")}
        for a in self._aligners.values():
            for k, v in a.stats.items():
                align[k] = align.get(k, 0) + v
        out.update(align)
        out.update(self._assoc.stats)
        out["global_tracks"] = len(self._global)
        out["neighbour_only_tracks"] = int(sum((n.to_own < 0).sum() for n in self._latest.values()))
        return out

    @property
    def messages_rejected(self) -> int:
        """Messages rejected so far, all reasons (the sum of the ``messages_rejected_<reason>``
        counters of :attr:`stats`, without assembling the whole dict)."""
        return self._rejected

    def alignment(self, sender: str, t: float) -> Alignment | None:
        """The current transform ``sender`` frame -> own frame at ``t`` (s), None if none."""
        if self.aligner is None:
            return _IDENTITY
        a = self._aligners.get(sender)
        return None if a is None else a.current(t)

    # ------------------------------------------------------------------ fusion
    def fuse(self, messages: Sequence[Message], t: float) -> TrackSet:
        """Fuse the delivered ``messages`` at time ``t`` (s) and return the global tracks.

        Invalid messages are rejected and counted in :attr:`stats` (and per sender:
        :meth:`sender_stats`); they never raise or change the agent's state. Call after
        :meth:`observe` of the same period.

        Raises:
            ValueError: naming the agent, before the first :meth:`observe`, or for a ``t``
                that is not a finite number or is before the last :meth:`observe` or
                :meth:`fuse` (nothing is changed then).
        """
        if self.tracker.t is None:
            raise ValueError(f"agent {self.name!r}: fuse() before the first observe()")
        t = check_time(t, max(self.tracker.t, self._fused_t), self.name)
        self._fused_t = t
        own = self.tracker.confirmed()
        nbrs = []
        if type(messages) is not list or messages:  # nothing to do for an empty delivery
            newest = self._accept(messages, t)
            for sender in sorted(newest) if len(newest) > 1 else newest:
                nb = self._prepare(newest[sender], own, t)
                if nb is not None:
                    nbrs.append(nb)
                    self._latest[sender] = nb
        gids = self._assoc.own_gids(own.ids)
        if nbrs and len(own) and self._fusing:
            self._consensus(own, nbrs)
        # consensus changes states, never ids: gids still belong to the confirmed tracks
        self._global = self._assemble(t, gids)
        return self._global

    def _accept(self, messages: Sequence[Message], t: float) -> dict[str, Validated]:
        """The newest valid message of each sender (validated, with its measurements)."""
        newest: dict[str, Validated] = {}
        counters = self._counters
        if type(messages) is not list:
            try:
                messages = list(messages)
            except TypeError:
                messages = [messages]
        limits, senders = self._limits, self._senders
        for payload in messages:
            counters["messages_received"] += 1
            try:
                v = validate_for_fusion(payload, receiver=self.name, now=t, limits=limits)
            except MessageRejected as e:
                counters[f"messages_rejected_{e.reason}"] += 1
                self._rejected += 1
                senders.count_rejected(payload, t)
                continue
            m = v.message
            sender, stamp = m.sender, m.stamp
            rec = senders.admit(sender, t, True)
            if rec is None:  # outside the team, or no room (MessageLimits.max_senders)
                counters["messages_rejected_unknown_sender"] += 1
                self._rejected += 1
                continue
            last = rec.last_stamp
            if last is not None and stamp <= last:
                counters["messages_rejected_out_of_order"] += 1
                self._rejected += 1
                rec.rejected += 1
                continue
            prev = newest.get(sender)
            if prev is not None:
                counters["messages_superseded"] += 1
                if stamp <= prev.message.stamp:
                    continue
            newest[sender] = v
        for sender, v in newest.items():
            rec = senders.record(sender)
            rec.accepted += 1
            # A stamp after t (inside limits.future_tolerance) is fused but is no ordering
            # reference: a forged one must not turn the sender's genuine messages "out of
            # order" (see trackers.fusion.senders).
            if v.message.stamp <= t:
                rec.last_stamp = v.message.stamp
        counters["messages_accepted"] += len(newest)
        return newest

    def _forget(self, sender: str) -> None:
        """Drop every state kept for ``sender`` (its place in the sender table is given to
        another)."""
        self._aligners.pop(sender, None)
        self._latest.pop(sender, None)
        self._assoc.forget_sender(sender)

    def sender_stats(self) -> dict[str, dict[str, int]]:
        """``{sender: {"accepted": n, "rejected": n}}`` per known sender (the team's other
        members, or the senders admitted so far; sorted by name): messages fused (the newest
        of a delivery) and messages rejected for any reason. Messages naming no sender, this
        agent or an unknown sender are counted in :attr:`stats` only."""
        return self._senders.counts()

    def rejected_senders(self) -> list[str]:
        """The known senders none of whose messages was accepted although some arrived (e.g.
        a robot that sends ``sigma = 0`` or NaN): its tracks never reach this agent, so fusion
        with it silently is local tracking. Sorted; for a run summary."""
        return self._senders.rejected()

    def _prepare(self, v: Validated, own: TrackSet, t: float) -> _Neighbour | None:
        """Align, time-compensate and associate one validated message."""
        m = v.message
        sender, stamp = m.sender, m.stamp
        if self.aligner is not None:
            aligner = self._aligners.get(sender)
            if aligner is None:
                aligner = self._aligners[sender] = FrameAligner(self.aligner)
            # the own measurements of the message's instant (the newest within tolerance)
            tol = 1e-6 * max(1.0, abs(stamp))
            for ts, ids, z, R in reversed(self._history):
                if abs(ts - stamp) <= tol:
                    # trusted: the tracker's own measurements and the validated message's
                    aligner.add_pairs_trusted(stamp, ids, z, R, m.info_ids, v.z, v.R)
                    break
            al = aligner.update_current(t)
            if al is None:
                self._counters["messages_unaligned"] += 1
                return None
            params, cov = al
        else:
            params, cov = _IDENTITY.params, None
        x, P, nz, nR, rows = m.x, m.P, v.z, v.R, v.info_rows
        dt = t - stamp
        if self._time_compensation and dt > 0:
            F = transition(dt)
            Q = process_noise(dt, self.tracker.config.accel_var)
            # The measurement moves with the track's velocity; its covariance grows by the
            # process noise and the velocity uncertainty over dt (correlation neglected).
            vel = x[rows][:, [1, 3]]
            Pvv = P[rows][:, [1, 3]][:, :, [1, 3]]
            nz = nz + dt * vel
            nR = nR + Q[np.ix_(_POS, _POS)] + dt * dt * Pvv
            x, P = predict(x, P, F, Q)
        # new C-contiguous arrays (kernel outputs), as the consensus kernel takes them
        xo, Po, zo, Ro = transform_states_and_measurements_trusted(params, cov, x, P, nz, nR)
        res = self._assoc.associate(sender, own.ids, own.x, own.P, m.ids, xo[:, ::2],
                                    Po[:, ::2, ::2])
        to_own = res.nbr_to_own
        # tuple.__new__: the NamedTuple's fields in order, without its keyword-handling __new__
        return tuple.__new__(_Neighbour, (
            sender, stamp, t if self._time_compensation else stamp, m.sigma, xo, Po,
            res.nbr_gids, to_own, rows, zo, Ro,
            [q for q, o in enumerate(to_own.tolist()) if o < 0]))

    def _consensus(self, own: TrackSet, nbrs: list[_Neighbour]) -> None:
        """Apply the consensus rule to the own tracks paired with some neighbour and write the
        usable results back into the tracker (DKCF rules: one compiled call,
        :func:`trackers.fusion.consensus.fuse_paired`)."""
        if self._ci:
            self._consensus_ci(own, nbrs)
            return
        if len(nbrs) == 1:
            nb = nbrs[0]
            xn, Pn, to_own = nb.x, nb.P, nb.to_own
            offsets = self._offsets1
            offsets[1] = len(to_own)
            if self._use_information:
                info_rows, z, R = nb.info_rows, nb.z, nb.R
                offsets[3] = len(info_rows)
            else:
                info_rows, z, R = _NO_ROWS, _NO_Z, _NO_R
                offsets[3] = 0
            sigma = self._sigma1
            sigma[0], sigma[1] = self._sigma, nb.sigma
        else:
            xn = np.concatenate([nb.x for nb in nbrs])
            Pn = np.concatenate([nb.P for nb in nbrs])
            to_own = np.concatenate([nb.to_own for nb in nbrs])
            used = nbrs if self._use_information else []
            info_rows = np.concatenate([np.zeros(0, np.int64)] + [nb.info_rows for nb in used])
            z = np.concatenate([np.zeros((0, 2))] + [nb.z for nb in used])
            R = np.concatenate([np.zeros((0, 2, 2))] + [nb.R for nb in used])
            offsets = np.concatenate([np.cumsum([0] + [len(nb.to_own) for nb in nbrs]),
                                      np.cumsum([0] + [len(nb.info_rows) for nb in used]
                                                + [0] * (len(nbrs) - len(used)))])
            sigma = np.array([self._sigma] + [nb.sigma for nb in nbrs])
        n = len(own)
        ids, x, M = self._fused
        if len(ids) < n:  # grown to the most tracks seen (the kernel fills the first q rows)
            ids, x, M = self._fused = (np.empty(2 * n, np.int64), np.empty((2 * n, 4)),
                                       np.empty((2 * n, 4, 4)))
        r, q, mean, status = consensus.fuse_paired(
            own.ids, own.x, own.P, xn, Pn, to_own, offsets, sigma, info_rows, z, R,
            self._weight_code, self._tau, self._weight_information, ids, x, M)
        if status:
            self._raise_weight_error(own, nbrs, sigma)
        if not r:
            return
        if self._weight_code != STANDARD:
            self._gauges["neighbour_weight_mean"] = mean
        counters = self._counters
        counters["fusion_rejected"] += r - q
        counters["tracks_fused"] += q
        if q:  # (the tracker copies them into its state)
            self.tracker.set_estimates_trusted(ids[:q], x[:q], M[:q])

    def _paired(self, own: TrackSet, nbrs: list[_Neighbour]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``rows (r,)``: the own tracks paired with some neighbour (ascending), and per row
        and neighbour the neighbour's estimate ``xn (r, J, 4)``, ``Pn (r, J, 4, 4)`` and
        ``mask (r, J)`` (the identity and False where it has none)."""
        if len(nbrs) == 1:
            nb = nbrs[0]
            xn, Pn, to_own = nb.x, nb.P, nb.to_own
            offsets = np.array([0, len(to_own)])
        else:
            xn = np.concatenate([nb.x for nb in nbrs])
            Pn = np.concatenate([nb.P for nb in nbrs])
            to_own = np.concatenate([nb.to_own for nb in nbrs])
            offsets = np.cumsum([0] + [len(nb.to_own) for nb in nbrs])
        return paired_estimates(len(own), xn, Pn, to_own, offsets)

    def _consensus_ci(self, own: TrackSet, nbrs: list[_Neighbour]) -> None:
        """The covariance-intersection baseline (``rule="ci"``): neighbour estimates only."""
        rows, xn, Pn, mask = self._paired(own, nbrs)
        r = len(rows)
        if not r:
            return
        out = consensus.covariance_intersection(own.x[rows], own.P[rows], xn, Pn, mask)
        ok = consensus.usable_rows(np.ascontiguousarray(out.x), np.ascontiguousarray(out.M))
        n_ok = int(np.count_nonzero(ok))
        self._counters["fusion_rejected"] += r - n_ok
        if n_ok:
            self.tracker.set_estimates_trusted(own.ids[rows[ok]], out.x[ok], out.M[ok])
        self._counters["tracks_fused"] += n_ok

    def _raise_weight_error(self, own: TrackSet, nbrs: list[_Neighbour],
                            sigma: np.ndarray) -> None:
        """Raise the ValueError of the weight rule whose scores the consensus kernel refused
        (the public rule's own check and message)."""
        rows, _, Pn, mask = self._paired(own, nbrs)
        full = np.ones((len(rows), len(nbrs) + 1), dtype=bool)
        full[:, 1:] = mask
        rule = self.weights.rule
        if rule == "inverse_sigma":
            weight_rules.inverse_sigma_weights(np.broadcast_to(sigma, full.shape), full)
        else:
            allP = np.concatenate([own.P[rows][:, None], Pn], axis=1)
            if rule == "inverse_trace":
                weight_rules.inverse_trace_weights(allP, full)
            else:
                weight_rules.exponential_weights(allP, full, tau=self.weights.tau)
        raise AssertionError("the consensus kernel refused weights the rule accepts")

    def _assemble(self, t: float, gids: np.ndarray) -> TrackSet:
        """Own confirmed tracks (global ids ``gids``) + neighbour-only tracks of recent
        messages."""
        own = self.tracker.confirmed()
        latest = self._latest
        extra = []  # (neighbour, its rows that extend the own view)
        if latest:
            max_age = self._max_age
            for nb in latest.values():
                if t - nb.stamp > max_age:  # some message is stale: drop every stale one
                    for sender in [s for s, o in latest.items() if t - o.stamp > max_age]:
                        del latest[sender]
                    break
            w_min = self._w_min
            if len(latest) == 1 and not self._time_compensation:
                # one neighbour (two robots): selection and stacking in one compiled call
                nb = next(iter(latest.values()))
                if nb.only:
                    take = w_min <= 0 or (1.0 / nb.sigma) / (
                        1.0 / max(self._sigma, 1e-12) + 1.0 / nb.sigma) >= w_min
                    ids, x, P, k = extend_tracks(gids, own.x, own.P, nb.gids, nb.to_own,
                                                  nb.x, nb.P, take)
                    if not take:
                        self._counters["extension_tracks_rejected"] += k
                    return TrackSet.trusted(ids, x, P)
            taken = None
            for sender in sorted(latest) if len(latest) > 1 else latest:
                nb = latest[sender]
                if not nb.only:
                    continue
                if taken is None:
                    taken = set(gids.tolist())
                gl = nb.gids.tolist()
                k = [q for q in nb.only if gl[q] not in taken]
                if not k:
                    continue
                if w_min > 0:
                    inv_total = 1.0 / max(self._sigma, 1e-12) + sum(
                        1.0 / other.sigma for other in latest.values())
                    if (1.0 / nb.sigma) / inv_total < w_min:
                        self._counters["extension_tracks_rejected"] += len(k)
                        continue
                extra.append((nb, k))
                taken.update(gl[q] for q in k)
        if not extra:
            return TrackSet.trusted(gids, own.x.copy(), own.P.copy())
        parts = []
        for nb, k in extra:
            x, P = nb.x[k], nb.P[k]
            if self.consensus.time_compensation and t > nb.t_x:
                dt = t - nb.t_x
                x, P = predict(x, P, transition(dt),
                               process_noise(dt, self.tracker.config.accel_var))
            parts.append((nb.gids[k], x, P))
        return TrackSet.trusted(np.concatenate([gids, *(e[0] for e in parts)]),
                                np.concatenate([own.x, *(e[1] for e in parts)]),
                                np.concatenate([own.P, *(e[2] for e in parts)]))
