"""The robot's map of static structure, used to tell moving-object returns from walls.

The paper's robots localize in a map (Gmapping) and detect moving objects as clusters that are
not large static structure. Clusters are discarded by size, but a wall seen at a grazing angle,
or cut into pieces by occlusion, breaks into many small clusters that pass any size test; so
lidar points that fall on mapped static structure are removed before clustering, the way a
DATMO pipeline subtracts the map. The map is in the robot's map frame: with a drifting pose the
points land off the mapped structure and leak through, which is exactly the localization cost
the test bench is meant to expose.

A :class:`StaticMap` is plain arrays: line segments (walls, box faces) and circles (pillars).
:meth:`StaticMap.on_structure` runs on every scan, so it first looks each point up in a grid
built once per map and margin (cells wholly within the margin, wholly beyond it, or straddling
it) and computes exact distances only for the points in straddling cells; the answer is the
same as ``distance(points) <= margin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: grid cells per axis of the on_structure lookup are about extent / cell <= this
_GRID_CELLS_PER_AXIS = 256
#: most grids (margins) kept per map
_GRID_CACHE = 4
_FAR, _ON, _STRADDLE = 0, 1, 2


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
        # per-margin lookup grids of on_structure (derived data, not a field)
        object.__setattr__(self, "_grids", {})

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
        return self._distance_xy(p[:, 0], p[:, 1])

    def _distance_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`distance` of the points ``(x, y)`` (two (n,) float64 arrays)."""
        px = x[:, None]
        py = y[:, None]
        d = np.full(len(x), np.inf)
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
        """(n,) bool: the point lies within ``margin`` (m) of mapped static structure.

        Exactly ``distance(points) <= margin``, computed by a grid lookup plus exact distances
        for the points near the margin's boundary (see the module docstring).
        """
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"StaticMap.on_structure: margin must be finite and >= 0, "
                             f"got {margin!r}")  # fmt: skip
        p = np.asarray(points, np.float64).reshape(-1, 2)
        return self._on_structure_xy(p[:, 0], p[:, 1], margin)

    def _on_structure_xy(self, x: np.ndarray, y: np.ndarray, margin: float) -> np.ndarray:
        """:meth:`on_structure` of the points ``(x, y)`` (two (n,) float64 arrays), ``margin``
        already validated."""
        grid = self._grids.get(margin)
        if grid is None:
            grid = _Grid.build(self, float(margin))
            if len(self._grids) >= _GRID_CACHE:
                self._grids.pop(next(iter(self._grids)))
            self._grids[margin] = grid
        if grid.code is None or len(x) == 0:  # empty map, or a grid that would not fit
            return self._distance_xy(x, y) <= margin
        code = grid.lookup(x, y)
        out = code == _ON
        near = np.flatnonzero(code == _STRADDLE)
        if len(near):
            out[near] = self._distance_xy(x[near], y[near]) <= margin
        return out


class _Grid:
    """Cells of side ``h`` over the map's bounding box grown by ``margin``, each coded
    ``_FAR`` (every point of the cell is farther than ``margin`` from the structure),
    ``_ON`` (every point is within it) or ``_STRADDLE`` (undecided: compute). A ring of
    ``_FAR`` cells surrounds the grid, and points outside it are clamped into that ring.

    The codes are exact for the floating-point test ``distance(p) <= margin``: a cell's
    classification holds with a slack ``tol`` far above the rounding of the distances and
    of the cell index (distance is 1-Lipschitz, so it varies by at most the half-diagonal
    within a cell).
    """

    __slots__ = ("code", "inv", "nx", "ny", "x0", "y0")

    def __init__(self, code, x0: float, y0: float, inv: float, nx: int, ny: int) -> None:
        self.code, self.x0, self.y0, self.inv, self.nx, self.ny = code, x0, y0, inv, nx, ny

    @classmethod
    def build(cls, smap: StaticMap, margin: float) -> _Grid:
        seg, circ = smap.segments, smap.circles
        if len(seg) + len(circ) == 0:
            return cls(None, 0.0, 0.0, 0.0, 0, 0)
        lo = np.minimum(
            seg.reshape(-1, 2).min(axis=0, initial=np.inf),
            (circ[:, :2] - circ[:, 2:]).min(axis=0, initial=np.inf),
        )
        hi = np.maximum(
            seg.reshape(-1, 2).max(axis=0, initial=-np.inf),
            (circ[:, :2] + circ[:, 2:]).max(axis=0, initial=-np.inf),
        )
        extent = float((hi - lo).max()) + 2.0 * margin
        scale = extent + float(np.abs(np.concatenate((lo, hi))).max()) + 1.0
        if scale > 1e100:
            return cls(None, 0.0, 0.0, 0.0, 0, 0)
        tol = 1e-9 * scale
        h = max(0.5 * margin, extent / _GRID_CELLS_PER_AXIS, 1e-6 * scale)
        # interior cells cover [lo - margin - tol, hi + margin + tol]; one _FAR ring around
        x0, y0 = lo - (margin + tol + h)
        nx, ny = (np.ceil((hi - lo + 2.0 * (margin + tol)) / h).astype(np.int64) + 2).tolist()
        if nx * ny * (len(seg) + len(circ)) > 64e6:
            return cls(None, 0.0, 0.0, 0.0, 0, 0)
        half_diag = h * math.sqrt(0.5)
        code = np.full((nx, ny), _FAR, np.int8)
        ix = np.arange(1, nx - 1)
        iy = np.arange(1, ny - 1)
        cy = y0 + (iy + 0.5) * h
        rows = max(1, int(2e6 // max(len(iy) * (len(seg) + len(circ)), 1)))
        for start in range(0, len(ix), rows):  # chunks bound the (cells, S) temporaries
            cx = x0 + (ix[start : start + rows] + 0.5) * h
            centres = np.stack(np.broadcast_arrays(cx[:, None], cy[None, :]), axis=-1)
            d = smap.distance(centres.reshape(-1, 2)).reshape(len(cx), len(iy))
            block = np.where(d < margin - half_diag - tol, _ON, _FAR).astype(np.int8)
            block[(d >= margin - half_diag - tol) & (d <= margin + half_diag + tol)] = _STRADDLE
            code[1 + start : 1 + start + len(cx), 1 : ny - 1] = block
        return cls(code.reshape(-1), float(x0), float(y0), 1.0 / h, nx, ny)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n,) int8 codes of the cells of the points ``(x, y)``; a non-finite coordinate
        lands in the outer ring (``_FAR``), as ``distance`` is then NaN or inf."""
        fx = x - self.x0
        fx *= self.inv
        np.fmax(fx, 0.0, out=fx)
        np.fmin(fx, self.nx - 1, out=fx)
        fy = y - self.y0
        fy *= self.inv
        np.fmax(fy, 0.0, out=fy)
        np.fmin(fy, self.ny - 1, out=fy)
        key = fx.astype(np.intp)
        key *= self.ny
        key += fy.astype(np.intp)
        return self.code[key]
