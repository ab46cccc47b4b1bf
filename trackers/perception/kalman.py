"""Batched constant-velocity Kalman filter: every track of one robot in one compiled call.

Model (the paper's, section "Dynamic Model and Kalman Filter"): state ``[x, vx, y, vy]``
(m, m/s), ``x(k+1) = F x(k) + w(k)`` with

    F = [[1, T, 0, 0],        H = [[1, 0, 0, 0],
         [0, 1, 0, 0],             [0, 0, 1, 0]]
         [0, 0, 1, T],
         [0, 0, 0, 1]]

Process noise: the *discrete white-noise acceleration* model. Over each period the
acceleration of each axis is a constant ``a ~ N(0, q)`` (``q`` = ``accel_var``, m^2/s^4),
independent between axes and periods, entering as ``w = G a`` with ``G = [T^2/2, T]^T``. Hence
``Q = q G G^T`` per axis,

    Q_axis = q [[T^4/4, T^3/2],
                [T^3/2, T^2  ]],

the same matrix as ``filterpy.common.Q_discrete_white_noise(dim=2, dt=T, var=q, block_size=2)``.

The update is the Joseph form ``P+ = (I - K H) P (I - K H)^T + K R K^T`` (as filterpy's
``KalmanFilter.update``), which keeps ``P`` symmetric positive definite under rounding; both
steps also re-symmetrise ``P`` so asymmetry cannot accumulate over long runs.

Compiled (numba, :mod:`trackers.numerics.jit`): a handful of tracks with 4x4 matrices is far too small
for numpy's per-call overhead. :func:`predict_track` and :func:`update_track` work in place on
one row of the state arrays and are called from the tracker's compiled step; :func:`predict`
and :func:`update` are their batched array versions. Every matrix product accumulates its
terms in ascending order with fused multiply-adds (:func:`fma`, correctly rounded on every
machine): that is the rounding of the BLAS matrix products of the earlier numpy version on
x86-64, so episodes stayed bit-identical, except for ~1 ulp in a prediction of a single track,
where numpy had used an unfused matrix-vector product.
"""

from __future__ import annotations

import numpy as np

from trackers.numerics.jit import fma, jit
from trackers.tracks import H

__all__ = [
    "H", "innovation", "predict", "predict_track",
    "process_noise", "transition", "update", "update_track",
]

def transition(dt: float) -> np.ndarray:
    """(4, 4) state transition ``F`` of the CV model for a period of ``dt`` seconds."""
    F = np.eye(4)
    F[0, 1] = F[2, 3] = dt
    return F


def process_noise(dt: float, accel_var: float) -> np.ndarray:
    """(4, 4) discrete white-noise acceleration covariance ``Q`` (see module docstring).

    Args:
        dt: period in seconds (>= 0).
        accel_var: variance ``q`` of the piecewise-constant acceleration per axis, m^2/s^4.
    """
    t2 = dt * dt
    block = accel_var * np.array([[t2 * t2 / 4.0, t2 * dt / 2.0], [t2 * dt / 2.0, t2]])
    Q = np.zeros((4, 4))
    Q[:2, :2] = block
    Q[2:, 2:] = block
    return Q


