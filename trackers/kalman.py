"""Batched constant-velocity Kalman filter: every track of one robot in one array operation.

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
"""

from __future__ import annotations

import numpy as np

from trackers.tracks import H

__all__ = ["H", "innovation", "predict", "process_noise", "transition", "update"]

_I4 = np.eye(4)
_I4.flags.writeable = False
#: Signs of the 2x2 adjugate: adj([[a, b], [c, d]]) = [[d, -b], [-c, a]] = reversed * ADJ_SIGN.
ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])
ADJ_SIGN.flags.writeable = False


def inv_2x2(S: np.ndarray) -> np.ndarray:
    """Closed-form inverses of invertible 2x2 matrices ``S (q, 2, 2)``: the adjugate
    ``[[d, -b], [-c, a]]`` over the determinant (exactly symmetric when ``S`` is)."""
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    return S[:, ::-1, ::-1].swapaxes(1, 2) * ADJ_SIGN / det[:, None, None]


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


def predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Predict all tracks one period ahead: ``x- = F x``, ``P- = F P F^T + Q``.

    Args:
        x: (n, 4) states; P: (n, 4, 4) covariances; F, Q: (4, 4) from :func:`transition`
            and :func:`process_noise`.

    Returns:
        New arrays ``(x, P)`` of the same shapes; the inputs are not modified.
    """
    xp = x @ F.T
    Pp = F @ P @ F.T
    Pp += Pp.swapaxes(-1, -2)
    Pp *= 0.5
    Pp += Q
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
    """
    PHt = P[:, :, ::2]  # P H^T: the position columns
    S = PHt[:, ::2] + R  # H P H^T + R
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    # S^-1 = adj(S) / det with adj(S) = [[s11, -s01], [-s10, s00]]: S reversed in both axes
    K = (PHt @ (S[:, ::-1, ::-1] * ADJ_SIGN)) / det[:, None, None]  # P H^T S^-1
    xn = x + (K @ (z - x[:, ::2])[:, :, None])[:, :, 0]
    # A = I - K H: K H holds K's columns at the position columns (0, 2) and zeros elsewhere,
    # exactly (the products with H's zeros and ones are exact)
    A = _I4 - K @ H
    Pn = A @ P @ A.swapaxes(-1, -2)
    Pn += (K @ R) @ K.swapaxes(-1, -2)
    Pn += Pn.swapaxes(-1, -2)
    Pn *= 0.5
    return xn, Pn
