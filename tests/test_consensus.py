"""Fusion rules against values computed by hand from the paper's equations, against filterpy,
and against the defining properties of covariance intersection."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from trackers import consensus as cs
from trackers.kalman import predict, process_noise, transition
from trackers.tracks import H


def _hand_case():
    """P+ = I, one neighbour with R = I measuring z = (2, 4), x+ = 0, x_j+ = (1, 1, -1, 2).

    By hand: Y = U_j = H^T H = diag(1, 0, 1, 0); M = (I + Y)^-1 = diag(1/2, 1, 1/2, 1);
    ||M||_F = sqrt(1/4 + 1 + 1/4 + 1) = sqrt(5/2); y = u_j = H^T z = (2, 0, 4, 0);
    M (y - Y x+) = (1, 0, 2, 0); M (x_j+ - x_i+) = (1/2, 1, -1/2, 2).
    """
    x = np.zeros((1, 4))
    P = np.eye(4)[None]
    y = np.array([[2.0, 0.0, 4.0, 0.0]])
    Y = np.diag([1.0, 0.0, 1.0, 0.0])[None]
    xn = np.array([[[1.0, 1.0, -1.0, 2.0]]])
    return x, P, y, Y, xn, np.ones((1, 1), bool)


def test_information_gain_by_hand():
    _, P, _, Y, _, _ = _hand_case()
    np.testing.assert_allclose(cs.information_gain(P, Y)[0], np.diag([0.5, 1.0, 0.5, 1.0]))


def test_frobenius_norm_by_hand():
    assert cs.frobenius_norm(np.diag([0.5, 1.0, 0.5, 1.0])) == pytest.approx(np.sqrt(2.5))
    assert cs.frobenius_norm(np.array([[3.0, 4.0], [0.0, 0.0]])) == pytest.approx(5.0)


def test_standard_dkcf_by_hand():
    x, P, y, Y, xn, mask = _hand_case()
    out = cs.dkcf(x, P, y, Y, xn, mask)
    g = 1.0 / (1.0 + np.sqrt(2.5))
    expect = np.array([1.0, 0.0, 2.0, 0.0]) + g * np.array([0.5, 1.0, -0.5, 2.0])
    np.testing.assert_allclose(out.x[0], expect, rtol=1e-12)
    np.testing.assert_allclose(out.M[0], np.diag([0.5, 1.0, 0.5, 1.0]))


def test_adaptive_dkcf_by_hand():
    x, P, y, Y, xn, mask = _hand_case()
    out = cs.adaptive_dkcf(x, P, y, Y, xn, mask, np.array([[0.25]]))
    # x = (1, 0, 2, 0) + 0.25 (1/2, 1, -1/2, 2)
    np.testing.assert_allclose(out.x[0], [1.125, 0.25, 1.875, 0.5], rtol=1e-12)


def test_consensus_sums_over_available_neighbours_only():
    x, P, _, _, _, _ = _hand_case()
    y, Y = np.zeros((1, 4)), np.zeros((1, 4, 4))
    xn = np.array([[[1.0, 0, 0, 0], [0, 0, 3.0, 0], [100.0, 100, 100, 100]]])
    mask = np.array([[True, True, False]])
    # Y = 0 -> M = P = I, ||M||_F = 2: x = (1, 0, 3, 0) / 3.
    np.testing.assert_allclose(cs.dkcf(x, P, y, Y, xn, mask).x[0], [1 / 3, 0, 1.0, 0])
    w = np.array([[0.5, 0.25, 0.9]])
    np.testing.assert_allclose(cs.adaptive_dkcf(x, P, y, Y, xn, mask, w).x[0],
                               [0.5, 0, 0.75, 0])


def test_aggregate_information_by_hand():
    u = np.array([[[1.0, 0, 2, 0], [3.0, 0, -1, 0]]])
    U = np.stack([np.diag([1.0, 0, 2, 0]), np.diag([4.0, 0, 1, 0])])[None]
    y, Y = cs.aggregate_information(u, U)
    np.testing.assert_allclose(y[0], [4.0, 0, 1, 0])
    np.testing.assert_allclose(Y[0], np.diag([5.0, 0, 3, 0]))
    y, Y = cs.aggregate_information(u, U, np.array([[False, True]]))
    np.testing.assert_allclose(y[0], [3.0, 0, -1, 0])


def test_information_term_equals_kalman_update():
    """x+ + M (y - Y x+) with y, Y of one measurement is the Kalman update (filterpy)."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + 0.5 * np.eye(4)
    x = rng.normal(size=4)
    B = rng.normal(size=(2, 2))
    R = B @ B.T + 0.1 * np.eye(2)
    z = rng.normal(size=2)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x, kf.P, kf.H, kf.R = x.copy(), P.copy(), H.copy(), R.copy()
    kf.update(z)
    Ri = np.linalg.inv(R)
    y, Y = (H.T @ Ri @ z)[None], (H.T @ Ri @ H)[None]
    out = cs.dkcf(x[None], P[None], y, Y, np.zeros((1, 0, 4)), np.zeros((1, 0), bool))
    np.testing.assert_allclose(out.x[0], kf.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.M[0], kf.P, rtol=1e-9, atol=1e-12)


