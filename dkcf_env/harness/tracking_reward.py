"""A tracking-quality reward for active-perception research: the env's reward plus how well each
robot's tracking agent tracks the objects right now.

The env itself runs no tracker (:mod:`dkcf_env.world.rewards` pays coverage). This wrapper runs
one agent of a variant per robot on the env's own observations, passes their messages over the
env's network exactly as an episode does (observe, send, deliver, fuse), and adds per robot and
step::

    weight * (tracked - false_weight * false)

``tracked``: objects within ``threshold`` metres of one of the robot's global tracks (an optimal
one-to-one assignment); ``false``: global tracks assigned to no object. Track positions are in
the robot's map frame and the objects' in the world frame, which coincide at t = 0, so a
drifting robot's error counts against it, as in the metrics. With ``weight = 1`` and
``false_weight = 1`` the per-step term is the number of matches minus false tracks, the
per-frame core of MOTA.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper
from scipy.optimize import linear_sum_assignment

from dkcf_env.harness.metrics import DEFAULT_THRESHOLD

__all__ = ["TrackingRewardWrapper", "tracking_quality"]


def tracking_quality(track_xy: np.ndarray, object_xy: np.ndarray, threshold: float,
                     false_weight: float) -> float:
    """``tracked - false_weight * false`` for tracks ``(k, 2)`` and objects ``(m, 2)`` (m): an
    optimal one-to-one assignment of tracks to objects, pairs farther than ``threshold``
    excluded."""
    k, m = len(track_xy), len(object_xy)
    if k == 0:
        return 0.0
    if m == 0:
        return -false_weight * k
    d = np.linalg.norm(track_xy[:, None, :] - object_xy[None, :, :], axis=2)
    cost = np.where(d <= threshold, d, threshold * 1e6)
    rows, cols = linear_sum_assignment(cost)
    matched = int(np.count_nonzero(d[rows, cols] <= threshold))
    return float(matched - false_weight * (k - matched))


class TrackingRewardWrapper(BaseParallelWrapper):
    """Adds :func:`tracking_quality` of each robot's global tracks to the env's reward.

    Args:
        env: a :class:`~dkcf_env.world.env.DkcfTrackingEnv` (``obs_mode="dict"``: the agents
            read the Dict observation), possibly wrapped.
        variant: the tracking variant of every robot's agent.
        weight: scale of the tracking term (>= 0). ``weight=1`` with the env's
            ``reward="visible"`` pays both coverage and tracking.
        false_weight: cost of a false track relative to a tracked object (>= 0).
        threshold: match distance (m, > 0); the metrics' default.
        use_map: give the detectors the arena's map, as episodes do.
        agent_overrides: dotted agent overrides (``{"detector.eps": 0.2}``).

    After each ``step``, ``infos[agent]["tracking_quality"]`` holds the term before weighting
    and :attr:`agents_by_name` the tracking agents (e.g. for their global tracks).
    """

    def __init__(self, env, variant: str = "dkcf-adaptive", *, weight: float = 1.0,
                 false_weight: float = 1.0, threshold: float = DEFAULT_THRESHOLD,
                 use_map: bool = True, agent_overrides: Mapping[str, Any] | None = None):
        super().__init__(env)
        for name, v, lo_open in (("weight", weight, False), ("false_weight", false_weight, False),
                                 ("threshold", threshold, True)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or \
                    (lo_open and v == 0):
                raise ValueError(f"TrackingRewardWrapper: {name} must be finite and "
                                 f"{'> 0' if lo_open else '>= 0'}, got {v!r}")
        u = env.unwrapped
        if getattr(u, "obs_mode", "dict") != "dict":
            raise ValueError("TrackingRewardWrapper needs obs_mode='dict' (the agents read the "
                             "Dict observation)")
        self.variant, self.weight, self.false_weight = variant, float(weight), float(false_weight)
        self.threshold = float(threshold)
        self._use_map, self._agent_overrides = use_map, dict(agent_overrides or {})
        self._make_agents()  # a bad variant or override fails here, before any episode
        self._network = None

    def _make_agents(self) -> None:
        """One agent per robot, built as an episode builds them (the arena map, the team)."""
        from dkcf_env.harness.rollout import make_agents

        sc = self.env.unwrapped.scenario
        self.agents_by_name, _ = make_agents(sc, sc.agents, self.variant, self._use_map,
                                             self._agent_overrides)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._make_agents()
        self._network = self.env.unwrapped.make_network()
        self._track(obs, infos)
        return obs, infos

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        quality = self._track(obs, infos)
        rewards = {a: r + self.weight * quality.get(a, 0.0) for a, r in rewards.items()}
        return obs, rewards, terms, truncs, infos

    def _track(self, obs: Mapping, infos: Mapping) -> dict[str, float]:
        """One control period of the agents (observe, send, deliver, fuse) and each robot's
        tracking quality; written into ``infos[agent]["tracking_quality"]``."""
        if not obs:
            return {}
        first = next(iter(infos.values()))
        t = float(first["t"])
        object_xy = np.asarray(first["objects"]["pos"], np.float64)
        net = self._network
        net.update_positions({a: np.asarray(infos[a]["true_pose"][:2]) for a in infos})
        for a, agent in self.agents_by_name.items():
            if a in obs:
                agent.observe(obs[a], t)
        for a, agent in self.agents_by_name.items():
            if a in obs and (msg := agent.outbox(t)) is not None:
                net.send(a, msg, t)
        out = {}
        for a, agent in self.agents_by_name.items():
            if a not in obs:
                continue
            tracks = agent.fuse(net.deliver(a, t), t)
            out[a] = tracking_quality(tracks.x[:, [0, 2]], object_xy, self.threshold,
                                      self.false_weight)
            infos[a]["tracking_quality"] = out[a]
        return out
