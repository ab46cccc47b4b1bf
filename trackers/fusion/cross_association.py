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

The state is kept in small int64 arrays (own track id -> global id; per sender the links'
neighbour ids, global ids and failure counts, in creation order) and each call is one compiled
kernel (:func:`_associate`, :func:`_own_gids`): for a handful of tracks per period, Python
dicts and numpy calls cost far more than the arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trackers.numerics.jit import jit
from trackers.numerics.reductions import first_index
from trackers.perception.association import (
    assign_core,
    cost_into,
    gate_threshold,
    mahalanobis_cost,
)

__all__ = ["AssociationResult", "CrossAssociationConfig", "CrossAssociator", "track_distance2"]

#: :func:`~trackers.perception.association.assign_core`'s ``preferred`` argument when
#: ``use_preferred`` is False (never read; empty)
_NO_PREF = np.zeros(0, np.bool_)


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




@jit
def _lookup(keys, values, key):
    """``values[j]`` for the last ``j`` with ``keys[j] == key``, or -1."""
    for j in range(len(keys) - 1, -1, -1):
        if keys[j] == key:
            return values[j]
    return -1


@jit
def _own_gids(ids, table, counts):
    """:meth:`CrossAssociator.own_gids` on the own table ``table (2, T)`` (own track ids, their
    global ids): returns the global ids of ``ids`` and the new table (entries of gone tracks
    dropped, new tracks appended with fresh global ids in ``ids`` order), None when ``table``
    stands as it is (a returned array costs about as much as the call, None nearly nothing);
    ``counts[_NEXT_GID]``, the next free global id, is advanced in place."""
    next_gid = counts[_NEXT_GID]
    og_ids, og_g = table[0], table[1]
    n, t = len(ids), len(og_ids)
    out = np.empty(n, np.int64)
    keep = np.zeros(t, np.bool_)
    new_ids, new_g = np.empty(n, np.int64), np.empty(n, np.int64)
    n_new = 0
    for i in range(n):
        g = -1
        j = first_index(og_ids, t, ids[i])
        if j >= 0:
            g = og_g[j]
            keep[j] = True
        if g < 0:
            j = first_index(new_ids, n_new, ids[i])
            if j >= 0:
                g = new_g[j]
        if g < 0:
            g = next_gid
            next_gid += 1
            new_ids[n_new], new_g[n_new] = ids[i], g
            n_new += 1
        out[i] = g
    n_keep = 0
    for j in range(t):
        n_keep += keep[j]
    if n_keep == t and n_new == 0:
        return out, None
    counts[_NEXT_GID] = next_gid
    new = np.empty((2, n_keep + n_new), np.int64)
    q = 0
    for j in range(t):
        if keep[j]:
            new[0, q], new[1, q] = og_ids[j], og_g[j]
            q += 1
    for j in range(n_new):
        new[0, q], new[1, q] = new_ids[j], new_g[j]
        q += 1
    return out, new


