"""Fusion rules against values computed by hand from the paper's equations, against filterpy,
and against the defining properties of covariance intersection."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from trackers.fusion import consensus as cs
from trackers.fusion import weights as wt
from trackers.numerics.linalg import cholesky_succeeds
from trackers.numerics.reductions import pairwise_sum
from trackers.perception.kalman import predict, process_noise, transition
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
    np.testing.assert_array_equal(out.x[0], x2[0])
    np.testing.assert_array_equal(out.M[0], P2[0])


def _numpy_ci_pair(xa, Pa, xb, Pb, iterations=48):
    """The numpy covariance intersection the compiled one replaced (its reference)."""
    def sym(A):
        return 0.5 * (A + A.swapaxes(-1, -2))

    n = len(xa)
    Ia, Ib = sym(np.linalg.inv(Pa)), sym(np.linalg.inv(Pb))

    def neg_logdet_info(w):
        return -np.linalg.slogdet(w[:, None, None] * Ia + (1.0 - w)[:, None, None] * Ib)[1]

    g = (np.sqrt(5.0) - 1.0) / 2.0
    lo, hi = np.zeros(n), np.ones(n)
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = neg_logdet_info(c), neg_logdet_info(d)
    for _ in range(iterations):
        left = fc < fd
        hi, lo = np.where(left, d, hi), np.where(left, lo, c)
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        fc, fd = neg_logdet_info(c), neg_logdet_info(d)
    w = 0.5 * (lo + hi)
    ends = np.stack([np.zeros(n), w, np.ones(n)], axis=1)
    costs = np.stack([neg_logdet_info(ends[:, k]) for k in range(3)], axis=1)
    w = ends[np.arange(n), np.argmin(costs, axis=1)]
    P = sym(np.linalg.inv(w[:, None, None] * Ia + (1.0 - w)[:, None, None] * Ib))
    vec = w[:, None] * np.einsum("nij,nj->ni", Ia, xa) + (1.0 - w)[:, None] * np.einsum(
        "nij,nj->ni", Ib, xb)
    return np.einsum("nij,nj->ni", P, vec), P, w


def test_compiled_linear_algebra_is_numpys_bit_for_bit():
    """The kernels' LU factorisation reproduces np.linalg.slogdet and np.linalg.inv exactly
    (the omega search compares nearly equal costs, so its outcome hangs on every rounding)."""
    from trackers.fusion.ci_kernels import inv_4x4, neg_logdet_4x4

    rng = np.random.default_rng(11)
    n = 3000
    spd = _spd(rng, n) * rng.lognormal(0, 2, size=(n, 1, 1))
    general = rng.normal(size=(n, 4, 4)) * rng.lognormal(0, 1, size=(n, 4, 4))
    a, piv, out = np.empty((4, 4)), np.empty(4, np.int64), np.empty((4, 4))
    zero = np.zeros((4, 4))
    for A in (spd, general):
        logdet = np.linalg.slogdet(A)[1]
        inv = np.linalg.inv(A)
        inv = 0.5 * (inv + inv.swapaxes(1, 2))
        for q in range(n):
            assert -neg_logdet_4x4(1.0, A[q], zero, a, piv) == logdet[q]
            assert inv_4x4(A[q], a, piv, out)
            np.testing.assert_array_equal(out, inv[q])
    assert not inv_4x4(np.ones((4, 4)), a, piv, out)  # singular: numpy raises
    assert neg_logdet_4x4(1.0, np.ones((4, 4)), zero, a, piv) == np.inf


def test_covariance_intersection_is_the_numpy_version_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(12)
    for n in (1, 2, 7):
        for _ in range(30):
            scale = rng.lognormal(0, 2, size=(2, n, 1, 1))
            Pa, Pb = _spd(rng, n) * scale[0], _spd(rng, n) * scale[1]
            xa, xb = rng.normal(size=(n, 4)), rng.normal(size=(n, 4))
            want = _numpy_ci_pair(xa, Pa, xb, Pb)
            got = cs.covariance_intersection_pair(xa, Pa, xb, Pb)
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g, w)
    # ... and compiled: not one numpy log-determinant (the old version made ~100 calls per pair)
    def refuse(*args, **kwargs):
        raise AssertionError("np.linalg.slogdet called")

    monkeypatch.setattr(np.linalg, "slogdet", refuse)
    monkeypatch.setattr(np.linalg, "inv", refuse)
    cs.covariance_intersection_pair(xa, Pa, xb, Pb)
    cs.covariance_intersection(xa, Pa, np.stack([xb, xa], 1), np.stack([Pb, Pa], 1),
                               np.ones((n, 2), bool))


def test_covariance_intersection_of_singular_input_raises_as_numpy_did():
    P, eye = np.stack([np.eye(4), np.ones((4, 4))]), np.stack([np.eye(4)] * 2)
    with pytest.raises(np.linalg.LinAlgError):
        cs.covariance_intersection_pair(np.zeros((2, 4)), P, np.zeros((2, 4)), eye)
    with pytest.raises(np.linalg.LinAlgError):
        cs.covariance_intersection(np.zeros((2, 4)), P, np.zeros((2, 1, 4)), eye[:, None],
                                   np.ones((2, 1), bool))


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
    """Random rows, two neighbours, measurements of 0, 1 or 2 sources per row (a neighbour's
    measurement of a track it has no estimate of, ``mask`` False, does not count: a message
    carries information only for its tracks); returns the folded form and the information
    form (y, Y summed with np.linalg.inv) of the same data."""
    rng = np.random.default_rng(seed)
    n, J = 7, 2  # row 6 gets no measurement
    A = rng.normal(size=(n, 4, 4)) * 0.3
    P = A @ A.transpose(0, 2, 1) + 0.05 * np.eye(4)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    x = rng.normal(size=(n, 4))
    xn = x[:, None] + rng.normal(0, 0.2, size=(n, J, 4))
    mask = rng.random((n, J)) < 0.8
    folds, y, Y = [], np.zeros((n, 4)), np.zeros((n, 4, 4))
    mask[2] = True  # row 2: two sources
    for j, rows in enumerate((np.array([0, 2, 3, 5]), np.array([4, 2, 1]))):
        B = rng.normal(size=(len(rows), 2, 2)) * 0.2
        R = B @ B.transpose(0, 2, 1) + 0.01 * np.eye(2)
        z = x[rows][:, ::2] + rng.normal(0, 0.1, size=(len(rows), 2))
        folds.append((rows, z, R))
        for q, row in enumerate(rows):
            if mask[row, j]:
                Ri = np.linalg.inv(R[q])
                y[row] += H.T @ Ri @ z[q]
                Y[row] += H.T @ Ri @ H
    return x, P, folds, y, Y, xn, mask


def _kernel_inputs(x, P, folds, xn, mask, sigma=None):
    """The arguments of ``cs.fuse_paired`` for own tracks ``x``, ``P``, neighbour estimates
    ``xn (n, J, 4)`` available where ``mask (n, J)``, and per neighbour the measurements
    ``folds[j] = (rows, z, R)`` of its tracks paired with the own ``rows``. Neighbour j's
    track list holds its paired tracks in reverse own order (as a neighbour's ids need not
    follow the own ones) plus one unpaired track."""
    n, J = mask.shape
    xs, Ps, to_own, info_rows, zs, Rs, nb_off, info_off = [], [], [], [], [], [], [0], [0]
    rng = np.random.default_rng(99)
    for j in range(J):
        own_rows = np.flatnonzero(mask[:, j])[::-1]
        local = {int(i): q for q, i in enumerate(own_rows)}
        xs += [xn[own_rows, j], rng.normal(size=(1, 4))]
        Ps += [np.broadcast_to(np.eye(4), (len(own_rows) + 1, 4, 4))]
        to_own += [own_rows, [-1]]
        nb_off.append(nb_off[-1] + len(own_rows) + 1)
        rows, z, R = folds[j] if j < len(folds) else (np.zeros(0, int), np.zeros((0, 2)),
                                                      np.zeros((0, 2, 2)))
        keep = [q for q, i in enumerate(rows) if int(i) in local]
        info_rows += [local[int(rows[q])] for q in keep]
        zs.append(z[keep])
        Rs.append(R[keep])
        info_off.append(info_off[-1] + len(keep))
    sigma = np.full(J + 1, 0.1) if sigma is None else np.asarray(sigma, float)
    return (np.arange(n, dtype=np.int64) * 10, x, P, np.concatenate(xs),
            np.ascontiguousarray(np.concatenate(Ps)), np.concatenate(to_own).astype(np.int64),
            np.array(nb_off + info_off), sigma, np.array(info_rows, dtype=np.int64),
            np.concatenate(zs).reshape(-1, 2), np.concatenate(Rs).reshape(-1, 2, 2))


def _fuse(args, rule=cs.STANDARD, tau=0.05, weight_information=False):
    n = len(args[1])
    out = np.empty(n, np.int64), np.empty((n, 4)), np.empty((n, 4, 4))
    r, q, mean, status = cs.fuse_paired(*args, rule, tau, weight_information, *out)
    return r, q, mean, status, out[0][:q], out[1][:q], out[2][:q]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_kernel_equals_the_information_form(seed):
    """The agent's compiled path (sequential Kalman folds with closed-form 2x2 inverses) gives
    the paper's M = (P^-1 + Y)^-1 and x + M (y - Y x) + consensus term to rounding (rtol 1e-9)
    for every own track paired with some neighbour, and leaves out the unpaired ones."""
    x, P, folds, y, Y, xn, mask = _folded_case(seed)
    args = _kernel_inputs(x, P, folds, xn, mask)
    paired = np.flatnonzero(mask.any(axis=1))
    r, q, mean, status, ids, xo, Mo = _fuse(args)
    assert (r, q, status, mean) == (len(paired), len(paired), 0, 0.0)
    np.testing.assert_array_equal(ids, paired * 10)
    ref = cs.dkcf(x, P, y, Y, xn, mask)
    np.testing.assert_allclose(Mo, ref.M[paired], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(xo, ref.x[paired], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(Mo, Mo.transpose(0, 2, 1))  # exactly symmetric
    # adaptive: inverse-sigma weights over self and the paired neighbours of each track
    sigma = np.array([0.1, 0.05, 0.4])
    r, q, mean, status, ids, xo, Mo = _fuse(_kernel_inputs(x, P, folds, xn, mask, sigma),
                                           rule=wt.INVERSE_SIGMA)
    full = np.ones((len(x), 3), bool)
    full[:, 1:] = mask
    w = wt.inverse_sigma_weights(np.broadcast_to(sigma, full.shape), full)
    ref = cs.adaptive_dkcf(x, P, y, Y, xn, mask, w[:, 1:])
    np.testing.assert_allclose(Mo, ref.M[paired], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(xo, ref.x[paired], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mean, w[paired][:, 1:][mask[paired]].mean(), rtol=1e-12)
    # rows without information keep M = P exactly (before the consensus term)
    no_info = _fuse(_kernel_inputs(x, P, [], xn, mask, sigma), rule=wt.INVERSE_SIGMA)
    np.testing.assert_array_equal(no_info[6], P[paired])


def test_fused_kernel_standard_rule_ignores_weight_information():
    """The standard rule has no weights, so ``weight_information`` must not change its result
    (the earlier numpy agent ignored it for ``rule="dkcf"``); the kernel once read its
    uninitialised weight scratch there, giving results that changed from call to call.
    Calls with a weighted rule in between leave different values in that scratch memory."""
    x, P, folds, _y, _Y, xn, mask = _folded_case(0)
    args = _kernel_inputs(x, P, folds, xn, mask)
    weighted_args = _kernel_inputs(x, P, folds, xn, mask, [0.1, 0.05, 0.4])
    ref = _fuse(args)
    for it in range(12):
        if it % 2:
            _fuse(weighted_args, rule=wt.INVERSE_SIGMA)
        got = _fuse(args, weight_information=True)
        assert got[:4] == ref[:4]
        for a, b in zip(got[4:], ref[4:]):
            np.testing.assert_array_equal(a, b)


def test_fused_kernel_weighted_information_and_trace_rules():
    """The weighted-information extension and the trace-based weights against the public
    functions (two neighbours, some tracks seen by one of them only)."""
    x, P, folds, y, Y, xn, mask = _folded_case(4)
    paired = np.flatnonzero(mask.any(axis=1))
    n = len(x)
    Pn = np.broadcast_to(np.eye(4), (n, 2, 4, 4)).copy()
    args = list(_kernel_inputs(x, P, folds, xn, mask, [0.1, 0.3, 0.02]))
    # the kernel's neighbour covariances: rows in _kernel_inputs' order
    args[4] = args[4].copy()
    k = 0
    rng = np.random.default_rng(5)
    for j in range(2):
        for i in np.flatnonzero(mask[:, j])[::-1]:
            A = rng.normal(size=(4, 4)) * 0.3
            Pn[i, j] = A @ A.T + 0.1 * np.eye(4)
            args[4][k] = Pn[i, j]
            k += 1
        k += 1  # the unpaired track
    full = np.ones((n, 3), bool)
    full[:, 1:] = mask
    allP = np.concatenate([P[:, None], Pn], axis=1)
    for rule, w in ((wt.INVERSE_TRACE, wt.inverse_trace_weights(allP, full)),
                    (wt.EXPONENTIAL, wt.exponential_weights(allP, full, tau=0.3))):
        *_, xo, Mo = _fuse(tuple(args), rule=rule, tau=0.3)
        ref = cs.adaptive_dkcf(x, P, y, Y, xn, mask, w[:, 1:])
        np.testing.assert_allclose(xo, ref.x[paired], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(Mo, ref.M[paired], rtol=1e-9, atol=1e-12)
    # weighted information with inverse-sigma weights: y, Y of the measurements per source
    sigma = np.array([0.1, 0.3, 0.02])
    w = wt.inverse_sigma_weights(np.broadcast_to(sigma, full.shape), full)
    u = np.zeros((n, 2, 4))
    U = np.zeros((n, 2, 4, 4))
    info = np.zeros((n, 2), bool)
    for j, (rows, z, R) in enumerate(folds):
        for q_, i in enumerate(rows):
            Ri = np.linalg.inv(R[q_])
            u[i, j], U[i, j], info[i, j] = H.T @ Ri @ z[q_], H.T @ Ri @ H, mask[i, j]
    ref = cs.adaptive_dkcf_weighted_information(x, P, u, U, info, xn, mask, w)
    *_, xo, Mo = _fuse(_kernel_inputs(x, P, folds, xn, mask, sigma),
                                           rule=wt.INVERSE_SIGMA, weight_information=True)
    np.testing.assert_allclose(xo, ref.x[paired], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Mo, ref.M[paired], rtol=1e-9, atol=1e-12)


def test_fused_kernel_edge_cases():
    """No own tracks, no pairs, one pair; a non-finite result is left out and counted in
    ``n_rows`` only; an invalid weight score is reported (status 1, nothing fused)."""
    x, P, folds, _, _, xn, _ = _folded_case(1)
    none = np.zeros((len(x), 1), bool)
    r, q, mean, status, *_ = _fuse(_kernel_inputs(x, P, [], xn[:, :1], none))
    assert (r, q, mean, status) == (0, 0, 0.0, 0)
    empty = _kernel_inputs(x[:0], P[:0], [], xn[:0, :1], none[:0])
    assert _fuse(empty, rule=wt.INVERSE_SIGMA)[:4] == (0, 0, 0.0, 0)
    one = np.zeros((len(x), 1), bool)
    one[3, 0] = True
    r, q, mean, status, ids, *_ = _fuse(_kernel_inputs(x, P, folds[:1], xn[:, :1], one,
                                                       [0.2, 0.1]), rule=wt.INVERSE_SIGMA)
    assert (r, q, status, ids.tolist()) == (1, 1, 0, [30])
    assert mean == (1 / 0.1) / (1 / 0.2 + 1 / 0.1)
    bad = xn.copy()
    bad[3, 0, 1] = np.nan
    r, q, *_ = _fuse(_kernel_inputs(x, P, folds[:1], bad[:, :1], one))
    assert (r, q) == (1, 0)
    r, q, mean, status, *_ = _fuse(_kernel_inputs(x, P, folds[:1], xn[:, :1], one, [0.0, 0.1]),
                                   rule=wt.INVERSE_SIGMA)
    assert (r, q, status) == (1, 0, 1)


def test_fold_measurement_is_the_kalman_update_of_filterpy():
    """One fold = filterpy's KalmanFilter.update with H and R (standard form), and a scaled
    fold is the update with R / scale."""
    rng = np.random.default_rng(8)
    for scale in (1.0, 0.25):
        A = rng.normal(size=(4, 4)) * 0.4
        M = A @ A.T + 0.05 * np.eye(4)
        M = 0.5 * (M + M.T)
        B = rng.normal(size=(2, 2)) * 0.2
        R = B @ B.T + 0.01 * np.eye(2)
        x, z = rng.normal(size=4), rng.normal(size=2)
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x, kf.P, kf.H, kf.R = x[:, None].copy(), M.copy(), H, R / scale
        kf.update(z[:, None])
        xo, Mo = x.copy(), M.copy()
        cs.fold_measurement(xo, Mo, z, R, scale, np.empty((4, 4)))
        np.testing.assert_allclose(xo, kf.x[:, 0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(0.5 * (Mo + Mo.T), kf.P, rtol=1e-9, atol=1e-12)


def test_cholesky_and_usable_estimates_agree_with_numpy():
    """``cholesky_succeeds`` / ``usable_rows`` accept exactly what np.linalg.cholesky accepts on
    clearly definite, indefinite (large and small negative eigenvalues) and non-finite
    matrices (exactly singular ones may go either way at rounding level, in both)."""
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(60, 4, 4)))
    ev = rng.uniform(0.1, 2.0, (60, 4))
    ev[::3, 0] *= -1.0  # indefinite
    ev[1::6, 2] = -1e-4  # slightly indefinite
    M = np.einsum("nij,nj,nkj->nik", Q, ev, Q)
    M = 0.5 * (M + M.transpose(0, 2, 1))
    M[5, 1, 1] = np.nan
    x = rng.normal(size=(60, 4))
    x[7, 2] = np.inf

    def numpy_ok(i):
        if not (np.isfinite(M[i]).all() and np.isfinite(x[i]).all()):
            return False
        try:
            np.linalg.cholesky(M[i])
        except np.linalg.LinAlgError:
            return False
        return True

    ok = cs.usable_rows(x, M)
    assert ok.tolist() == [numpy_ok(i) for i in range(60)]
    assert ok.any() and not ok.all()
    assert cholesky_succeeds(np.diag([2.0, 3.0]), 1.9, np.empty((2, 2)))
    assert not cholesky_succeeds(np.diag([2.0, 3.0]), 2.0, np.empty((2, 2)))


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 17, 100, 128, 129, 300, 1000])
def test_pairwise_sum_is_numpys(n):
    """The gauge's mean sums as np.add.reduce of a contiguous float64 array does."""
    a = np.random.default_rng(n).normal(size=n) * 10.0 ** np.random.default_rng(n).uniform(
        -8, 8, size=n)
    assert pairwise_sum(a, 0, n) == np.add.reduce(a)


def test_first_index_is_the_first_match_among_the_first_n_entries():
    from trackers.numerics.reductions import first_index

    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.integers(0, 6, rng.integers(0, 9))
        n = int(rng.integers(0, len(a) + 1))
        v = int(rng.integers(0, 7))
        head = a[:n].tolist()
        assert first_index(a, n, v) == (head.index(v) if v in head else -1)
