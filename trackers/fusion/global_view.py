"""The global view's field-of-view extension with one neighbour, compiled: the own tracks
followed by the neighbour's tracks that match none of them (the two-robot fast path of
:meth:`trackers.fusion.agent.FusionAgent.global_tracks`; inputs are the agent's own arrays).
"""

from __future__ import annotations

import numpy as np

from trackers.numerics.jit import jit
from trackers.numerics.reductions import first_index

__all__ = ["extend_tracks"]


@jit
def extend_tracks(ids: np.ndarray, x: np.ndarray, P: np.ndarray, nb_ids: np.ndarray,
                   nb_to_own: np.ndarray, nb_x: np.ndarray, nb_P: np.ndarray, take: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The global view with one neighbour: new arrays holding the own tracks ``ids (n,)``,
    ``x (n, 4)``, ``P (n, 4, 4)`` followed, if ``take``, by the neighbour's tracks (``nb_ids
    (m,)`` global ids, ``nb_x``, ``nb_P``) that have no own partner (``nb_to_own`` < 0) and
    whose global id is no own one, in their order; and the number of such tracks."""
    n, m = len(ids), len(nb_ids)
    rows = np.empty(m, np.int64)
    k = 0
    for q in range(m):
        if nb_to_own[q] < 0 and first_index(ids, n, nb_ids[q]) < 0:
            rows[k] = q
            k += 1
    total = n + k if take else n
    out_ids = np.empty(total, np.int64)
    out_x = np.empty((total, 4))
    out_P = np.empty((total, 4, 4))
    for i in range(total):  # (loops rather than slice assignments: quicker to compile)
        src = i if i < n else rows[i - n]
        out_ids[i] = ids[i] if i < n else nb_ids[src]
        for a in range(4):
            out_x[i, a] = x[src, a] if i < n else nb_x[src, a]
            for b in range(4):
                out_P[i, a, b] = P[src, a, b] if i < n else nb_P[src, a, b]
    return out_ids, out_x, out_P, k
