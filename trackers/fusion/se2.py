"""SE(2) algebra of the frame alignment: rigid transforms between two robots' map frames.

What this module is for: the operations on a transform ``params = (tx, ty, theta)`` (m, m,
rad) from a neighbour's frame to the own frame, ``p_own = R(theta) p_nbr + t``, that the
aligner (:mod:`trackers.fusion.alignment`) and the fusion agent need: rotation matrices, the
weighted least-squares fit of a transform to corresponding points (:func:`kabsch_2d`, Arun /
Kabsch in 2D with the reflection fix), exact transforms from minimal samples of two pairs
(:func:`transform_from_two_pairs`), and bringing estimates from the neighbour frame into the
own frame (:func:`transform_states`, :func:`transform_measurements`).

:func:`transform_states` and :func:`transform_measurements` apply a transform to means and
covariances, adding the alignment uncertainty through the Jacobian w.r.t. (tx, ty, theta).

Compiled (numba, :mod:`trackers.numerics.jit`): the public functions check and convert their
arguments and call one kernel each; the kernels below (:func:`residual2`, :func:`kabsch_fit`,
:func:`two_pair_params_cs`, :func:`dot`) are also the building blocks of the aligner's
kernels (:mod:`trackers.fusion.alignment_kernels`, :mod:`trackers.fusion.msac`). Dot products
numpy handed to BLAS are plain loops here (equal up to rounding).
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.angles import wrap_mod_jit
from trackers.numerics.jit import jit
from trackers.numerics.reductions import pairwise_sum

__all__ = [
    "dot",
    "kabsch_2d",
    "kabsch_fit",
    "residual2",
    "rotation",
    "transform_from_two_pairs",
    "transform_measurements",
    "transform_states",
    "transform_states_and_measurements_trusted",
    "two_pair_params_cs",
]


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` of angles ``theta (...)`` in rad."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty(np.shape(c) + (2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    return out


def kabsch_2d(p: np.ndarray, q: np.ndarray, w: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """Weighted least-squares rigid transform with ``p ~ R q + t`` (Arun et al. / Kabsch).

    Args:
        p: ``(N, 2)`` target points (own frame).
        q: ``(N, 2)`` source points (neighbour frame), N >= 2, not all coincident.
        w: ``(N,)`` non-negative weights (default 1), not all 0.

    Returns:
        ``params (3,)`` = (tx, ty, theta) minimising ``sum w |p - R q - t|^2`` over proper
        rotations (det R = +1; in closed form, equal to the SVD solution with the reflection
        fix up to rounding), and the weighted sum of squared residuals. Compiled: the
        aligner's own fit (:func:`kabsch_fit`).
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"p and q must both be (N >= 2, 2), got {p.shape}, {q.shape}")
    w = np.ones(len(p)) if w is None else np.ascontiguousarray(w, dtype=np.float64)
    if w.shape != (len(p),) or (w < 0).any() or not w.sum() > 0:
        raise ValueError("w must be (N,) non-negative with a positive sum")
    params, sse = _kabsch_sse(p, q, w)
    return params, float(sse)


