"""Neighbour weights for the adaptive consensus term (pure functions, vectorised over tracks).

Every rule returns weights over "self and neighbours" along the last axis: index 0 is the
receiving robot itself, indices 1.. its neighbours, and the weights of one track sum to 1 over
the entries marked available in ``mask`` (unavailable entries get weight 0; self is always
available). The adaptive DKCF consensus term uses the neighbour part ``w[..., 1:]``.

Rules and the equations they implement:

* :func:`inverse_sigma_weights`: the paper's Eq. (adaptive weight),
  ``w_j = (1/sigma_j) / sum_{k in N_i + {i}} (1/sigma_k)`` with ``sigma_j`` the position std of
  robot j's localisation (m).
* :func:`inverse_trace_weights`: the trace-based rule of the paper's discussion ("scales
  neighbour influence inversely to the trace of their error covariance"),
  ``w_j = (1/tr P_j) / sum_k (1/tr P_k)`` with ``P_j`` the 2x2 position block of robot j's
  estimate of the track expressed in the receiver's frame (so alignment uncertainty and, with
  time compensation, latency enlarge it). The position block is used because the full trace
  would add m^2 and (m/s)^2.
* :func:`exponential_weights`: the exponential rule of the paper's limitations section
  ("the exponential weighting function aggressively prioritises estimate purity"),
  ``w_j = exp(-tr P_j / tau) / sum_k exp(-tr P_k / tau)`` with temperature ``tau`` (m^2);
  a neighbour ``tau * ln 10`` m^2 more uncertain than self gets a tenth of its weight.
"""

from __future__ import annotations

import numpy as np

__all__ = ["exponential_weights", "inverse_sigma_weights", "inverse_trace_weights",
           "position_trace"]

_POS = np.array([0, 2])


def _mask(mask: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != shape:
        raise ValueError(f"mask has shape {m.shape}, want {shape}")
    if shape[-1] == 0 or not m[..., 0].all():
        raise ValueError("mask[..., 0] (self) must be True for every track")
    return m


def _normalise(score: np.ndarray, mask: np.ndarray) -> np.ndarray:
    s = np.where(mask, score, 0.0)
    return s / s.sum(axis=-1, keepdims=True)


def position_trace(P: np.ndarray) -> np.ndarray:
    """Trace of the (x, y) block of state covariances ``P (..., 4, 4)`` -> ``(...)`` in m^2."""
    P = np.asarray(P, dtype=np.float64)
    return P[..., 0, 0] + P[..., 2, 2]


def inverse_sigma_weights(sigma: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The paper's adaptive weights ``w_j = (1/sigma_j) / sum_k (1/sigma_k)``.

    Args:
        sigma: ``(..., K)`` localisation position std in m of self (index 0) and the K-1
            neighbours; finite and > 0 where available.
        mask: ``(..., K)`` which entries take part (default all).

    Returns:
        ``(..., K)`` weights, 0 where unavailable, summing to 1 along the last axis.
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    m = _mask(mask, sigma.shape)
    s = np.where(m, sigma, 1.0)
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise ValueError(f"sigma must be finite and > 0 where available, got {sigma!r}")
    return _normalise(1.0 / s, m)


def _inverse_sigma(sigma: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:func:`inverse_sigma_weights` of a validated float64 ``sigma (..., K)`` (finite, > 0)
    and a bool ``mask`` of the same shape with ``mask[..., 0]`` True."""
    return _normalise(1.0 / np.where(mask, sigma, 1.0), mask)


def inverse_trace_weights(P: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Trace-based weights ``w_j = (1/tr P_j) / sum_k (1/tr P_k)`` over position blocks.

    Args:
        P: ``(..., K, 4, 4)`` covariances of the same track from self (index 0) and the
            neighbours, all in the receiver's frame.
        mask: ``(..., K)`` which entries take part (default all).

    Returns:
        ``(..., K)`` weights summing to 1 along the last axis.
    """
    tr = position_trace(P)
    m = _mask(mask, tr.shape)
    t = np.where(m, tr, 1.0)
    if not (np.isfinite(t).all() and (t > 0).all()):
        raise ValueError("position covariance traces must be finite and > 0 where available")
    return _normalise(1.0 / t, m)


def exponential_weights(P: np.ndarray, mask: np.ndarray | None = None, *,
                        tau: float = 0.05) -> np.ndarray:
    """Exponential weights ``w_j = exp(-tr P_j / tau) / sum_k exp(-tr P_k / tau)``.

    Args:
        P: ``(..., K, 4, 4)`` covariances as for :func:`inverse_trace_weights`.
        mask: ``(..., K)`` which entries take part (default all).
        tau: temperature in m^2 (> 0); default 0.05 m^2 (a neighbour whose position variance
            is larger by 0.115 m^2, e.g. std 0.34 m against 0.05 m, weighs a tenth of self).

    Returns:
        ``(..., K)`` weights summing to 1 along the last axis.
    """
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be finite and > 0, got {tau!r}")
    tr = position_trace(P)
    m = _mask(mask, tr.shape)
    if not (np.isfinite(np.where(m, tr, 0.0)).all() and (np.where(m, tr, 0.0) >= 0).all()):
        raise ValueError("position covariance traces must be finite and >= 0 where available")
    # Shifting by the smallest available trace leaves the normalised weights unchanged and
    # keeps exp() from underflowing to 0/0 for large traces (self is always available, so
    # t0 is finite; unavailable entries are set to t0 and then masked out).
    t0 = np.where(m, tr, np.inf).min(axis=-1, keepdims=True)
    t = np.where(m, tr, t0)
    return _normalise(np.exp(-(t - t0) / tau), m)
