"""StaticMap distances against analytic geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackers.perception.static_map import StaticMap


def test_axis_aligned_box_faces_and_corners():
    m = StaticMap.from_boxes(boxes=[[0.0, 0.0, 1.0, 0.5, 0.0]])
    pts = np.array([[2.0, 0.0], [0.0, 1.5], [2.0, 1.5], [0.0, 0.0], [1.0, 0.2]])
    # right face at x=1 -> 1; top face y=0.5 -> 1; corner (1,0.5) -> hypot(1,1);
    # centre -> 0.5 to the long faces; on the right face -> 0
    expected = [1.0, 1.0, math.sqrt(2.0), 0.5, 0.0]
    assert m.distance(pts) == pytest.approx(expected, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    u=st.floats(-1.0, 1.0),
    off=st.floats(0.0, 3.0),
)
def test_rotated_box_distance_off_a_face(yaw, u, off):
    """A point at `off` outward from face x=+hx of a rotated box is `off` away (if it is the
    nearest face, which holds for points above the face's interior)."""
    hx, hy = 0.8, 0.6
    m = StaticMap.from_boxes(boxes=[[1.0, -2.0, hx, hy, yaw]])
    local = np.array([hx + off, u * hy])
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.array([1.0 + c * local[0] - s * local[1], -2.0 + s * local[0] + c * local[1]])
    assert m.distance(p[None])[0] == pytest.approx(off, abs=1e-9)


def test_circles_and_walls():
    m = StaticMap.from_boxes(circles=[[3.0, 3.0, 0.5]], walls=[[[-5, -5], [5, -5]]])
    pts = np.array([[3.0, 4.0], [3.0, 3.0], [0.0, -4.0], [7.0, -5.0]])
    assert m.distance(pts) == pytest.approx([0.5, 0.5, 1.0, 2.0], abs=1e-12)
    assert m.on_structure(pts, 0.5).tolist() == [True, True, False, False]


def test_empty_map_and_bad_input():
    m = StaticMap(np.zeros((0, 2, 2)), np.zeros((0, 3)))
    assert np.isinf(m.distance(np.zeros((3, 2)))).all()
    assert m.distance(np.zeros((0, 2))).shape == (0,)
    with pytest.raises(ValueError, match="radius"):
        StaticMap(np.zeros((0, 2, 2)), [[0, 0, -1]])
    with pytest.raises(ValueError, match="finite"):
        StaticMap([[[0, 0], [np.nan, 1]]], np.zeros((0, 3)))
    with pytest.raises(ValueError, match="margin"):
        m.on_structure(np.zeros((1, 2)), -0.1)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    margin=st.sampled_from([0.0, 0.05, 0.12, 0.5]),
)
def test_on_structure_equals_the_distance_test(seed, margin):
    """The grid lookup of on_structure answers exactly `distance <= margin`, also for points
    placed at the margin (to rounding) from a face and for points far outside the map."""
    rng = np.random.default_rng(seed)
    boxes = np.column_stack([rng.uniform(-4, 4, (3, 2)), rng.uniform(0.1, 1.0, (3, 2)),
                             rng.uniform(-math.pi, math.pi, 3)])  # fmt: skip
    circles = np.column_stack([rng.uniform(-4, 4, (2, 2)), rng.uniform(0.0, 0.5, 2)])
    m = StaticMap.from_boxes(boxes=boxes, circles=circles, walls=[[[-5, -5], [5, -5]]])
    seg = m.segments[rng.integers(0, len(m.segments), 400)]
    u = rng.uniform(0, 1, (400, 1))
    foot = seg[:, 0] + u * (seg[:, 1] - seg[:, 0])
    d = seg[:, 1] - seg[:, 0]
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    off = margin * (1.0 + rng.choice([-1e-12, 0.0, 1e-12, -0.3, 0.3], (400, 1)))
    pts = np.concatenate([
        foot + rng.choice([-1.0, 1.0], (400, 1)) * off * normal,
        rng.uniform(-7, 7, (400, 2)),
        rng.uniform(-1e6, 1e6, (20, 2)),
    ])  # fmt: skip
    np.testing.assert_array_equal(m.on_structure(pts, margin), m.distance(pts) <= margin)
    odd = np.array([[np.nan, 0.0], [0.0, np.inf], [-np.inf, -5.0]])
    assert not m.on_structure(odd, margin).any()


def _brute_distance(m: StaticMap, pts: np.ndarray) -> np.ndarray:
    """Distance by an independent per-element loop (segment projection, circle outline)."""
    best = np.full(len(pts), np.inf)
    for a, b in m.segments:
        ab = b - a
        u = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-18), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(pts - a - u[:, None] * ab).T))
    for cx, cy, r in m.circles:
        best = np.minimum(best, np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r))
    return best