@jit
def _associate(own_ids, own_x, own_P, nbr_ids, nbr_pos, nbr_cov, table, links, counts, gate,
               recheck, patience):
    """One :meth:`CrossAssociator.associate` on the own table ``table (2, T)`` (own track ids,
    global ids) and the sender's links ``links (3, L)`` (neighbour track ids, global ids,
    consecutive failed re-checks; in creation order), see the module docstring. Returns
    ``res`` = [own global ids (n), neighbour global ids (m), nbr_to_own (m)], the new links
    and the new own table (each None when unchanged), the table :func:`_own_gids` of
    ``own_ids`` would leave after that (None: the new own table) and whether ``res[:n]`` are
    the global ids it would return.
    ``counts`` (links created, merged, mistracks removed, next free global id) is updated in
    place (fewer returned values: each costs about as much as the call)."""
    next_gid = counts[_NEXT_GID]
    og_ids, og_g = table[0], table[1]
    l_ids, l_gid, l_fail = links[0], links[1], links[2]
    n, m = len(own_ids), len(nbr_ids)
    # links of neighbour tracks still reported, in creation order; k: the track's row (the
    # last row with that id, as a dict of the rows would give)
    L = len(l_ids)
    cap = L + m
    li, lg, lf = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    lk = np.empty(cap, np.int64)
    nl = 0
    for u in range(L):
        k = -1
        for j in range(m - 1, -1, -1):
            if nbr_ids[j] == l_ids[u]:
                k = j
                break
        if k >= 0:
            li[nl], lg[nl], lf[nl], lk[nl] = l_ids[u], l_gid[u], l_fail[u], k
            nl += 1
    # own tracks seen for the first time get their global id only after matching
    own_gid = np.empty(n, np.int64)
    for i in range(n):
        own_gid[i] = _lookup(og_ids, og_g, own_ids[i])
    d2 = np.zeros((n, m))
    if n and m:
        cost_into(own_x, own_P, nbr_pos, nbr_cov, d2)
    nbr_to_own = np.full(m, -1, np.int64)
    forbid = np.zeros((n, m), np.bool_)
    mistracks = 0
    u = 0
    while u < nl:
        k = lk[u]
        i = -1  # the own track holding the link's global id (the last one, as a dict)
        for j in range(n - 1, -1, -1):
            if own_gid[j] >= 0 and own_gid[j] == lg[u]:
                i = j
                break
        if i < 0:  # neighbour-only link
            u += 1
            continue
        if d2[i, k] <= recheck:
            lf[u] = 0
            nbr_to_own[k] = i
            u += 1
            continue
        lf[u] += 1
        if lf[u] >= patience:  # mistrack: remove the link, keep the order of the others
            for v in range(u, nl - 1):
                li[v], lg[v], lf[v], lk[v] = li[v + 1], lg[v + 1], lf[v + 1], lk[v + 1]
            nl -= 1
            forbid[i, k] = True
            mistracks += 1
        else:
            nbr_to_own[k] = i  # still trusted until patience runs out
            u += 1
    taken = np.zeros(n, np.bool_)
    for k in range(m):
        if nbr_to_own[k] >= 0:
            taken[nbr_to_own[k]] = True
    rows = np.empty(n, np.int64)
    cols = np.empty(m, np.int64)
    nr = nc = 0
    for i in range(n):
        if not taken[i]:
            rows[nr] = i
            nr += 1
    for k in range(m):
        if nbr_to_own[k] < 0:
            cols[nc] = k
            nc += 1
    created = merged = 0
    if nr and nc:
        cost = np.empty((nr, nc))
        for ri in range(nr):
            for ci in range(nc):
                i, k = rows[ri], cols[ci]
                cost[ri, ci] = np.inf if forbid[i, k] else d2[i, k]
        r_match, c_match = assign_core(cost, gate, _NO_PREF, False)
        for q in range(len(r_match)):
            i, k = rows[r_match[q]], cols[c_match[q]]
            nbr_to_own[k] = i
            u = first_index(li, nl, nbr_ids[k])
            if u < 0:
                g = own_gid[i]
                if g < 0:
                    g = next_gid
                    next_gid += 1
                li[nl], lg[nl], lf[nl], lk[nl] = nbr_ids[k], g, 0, k
                u = nl
                nl += 1
                created += 1
            elif own_gid[i] >= 0 and lg[u] != own_gid[i]:
                lg[u], lf[u] = own_gid[i], 0
                merged += 1
            else:
                lf[u] = 0
            if own_gid[i] < 0:
                own_gid[i] = lg[u]
    for k in range(m):
        if nbr_to_own[k] < 0 and first_index(li, nl, nbr_ids[k]) < 0:
            li[nl], lg[nl], lf[nl], lk[nl] = nbr_ids[k], next_gid, 0, k
            next_gid += 1
            nl += 1
            created += 1
    # own tracks that got a global id now (matched, or fresh) join the own table
    n_add = 0
    add_i = np.empty(n, np.int64)
    for i in range(n):
        if _lookup(og_ids, og_g, own_ids[i]) < 0:
            if own_gid[i] < 0:
                own_gid[i] = next_gid
                next_gid += 1
            add_i[n_add] = i
            n_add += 1
    t = len(og_ids)
    if n_add == 0:
        new_table = table
    else:
        new_table = np.empty((2, t + n_add), np.int64)
        for j in range(t):
            new_table[0, j], new_table[1, j] = og_ids[j], og_g[j]
        for q in range(n_add):
            new_table[0, t + q], new_table[1, t + q] = own_ids[add_i[q]], own_gid[add_i[q]]
    same = nl == L
    for v in range(nl):
        if not same:
            break
        same = li[v] == l_ids[v] and lg[v] == l_gid[v] and lf[v] == l_fail[v]
    if same:  # the usual period: the links stand as they were
        new_links = links
    else:
        new_links = np.empty((3, nl), np.int64)
        for v in range(nl):
            new_links[0, v], new_links[1, v], new_links[2, v] = li[v], lg[v], lf[v]
    res = np.empty(n + 2 * m, np.int64)
    for i in range(n):
        res[i] = own_gid[i]
    for k in range(m):
        res[n + k] = _lookup(li[:nl], lg[:nl], nbr_ids[k])
        res[n + m + k] = nbr_to_own[k]
    counts[_CREATED] += created
    counts[_MERGED] += merged
    counts[_MISTRACKS] += mistracks
    counts[_NEXT_GID] = next_gid
    # what own_gids(own_ids) would give next (every own id is in new_table now, so no new
    # global id): the caller keeps it for that call, the fusion agent's next one
    gids, pruned = _own_gids(own_ids, new_table, counts)
    same = True  # its global ids are res[:n] (always, unless own_ids repeats an id)
    for i in range(n):
        same = same and gids[i] == res[i]
    # None for what stands as it was: cheaper to return than the array itself
    return (res, None if new_links is links else new_links,
            None if new_table is table else new_table, pruned, same)


