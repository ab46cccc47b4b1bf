"""GNN association against brute force and scipy, Mahalanobis cost against its definition."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from trackers.perception.association import (
    assign,
    associate,
    gate_threshold,
    gnn,
    mahalanobis_cost,
    solve_lsap,
)


def brute_force(cost, gate, preferred):
    """Best partial matching over admissible pairs: most preferred rows, most rows, least cost."""
    n, k = cost.shape
    best = None
    pairs = [(i, j) for i in range(n) for j in range(k) if cost[i, j] <= gate]
    for size in range(min(n, k) + 1):
        for subset in itertools.combinations(pairs, size):
            rows = [p[0] for p in subset]
            cols = [p[1] for p in subset]
            if len(set(rows)) < size or len(set(cols)) < size:
                continue
            key = (-sum(preferred[r] for r in rows), -size, sum(cost[p] for p in subset))
            if best is None or key < best:
                best = key
    return best


cost_values = st.one_of(
    st.floats(0, 20, allow_nan=False), st.sampled_from([0.0, 1.0, 2.5, 9.21, 13.8, np.inf])
)


@settings(max_examples=300, deadline=None)
@given(
    cost=arrays(np.float64, st.tuples(st.integers(1, 5), st.integers(1, 5)), elements=cost_values),
    gate=st.sampled_from([1.0, 5.99, 9.21, 13.8, 100.0]),
    pref_bits=st.integers(0, 31),
    use_pref=st.booleans(),
)
def test_assign_is_the_brute_force_optimum(cost, gate, pref_bits, use_pref):
    n, _k = cost.shape
    preferred = np.array([(pref_bits >> i) & 1 == 1 for i in range(n)]) if use_pref else None
    r, c = assign(cost, gate, preferred)
    assert len(set(r.tolist())) == len(r) and len(set(c.tolist())) == len(c)
    assert (cost[r, c] <= gate).all()
    assert (np.diff(r) > 0).all()
    pref = preferred if use_pref else np.zeros(n, bool)
    n_pref, size, total = brute_force(cost, gate, pref)
    assert -int(pref[r].sum()) == n_pref
    assert -len(r) == size
    assert cost[r, c].sum() == pytest.approx(total, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(n=st.integers(0, 6), k=st.integers(0, 6), seed=st.integers(0, 10_000))
def test_gnn_partitions_rows_and_columns(n, k, seed):
    cost = np.random.default_rng(seed).uniform(0, 20, (n, k))
    a = gnn(cost, 9.21)
    assert a.matches.shape == (len(a.matches), 2)
    rows = np.sort(np.concatenate([a.matches[:, 0], a.unmatched_rows]))
    cols = np.sort(np.concatenate([a.matches[:, 1], a.unmatched_cols]))
    np.testing.assert_array_equal(rows, np.arange(n))
    np.testing.assert_array_equal(cols, np.arange(k))


def test_gate_threshold_is_chi_square_quantile():
    for p in (0.9, 0.99, 0.999):
        assert gate_threshold(p) == pytest.approx(-2 * np.log(1 - p), rel=1e-12)
        assert gate_threshold(p, 4) == pytest.approx(chi2.ppf(p, 4))
    for p in (0.0, 1.0, -0.1, 2.0):
        with pytest.raises(ValueError):
            gate_threshold(p)


def test_mahalanobis_cost_matches_definition():
    rng = np.random.default_rng(0)
    n, k = 4, 5
    x = rng.normal(size=(n, 4))
    a = rng.normal(size=(n, 4, 4))
    P = a @ a.swapaxes(1, 2) + 0.1 * np.eye(4)
    z = rng.normal(size=(k, 2))
    b = rng.normal(size=(k, 2, 2))
    R = b @ b.swapaxes(1, 2) + 0.01 * np.eye(2)
    Hm = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    got = mahalanobis_cost(x, P, z, R)
    for i in range(n):
        for j in range(k):
            d = z[j] - Hm @ x[i]
            S = Hm @ P[i] @ Hm.T + R[j]
            assert got[i, j] == pytest.approx(d @ np.linalg.solve(S, d), rel=1e-10)


def test_associate_geometry():
    x = np.array([[0.0, 0, 0, 0], [5.0, 0, 5.0, 0]])
    P = np.stack([0.01 * np.eye(4)] * 2)
    z = np.array([[5.05, 4.95], [100.0, 100.0], [0.02, -0.03]])
    R = np.stack([0.0025 * np.eye(2)] * 3)
    a = associate(x, P, z, R, 0.99)
    np.testing.assert_array_equal(a.matches, [[0, 2], [1, 0]])
    np.testing.assert_array_equal(a.unmatched_cols, [1])
    assert len(a.unmatched_rows) == 0


# ---------------------------------------------------------------- compiled solver vs scipy
tie_values = st.one_of(st.integers(0, 3).map(float), st.floats(0, 10, allow_nan=False))


@settings(max_examples=400, deadline=None)
@given(cost=arrays(np.float64, st.tuples(st.integers(1, 7), st.integers(1, 7)),
                   elements=tie_values))
def test_solve_lsap_is_scipys_answer_ties_included(cost):
    """Small integer costs make many optima: the port must pick scipy's, pair for pair."""
    r, c = solve_lsap(cost)
    r0, c0 = linear_sum_assignment(cost)
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_array_equal(c, c0)