@pytest.mark.parametrize(
    ("walls", "circles", "margin"),
    [
        ([[[-40.0, 0.0], [40.0, 0.3]]], np.zeros((0, 3)), 0.01),  # long, thin: many levels
        ([[[1e4, 1e4], [1e4 + 3.0, 1e4 - 2.0]]], [[1e4, 1e4 + 1.0, 0.2]], 0.12),  # far away
        (np.zeros((0, 2, 2)), [[0.5, -0.5, 0.0]], 0.0),  # a point and no margin: zero extent
        ([[[0.0, 0.0], [0.0, 0.0]]], np.zeros((0, 3)), 0.3),  # a degenerate segment
    ],
)
def test_on_structure_grid_levels_and_degenerate_maps(walls, circles, margin):
    """Coarse-to-fine grids over maps of very different extents answer exactly
    `distance <= margin`, and distance matches an independent per-element computation."""
    m = StaticMap.from_boxes(circles=circles, walls=walls)
    rng = np.random.default_rng(5)
    lo = np.concatenate([m.segments.reshape(-1, 2), m.circles[:, :2]]).min(axis=0) - 1.0
    hi = np.concatenate([m.segments.reshape(-1, 2), m.circles[:, :2]]).max(axis=0) + 1.0
    pts = rng.uniform(lo, hi, (3000, 2))
    if len(m.segments):  # points at the margin (to rounding) off the first segment
        a, b = m.segments[0]
        foot = a + rng.uniform(0, 1, (500, 1)) * (b - a)
        pts = np.concatenate([pts, foot + [0.0, margin], foot - [0.0, margin]])
    d = m.distance(pts)
    np.testing.assert_allclose(d, _brute_distance(m, pts), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(m.on_structure(pts, margin), d <= margin)


def test_static_map_owns_its_geometry():
    """Changing the caller's arrays afterwards changes neither the map nor its answers."""
    seg = np.array([[[0.0, -1.0], [0.0, 1.0]]])
    circ = np.array([[3.0, 0.0, 0.5]])
    smap = StaticMap(seg, circ)
    p = np.array([[0.05, 0.0], [3.0, 0.6]])
    before = smap.distance(p), smap.on_structure(p, 0.12)
    seg[:] = 100.0
    circ[:] = 100.0
    assert smap.segments[0, 0, 1] == -1.0 and smap.circles[0, 0] == 3.0
    assert np.array_equal(smap.distance(p), before[0])
    assert np.array_equal(smap.on_structure(p, 0.12), before[1])
    with pytest.raises(ValueError):
        smap.segments[0, 0, 0] = 1.0


def test_on_structure_without_a_grid():
    """An empty map (nothing is on structure) and a map too large for a grid (exact
    distances for every point) still answer exactly ``distance <= margin``."""
    empty = StaticMap(np.zeros((0, 2, 2)), np.zeros((0, 3)))
    pts = np.array([[0.0, 0.0], [1e3, -2.0]])
    assert not empty.on_structure(pts, 0.5).any()
    assert empty.on_structure(np.zeros((0, 2)), 0.5).shape == (0,)
    huge = StaticMap([[[0.0, 0.0], [1e101, 0.0]]], [[0.0, 3.0, 1.0]])
    assert len(huge.filter_arrays(0.12)[0]) == 0  # no grid
    q = np.array([[5.0, 0.1], [5.0, 0.2], [0.0, 2.05], [0.0, 1.8], [np.nan, 0.0]])
    np.testing.assert_array_equal(huge.on_structure(q, 0.12), [True, False, True, False, False])
    np.testing.assert_array_equal(huge.on_structure(q, 0.12), huge.distance(q) <= 0.12)


@pytest.mark.parametrize("n_walls", [6, 300])
def test_straddling_cells_test_only_their_nearby_elements(n_walls):
    """Straddling cells carry the subset of elements near them (codes above the plain
    straddle code); with more distinct subsets than the int8 codes hold, every straddling cell
    tests every element. Either way the answer is exactly `distance <= margin`, for points at
    the margin (to rounding) off the walls, near their corners and crossings."""
    rng = np.random.default_rng(n_walls)
    a = rng.uniform(-6, 6, (n_walls, 2))
    walls = np.stack([a, a + rng.uniform(-1.5, 1.5, (n_walls, 2))], axis=1)
    m = StaticMap.from_boxes(walls=walls, circles=[[0.5, 0.5, 0.3], [-2.0, 1.0, 0.0]])
    margin = 0.12
    code, _, _, subsets = m.filter_arrays(margin)
    many = n_walls > 100
    assert (subsets[0] == 1) == many  # one subset (everything) when there are too many
    assert (code.max() > 2) != many
    seg = m.segments[rng.integers(0, len(m.segments), 3000)]
    foot = seg[:, 0] + rng.uniform(0, 1, (3000, 1)) * (seg[:, 1] - seg[:, 0])
    ang = rng.uniform(-math.pi, math.pi, (3000, 1))
    off = margin * (1.0 + rng.choice([-1e-12, 0.0, 1e-12, -0.05, 0.05], (3000, 1)))
    pts = np.concatenate([
        foot + off * np.column_stack([np.cos(ang), np.sin(ang)]),
        m.segments.reshape(-1, 2) + rng.uniform(-0.2, 0.2, (2 * len(m.segments), 2)),
        rng.uniform(-8, 8, (3000, 2)),
    ])  # fmt: skip
    np.testing.assert_array_equal(m.on_structure(pts, margin), m.distance(pts) <= margin)
