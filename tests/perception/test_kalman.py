"""Batched CV Kalman filter against filterpy, and its numerical hygiene."""

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from trackers.perception import kalman
from trackers.tracks import H


@pytest.mark.parametrize("dt", [0.0, 0.05, 0.1, 0.37, 2.0])
@pytest.mark.parametrize("q", [0.01, 1.0, 4.0])
def test_model_matrices_match_paper_and_filterpy(dt, q):
    F = kalman.transition(dt)
    expected_F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
    np.testing.assert_array_equal(F, expected_F)
    np.testing.assert_allclose(
        kalman.process_noise(dt, q), Q_discrete_white_noise(2, dt=dt, var=q, block_size=2),
        rtol=1e-15, atol=0,
    )
    np.testing.assert_array_equal(H, [[1, 0, 0, 0], [0, 0, 1, 0]])


def test_step_for_step_equal_to_filterpy():
    rng = np.random.default_rng(0)
    n, q = 6, 2.0
    x = rng.normal(size=(n, 4))
    P = np.stack([np.diag(rng.uniform(0.01, 2.0, 4)) for _ in range(n)])
    filters = []
    for i in range(n):
        f = KalmanFilter(dim_x=4, dim_z=2)
        f.x = x[i].reshape(4, 1).copy()
        f.P = P[i].copy()
        f.H = H.copy()
        filters.append(f)
    for step in range(300):
        dt = float(rng.choice([0.1, 0.1, 0.05, 0.2, 0.0]))
        F, Q = kalman.transition(dt), kalman.process_noise(dt, q)
        x, P = kalman.predict(x, P, F, Q)
        sel = np.flatnonzero(rng.random(n) < 0.7)
        z = rng.normal(size=(len(sel), 2)) + x[sel][:, ::2]
        a = rng.normal(size=(len(sel), 2, 2)) * 0.1
        R = a @ a.swapaxes(1, 2) + 1e-3 * np.eye(2)
        if len(sel):
            xs, Ps = kalman.update(x[sel], P[sel], z, R)
            x[sel], P[sel] = xs, Ps
        for i, f in enumerate(filters):
            f.F, f.Q = F, Q
            f.predict()
            if i in sel:
                j = int(np.flatnonzero(sel == i)[0])
                f.update(z[j].reshape(2, 1), R=R[j])
            np.testing.assert_allclose(x[i], f.x.ravel(), rtol=0, atol=1e-9)
            np.testing.assert_allclose(P[i], f.P, rtol=0, atol=1e-9)


def test_inputs_not_modified_and_outputs_symmetric():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 4))
    a = rng.normal(size=(3, 4, 4))
    P = a @ a.swapaxes(1, 2) + np.eye(4)
    z = rng.normal(size=(3, 2))
    R = np.broadcast_to(0.01 * np.eye(2), (3, 2, 2)).copy()
    copies = [v.copy() for v in (x, P, z, R)]
    xp, Pp = kalman.predict(x, P, kalman.transition(0.1), kalman.process_noise(0.1, 1.0))
    _xu, Pu = kalman.update(xp, Pp, z, R)
    for v, c in zip((x, P, z, R), copies):
        np.testing.assert_array_equal(v, c)
    for M in (Pp, Pu):
        np.testing.assert_array_equal(M, M.swapaxes(1, 2))
    # the update shrinks the position uncertainty below both prior and measurement
    assert (Pu[:, 0, 0] < np.minimum(Pp[:, 0, 0], R[:, 0, 0])).all()


def test_covariances_symmetric_pd_over_1e5_steps_with_coasting():
    """1e5 periods, tracks updated in bursts and coasting up to 2 s in between, with very
    different measurement accuracies: P stays exactly symmetric and positive definite."""
    rng = np.random.default_rng(2)
    n = 4
    x = np.zeros((n, 4))
    P = np.stack([np.eye(4)] * n)
    R = np.stack([s * np.eye(2) for s in (1e-8, 1e-4, 1e-2, 1e2)])
    F, Q = kalman.transition(0.1), kalman.process_noise(0.1, 1.0)
    coast = np.zeros(n, int)
    for k in range(100_000):
        x, P = kalman.predict(x, P, F, Q)
        coast = np.where(coast > 0, coast - 1, np.where(rng.random(n) < 0.01, 20, 0))
        sel = np.flatnonzero(coast == 0)
        if len(sel):
            z = x[sel][:, ::2] + rng.normal(size=(len(sel), 2)) * np.sqrt(R[sel, 0, 0])[:, None]
            x[sel], P[sel] = kalman.update(x[sel], P[sel], z, R[sel])
        if k % 97 == 0:
            assert np.array_equal(P, P.swapaxes(1, 2))
            assert (np.linalg.eigvalsh(P) > 0).all()
            assert np.isfinite(x).all()
    assert np.array_equal(P, P.swapaxes(1, 2))
    np.linalg.cholesky(P)


