"""Long-format rows of :mod:`dkcf_env.harness.metrics`: validation, frame grouping and the
same-frame candidate pairs every metric starts from (:func:`_prepare` -> :class:`_Sequence`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


def _divide(a: float, b: float) -> float:
    """a / b with motmetrics' quiet_divide semantics (x/0 -> +-inf, 0/0 -> nan), no warning."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.true_divide(np.float64(a), np.float64(b)))


def _check_rows(name: str, frame, ids, pos, n_frames: int) -> tuple[np.ndarray, ...]:
    frame = np.asarray(frame)
    pos = np.asarray(pos, dtype=np.float64)
    if frame.ndim != 1:
        raise ValueError(f"{name}_frame must be 1-d, got shape {frame.shape}")
    n = len(frame)
    if n == 0 and pos.size == 0:
        pos = pos.reshape(0, 2)
    if n and not np.issubdtype(frame.dtype, np.integer) and np.any(frame != np.round(frame)):
        raise ValueError(f"{name}_frame must hold integers")
    frame = frame.astype(np.int64)
    if ids is None:  # points without identities (GOSPA)
        ids = np.arange(n)
    ids = np.asarray(ids)
    if n and not np.issubdtype(ids.dtype, np.integer) and np.any(ids != np.round(ids)):
        raise ValueError(f"{name}_ids must hold integers")
    ids = ids.astype(np.int64).reshape(-1)
    if ids.shape != (n,):
        raise ValueError(f"{name}_ids must have shape ({n},), got {ids.shape}")
    if pos.shape != (n, 2):
        raise ValueError(f"{name}_pos must have shape ({n}, 2), got {pos.shape}")
    if n and (frame.min() < 0 or frame.max() >= n_frames):
        raise ValueError(
            f"{name}_frame values must lie in [0, {n_frames}), got [{frame.min()}, {frame.max()}]"
        )
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{name}_pos must be finite")
    if n > 1:
        span = int(ids.max()) - int(ids.min()) + 1
        if span * (n_frames + 1) < 2**62:  # one sort of a combined key is cheaper than lexsort
            key = np.sort(frame * span + (ids - ids.min()))
            dup = np.flatnonzero(np.diff(key) == 0)
            if len(dup):
                k = int(key[dup[0]])
                raise ValueError(f"{name}_ids: id {k % span + int(ids.min())} appears twice in "
                                 f"frame {k // span}")  # fmt: skip
        else:
            o = np.lexsort((ids, frame))
            dup = np.flatnonzero((np.diff(frame[o]) == 0) & (np.diff(ids[o]) == 0))
            if len(dup):
                raise ValueError(f"{name}_ids: id {ids[o][dup[0]]} appears twice in "
                                 f"frame {frame[o][dup[0]]}")  # fmt: skip
    return frame, ids, pos


def _check_n_frames(n_frames) -> int:
    if int(n_frames) != n_frames or n_frames < 0:
        raise ValueError(f"n_frames must be a non-negative integer, got {n_frames!r}")
    return int(n_frames)


def _group_start(frame_sorted: np.ndarray, n_frames: int) -> np.ndarray:
    """(n_frames + 1,) start of each frame's rows in a frame-sorted array."""
    start = np.zeros(n_frames + 1, np.int64)
    np.cumsum(np.bincount(frame_sorted, minlength=n_frames), out=start[1:])
    return start


def _same_frame_pairs(a_frame, a_pos, b_start, b_pos):
    """All (a, b) row pairs of equal frame with their Euclidean distances.

    ``a`` rows in any order, ``b`` rows sorted by frame with ``b_start`` from :func:`_group_start`.
    Pairs come ordered by a row, then b row. Returns ``(ia, ib, d)``.
    """
    lo = b_start[a_frame]
    reps = b_start[a_frame + 1] - lo
    ia = np.repeat(np.arange(len(a_frame)), reps)
    ib = np.arange(int(reps.sum())) + np.repeat(lo - (np.cumsum(reps) - reps), reps)
    dx = a_pos[:, 0].take(ia) - b_pos[:, 0].take(ib)
    dy = a_pos[:, 1].take(ia) - b_pos[:, 1].take(ib)
    return ia, ib, np.sqrt(dx * dx + dy * dy)


def _ambiguous_frames(frame_g, frame_h, eg, eh, n_g, n_h, n_frames):
    """(n_frames,) True where some row has two or more candidate partners in ``(eg, eh)``."""
    bad = np.zeros(n_frames, bool)
    bad[frame_g[np.bincount(eg, minlength=n_g) >= 2]] = True
    bad[frame_h[np.bincount(eh, minlength=n_h) >= 2]] = True
    return bad


@dataclass(frozen=True)
class _Sequence:
    """Validated rows sorted by frame (stable, so within-frame order is the input order) and
    every same-frame (gt, hyp) pair with d <= radius, ordered by gt row then hyp row.

    ``go``/``ho`` map sorted rows back to input rows; ``eg``/``eh`` index the sorted rows.
    """

    n_frames: int
    go: np.ndarray
    ho: np.ndarray
    gf: np.ndarray
    gi: np.ndarray
    gp: np.ndarray
    hf: np.ndarray
    hi: np.ndarray
    hp: np.ndarray
    g_start: np.ndarray
    h_start: np.ndarray
    eg: np.ndarray
    eh: np.ndarray
    ed: np.ndarray

    @cached_property
    def obj_code(self) -> tuple[np.ndarray, np.ndarray]:
        """``(codes, code)``: the distinct object ids and each sorted gt row's index into them
        (``np.unique(gi, return_inverse=True)``, shared by CLEAR MOT and IDF1)."""
        return np.unique(self.gi, return_inverse=True)


def _prepare(gt_frame, gt_ids, gt_pos, hyp_frame, hyp_ids, hyp_pos, n_frames, radius) -> _Sequence:
    n_frames = _check_n_frames(n_frames)
    gf, gi, gp = _check_rows("gt", gt_frame, gt_ids, gt_pos, n_frames)
    hf, hi, hp = _check_rows("hyp", hyp_frame, hyp_ids, hyp_pos, n_frames)
    go = np.argsort(gf, kind="stable")
    ho = np.argsort(hf, kind="stable")
    # take: the fancy index gf[go] etc., several times faster on (n, 2) rows.
    gf, gi, gp = gf.take(go), gi.take(go), gp.take(go, axis=0)
    hf, hi, hp = hf.take(ho), hi.take(ho), hp.take(ho, axis=0)
    h_start = _group_start(hf, n_frames)
    eg, eh, ed = _same_frame_pairs(gf, gp, h_start, hp)
    keep = np.flatnonzero(ed <= radius)
    return _Sequence(n_frames, go, ho, gf, gi, gp, hf, hi, hp, _group_start(gf, n_frames),
                     h_start, eg.take(keep), eh.take(keep), ed.take(keep))


def _check_threshold(threshold) -> float:
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"threshold must be a finite distance >= 0 m, got {threshold!r}")
    return float(threshold)


def _check_gospa(c, p) -> tuple[float, float]:
    if not (np.isfinite(c) and c > 0):
        raise ValueError(f"gospa c must be a positive distance (m), got {c!r}")
    if not (np.isfinite(p) and p >= 1):
        raise ValueError(f"gospa p must be >= 1, got {p!r}")
    return float(c), float(p)
