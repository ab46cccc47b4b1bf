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

The per-scan work (corridor test of every heading, the stuck test, the choice of heading) is
two compiled kernels; waypoints and the final command stay in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dkcf_env.world.lidar import beam_angles
from dkcf_env.world.scenario import RobotSpec, Scenario, get_scenario
from trackers.numerics.angles import wrap_shifted_jit
from trackers.numerics.jit import jit

__all__ = ["ExplorerConfig", "ExplorerPolicy", "make_explorers", "run_explorer_episode"]


#: Scan dtypes the explorer's kernel reads directly (anything else is converted to float64).
_SCAN_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


@jit
def _scan_test(scan, beam_start, pair_head, pair_abs_sin, pair_cos, half_width, rmax,
               free, ring, slot, oldest):
    """Free distance of every heading in ``scan`` (n,) (float32 or float64, read as float64)
    into ``free`` (n_headings,), and the stuck test.

    The (heading, beam) pairs with the beam in front of the heading are grouped by beam
    (``beam_start`` (n + 1,)) and, within a beam, sorted by ``|sin(beam - heading)|``; a pair
    blocks when ``|r sin| < half_width`` and ``r cos > 0``, and the free distance of a heading is
    the least ``r cos`` of its blocking pairs (``rmax`` when none). For a beam with r > 0,
    ``r |sin|`` grows along its sorted pairs (rounding is monotonic), so the walk stops at the
    first pair that is too far aside: the same minimum as testing every pair.

    Stuck test (when ``slot >= 0``): ``scan`` is stored in ``ring[slot]``; with ``oldest >= 0``
    the result says whether the median of ``|scan - ring[oldest]|`` exceeds 0.01 (decided by
    counting, exactly as np.median would). Returns ``moved``, True when not tested."""
    free[:] = rmax
    for j in range(scan.shape[0]):
        r = np.float64(scan[j])
        if not r > 0.0:  # r <= 0 or NaN: r cos is never > 0
            continue
        for p in range(beam_start[j], beam_start[j + 1]):
            if not r * pair_abs_sin[p] < half_width:
                break
            forward = r * pair_cos[p]
            h = pair_head[p]
            if forward > 0.0 and forward < free[h]:
                free[h] = forward
    moved = True
    if slot >= 0:
        row = ring[slot]
        for j in range(scan.shape[0]):
            row[j] = np.float64(scan[j])
        if oldest >= 0:
            moved = _changed(row, ring[oldest])
    return moved


@jit
def _changed(scan, old):
    """``np.median(np.abs(scan - old)) > 0.01``, from counting (and, when exactly half of the
    changes exceed 0.01, from the two middle order statistics)."""
    n = scan.shape[0]
    above = 0
    nan = False
    lo_max, hi_min = -np.inf, np.inf  # largest change <= 0.01, smallest > 0.01
    for j in range(n):
        c = abs(scan[j] - old[j])
        if c > 0.01:
            above += 1
            hi_min = min(hi_min, c)
        elif c <= 0.01:
            lo_max = max(lo_max, c)
        else:
            nan = True
    if 2 * above > n + 1:
        return True
    if 2 * above < n - 1:
        return False
    if nan or n == 0:  # the median of changes with a NaN is NaN
        return False
    if n % 2 == 1:  # the middle change is the least above 0.01, or the largest not above
        return 2 * above == n + 1
    return (lo_max + hi_min) / 2.0 > 0.01


