"""Robot localization: noisy wheel odometry fused with map-matching pose fixes by an EKF.

What is simulated (all in simulated time, drawn from the ``np.random.Generator`` passed in):

* **Encoders.** Each control period the env hands the TRUE rotation increment of each wheel
  (rad, read from the MuJoCo hinge ``qpos``). The reading of wheel ``j`` is
  ``dphi_j + sqrt(encoder_noise**2 * |dphi_j| + encoder_floor**2) * N(0, 1)``:
  a random walk in wheel angle whose variance grows with the rotation (independent of how the
  motion is cut into periods) plus a small per-reading floor (quantisation).
* **Slip events.** Per wheel, a Poisson process with rate ``slip_rate`` (events/s): in a period
  with an event the reading is further off by ``slip_std * N(0, 1) * dphi_j`` (the wheel
  skidded or spun by that fraction of its rotation).
* **Map matching.** Absolute pose fixes ``true_pose + N(0, diag(fix_std**2))`` at ``fix_rate``
  Hz (deterministic schedule, see :class:`Localizer`). Inside a :class:`FixRegion` the rate is
  multiplied by ``rate_scale`` (0 = no fixes at all, a poorly mapped area) and the std by
  ``std_scale``. The region is looked up at the robot's TRUE position (map quality is a
  property of the place).

The EKF models every one of these sources, so its covariance is honest (NEES consistent):
encoder variance as above, slip as its mixture variance ``p_slip * slip_std**2 * dphi**2``
(``p_slip = 1 - exp(-slip_rate * dt)``), and additionally ``unmodelled_slip**2 * dphi**2`` per
wheel for physical slip in MuJoCo that the localizer does not inject but that makes the true
(MuJoCo) motion differ from the ideal rolling of the wheels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FixRegion", "LocalizationSpec", "Localizer", "wrap_angle"]


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)


def _finite_nonneg(name: str, value: float) -> None:
    if not _is_real(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


def _triple(name: str, value: tuple[float, float, float], *, positive: bool = False) -> None:
    try:
        vals = tuple(value)
    except TypeError:
        raise ValueError(f"{name} must be a tuple (x, y, yaw), got {value!r}") from None
    if len(vals) != 3:
        raise ValueError(f"{name} must have 3 entries (x, y, yaw), got {value!r}")
    for k, v in zip(("x", "y", "yaw"), vals):
        _finite_nonneg(f"{name}[{k}]", v)
        if positive and v <= 0:
            raise ValueError(f"{name}[{k}] must be > 0, got {v!r}")


@dataclass(frozen=True)
class FixRegion:
    """An axis-aligned part of the arena (world frame, m) where map-matching fixes are degraded.

    Bounds may be infinite (e.g. a half-plane). A position ``(x, y)`` is inside when
    ``xmin <= x < xmax and ymin <= y < ymax``. Where regions overlap, the first one listed in
    :attr:`LocalizationSpec.fix_regions` applies.
    """

    xmin: float
    ymin: float
    xmax: float
    ymax: float
    rate_scale: float = 0.0
    """Multiplies the fix rate inside the region; 0 means no fixes at all (unmapped area)."""
    std_scale: float = 1.0
    """Multiplies every fix std inside the region (> 0)."""

    def __post_init__(self) -> None:
        for name in ("xmin", "ymin", "xmax", "ymax"):
            v = getattr(self, name)
            if not _is_real(v) or math.isnan(v):
                raise ValueError(f"FixRegion.{name} must be a number (inf allowed), got {v!r}")
        if not self.xmin < self.xmax:
            raise ValueError(f"FixRegion.xmin must be < xmax, got xmin={self.xmin!r}, "
                             f"xmax={self.xmax!r}")
        if not self.ymin < self.ymax:
            raise ValueError(f"FixRegion.ymin must be < ymax, got ymin={self.ymin!r}, "
                             f"ymax={self.ymax!r}")
        _finite_nonneg("FixRegion.rate_scale", self.rate_scale)
        _finite_nonneg("FixRegion.std_scale", self.std_scale)
        if self.std_scale <= 0:
            raise ValueError(f"FixRegion.std_scale must be > 0, got {self.std_scale!r}")

    def contains(self, x: float, y: float) -> bool:
        """True when the world point (x, y) in m lies inside the region."""
        return self.xmin <= x < self.xmax and self.ymin <= y < self.ymax


@dataclass(frozen=True)
class LocalizationSpec:
    """How well one robot knows where it is. Defaults are the low-uncertainty robot
    (== :meth:`accurate`); :meth:`drifting` is the paper's high-uncertainty robot."""

    encoder_noise: float = 0.01
    """Encoder random-walk density, rad / sqrt(rad): reading variance grows by
    ``encoder_noise**2`` per rad of wheel rotation."""
    encoder_floor: float = 2e-4
    """Per-reading encoder noise std in rad (quantisation), independent of the motion."""
    slip_rate: float = 0.05
    """Slip events per second per wheel (Poisson)."""
    slip_std: float = 0.1
    """Std of the reading error during a slip event, as a fraction of that period's rotation."""
    unmodelled_slip: float = 0.04
    """Std, as a fraction of each wheel's rotation, of physical slip in MuJoCo (not injected,
    only added to the EKF's noise so the env-level error is covered). 0 for ideal kinematics.
    Measured on the paper scene: the chassis turns ~0.994x and drives ~0.998x what its wheel
    rotations predict; 0.04 brings the env-level pose NEES of both presets to ~2.6-2.8 (3 dof)."""
    fix_rate: float = 2.0
    """Map-matching fixes per second (0 = pure dead reckoning)."""
    fix_std: tuple[float, float, float] = (0.03, 0.03, 0.01)
    """Std of a fix in (x m, y m, yaw rad), each > 0."""
    fix_regions: tuple[FixRegion, ...] = ()
    """Parts of the arena where fixes are rarer/noisier or absent (first match applies).
    A list is accepted and stored as a tuple."""
    initial_std: tuple[float, float, float] = (0.01, 0.01, 0.005)
    """Std (x m, y m, yaw rad) of the initial belief error; the initial belief is the true start
    pose plus this noise and the initial covariance is diag(initial_std**2). Zeros allowed."""

    def __post_init__(self) -> None:
        for name in ("encoder_noise", "encoder_floor", "slip_rate", "slip_std",
                     "unmodelled_slip", "fix_rate"):
            _finite_nonneg(f"LocalizationSpec.{name}", getattr(self, name))
        _triple("LocalizationSpec.fix_std", self.fix_std, positive=True)
        _triple("LocalizationSpec.initial_std", self.initial_std)
        if not isinstance(self.fix_regions, (tuple, list)) or not all(
            isinstance(r, FixRegion) for r in self.fix_regions
        ):
            raise ValueError(
                f"LocalizationSpec.fix_regions must be a tuple of FixRegion, got "
                f"{self.fix_regions!r}"
            )
        object.__setattr__(self, "fix_regions", tuple(self.fix_regions))
        # Normalise to plain float tuples so equality/hash do not depend on the input type.
        object.__setattr__(self, "fix_std", tuple(float(v) for v in self.fix_std))
        object.__setattr__(self, "initial_std", tuple(float(v) for v in self.initial_std))

    @classmethod
    def accurate(cls) -> LocalizationSpec:
        """Low uncertainty: good encoders, rare slip, 2 Hz fixes of 3 cm / 0.01 rad everywhere."""
        return cls()

    @classmethod
    def drifting(cls, fix_regions: tuple[FixRegion, ...] | None = None) -> LocalizationSpec:
        """High uncertainty (the paper's drifting robot): 5x encoder noise, frequent slip,
        sparse noisy fixes (0.5 Hz, 15 cm / 0.05 rad) and poorly mapped regions.

        ``fix_regions`` defaults to an arena centred on the world origin: no fixes in the
        quadrant x >= 0, y >= 0, and fixes at half rate and twice the std in x < 0, y < 0.
        A scenario with another layout passes its own regions.
        """
        if fix_regions is None:
            inf = math.inf
            fix_regions = (
                FixRegion(0.0, 0.0, inf, inf, rate_scale=0.0, std_scale=1.0),
                FixRegion(-inf, -inf, 0.0, 0.0, rate_scale=0.5, std_scale=2.0),
            )
        return cls(
            encoder_noise=0.05,
            encoder_floor=5e-4,
            slip_rate=0.5,
            slip_std=0.3,
            unmodelled_slip=0.04,
            fix_rate=0.5,
            fix_std=(0.15, 0.15, 0.05),
            fix_regions=tuple(fix_regions),
            initial_std=(0.05, 0.05, 0.02),
        )


