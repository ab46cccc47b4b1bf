"""Cross-robot track association: which neighbour track is which own track, kept over time.

Each agent gives every object it knows a *global id* (int64, unique within the agent, never
reused): its own confirmed tracks get one the first time they appear, and neighbour tracks
that match none of its own tracks get one too (they are the neighbour-only tracks of the
field-of-view extension). A persistent link ``(sender, neighbour track id) -> global id`` says
that the neighbour's track is the same object; a link is *paired* while an own track holds the
same global id, otherwise it is *neighbour-only*.

Each period, for one sender (:meth:`CrossAssociator.associate`), on estimates already brought
into the own frame (aligned, and their covariances include the alignment uncertainty):

1. links whose neighbour track is gone are dropped; paired links are re-checked with the
   chi-square gate ``d^2 = dp^T (P_own + P_nbr)^-1 dp`` on positions (2 dof,
   ``recheck_probability``); a link that fails ``mistrack_patience`` consecutive checks is a
   mistrack (the paper's mistrack removal): it is removed and counted, and both tracks are free
   to associate anew (not with each other in the same period);
2. own tracks without a link to this sender and neighbour tracks without an own partner are
   matched by Hungarian assignment (scipy) on ``d^2`` with the gate ``gate_probability``;
   a matched own track without a global id takes the neighbour link's global id (an object
   first seen by the neighbour keeps its identity), a matched neighbour-only link takes the own
   track's global id otherwise (``links_merged``);
3. neighbour tracks still unmatched get a neighbour-only link with a fresh global id; own tracks
   still without a global id get a fresh one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackers.association import assign, gate_threshold, mahalanobis_cost

__all__ = ["AssociationResult", "CrossAssociationConfig", "CrossAssociator", "track_distance2"]


@dataclass(frozen=True)
class CrossAssociationConfig:
    """Gates and patience of the cross-robot association.

    Attributes:
        gate_probability: chi-square(2) probability of the gate for new links (default 0.99).
        recheck_probability: chi-square(2) probability of the gate for existing links
            (default 0.9999: a link is kept unless clearly inconsistent).
        mistrack_patience: consecutive failed re-checks that remove a link (default 5).
    """

    gate_probability: float = 0.99
    recheck_probability: float = 0.9999
    mistrack_patience: int = 5

    def __post_init__(self) -> None:
        for name in ("gate_probability", "recheck_probability"):
            v = getattr(self, name)
            if not (isinstance(v, float) and 0.0 < v < 1.0):
                raise ValueError(f"CrossAssociationConfig.{name} must be in (0, 1), got {v!r}")
        if not isinstance(self.mistrack_patience, int) or self.mistrack_patience < 1:
            raise ValueError("CrossAssociationConfig.mistrack_patience must be an int >= 1, "
                             f"got {self.mistrack_patience!r}")


@dataclass(frozen=True)
class AssociationResult:
    """Outcome for one sender.

    Attributes:
        own_gids: ``(n,)`` global ids of the own tracks (in the order given).
        nbr_gids: ``(m,)`` global ids of the neighbour's tracks.
        nbr_to_own: ``(m,)`` index into the own tracks of each neighbour track's partner,
            -1 for neighbour-only tracks.
    """

    own_gids: np.ndarray
    nbr_gids: np.ndarray
    nbr_to_own: np.ndarray


def track_distance2(own_x: np.ndarray, own_P: np.ndarray, nbr_pos: np.ndarray,
                    nbr_cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances ``(n, m)`` between the positions of own tracks
    ``own_x (n, 4)``, ``own_P (n, 4, 4)`` and neighbour positions ``nbr_pos (m, 2)`` with
    covariances ``nbr_cov (m, 2, 2)``: ``dp^T (H P_own H^T + P_nbr)^-1 dp`` (the two estimates
    treated as independent), i.e. the local tracker's track-to-detection cost."""
    return mahalanobis_cost(own_x, own_P, nbr_pos, nbr_cov)


