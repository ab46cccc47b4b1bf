"""Who a fusion agent listens to: the per-sender bookkeeping of a receiver.

What this module is for: a :class:`~trackers.fusion.agent.FusionAgent` keeps state per
neighbour (an alignment window, association links, the newest estimate, the stamp of the
last fused message). :class:`SenderTable` decides which senders may have such state, so that
no stream of messages can make it grow without bound, and counts per sender how many of its
messages were accepted and rejected (:meth:`SenderTable.counts`, :meth:`SenderTable.rejected`:
e.g. a robot whose every message fails validation, which would otherwise silently turn
fusion into local tracking).

Admission. With a ``team`` (the agent names of the team) exactly the other team members are
known; a valid message from anyone else is rejected as ``unknown_sender``. Without a team the
first senders are admitted as they come, at most ``max_senders`` at a time; a sender beyond
that is admitted only by dropping a known one that has sent no valid message for longer than
``max_age`` (its state is forgotten: the agent's ``forget`` callback), else its message is
rejected as ``unknown_sender``. A flood of forged names therefore costs at most
``max_senders`` entries, junk (messages that fail validation) never takes a genuine sender's
place, and a genuine sender is kept as long as it keeps talking.

Ordering. The stamp a later message must exceed (``out_of_order`` otherwise) is that of the
last accepted message *not stamped after the receiver's time*. Validation accepts stamps up
to ``MessageLimits.future_tolerance`` in the future (clock round-off); if such a stamp became
the reference, a forged message stamped just inside the tolerance would make the genuine
sender's next messages "out of order" for as long as the tolerance (with a generous
tolerance, indefinitely). A future-stamped message is fused but never becomes the reference,
so a genuine sender is never locked out by a forged future stamp.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from trackers.fusion.messages import Message

__all__ = ["Sender", "SenderTable"]


class Sender:
    """One known sender: ``accepted`` and ``rejected`` message counts, ``last_valid`` (the
    receiver's time of its last valid message, -inf before any) and ``last_stamp`` (the
    ordering reference, None before any)."""

    __slots__ = ("accepted", "last_stamp", "last_valid", "rejected")

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected = 0
        self.last_valid = -math.inf
        self.last_stamp: float | None = None


class SenderTable:
    """The senders a receiver keeps state for (see the module docstring).

    Args:
        receiver: the receiving agent's name.
        team: the agent names of the team, the receiver's own included, or None (any sender,
            at most ``max_senders`` at a time).
        max_senders: the bound without a team.
        max_age: how long (s) a sender without valid messages keeps its place when the table
            is full.
        forget: called with the name of a sender whose state is dropped.

    Raises:
        ValueError: for a team that is not a sequence of distinct non-empty str including
            ``receiver``.
    """

    def __init__(self, receiver: str, team: Sequence[str] | None, max_senders: int,
                 max_age: float, forget: Callable[[str], None]) -> None:
        self._receiver = receiver
        self._max = max_senders
        self._max_age = max_age
        self._forget = forget
        self._table: dict[str, Sender] = {}
        self._team = team is not None
        if team is None:
            return
        if isinstance(team, (str, bytes)) or not isinstance(team, Sequence):
            raise ValueError(f"agent {receiver!r}: team must be a sequence of agent names, "
                             f"got {team!r}")
        names = list(team)
        if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"agent {receiver!r}: team must hold distinct non-empty str, "
                             f"got {names!r}")
        if receiver not in names:
            raise ValueError(f"agent {receiver!r}: team {names!r} must include the agent itself")
        self._table = {n: Sender() for n in names if n != receiver}

    def admit(self, sender: str, t: float, valid: bool) -> Sender | None:
        """The record of ``sender`` (a str other than the receiver), made if there is room, at
        the receiver's time ``t`` (s) for a ``valid`` message (its ``last_valid`` becomes
        ``t``) or one that failed validation; None: an unknown sender (outside the team, or
        no room)."""
        rec = self._table.get(sender)
        if rec is None and not self._team:
            rec = self._make_room(sender, t)
        if rec is not None and valid:
            rec.last_valid = t
        return rec

    def _make_room(self, sender: str, t: float) -> Sender | None:
        """A new record for ``sender`` if the table has room or a sender silent for longer than
        ``max_age`` can be dropped, else None."""
        table = self._table
        if len(table) >= self._max:
            if not table:
                return None
            oldest = min(table, key=lambda s: table[s].last_valid)
            if not t - table[oldest].last_valid > self._max_age:
                return None
            del table[oldest]
            self._forget(oldest)
        rec = table[sender] = Sender()
        return rec

    def count_rejected(self, payload: object, t: float) -> None:
        """Count a payload that failed validation against its sender, if it names a sender
        (a str other than the receiver) that is or can be admitted."""
        if not isinstance(payload, Message):
            return
        sender = payload.sender
        if type(sender) is str and sender and sender != self._receiver:
            rec = self.admit(sender, t, False)
            if rec is not None:
                rec.rejected += 1

    def record(self, sender: str) -> Sender:
        """The record of a known ``sender`` (KeyError otherwise)."""
        return self._table[sender]

    def counts(self) -> dict[str, dict[str, int]]:
        """``{sender: {"accepted": n, "rejected": n}}`` of every known sender (new dicts)."""
        return {s: {"accepted": r.accepted, "rejected": r.rejected}
                for s, r in sorted(self._table.items())}

    def rejected(self) -> list[str]:
        """The known senders none of whose messages was accepted although some were received
        (sorted)."""
        return sorted(s for s, r in self._table.items() if r.rejected and not r.accepted)

    def __len__(self) -> int:
        return len(self._table)
