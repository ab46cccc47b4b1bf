"""A scripted explorer: random waypoints in free space, reached with lidar obstacle avoidance.

The policy sees only its robot's observation (believed pose and scan) and the static map of
the scenario (where the walls and obstacles are, to place waypoints); it draws from its own
generator and never sees tracks, so it behaves the same whatever tracker runs beside it.

Each control period it scores candidate headings in the robot frame: a heading is open when
the corridor of the robot's width along it is free for ``lookahead`` metres in the current
scan. It takes the open heading closest to the waypoint bearing (or the most open one when
none is), turns towards it and drives at a speed that falls with the free distance ahead.
When the scan shows the robot has not moved for ``stuck_after`` seconds, it backs up, turns
towards the most open side and picks a new waypoint; an unreached waypoint is dropped after
``waypoint_timeout`` seconds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dkcf_env.lidar import beam_angles
from dkcf_env.scenario import RobotSpec, Scenario, get_scenario

__all__ = ["ExplorerConfig", "ExplorerPolicy", "make_explorers", "run_explorer_episode"]


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class ExplorerConfig:
    """Tuning of :class:`ExplorerPolicy` (m, s, rad).

    Attributes:
        waypoint_margin: clearance of waypoints from walls and obstacles. Default 0.7.
        waypoint_min_distance: a new waypoint is at least this far from the robot. Default 2.5.
        reach_radius: a waypoint closer than this is reached. Default 0.4.
        waypoint_timeout: drop a waypoint not reached in this time. Default 30.
        clearance: extra width beside the robot's radius that a corridor must keep. Default 0.1.
        lookahead: a heading is open when its corridor is free this far. Default 1.0.
        n_headings: candidate headings over +-max_heading. Default 49.
        max_heading: largest candidate heading from the robot's x axis. Default 3 pi / 4.
        speed_fraction: cruise speed as a fraction of v_max. Default 0.8.
        turn_gain: omega = turn_gain * heading error (clipped to omega_max). Default 2.0.
        stuck_after: no scan change for this long means stuck. Default 2.0.
        backup_time: duration of the escape manoeuvre. Default 1.5.
    """

    waypoint_margin: float = 0.7
    waypoint_min_distance: float = 2.5
    reach_radius: float = 0.4
    waypoint_timeout: float = 30.0
    clearance: float = 0.1
    lookahead: float = 1.0
    n_headings: int = 49
    max_heading: float = 0.75 * math.pi
    speed_fraction: float = 0.8
    turn_gain: float = 2.0
    stuck_after: float = 2.0
    backup_time: float = 1.5


class ExplorerPolicy:
    """Waypoint explorer for one robot.

    Args:
        scenario: the scenario (preset name or Scenario) the robot lives in.
        robot: the robot's agent name, index, or its RobotSpec (must be in the scenario).
        rng: the policy's own generator (e.g. ``env.unwrapped.policy_rng(agent)``).
        config: tuning, default :class:`ExplorerConfig()`.

    Call it with the robot's observation dict; it returns ``np.array([v, omega], float32)``.
    """

    def __init__(self, scenario: str | Scenario, robot: str | int | RobotSpec,
                 rng: np.random.Generator, config: ExplorerConfig = ExplorerConfig()) -> None:
        sc = get_scenario(scenario)
        if isinstance(robot, RobotSpec):
            spec = robot
        elif isinstance(robot, str):
            names = [r.name for r in sc.robots]
            if robot not in names:
                raise ValueError(f"unknown robot {robot!r}; robots: {names}")
            spec = sc.robots[names.index(robot)]
        elif isinstance(robot, int) and 0 <= robot < len(sc.robots):
            spec = sc.robots[robot]
        else:
            raise ValueError(f"robot must be a name, an index or a RobotSpec, got {robot!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {rng!r}")
        self.scenario, self.spec, self.config, self.rng = sc, spec, config, rng
        self.dt = sc.physics.control_period
        self._angles = beam_angles(spec.lidar)
        self._heads = np.linspace(-config.max_heading, config.max_heading, config.n_headings)
        # Only (heading, beam) pairs with the beam in front of the heading (cos > 0) can block
        # it, so the corridor test runs on those pairs alone: flat arrays grouped by heading.
        rel = self._angles[None, :] - self._heads[:, None]
        front = np.cos(rel) > 0.0
        self._pair_beam = np.nonzero(front)[1]
        self._pair_sin = np.sin(rel)[front]
        self._pair_cos = np.cos(rel)[front]
        counts = front.sum(axis=1)
        self._pair_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._heading_seen = counts > 0  # False: no beam within 90 degrees (narrow lidar)
        self._all_seen = bool(self._heading_seen.all())
        self._half_width = spec.radius + config.clearance
        self._stuck_n = max(2, round(config.stuck_after / self.dt))
        self._scans: deque[np.ndarray] = deque(maxlen=self._stuck_n)
        self.waypoint: np.ndarray | None = None
        self._waypoint_age = 0.0
        self._escape_left = 0.0
        self._escape_turn = 1.0
        self.n_waypoints = 0
        self.n_escapes = 0

    # ------------------------------------------------------------------ waypoints
    def _new_waypoint(self, xy: np.ndarray) -> np.ndarray:
        arena, cfg = self.scenario.arena, self.config
        hx, hy = arena.half_extent
        m = cfg.waypoint_margin
        best, best_d = None, -1.0
        for _ in range(200):
            p = np.array([self.rng.uniform(-hx + m, hx - m), self.rng.uniform(-hy + m, hy - m)])
            if not arena.free((float(p[0]), float(p[1])), m):
                continue
            d = float(np.hypot(*(p - xy)))
            if d >= cfg.waypoint_min_distance:
                best = p
                break
            if d > best_d:
                best, best_d = p, d
        if best is None:  # a tiny or crowded arena: the centre will do
            best = np.zeros(2)
        self.waypoint, self._waypoint_age = best, 0.0
        self.n_waypoints += 1
        return best

    # ------------------------------------------------------------------ control
    def _free_distance(self, scan: np.ndarray) -> np.ndarray:
        """(n_headings,) distance the robot-wide corridor along each heading is free (m)."""
        rmax = self.spec.lidar.range_max
        r = scan[self._pair_beam]
        forward = r * self._pair_cos
        blocked = np.abs(r * self._pair_sin) < self._half_width
        blocked &= forward > 0.0
        values = np.where(blocked, forward, rmax)
        if len(values) == 0:
            return np.full(len(self._heads), rmax)
        # a heading no blocked beam limits is free out to range_max (behind-beams never block)
        free = np.minimum.reduceat(values, np.minimum(self._pair_start, len(values) - 1))
        return free if self._all_seen else np.where(self._heading_seen, free, rmax)

    def _moved(self, scan: np.ndarray) -> bool:
        """False when the scan has hardly changed over the last stuck_after seconds."""
        self._scans.append(scan)
        if len(self._scans) < self._stuck_n:
            return True
        change = np.abs(scan - self._scans[0])
        # median > 0.01 decided by counting, exactly: with more than half of the values above
        # 0.01 both middle order statistics are; with fewer than half, neither is.
        above, n = int(np.count_nonzero(change > 0.01)), len(change)
        if 2 * above > n + 1:
            return True
        if 2 * above < n - 1:
            return False
        return float(np.median(change)) > 0.01

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg, spec = self.config, self.spec
        scan = np.asarray(obs["scan"], dtype=float)
        pose = np.asarray(obs["pose"], dtype=float)
        xy, yaw = pose[:2], float(pose[2])
        if self.waypoint is None:
            self._new_waypoint(xy)
        self._waypoint_age += self.dt

        free = self._free_distance(scan)
        if self._escape_left > 0.0:
            self._escape_left -= self.dt
            return np.array([-0.3 * spec.v_max, self._escape_turn * 0.6 * spec.omega_max],
                            dtype=np.float32)
        if not self._moved(scan):
            self.n_escapes += 1
            self._escape_left = cfg.backup_time
            left, right = free[self._heads > 0].max(), free[self._heads < 0].max()
            self._escape_turn = 1.0 if left >= right else -1.0
            self._scans.clear()
            self._new_waypoint(xy)
            return np.array([-0.3 * spec.v_max, 0.0], dtype=np.float32)

        to_goal = self.waypoint - xy
        if np.hypot(*to_goal) < cfg.reach_radius or self._waypoint_age > cfg.waypoint_timeout:
            to_goal = self._new_waypoint(xy) - xy
        bearing = float(_wrap(math.atan2(to_goal[1], to_goal[0]) - yaw))
        need = min(cfg.lookahead, float(np.hypot(*to_goal)))
        open_ = free >= need
        if open_.any():
            cost = np.abs(_wrap(self._heads - bearing))
            heading = float(self._heads[np.argmin(np.where(open_, cost, np.inf))])
        else:
            heading = float(self._heads[np.argmax(free)])
        ahead = float(free[np.argmin(np.abs(self._heads - heading))])
        slow = min(1.0, max(0.0, (ahead - 0.2) / 1.2))
        align = max(0.0, math.cos(heading)) ** 2
        v = cfg.speed_fraction * spec.v_max * slow * align
        omega = max(-spec.omega_max, min(spec.omega_max, cfg.turn_gain * heading))
        return np.array([v, omega], dtype=np.float32)


def make_explorers(env) -> dict[str, ExplorerPolicy]:
    """One explorer per agent of a reset env, each on the env's policy stream for that agent."""
    u = env.unwrapped
    return {a: ExplorerPolicy(u.scenario, a, u.policy_rng(a)) for a in u.possible_agents}