class CrossAssociator:
    """Global ids and persistent cross-robot links of one agent (see the module docstring)."""

    def __init__(self, config: CrossAssociationConfig = CrossAssociationConfig()):
        self.config = config
        self._gate = gate_threshold(config.gate_probability, 2)
        self._recheck = gate_threshold(config.recheck_probability, 2)
        self._own_gid: dict[int, int] = {}
        # sender -> neighbour track id -> [global id, consecutive failed re-checks]
        self._links: dict[str, dict[int, list[int]]] = {}
        self._next_gid = 0
        self.stats: dict[str, int] = {"links_created": 0, "links_merged": 0,
                                      "mistracks_removed": 0}

    def _new_gid(self) -> int:
        g = self._next_gid
        self._next_gid += 1
        return g

    def own_gids(self, own_ids: np.ndarray) -> np.ndarray:
        """Global ids of own tracks ``own_ids (n,)``, assigning fresh ones to new tracks and
        forgetting tracks that are gone (their neighbour links keep the global id)."""
        ids = np.asarray(own_ids, dtype=np.int64).reshape(-1).tolist()
        gid = self._own_gid
        if gid.keys() != set(ids):  # some track is new or gone
            live = set(ids)
            for i in [i for i in gid if i not in live]:
                del gid[i]
            for i in ids:
                if i not in gid:
                    gid[i] = self._new_gid()
        return np.array([gid[i] for i in ids], dtype=np.int64)

    def forget_sender(self, sender: str) -> None:
        """Drop every link to ``sender``."""
        self._links.pop(sender, None)

    def associate(self, sender: str, own_ids: np.ndarray, own_x: np.ndarray,
                  own_P: np.ndarray, nbr_ids: np.ndarray, nbr_pos: np.ndarray,
                  nbr_cov: np.ndarray) -> AssociationResult:
        """Update the links to ``sender`` and return global ids (see the module docstring).

        Args:
            sender: the neighbour's name.
            own_ids, own_x, own_P: ``(n,)``, ``(n, 4)``, ``(n, 4, 4)`` own confirmed tracks
                (own frame).
            nbr_ids, nbr_pos, nbr_cov: ``(m,)``, ``(m, 2)``, ``(m, 2, 2)`` the neighbour's
                tracks brought into the own frame.
        """
        own_ids = np.asarray(own_ids, dtype=np.int64).reshape(-1)
        nbr_ids = np.asarray(nbr_ids, dtype=np.int64).reshape(-1)
        n, m = len(own_ids), len(nbr_ids)
        # Small sets: Python lists and dicts are much cheaper than numpy calls here.
        own_l, nbr_l = own_ids.tolist(), nbr_ids.tolist()
        links = self._links.setdefault(sender, {})
        live_nbr = {b: k for k, b in enumerate(nbr_l)}
        for b in [b for b in links if b not in live_nbr]:
            del links[b]
        # Own tracks seen for the first time get their global id only after matching, so an
        # object the neighbour reported first keeps its global id.
        own_gid = [self._own_gid.get(i, -1) for i in own_l]
        d2 = track_distance2(own_x, own_P, nbr_pos, nbr_cov) if n and m else np.zeros((n, m))
        d2l = d2.tolist()

        nbr_to_own = [-1] * m
        forbidden: list[tuple[int, int]] = []
        gid_to_own = {g: k for k, g in enumerate(own_gid) if g >= 0}
        for b, link in list(links.items()):
            k = live_nbr[b]
            i = gid_to_own.get(link[0])
            if i is None:
                continue  # neighbour-only link
            if d2l[i][k] <= self._recheck:
                link[1] = 0
                nbr_to_own[k] = i
                continue
            link[1] += 1
            if link[1] >= self.config.mistrack_patience:
                del links[b]
                forbidden.append((i, k))
                self.stats["mistracks_removed"] += 1
            else:
                nbr_to_own[k] = i  # still trusted until patience runs out

        own_taken = set(nbr_to_own)
        rows = [i for i in range(n) if i not in own_taken]
        cols = [k for k in range(m) if nbr_to_own[k] < 0]
        if rows and cols:
            forbid = set(forbidden)
            cost = [[math.inf if (i, k) in forbid else d2l[i][k] for k in cols] for i in rows]
            gate = self._gate
            adm = [(ri, ci) for ri, row in enumerate(cost) for ci, c in enumerate(row)
                   if c <= gate]
            if len({ri for ri, _ in adm}) == len(adm) == len({ci for _, ci in adm}):
                # no admissible pair competes for a row or column: each is in every optimal
                # assignment, which is what assign() returns then too (rows ascending)
                matches = adm
            else:
                r_match, c_match = assign(np.array(cost), gate)
                matches = list(zip(r_match.tolist(), c_match.tolist()))
            for ri, ci in matches:
                i, k = rows[ri], cols[ci]
                b = nbr_l[k]
                nbr_to_own[k] = i
                link = links.get(b)
                if link is None:
                    g = own_gid[i] if own_gid[i] >= 0 else self._new_gid()
                    links[b] = [g, 0]
                    self.stats["links_created"] += 1
                elif own_gid[i] >= 0 and link[0] != own_gid[i]:
                    links[b] = [own_gid[i], 0]
                    self.stats["links_merged"] += 1
                else:
                    link[1] = 0
                if own_gid[i] < 0:
                    own_gid[i] = links[b][0]
                    self._own_gid[own_l[i]] = own_gid[i]

        for k in range(m):
            if nbr_to_own[k] < 0 and nbr_l[k] not in links:
                links[nbr_l[k]] = [self._new_gid(), 0]
                self.stats["links_created"] += 1
        for i in range(n):
            if own_gid[i] < 0:
                own_gid[i] = self._new_gid()
                self._own_gid[own_l[i]] = own_gid[i]
        return AssociationResult(np.array(own_gid, dtype=np.int64),
                                 np.array([links[b][0] for b in nbr_l], dtype=np.int64),
                                 np.array(nbr_to_own, dtype=np.int64))
