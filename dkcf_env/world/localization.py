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

One period of the filter (encoders, arc, EKF prediction, fix) is a compiled kernel on the
localizer's state array: ~150 float operations, for which Python's per-operation cost would
dominate. The random draws stay in Python (numpy Generators), in chunks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackers.numerics.angles import wrap_exact, wrap_exact_jit
from trackers.numerics.checks import is_real
from trackers.numerics.jit import jit

__all__ = ["FixRegion", "LocalizationSpec", "Localizer"]


def _finite_nonneg(name: str, value: float) -> None:
    if not is_real(value):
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
            if not is_real(v) or math.isnan(v):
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


STEP_CHUNK = 256
"""Control periods of encoder/slip noise drawn from the generator at a time."""
FIX_CHUNK = 64
"""Map-matching fixes' noise drawn from the generator at a time."""

# Layout of a Localizer's state array: belief [x, y, yaw, P (3x3 row-major), v, omega] (the 14
# floats of Localizer.belief), the fix phase, the counters and the next fix-noise row.
_X, _Y, _TH, _P, _V, _W, _PHASE, _STEPS, _FIXES, _SLIPS, _KF = 0, 1, 2, 3, 12, 13, 14, 15, 16, 17, 18
_STATE_SIZE = 19
# Layout of its constants: wheel radius, wheel base, encoder noise^2, encoder floor^2, slip std,
# fix rate, fix std (3), then the dt-dependent slip probability and reading variance factor.
_C_R, _C_B, _C_EN2, _C_FL2, _C_SLIP, _C_RATE, _C_FIX, _C_PSLIP, _C_K2 = 0, 1, 2, 3, 4, 5, 6, 9, 10


@jit(inline="always")
def _mul(a, b):
    """Row-major 3x3 product ``a @ b`` of 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
            a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
            a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
            a20 * b02 + a21 * b12 + a22 * b22)


@jit(inline="always")
def _mul_t(a, b):
    """Row-major 3x3 product ``a @ b.T`` of 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (a00 * b00 + a01 * b01 + a02 * b02, a00 * b10 + a01 * b11 + a02 * b12,
            a00 * b20 + a01 * b21 + a02 * b22,
            a10 * b00 + a11 * b01 + a12 * b02, a10 * b10 + a11 * b11 + a12 * b12,
            a10 * b20 + a11 * b21 + a12 * b22,
            a20 * b00 + a21 * b01 + a22 * b02, a20 * b10 + a21 * b11 + a22 * b12,
            a20 * b20 + a21 * b21 + a22 * b22)


@jit
def _set_cov(s, p00, p01, p02, p11, p12, p22):
    s[_P], s[_P + 1], s[_P + 2] = p00, p01, p02
    s[_P + 3], s[_P + 4], s[_P + 5] = p01, p11, p12
    s[_P + 6], s[_P + 7], s[_P + 8] = p02, p12, p22


@jit
def _fix(s, c, gf, tx, ty, tyaw, scale):
    """EKF update of state ``s`` with an absolute pose measurement of std ``scale * fix_std``
    (H = I, innovation yaw wrapped), Joseph form; the noise is row ``s[_KF]`` of ``gf``."""
    kf = int(s[_KF])
    s[_KF] = kf + 1
    n0, n1, n2 = gf[kf, 0], gf[kf, 1], gf[kf, 2]
    s0, s1, s2 = c[_C_FIX] * scale, c[_C_FIX + 1] * scale, c[_C_FIX + 2] * scale
    x, y, th = s[_X], s[_Y], s[_TH]
    y0 = tx + s0 * n0 - x
    y1 = ty + s1 * n1 - y
    y2 = wrap_exact_jit(tyaw + s2 * n2 - th)
    r0, r1, r2 = s0 * s0, s1 * s1, s2 * s2
    p00, p01, p02, p11, p12, p22 = s[_P], s[_P + 1], s[_P + 2], s[_P + 4], s[_P + 5], s[_P + 8]
    P = (p00, p01, p02, p01, p11, p12, p02, p12, p22)
    # S^-1 by cofactors (S = P + R symmetric positive definite)
    s00, s11, s22 = p00 + r0, p11 + r1, p22 + r2
    c00, c01, c02 = s11 * s22 - p12 * p12, p02 * p12 - p01 * s22, p01 * p12 - p02 * s11
    c11, c12, c22 = s00 * s22 - p02 * p02, p01 * p02 - s00 * p12, s00 * s11 - p01 * p01
    inv = 1.0 / (s00 * c00 + p01 * c01 + p02 * c02)
    c00, c01, c02, c11, c12, c22 = c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv
    K = _mul(P, (c00, c01, c02, c01, c11, c12, c02, c12, c22))  # P S^-1
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = K
    s[_X] = x + (k00 * y0 + k01 * y1 + k02 * y2)
    s[_Y] = y + (k10 * y0 + k11 * y1 + k12 * y2)
    s[_TH] = wrap_exact_jit(th + (k20 * y0 + k21 * y1 + k22 * y2))
    A = (1.0 - k00, -k01, -k02, -k10, 1.0 - k11, -k12, -k20, -k21, 1.0 - k22)  # I - K
    KR = (k00 * r0, k01 * r1, k02 * r2, k10 * r0, k11 * r1, k12 * r2,
          k20 * r0, k21 * r1, k22 * r2)
    j0, j1, j2, j3, j4, j5, j6, j7, j8 = _mul_t(_mul(A, P), A)  # Joseph form: PSD
    e0, e1, e2, e3, e4, e5, e6, e7, e8 = _mul_t(KR, K)
    _set_cov(s, j0 + e0, 0.5 * ((j1 + e1) + (j3 + e3)), 0.5 * ((j2 + e2) + (j6 + e6)), j4 + e4,
             0.5 * ((j5 + e5) + (j7 + e7)), j8 + e8)
    s[_FIXES] += 1.0


