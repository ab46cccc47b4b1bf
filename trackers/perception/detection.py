"""Object detection in one 2D lidar scan: points -> map frame -> DBSCAN -> centroids with R.

Pipeline (the paper's "Object Detection and Clustering"):

1. beams with a NaN/inf or non-positive range are invalid, beams reading ``>= range_max`` are
   no return; both are dropped (and counted), never propagated;
2. laser-frame points ``(r cos(theta), r sin(theta))`` are moved into the robot's map frame
   with its believed pose ``(x_r, y_r, yaw)``: ``p = t + Rot(yaw) (r cos(theta), r sin(theta))``;
3. optionally, points within ``static_margin`` of the robot's map of static structure
   (:class:`trackers.perception.static_map.StaticMap`: walls, obstacle faces, pillars) are removed, the
   way a DATMO pipeline subtracts the map (a wall seen at a grazing angle otherwise breaks into
   small clusters that pass any size test); off unless a map is given;
4. :func:`trackers.perception.dbscan.dbscan` (``eps``, ``min_samples``) clusters the remaining points;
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

Everything from the scan to ``z`` and ``R`` runs in one compiled kernel (:func:`detect_kernel`,
:mod:`trackers.numerics.jit`; numpy's per-call overhead dominated a 360-beam scan), which calls the map
filter (:func:`trackers.perception.static_map.on_structure_kernel`) and DBSCAN
(:func:`trackers.perception.dbscan.labels_kernel`) itself. Only when scikit-learn must give the labels
(the ``"sklearn"`` backend, or the rare inputs where the fast kernel defers to it) does
:func:`detect_trusted` call it between two runs of the kernel. Sums run in point order, as
``np.bincount`` summed them; the pose term's two matrix products use fused multiply-adds (one
rounding per entry), as the BLAS under numpy's ``matmul`` did, so detections are bit-for-bit
those of the numpy implementation this replaced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import types

from trackers.numerics.jit import fma, jit
from trackers.perception.dbscan import AUTO, BACKENDS, OK, dbscan, labels_kernel, sklearn_labels
from trackers.perception.static_map import StaticMap, on_structure_kernel

__all__ = ["DEFAULT_DETECTOR", "Detections", "DetectorConfig", "dbscan", "detect", "detect_kernel",
           "detect_trusted"]  # fmt: skip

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
        # the kernel's view of this configuration (derived, read-only; not a field)
        params = np.array([
            self.range_max, self.eps, self.min_samples, self.max_extent, self.range_std**2,
            self.bearing_std, self.spread_scale, self.floor_std**2, self.static_margin,
            0.0 if r is None else r, self.backend == "sklearn", self.static_map is not None,
        ], np.float64)  # fmt: skip
        params.flags.writeable = False
        object.__setattr__(self, "_params", params)

    def __getstate__(self) -> dict:
        """Pickled without the kernel arguments :func:`detect_trusted` caches (rebuilt on
        the first scan wherever the config is unpickled)."""
        state = dict(self.__dict__)
        state.pop("_kernel_args", None)
        return state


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
    return detect_trusted(r, th, pose, cov, config)


def detect_trusted(
    r: np.ndarray, th: np.ndarray, pose: np.ndarray, cov: np.ndarray, config: DetectorConfig
) -> Detections:
    """:func:`detect` for callers that validated their input (an agent, once per scan):
    ``r``, ``th`` (n,) float64 with finite ``th``, ``pose`` (3,) finite float64, ``cov``
    (3, 3) finite float64. Nothing is checked here."""
    try:
        prm, code, grid, parts, subsets = config._kernel_args
    except AttributeError:
        prm, code, grid, parts, subsets = _kernel_args(config)
    out = detect_kernel(r, th, pose, cov, prm, code, grid, parts, subsets, _NO_LABELS, False)
    if out[9] != OK:  # scikit-learn labels the points off the map, the kernel does the rest
        points, labels = out[2], out[3]
        given = sklearn_labels(points[labels != STATIC], float(config.eps), config.min_samples)
        out = detect_kernel(r, th, pose, cov, prm, code, grid, parts, subsets, given, True)
    # Detections(*out[:9]) without the frozen dataclass's per-field __init__ (the same object)
    det = object.__new__(Detections)
    det.__dict__.update(zip(_FIELDS, out))
    return det


_FIELDS = tuple(f.name for f in fields(Detections))


def _kernel_args(config: DetectorConfig) -> tuple[np.ndarray, ...]:
    """The read-only ``(params, code, grid, parts, subsets)`` :func:`detect_kernel` takes for
    ``config``, built on the first scan (the static map's grid) and kept on the config: a
    frozen config always gives the same ones, and per scan they are then one lookup."""
    smap = config.static_map
    if smap is None:
        code, grid, parts, subsets = _NO_CODE, _NO_GRID, _NO_PARTS, _NO_SUBSETS
    else:
        code, grid, parts, subsets = smap.filter_arrays(config.static_margin)
    args = (config._params, code, grid, parts, subsets)
    object.__setattr__(config, "_kernel_args", args)
    return args


_NO_CODE = np.zeros(0, np.int8)
_NO_GRID = np.zeros(6)
_NO_PARTS = np.zeros((6, 0))
_NO_SUBSETS = np.zeros(2, np.int64)
_NO_LABELS = np.zeros(0, np.int64)
for _a in (_NO_CODE, _NO_GRID, _NO_PARTS, _NO_SUBSETS, _NO_LABELS):
    _a.flags.writeable = False
del _a


@jit
def _scatter_free(labels, free_labels):
    """Write ``free_labels`` over the entries of ``labels`` that are not STATIC, in order."""
    k = 0
    for i in range(len(labels)):
        if labels[i] != STATIC:
            labels[i] = free_labels[k]
            k += 1


@jit
def _circle_centres(px, py, labels, n_clusters, mx, my, pose, radius):
    """Least-squares centres ``(cx, cy)`` of circles of known ``radius`` through each
    cluster's points (``labels`` >= 0), by 10 Gauss-Newton steps on
    ``sum_i (|p_i - C| - radius)^2`` from ``C0 = centroid + radius * u`` (``u`` the unit
    vector from the sensor to the centroid). A cluster whose normal matrix is singular (a
    single point) keeps its current estimate, which for one point is the point pushed
    ``radius`` further along its beam."""
    cx = np.empty(n_clusters)
    cy = np.empty(n_clusters)
    for c in range(n_clusters):
        ux = mx[c] - pose[0]
        uy = my[c] - pose[1]
        norm = math.hypot(ux, uy)
        if norm == 0.0:
            norm = 1.0
        cx[c] = mx[c] + radius * ux / norm
        cy[c] = my[c] + radius * uy / norm
    a = np.empty(n_clusters)
    b = np.empty(n_clusters)
    e = np.empty(n_clusters)
    fx = np.empty(n_clusters)
    fy = np.empty(n_clusters)
    for _ in range(10):
        a[:] = 0.0
        b[:] = 0.0
        e[:] = 0.0
        fx[:] = 0.0
        fy[:] = 0.0
        for i in range(len(px)):
            c = labels[i]
            if c < 0:
                continue
            ex = cx[c] - px[i]
            ey = cy[c] - py[i]
            d = math.hypot(ex, ey)
            if d == 0.0:
                d = 1e-12
            gx = ex / d  # gradient of |p - C| w.r.t. C
            gy = ey / d
            res = d - radius
            a[c] += gx * gx
            b[c] += gx * gy
            e[c] += gy * gy
            fx[c] += gx * res
            fy[c] += gy * res
        for c in range(n_clusters):
            det = a[c] * e[c] - b[c] * b[c]
            t = max(a[c] + e[c], 1e-300)
            if det > 1e-9 * (t * t):
                cx[c] = cx[c] - (e[c] * fx[c] - b[c] * fy[c]) / det
                cy[c] = cy[c] - (a[c] * fy[c] - b[c] * fx[c]) / det
    return cx, cy


_RO_F1 = types.Array(types.float64, 1, "A", readonly=True)
_RO_F2 = types.Array(types.float64, 2, "A", readonly=True)
_RO_I1 = types.Array(types.int64, 1, "A", readonly=True)
_KERNEL_SIG = types.Tuple((
    types.float64[:, ::1], types.float64[:, :, ::1], types.float64[:, ::1], types.int64[::1],
    types.int64[::1], types.int64, types.int64, types.int64, types.int64, types.int64,
))(
    _RO_F1, _RO_F1, _RO_F1, _RO_F2, _RO_F1, types.Array(types.int8, 1, "A", readonly=True),
    _RO_F1, _RO_F2, _RO_I1, _RO_I1, types.boolean,
)  # fmt: skip


@jit(signature_or_function=_KERNEL_SIG)
def detect_kernel(r, th, pose, cov, prm, code, grid, parts, subsets, given, use_given):
    """The whole detector on one scan (see the module docstring), compiled.

    Args:
        r, th: (n,) ranges (m) and finite beam angles (rad).
        pose, cov: (3,) finite believed pose, (3, 3) finite covariance.
        prm: ``DetectorConfig._params``.
        code, grid, parts, subsets: :meth:`StaticMap.filter_arrays` (unused without a map).
        given: with ``use_given``, the DBSCAN labels of the points off the map, in order.

    Returns:
        ``(z, R, points, labels, sizes, n_invalid, n_no_return, n_rejected, n_static,
        status)``, :class:`Detections`' fields in order, then ``status``: OK, or (labels
        needed from outside: the "sklearn" backend or the fast kernel deferring to it) not OK
        with only ``points`` and ``labels`` (STATIC or -1) filled in.
    """
    rm = prm[0]
    eps = prm[1]
    min_samples = np.int64(prm[2])
    max_extent = prm[3]
    vr = prm[4]
    bearing_std = prm[5]
    s = prm[6]
    f2 = prm[7]
    margin = prm[8]
    radius = prm[9]
    n = len(r)
    n_valid = 0
    n_no_return = 0
    for i in range(n):
        v = r[i]
        if v > 0.0 and v < rm:  # NaN and +-inf fail one of the two
            n_valid += 1
        elif v >= rm and v != math.inf:
            n_no_return += 1
    n_invalid = n - n_no_return - n_valid
    # per valid point, one work array: x, y, range, cos, sin (rows)
    work = np.empty((5, n_valid))
    px = work[0]
    py = work[1]
    rv = work[2]
    ca = work[3]
    sa = work[4]
    points = np.empty((n_valid, 2))
    k = 0
    for i in range(n):
        v = r[i]
        if v > 0.0 and v < rm:
            a = th[i] + pose[2]
            c = math.cos(a)
            sn = math.sin(a)
            x = v * c + pose[0]
            y = v * sn + pose[1]
            px[k] = x
            py[k] = y
            points[k, 0] = x
            points[k, 1] = y
            rv[k] = v
            ca[k] = c
            sa[k] = sn
            k += 1

    labels = np.full(n_valid, -1, np.int64)
    n_static = 0
    if prm[11] != 0.0:
        static = on_structure_kernel(px, py, margin, code, grid, parts, subsets)
        for i in range(n_valid):
            if static[i]:
                labels[i] = STATIC
                n_static += 1
    n_free = n_valid - n_static
    if n_free and use_given:
        _scatter_free(labels, given)
    elif n_free and prm[10] != 0.0:
        return (np.zeros((0, 2)), np.zeros((0, 2, 2)), points, labels, np.zeros(0, np.int64),
                n_invalid, n_no_return, 0, n_static, 1)  # fmt: skip
    elif n_free:
        if n_static:
            free = np.empty((2, n_free))
            k = 0
            for i in range(n_valid):
                if labels[i] != STATIC:
                    free[0, k] = px[i]
                    free[1, k] = py[i]
                    k += 1
            fx = free[0]
            fy = free[1]
        else:
            fx = px
            fy = py
        flab, status = labels_kernel(fx, fy, eps, min_samples, AUTO)
        if status != OK:
            return (np.zeros((0, 2)), np.zeros((0, 2, 2)), points, labels,
                    np.zeros(0, np.int64), n_invalid, n_no_return, 0, n_static, status)  # fmt: skip
        if n_static:
            _scatter_free(labels, flab)
        else:
            labels = flab
    n_clusters = 0
    for i in range(n_valid):
        n_clusters = max(n_clusters, labels[i] + 1)
    if n_clusters == 0:
        return (np.zeros((0, 2)), np.zeros((0, 2, 2)), points, labels, np.zeros(0, np.int64),
                n_invalid, n_no_return, 0, n_static, OK)  # fmt: skip

    # per-cluster moments, summed in point order (rows of one array): count, mean x, mean y,
    # the spread's xx, xy, yy and the sensor term's xx, xy, yy
    mom = np.zeros((9, n_clusters))
    cnt = mom[0]
    mx = mom[1]
    my = mom[2]
    cxx = mom[3]
    cxy = mom[4]
    cyy = mom[5]
    sxx = mom[6]
    sxy = mom[7]
    syy = mom[8]
    for i in range(n_valid):
        c = labels[i]
        if c >= 0:
            cnt[c] += 1.0
            mx[c] += px[i]
            my[c] += py[i]
    for c in range(n_clusters):
        mx[c] /= cnt[c]
        my[c] /= cnt[c]
    new = np.zeros(n_clusters, np.int64)  # 1: oversize; then the kept clusters' new numbers
    for i in range(n_valid):
        c = labels[i]
        if c < 0:
            continue
        dx = px[i] - mx[c]
        dy = py[i] - my[c]
        dxx = dx * dx
        dyy = dy * dy
        # a cluster is kept when its extent 2 sqrt(max d2) <= max_extent
        if math.sqrt(dxx + dyy) * 2.0 > max_extent:
            new[c] = 1
        cxx[c] += dxx
        cxy[c] += dx * dy
        cyy[c] += dyy
        cc = ca[i]
        ss = sa[i]
        vb = rv[i] * bearing_std
        vb = vb * vb
        sxx[c] += vr * cc * cc + vb * ss * ss
        sxy[c] += (vr - vb) * cc * ss
        syy[c] += vr * ss * ss + vb * cc * cc
    if radius > 0.0:
        zx, zy = _circle_centres(px, py, labels, n_clusters, mx, my, pose, radius)
    else:
        zx, zy = mx, my

    n_kept = 0  # kept clusters renumbered in order
    for c in range(n_clusters):
        if new[c]:
            new[c] = OVERSIZE
        else:
            new[c] = n_kept
            n_kept += 1
    if n_kept < n_clusters:
        for i in range(n_valid):
            if labels[i] >= 0:
                labels[i] = new[labels[i]]
    z = np.empty((n_kept, 2))
    R = np.empty((n_kept, 2, 2))
    sizes = np.empty(n_kept, np.int64)
    for c in range(n_clusters):
        q = new[c]
        if q < 0:
            continue
        n1 = cnt[c]
        n2 = n1 * n1
        # pose term (J Sigma) J^T with J = [[1, 0, j0], [0, 1, j1]]
        j0 = -(zy[c] - pose[1])
        j1 = zx[c] - pose[0]
        m00 = fma(j0, cov[2, 0], cov[0, 0])
        m01 = fma(j0, cov[2, 1], cov[0, 1])
        m02 = fma(j0, cov[2, 2], cov[0, 2])
        m10 = fma(j1, cov[2, 0], cov[1, 0])
        m11 = fma(j1, cov[2, 1], cov[1, 1])
        m12 = fma(j1, cov[2, 2], cov[1, 2])
        off = sxy[c] / n2 + s * (cxy[c] / n1)
        r01 = fma(m02, j1, m01) + off
        r10 = fma(m12, j0, m10) + off
        R[q, 0, 0] = fma(m02, j0, m00) + (sxx[c] / n2 + s * (cxx[c] / n1) + f2)
        R[q, 1, 1] = fma(m12, j1, m11) + (syy[c] / n2 + s * (cyy[c] / n1) + f2)
        R[q, 0, 1] = R[q, 1, 0] = 0.5 * (r01 + r10)
        z[q, 0] = zx[c]
        z[q, 1] = zy[c]
        sizes[q] = np.int64(n1)
    return (z, R, points, labels, sizes, n_invalid, n_no_return, n_clusters - n_kept, n_static,
            OK)  # fmt: skip