def run_explorer_episode(scenario: str | Scenario = "paper", seed: int = 0,
                         max_cycles: int | None = None) -> dict[str, object]:
    """Step one episode with an explorer per robot; return a summary.

    Returns a dict with ``scenario``, ``seed``, ``cycles``, ``seconds`` (simulated),
    ``wall_seconds``, ``mujoco_warnings`` (total of data.warning counters) and per agent
    ``agents[name]``: ``distance`` (true path length, m), ``reward`` (sum), ``mean_visible``
    (objects per step), ``pose_error_mean`` / ``pose_error_max`` (believed vs true position, m),
    ``waypoints`` and ``escapes`` of its explorer.
    """
    import time

    from dkcf_env.env import parallel_env

    env = parallel_env(scenario=scenario, max_cycles=max_cycles)
    try:
        obs, infos = env.reset(seed=seed)
        policies = make_explorers(env)
        agents = list(env.possible_agents)
        last = {a: infos[a]["true_pose"][:2].copy() for a in agents}
        dist = dict.fromkeys(agents, 0.0)
        reward = dict.fromkeys(agents, 0.0)
        err = {a: [] for a in agents}
        cycles = 0
        t0 = time.perf_counter()
        while env.agents:
            obs, rewards, _, _, infos = env.step({a: policies[a](obs[a]) for a in env.agents})
            cycles += 1
            for a in agents:
                xy = infos[a]["true_pose"][:2]
                dist[a] += float(np.hypot(*(xy - last[a])))
                last[a] = xy.copy()
                reward[a] += rewards[a]
                err[a].append(float(np.hypot(*(obs[a]["pose"][:2] - xy))))
        wall = time.perf_counter() - t0
        warnings = int(sum(w.number for w in env.unwrapped.data.warning))
    finally:
        env.close()
    return {
        "scenario": env.scenario.name,
        "seed": seed,
        "cycles": cycles,
        "seconds": cycles * env.control_period,
        "wall_seconds": wall,
        "mujoco_warnings": warnings,
        "agents": {
            a: {
                "distance": dist[a],
                "reward": reward[a],
                "mean_visible": reward[a] / max(cycles, 1),
                "pose_error_mean": float(np.mean(err[a])) if err[a] else 0.0,
                "pose_error_max": float(np.max(err[a])) if err[a] else 0.0,
                "waypoints": policies[a].n_waypoints,
                "escapes": policies[a].n_escapes,
            }
            for a in agents
        },
    }
