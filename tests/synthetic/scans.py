"""An exact 2D lidar scan (ray casting) of a rectangular room with cylinders, for detection tests."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["synthetic_scan"]


def synthetic_scan(
    pose: Sequence[float],
    circles: np.ndarray,
    radius: float,
    *,
    room: tuple[float, float, float, float] = (-5.0, 5.0, -5.0, 5.0),
    n_beams: int = 360,
    range_max: float = 8.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact lidar scan of an axis-aligned rectangular room containing cylinders.

    Args:
        pose: (x, y, yaw) of the laser in the world frame.
        circles: (m, 2) cylinder centres; radius: their radius (m).
        room: (xmin, xmax, ymin, ymax) walls; the laser must be inside.
        n_beams: beams evenly spaced over [-pi, pi) in the laser frame.
        range_max: ranges beyond it read ``range_max`` (no return).
        noise: standard deviation of additive Gaussian range noise (needs ``rng``).

    Returns:
        ``(angles (n_beams,), ranges (n_beams,))`` with ranges in [0, range_max].
    """
    angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    px, py, yaw = (float(v) for v in pose)
    a = angles + yaw
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    r = np.full(n_beams, np.inf)
    xmin, xmax, ymin, ymax = room
    with np.errstate(divide="ignore", invalid="ignore"):
        for wall, coord, axis in ((xmin, px, 0), (xmax, px, 0), (ymin, py, 1), (ymax, py, 1)):
            s = (wall - coord) / d[:, axis]
            r = np.where((s > 0) & (s < r), s, r)
    origin = np.array([px, py])
    for c in np.asarray(circles, dtype=float).reshape(-1, 2):
        oc = origin - c
        b = d @ oc
        disc = b * b - (oc @ oc - radius**2)
        ok = disc >= 0
        s = -b - np.sqrt(np.where(ok, disc, 0.0))
        r = np.where(ok & (s > 0) & (s < r), s, r)
    if noise > 0:
        if rng is None:
            raise ValueError("synthetic_scan: noise > 0 needs rng")
        r = r + rng.normal(0.0, noise, n_beams)
    return angles, np.clip(r, 0.0, range_max)
