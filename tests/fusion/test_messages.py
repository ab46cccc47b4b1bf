"""Message construction and validation: every malformed case is rejected with its reason,
counted by the agent, and harmless (hypothesis fuzzing of the contents)."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackers.fusion.agent import FusionAgent
from trackers.fusion.messages import (
    REJECTION_REASONS,
    Message,
    MessageLimits,
    MessageRejected,
    information_from_measurements,
    make_message,
    measurements_from_information,
    position_sigma,
    validate_for_fusion,
    validate_message,
    validate_message_measurements,
)
from trackers.tracks import H, TrackSet

NOW = 10.0
LIMITS = MessageLimits(max_age=1.0)


def _tracks(n=3, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 3, size=(n, 4))
    A = rng.normal(size=(n, 4, 4)) * 0.2
    P = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(4)
    return TrackSet(np.arange(n) * 3 + 1, x, P)


def _message(n=3, seed=0, stamp=NOW - 0.2) -> Message:
    tr = _tracks(n, seed)
    rng = np.random.default_rng(seed + 1)
    z = tr.pos[:2] + rng.normal(0, 0.05, size=(2, 2))
    R = np.array([[[0.01, 0.002], [0.002, 0.02]], [[0.03, 0.0], [0.0, 0.01]]])
    return make_message("robot_1", stamp, 0.05, tr, tr.ids[:2], z, R)


def test_information_round_trip_and_definition():
    z = np.array([[1.0, 2.0], [-3.0, 0.5]])
    R = np.array([[[0.04, 0.01], [0.01, 0.02]], [[0.5, 0.0], [0.0, 0.1]]])
    u, U = information_from_measurements(z, R)
    for k in range(2):
        Ri = np.linalg.inv(R[k])
        np.testing.assert_allclose(u[k], H.T @ Ri @ z[k])
        np.testing.assert_allclose(U[k], H.T @ Ri @ H)
    z2, R2 = measurements_from_information(u, U)
    np.testing.assert_allclose(z2, z)
    np.testing.assert_allclose(R2, R)


def test_information_closed_form_matches_numpy_inverse():
    """The closed-form 2x2 inverses against np.linalg.inv on many random SPD R (rtol 1e-12),
    and an asymmetric R is taken by its symmetric part."""
    rng = np.random.default_rng(11)
    B = rng.normal(size=(200, 2, 2))
    R = B @ B.transpose(0, 2, 1) + 1e-3 * np.eye(2)
    R = 0.5 * (R + R.transpose(0, 2, 1))
    z = rng.normal(size=(200, 2)) * 10
    u, U = information_from_measurements(z, R)
    Ri = np.linalg.inv(R)
    np.testing.assert_allclose(U[:, ::2, ::2], Ri, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u[:, ::2], np.einsum("mij,mj->mi", Ri, z), rtol=1e-12,
                               atol=1e-10)
    assert not U[:, 1::2].any() and not U[:, :, 1::2].any() and not u[:, 1::2].any()
    np.testing.assert_array_equal(U, U.transpose(0, 2, 1))
    z2, R2 = measurements_from_information(u, U)
    np.testing.assert_allclose(R2, R, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(z2, z, rtol=1e-9, atol=1e-12)
    skew = np.array([[0.0, 1e-4], [-1e-4, 0.0]])
    ua, Ua = information_from_measurements(z[:3], R[:3] + skew)
    np.testing.assert_allclose(Ua, U[:3], rtol=1e-12)
    np.testing.assert_allclose(ua, u[:3], rtol=1e-12)


def test_position_sigma():
    cov = np.diag([0.04, 0.09, 0.01])
    assert position_sigma(cov) == pytest.approx(np.sqrt(0.065))
    with pytest.raises(ValueError):
        position_sigma(np.eye(2))


def test_valid_message_passes_and_is_a_private_copy():
    m = _message()
    v = validate_message(m, receiver="robot_0", now=NOW, limits=LIMITS)
    np.testing.assert_array_equal(v.x, m.x)
    v.x[0, 0] += 1.0
    assert v.x[0, 0] != m.x[0, 0]
    assert v.ids.dtype == np.int64 and v.P.dtype == np.float64


def test_validate_for_fusion_is_the_validation_with_its_findings():
    """The fusion agent's entry point validates (it rejects what validate_message rejects)
    and returns the message validate_message returns, plus the measurements and info rows."""
    m = _message()
    v = validate_for_fusion(m, receiver="robot_0", now=NOW, limits=LIMITS)
    assert type(v.message) is Message
    ref, z, R = validate_message_measurements(m, receiver="robot_0", now=NOW, limits=LIMITS)
    for f in ("sender", "stamp", "sigma", "ids", "x", "P", "info_ids", "u", "U"):
        np.testing.assert_array_equal(getattr(v.message, f), getattr(ref, f))
    np.testing.assert_array_equal(v.z, z)
    np.testing.assert_array_equal(v.R, R)
    with pytest.raises(MessageRejected) as e:
        validate_for_fusion(_replace(m, sigma=-1.0), receiver="robot_0", now=NOW,
                            limits=LIMITS)
    assert e.value.reason == "sigma"


def test_boundary_ages_are_accepted():
    validate_message(_message(stamp=NOW - LIMITS.max_age), receiver="r", now=NOW, limits=LIMITS)
    validate_message(_message(stamp=NOW), receiver="r", now=NOW, limits=LIMITS)
    empty = Message("robot_1", NOW, 0.1, np.zeros(0, np.int64), np.zeros((0, 4)),
                    np.zeros((0, 4, 4)), np.zeros(0, np.int64), np.zeros((0, 4)),
                    np.zeros((0, 4, 4)))
    assert len(validate_message(empty, receiver="r", now=NOW).ids) == 0


# ---------------------------------------------------------------------- corruptions
def _replace(m, **kw):
    return dataclasses.replace(m, **kw)


def _set(arr, idx, value):
    a = np.array(arr, dtype=np.float64, copy=True)
    a[idx] = value
    return a


@st.composite
def corrupted(draw):
    """(payload, expected reason)."""
    m = _message(n=draw(st.integers(2, 5)), seed=draw(st.integers(0, 1000)))
    n, k = len(m.ids), len(m.info_ids)
    # (unknown_sender is the receiving agent's check, not the validation's)
    kind = draw(st.sampled_from([r for r in REJECTION_REASONS if r != "unknown_sender"]))
    bad_float = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    if kind == "not_message":
        return draw(st.sampled_from([None, 3, "msg", {"sender": "robot_1"},
                                     dataclasses.asdict(m)])), kind
    if kind == "sender":
        return _replace(m, sender=draw(st.sampled_from(["", None, 7, b"robot_1"]))), kind
    if kind == "self":
        return _replace(m, sender="robot_0"), kind
    if kind == "stamp":
        return _replace(m, stamp=draw(st.sampled_from([np.nan, np.inf, None, "1.0", True]))), kind
    if kind == "future":
        return _replace(m, stamp=NOW + draw(st.floats(1e-3, 1e6))), kind
    if kind == "stale":
        return _replace(m, stamp=NOW - LIMITS.max_age - draw(st.floats(1e-3, 1e6))), kind
    if kind == "sigma":
        return _replace(m, sigma=draw(st.sampled_from([0.0, -0.1, np.nan, np.inf, None, "s"]))), \
            kind
    if kind == "shape":
        field = draw(st.sampled_from(["ids", "x", "P", "info_ids", "u", "U"]))
        how = draw(st.sampled_from(["rows", "cols", "list", "dtype", "ndim"]))
        a = getattr(m, field)
        if how == "rows":  # one row too many (states) or too few (ids): lengths disagree
            b = a[:-1] if field in ("ids", "info_ids") else np.concatenate([a, a[:1]])
        elif how == "cols":
            b = a[..., :-1] if a.ndim > 1 else a.reshape(-1, 1)
        elif how == "list":
            b = a.tolist()
        elif how == "dtype":
            b = a.astype(str) if field not in ("ids", "info_ids") else a.astype(np.float64)
        else:
            b = a[None]
        return _replace(m, **{field: b}), kind
    if kind == "nonfinite":
        field = draw(st.sampled_from(["x", "P", "u", "U"]))
        a = getattr(m, field)
        i = draw(st.integers(0, (n if field in ("x", "P") else k) - 1))
        j = draw(st.integers(0, 3))
        idx = (i, j) if a.ndim == 2 else (i, j, draw(st.integers(0, 3)))
        return _replace(m, **{field: _set(a, idx, bad_float)}), kind
    if kind == "out_of_range":
        field = draw(st.sampled_from(["x", "P"]))
        a = getattr(m, field)
        i = draw(st.integers(0, n - 1))
        big = draw(st.floats(1e13, 1e300)) * draw(st.sampled_from([1.0, -1.0]))
        if field == "x":
            return _replace(m, x=_set(a, (i, draw(st.integers(0, 3))), big)), kind
        return _replace(m, P=_set(_set(a, (i, 0, 1), big), (i, 1, 0), big)), kind
    if kind == "ids":
        if draw(st.booleans()):
            ids = m.ids.copy()
            ids[-1] = ids[0]
            return _replace(m, ids=ids), kind
        info = m.info_ids.copy()
        info[0] = m.ids.max() + 1 + draw(st.integers(0, 100))
        return _replace(m, info_ids=info), kind
    if kind == "asymmetric":
        field = draw(st.sampled_from(["P", "U"]))
        a = getattr(m, field).copy()
        i = draw(st.integers(0, len(a) - 1))
        r, c = draw(st.sampled_from([(0, 1), (0, 2), (1, 3), (2, 3)]))
        a[i, r, c] += draw(st.floats(1e-3, 10.0)) * (1.0 + np.abs(a[i]).max())
        return _replace(m, **{field: a}), kind
    if kind == "not_pd":
        if draw(st.booleans()):
            P = m.P.copy()
            i = draw(st.integers(0, n - 1))
            v = np.random.default_rng(i).normal(size=4)
            P[i] = np.outer(v, v) * draw(st.sampled_from([1.0, -1.0]))  # rank 1 or negative
            return _replace(m, P=P), kind
        U = m.U.copy()
        U[0][np.ix_([0, 2], [0, 2])] = [[1.0, 1.0], [1.0, 1.0]]  # singular position block
        return _replace(m, U=U), kind
    # info_structure
    if draw(st.booleans()):
        u = m.u.copy()
        u[0, draw(st.sampled_from([1, 3]))] = draw(st.floats(1.0, 1e3)) * (1 + np.abs(u).max())
        return _replace(m, u=u), kind
    U = m.U.copy()
    r, c = draw(st.sampled_from([(0, 1), (1, 1), (2, 3), (3, 3), (1, 3)]))
    val = draw(st.floats(0.1, 10.0)) * (1 + np.abs(U[0]).max())
    U[0, r, c] = U[0, c, r] = U[0, r, c] + val
    return _replace(m, U=U), kind


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_every_malformed_message_is_rejected_with_its_reason(case):
    payload, reason = case
    with pytest.raises(MessageRejected) as e:
        validate_message(payload, receiver="robot_0", now=NOW, limits=LIMITS)
    assert e.value.reason == reason


def _agent(name="robot_0"):
    return FusionAgent(name, beam_angles=np.linspace(-np.pi, np.pi, 8, endpoint=False),
                       range_max=8.0)


def _warm(agent):
    """A few periods with two static targets so the agent has confirmed tracks."""
    z = np.array([[1.0, 1.0], [3.0, -1.0]])
    R = np.broadcast_to(0.01 * np.eye(2), (2, 2, 2))
    for k in range(6):
        agent.observe_detections(NOW - 0.5 + 0.1 * k, z, R, 0.05)
    agent.observe_detections(NOW, z, R, 0.05)


def _state(agent):
    tr, g = agent.local_tracks(), agent.global_tracks()
    return tr.ids.tolist(), tr.x.tobytes(), tr.P.tobytes(), g.ids.tolist(), g.x.tobytes()


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_malformed_message_is_counted_and_harmless(case):
    payload, reason = case
    a, twin = _agent(), _agent()
    _warm(a)
    _warm(twin)
    before = a.stats
    a.fuse([payload], NOW)
    twin.fuse([], NOW)
    after = a.stats
    assert after[f"messages_rejected_{reason}"] == before[f"messages_rejected_{reason}"] + 1
    assert after["messages_received"] == before["messages_received"] + 1
    assert after["messages_accepted"] == before["messages_accepted"]
    assert _state(a) == _state(twin)
    # ... and the agent keeps working: a valid message from a neighbour is fused next.
    good = make_message("robot_1", NOW, 0.05, twin.local_tracks(), np.zeros(0, np.int64),
                        np.zeros((0, 2)), np.zeros((0, 2, 2)))
    a.fuse([good], NOW)
    assert a.stats["messages_accepted"] == after["messages_accepted"] + 1


def test_older_than_last_fused_is_rejected_out_of_order():
    a = _agent()
    _warm(a)
    m_new, m_old = _message(stamp=NOW - 0.1), _message(stamp=NOW - 0.3)
    a.fuse([m_new], NOW)
    a.fuse([m_old, m_new], NOW)  # older, then a duplicate of the fused one
    assert a.stats["messages_rejected_out_of_order"] == 2


def test_several_from_one_sender_in_one_delivery_keep_the_newest():
    a = _agent()
    _warm(a)
    a.fuse([_message(stamp=NOW - 0.1), _message(stamp=NOW - 0.3)], NOW)
    s = a.stats
    assert s["messages_accepted"] == 1 and s["messages_superseded"] == 1
    a.fuse([_message(stamp=NOW - 0.2)], NOW)  # older than the one kept
    assert a.stats["messages_rejected_out_of_order"] == 1


@st.composite
def extreme_valid(draw):
    """Valid messages with magnitudes across many decades, placed on the agent's tracks."""
    n = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    own = np.array([[1.0, 1.0], [3.0, -1.0]])
    pos = own[rng.integers(0, 2, n)] + rng.normal(0, 1, (n, 2)) * 10.0 ** draw(
        st.floats(-6, 4))
    x = np.zeros((n, 4))
    x[:, [0, 2]] = pos
    x[:, [1, 3]] = rng.normal(0, 1, (n, 2)) * 10.0 ** draw(st.floats(-6, 4))
    Qm, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    # + 0.0 turns -0.0 into 0.0: numpy's uniform refuses (low, high) = (0.0, -0.0)
    lo, hi = sorted([draw(st.floats(-9, 9)) + 0.0, draw(st.floats(-9, 9)) + 0.0])
    ev = 10.0 ** rng.uniform(lo, hi, (n, 4))
    P = np.einsum("ij,nj,kj->nik", Qm, ev, Qm)
    k = draw(st.integers(0, n))
    ang = rng.uniform(0, np.pi, k)
    Rr = np.stack([np.stack([np.cos(ang), -np.sin(ang)], -1),
                   np.stack([np.sin(ang), np.cos(ang)], -1)], -2)
    rev = 10.0 ** rng.uniform(-8, 8, (k, 2))
    R = np.einsum("kij,kj,klj->kil", Rr, rev, Rr)
    z = pos[:k] + rng.normal(0, 1, (k, 2)) * np.sqrt(rev)
    tr = TrackSet(np.arange(n) + 5, x, P)
    sigma = 10.0 ** draw(st.floats(-6, 6))
    return make_message("robot_1", NOW - draw(st.floats(0, 0.9)), sigma, tr, tr.ids[:k], z, R)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(extreme_valid(), st.sampled_from(["dkcf", "dkcf-adaptive", "dkcf-adaptive-info",
                                         "dkcf-adaptive-tc", "ci"]))
