"""Message channel between robots in simulated time: latency, jitter, drops, range.

Each :meth:`Network.send` broadcasts one opaque payload to every other agent. For each
receiver, independently: the copy is discarded when the two robots are farther apart than
``max_range`` at send time (counted as ``out_of_range``), otherwise dropped with probability
``drop_prob``, otherwise queued with latency ``U[latency_mean - latency_jitter,
latency_mean + latency_jitter]`` (uniform, so the latency is bounded, has exactly the mean
``latency_mean`` and is never negative because ``latency_jitter <= latency_mean`` is enforced).

Which pairs are linked at all is the ``topology`` (``"all"``: every pair, the default;
``"ring"``: each robot with its two neighbours in the agents' order, cyclically; ``"line"``:
the same without closing the ring); copies to unlinked receivers are counted as ``no_link``.
With ``occlusion`` a copy is also lost (``occluded``) when the straight line between the two
robots at send time touches a static obstacle (:meth:`Network.for_scenario` wires the arena's
obstacles in). Range, occlusion and position updates make links appear and disappear as the
robots move. Every send draws the same random numbers whatever the links, so changing the
topology never shifts another copy's drop or latency.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from trackers.numerics.checks import is_real

__all__ = ["TOPOLOGIES", "Network", "NetworkSpec", "linked"]


@dataclass(frozen=True)
class NetworkSpec:
    """Channel parameters (s, m). Defaults: a Wi-Fi/ROS link like the paper's, noticeably
    delayed (0.15 s mean, +-0.05 s), 2 % loss, unlimited range."""

    latency_mean: float = 0.15
    """Mean one-way latency in s (>= 0)."""
    latency_jitter: float = 0.05
    """Half-width in s of the uniform latency distribution around the mean
    (0 <= latency_jitter <= latency_mean; std = latency_jitter / sqrt(3))."""
    drop_prob: float = 0.02
    """Probability that one copy of a message is lost, in [0, 1]."""
    max_range: float = math.inf
    """Maximum distance in m between sender and receiver at send time (> 0; inf = unlimited)."""
    topology: str = "all"
    """Which pairs are linked: "all", "ring" or "line" (neighbours in the agents' order)."""
    occlusion: bool = False
    """Whether static obstacles between two robots block their link (at send time)."""

    def __post_init__(self) -> None:
        for name in ("latency_mean", "latency_jitter", "drop_prob", "max_range"):
            v = getattr(self, name)
            if not is_real(v):
                raise ValueError(f"NetworkSpec.{name} must be a number, got {v!r}")
            if math.isnan(v):
                raise ValueError(f"NetworkSpec.{name} must not be NaN, got {v!r}")
        for name in ("latency_mean", "latency_jitter"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"NetworkSpec.{name} must be finite and >= 0, got {v!r}")
        if self.latency_jitter > self.latency_mean:
            raise ValueError(
                f"NetworkSpec.latency_jitter must be <= latency_mean (latency is never "
                f"negative), got latency_jitter={self.latency_jitter!r}, "
                f"latency_mean={self.latency_mean!r}"
            )
        if not 0.0 <= self.drop_prob <= 1.0:
            raise ValueError(f"NetworkSpec.drop_prob must be in [0, 1], got {self.drop_prob!r}")
        if not self.max_range > 0:
            raise ValueError(f"NetworkSpec.max_range must be > 0 (inf = unlimited), got "
                             f"{self.max_range!r}")
        if self.topology not in TOPOLOGIES:
            raise ValueError(f"NetworkSpec.topology must be one of {TOPOLOGIES}, got "
                             f"{self.topology!r}")
        if not isinstance(self.occlusion, bool):
            raise ValueError(f"NetworkSpec.occlusion must be true or false, got "  # noqa: TRY004
                             f"{self.occlusion!r}")


#: Link topologies of :class:`NetworkSpec`.
TOPOLOGIES = ("all", "ring", "line")


def linked(topology: str, n: int, i: int, j: int) -> bool:
    """Whether agents ``i != j`` of ``n`` (in the agents' order) are linked in ``topology``."""
    if topology == "all":
        return True
    d = abs(i - j)
    return d == 1 or (topology == "ring" and n > 2 and d == n - 1)


_STAT_KEYS = (
    "sent", "queued", "dropped", "out_of_range", "no_link", "occluded", "delivered",
    "latency_sum", "latency_max",
)


class Network:
    """Broadcast channel among ``agents`` with the latency/drop/range model of ``spec``.

    All times are simulated seconds. Every :meth:`send` draws exactly two uniforms per other
    agent (drop, latency) from ``rng`` in the order of ``agents``, whether or not the copy is
    in range, so a run is a deterministic function of the seed and the call sequence.
    Payloads are opaque: stored and returned as the same objects, never copied or inspected.
    """

    def __init__(self, spec: NetworkSpec, agents: Sequence[str], rng: np.random.Generator,
                 blocked: Callable[[tuple[float, float], tuple[float, float]], bool] | None = None):
        if not isinstance(spec, NetworkSpec):
            raise TypeError(f"spec must be a NetworkSpec, got {type(spec).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        names = list(agents)
        bad = [a for a in names if not isinstance(a, str)]
        if bad:
            raise ValueError(f"agent names must be str, got {bad!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"agent names must be unique, got {names!r}")
        if not names:
            raise ValueError("agents must not be empty")
        if spec.occlusion and blocked is None:
            raise ValueError("NetworkSpec.occlusion needs the obstacles: build the network with "
                             "Network.for_scenario(scenario, rng) or pass blocked=")
        self._spec = spec
        self._rng = rng
        self._blocked = blocked if spec.occlusion else None
        self._agents = tuple(names)
        self._index = {a: i for i, a in enumerate(names)}
        self._pos = np.full((len(names), 2), np.nan)
        # per sender: the receivers' indices and names, in the order of agents, and whether the
        # topology links them
        n = len(names)
        self._others = [[(j, b) for j, b in enumerate(names) if j != i] for i in range(n)]
        self._links = [[linked(spec.topology, n, i, j) for j, _ in self._others[i]]
                       for i in range(n)]
        self._all_linked = spec.topology == "all"
        self._inbox: dict[str, list[tuple[float, int, float, object]]] = {a: [] for a in names}
        self._seq = 0
        self._stats = {a: dict.fromkeys(_STAT_KEYS, 0) for a in names}
        for s in self._stats.values():
            s["latency_sum"] = 0.0
            s["latency_max"] = 0.0

    @classmethod
    def for_scenario(cls, scenario, rng: np.random.Generator) -> Network:
        """The network of ``scenario`` (a :class:`~dkcf_env.world.scenario.Scenario`): its
        spec and agents, and its static obstacles as the occluders of ``occlusion``."""
        arena = scenario.arena
        obstacles = (*arena.boxes, *arena.cylinders)

        def blocked(p: tuple[float, float], q: tuple[float, float]) -> bool:
            return any(o.segment_distance(p, q) <= 0.0 for o in obstacles)

        return cls(scenario.network, scenario.agents, rng, blocked=blocked)

    @property
    def spec(self) -> NetworkSpec:
        return self._spec

    @property
    def agents(self) -> tuple[str, ...]:
        return self._agents

    @property
    def stats(self) -> dict[str, dict[str, int | float]]:
        """Per agent (a copy): as sender ``sent`` (send calls), ``queued`` / ``dropped`` /
        ``out_of_range`` / ``no_link`` / ``occluded`` (copies); as receiver ``delivered`` (copies handed out by
        :meth:`deliver`), ``latency_sum`` / ``latency_max`` (s, over delivered copies) and
        ``pending`` (copies waiting in its inbox)."""
        out = {}
        for a, s in self._stats.items():
            d = dict(s)
            d["pending"] = len(self._inbox[a])
            out[a] = d
        return out

    def _check_agent(self, name: str, role: str) -> int:
        try:
            return self._index[name]
        except (KeyError, TypeError):
            raise ValueError(f"unknown {role} agent {name!r}; known: {list(self._agents)}") from None

    @staticmethod
    def _check_time(t: float) -> float:
        if type(t) is float:  # the common case: only finiteness to check
            if math.isfinite(t):
                return t
            raise ValueError(f"t must be a finite number, got {t!r}")
        if not is_real(t) or not math.isfinite(t):
            raise ValueError(f"t must be a finite number, got {t!r}")
        return float(t)

    def update_positions(self, positions: Mapping[str, np.ndarray]) -> None:
        """Set the world (x, y) in m of some or all agents; used for the range check.
        All entries are validated before any is stored."""
        new = []
        for name, xy in positions.items():
            i = self._check_agent(name, "position")
            a = np.asarray(xy, dtype=float)
            if a.shape != (2,):
                raise ValueError(f"position of {name!r} must be a finite (2,) array, got {xy!r}")
            x, y = a.tolist()  # Python floats: cheaper than numpy calls on two numbers
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"position of {name!r} must be a finite (2,) array, got {xy!r}")
            new.append((i, x, y))
        pos = self._pos
        for i, x, y in new:
            pos[i, 0] = x
            pos[i, 1] = y

    def update_positions_trusted(self, xy: np.ndarray) -> None:
        """:meth:`update_positions` for a trusted caller (the harness passing the env's own
        true poses): ``xy`` (N, >= 2) finite float world positions in m (first two columns
        used) of every agent, in the order of :attr:`agents`; nothing is checked."""
        self._pos[:] = xy[:, :2]

    def send(self, sender: str, payload: object, t: float) -> int:
        """Broadcast ``payload`` at time ``t`` (s) to every other agent; return the number of
        copies queued (linked, in range, not occluded and not dropped). With a finite
        ``max_range`` or ``occlusion`` the positions of the sender and of every receiver must
        have been set."""
        i = self._check_agent(sender, "sender")
        t = self._check_time(t)
        spec = self._spec
        others = self._others[i]
        blocked = self._blocked
        if (spec.max_range < math.inf or blocked is not None) and others:
            idx = [i, *(j for j, _ in others)]
            pos = self._pos[idx]
            missing = [self._agents[k] for k, p in zip(idx, pos) if np.isnan(p[0])]
            if missing:
                raise ValueError(f"no position set for agent(s) {missing}; call update_positions")
            in_range = (np.hypot(*(pos[1:] - pos[0]).T) <= spec.max_range).tolist()
            p0 = tuple(pos[0].tolist())
            visible = (None if blocked is None else
                       [not blocked(p0, tuple(p.tolist())) for p in pos[1:]])
        else:
            in_range = visible = None
        links = None if self._all_linked else self._links[i]
        u = self._rng.random((len(others), 2)).tolist()
        seq = self._seq
        self._seq += 1
        st = self._stats[sender]
        st["sent"] += 1
        queued = 0
        for k, (_, name) in enumerate(others):
            u_drop, u_lat = u[k]
            if links is not None and not links[k]:
                st["no_link"] += 1
            elif in_range is not None and not in_range[k]:
                st["out_of_range"] += 1
            elif visible is not None and not visible[k]:
                st["occluded"] += 1
            elif u_drop < spec.drop_prob:
                st["dropped"] += 1
            else:
                lat = spec.latency_mean + spec.latency_jitter * (2.0 * u_lat - 1.0)
                heapq.heappush(self._inbox[name], (t + lat, seq, lat, payload))
                queued += 1
        st["queued"] += queued
        return queued

    def deliver(self, receiver: str, t: float) -> list:
        """Pop and return every payload for ``receiver`` that has arrived by time ``t`` (s)
        (arrival = send time + latency <= t), in arrival order, ties by send order. Each copy
        is returned once."""
        self._check_agent(receiver, "receiver")
        t = self._check_time(t)
        box = self._inbox[receiver]
        st = self._stats[receiver]
        out = []
        while box and box[0][0] <= t:
            _, _, lat, payload = heapq.heappop(box)
            out.append(payload)
            st["latency_sum"] += lat
            st["latency_max"] = max(st["latency_max"], lat)
        st["delivered"] += len(out)
        return out

    def pending(self, receiver: str) -> int:
        """Number of copies queued for ``receiver`` that have not been delivered yet."""
        self._check_agent(receiver, "receiver")
        return len(self._inbox[receiver])