@jit
def _steer(free, heads, dx, dy, yaw, lookahead, reach_radius, expired):
    """Heading (one of ``heads``, rad) and the free distance ``ahead`` along it towards the goal
    ``(dx, dy)`` (map frame, from the robot) at robot yaw ``yaw``: the open heading
    (``free >= min(lookahead, distance)``) closest to the goal bearing (first on ties), else
    the most open one. Returns ``(False, 0, 0)`` instead when the goal is closer than
    ``reach_radius`` or ``expired``: the caller draws a new one."""
    d = np.hypot(dx, dy)
    if d < reach_radius or expired:
        return False, 0.0, 0.0
    bearing = wrap_shifted_jit(math.atan2(dy, dx) - yaw)
    need = d if d < lookahead else lookahead  # noqa: FURB136 - Python's min(lookahead, d)
    n = heads.shape[0]
    best, k = np.inf, -1
    for i in range(n):
        if free[i] >= need:
            c = abs(wrap_shifted_jit(heads[i] - bearing))
            if k < 0 or c < best or (np.isnan(c) and not np.isnan(best)):
                best, k = c, i
    if k < 0:  # none open: argmax (first maximum, a NaN first)
        k = 0
        for i in range(1, n):
            if np.isnan(free[k]):
                break
            if free[i] > free[k] or np.isnan(free[i]):
                k = i
    return True, heads[k], free[k]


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
        # it: grouped by beam, each beam's pairs by increasing |sin| (see _scan_test).
        rel = self._angles[None, :] - self._heads[:, None]
        front = np.cos(rel) > 0.0
        head, beam = np.nonzero(front)
        abs_sin = np.abs(np.sin(rel)[front])
        order = np.lexsort((abs_sin, beam))
        self._pair_head = head[order].astype(np.int64)
        self._pair_abs_sin = abs_sin[order]
        self._pair_cos = np.cos(rel)[front][order]
        self._beam_start = np.searchsorted(beam[order], np.arange(len(self._angles) + 1)
                                           ).astype(np.int64)
        self._half_width = spec.radius + config.clearance
        self._stuck_n = max(2, round(config.stuck_after / self.dt))
        # the last stuck_n scans (a ring: _n_scans of them from row _first_scan on)
        self._scans = np.zeros((self._stuck_n, len(self._angles)))
        self._first_scan = self._n_scans = 0
        # _scan_test's arguments between the scan and the free distances
        self._scan_args = (self._beam_start, self._pair_head, self._pair_abs_sin,
                           self._pair_cos, self._half_width, spec.lidar.range_max)
        self._free = np.empty(len(self._heads))  # free distances of the last call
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
        """(n_headings,) distance the robot-wide corridor along each heading is free (m);
        ``scan`` (n_beams,) float64."""
        free = np.empty(len(self._heads))
        _scan_test(scan, *self._scan_args, free, self._scans, -1, -1)
        return free

    def _push_scan(self) -> tuple[int, int]:
        """Make room for the next scan in the ring: ``(its row, row of the scan stuck_n - 1
        scans before it, or -1 while fewer are kept)``."""
        n, first, count = self._stuck_n, self._first_scan, self._n_scans
        if count < n:
            self._n_scans = count + 1
            return (first + count) % n, first if count + 1 == n else -1
        self._first_scan = (first + 1) % n  # the oldest scan is dropped
        return first, self._first_scan

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        scan, pose = obs["scan"], obs["pose"]
        if not (type(scan) is np.ndarray and scan.dtype in _SCAN_DTYPES
                and scan.flags.c_contiguous):  # the kernel reads float32 / float64 as float64
            scan = np.ascontiguousarray(scan, dtype=float)
        px, py, yaw = (pose if type(pose) is np.ndarray and pose.dtype.kind == "f"
                       else np.asarray(pose, dtype=float)).tolist()
        return self.command(scan, px, py, yaw)

    def command(self, scan: np.ndarray, px: float, py: float, yaw: float) -> np.ndarray:
        """The call for a trusted caller (the harness): ``scan`` a C-contiguous float32 or
        float64 (n_beams,) array, the believed pose ``px``, ``py``, ``yaw`` Python floats;
        returns ``np.array([v, omega], float32)`` as a call with that observation does."""
        cfg, spec = self.config, self.spec
        if self.waypoint is None:
            self._new_waypoint(np.array([px, py]))
        self._waypoint_age += self.dt

        if self._escape_left > 0.0:
            self._escape_left -= self.dt
            return np.array([-0.3 * spec.v_max, self._escape_turn * 0.6 * spec.omega_max],
                            dtype=np.float32)
        slot, oldest = self._push_scan()
        free = self._free
        moved = _scan_test(scan, *self._scan_args, free, self._scans, slot, oldest)
        if not moved:
            self.n_escapes += 1
            self._escape_left = cfg.backup_time
            left, right = free[self._heads > 0].max(), free[self._heads < 0].max()
            self._escape_turn = 1.0 if left >= right else -1.0
            self._first_scan = self._n_scans = 0
            self._new_waypoint(np.array([px, py]))
            return np.array([-0.3 * spec.v_max, 0.0], dtype=np.float32)

        wx, wy = self.waypoint.tolist()
        ok, heading, ahead = _steer(free, self._heads, wx - px, wy - py, yaw, cfg.lookahead,
                                    cfg.reach_radius, self._waypoint_age > cfg.waypoint_timeout)
        if not ok:
            wx, wy = self._new_waypoint(np.array([px, py])).tolist()
            ok, heading, ahead = _steer(free, self._heads, wx - px, wy - py, yaw,
                                        cfg.lookahead, -np.inf, False)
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

    from dkcf_env.world.env import parallel_env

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
