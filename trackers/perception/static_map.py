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
it; about margin / 8 wide, built coarse to fine so that only cells near the margin's boundary
are ever refined) and computes exact distances only for the points in straddling cells; the
answer is the same as ``distance(points) <= margin``.

The per-scan work (grid lookup, exact distances) is compiled (:mod:`trackers.numerics.jit`):
:func:`on_structure_kernel` is what the detector's own kernel calls on every scan, with the
arrays of :meth:`StaticMap.filter_arrays`. Building a grid (once per map and margin) stays numpy
around one compiled distance kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import types

from trackers.numerics.jit import jit

#: the lookup grid's cells are about margin / _CELLS_PER_MARGIN wide (a thin band of undecided
#: cells), but at least extent / _MAX_CELLS_PER_AXIS (the grid is a dense int8 array)
_CELLS_PER_MARGIN = 8
_MAX_CELLS_PER_AXIS = 2048
#: the grid is built coarse to fine from about this many cells per axis, halving the cells
_COARSE_CELLS_PER_AXIS = 32
#: maps with more (coarse cell, element) pairs than this get no grid (exact distances only)
_MAX_PAIRS = 16e6
#: most grids (margins) kept per map
_GRID_CACHE = 4
_FAR, _ON, _STRADDLE = 0, 1, 2
#: most distinct element subsets of straddling cells (their codes _STRADDLE + g fit an int8)
_MAX_SUBSETS = 127 - _STRADDLE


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
        # own read-only copies: the lookup structures below are built from them once
        seg = np.array(self.segments, np.float64).reshape(-1, 2, 2)
        circ = np.array(self.circles, np.float64).reshape(-1, 3)
        seg.flags.writeable = False
        circ.flags.writeable = False
        if not (np.isfinite(seg).all() and np.isfinite(circ).all()):
            raise ValueError("StaticMap: segments and circles must be finite")
        if (circ[:, 2] < 0).any():
            raise ValueError(f"StaticMap.circles: negative radius {circ[circ[:, 2] < 0, 2]}")
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "circles", circ)
        # every element as a segment a -> a + ab with a radius: a circle is the degenerate
        # segment at its centre (u = 0 below), a segment has radius 0 (|d - 0| = d exactly)
        ax = np.concatenate((seg[:, 0, 0], circ[:, 0]))
        ay = np.concatenate((seg[:, 0, 1], circ[:, 1]))
        abx = np.concatenate((seg[:, 1, 0] - seg[:, 0, 0], np.zeros(len(circ))))
        aby = np.concatenate((seg[:, 1, 1] - seg[:, 0, 1], np.zeros(len(circ))))
        denom = np.maximum(abx * abx + aby * aby, 1e-18)
        rad = np.concatenate((np.zeros(len(seg)), circ[:, 2]))
        parts = np.stack((ax, ay, abx, aby, denom, rad))  # (6, S + C), the kernels' layout
        parts.flags.writeable = False
        object.__setattr__(self, "_parts", parts)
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
        (segment, or circle outline); +inf for an empty map (NaN or inf for a non-finite
        point). Compiled (:func:`distance_kernel`)."""
        p = np.asarray(points, np.float64).reshape(-1, 2)
        return distance_kernel(p[:, 0].copy(), p[:, 1].copy(), self._parts)

    def on_structure(self, points: np.ndarray, margin: float) -> np.ndarray:
        """(n,) bool: the point lies within ``margin`` (m) of mapped static structure.

        Exactly ``distance(points) <= margin``, computed by a grid lookup plus exact distances
        for the points near the margin's boundary (see the module docstring).
        """
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"StaticMap.on_structure: margin must be finite and >= 0, "
                             f"got {margin!r}")  # fmt: skip
        p = np.asarray(points, np.float64).reshape(-1, 2)
        code, grid, parts, subsets = self.filter_arrays(float(margin))
        return on_structure_kernel(p[:, 0].copy(), p[:, 1].copy(), float(margin), code, grid,
                                   parts, subsets)  # fmt: skip

    def filter_arrays(self, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The read-only arrays :func:`on_structure_kernel` takes for ``margin`` (a validated
        float, m): ``(code, grid, parts, subsets)``. The grid is built on first use and kept (a few
        margins per map)."""
        grid = self._grids.get(margin)
        if grid is None:
            grid = _Grid.build(self, margin)
            if len(self._grids) >= _GRID_CACHE:
                self._grids.pop(next(iter(self._grids)))
            self._grids[margin] = grid
        return grid.code, grid.params, self._parts, grid.subsets