@jit
def _mat_mul_t(A, B, out, transpose_b):
    """``out = A @ B`` (or ``A @ B^T``) for small 2-D arrays, terms summed in ascending order
    with fused multiply-adds."""
    for r in range(out.shape[0]):
        for c in range(out.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc = fma(A[r, k], B[c, k] if transpose_b else B[k, c], acc)
            out[r, c] = acc


@jit
def predict_track(x, P, i, F, Q, work) -> None:
    """In place on row ``i``: ``x[i] = F x[i]``, ``P[i] = sym(F P[i] F^T) + Q``.

    ``x (n, 4)``, ``P (n, 4, 4)``, ``F``, ``Q (4, 4)`` float64; ``work`` a (4, 4) scratch array.
    """
    x0, x1, x2, x3 = x[i, 0], x[i, 1], x[i, 2], x[i, 3]
    for r in range(4):
        acc = fma(x0, F[r, 0], 0.0)
        acc = fma(x1, F[r, 1], acc)
        acc = fma(x2, F[r, 2], acc)
        x[i, r] = fma(x3, F[r, 3], acc)
    Pi = P[i]
    _mat_mul_t(F, Pi, work, False)  # F P
    _mat_mul_t(work, F, Pi, True)  # (F P) F^T
    for r in range(4):
        Pi[r, r] = Pi[r, r] + Q[r, r]  # (2 p) / 2 == p exactly
        for c in range(r + 1, 4):
            v = (Pi[r, c] + Pi[c, r]) * 0.5
            Pi[r, c] = v + Q[r, c]
            Pi[c, r] = v + Q[c, r]


@jit
def update_track(x, P, i, z, R, j, work) -> None:
    """In place on row ``i``: Joseph-form update of ``x[i]``, ``P[i]`` with measurement
    ``z[j] (2,)``, ``R[j] (2, 2)``; ``work`` a (4, 4) scratch array.

    ``S = H P H^T + R`` is inverted in closed form, so a singular ``S`` gives non-finite output.
    """
    Pi = P[i]
    Rj = R[j]
    s00 = Pi[0, 0] + Rj[0, 0]
    s01 = Pi[0, 2] + Rj[0, 1]
    s10 = Pi[2, 0] + Rj[1, 0]
    s11 = Pi[2, 2] + Rj[1, 1]
    det = s00 * s11 - s01 * s10
    # K = P H^T adj(S) / det, adj(S) = [[s11, -s10], [-s01, s00]] (S reversed times ADJ_SIGN)
    K = np.empty((4, 2))
    for r in range(4):
        p0 = Pi[r, 0]
        p2 = Pi[r, 2]
        K[r, 0] = fma(p2, -s01, fma(p0, s11, 0.0)) / det
        K[r, 1] = fma(p2, s00, fma(p0, -s10, 0.0)) / det
    y0 = z[j, 0] - x[i, 0]
    y1 = z[j, 1] - x[i, 2]
    for r in range(4):
        x[i, r] = x[i, r] + fma(K[r, 0], y0, K[r, 1] * y1)
    # A = I - K H: K's columns at the position columns, the identity elsewhere
    A = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            A[r, c] = 1.0 if r == c else 0.0
        A[r, 0] -= K[r, 0]
        A[r, 2] -= K[r, 1]
    KR = np.empty((4, 2))
    _mat_mul_t(K, Rj, KR, False)
    _mat_mul_t(A, Pi, work, False)  # A P
    _mat_mul_t(work, A, Pi, True)  # (A P) A^T
    _mat_mul_t(KR, K, work, True)  # (K R) K^T
    for r in range(4):
        Pi[r, r] = Pi[r, r] + work[r, r]
        for c in range(r + 1, 4):
            v = ((Pi[r, c] + work[r, c]) + (Pi[c, r] + work[c, r])) * 0.5
            Pi[r, c] = v
            Pi[c, r] = v


@jit
def _predict_all(x, P, F, Q) -> None:
    work = np.empty((4, 4))
    for i in range(x.shape[0]):
        predict_track(x, P, i, F, Q, work)


@jit
def _update_all(x, P, z, R) -> None:
    work = np.empty((4, 4))
    for i in range(x.shape[0]):
        update_track(x, P, i, z, R, i, work)


def predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Predict all tracks one period ahead: ``x- = F x``, ``P- = F P F^T + Q``.

    Args:
        x: (n, 4) states; P: (n, 4, 4) covariances; F, Q: (4, 4) from :func:`transition`
            and :func:`process_noise`.

    Returns:
        New arrays ``(x, P)`` of the same shapes (float64); the inputs are not modified.

    Raises:
        ValueError: if the shapes are not ``x (n, 4)``, ``P (n, 4, 4)``, ``F``, ``Q (4, 4)``
            (the compiled kernel has no bounds checks).
    """
    xp = np.array(x, dtype=np.float64, order="C")
    Pp = np.array(P, dtype=np.float64, order="C")
    F = np.ascontiguousarray(F, np.float64)
    Q = np.ascontiguousarray(Q, np.float64)
    n = len(xp) if xp.ndim else 0
    if (xp.shape != (n, 4) or Pp.shape != (n, 4, 4) or F.shape != (4, 4)
            or Q.shape != (4, 4)):
        raise ValueError(f"predict: expected x (n, 4), P (n, 4, 4), F and Q (4, 4), got "
                         f"{xp.shape}, {Pp.shape}, {F.shape}, {Q.shape}")
    _predict_all(xp, Pp, F, Q)
    return xp, Pp


def innovation(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Innovations ``y = z - H x`` (m, 2) and their covariances ``S = H P H^T + R`` (m, 2, 2)."""
    return z - x[:, ::2], P[:, ::2, ::2] + R


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form Kalman update of m tracks, each with its own position measurement.

    Args:
        x: (m, 4) predicted states; P: (m, 4, 4) predicted covariances.
        z: (m, 2) measured positions (m) in the tracks' frame; R: (m, 2, 2) their covariances.

    Returns:
        New arrays ``(x+, P+)``; the inputs are not modified. ``S`` is inverted in closed
        form (2x2), so a singular ``S`` gives non-finite output: callers pass PD ``R``.
        ``z`` and ``R`` broadcast against the m tracks (as the numpy version's arithmetic
        did, e.g. one measurement for every track).

    Raises:
        ValueError: if ``x`` is not (m, 4), ``P`` not (m, 4, 4), or ``z``, ``R`` do not
            broadcast to (m, 2), (m, 2, 2) (the compiled kernel has no bounds checks).
    """
    xn = np.array(x, dtype=np.float64, order="C")
    Pn = np.array(P, dtype=np.float64, order="C")
    m = len(xn) if xn.ndim else 0
    if xn.shape != (m, 4) or Pn.shape != (m, 4, 4):
        raise ValueError(f"update: expected x (m, 4) and P (m, 4, 4), got {xn.shape}, "
                         f"{Pn.shape}")
    z = np.asarray(z, np.float64)
    R = np.asarray(R, np.float64)
    try:
        z = np.ascontiguousarray(np.broadcast_to(z, (m, 2)))
        R = np.ascontiguousarray(np.broadcast_to(R, (m, 2, 2)))
    except ValueError:
        raise ValueError(f"update: z {z.shape} and R {R.shape} do not match {m} tracks "
                         f"(want ({m}, 2), ({m}, 2, 2))") from None
    _update_all(xn, Pn, z, R)
    return xn, Pn