def test_standard_consensus_step_never_overshoots():
    """||M / (1 + ||M||_F)||_2 < 1 for any covariance scale: x stays short of x_j."""
    for scale in (1e-3, 1.0, 1e3):
        P = np.eye(4)[None] * scale
        x = np.zeros((1, 4))
        xn = np.ones((1, 1, 4))
        out = cs.dkcf(x, P, np.zeros((1, 4)), np.zeros((1, 4, 4)), xn, np.ones((1, 1), bool))
        assert np.all(out.x[0] > 0) and np.all(out.x[0] < 1)


def test_no_consensus_is_identity_copy():
    x, P, *_ = _hand_case()
    out = cs.no_consensus(x, P)
    np.testing.assert_array_equal(out.x, x)
    out.x[0, 0] = 5.0
    assert x[0, 0] == 0.0


def test_predict_covariance_matches_local_tracker_prediction():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 4, 4))
    M = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    F, Q = transition(0.1), process_noise(0.1, 0.5)
    _, Pp = predict(np.zeros((3, 4)), M, F, Q)
    np.testing.assert_allclose(cs.predict_covariance(M, F, Q), Pp, rtol=1e-12)


def _spd(rng, n):
    A = rng.normal(size=(n, 4, 4))
    return A @ np.swapaxes(A, 1, 2) + 0.2 * np.eye(4)


def test_ci_minimises_determinant_brute_force():
    rng = np.random.default_rng(2)
    Pa, Pb = _spd(rng, 5), _spd(rng, 5)
    xa, xb = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    x, P, w = cs.covariance_intersection_pair(xa, Pa, xb, Pb)
    grid = np.linspace(0.0, 1.0, 2001)
    Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
    for t in range(5):
        dets = [np.linalg.det(np.linalg.inv(g * Ia[t] + (1 - g) * Ib[t])) for g in grid]
        assert np.linalg.det(P[t]) <= min(dets) * (1 + 1e-6)
        g = w[t]
        Pt = np.linalg.inv(g * Ia[t] + (1 - g) * Ib[t])
        np.testing.assert_allclose(P[t], Pt, rtol=1e-9)
        np.testing.assert_allclose(x[t], Pt @ (g * Ia[t] @ xa[t] + (1 - g) * Ib[t] @ xb[t]),
                                   rtol=1e-9, atol=1e-12)


