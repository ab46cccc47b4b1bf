"""Neighbour weights for the adaptive consensus term (pure functions, vectorised over tracks).

The rules are computed by one compiled row kernel, :func:`row_weights`, which the public
functions apply to every track after validating their inputs and which the fusion agent's
consensus kernel calls directly (no numpy call per track).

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

import math

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["exponential_weights", "inverse_sigma_weights", "inverse_trace_weights",
           "position_trace"]

#: Rule codes of the compiled kernels (:func:`row_weights`).
INVERSE_SIGMA, INVERSE_TRACE, EXPONENTIAL = 0, 1, 2

#: What the public functions (and the fusion agent, through them) raise on invalid scores.
SIGMA_ERROR = "sigma must be finite and > 0 where available, got {!r}"
TRACE_ERROR = "position covariance traces must be finite and > 0 where available"
EXP_TRACE_ERROR = "position covariance traces must be finite and >= 0 where available"


def _mask(mask: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != shape:
        raise ValueError(f"mask has shape {m.shape}, want {shape}")
    if shape[-1] == 0 or not m[..., 0].all():
        raise ValueError("mask[..., 0] (self) must be True for every track")
    return m


@jit
def row_weights(rule: int, score: np.ndarray, mask: np.ndarray, tau: float,
                out: np.ndarray) -> bool:
    """Weights of one track over self (index 0) and its neighbours, compiled (the one
    implementation of the rules; the fusion agent's consensus kernel calls it per track).

    Args:
        rule: :data:`INVERSE_SIGMA` (``score`` = sigma, m), :data:`INVERSE_TRACE` or
            :data:`EXPONENTIAL` (``score`` = position trace, m^2).
        score: ``(K,)`` float64; only entries where ``mask`` is True are read.
        mask: ``(K,)`` bool, which entries take part (``mask[0]`` True).
        tau: temperature (m^2) of the exponential rule (> 0).
        out: ``(K,)`` receives the weights: 0 where unavailable, summing to 1.

    Returns:
        False (``out`` undefined) when an available score is invalid: not finite, or not
        > 0 (>= 0 for the exponential rule).
    """
    K = len(score)
    t0 = math.inf
    for k in range(K):
        if mask[k]:
            s = score[k]
            if not math.isfinite(s) or not (s >= 0.0 if rule == EXPONENTIAL else s > 0.0):
                return False
            t0 = min(t0, s)
    total = 0.0
    for k in range(K):
        if not mask[k]:
            v = 0.0
        elif rule == EXPONENTIAL:
            # shifted by the smallest available trace: the normalised weights are the same
            # and exp() cannot underflow to 0 / 0 for large traces
            v = math.exp(-(score[k] - t0) / tau)
        else:
            v = 1.0 / score[k]
        out[k] = v
        total += v
    for k in range(K):
        out[k] = out[k] / total
    return True


@jit
def _weights_rows(rule: int, score: np.ndarray, mask: np.ndarray, tau: float) -> np.ndarray:
    """:func:`row_weights` of every row of ``score (N, K)``, ``mask (N, K)`` (valid)."""
    out = np.zeros(score.shape)
    for i in range(score.shape[0]):
        row_weights(rule, score[i], mask[i], tau, out[i])
    return out


def _weights(rule: int, score: np.ndarray, mask: np.ndarray, tau: float = 1.0) -> np.ndarray:
    K = score.shape[-1]
    flat = _weights_rows(rule, np.ascontiguousarray(score, np.float64).reshape(-1, K),
                         np.ascontiguousarray(mask, np.bool_).reshape(-1, K), float(tau))
    return flat.reshape(score.shape)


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
        raise ValueError(SIGMA_ERROR.format(sigma))
    return _weights(INVERSE_SIGMA, sigma, m)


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
        raise ValueError(TRACE_ERROR)
    return _weights(INVERSE_TRACE, tr, m)


def exponential_weights(P: np.ndarray, mask: np.ndarray | None = None, *,
                        tau: float = 0.05) -> np.ndarray:
    """Exponential weights ``w_j = exp(-tr P_j / tau) / sum_k exp(-tr P_k / tau)``.

    Args:
        P: ``(..., K, 4, 4)`` covariances as for :func:`inverse_trace_weights`.
        mask: ``(..., K)`` which entries take part (default all).
        tau: temperature in m^2 (> 0); default 0.05 m^2 (a neighbour whose position variance
            is larger by 0.115 m^2, e.g. std 0.34 m against 0.05 m, weighs a tenth of self).

    Returns:
        ``(..., K)`` weights summing to 1 along the last axis (computed with the traces
        shifted by the smallest available one, which leaves them unchanged and keeps exp()
        from underflowing to 0 / 0 for large traces).
    """
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be finite and > 0, got {tau!r}")
    tr = position_trace(P)
    m = _mask(mask, tr.shape)
    t = np.where(m, tr, 0.0)
    if not (np.isfinite(t).all() and (t >= 0).all()):
        raise ValueError(EXP_TRACE_ERROR)
    return _weights(EXPONENTIAL, tr, m, tau)