_RO_F1 = types.Array(types.float64, 1, "A", readonly=True)
_RO_F2 = types.Array(types.float64, 2, "A", readonly=True)
_RO_I1 = types.Array(types.int64, 1, "A", readonly=True)
_RO_B1 = types.Array(types.int8, 1, "A", readonly=True)


@jit(inline="always")
def _element_distance(x, y, parts, e):
    """Distance of the point ``(x, y)`` to structure element ``e`` (column of ``parts``, the
    (6, E) rows ``ax, ay, abx, aby, denom, rad``): ``| |p - a - u ab| - rad |`` with
    ``u = clip((p - a).ab / denom, 0, 1)``; a NaN coordinate gives NaN."""
    apx = x - parts[0, e]
    apy = y - parts[1, e]
    abx = parts[2, e]
    aby = parts[3, e]
    u = (apx * abx + apy * aby) / parts[4, e]
    # comparisons (not min/max) leave a NaN in place, as numpy's maximum/minimum do
    if u < 0.0:  # noqa: PLR1730
        u = 0.0
    if u > 1.0:  # noqa: PLR1730
        u = 1.0
    dx = apx - u * abx
    dy = apy - u * aby
    return abs(math.sqrt(dx * dx + dy * dy) - parts[5, e])


@jit(inline="always")
def _point_distance(x, y, parts):
    """Least :func:`_element_distance` over every element (+inf for none; NaN if any is)."""
    best = math.inf
    for e in range(parts.shape[1]):
        d = _element_distance(x, y, parts, e)
        if math.isnan(d):
            return d
        best = min(best, d)
    return best


@jit(inline="always")
def _subset_distance(x, y, parts, subsets, g):
    """:func:`_point_distance` over the elements of subset ``g`` of ``subsets`` only (see
    :class:`_Grid`)."""
    base = subsets[0] + 2
    best = math.inf
    for q in range(subsets[g + 1], subsets[g + 2]):
        d = _element_distance(x, y, parts, subsets[base + q])
        if math.isnan(d):
            return d
        best = min(best, d)
    return best


@jit(signature_or_function=types.float64[::1](_RO_F1, _RO_F1, _RO_F2))
def distance_kernel(x, y, parts):
    """(n,) distance of each point ``(x[i], y[i])`` to the structure ``parts`` (see
    :func:`_element_distance`), m."""
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = _point_distance(x[i], y[i], parts)
    return out


@jit(signature_or_function=types.boolean[::1](
    _RO_F1, _RO_F1, types.float64, _RO_B1, _RO_F1, _RO_F2, _RO_I1))  # fmt: skip
def on_structure_kernel(x, y, margin, code, grid, parts, subsets):
    """(n,) bool ``distance <= margin`` of the points ``(x[i], y[i])``, from the arrays of
    :meth:`StaticMap.filter_arrays`: the cell code of each point's cell (``grid`` is
    ``[x0, y0, 1 / h, last x index, last y index, ny]``, points outside clamped into the outer
    ``_FAR`` ring, a NaN coordinate to index 0), for straddling cells the exact distance to
    the cell's subset of elements (``subsets``, see :class:`_Grid`). An empty ``code`` (no
    grid) means exact distances to every element for every point."""
    n = len(x)
    out = np.empty(n, np.bool_)
    if len(code) == 0:
        for i in range(n):
            out[i] = _point_distance(x[i], y[i], parts) <= margin
        return out
    x0, y0, inv, ux, uy = grid[0], grid[1], grid[2], grid[3], grid[4]
    ny = np.int64(grid[5])
    for i in range(n):
        fx = (x[i] - x0) * inv
        fy = (y[i] - y0) * inv
        if not fx >= 0.0:  # fmax(f, 0): NaN -> 0
            fx = 0.0
        if not fy >= 0.0:
            fy = 0.0
        fx = min(fx, ux)
        fy = min(fy, uy)
        c = code[np.int64(fx) * ny + np.int64(fy)]
        if c >= _STRADDLE:
            out[i] = _subset_distance(x[i], y[i], parts, subsets, c - _STRADDLE) <= margin
        else:
            out[i] = c == _ON
    return out