def wrap_angle(a: float) -> float:
    """Wrap an angle in rad to (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


class Localizer:
    """EKF pose estimate [x, y, yaw] of one differential-drive robot from noisy encoders and
    map-matching fixes.

    Motion model (exact for a constant-curvature arc over one period): with measured wheel
    increments ``dl, dr`` (rad), ``ds = R (dl + dr) / 2`` and ``dth = R (dr - dl) / B``, the pose
    moves by the chord ``ds * sinc(dth/2)`` in the direction ``yaw + dth/2``, and yaw by
    ``dth``. The EKF propagates ``P <- F P F^T + G diag(var_l, var_r) G^T`` with ``F`` and ``G``
    the Jacobians of that map w.r.t. pose and wheel increments.

    Fix schedule: a phase accumulator advances by ``fix_rate * rate_scale * dt`` each period and
    a fix is taken whenever it crosses an integer; it starts at a random phase in [0, 1) so that
    robots are not synchronised. ``n > 1`` fixes due in one period are fused as one fix with the
    mean of ``n`` independent noises (covariance ``R / n``).

    Args:
        spec: noise and fix model.
        wheel_radius: R in m (> 0).
        wheel_base: B, distance between the wheels in m (> 0).
        initial_pose: true start pose [x, y, yaw] (m, m, rad) in the world frame.
        rng: the localizer's own generator; every draw comes from it.
    """

    def __init__(
        self,
        spec: LocalizationSpec,
        wheel_radius: float,
        wheel_base: float,
        initial_pose: np.ndarray,
        rng: np.random.Generator,
    ) -> None:
        if not isinstance(spec, LocalizationSpec):
            raise TypeError(f"spec must be a LocalizationSpec, got {type(spec).__name__}")
        for name, v in (("wheel_radius", wheel_radius), ("wheel_base", wheel_base)):
            if not _is_real(v) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        p0 = self._vector("initial_pose", initial_pose, 3)
        self._spec = spec
        self._r = float(wheel_radius)
        self._b = float(wheel_base)
        self._rng = rng
        self._regions = spec.fix_regions
        self._fix_std = np.array(spec.fix_std, dtype=float)
        init_std = np.array(spec.initial_std, dtype=float)
        e0 = init_std * rng.standard_normal(3)
        self._x = float(p0[0] + e0[0])
        self._y = float(p0[1] + e0[1])
        self._th = wrap_angle(float(p0[2] + e0[2]))
        self._P = np.diag(init_std**2)
        self._odom = np.zeros(2)
        self._phase = float(rng.random())
        self._t: float | None = None
        self._stats = {"steps": 0, "fixes": 0, "slip_events": 0}

    @staticmethod
    def _vector(name: str, value: np.ndarray, n: int) -> np.ndarray:
        a = np.asarray(value, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite, got {a.tolist()}")
        return a

    # ------------------------------------------------------------------ properties
    @property
    def spec(self) -> LocalizationSpec:
        return self._spec

    @property
    def pose(self) -> np.ndarray:
        """Believed pose (3,) [x m, y m, yaw rad in (-pi, pi]] in the map frame (a copy)."""
        return np.array((self._x, self._y, self._th))

    @property
    def cov(self) -> np.ndarray:
        """Covariance (3, 3) of the believed pose, symmetric PSD (a copy)."""
        return self._P.copy()

    @property
    def odom(self) -> np.ndarray:
        """Measured [v m/s, omega rad/s] over the last period (from the noisy encoders)."""
        return self._odom.copy()

    @property
    def t(self) -> float | None:
        """Time of the last :meth:`step`, None before the first."""
        return self._t

    @property
    def stats(self) -> dict[str, int]:
        """Counters: steps, fixes (fix updates applied), slip_events (injected, both wheels)."""
        return dict(self._stats)

    def fix_conditions(self, x: float, y: float) -> tuple[float, float]:
        """(rate_scale, std_scale) of map matching at the world point (x, y)."""
        for reg in self._regions:
            if reg.xmin <= x < reg.xmax and reg.ymin <= y < reg.ymax:
                return reg.rate_scale, reg.std_scale
        return 1.0, 1.0

    # ------------------------------------------------------------------ update
    def step(self, wheel_dphi: np.ndarray, true_pose: np.ndarray, t: float, dt: float) -> None:
        """Advance the estimate over one period of length ``dt`` ending at time ``t`` (s).

        ``wheel_dphi`` (2,) are the TRUE wheel rotation increments [left, right] in rad over the
        period; ``true_pose`` (3,) the true [x, y, yaw] at ``t`` (used only to generate the
        map-matching fix and to look up its region). ``t`` must not decrease between calls.
        Bad input raises ValueError before any state changes.
        """
        w = self._vector("wheel_dphi", wheel_dphi, 2)
        tp = self._vector("true_pose", true_pose, 3)
        if not _is_real(t) or not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._t is not None and t < self._t:
            raise ValueError(f"t must not decrease, got t={t!r} after {self._t!r}")
        if not _is_real(dt) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        spec = self._spec
        rng = self._rng
        tl, tr = float(w[0]), float(w[1])

        # --- encoders: true increment + random-walk noise + slip events
        u = rng.random(2)
        g = rng.standard_normal(4)
        p_slip = -math.expm1(-spec.slip_rate * dt)
        en2, fl2 = spec.encoder_noise**2, spec.encoder_floor**2
        ml = tl + math.sqrt(en2 * abs(tl) + fl2) * g[0]
        mr = tr + math.sqrt(en2 * abs(tr) + fl2) * g[1]
        if u[0] < p_slip:
            ml += spec.slip_std * g[2] * tl
            self._stats["slip_events"] += 1
        if u[1] < p_slip:
            mr += spec.slip_std * g[3] * tr
            self._stats["slip_events"] += 1
        # Filter's variance of each reading: encoder + slip mixture + unmodelled physical slip.
        k2 = p_slip * spec.slip_std**2 + spec.unmodelled_slip**2
        vl = en2 * abs(ml) + fl2 + k2 * ml * ml
        vr = en2 * abs(mr) + fl2 + k2 * mr * mr

        # --- odometry: exact arc
        r, b = self._r, self._b
        ds = 0.5 * r * (ml + mr)
        dth = r * (mr - ml) / b
        self._odom[0] = ds / dt
        self._odom[1] = dth / dt
        h = 0.5 * dth
        if abs(h) < 1e-4:
            k = 1.0 - h * h / 6.0
            dk = -h / 6.0  # d sinc(dth/2) / d dth, series
        else:
            sh, ch = math.sin(h), math.cos(h)
            k = sh / h
            dk = 0.5 * (h * ch - sh) / (h * h)
        a = self._th + h
        ca, sa = math.cos(a), math.sin(a)
        chord = ds * k
        dx, dy = chord * ca, chord * sa
        self._x += dx
        self._y += dy
        self._th = wrap_angle(self._th + dth)

        # --- EKF prediction. d(dx, dy, dth)/d(ds, dth):
        j0s, j0t = k * ca, ds * dk * ca - 0.5 * dy
        j1s, j1t = k * sa, ds * dk * sa + 0.5 * dx
        # chain through (ds, dth) = M (dl, dr), M = [[r/2, r/2], [-r/b, r/b]]
        hr, rb = 0.5 * r, r / b
        g0l, g0r = hr * j0s - rb * j0t, hr * j0s + rb * j0t
        g1l, g1r = hr * j1s - rb * j1t, hr * j1s + rb * j1t
        g2l, g2r = -rb, rb
        q00 = g0l * g0l * vl + g0r * g0r * vr
        q01 = g0l * g1l * vl + g0r * g1r * vr
        q02 = g0l * g2l * vl + g0r * g2r * vr
        q11 = g1l * g1l * vl + g1r * g1r * vr
        q12 = g1l * g2l * vl + g1r * g2r * vr
        q22 = g2l * g2l * vl + g2r * g2r * vr
        # F = I + [(-dy, dx, 0)] in column 2 -> F P F^T = P + u p^T + p u^T + P22 u u^T
        P = self._P
        p0, p1, p2 = P[0, 2], P[1, 2], P[2, 2]
        P00 = P[0, 0] - 2.0 * dy * p0 + dy * dy * p2 + q00
        P01 = P[0, 1] + dx * p0 - dy * p1 - dx * dy * p2 + q01
        P02 = p0 - dy * p2 + q02
        P11 = P[1, 1] + 2.0 * dx * p1 + dx * dx * p2 + q11
        P12 = p1 + dx * p2 + q12
        P22 = p2 + q22
        self._P = np.array(((P00, P01, P02), (P01, P11, P12), (P02, P12, P22)))

        # --- map matching
        if spec.fix_rate > 0.0:
            rate_scale, std_scale = self.fix_conditions(float(tp[0]), float(tp[1]))
            if rate_scale > 0.0:
                self._phase += spec.fix_rate * rate_scale * dt
                if self._phase >= 1.0:
                    n = math.floor(self._phase)
                    self._phase -= n
                    self._fix(tp, self._fix_std * (std_scale / math.sqrt(n)))
        self._stats["steps"] += 1
        self._t = float(t)

    def _fix(self, true_pose: np.ndarray, std: np.ndarray) -> None:
        """EKF update with an absolute pose measurement (H = I, innovation yaw wrapped)."""
        z = true_pose + std * self._rng.standard_normal(3)
        y = np.array((z[0] - self._x, z[1] - self._y, wrap_angle(z[2] - self._th)))
        P = self._P
        R = np.diag(std * std)
        K = np.linalg.solve(P + R, P).T  # P S^-1 (P, S symmetric)
        dxv = K @ y
        self._x += float(dxv[0])
        self._y += float(dxv[1])
        self._th = wrap_angle(self._th + float(dxv[2]))
        A = np.eye(3) - K
        P = A @ P @ A.T + K @ R @ K.T  # Joseph form: stays symmetric PSD
        self._P = 0.5 * (P + P.T)
        self._stats["fixes"] += 1
