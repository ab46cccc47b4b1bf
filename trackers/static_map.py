"""The robot's map of static structure, used to tell moving-object returns from walls.

The paper's robots localize in a map (Gmapping) and detect moving objects as clusters that are
not large static structure. Clusters are discarded by size, but a wall seen at a grazing angle,
or cut into pieces by occlusion, breaks into many small clusters that pass any size test; so
lidar points that fall on mapped static structure are removed before clustering, the way a
DATMO pipeline subtracts the map. The map is in the robot's map frame: with a drifting pose the
points land off the mapped structure and leak through, which is exactly the localization cost
the test bench is meant to expose.

A :class:`StaticMap` is plain arrays: line segments (walls, box faces) and circles (pillars).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class StaticMap:
    """Static structure in the map frame.

    Attributes:
        segments: (S, 2, 2) float64 segment end points ``[[x0, y0], [x1, y1]]`` (m).
        circles: (C, 3) float64 ``[cx, cy, radius]`` (m).
    """

    segments: np.ndarray
    circles: np.ndarray

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, np.float64).reshape(-1, 2, 2)
        circ = np.asarray(self.circles, np.float64).reshape(-1, 3)
        if not (np.isfinite(seg).all() and np.isfinite(circ).all()):
            raise ValueError("StaticMap: segments and circles must be finite")
        if (circ[:, 2] < 0).any():
            raise ValueError(f"StaticMap.circles: negative radius {circ[circ[:, 2] < 0, 2]}")
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "circles", circ)

    @classmethod
    def from_boxes(
        cls,
        boxes: np.ndarray = (),
        circles: np.ndarray = (),
        walls: np.ndarray = (),
    ) -> StaticMap:
        """Map of oriented boxes ``(B, 5) [cx, cy, half_x, half_y, yaw]`` (their four faces),
        circles ``(C, 3)`` and extra wall segments ``(W, 2, 2)``."""
        b = np.asarray(boxes, np.float64).reshape(-1, 5)
        c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
        corners_local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64)
        # corners (B, 4, 2) = centre + R(yaw) @ (sign * half size)
        lx = corners_local[None, :, 0] * b[:, None, 2]
        ly = corners_local[None, :, 1] * b[:, None, 3]
        cx = b[:, None, 0] + c[:, None] * lx - s[:, None] * ly
        cy = b[:, None, 1] + s[:, None] * lx + c[:, None] * ly
        corners = np.stack([cx, cy], axis=-1)
        faces = np.stack([corners, np.roll(corners, -1, axis=1)], axis=2).reshape(-1, 2, 2)
        segs = np.concatenate([faces, np.asarray(walls, np.float64).reshape(-1, 2, 2)])
        return cls(segs, np.asarray(circles, np.float64).reshape(-1, 3))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) Euclidean distance (m) of each point (n, 2) to the nearest static structure
        (segment, or circle outline); +inf for an empty map.

        Computed on per-axis (n, S) arrays: this runs on every scan of every robot, and the
        (n, S, 2) temporaries with reductions over their last axis cost three times as much.
        """
        p = np.asarray(points, np.float64).reshape(-1, 2)
        px = p[:, 0][:, None]
        py = p[:, 1][:, None]
        d = np.full(len(p), np.inf)
        seg = self.segments
        if len(seg):
            ax, ay = seg[:, 0, 0], seg[:, 0, 1]
            abx, aby = seg[:, 1, 0] - ax, seg[:, 1, 1] - ay
            denom = np.maximum(abx * abx + aby * aby, 1e-18)
            apx = px - ax
            apy = py - ay
            u = np.clip((apx * abx + apy * aby) / denom, 0.0, 1.0)
            dx = apx - u * abx
            dy = apy - u * aby
            d = np.minimum(d, np.sqrt(dx * dx + dy * dy).min(axis=1))
        circ = self.circles
        if len(circ):
            dx = px - circ[:, 0]
            dy = py - circ[:, 1]
            d = np.minimum(d, np.abs(np.sqrt(dx * dx + dy * dy) - circ[:, 2]).min(axis=1))
        return d

    def on_structure(self, points: np.ndarray, margin: float) -> np.ndarray:
        """(n,) bool: the point lies within ``margin`` (m) of mapped static structure."""
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"StaticMap.on_structure: margin must be finite and >= 0, "
                             f"got {margin!r}")  # fmt: skip
        return self.distance(points) <= margin