def test_valid_extreme_messages_never_break_the_agent(msg, variant):
    from trackers.variants import make_agent

    a = make_agent(variant, "robot_0", beam_angles=np.linspace(-np.pi, np.pi, 8, endpoint=False),
                   range_max=8.0)
    _warm(a)
    try:
        validate_message(msg, receiver="robot_0", now=NOW, limits=a.consensus.limits)
    except MessageRejected:
        return  # out of the accepted bounds: covered by the test above
    g = a.fuse([msg], NOW)
    tr = a.local_tracks()
    assert np.isfinite(tr.x).all() and np.isfinite(g.x).all() and np.isfinite(g.P).all()
    assert (np.linalg.eigvalsh(tr.P)[:, 0] > 0).all()
    # the agent keeps running
    _ = a.observe_detections(NOW + 0.1, np.array([[1.0, 1.0]]), 0.01 * np.eye(2)[None], 0.05)
    a.fuse([], NOW + 0.1)


def _spd(rng, n, d, log_lo, log_hi):
    """``n`` symmetric ``d x d`` matrices with eigenvalues spread over [10^lo, 10^hi] and a
    random sign of the smallest, so some are (nearly) singular or indefinite."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, d, d)))
    ev = 10.0 ** rng.uniform(log_lo, log_hi, (n, d))
    ev[:, 0] *= rng.choice([1.0, 1.0, -1.0], n) * 10.0 ** rng.uniform(-16, 0, n)
    A = np.einsum("nij,nj,nkj->nik", Q, ev, Q)
    return 0.5 * (A + np.swapaxes(A, 1, 2))


def test_positive_definiteness_agrees_with_the_eigenvalue_definition():
    """Messages are accepted exactly when every P and every U position block has smallest
    eigenvalue above pd_rtol times the largest (the definition, by numpy's eigvalsh)."""
    rng = np.random.default_rng(7)
    limits = MessageLimits(pd_rtol=1e-12, max_abs_cov=1e300, max_abs_info=1e300,
                           max_abs_state=1e300)
    outcomes = set()
    for _ in range(300):
        n = int(rng.integers(1, 4))
        k = int(rng.integers(0, n + 1))
        P = _spd(rng, n, 4, -3, 3)
        R_pos = _spd(rng, k, 2, -3, 3)
        U = np.zeros((k, 4, 4))
        U[:, ::2, ::2] = R_pos
        u = np.zeros((k, 4))
        m = Message("robot_1", NOW, 0.1, np.arange(n), np.zeros((n, 4)), P,
                    np.arange(k), u, U)

        def pd(A):
            e = np.linalg.eigvalsh(A)
            return bool((e[:, 0] > limits.pd_rtol * np.abs(e).max(axis=1)).all())

        want = pd(P) and (k == 0 or pd(R_pos))
        try:
            validate_message(m, receiver="robot_0", now=NOW, limits=limits)
            got = True
        except MessageRejected as e:
            assert e.reason in ("not_pd", "out_of_range")  # R = U^-1 may exceed the bound
            got = e.reason != "not_pd"
        assert got == want
        outcomes.add(want)
    assert outcomes == {True, False}


def test_validated_arrays_are_independent_private_copies():
    m = _message()
    v = validate_message(m, receiver="robot_0", now=NOW, limits=LIMITS)
    before = {f: getattr(v, f).copy() for f in ("x", "P", "u", "U")}
    for f in ("x", "P", "u", "U"):
        getattr(v, f)[...] = -7.0  # writing one array changes neither the others nor m
        for g, value in before.items():
            if g != f:
                np.testing.assert_array_equal(getattr(v, g), value)
        np.testing.assert_array_equal(getattr(m, f), before[f])
        getattr(v, f)[...] = before[f]


def _many(n, k, seed=3):
    """A valid message with n tracks (ids in shuffled order) and k of them with information."""
    rng = np.random.default_rng(seed)
    ids = rng.permutation(n) * 7 + 3
    x = rng.normal(0, 3, size=(n, 4))
    A = rng.normal(size=(n, 4, 4)) * 0.2
    P = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(4)
    tr = TrackSet(ids, x, 0.5 * (P + np.swapaxes(P, 1, 2)))
    info = rng.choice(ids, size=k, replace=False)
    z = rng.normal(size=(k, 2))
    R = np.broadcast_to(np.array([[0.02, 0.003], [0.003, 0.01]]), (k, 2, 2))
    return make_message("robot_1", NOW - 0.1, 0.05, tr, info, z, R)


@pytest.mark.parametrize("n,k", [(1, 1), (5, 3), (40, 0), (40, 33), (300, 120)])
def test_info_rows_and_id_checks_for_small_and_large_messages(n, k):
    """Both id-check paths of the kernel (pairwise comparisons for a handful of tracks,
    sorting beyond 32): the info rows are the brute-force positions, and a repeated id or an
    info id that is no track id is rejected as ``ids``."""
    m = _many(n, k)
    v = validate_for_fusion(m, receiver="robot_0", now=NOW, limits=LIMITS)
    ids = m.ids.tolist()
    assert v.info_rows.tolist() == [ids.index(i) for i in m.info_ids.tolist()]
    np.testing.assert_array_equal(v.message.u, m.u)
    np.testing.assert_array_equal(v.message.U, m.U)
    z, R = measurements_from_information(m.u, m.U)
    np.testing.assert_array_equal(v.z, z)
    np.testing.assert_array_equal(v.R, R)
    if n > 1:
        dup = m.ids.copy()
        dup[-1] = dup[0]
        with pytest.raises(MessageRejected) as e:
            validate_message(_replace(m, ids=dup), receiver="robot_0", now=NOW, limits=LIMITS)
        assert e.value.reason == "ids"
    if k:
        info = m.info_ids.copy()
        info[-1] = m.ids.max() + 1
        with pytest.raises(MessageRejected) as e:
            validate_message(_replace(m, info_ids=info), receiver="robot_0", now=NOW,
                             limits=LIMITS)
        assert e.value.reason == "ids"
    if k > 1:
        info = m.info_ids.copy()
        info[-1] = info[0]
        with pytest.raises(MessageRejected) as e:
            validate_message(_replace(m, info_ids=info), receiver="robot_0", now=NOW,
                             limits=LIMITS)
        assert e.value.reason == "ids"


def test_other_array_types_give_the_same_validated_message():
    """Arrays of other integer / float types, unpickled arrays (whose dtype is an equal copy
    of numpy's) and non-contiguous views are converted: the result is the float64 one."""
    m = _message()
    ref = validate_message(m, receiver="robot_0", now=NOW, limits=LIMITS)
    variants = [
        _replace(m, ids=m.ids.astype(np.int32), info_ids=m.info_ids.astype(np.uint16)),
        _replace(m, x=np.asfortranarray(m.x), P=m.P.transpose(0, 2, 1).copy().transpose(0, 2, 1)),
        pickle.loads(pickle.dumps(m)),
    ]
    for payload in variants:
        v = validate_message(payload, receiver="robot_0", now=NOW, limits=LIMITS)
        for f in ("ids", "x", "P", "info_ids", "u", "U"):
            np.testing.assert_array_equal(getattr(v, f), getattr(ref, f))
            assert getattr(v, f).dtype == getattr(ref, f).dtype
    big = _replace(m, ids=m.ids.astype(np.uint64) + np.uint64(2 ** 63))
    with pytest.raises(MessageRejected) as e:
        validate_message(big, receiver="robot_0", now=NOW, limits=LIMITS)
    assert e.value.reason == "out_of_range"


def test_too_many_tracks_are_rejected_as_shape():
    m = _many(12, 2)
    with pytest.raises(MessageRejected) as e:
        validate_message(m, receiver="robot_0", now=NOW,
                         limits=dataclasses.replace(LIMITS, max_tracks=11))
    assert e.value.reason == "shape" and "max_tracks" in str(e.value)
    validate_message(m, receiver="robot_0", now=NOW,
                     limits=dataclasses.replace(LIMITS, max_tracks=12))


def test_barely_positive_definite_is_decided_by_the_eigenvalue_test():
    """A P whose smallest eigenvalue lies between pd_rtol and pd_rtol + the fast proof's
    margin (relative to the largest) fails the fast proof and passes the exact test; just
    below pd_rtol it is rejected."""
    limits = MessageLimits(pd_rtol=1e-12)
    Q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(4, 4)))
    m = _message(n=1)
    for lam, ok in ((5e-11, True), (5e-13, False)):
        P = (Q * np.array([lam, 1.0, 1.0, 1.0])) @ Q.T
        P = 0.5 * (P + P.T)
        payload = _replace(m, P=P[None], info_ids=m.info_ids[:0], u=m.u[:0], U=m.U[:0])
        if ok:
            validate_message(payload, receiver="robot_0", now=NOW, limits=limits)
        else:
            with pytest.raises(MessageRejected) as e:
                validate_message(payload, receiver="robot_0", now=NOW, limits=limits)
            assert e.value.reason == "not_pd"