@jit(signature_or_function=types.UniTuple(types.float64[::1], 2)(
    _RO_I1, _RO_I1, _RO_I1, _RO_I1, types.float64, types.float64, types.float64, _RO_F2,
    types.int64))  # fmt: skip
def _cell_distances(ix, iy, pc, pe, x0, y0, h, parts, n_cells):
    """For the (cell, element) pairs ``(pc[k], pe[k])`` of :meth:`_Grid.build`: the distance
    of cell ``pc[k]``'s centre ``(x0 + (ix + 0.5) h, y0 + (iy + 0.5) h)`` to element ``pe[k]``,
    and per cell (``n_cells``) the least of its pairs' (+inf for a cell without pairs)."""
    d_pair = np.empty(len(pc))
    d = np.full(n_cells, np.inf)
    for k in range(len(pc)):
        c = pc[k]
        v = _element_distance(x0 + (ix[c] + 0.5) * h, y0 + (iy[c] + 0.5) * h, parts, pe[k])
        d_pair[k] = v
        d[c] = min(d[c], v)
    return d_pair, d


class _Grid:
    """Cells of side ``h`` over the map's bounding box grown by ``margin``, each coded
    ``_FAR`` (every point of the cell is farther than ``margin`` from the structure),
    ``_ON`` (every point is within it) or ``_STRADDLE`` (undecided: compute). A ring of
    ``_FAR`` cells surrounds the grid, and points outside it are clamped into that ring.

    The codes are exact for the floating-point test ``distance(p) <= margin``: a cell's
    classification holds with a slack ``tol`` far above the rounding of the distances and
    of the cell index (distance is 1-Lipschitz, so it varies by at most the half-diagonal
    within a cell).

    :meth:`build` classifies a grid of about ``_COARSE_CELLS_PER_AXIS`` cells per axis against
    every element, then repeatedly halves the cells, classifying only the children of
    straddling cells and only against the elements that can matter to them (the children of
    a decided cell inherit its code), down to the final cell size.

    A straddling cell's code is ``_STRADDLE + g``: its points are tested against the elements
    of subset ``g`` only, those within ``margin + half_diag + tol`` of the cell's centre (the
    others are, by the same bound, farther than ``margin`` from every point of the cell, so
    the least distance is ``<= margin`` exactly when the subset's is). ``subsets`` is int64
    ``[G, ptr_0 .. ptr_G, elements...]``, subset ``g`` the elements ``ptr_g .. ptr_g+1``;
    beyond ``_MAX_SUBSETS`` distinct subsets every straddling cell tests every element.
    """

    __slots__ = ("code", "params", "subsets")

    def __init__(self, code, x0: float, y0: float, inv: float, nx: int, ny: int,
                 subsets=None) -> None:  # fmt: skip
        # code: (nx * ny,) int8, or empty for "no grid" (exact distances everywhere)
        self.code = np.zeros(0, np.int8) if code is None else code
        self.params = np.array([x0, y0, inv, nx - 1, ny - 1, ny], np.float64)
        self.subsets = np.zeros(2, np.int64) if subsets is None else subsets
        self.code.flags.writeable = False
        self.params.flags.writeable = False
        self.subsets.flags.writeable = False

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
        h = max(margin / _CELLS_PER_MARGIN, extent / _MAX_CELLS_PER_AXIS, 1e-6 * scale)
        ratio = extent / (_COARSE_CELLS_PER_AXIS * h)
        levels = math.ceil(math.log2(ratio)) if ratio > 1.0 else 0
        h0 = h * 2.0**levels
        # interior cells cover [lo - margin - tol, hi + margin + tol]; one _FAR ring around
        x0, y0 = (lo - (margin + tol + h0)).tolist()
        nx, ny = (np.ceil((hi - lo + 2.0 * (margin + tol)) / h0).astype(np.int64) + 2).tolist()
        n_el = len(seg) + len(circ)
        if nx * ny * n_el > _MAX_PAIRS:
            return cls(None, 0.0, 0.0, 0.0, 0, 0)
        code = np.full((nx, ny), _FAR, np.int8)
        # level 0: every interior cell against every element, as (cell, element) pairs
        ix, iy = np.meshgrid(np.arange(1, nx - 1), np.arange(1, ny - 1), indexing="ij")
        ix, iy = ix.reshape(-1), iy.reshape(-1)
        pc = np.repeat(np.arange(len(ix)), n_el)
        pe = np.tile(np.arange(n_el), len(ix))
        hl = h0
        for level in range(levels + 1):
            d_pair, d = _cell_distances(ix, iy, pc, pe, x0, y0, hl, smap._parts, len(ix))
            half_diag = hl * math.sqrt(0.5)
            c = np.where(d < margin - half_diag - tol, _ON, _FAR).astype(np.int8)
            c[(d >= margin - half_diag - tol) & (d <= margin + half_diag + tol)] = _STRADDLE
            code[ix, iy] = c
            if level == levels:
                break
            # halve the cells; only the children of straddling cells are classified again,
            # against the elements that can come within margin of their parent: an element
            # farther than margin + half_diag + tol from the parent's centre is farther than
            # margin + tol from every point of it, so it cannot decide any child
            code = np.repeat(np.repeat(code, 2, axis=0), 2, axis=1)
            nx, ny, hl = 2 * nx, 2 * ny, 0.5 * hl
            strad = c == _STRADDLE
            rank = np.cumsum(strad) - 1
            keep = strad[pc] & (d_pair <= margin + half_diag + tol)
            pc = (4 * rank[pc[keep]])[:, None] + np.arange(4)
            pe = np.broadcast_to(pe[keep][:, None], pc.shape).reshape(-1)
            pc = pc.reshape(-1)
            sx, sy = 2 * ix[strad], 2 * iy[strad]
            ix = (sx[:, None] + np.array([0, 0, 1, 1])).reshape(-1)
            iy = (sy[:, None] + np.array([0, 1, 0, 1])).reshape(-1)
        subsets = cls._subsets(code, ix, iy, c, pc, pe, d_pair <= margin + half_diag + tol, n_el)
        return cls(code.reshape(-1), float(x0), float(y0), 1.0 / hl, nx, ny, subsets)

    @staticmethod
    def _subsets(code, ix, iy, c, pc, pe, near, n_el) -> np.ndarray:
        """Recode the final level's straddling cells (``c``, at ``ix, iy``) by the subset of
        elements ``near`` them (of their (cell, element) pairs ``pc, pe``); the subsets array
        (see the class docstring)."""
        strad = c == _STRADDLE
        keep = strad[pc] & near
        kc, ke = pc[keep], pe[keep]
        o = np.lexsort((ke, kc))
        kc, ke = kc[o], ke[o]
        cells, start = np.unique(kc, return_index=True)
        everything = np.array([1, 0, n_el, *range(n_el)], np.int64)  # one subset: all elements
        if len(cells) != strad.sum() or n_el > 62:
            return everything
        # each cell's element set as a bit mask (its elements are distinct), the subsets
        # numbered in the order of their first cell
        masks = np.add.reduceat(np.left_shift(np.int64(1), ke), start) if len(kc) else kc
        uniq, first, inverse = np.unique(masks, return_index=True, return_inverse=True)
        if len(uniq) > _MAX_SUBSETS:
            return everything
        order = np.argsort(first, kind="stable")
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        code[ix[cells], iy[cells]] = _STRADDLE + rank[inverse]
        subsets = [[e for e in range(n_el) if (m >> e) & 1] for m in uniq[order].tolist()]
        ptr = np.cumsum([0] + [len(t) for t in subsets])
        return np.array([len(subsets), *ptr.tolist(), *(e for t in subsets for e in t)],
                        np.int64)
