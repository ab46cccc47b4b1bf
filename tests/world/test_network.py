"""Network channel: latency/drop statistics against sampling bounds, ordering, range, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import binom, kstest

from dkcf_env.world.network import Network, NetworkSpec
from dkcf_env.world.scenario import get_scenario

AB = ["a", "b"]


def _net(agents=AB, seed=0, **kw):
    return Network(NetworkSpec(**kw), agents, np.random.default_rng(seed))


def _arrivals(net, receiver, t_end, step=1e-4):
    """Deliver on a fine time grid; return [(payload, delivery time)] in delivery order."""
    out = []
    for t in np.arange(0.0, t_end + step, step):
        out.extend((p, t) for p in net.deliver(receiver, float(t)))
    return out


def test_latency_distribution_and_bounds():
    spec = {"latency_mean": 0.15, "latency_jitter": 0.05, "drop_prob": 0.0}
    net = _net(**spec)
    n = 2000
    sends = {}
    for i in range(n):
        t = i * 1e-3
        sends[i] = t
        assert net.send("a", i, t) == 1
    got = _arrivals(net, "b", n * 1e-3 + 0.3, step=1e-4)
    lat = np.array([t - sends[p] for p, t in got])
    assert sorted(p for p, _ in got) == list(range(n))  # each payload exactly once
    # never before send + (mean - jitter), never after send + (mean + jitter) (+ grid step)
    assert lat.min() >= 0.1 - 1e-12
    assert lat.max() <= 0.2 + 1e-4 + 1e-12
    # uniform on [0.1, 0.2] (grid adds at most 1e-4, well below the KS resolution here)
    assert kstest(lat - 0.5e-4, "uniform", args=(0.1, 0.1)).pvalue > 0.001
    st = net.stats["b"]
    assert st["delivered"] == n
    std = 0.05 / math.sqrt(3)
    assert abs(st["latency_sum"] / n - 0.15) < 4 * std / math.sqrt(n)
    assert 0.19 < st["latency_max"] <= 0.2


def test_zero_jitter_exact_latency():
    net = _net(latency_mean=0.2, latency_jitter=0.0, drop_prob=0.0)
    net.send("a", "x", 1.0)
    assert net.deliver("b", 1.2 - 1e-9) == []
    assert net.deliver("b", 1.2) == ["x"]
    assert net.deliver("b", 5.0) == []


def test_zero_latency_delivers_at_send_time():
    net = _net(latency_mean=0.0, latency_jitter=0.0, drop_prob=0.0)
    net.send("a", "now", 3.0)
    assert net.deliver("b", 2.999) == []
    assert net.deliver("b", 3.0) == ["now"]


@pytest.mark.parametrize("p", [0.0, 0.1, 0.5, 1.0])
def test_drop_rate_within_binomial_bounds(p):
    agents = ["a", "b", "c"]
    n_send, n_seeds, dropped = 1000, 8, 0
    for seed in range(n_seeds):
        net = _net(agents, seed=seed, drop_prob=p)
        queued = sum(net.send("a", i, 0.01 * i) for i in range(n_send))
        st = net.stats["a"]
        assert st["dropped"] + queued == 2 * n_send
        assert st["queued"] == queued
        assert st["sent"] == n_send
        got_b, got_c = net.deliver("b", 1e6), net.deliver("c", 1e6)
        assert len(got_b) + len(got_c) == queued
        assert net.deliver("a", 1e6) == []  # never to the sender itself
        dropped += st["dropped"]
    lo, hi = binom.interval(0.999, 2 * n_send * n_seeds, p)
    assert lo <= dropped <= hi


def test_delivery_in_arrival_order():
    kw = {"latency_mean": 0.5, "latency_jitter": 0.5, "drop_prob": 0.0}
    fine = _net(seed=9, **kw)
    bulk = _net(seed=9, **kw)
    for net in (fine, bulk):
        for i in range(300):
            net.send("a", i, 0.002 * i)  # sends overlap heavily in flight
    by_grid = [p for p, _ in _arrivals(fine, "b", 2.0, step=1e-5)]
    at_once = bulk.deliver("b", 2.0)
    assert at_once == by_grid
    assert at_once != sorted(at_once)  # jitter reordered messages relative to send order


def test_ties_broken_by_send_order():
    net = _net(["a", "b", "c"], latency_mean=0.1, latency_jitter=0.0, drop_prob=0.0)
    for i in range(5):
        net.send("a", ("a", i), 0.0)
        net.send("c", ("c", i), 0.0)
    expected = [("a", 0), ("c", 0), ("a", 1), ("c", 1), ("a", 2), ("c", 2), ("a", 3), ("c", 3),
                ("a", 4), ("c", 4)]
    assert net.deliver("b", 0.1) == expected


def test_partial_delivery_and_once_only():
    net = _net(latency_mean=0.1, latency_jitter=0.0, drop_prob=0.0)
    for i in range(10):
        net.send("a", i, 0.1 * i)
    assert net.pending("b") == 10
    first = net.deliver("b", 0.55)
    assert first == [0, 1, 2, 3, 4]
    assert net.deliver("b", 0.55) == []
    assert net.deliver("b", 10.0) == [5, 6, 7, 8, 9]
    assert net.pending("b") == 0
    assert net.stats["b"]["delivered"] == 10
    assert net.stats["b"]["pending"] == 0


def test_range_cutoff_at_send_time():
    net = _net(["a", "b", "c"], latency_mean=0.1, latency_jitter=0.0, drop_prob=0.0,
               max_range=5.0)
    net.update_positions({"a": np.array([0.0, 0.0]), "b": np.array([3.0, 4.0]),
                          "c": np.array([6.0, 0.0])})
    assert net.send("a", "m1", 0.0) == 1  # b at exactly 5 m is in range, c at 6 m is not
    net.update_positions({"c": np.array([1.0, 0.0])})  # c moves in range while m1 flies
    assert net.deliver("c", 1.0) == []
    assert net.deliver("b", 1.0) == ["m1"]
    assert net.stats["a"]["out_of_range"] == 1
    assert net.send("a", "m2", 1.0) == 2
    net.update_positions({"b": np.array([100.0, 0.0])})  # b leaves after m2 was sent
    assert net.deliver("b", 2.0) == ["m2"]
    assert net.deliver("c", 2.0) == ["m2"]


def test_range_requires_positions():
    net = _net(["a", "b"], max_range=10.0)
    net.update_positions({"a": np.zeros(2)})
    with pytest.raises(ValueError, match="'b'"):
        net.send("a", 1, 0.0)
    # unlimited range needs no positions
    assert _net(["a", "b"], drop_prob=0.0).send("a", 1, 0.0) == 1


def test_payload_is_opaque():
    net = _net(["a", "b"], latency_mean=0.1, latency_jitter=0.0, drop_prob=0.0)
    p1, p2 = {"x": np.arange(3)}, {"x": None}  # unorderable, equal arrival times
    net.send("a", p1, 0.0)
    net.send("a", p2, 0.0)
    out = net.deliver("b", 1.0)
    assert out[0] is p1 and out[1] is p2


def _trace(seed):
    net = _net(["a", "b", "c"], seed=seed)
    net.update_positions({"a": np.zeros(2), "b": np.ones(2), "c": -np.ones(2)})
    trace = []
    for k in range(200):
        t = 0.1 * k
        for s in net.agents:
            net.send(s, (s, k), t)
        for r in net.agents:
            trace.append((t, r, tuple(net.deliver(r, t))))
    return trace, net.stats


def test_deterministic_per_seed_and_different_across_seeds():
    a, sa = _trace(42)
    b, sb = _trace(42)
    c, _ = _trace(43)
    assert a == b and sa == sb
    assert a != c


def test_stream_independent_of_range():
    """The same seed gives the same latencies/drops whether or not some copies are out of
    range (two draws per other agent per send, always)."""
    kw = {"latency_mean": 0.2, "latency_jitter": 0.1, "drop_prob": 0.3}
    near = Network(NetworkSpec(**kw, max_range=10.0), ["a", "b", "c"], np.random.default_rng(1))
    far = Network(NetworkSpec(**kw, max_range=10.0), ["a", "b", "c"], np.random.default_rng(1))
    near.update_positions({"a": np.zeros(2), "b": np.ones(2), "c": np.ones(2)})
    far.update_positions({"a": np.zeros(2), "b": np.ones(2), "c": np.full(2, 50.0)})
    for i in range(100):
        near.send("a", i, 0.05 * i)
        far.send("a", i, 0.05 * i)
    assert near.deliver("b", 100.0) == far.deliver("b", 100.0)
    assert far.deliver("c", 100.0) == []


def test_unknown_agents_and_bad_times_raise():
    net = _net()
    with pytest.raises(ValueError, match="'zed'"):
        net.send("zed", 1, 0.0)
    with pytest.raises(ValueError, match="'zed'"):
        net.deliver("zed", 0.0)
    with pytest.raises(ValueError, match="'zed'"):
        net.pending("zed")
    with pytest.raises(ValueError, match="'zed'"):
        net.update_positions({"a": np.zeros(2), "zed": np.zeros(2)})
    for bad in (math.nan, math.inf, -math.inf, "1.0", None):
        with pytest.raises(ValueError, match="t must be"):
            net.send("a", 1, bad)
        with pytest.raises(ValueError, match="t must be"):
            net.deliver("b", bad)
    with pytest.raises(ValueError, match="'a'"):
        net.update_positions({"a": np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match="'a'"):
        net.update_positions({"a": np.zeros(3)})
    assert net.stats["a"]["sent"] == 0 and net.pending("b") == 0  # nothing was corrupted


def test_bad_positions_are_atomic():
    net = _net(["a", "b"], max_range=1.0, drop_prob=0.0)
    net.update_positions({"a": np.zeros(2), "b": np.array([0.5, 0.0])})
    with pytest.raises(ValueError, match="'b'"):
        net.update_positions({"a": np.array([100.0, 0.0]), "b": np.array([np.inf, 0.0])})
    assert net.send("a", 1, 0.0) == 1  # a's position was not moved by the failed call


@pytest.mark.parametrize("agents", [[], ["a", "a"], ["a", 3]])
def test_bad_agent_lists(agents):
    with pytest.raises(ValueError, match="agent"):
        Network(NetworkSpec(), agents, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"latency_mean": -0.1}, "latency_mean"),
        ({"latency_mean": math.inf}, "latency_mean"),
        ({"latency_jitter": -0.01}, "latency_jitter"),
        ({"latency_mean": 0.1, "latency_jitter": 0.2}, "latency_jitter"),
        ({"drop_prob": 1.5}, "drop_prob"),
        ({"drop_prob": -0.1}, "drop_prob"),
        ({"drop_prob": math.nan}, "drop_prob"),
        ({"max_range": 0.0}, "max_range"),
        ({"max_range": -5.0}, "max_range"),
        ({"max_range": "far"}, "max_range"),
    ],
)
def test_invalid_spec_raises(kwargs, field):
    with pytest.raises(ValueError, match=field) as exc:
        NetworkSpec(**kwargs)
    assert repr(kwargs[field]) in str(exc.value)


def test_spec_defaults_are_paper_like():
    s = NetworkSpec()
    assert 0.1 <= s.latency_mean <= 0.2
    assert 0 < s.latency_jitter <= s.latency_mean
    assert 0 < s.drop_prob < 0.1
    assert s.max_range == math.inf
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.drop_prob = 0.5  # type: ignore[misc]


def test_stats_are_python_numbers():
    net = Network(NetworkSpec(), ["a", "b", "c"], np.random.default_rng(0))
    for k in range(20):
        net.send("a", k, 0.1 * k)
    net.deliver("b", 10.0)
    st = net.stats["b"]
    assert type(st["latency_sum"]) is float and type(st["latency_max"]) is float
    assert all(type(net.stats["a"][k]) is int for k in ("sent", "queued", "dropped"))


def test_trusted_positions_equal_checked_positions():
    """update_positions_trusted stores what update_positions stores (range decisions and
    the random stream identical)."""
    a, b = _net(max_range=1.0, seed=5), _net(max_range=1.0, seed=5)
    for xy in ([[0.0, 0.0, 0.3], [0.5, 0.5, 1.0]], [[0.0, 0.0, 0.0], [2.0, 0.0, -1.0]]):
        xy = np.array(xy)
        a.update_positions({"a": xy[0, :2], "b": xy[1, :2]})
        b.update_positions_trusted(xy)
        assert a.send("a", "m", 0.0) == b.send("a", "m", 0.0)
    assert a.stats == b.stats


def test_time_types_give_the_same_schedule_and_errors():
    """The float fast path of the time check: Python floats, ints and numpy scalars of the
    same value deliver the same payloads at the same times, and every non-finite time is
    refused with the same message whatever its type."""
    def run(conv):
        net = Network(NetworkSpec(latency_mean=0.1, latency_jitter=0.05, drop_prob=0.3),
                      ["a", "b"], np.random.default_rng(7))
        got = []
        for k in range(40):
            net.send("a", k, conv(k))
            got.append(net.deliver("b", conv(k)))
        return got, net.stats
    ref = run(float)
    for conv in (int, np.float64, np.int64, np.float32):
        assert run(conv) == ref
    net = Network(NetworkSpec(), ["a", "b"], np.random.default_rng(0))
    for bad in (math.nan, np.float64(math.inf), np.float32(-math.inf)):
        with pytest.raises(ValueError) as e:
            net.send("a", 1, bad)
        assert str(e.value) == f"t must be a finite number, got {bad!r}"


# ----------------------------------------------------------------------------- topology, occlusion
def _topology_net(topology="all", n=4, seed=3, **kw):
    from dkcf_env.world.network import Network, NetworkSpec

    spec = NetworkSpec(latency_mean=0.0, latency_jitter=0.0, drop_prob=0.3, topology=topology,
                       **kw)
    return Network(spec, [f"r{i}" for i in range(n)], np.random.default_rng(seed))


@pytest.mark.parametrize(("topology", "expect"), [
    ("all", {"r1", "r2", "r3"}), ("ring", {"r1", "r3"}), ("line", {"r1"})])
def test_topology_decides_who_hears_whom(topology, expect):
    from dkcf_env.world.network import NetworkSpec

    spec = NetworkSpec(latency_mean=0.0, latency_jitter=0.0, drop_prob=0.0, topology=topology)
    from dkcf_env.world.network import Network

    net = Network(spec, ["r0", "r1", "r2", "r3"], np.random.default_rng(0))
    net.send("r0", "m", 0.0)
    got = {a for a in ("r1", "r2", "r3") if net.deliver(a, 0.0) == ["m"]}
    assert got == expect
    assert net.stats["r0"]["no_link"] == 3 - len(expect)


def test_topology_never_shifts_the_random_draws_of_linked_pairs():
    """The ring's links drop and delay exactly the copies the all-to-all network does."""
    full, ring = _topology_net("all"), _topology_net("ring")
    for k in range(200):
        for net in (full, ring):
            net.send("r0", k, float(k))
    full_r1 = full.deliver("r1", 1e9)
    assert ring.deliver("r1", 1e9) == full_r1 and 0 < len(full_r1) < 200
    assert ring.deliver("r2", 1e9) == []


