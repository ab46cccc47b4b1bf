"""Weight rules against hand-computed values and their defining properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackers.fusion import weights as wt


def _cov(pos_var_x, pos_var_y, vel_var=7.0):
    return np.diag([pos_var_x, vel_var, pos_var_y, vel_var])


def test_inverse_sigma_by_hand():
    # 1/sigma = (10, 5, 2.5), sum 17.5 -> (4/7, 2/7, 1/7)
    w = wt.inverse_sigma_weights(np.array([0.1, 0.2, 0.4]))
    np.testing.assert_allclose(w, [4 / 7, 2 / 7, 1 / 7])


def test_inverse_sigma_two_robots_by_hand():
    # self 0.5 m, neighbour 0.05 m: neighbour weight (1/0.05) / (1/0.5 + 1/0.05) = 20 / 22
    w = wt.inverse_sigma_weights(np.array([[0.5, 0.05]]))
    np.testing.assert_allclose(w, [[2 / 22, 20 / 22]])


def test_inverse_sigma_mask_renormalises_per_track():
    w = wt.inverse_sigma_weights(np.array([[0.1, 0.2, 0.4], [0.1, 0.2, 0.4]]),
                                 np.array([[True, True, True], [True, False, True]]))
    np.testing.assert_allclose(w[1], [0.8, 0.0, 0.2])  # 10 / 12.5, 0, 2.5 / 12.5


def test_inverse_trace_by_hand_uses_position_block():
    # position traces 0.1 and 0.3 (velocity variances ignored): 1/tr = (10, 10/3) -> (3/4, 1/4)
    P = np.stack([_cov(0.05, 0.05, 9.0), _cov(0.1, 0.2, 0.001)])
    np.testing.assert_allclose(wt.inverse_trace_weights(P), [0.75, 0.25])


def test_exponential_by_hand():
    # traces 0.1, 0.2 with tau = 0.1: exp(-1), exp(-2) normalised
    P = np.stack([_cov(0.05, 0.05), _cov(0.1, 0.1)])
    e1, e2 = np.exp(-1.0), np.exp(-2.0)
    np.testing.assert_allclose(wt.exponential_weights(P, tau=0.1), [e1 / (e1 + e2),
                                                                   e2 / (e1 + e2)])


def test_exponential_survives_huge_traces():
    P = np.stack([_cov(1e6, 1e6), _cov(2e6, 2e6)])
    w = wt.exponential_weights(P, tau=0.05)
    np.testing.assert_allclose(w, [1.0, 0.0])


def test_exponential_is_more_aggressive_than_inverse_trace():
    """The limitations section: the exponential rule suppresses a moderately uncertain
    neighbour much more than the trace rule does."""
    P = np.stack([_cov(0.01, 0.01), _cov(0.2, 0.2)])
    assert wt.exponential_weights(P, tau=0.05)[1] < 0.1 * wt.inverse_trace_weights(P)[1]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1e-3, 1e3), min_size=1, max_size=6),
       st.lists(st.booleans(), min_size=6, max_size=6))
def test_weights_sum_to_one_and_favour_the_better(sig, avail):
    sigma = np.array(sig)
    mask = np.array([True] + avail[1:len(sig)])
    for w in (wt.inverse_sigma_weights(sigma, mask),
              wt.inverse_trace_weights(np.stack([_cov(s * s, s * s) for s in sigma]), mask),
              wt.exponential_weights(np.stack([_cov(s * s, s * s) for s in sigma]), mask,
                                     tau=1.0)):
        assert w.sum() == pytest.approx(1.0)
        assert np.all(w[~mask] == 0) and np.all(w >= 0)
        a = np.flatnonzero(mask)
        order = np.argsort(sigma[a], kind="stable")
        assert np.all(np.diff(w[a][order]) <= 1e-12)  # smaller sigma, larger weight


def test_invalid_inputs_raise():
    with pytest.raises(ValueError, match="sigma"):
        wt.inverse_sigma_weights(np.array([0.1, 0.0]))
    with pytest.raises(ValueError, match="sigma"):
        wt.inverse_sigma_weights(np.array([0.1, np.nan]))
    with pytest.raises(ValueError, match="self"):
        wt.inverse_sigma_weights(np.array([0.1, 0.2]), np.array([False, True]))
    with pytest.raises(ValueError, match="tau"):
        wt.exponential_weights(np.stack([np.eye(4)]), tau=0.0)


def test_row_kernel_edge_cases():
    """One entry (self only) weighs 1; equal scores tie exactly; an invalid available score
    is refused (False) while an unavailable one is not read."""
    out = np.empty(1)
    for rule in (wt.INVERSE_SIGMA, wt.INVERSE_TRACE, wt.EXPONENTIAL):
        assert wt.row_weights(rule, np.array([0.3]), np.array([True]), 0.1, out)
        assert out[0] == 1.0
    out = np.empty(3)
    assert wt.row_weights(wt.INVERSE_SIGMA, np.array([0.2, 0.2, 0.2]), np.ones(3, bool), 1.0,
                          out)
    assert out[0] == out[1] == out[2] == 1.0 / 3.0
    assert wt.row_weights(wt.EXPONENTIAL, np.array([0.0, 0.0, np.nan]),
                          np.array([True, True, False]), 1.0, out)
    assert out.tolist() == [0.5, 0.5, 0.0]
    for rule, bad in ((wt.INVERSE_SIGMA, 0.0), (wt.INVERSE_TRACE, -1.0), (wt.EXPONENTIAL, -1e-9),
                      (wt.INVERSE_SIGMA, np.inf), (wt.EXPONENTIAL, np.nan)):
        assert not wt.row_weights(rule, np.array([0.1, bad]), np.ones(2, bool), 1.0, out[:2])