def test_ci_consistent_under_any_correlation():
    """For errors e_a, e_b with any admissible cross-covariance C, the CI covariance bounds
    the true covariance of the fused error: P_ci - K Sigma K^T is PSD."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        Pa, Pb = _spd(rng, 1)[0], _spd(rng, 1)[0]
        La, Lb = np.linalg.cholesky(Pa), np.linalg.cholesky(Pb)
        Qm, _ = np.linalg.qr(rng.normal(size=(4, 4)))
        C = La @ (rng.uniform(0, 1) * Qm) @ Lb.T  # ||La^-1 C Lb^-T|| <= 1: joint cov is PSD
        Sigma = np.block([[Pa, C], [C.T, Pb]])
        assert np.linalg.eigvalsh(Sigma).min() > -1e-9
        _, P, w = cs.covariance_intersection_pair(np.zeros((1, 4)), Pa[None], np.zeros((1, 4)),
                                                  Pb[None])
        K = np.hstack([P[0] @ (w[0] * np.linalg.inv(Pa)), P[0] @ ((1 - w[0]) * np.linalg.inv(Pb))])
        assert np.linalg.eigvalsh(P[0] - K @ Sigma @ K.T).min() > -1e-9


def test_ci_rule_folds_neighbours_and_leaves_unobserved_tracks():
    rng = np.random.default_rng(4)
    x, P = rng.normal(size=(2, 4)), _spd(rng, 2)
    xn, Pn = rng.normal(size=(2, 2, 4)), np.stack([_spd(rng, 2), _spd(rng, 2)], 1)
    mask = np.array([[True, True], [False, False]])
    out = cs.covariance_intersection(x, P, xn, Pn, mask)
    np.testing.assert_array_equal(out.x[1], x[1])
    x1, P1, _ = cs.covariance_intersection_pair(x[:1], P[:1], xn[:1, 0], Pn[:1, 0])
    x2, P2, _ = cs.covariance_intersection_pair(x1, P1, xn[:1, 1], Pn[:1, 1])
    np.testing.assert_allclose(out.x[0], x2[0])
    np.testing.assert_allclose(out.M[0], P2[0])


def test_shapes_are_checked():
    x, P, y, Y, xn, mask = _hand_case()
    with pytest.raises(ValueError, match="x_nbrs"):
        cs.dkcf(x, P, y, Y, xn[0], mask)
    with pytest.raises(ValueError, match="w_nbrs"):
        cs.adaptive_dkcf(x, P, y, Y, xn, mask, np.ones((1, 2)))
    with pytest.raises(ValueError, match="P_plus"):
        cs.dkcf(x, P[0], y, Y, xn, mask)


def test_weighted_information_by_hand():
    """Extension: neighbour information scaled by c = min(1, w_j / w_i).

    w = (0.8 self, 0.2 neighbour): c = 1/4, Y = diag(1/4, 0, 1/4, 0), y = (1/2, 0, 1, 0),
    M = diag(4/5, 1, 4/5, 1), x = M y + 0.2 M (1, 1, -1, 2) = (0.56, 0.2, 0.64, 0.4).
    """
    x, P, y, Y, xn, mask = _hand_case()
    u, U = y[:, None], Y[:, None]
    out = cs.adaptive_dkcf_weighted_information(x, P, u, U, mask, xn, mask,
                                                np.array([[0.8, 0.2]]))
    np.testing.assert_allclose(out.x[0], [0.56, 0.2, 0.64, 0.4], rtol=1e-12)
    np.testing.assert_allclose(out.M[0], np.diag([0.8, 1.0, 0.8, 1.0]))
    # a neighbour trusted more than self keeps all of its information: the paper's rule
    out = cs.adaptive_dkcf_weighted_information(x, P, u, U, mask, xn, mask,
                                                np.array([[0.2, 0.8]]))
    ref = cs.adaptive_dkcf(x, P, y, Y, xn, mask, np.array([[0.8]]))
    np.testing.assert_allclose(out.x, ref.x)
    np.testing.assert_allclose(cs.information_scales(np.array([[0.5, 0.25, 0.5, 1.0]])),
                               [[0.5, 1.0, 1.0]])


def _folded_case(seed):
    """Random rows, two neighbours, measurements of 0, 1 or 2 sources per row; returns the
    folded form and the information form (y, Y summed with np.linalg.inv) of the same data."""
    rng = np.random.default_rng(seed)
    n, J = 7, 2  # row 6 gets no measurement
    A = rng.normal(size=(n, 4, 4)) * 0.3
    P = A @ A.transpose(0, 2, 1) + 0.05 * np.eye(4)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    x = rng.normal(size=(n, 4))
    xn = x[:, None] + rng.normal(0, 0.2, size=(n, J, 4))
    mask = rng.random((n, J)) < 0.8
    folds, y, Y = [], np.zeros((n, 4)), np.zeros((n, 4, 4))
    for rows in (np.array([0, 2, 3, 5]), np.array([4, 2, 1])):  # rows 2: two sources
        B = rng.normal(size=(len(rows), 2, 2)) * 0.2
        R = B @ B.transpose(0, 2, 1) + 0.01 * np.eye(2)
        z = x[rows][:, ::2] + rng.normal(0, 0.1, size=(len(rows), 2))
        folds.append((rows, z, R))
        for q, row in enumerate(rows):
            Ri = np.linalg.inv(R[q])
            y[row] += H.T @ Ri @ z[q]
            Y[row] += H.T @ Ri @ H
    return x, P, folds, y, Y, xn, mask


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_folded_measurements_equal_the_information_form(seed):
    """The agent's fast path (sequential Kalman folds with closed-form 2x2 inverses) gives the
    paper's M = (P^-1 + Y)^-1 and x + M (y - Y x) + consensus term to rounding (rtol 1e-9)."""
    x, P, folds, y, Y, xn, mask = _folded_case(seed)
    ref = cs.dkcf(x, P, y, Y, xn, mask)
    out = cs._dkcf_folded(x, P, folds, xn, mask)
    np.testing.assert_allclose(out.M, ref.M, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.x, ref.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(out.M, out.M.transpose(0, 2, 1))  # exactly symmetric
    w = np.random.default_rng(seed + 10).random(mask.shape) * 0.5
    ref = cs.adaptive_dkcf(x, P, y, Y, xn, mask, w)
    out = cs._dkcf_folded(x, P, folds, xn, mask, w)
    np.testing.assert_allclose(out.M, ref.M, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.x, ref.x, rtol=1e-9, atol=1e-12)
    # rows without information keep M = P exactly
    np.testing.assert_array_equal(out.M[6], P[6])
    no_info = cs._dkcf_folded(x, P, [], xn, mask, w)
    np.testing.assert_array_equal(no_info.M, P)