def test_occlusion_blocks_links_behind_obstacles_and_they_come_back():
    """Two robots either side of the paper's box 0: no copy gets through; once one has moved
    into the open, the link is back (links appear and disappear as robots move)."""
    from dkcf_env.world.network import Network

    sc = get_scenario("paper").with_overrides({"network.occlusion": True,
                                               "network.drop_prob": 0.0})
    net = Network.for_scenario(sc, np.random.default_rng(0))
    box = sc.arena.boxes[0]
    cx, cy = box.center
    net.update_positions({"robot_0": np.array([cx - 1.5, cy]), "robot_1": np.array([cx + 1.5, cy])})
    assert net.send("robot_0", "m", 0.0) == 0
    assert net.stats["robot_0"]["occluded"] == 1
    net.update_positions({"robot_1": np.array([cx + 1.5, cy + 2.0])})
    net.update_positions({"robot_0": np.array([cx - 1.5, cy + 2.0])})
    assert net.send("robot_0", "m", 1.0) == 1
    with pytest.raises(ValueError, match="for_scenario"):
        Network(sc.network, sc.agents, np.random.default_rng(0))


def test_bad_topology_is_named():
    from dkcf_env.world.network import NetworkSpec

    with pytest.raises(ValueError, match="NetworkSpec.topology"):
        NetworkSpec(topology="star")
    with pytest.raises(ValueError, match="NetworkSpec.occlusion"):
        NetworkSpec(occlusion="yes")


def test_an_episode_on_a_ring_with_occlusion_runs_and_counts_the_lost_links():
    """The tracking phase builds the same network as the env (its obstacles included)."""
    from dkcf_env.harness.rollout import run_episode

    overrides = {"network.occlusion": True, "network.topology": "ring"}
    res = run_episode("team4", "dkcf", seed=0, seconds=4.0, overrides=overrides)
    sent = res.recording.messages["sent"].sum()
    delivered = res.recording.messages["delivered"].sum()
    assert 0 < delivered <= 2 * sent  # a ring of 4: at most 2 of the 3 others hear a robot