def test_closed_form_2x2_inverse_matches_numpy():
    from trackers.numerics.linalg import inv_2x2

    rng = np.random.default_rng(5)
    A = rng.normal(size=(50, 2, 2))
    np.testing.assert_allclose(inv_2x2(A), np.linalg.inv(A), rtol=1e-9, atol=1e-12)
    S = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
    S = 0.5 * (S + S.transpose(0, 2, 1))
    Si = inv_2x2(S)
    np.testing.assert_array_equal(Si, Si.transpose(0, 2, 1))  # exactly symmetric again


@pytest.mark.parametrize("n", [0, 1])
def test_empty_and_single_track_batches_match_filterpy(n):
    x = np.arange(4.0 * n).reshape(n, 4)
    P = np.repeat(np.diag([1.0, 2.0, 3.0, 4.0])[None], n, axis=0)
    F, Q = kalman.transition(0.1), kalman.process_noise(0.1, 2.0)
    xp, Pp = kalman.predict(x, P, F, Q)
    z = np.full((n, 2), 0.5)
    R = np.repeat(np.array([[[0.1, 0.02], [0.02, 0.2]]]), n, axis=0)
    xu, Pu = kalman.update(xp, Pp, z, R)
    assert xp.shape == xu.shape == (n, 4) and Pp.shape == Pu.shape == (n, 4, 4)
    for i in range(n):
        f = KalmanFilter(dim_x=4, dim_z=2)
        f.x, f.P, f.F, f.Q, f.H = x[i].reshape(4, 1).copy(), P[i].copy(), F, Q, H.copy()
        f.predict()
        np.testing.assert_allclose(xp[i], f.x.ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pp[i], f.P, rtol=1e-12, atol=1e-12)
        f.update(z[i].reshape(2, 1), R=R[i])
        np.testing.assert_allclose(xu[i], f.x.ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pu[i], f.P, rtol=1e-12, atol=1e-12)


def test_batched_functions_reject_mismatched_shapes():
    """predict / update run a compiled kernel without bounds checks, so shapes are checked
    first: ValueError, inputs untouched (the kernel once read and wrote past the arrays: a
    P with fewer rows than x, or fewer measurements than tracks). Broadcastable z / R (one
    measurement for every track) still work as with the numpy arithmetic."""
    F, Q = kalman.transition(0.1), kalman.process_noise(0.1, 1.0)
    x = np.arange(12.0).reshape(3, 4)
    P = np.tile(np.eye(4), (3, 1, 1))
    x0, P0 = x.copy(), P.copy()
    for bad in ((x, P[:2], F, Q), (x[:, :2], P, F, Q), (x, P, F[:3, :3], Q), (x, P, F, Q[:2])):
        with pytest.raises(ValueError, match="predict"):
            kalman.predict(*bad)
    z = np.array([[1.0, 2.0], [3.0, 4.0]])
    R = np.tile(0.5 * np.eye(2), (2, 1, 1))
    for bad in ((x, P, z, np.tile(0.5 * np.eye(2), (3, 1, 1))), (x, P, np.ones((3, 2)), R),
                (x, P[:2], np.ones((3, 2)), R), (x, P, np.ones((3, 3)), R)):
        with pytest.raises(ValueError, match="update"):
            kalman.update(*bad)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)
    # one measurement broadcast to every track equals the same measurement repeated
    xb, Pb = kalman.update(x, P, z[:1], R[:1])
    xr, Pr = kalman.update(x, P, np.repeat(z[:1], 3, axis=0), np.repeat(R[:1], 3, axis=0))
    np.testing.assert_array_equal(xb, xr)
    np.testing.assert_array_equal(Pb, Pr)
