"""The track container shared by every tracker, fusion rule and metric.

A :class:`TrackSet` is a plain bundle of arrays, vectorised over tracks: no per-track Python
objects. State order is the paper's ``[x, vx, y, vy]`` (metres, metres/second) in the frame of
the robot that owns it (its map frame) unless the producer says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Measurement matrix of the constant-velocity model: picks (x, y) out of [x, vx, y, vy].
H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class TrackSet:
    """Tracks of one robot at one instant.

    Attributes:
        ids: (n,) int64 track identities, unique within the set, never reused by their producer.
        x: (n, 4) float64 states ``[x, vx, y, vy]``.
        P: (n, 4, 4) float64 state covariances, symmetric positive definite.
    """

    ids: np.ndarray
    x: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        x = np.asarray(self.x, dtype=np.float64).reshape(-1, 4)
        P = np.asarray(self.P, dtype=np.float64).reshape(-1, 4, 4)
        if not (len(ids) == len(x) == len(P)):
            raise ValueError(
                f"TrackSet: ids, x and P disagree in length ({len(ids)}, {len(x)}, {len(P)})"
            )
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "P", P)

    @classmethod
    def trusted(cls, ids: np.ndarray, x: np.ndarray, P: np.ndarray) -> TrackSet:
        """A set of arrays the caller guarantees are already int64 (n,), float64 (n, 4) and
        float64 (n, 4, 4): taken as they are, without conversion or checks (hot paths)."""
        out = object.__new__(cls)
        # the instance dict written directly: what object.__setattr__ stores, at half the cost
        d = out.__dict__
        d["ids"] = ids
        d["x"] = x
        d["P"] = P
        return out

    @classmethod
    def empty(cls) -> TrackSet:
        """A set with no tracks (arrays of shape (0,), (0, 4), (0, 4, 4))."""
        return cls(np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 4, 4)))

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def pos(self) -> np.ndarray:
        """(n, 2) positions (x, y)."""
        return self.x[:, [0, 2]]

    @property
    def vel(self) -> np.ndarray:
        """(n, 2) velocities (vx, vy)."""
        return self.x[:, [1, 3]]

    @property
    def pos_cov(self) -> np.ndarray:
        """(n, 2, 2) position covariances (the (x, y) block of P)."""
        return self.P[:, [0, 2]][:, :, [0, 2]]

    def subset(self, mask_or_index: np.ndarray) -> TrackSet:
        """The tracks selected by a boolean mask or an index array."""
        return TrackSet(self.ids[mask_or_index], self.x[mask_or_index], self.P[mask_or_index])

    @staticmethod
    def concatenate(sets: list[TrackSet]) -> TrackSet:
        """All tracks of ``sets`` in order (ids must stay unique: the caller's promise)."""
        if not sets:
            return TrackSet.empty()
        # every set holds int64 (n,), float64 (n, 4), (n, 4, 4) arrays, so their
        # concatenations do too
        return TrackSet.trusted(
            np.concatenate([s.ids for s in sets]),
            np.concatenate([s.x for s in sets]),
            np.concatenate([s.P for s in sets]),
        )
