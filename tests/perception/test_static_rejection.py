"""Rejecting static structure: the detector's map subtraction and the tracker's moving gate."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import synthetic_scan

from trackers.perception.detection import STATIC, DetectorConfig, detect
from trackers.perception.static_map import StaticMap
from trackers.perception.tracker import LocalTracker, TrackerConfig

ROOM = (-4.0, 4.0, -3.0, 3.0)
WALLS = np.array([
    [[-4, -3], [4, -3]], [[4, -3], [4, 3]], [[4, 3], [-4, 3]], [[-4, 3], [-4, -3]],
], float)  # fmt: skip


def test_map_subtraction_removes_wall_points_and_keeps_objects():
    circles = np.array([[1.5, 0.5], [-2.0, -1.0]])
    pose = np.array([0.0, 0.0, 0.3])
    angles, ranges = synthetic_scan(pose, circles, 0.2, room=ROOM, range_max=8.0,
                                    noise=0.005, rng=np.random.default_rng(1))  # fmt: skip
    mapped = detect(ranges, angles, pose, np.eye(3) * 1e-6,
                    DetectorConfig(range_max=8.0, max_extent=0.6,
                                   static_map=StaticMap(WALLS, np.zeros((0, 3)))))  # fmt: skip
    # every wall point is removed and counted; exactly the two cylinders remain
    wall_pts = StaticMap(WALLS, np.zeros((0, 3))).distance(mapped.points) <= 0.12
    assert mapped.n_static == wall_pts.sum() > 100
    assert (mapped.labels[wall_pts] == STATIC).all()
    assert len(mapped.z) == 2
    d = np.linalg.norm(mapped.z[:, None] - circles[None], axis=2).min(axis=1)
    assert (d < 0.2).all()  # centroid of the visible arc, within one radius of the centre


def test_scan_of_nothing_but_mapped_walls_gives_no_detection():
    """Regression: every point on the map (labels all STATIC) once crashed the clustering."""
    pose = np.array([0.5, -0.5, 1.0])
    angles, ranges = synthetic_scan(pose, np.zeros((0, 2)), 0.2, room=ROOM, range_max=8.0)
    det = detect(ranges, angles, pose, np.eye(3) * 1e-6,
                 DetectorConfig(range_max=8.0, static_map=StaticMap(WALLS, np.zeros((0, 3)))))
    assert len(det.z) == 0 and det.n_static == len(det.points) > 300
    assert (det.labels == STATIC).all()


def test_static_map_config_is_validated():
    with pytest.raises(ValueError, match="static_map"):
        DetectorConfig(static_map="walls")
    with pytest.raises(ValueError, match="static_margin"):
        DetectorConfig(static_margin=-0.1)


def _run(tracker: LocalTracker, positions: np.ndarray) -> list[int]:
    R = np.eye(2)[None] * 0.02**2
    rng = np.random.default_rng(0)
    n = []
    for k, p in enumerate(positions):
        z = p[None] + rng.normal(0.0, 0.02, (1, 2))
        n.append(len(tracker.step(0.1 * k, z, R)))
    return n


def test_moving_gate_never_confirms_a_static_cluster():
    static = np.tile([[1.0, 2.0]], (100, 1))
    assert max(_run(LocalTracker(TrackerConfig(min_confirm_displacement=0.4)), static)) == 0
    # the gate off (the paper's pipeline): confirmed after M = 3 hits
    assert _run(LocalTracker(TrackerConfig()), static)[2] == 1


def test_moving_gate_confirms_once_the_object_has_moved():
    speed = 0.4  # m/s along x: 0.4 m after 1 s = 10 scans
    moving = np.stack([1.0 + speed * 0.1 * np.arange(60), np.full(60, 2.0)], axis=1)
    counts = _run(LocalTracker(TrackerConfig(min_confirm_displacement=0.4)), moving)
    first = counts.index(1)
    assert 8 <= first <= 14  # confirmed when the estimate is 0.4 m from the birth point
    assert all(c == 1 for c in counts[first:])  # and stays confirmed (one track, no new ids)
    with pytest.raises(ValueError, match="min_confirm_displacement"):
        TrackerConfig(min_confirm_displacement=-1.0)