def transform_from_two_pairs(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Exact rigid transforms from minimal samples: ``p (K, 2, 2)``, ``q (K, 2, 2)`` hold two
    corresponding points per sample; returns ``params (K, 3)`` mapping the q's onto the p's
    (rotation from the directions of the two segments, translation through their midpoints;
    the aligner's hypotheses, compiled)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 3 or p.shape[1:] != (2, 2):
        raise ValueError(f"p and q must both be (K, 2, 2), got {p.shape}, {q.shape}")
    return _two_pair_transforms(p, q)


@jit
def _two_pair_transforms(p, q):
    out = np.empty((p.shape[0], 3))
    for k in range(p.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = _two_pair_params(
            p[k, 0, 0], p[k, 0, 1], q[k, 0, 0], q[k, 0, 1], p[k, 1, 0], p[k, 1, 1], q[k, 1, 0],
            q[k, 1, 1])
    return out


_NO_COV = np.zeros((3, 3))
_NO_COV.flags.writeable = False


def transform_states(params: np.ndarray, cov: np.ndarray | None, x: np.ndarray,
                     P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring track states from the neighbour frame into the own frame.

    Positions map by ``R p + t``, velocities by ``R v``; the covariance is
    ``G P G^T + J cov J^T`` with ``G`` the rotation acting on [x, vx, y, vy] and ``J`` the
    (4, 3) Jacobian of the mapped state w.r.t. (tx, ty, theta).

    Args:
        params: (3,) transform (tx, ty, theta) neighbour -> own.
        cov: (3, 3) its covariance, or None for an exact transform.
        x: (n, 4) states; P: (n, 4, 4) covariances, in the neighbour frame.

    Returns:
        ``x' (n, 4)``, ``P' (n, 4, 4)`` in the own frame (``P'`` exactly symmetric).
    """
    x = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, 4))
    P = np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(-1, 4, 4))
    xo, Po, _, _ = transform_states_and_measurements_trusted(
        np.ascontiguousarray(params, dtype=np.float64),
        None if cov is None else np.ascontiguousarray(cov, dtype=np.float64), x, P,
        _NO_Z, _NO_R)
    return xo, Po


def transform_states_and_measurements_trusted(
        params: np.ndarray, cov: np.ndarray | None, x: np.ndarray, P: np.ndarray,
        z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`transform_states` and :func:`transform_measurements` in one compiled pass,
    without their conversions (the fusion agent's per-message call).

    The caller guarantees what those conversions would produce unchanged: C-contiguous
    float64 ``params (3,)`` = (tx, ty, theta) neighbour -> own (m, m, rad), ``cov (3, 3)`` its
    covariance or None for an exact transform, states ``x (n, 4)`` [x, vx, y, vy] with
    covariances ``P (n, 4, 4)`` and position measurements ``z (k, 2)`` with covariances
    ``R (k, 2, 2)``, all in the neighbour's frame (n, k >= 0; nothing is checked). A
    measurement maps like a state of zero velocity whose covariance is ``R`` on the position
    entries (the same formulas).

    Returns:
        New arrays ``x' (n, 4)``, ``P' (n, 4, 4)``, ``z' (k, 2)``, ``R' (k, 2, 2)`` in the own
        frame (the covariances exactly symmetric and including the alignment uncertainty).
    """
    if cov is None:
        return _transform_kernel(params, _NO_COV, False, x, P, z, R)
    return _transform_kernel(params, cov, True, x, P, z, R)


_NO_X, _NO_P = np.zeros((0, 4)), np.zeros((0, 4, 4))
_NO_Z, _NO_R = np.zeros((0, 2)), np.zeros((0, 2, 2))
for _a in (_NO_X, _NO_P, _NO_Z, _NO_R):
    _a.flags.writeable = False


def transform_measurements(params: np.ndarray, cov: np.ndarray | None, z: np.ndarray,
                           R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring position measurements ``z (m, 2)``, ``R (m, 2, 2)`` from the neighbour frame into
    the own frame: ``R(theta) z + t`` and ``Rot R Rot^T + J cov J^T`` (J = d(Rot z + t)/d params;
    the result exactly symmetric). A measurement maps like a state of zero velocity, so this is
    :func:`transform_states` on those states.
    """
    z = np.ascontiguousarray(np.asarray(z, dtype=np.float64).reshape(-1, 2))
    R = np.ascontiguousarray(np.asarray(R, dtype=np.float64).reshape(-1, 2, 2))
    _, _, zo, Ro = transform_states_and_measurements_trusted(
        np.ascontiguousarray(params, dtype=np.float64),
        None if cov is None else np.ascontiguousarray(cov, dtype=np.float64), _NO_X, _NO_P,
        z, R)
    return zo, Ro


# --------------------------------------------------------------------------- compiled kernels


@jit
def residual2(tx, ty, c, s, p0, p1, q0, q1):
    """Squared distance ``|p - (R q + t)|^2`` of one pair, in a fixed order of operations."""
    ex = p0 - ((c * q0 - s * q1) + tx)
    ey = p1 - ((s * q0 + c * q1) + ty)
    return ex * ex + ey * ey


@jit
def dot(x, y):
    """``sum_k x[k] y[k]`` of two equal-length 1-D float64 arrays, accumulated in index order
    (a plain loop where numpy would call BLAS: equal up to rounding)."""
    acc = 0.0
    for k in range(len(x)):
        acc += x[k] * y[k]
    return acc


@jit
def kabsch_fit(p0, p1, q0, q1, w):
    """Weighted least-squares rigid transform with ``p ~ R q + t`` in closed form, on the
    coordinate columns ``p0, p1, q0, q1`` and weights ``w (N,)``: returns ``(tx, ty, theta)``
    and the weighted scatter ``(s00, s01, s11)`` of the source points about their weighted
    centroid (weights normalised).

    With ``p', q'`` centred on the weighted centroids, ``sum w |p' - R q'|^2`` is least where
    ``cos(theta) A + sin(theta) B`` is largest, ``A = sum w p'.q'``, ``B = sum w q' x p'``:
    ``theta = atan2(B, A)``, the proper rotation the SVD solution with the reflection fix
    gives (equal up to rounding)."""
    wsum = pairwise_sum(w, 0, len(w))
    wn = np.empty(len(w))
    for k in range(len(w)):
        wn[k] = w[k] / wsum
    pcx, pcy, qcx, qcy = dot(p0, wn), dot(p1, wn), dot(q0, wn), dot(q1, wn)
    m00 = m01 = m10 = m11 = s00 = s01 = s11 = 0.0
    for k in range(len(w)):
        dpx, dpy, dqx, dqy = p0[k] - pcx, p1[k] - pcy, q0[k] - qcx, q1[k] - qcy
        wx, wy = dqx * wn[k], dqy * wn[k]
        m00 += wx * dpx
        m01 += wx * dpy
        m10 += wy * dpx
        m11 += wy * dpy
        s00 += wx * dqx
        s01 += wx * dqy
        s11 += wy * dqy
    theta = math.atan2(m01 - m10, m00 + m11)
    c, s = math.cos(theta), math.sin(theta)
    return (pcx - (c * qcx - s * qcy), pcy - (s * qcx + c * qcy), theta), (s00, s01, s11)


@jit
def _kabsch_sse(p, q, w):
    """:func:`kabsch_2d` on validated float64 ``p, q (N, 2)``, ``w (N,)``: ``params (3,)`` and
    the weighted sum of squared residuals."""
    p0, p1 = p[:, 0].copy(), p[:, 1].copy()
    q0, q1 = q[:, 0].copy(), q[:, 1].copy()
    (tx, ty, th), _ = kabsch_fit(p0, p1, q0, q1, w)
    c, s = math.cos(th), math.sin(th)
    sse = 0.0
    for k in range(len(w)):
        sse += w[k] * residual2(tx, ty, c, s, p0[k], p1[k], q0[k], q1[k])
    return np.array([tx, ty, th]), sse


@jit
def _two_pair_params(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1):
    """Exact rigid transform (tx, ty, theta) mapping the two source points ``q_i, q_j`` onto
    ``p_i, p_j``: rotation from the directions of the segments i -> j, translation through
    their midpoints."""
    tx, ty, theta, _, _ = two_pair_params_cs(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1)
    return tx, ty, theta


@jit
def two_pair_params_cs(pi0, pi1, qi0, qi1, pj0, pj1, qj0, qj1):
    """:func:`_two_pair_params` and ``cos, sin`` of its angle."""
    theta = (math.atan2(pj1 - pi1, pj0 - pi0) - math.atan2(qj1 - qi1, qj0 - qi0))
    theta = wrap_mod_jit(theta)
    c, s = math.cos(theta), math.sin(theta)
    mpx, mpy = (pi0 + pj0) / 2, (pi1 + pj1) / 2
    mqx, mqy = (qi0 + qj0) / 2, (qi1 + qj1) / 2
    return mpx - (c * mqx - s * mqy), mpy - (s * mqx + c * mqy), theta, c, s


@jit
def _transform_kernel(params, cov, has_cov, x, P, z, R):
    """:func:`transform_states_and_measurements_trusted` on float64 arrays: returns new
    ``x' (n, 4)``, ``P' (n, 4, 4)``, ``z' (k, 2)``, ``R' (k, 2, 2)``."""
    tx, ty, th = params[0], params[1], params[2]
    c, s = math.cos(th), math.sin(th)
    c00, c01, c02 = cov[0, 0], cov[0, 1], cov[0, 2]
    c11, c12, c22 = cov[1, 1], cov[1, 2], cov[2, 2]
    n, k = x.shape[0], z.shape[0]
    xo, Po = np.empty((n, 4)), np.empty((n, 4, 4))
    zo, Ro = np.empty((k, 2)), np.empty((k, 2, 2))
    GP = np.empty((4, 4))
    W = np.empty((4, 4))
    g, wv = np.empty(4), np.empty(4)
    for r in range(n):
        x0, x1, x2, x3 = x[r, 0], x[r, 1], x[r, 2], x[r, 3]
        xo[r, 0] = (c * x0 - s * x2) + tx
        xo[r, 1] = c * x1 - s * x3
        xo[r, 2] = (s * x0 + c * x2) + ty
        xo[r, 3] = s * x1 + c * x3
        # W = G P G^T, G the rotation acting on [x, vx, y, vy]
        for j in range(4):
            GP[0, j] = c * P[r, 0, j] - s * P[r, 2, j]
            GP[1, j] = c * P[r, 1, j] - s * P[r, 3, j]
            GP[2, j] = s * P[r, 0, j] + c * P[r, 2, j]
            GP[3, j] = s * P[r, 1, j] + c * P[r, 3, j]
        for i in range(4):
            W[i, 0] = c * GP[i, 0] - s * GP[i, 2]
            W[i, 1] = c * GP[i, 1] - s * GP[i, 3]
            W[i, 2] = s * GP[i, 0] + c * GP[i, 2]
            W[i, 3] = s * GP[i, 1] + c * GP[i, 3]
        if has_cov:
            # J = [e_x, e_y, g] with g = dG/dtheta x, so J cov J^T = K0 + g a^T + a g^T
            # + c22 g g^T (K0: cov's translation block on the position entries, a: its
            # translation-rotation column there); written as sym(g w^T) + K0, w = 2 a + c22 g
            g[0], g[1] = -s * x0 - c * x2, -s * x1 - c * x3
            g[2], g[3] = c * x0 - s * x2, c * x1 - s * x3
            wv[0], wv[1] = c22 * g[0] + 2.0 * c02, c22 * g[1] + 0.0
            wv[2], wv[3] = c22 * g[2] + 2.0 * c12, c22 * g[3] + 0.0
            for i in range(4):
                for j in range(4):
                    W[i, j] += g[i] * wv[j]
        for i in range(4):
            for j in range(4):
                Po[r, i, j] = 0.5 * (W[i, j] + W[j, i])
        if has_cov:
            Po[r, 0, 0] += c00
            Po[r, 0, 2] += c01
            Po[r, 2, 0] += c01
            Po[r, 2, 2] += c11
    for r in range(k):
        # a measurement maps like a state of zero velocity with R on the position entries:
        # the position entries of the formulas above, in the same order
        z0, z1 = z[r, 0], z[r, 1]
        zo[r, 0] = (c * z0 - s * z1) + tx
        zo[r, 1] = (s * z0 + c * z1) + ty
        for j in range(2):
            GP[0, j] = c * R[r, 0, j] - s * R[r, 1, j]
            GP[1, j] = s * R[r, 0, j] + c * R[r, 1, j]
        for i in range(2):
            W[i, 0] = c * GP[i, 0] - s * GP[i, 1]
            W[i, 1] = s * GP[i, 0] + c * GP[i, 1]
        if has_cov:
            g[0], g[1] = -s * z0 - c * z1, c * z0 - s * z1
            wv[0], wv[1] = c22 * g[0] + 2.0 * c02, c22 * g[1] + 2.0 * c12
            for i in range(2):
                for j in range(2):
                    W[i, j] += g[i] * wv[j]
        for i in range(2):
            for j in range(2):
                Ro[r, i, j] = 0.5 * (W[i, j] + W[j, i])
        if has_cov:
            Ro[r, 0, 0] += c00
            Ro[r, 0, 1] += c01
            Ro[r, 1, 0] += c01
            Ro[r, 1, 1] += c11
    return xo, Po, zo, Ro