def test_solve_lsap_edge_cases():
    for shape in [(0, 3), (3, 0), (0, 0)]:
        r, c = solve_lsap(np.zeros(shape))
        assert len(r) == len(c) == 0
    np.testing.assert_array_equal(np.stack(solve_lsap(np.ones((4, 4)))), [range(4)] * 2)
    np.testing.assert_array_equal(np.stack(solve_lsap(np.array([[2.0, 1.0, 1.0]]))), [[0], [1]])
    np.testing.assert_array_equal(np.stack(solve_lsap(np.array([[1.0], [1.0]]))), [[0], [0]])
    inf_ok = np.array([[np.inf, 1.0], [2.0, np.inf]])  # feasible despite inf entries
    np.testing.assert_array_equal(np.stack(solve_lsap(inf_ok)),
                                  np.stack(linear_sum_assignment(inf_ok)))
    for bad in (np.array([[np.nan, 1.0]]), np.array([[-np.inf, 1.0]]),
                np.array([[np.inf, np.inf], [1.0, 2.0]])):
        with pytest.raises(ValueError):
            linear_sum_assignment(bad)
        with pytest.raises(ValueError):
            solve_lsap(bad)


@settings(max_examples=300, deadline=None)
@given(
    cost=arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 6)),
                elements=st.one_of(tie_values, st.just(np.inf), st.just(np.nan))),
    gate=st.sampled_from([0.5, 2.0, 3.0, 100.0]),
    pref_bits=st.integers(0, 63),
    use_pref=st.booleans(),
)
def test_assign_equals_scipy_on_the_documented_weighted_matrix(cost, gate, pref_bits, use_pref):
    """assign() is the documented construction solved by scipy, exactly (same pairs on ties)."""
    n, k = cost.shape
    preferred = np.array([(pref_bits >> i) & 1 == 1 for i in range(n)])
    valid = cost <= gate
    m = min(n, k)
    w = gate * m + 1.0
    if use_pref:
        weighted = np.where(valid, cost + np.where(preferred, 0.0, w * m)[:, None], w * (m + 1))
    else:
        weighted = np.where(valid, cost, w)
    r0, c0 = linear_sum_assignment(weighted)
    keep = valid[r0, c0]
    r, c = assign(cost, gate, preferred if use_pref else None)
    np.testing.assert_array_equal(r, r0[keep])
    np.testing.assert_array_equal(c, c0[keep])


def test_assign_one_element_and_nothing_admissible():
    r, c = assign(np.array([[1.0]]), 2.0)
    assert r.tolist() == [0] and c.tolist() == [0]
    for cost in (np.array([[3.0]]), np.full((2, 3), np.nan), np.full((3, 2), 9.0)):
        r, c = assign(cost, 2.0, np.ones(len(cost), bool))
        assert len(r) == len(c) == 0
    assert mahalanobis_cost(np.zeros((0, 4)), np.zeros((0, 4, 4)), np.zeros((2, 2)),
                            np.zeros((2, 2, 2))).shape == (0, 2)


def test_assign_rejects_preferred_of_the_wrong_length():
    """The compiled core reads ``preferred[i]`` for every row without bounds checks: a mask
    shorter than the rows must raise ValueError (the numpy version failed to broadcast it)
    instead of reading past it."""
    cost = np.array([[0.5, 9.0], [9.0, 0.5], [0.4, 0.6]])
    for bad in (np.ones(2, bool), np.ones(4, bool), np.ones((3, 1), bool)):
        with pytest.raises(ValueError, match="preferred"):
            assign(cost, 1.0, bad)
    r, c = assign(cost, 1.0, np.array([True, True, False]))
    assert r.tolist() == [0, 1] and c.tolist() == [0, 1]
