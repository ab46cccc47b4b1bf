"""Object detection in one 2D lidar scan: points -> map frame -> DBSCAN -> centroids with R.

Pipeline (the paper's "Object Detection and Clustering"):

1. beams with a NaN/inf or non-positive range are invalid, beams reading ``>= range_max`` are
   no return; both are dropped (and counted), never propagated;
2. laser-frame points ``(r cos(theta), r sin(theta))`` are moved into the robot's map frame
   with its believed pose ``(x_r, y_r, yaw)``: ``p = t + Rot(yaw) (r cos(theta), r sin(theta))``;
3. optionally, points within ``static_margin`` of the robot's map of static structure
   (:class:`trackers.static_map.StaticMap`: walls, obstacle faces, pillars) are removed, the
   way a DATMO pipeline subtracts the map (a wall seen at a grazing angle otherwise breaks into
   small clusters that pass any size test); off unless a map is given;
4. :func:`trackers.dbscan.dbscan` (``eps``, ``min_samples``) clusters the remaining points;
5. clusters whose extent (twice the largest distance of a point from the centroid; the length
   of a straight segment) exceeds ``max_extent`` are discarded (walls, large structure);
6. every remaining cluster gives one detection at its centroid ``z`` (optionally moved to the
   centre of a cylinder of known radius, see ``cylinder_radius``) with covariance ``R``.

Measurement covariance of a cluster of ``n`` points (map frame), the sum of four terms:

    R = R_sensor + R_spread + R_pose + floor_std^2 I

* ``R_sensor = (1/n^2) sum_i (range_std^2 u_i u_i^T + (r_i bearing_std)^2 v_i v_i^T)``: the
  centroid of ``n`` independent range/bearing readings, ``u_i = (cos a_i, sin a_i)`` the beam
  direction and ``v_i = (-sin a_i, cos a_i)`` its normal in the map frame,
  ``a_i = yaw + theta_i``;
* ``R_spread = spread_scale * C``: ``C`` the cluster's sample covariance (population form), for
  the difference between the centroid of the visible surface and the object's centre;
* ``R_pose = J Sigma_pose J^T`` with ``Sigma_pose`` the pose covariance and ``J`` the Jacobian
  of the laser->map transform of the centroid ``m`` (laser frame) w.r.t. ``(x_r, y_r, yaw)``,

      J = [[1, 0, -sin(yaw) m_x - cos(yaw) m_y],  = [[1, 0, -(z_y - y_r)],
           [0, 1,  cos(yaw) m_x - sin(yaw) m_y]]     [0, 1,   z_x - x_r ]];

  the correlation this induces between detections of one scan is not represented.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from trackers.dbscan import BACKENDS, dbscan, fast_labels_xy
from trackers.static_map import StaticMap

__all__ = ["DEFAULT_DETECTOR", "Detections", "DetectorConfig", "dbscan", "detect", "detect_validated"]

#: label of points in a cluster discarded for its size
OVERSIZE = -2
#: label of points removed because they lie on mapped static structure
STATIC = -3


@dataclass(frozen=True)
class DetectorConfig:
    """Detection parameters (SI units).

    Attributes:
        eps: DBSCAN neighbourhood radius, m. Default 0.3 (joins the points of a 0.2 m cylinder
            up to ~8 m away at 1 degree beam spacing).
        min_samples: DBSCAN core-point threshold (the point included). Default 3.
        max_extent: clusters whose extent exceeds it are discarded, m. Default 1.0.
        range_max: readings at or beyond it are no return, m. Default inf; agents set it to
            their lidar's ``range_max``.
        range_std: standard deviation of one range reading, m. Default 0.02.
        bearing_std: standard deviation of one beam's bearing, rad. Default 0.003.
        spread_scale: weight of the cluster's sample covariance in R. Default 0.1.
        floor_std: isotropic standard deviation added to R so it is always PD, m.
            Default 0.01.
        cylinder_radius: when set (m), each centroid is replaced by the least-squares centre
            of a circle of this radius through the cluster (Gauss-Newton, started behind the
            centroid as seen from the sensor): the visible arc's centroid is biased toward the
            sensor. Default None (off, as in the paper).
        backend: DBSCAN backend, ``"fast"`` or ``"sklearn"`` (identical labels). Default fast.
        static_map: the robot's map of static structure in its map frame; points within
            ``static_margin`` of it are removed before clustering. Default None (off).
        static_margin: m. Default 0.12 (a few range-noise sigmas plus the fix noise of a
            well-localized robot; well below the 0.25 m gap at which objects pass obstacles).
    """

    eps: float = 0.3
    min_samples: int = 3
    max_extent: float = 1.0
    range_max: float = math.inf
    range_std: float = 0.02
    bearing_std: float = 0.003
    spread_scale: float = 0.1
    floor_std: float = 0.01
    cylinder_radius: float | None = None
    backend: str = "fast"
    static_map: StaticMap | None = None
    static_margin: float = 0.12

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("backend", "cylinder_radius", "range_max", "static_map"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"DetectorConfig.{f.name} must be a finite number, got {v!r}")
        for name in ("eps", "max_extent", "floor_std"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DetectorConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.static_map is not None and not isinstance(self.static_map, StaticMap):
            raise ValueError(
                f"DetectorConfig.static_map must be a StaticMap or None, got {self.static_map!r}"
            )
        for name in ("range_std", "bearing_std", "spread_scale", "static_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"DetectorConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.min_samples, int) or self.min_samples < 1:
            raise ValueError(
                f"DetectorConfig.min_samples must be an integer >= 1, got {self.min_samples!r}"
            )
        if isinstance(self.range_max, bool) or not (self.range_max > 0):
            raise ValueError(f"DetectorConfig.range_max must be > 0, got {self.range_max!r}")
        r = self.cylinder_radius
        if r is not None and (isinstance(r, bool) or not math.isfinite(r) or r <= 0):
            raise ValueError(f"DetectorConfig.cylinder_radius must be None or > 0, got {r!r}")
        if self.backend not in BACKENDS:
            raise ValueError(
                f"DetectorConfig.backend must be one of {BACKENDS}, got {self.backend!r}"
            )


#: The default configuration (frozen, so safe to share).
DEFAULT_DETECTOR = DetectorConfig()


@dataclass(frozen=True)
class Detections:
    """What :func:`detect` found in one scan (map frame).

    Attributes:
        z: (k, 2) detection positions, m.
        R: (k, 2, 2) their covariances, symmetric positive definite.
        points: (p, 2) the valid beam end points, m.
        labels: (p,) per point: index into ``z``, -1 DBSCAN noise, -2 in a discarded
            (oversize) cluster, -3 on mapped static structure.
        sizes: (k,) number of points of each detection.
        n_invalid: beams with a NaN/inf or non-positive range.
        n_no_return: beams reading at least ``range_max``.
        n_rejected: clusters discarded for their extent.
        n_static: points removed as mapped static structure.
    """

    z: np.ndarray
    R: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    sizes: np.ndarray
    n_invalid: int
    n_no_return: int
    n_rejected: int
    n_static: int = 0


def detect(
    ranges: np.ndarray,
    angles: np.ndarray,
    pose: np.ndarray,
    pose_cov: np.ndarray,
    config: DetectorConfig = DEFAULT_DETECTOR,
) -> Detections:
    """Detections in one scan (see the module docstring for the model and R).

    Args:
        ranges: (n,) measured ranges, m; NaN/inf allowed (counted as invalid).
        angles: (n,) beam angles in the laser frame, rad.
        pose: (3,) believed laser pose ``[x, y, yaw]`` in the map frame (m, m, rad), finite.
        pose_cov: (3, 3) its covariance, symmetric positive semi-definite.
        config: detection parameters.

    Raises:
        ValueError: on mismatched shapes or a non-finite pose / pose covariance.
    """
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    th = np.asarray(angles, dtype=np.float64).reshape(-1)
    pose = np.asarray(pose, dtype=np.float64)
    cov = np.asarray(pose_cov, dtype=np.float64)
    if r.shape != th.shape:
        raise ValueError(f"ranges {r.shape} and angles {th.shape} must have the same shape")
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise ValueError(f"pose must be 3 finite numbers, got {pose!r}")
    if cov.shape != (3, 3) or not np.isfinite(cov).all():
        raise ValueError("pose_cov must be a finite (3, 3) array")
    if not np.isfinite(th).all():
        raise ValueError("angles must be finite")
    return detect_validated(r, th, pose, cov, config)


def detect_validated(
    r: np.ndarray, th: np.ndarray, pose: np.ndarray, cov: np.ndarray, config: DetectorConfig
) -> Detections:
    """:func:`detect` for callers that validated their input (an agent, once per scan):
    ``r``, ``th`` (n,) float64 with finite ``th``, ``pose`` (3,) finite float64, ``cov``
    (3, 3) finite float64. Nothing is checked here."""
    rm = config.range_max
    valid = (r > 0.0) & (r < rm)  # NaN and +-inf fail one of the two
    beyond = r >= rm  # no return, and +inf (invalid)
    n_no_return = int(np.count_nonzero(beyond))
    if n_no_return:
        n_no_return -= int(np.count_nonzero(r[beyond] == np.inf))
    n_valid = int(np.count_nonzero(valid))
    n_invalid = len(r) - n_no_return - n_valid
    r = r[valid]
    a = th[valid]
    a += pose[2]
    ca = np.cos(a)
    sa = np.sin(a)
    px = r * ca
    px += pose[0]
    py = r * sa
    py += pose[1]
    points = np.empty((n_valid, 2))
    points[:, 0] = px
    points[:, 1] = py

    n_static = 0
    smap = config.static_map
    if smap is None:
        lab = _cluster(px, py, config)
    else:
        static = smap._on_structure_points(points, config.static_margin)
        free = ~static
        n_static = n_valid - int(np.count_nonzero(free))
        lab = np.full(n_valid, STATIC, np.intp)
        if n_static < n_valid:
            lab[free] = _cluster(px[free], py[free], config)
    n_clusters = int(lab.max()) + 1 if n_valid else 0  # all-static scans: none
    if n_clusters <= 0:
        return Detections(
            np.zeros((0, 2)), np.zeros((0, 2, 2)), points, lab, np.zeros(0, np.int64),
            n_invalid, n_no_return, 0, n_static,
        )

    # per-cluster moments over clustered points
    m = lab >= 0
    c = lab[m]
    px, py = px[m], py[m]
    cnt = np.bincount(c, minlength=n_clusters).astype(np.float64)
    mx = np.bincount(c, px, n_clusters) / cnt
    my = np.bincount(c, py, n_clusters) / cnt
    dx = px - mx[c]
    dy = py - my[c]
    dxx = dx * dx
    dyy = dy * dy
    # a cluster is kept when 2 sqrt(max d2) <= max_extent, i.e. when no point has
    # 2 sqrt(d2) > max_extent (sqrt and doubling are monotone)
    over = np.sqrt(dxx + dyy)
    over *= 2.0
    over = over > config.max_extent
    if over.any():
        keep = np.bincount(c[over], minlength=n_clusters) == 0
        n_kept = int(np.count_nonzero(keep))
        labels = lab.copy()
        labels[m] = np.where(keep, np.cumsum(keep) - 1, OVERSIZE)[c]
        if n_kept == 0:
            return Detections(
                np.zeros((0, 2)), np.zeros((0, 2, 2)), points, labels, np.zeros(0, np.int64),
                n_invalid, n_no_return, n_clusters, n_static,
            )
        k = np.flatnonzero(keep)
    else:  # the common case: every cluster kept, labels unchanged
        n_kept = n_clusters
        labels = lab
        k = None
    n_rejected = n_clusters - n_kept

    cxx = np.bincount(c, dxx, n_clusters) / cnt
    cxy = np.bincount(c, dx * dy, n_clusters) / cnt
    cyy = np.bincount(c, dyy, n_clusters) / cnt
    rr = r[m]
    ca_m, sa_m = ca[m], sa[m]
    vr = config.range_std**2
    vb = (rr * config.bearing_std) ** 2
    n2 = cnt * cnt
    sxx = np.bincount(c, vr * ca_m * ca_m + vb * sa_m * sa_m, n_clusters) / n2
    sxy = np.bincount(c, (vr - vb) * ca_m * sa_m, n_clusters) / n2
    syy = np.bincount(c, vr * sa_m * sa_m + vb * ca_m * ca_m, n_clusters) / n2

    zx, zy = mx, my
    if config.cylinder_radius is not None:
        zx, zy = _circle_centres(px, py, c, n_clusters, mx, my, pose, config.cylinder_radius)

    if k is not None:
        zx, zy, cnt = zx[k], zy[k], cnt[k]
        sxx, sxy, syy, cxx, cxy, cyy = sxx[k], sxy[k], syy[k], cxx[k], cxy[k], cyy[k]
    # pose term: J = [[1, 0, -(zy - y_r)], [0, 1, zx - x_r]]
    J = np.zeros((n_kept, 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0
    J[:, 0, 2] = -(zy - pose[1])
    J[:, 1, 2] = zx - pose[0]
    R = J @ cov @ J.swapaxes(1, 2)
    s = config.spread_scale
    f2 = config.floor_std**2
    R[:, 0, 0] += sxx + s * cxx + f2
    R[:, 1, 1] += syy + s * cyy + f2
    off = sxy + s * cxy
    R[:, 0, 1] += off
    R[:, 1, 0] += off
    R = 0.5 * (R + R.swapaxes(1, 2))
    z = np.empty((n_kept, 2))
    z[:, 0] = zx
    z[:, 1] = zy
    return Detections(
        z, R, points, labels, cnt.astype(np.int64), n_invalid, n_no_return, n_rejected, n_static
    )


def _cluster(x: np.ndarray, y: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """DBSCAN labels of the points ``(x, y)`` with the configured backend."""
    if config.backend == "fast":
        return fast_labels_xy(x, y, float(config.eps), config.min_samples)
    return dbscan(np.stack((x, y), axis=1), config.eps, config.min_samples, config.backend)


def _circle_centres(px, py, c, n_clusters, mx, my, pose, radius, iterations: int = 10):
    """Least-squares centres of circles of known ``radius`` through each cluster's points.

    Minimises ``sum_i (|p_i - C| - radius)^2`` per cluster by Gauss-Newton from
    ``C0 = centroid + radius * u`` (``u`` the unit vector from the sensor to the centroid).
    A cluster whose normal matrix is singular (a single point) keeps its current estimate,
    which for one point is the point pushed ``radius`` further along its beam.
    """
    ux = mx - pose[0]
    uy = my - pose[1]
    norm = np.hypot(ux, uy)
    norm[norm == 0] = 1.0
    cx = mx + radius * ux / norm
    cy = my + radius * uy / norm
    for _ in range(iterations):
        ex = cx[c] - px
        ey = cy[c] - py
        d = np.hypot(ex, ey)
        d[d == 0] = 1e-12
        gx, gy = ex / d, ey / d  # gradient of |p - C| w.r.t. C
        res = d - radius
        a = np.bincount(c, gx * gx, n_clusters)
        b = np.bincount(c, gx * gy, n_clusters)
        e = np.bincount(c, gy * gy, n_clusters)
        fx = np.bincount(c, gx * res, n_clusters)
        fy = np.bincount(c, gy * res, n_clusters)
        det = a * e - b * b
        ok = det > 1e-9 * np.maximum(a + e, 1e-300) ** 2
        safe = np.where(ok, det, 1.0)
        cx = cx - np.where(ok, (e * fx - b * fy) / safe, 0.0)
        cy = cy - np.where(ok, (a * fy - b * fx) / safe, 0.0)
    return cx, cy