@jit
def _period(s, c, regions, noise, k, gf, tl, tr, tx, ty, tyaw, dt):
    """One period of the filter on state ``s`` (constants ``c``, fix regions (R, 6)
    [xmin, xmax, ymin, ymax, rate_scale, std_scale]) with noise row ``k`` of ``noise``
    (STEP_CHUNK, 6) [2 uniforms, 4 normals] and the fix noise ``gf``.

    Returns 0.0, or the fix scale (> 0) of a fix that is due but finds ``gf`` used up: the
    caller draws a new chunk and applies it with :func:`_fix` (the generator's order)."""
    en2, fl2, p_slip, k2 = c[_C_EN2], c[_C_FL2], c[_C_PSLIP], c[_C_K2]
    u0, u1 = noise[k, 0], noise[k, 1]
    g0, g1, g2, g3 = noise[k, 2], noise[k, 3], noise[k, 4], noise[k, 5]
    # --- encoders: true increment + random-walk noise + slip events
    ml = tl + math.sqrt(en2 * abs(tl) + fl2) * g0
    mr = tr + math.sqrt(en2 * abs(tr) + fl2) * g1
    if u0 < p_slip:
        ml += c[_C_SLIP] * g2 * tl
        s[_SLIPS] += 1.0
    if u1 < p_slip:
        mr += c[_C_SLIP] * g3 * tr
        s[_SLIPS] += 1.0
    # Filter's variance of each reading: encoder + slip mixture + unmodelled physical slip.
    vl = en2 * abs(ml) + fl2 + k2 * ml * ml
    vr = en2 * abs(mr) + fl2 + k2 * mr * mr

    # --- odometry: exact arc
    r, b = c[_C_R], c[_C_B]
    ds = 0.5 * r * (ml + mr)
    dth = r * (mr - ml) / b
    s[_V] = ds / dt
    s[_W] = dth / dt
    h = 0.5 * dth
    if abs(h) < 1e-4:
        kk = 1.0 - h * h / 6.0
        dk = -h / 6.0  # d sinc(dth/2) / d dth, series
    else:
        sh, ch = math.sin(h), math.cos(h)
        kk = sh / h
        dk = 0.5 * (h * ch - sh) / (h * h)
    th = s[_TH]
    a = th + h
    ca, sa = math.cos(a), math.sin(a)
    chord = ds * kk
    dx, dy = chord * ca, chord * sa
    s[_X] += dx
    s[_Y] += dy
    s[_TH] = wrap_exact_jit(th + dth)

    # --- EKF prediction. d(dx, dy, dth)/d(ds, dth):
    j0s, j0t = kk * ca, ds * dk * ca - 0.5 * dy
    j1s, j1t = kk * sa, ds * dk * sa + 0.5 * dx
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
    P00, P01, p0, P11, p1, p2 = s[_P], s[_P + 1], s[_P + 2], s[_P + 4], s[_P + 5], s[_P + 8]
    _set_cov(s,
             P00 - 2.0 * dy * p0 + dy * dy * p2 + q00,
             P01 + dx * p0 - dy * p1 - dx * dy * p2 + q01,
             p0 - dy * p2 + q02,
             P11 + 2.0 * dx * p1 + dx * dx * p2 + q11,
             p1 + dx * p2 + q12,
             p2 + q22)
    s[_STEPS] += 1.0

    # --- map matching (region looked up at the true position; first match applies)
    pending = 0.0
    if c[_C_RATE] > 0.0:
        rate_scale, std_scale = 1.0, 1.0
        for i in range(regions.shape[0]):
            if (regions[i, 0] <= tx < regions[i, 1]
                    and regions[i, 2] <= ty < regions[i, 3]):
                rate_scale, std_scale = regions[i, 4], regions[i, 5]
                break
        if rate_scale > 0.0:
            s[_PHASE] += c[_C_RATE] * rate_scale * dt
            if s[_PHASE] >= 1.0:
                n = math.floor(s[_PHASE])
                s[_PHASE] -= n
                scale = std_scale / math.sqrt(n)
                if int(s[_KF]) < gf.shape[0]:
                    _fix(s, c, gf, tx, ty, tyaw, scale)
                else:
                    pending = scale
    return pending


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

    Random stream: at construction 3 normals (initial belief error) and 1 uniform (fix phase);
    then per-period noise ``STEP_CHUNK`` periods at a time (that many rows of 2 uniforms, then
    of 4 normals) and fix noise ``FIX_CHUNK`` fixes at a time (rows of 3 normals), each chunk
    drawn when the previous one is used up. The estimate is thus a deterministic function of
    the generator's state at construction and of the inputs.

    The state is one float64 array (belief, fix phase, counters) that a compiled kernel
    advances each period (see the module docstring).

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
            if not is_real(v) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        p0 = self._vector("initial_pose", initial_pose, 3)
        self._spec = spec
        self._rng = rng
        self._regions = np.array([(r.xmin, r.xmax, r.ymin, r.ymax, r.rate_scale, r.std_scale)
                                  for r in spec.fix_regions], dtype=float).reshape(-1, 6)
        self._c = np.array([wheel_radius, wheel_base, spec.encoder_noise ** 2,
                            spec.encoder_floor ** 2, spec.slip_std, spec.fix_rate,
                            *spec.fix_std, 0.0, 0.0], dtype=float)
        self._dt = math.nan  # the dt of the per-period constants in _c
        init_std = np.array(spec.initial_std, dtype=float)
        e0 = init_std * rng.standard_normal(3)
        s = self._s = np.zeros(_STATE_SIZE)
        s[_X] = float(p0[0] + e0[0])
        s[_Y] = float(p0[1] + e0[1])
        s[_TH] = wrap_exact(float(p0[2] + e0[2]))
        v0, v1, v2 = (init_std**2).tolist()
        _set_cov(s, v0, 0.0, 0.0, v1, 0.0, v2)
        s[_PHASE] = float(rng.random())
        s[_KF] = FIX_CHUNK  # no fix noise drawn yet
        self._belief = s[:_PHASE]  # view: [x, y, yaw, P (9), v, omega]
        self._t: float | None = None
        self._noise = np.empty((STEP_CHUNK, 6))  # per period: 2 uniforms, 4 normals
        self._k = STEP_CHUNK  # next row of _noise (none drawn yet)
        self._gf = np.empty((FIX_CHUNK, 3))  # fix normals

    @staticmethod
    def _vector(name: str, value: np.ndarray, n: int) -> np.ndarray:
        a = np.asarray(value, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite, got {a.tolist()}")
        return a

    @staticmethod
    def _floats(name: str, value: np.ndarray, n: int) -> list[float]:
        """``value`` (n,) as a list of finite Python floats, else ValueError naming ``name``.
        A float ndarray of the right shape (what the env passes) takes the cheap path."""
        if type(value) is np.ndarray and value.shape == (n,) and value.dtype.kind == "f":
            out = value.tolist()
            for v in out:
                if not math.isfinite(v):
                    raise ValueError(f"{name} must be finite, got {out}")
            return out
        return Localizer._vector(name, value, n).tolist()

    # ------------------------------------------------------------------ properties
    @property
    def spec(self) -> LocalizationSpec:
        return self._spec

    @property
    def pose(self) -> np.ndarray:
        """Believed pose (3,) [x m, y m, yaw rad in (-pi, pi]] in the map frame (a copy)."""
        return self._s[_X:_P].copy()

    @property
    def cov(self) -> np.ndarray:
        """Covariance (3, 3) of the believed pose, symmetric PSD (a copy)."""
        return self._s[_P:_V].reshape(3, 3).copy()

    @property
    def odom(self) -> np.ndarray:
        """Measured [v m/s, omega rad/s] over the last period (from the noisy encoders)."""
        return self._s[_V:_PHASE].copy()

    def belief(self) -> tuple[float, ...]:
        """Everything the observation needs as 14 floats: pose [x, y, yaw], the covariance
        row-major (9) and odom [v, omega] (same values as :attr:`pose`, :attr:`cov`,
        :attr:`odom`, without building three arrays)."""
        return tuple(self._belief.tolist())

    @property
    def belief_view(self) -> np.ndarray:
        """The 14 floats of :meth:`belief` as a read-only float64 view of the internal state
        (it changes with the next :meth:`step`; for compiled consumers such as the env)."""
        v = self._belief.view()
        v.setflags(write=False)
        return v

    @property
    def t(self) -> float | None:
        """Time of the last :meth:`step`, None before the first."""
        return self._t

    @property
    def stats(self) -> dict[str, int]:
        """Counters: steps, fixes (fix updates applied), slip_events (injected, both wheels)."""
        s = self._s
        return {"steps": int(s[_STEPS]), "fixes": int(s[_FIXES]), "slip_events": int(s[_SLIPS])}

    def fix_conditions(self, x: float, y: float) -> tuple[float, float]:
        """(rate_scale, std_scale) of map matching at the world point (x, y)."""
        for xmin, xmax, ymin, ymax, rate_scale, std_scale in self._regions.tolist():
            if xmin <= x < xmax and ymin <= y < ymax:
                return rate_scale, std_scale
        return 1.0, 1.0

    # ------------------------------------------------------------------ update
    def step(self, wheel_dphi: np.ndarray, true_pose: np.ndarray, t: float, dt: float) -> None:
        """Advance the estimate over one period of length ``dt`` ending at time ``t`` (s).

        ``wheel_dphi`` (2,) are the TRUE wheel rotation increments [left, right] in rad over the
        period; ``true_pose`` (3,) the true [x, y, yaw] at ``t`` (used only to generate the
        map-matching fix and to look up its region). ``t`` must not decrease between calls.
        Bad input raises ValueError before any state changes.
        """
        tl, tr = self._floats("wheel_dphi", wheel_dphi, 2)
        tx, ty, tyaw = self._floats("true_pose", true_pose, 3)
        if not (type(t) is float or is_real(t)) or not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._t is not None and t < self._t:
            raise ValueError(f"t must not decrease, got t={t!r} after {self._t!r}")
        if not (type(dt) is float or is_real(dt)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        self.step_trusted(tl, tr, tx, ty, tyaw, float(t), float(dt))

    def step_trusted(self, tl: float, tr: float, tx: float, ty: float, tyaw: float, t: float,
                       dt: float) -> None:
        """:meth:`step` for a trusted caller (the env) that passes finite floats: wheel
        increments ``tl``, ``tr`` (rad), true pose ``tx``, ``ty``, ``tyaw``, ``t`` not before
        the last step and ``dt > 0``; nothing is checked."""
        if dt != self._dt:
            spec = self._spec
            p_slip = -math.expm1(-spec.slip_rate * dt)
            # Filter's variance factor of each reading: slip mixture + unmodelled physical slip.
            self._c[_C_PSLIP] = p_slip
            self._c[_C_K2] = p_slip * spec.slip_std**2 + spec.unmodelled_slip**2
            self._dt = dt
        k = self._k
        if k >= STEP_CHUNK:
            rng = self._rng
            self._noise[:, :2] = rng.random((STEP_CHUNK, 2))
            self._noise[:, 2:] = rng.standard_normal((STEP_CHUNK, 4))
            k = 0
        self._k = k + 1
        scale = _period(self._s, self._c, self._regions, self._noise, k, self._gf, tl, tr, tx,
                        ty, tyaw, dt)
        if scale > 0.0:  # a fix is due and its noise chunk is used up
            self._gf[:] = self._rng.standard_normal((FIX_CHUNK, 3))
            self._s[_KF] = 0.0
            _fix(self._s, self._c, self._gf, tx, ty, tyaw, scale)
        self._t = t