_I64 = np.dtype(np.int64)


# entries of CrossAssociator._counts (updated by the compiled calls)
_CREATED, _MERGED, _MISTRACKS, _NEXT_GID = range(4)


class CrossAssociator:
    """Global ids and persistent cross-robot links of one agent (see the module docstring)."""

    def __init__(self, config: CrossAssociationConfig = CrossAssociationConfig()):
        self.config = config
        self._gate = gate_threshold(config.gate_probability, 2)
        self._recheck = gate_threshold(config.recheck_probability, 2)
        self._patience = config.mistrack_patience
        # own track id -> global id: rows (ids, global ids); writable like every later
        # table, so the kernels see one array type (and may hand it back unchanged)
        self._table = np.zeros((2, 0), np.int64)
        # sender -> rows (neighbour track ids, global ids, consecutive failed re-checks)
        self._links: dict[str, np.ndarray] = {}
        self._no_links = np.zeros((3, 0), np.int64)
        # links created, merged, mistracks removed, next free global id
        self._counts = np.zeros(4, np.int64)
        # (own ids, table, own global ids, table after own_gids) of the last associate():
        # own_gids() of the same read-only ids right after it needs no second compiled call
        self._after: tuple | None = None

    @property
    def stats(self) -> dict[str, int]:
        """Counters so far: ``links_created``, ``links_merged``, ``mistracks_removed``."""
        c = self._counts.tolist()
        return {"links_created": c[_CREATED], "links_merged": c[_MERGED],
                "mistracks_removed": c[_MISTRACKS]}

    def own_gids(self, own_ids: np.ndarray) -> np.ndarray:
        """Global ids of own tracks ``own_ids (n,)``, assigning fresh ones to new tracks and
        forgetting tracks that are gone (their neighbour links keep the global id)."""
        after = self._after
        if after is not None:
            self._after = None
            if own_ids is after[0] and self._table is after[1]:
                self._table = after[3]
                return after[2].copy()
        ids = np.ascontiguousarray(own_ids, dtype=np.int64).reshape(-1)
        out, table = _own_gids(ids, self._table, self._counts)
        if table is not None:
            self._table = table
        return out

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
        given = own_ids
        # arrays that are already what the kernel takes (the fusion agent's) pass unconverted
        if not (type(own_ids) is np.ndarray and own_ids.dtype == _I64 and own_ids.ndim == 1):
            own_ids = np.asarray(own_ids, dtype=np.int64).reshape(-1)
        if not (type(nbr_ids) is np.ndarray and nbr_ids.dtype == _I64 and nbr_ids.ndim == 1):
            nbr_ids = np.asarray(nbr_ids, dtype=np.int64).reshape(-1)
        n, m = len(own_ids), len(nbr_ids)
        res, links, table, pruned, same = _associate(
            own_ids, np.asarray(own_x, np.float64), np.asarray(own_P, np.float64), nbr_ids,
            np.asarray(nbr_pos, np.float64), np.asarray(nbr_cov, np.float64), self._table,
            self._links.get(sender, self._no_links), self._counts, self._gate, self._recheck,
            self._patience)
        if links is not None:
            self._links[sender] = links
        if table is None:
            table = self._table
        else:
            self._table = table
        own_gids = res[:n]
        # only ids nobody can change in between (the tracker's read-only arrays) are kept
        self._after = (None if not same or type(given) is not np.ndarray
                       or given.flags.writeable
                       else (given, table, own_gids, table if pruned is None else pruned))
        out = object.__new__(AssociationResult)  # the frozen dataclass's fields, as __init__
        d = out.__dict__
        d["own_gids"] = own_gids
        d["nbr_gids"] = res[n:n + m]
        d["nbr_to_own"] = res[n + m:n + 2 * m]
        return out
