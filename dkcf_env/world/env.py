"""The PettingZoo environment: lidar robots in a MuJoCo arena with moving cylinders."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from dkcf_env.world.flat_obs import OBS_MODES, FlatLayout
from dkcf_env.world.lidar import Lidar, LidarBank
from dkcf_env.world.localization import Localizer
from dkcf_env.world.network import Network
from dkcf_env.world.objects import ObjectMotion
from dkcf_env.world.rewards import REWARD_KINDS, RewardSpec, TeamReward
from dkcf_env.world.scenario import ROBOT_BODY_RADIUS, Scenario, get_scenario
from dkcf_env.world.scene import build_scene
from dkcf_env.world.seeding import EpisodeSeeds, episode_seeds
from dkcf_env.world.sensing import observe_bank, robot_state

__all__ = ["DEFAULT_RENDER_SIZE", "DkcfTrackingEnv", "env", "parallel_env"]

#: (width, height) in pixels of render() frames.
DEFAULT_RENDER_SIZE = (640, 640)
#: Finite bounds of the observation Boxes (values beyond them are clipped; see the docstring).
POSE_BOUND = 1.0e3
COV_BOUND = 1.0e6
ODOM_BOUND = 100.0
#: Control periods of object motion evaluated per vectorised call.
OBJECT_CHUNK = 256


class DkcfTrackingEnv(ParallelEnv, EzPickle):
    """Robots with 2D lidars explore a walled arena in which cylinders shuttle back and forth.

    ## Description

    The simulation world of the paper "Distributed Kalman-consensus filtering with adaptive
    uncertainty weighting" (two differential-drive robots, a bounded arena with static
    obstacles, four cylinders on straight paths that reverse at their ends), in MuJoCo. Each
    robot senses with a 360-beam lidar and knows its pose only through an EKF over noisy wheel
    odometry and intermittent map-matching fixes (one robot drifts, one is well localized).
    Tracking the cylinders is the job of agents outside the env; the env gives them the sensor
    data, and the ground truth in ``infos`` to score them. The cylinders are kinematic (mocap)
    and do not collide: the lidars see them, robots drive through them.

    One step: the action sets the wheel servos, ``frame_skip`` MuJoCo steps advance the physics
    by one control period, the objects move to their place at the new time, then every lidar
    scans and every localizer is fed the true wheel-rotation increments and the true pose.
    ``env.unwrapped`` exposes ``model``, ``data``, ``frame_skip``, ``scenario``, ``scene`` (ids),
    ``beam_angles`` (per robot), ``lidars`` (per robot, for noise-free casts), ``localizers``,
    ``object_motion`` and ``true_poses``; ``step_trusted`` is step for trusted callers and
    ``step_frame`` the same without the dicts (the arrays they are views of).

    ## Action Space

    Per agent ``Box(low=[-v_max, -omega_max], high=[v_max, omega_max], shape=(2,), float32)``:
    the commanded forward speed v (m/s) and turn rate omega (rad/s). Values outside the box are
    clipped to it; NaN/inf, a shape other than (2,) or an unknown agent raise ValueError naming
    the agent. A live agent missing from the action dict gets (0, 0). The command becomes wheel
    speeds ``(v -+ omega * wheel_base / 2) / wheel_radius`` held by velocity servos for the
    whole control period.

    ## Observation Space

    Per agent a ``Dict`` of float32 Boxes:

    | key      | shape           | meaning                                                    |
    |----------|-----------------|------------------------------------------------------------|
    | scan     | (n_beams,)      | ranges in m in [0, range_max]; no return == range_max      |
    | pose     | (3,)            | believed [x, y, yaw] in the robot's map frame (m, rad)      |
    | pose_cov | (3, 3)          | covariance of ``pose``                                      |
    | odom     | (2,)            | measured [v, omega] over the last period (m/s, rad/s)       |

    With ``obs_mode="flat"`` every robot's observation is one float32 ``Box`` vector instead
    (scan padded to the team's largest beam count, then pose, pose_cov, odom; layout in
    :mod:`dkcf_env.world.flat_obs`), the same space for every robot, as SuperSuit's wrappers
    and vector envs need.

    Beam angles (robot frame, rad) are ``env.unwrapped.beam_angles[agent]``: robots may carry
    different lidars (n_beams, fov, range_max per robot), so an agent must be given its own
    robot's angles and ``scenario.robots[i].lidar.range_max``. ``lidar_angles`` is robot 0's
    only, kept for code written for teams of equal lidars. The map frame equals the
    world frame at t = 0. Bounds: pose x, y in +-1e3 m, pose_cov in +-1e6, odom in +-100;
    values beyond are clipped (they never occur in the presets).

    ## Rewards

    ``reward="visible"`` (default, v0's): the number of objects visible to that robot this step,
    objects hit by at least one of its noise-free lidar beams (line of sight and within
    range_max). ``"team_coverage"``: objects seen by any robot, paid to all; ``"new_coverage"``:
    objects a robot sees that no robot saw the step before; ``RewardSpec(kind,
    collision_penalty)`` also subtracts a penalty for every step that ends in a collision
    (``collisions()``). See :mod:`dkcf_env.world.rewards`; a tracking-quality reward is the
    harness's :class:`~dkcf_env.harness.tracking_reward.TrackingRewardWrapper`.

    ## Starting State

    Robots at their scenario start poses at rest; objects at their path phases, each offset by
    a uniform draw of ``+-phase_jitter`` from the objects' generator. ``reset(seed=s)`` splits
    ``np.random.SeedSequence(s)`` into independent streams for sensor noise (per robot),
    localization (per robot), objects, network (``make_network()``) and policy
    (``policy_rng(agent)``), so an episode is a function of (scenario, s) and a change in one
    consumer never changes what another draws. ``reset()`` without a seed continues from the
    previous seed's sequence.

    ## Episode End

    No termination. All agents are truncated together after ``max_cycles`` control periods
    (default ``scenario.max_cycles = round(seconds / control_period)``).

    ``infos[agent]``: ``t`` (s), ``true_pose`` (3,) world [x, y, yaw], ``objects`` with
    ``ids`` (M,), ``pos`` (M, 2), ``vel`` (M, 2) (read-only arrays shared by the agents) and
    ``visible`` (ids seen by this robot, sorted). ``state()`` is the global truth (see
    ``state_space``): per robot [x, y, yaw, vx, vy, omega], per object [x, y, vx, vy], then t.

    ## Arguments

    ``parallel_env(scenario="paper", render_mode=None, max_cycles=None, reward="visible",
    obs_mode="dict")``: ``scenario`` a preset
    name ("paper", "empty") or a :class:`~dkcf_env.world.scenario.Scenario`; ``render_mode`` None or
    "rgb_array" (top-down (H, W, 3) uint8 frames, headless through ``MUJOCO_GL=egl``);
    ``max_cycles`` overrides the episode length in control periods; ``reward`` and ``obs_mode``
    as above. ``env(...)`` is the AEC
    version (``pettingzoo.utils.conversions.parallel_to_aec``).

    ## Version History

    * v0: initial version (the reward and observation options leave the defaults unchanged).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "dkcf_tracking_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, scenario: str | Scenario = "paper", render_mode: str | None = None,
                 max_cycles: int | None = None, reward: str | RewardSpec = "visible",
                 obs_mode: str = "dict") -> None:
        EzPickle.__init__(self, scenario=scenario, render_mode=render_mode, max_cycles=max_cycles,
                          reward=reward, obs_mode=obs_mode)
        if isinstance(reward, str):
            reward = RewardSpec(kind=reward)
        if not isinstance(reward, RewardSpec):
            raise ValueError(  # noqa: TRY004 - the contract: bad input raises ValueError
                f"reward must be one of {REWARD_KINDS} or a RewardSpec, got {reward!r}")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if not isinstance(scenario, (str, Scenario)):
            raise ValueError(  # noqa: TRY004 - the contract: bad input raises ValueError
                f"scenario must be a preset name or a Scenario, got {scenario!r}")
        sc = get_scenario(scenario)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        if max_cycles is not None and (isinstance(max_cycles, bool) or
                                       not isinstance(max_cycles, int) or max_cycles < 1):
            raise ValueError(f"max_cycles must be a positive int or None, got {max_cycles!r}")
        self.scenario = sc
        self.render_mode = render_mode
        self.max_cycles = sc.max_cycles if max_cycles is None else max_cycles
        self.metadata = {**type(self).metadata, "render_fps": sc.physics.control_rate}

        self.scene = build_scene(sc)
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.frame_skip = sc.physics.frame_skip
        self.control_period = sc.physics.control_period

        self.possible_agents = list(sc.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        n = len(self.possible_agents)
        #: Robot i's lidar, for inspection (noise-free casts); the env scans with lidar_banks.
        self.lidars = tuple(
            Lidar(self.model, self.scene.lidar_site[i], self.scene.robot_body[i], r.lidar)
            for i, r in enumerate(sc.robots))
        # One bank per group of robots whose lidars share n_beams and fov (all, usually).
        groups: dict[tuple[int, float], list[int]] = {}
        for i, r in enumerate(sc.robots):
            groups.setdefault((r.lidar.n_beams, r.lidar.fov), []).append(i)
        self.lidar_banks = tuple(
            LidarBank(self.model, self.scene.lidar_site[idx], self.scene.robot_body[idx],
                      [sc.robots[i].lidar for i in idx])
            for idx in groups.values())
        self._bank_members = [list(idx) for idx in groups.values()]
        #: Beam angles (rad, robot frame) of each robot's lidar, ``{agent: (n_beams,)}``.
        self.beam_angles = {a: self.lidars[i].angles for i, a in enumerate(self.possible_agents)}
        #: Robot 0's beam angles only (``beam_angles[possible_agents[0]]``), kept for code
        #: written for teams of equal lidars: use ``beam_angles[agent]``.
        self.lidar_angles = self.lidars[0].angles

        # Per robot: speed limits and drive geometry (v_max, omega_max, b / 2, 1 / r).
        self._drive = [(r.v_max, r.omega_max, 0.5 * r.wheel_base, 1.0 / r.wheel_radius)
                       for r in sc.robots]
        self._act = self.scene.wheel_actuator.reshape(-1)
        self._n_ctrl = 2 * n
        # where the wheel commands go: a view of data.ctrl when the actuators are contiguous
        self._ctrl_out = (self.data.ctrl[self._act[0]:self._act[0] + 2 * n]
                          if np.array_equal(self._act, self._act[0] + np.arange(2 * n))
                          else None)
        self._wheel_qpos = np.ascontiguousarray(self.scene.wheel_qpos.reshape(-1), np.int64)
        self._root_qpos = np.ascontiguousarray(self.scene.root_qpos, np.int64)
        self._qpos = self.data.qpos  # a view of data's buffer, which lives as long as data
        self._mocap = self.scene.object_mocap
        m0 = int(self._mocap[0]) if len(self._mocap) else 0
        # the objects' mocap x, y: a view of data.mocap_pos when their mocap ids are contiguous
        self._mocap_xy = (self.data.mocap_pos[m0:m0 + len(self._mocap), :2]
                          if np.array_equal(self._mocap, m0 + np.arange(len(self._mocap)))
                          else None)
        self._dphi = np.empty((n, 2))
        # geom id -> object index; every other geom, and -1 (no hit), -> M (a sentinel slot).
        m_obj = len(sc.objects)
        self._geom_object = np.full(self.model.ngeom + 1, m_obj, dtype=np.int64)
        self._geom_object[self.scene.object_geom] = np.arange(m_obj)
        # bounds of the belief buffer [pose (3), pose_cov (9), odom (2)]
        self._belief_hi = np.array([POSE_BOUND, POSE_BOUND, np.pi] + [COV_BOUND] * 9
                                   + [ODOM_BOUND] * 2, dtype=np.float32)
        self._belief_lo = -self._belief_hi
        self._object_ids = np.arange(len(sc.objects), dtype=np.int64)
        self._object_ids.setflags(write=False)

        self._action_spaces = {
            a: spaces.Box(low=np.array([-r.v_max, -r.omega_max], dtype=np.float32),
                          high=np.array([r.v_max, r.omega_max], dtype=np.float32),
                          dtype=np.float32)
            for a, r in zip(self.possible_agents, sc.robots)}
        self._observation_spaces = {
            a: spaces.Dict({
                "scan": spaces.Box(0.0, r.lidar.range_max, shape=(r.lidar.n_beams,),
                                   dtype=np.float32),
                "pose": spaces.Box(low=np.array([-POSE_BOUND, -POSE_BOUND, -np.pi], np.float32),
                                   high=np.array([POSE_BOUND, POSE_BOUND, np.pi], np.float32),
                                   dtype=np.float32),
                "pose_cov": spaces.Box(-COV_BOUND, COV_BOUND, shape=(3, 3), dtype=np.float32),
                "odom": spaces.Box(-ODOM_BOUND, ODOM_BOUND, shape=(2,), dtype=np.float32),
            })
            for a, r in zip(self.possible_agents, sc.robots)}
        hx, hy = sc.arena.half_extent
        m = len(sc.objects)
        robot_hi = [hx + 1.0, hy + 1.0, np.pi, 10.0, 10.0, 50.0]
        object_hi = [hx + 1.0, hy + 1.0, 10.0, 10.0]
        hi = np.array(robot_hi * n + object_hi * m + [1.0e7], dtype=np.float32)
        lo = -hi
        lo[-1] = 0.0
        self.state_space = spaces.Box(lo, hi, dtype=np.float32)

        self._root_seq: np.random.SeedSequence | None = None
        self._seeds: EpisodeSeeds | None = None
        self.localizers: tuple[Localizer, ...] = ()
        self._beliefs: tuple[np.ndarray, ...] = ()
        self._bank_beliefs: list[tuple[np.ndarray, ...]] = []
        self._counts = [np.zeros(len(idx), np.int64) for idx in self._bank_members]
        self.object_motion = ObjectMotion.from_paths(sc.objects)
        self._cycle = 0
        self.t = 0.0
        self._traj_first = 0
        self._traj_pos = self._traj_vel = np.empty((0, len(sc.objects), 2))
        self._obj_pos = self._obj_vel = np.empty((len(sc.objects), 2))
        self._poses = np.empty((0, 3))
        self._renderer = None
        self.reward_spec, self.obs_mode = reward, obs_mode
        self._reward = None if reward.is_default else TeamReward(reward, m)
        # contacts: geom id -> robot index (-1 for every other geom), and the floor's geom id
        self._geom_robot = np.full(self.model.ngeom, -1, np.int64)
        for i, geoms in enumerate(self.scene.robot_geoms):
            self._geom_robot[geoms] = i
        self._floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._touch = np.array([o.radius for o in sc.objects]) + ROBOT_BODY_RADIUS
        self._flat = None
        if obs_mode == "flat":
            self._flat = FlatLayout([r.lidar.n_beams for r in sc.robots],
                                    [r.lidar.range_max for r in sc.robots],
                                    POSE_BOUND, COV_BOUND, ODOM_BOUND)
            self._observation_spaces = {a: self._flat.space for a in self.possible_agents}

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        try:
            return self._observation_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}") from None

    def action_space(self, agent: str) -> spaces.Box:
        try:
            return self._action_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}") from None

    # ------------------------------------------------------------------ seeding helpers
    def policy_rng(self, agent: str) -> np.random.Generator:
        """A fresh generator on ``agent``'s policy stream of the current episode (the same stream
        on every call until the next reset)."""
        seeds = self._require_reset()
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}")
        return np.random.default_rng(seeds.policy[self._index[agent]])

    def make_network(self) -> Network:
        """A :class:`~dkcf_env.world.network.Network` for this episode's agents, on the episode's
        network stream (every call returns a network with the same realisation)."""
        seeds = self._require_reset()
        return Network.for_scenario(self.scenario, np.random.default_rng(seeds.network))

    def _require_reset(self) -> EpisodeSeeds:
        if self._seeds is None:
            raise RuntimeError("call reset() first")
        return self._seeds

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        if seed is not None:
            # an int >= 0 (numpy's own error for -1 or "3" does not mention the seed, and a
            # float seed would be a different stream than the int a user meant)
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"reset: seed must be an int >= 0 or None, got {seed!r}")
            self._root_seq = np.random.SeedSequence(int(seed))
        elif self._root_seq is None:
            self._root_seq = np.random.SeedSequence()
        else:  # continue deterministically from the previous episode's sequence
            self._root_seq = self._root_seq.spawn(1)[0]
        sc = self.scenario
        seeds = self._seeds = episode_seeds(self._root_seq, len(sc.robots))
        for bank, idx in zip(self.lidar_banks, self._bank_members):
            bank.reset([np.random.default_rng(seeds.sensors[i]) for i in idx])
        self.object_motion = ObjectMotion.sample(sc.objects, np.random.default_rng(seeds.objects))
        self.localizers = tuple(
            Localizer(r.localization, r.wheel_radius, r.wheel_base, np.array(r.start),
                      np.random.default_rng(s))
            for r, s in zip(sc.robots, seeds.localization))
        self._beliefs = tuple(loc.belief_view for loc in self.localizers)
        self._bank_beliefs = [tuple(self._beliefs[i] for i in idx) for idx in self._bank_members]

        mujoco.mj_resetData(self.model, self.data)
        self._cycle = 0
        self.t = 0.0
        self._traj_pos = self._traj_vel = np.empty((0, len(sc.objects), 2))
        self._set_objects(0)
        mujoco.mj_forward(self.model, self.data)
        self._prev_wheels = self.data.qpos[self._wheel_qpos].copy()
        self.agents = self.possible_agents[:]
        if self._reward is not None:
            self._reward.reset()
        obs, infos, _ = self._sense(first=True)
        return obs, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode is over (or was never started): call reset()")
        return self._advance(self._wheel_ctrl(self._parse_actions(actions)))

    def step_trusted(self, actions: Sequence[np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """:meth:`step` for a trusted caller (the harness driving its own explorers):
        ``actions[i]`` is robot i's finite (2,) float [v, omega] for every robot in
        ``possible_agents`` order while the episode is live; clipped to the action box like
        step's, nothing else is checked."""
        if not self.agents:
            raise RuntimeError("the episode is over (or was never started): call reset()")
        return self._advance(self._wheel_ctrl(enumerate(map(np.ndarray.tolist, actions))))

    def step_frame(self, actions: Sequence[Sequence[float]]) -> tuple:
        """:meth:`step_trusted` for the harness's own episode loop, without the obs / infos /
        rewards dicts: ``actions[i]`` robot i's (v, omega) as Python floats (clipped like
        step's, nothing checked). Advances exactly as step does and returns ``(t, poses, banks,
        object_ids, object_pos, object_vel)``: the time, :meth:`_measure`'s ``poses`` and
        ``banks`` (the arrays step's obs and infos are views of) and infos' ``objects``."""
        if not self.agents:
            raise RuntimeError("the episode is over (or was never started): call reset()")
        self._physics(self._wheel_ctrl(enumerate(actions)))
        poses, banks = self._measure(first=False)
        if self._cycle >= self.max_cycles:
            self.agents = []
        return self.t, poses, banks, self._object_ids, self._obj_pos, self._obj_vel

    def _physics(self, ctrl: list[float]) -> None:
        """Apply the wheel commands ``ctrl`` (2N floats) and simulate one control period."""
        data, model = self.data, self.model
        if self._ctrl_out is not None:
            self._ctrl_out[:] = ctrl
        else:
            data.ctrl[self._act] = ctrl
        mujoco.mj_step(model, data, self.frame_skip)  # frame_skip steps, looped in C
        self._cycle += 1
        self.t = self._cycle * self.control_period
        self._set_objects(self._cycle)
        mujoco.mj_kinematics(model, data)  # mj_step leaves the kinematics one step behind

    def _advance(self, ctrl: list[float]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply the wheel commands ``ctrl`` (2N floats), simulate one control period and
        sense."""
        self._physics(ctrl)
        obs, infos, rewards = self._sense(first=False)
        truncated = self._cycle >= self.max_cycles
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, truncated)
        if truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _parse_actions(self, actions: dict[str, Any]) -> list[tuple[int, tuple[float, float]]]:
        """``(robot index, (v, omega))`` per entry of the validated actions, as Python floats;
        raises before anything changes."""
        if not isinstance(actions, dict):
            raise ValueError(  # noqa: TRY004 - the contract: bad input raises ValueError
                f"actions must be a dict {{agent: [v, omega]}}, got {actions!r}")
        out = []
        for agent, a in actions.items():
            i = self._index.get(agent) if isinstance(agent, str) else None
            if i is None:
                raise ValueError(f"unknown agent {agent!r} in actions; agents: {self.agents}")
            if agent not in self.agents:
                raise ValueError(f"agent {agent!r} is not live")
            if not (isinstance(a, np.ndarray) and a.dtype.kind == "f"):
                if np.iscomplexobj(a):  # asarray would drop the imaginary part with a warning
                    raise ValueError(f"action of agent {agent!r} must be real [v, omega], "
                                     f"got {a!r}")
                try:
                    a = np.asarray(a, dtype=float)
                except (TypeError, ValueError):
                    raise ValueError(f"action of agent {agent!r} must be numeric [v, omega], "
                                     f"got {a!r}") from None
            if a.shape != (2,):
                raise ValueError(f"action of agent {agent!r} must have shape (2,), "
                                 f"got shape {a.shape}")
            vi, wi = float(a[0]), float(a[1])
            if not (math.isfinite(vi) and math.isfinite(wi)):
                raise ValueError(f"action of agent {agent!r} must be finite, got {[vi, wi]}")
            out.append((i, (vi, wi)))
        return out

    def _wheel_ctrl(self, commands: Iterable[tuple[int, Sequence[float]]]) -> list[float]:
        """Wheel speed commands (2N,) [left, right] per robot (robot-major, like the actuators)
        from ``(robot index, (v, omega))`` commands (Python floats), clipped to the action box;
        robots without a command get (0, 0)."""
        ctrl = [0.0] * self._n_ctrl
        drive = self._drive
        for i, (vi, wi) in commands:
            vmax, wmax, half_b, inv_r = drive[i]
            vi = min(max(vi, -vmax), vmax)
            wi = min(max(wi, -wmax), wmax)
            # differential drive: wheel rim speeds v -+ omega * b / 2
            ctrl[2 * i] = (vi - wi * half_b) * inv_r
            ctrl[2 * i + 1] = (vi + wi * half_b) * inv_r
        return ctrl

    def _set_objects(self, cycle: int) -> None:
        """Move the mocap objects to their place at the start of control period ``cycle``.

        The motion is a function of time only, so it is evaluated for OBJECT_CHUNK periods at a
        time (one vectorised call) and each step takes its row; the rows are read-only and are
        what infos hand out."""
        j = cycle - self._traj_first
        if not 0 <= j < len(self._traj_pos):
            self._traj_first, j = cycle, 0
            times = (cycle + np.arange(OBJECT_CHUNK)) * self.control_period
            self._traj_pos, self._traj_vel = self.object_motion.state(times)
            self._traj_pos.setflags(write=False)
            self._traj_vel.setflags(write=False)
        self._obj_pos, self._obj_vel = self._traj_pos[j], self._traj_vel[j]
        if self._mocap_xy is not None:
            self._mocap_xy[...] = self._obj_pos
        else:
            self.data.mocap_pos[self._mocap, :2] = self._obj_pos

    def _true_poses(self) -> np.ndarray:
        """(N, 3) true [x, y, yaw] of the robots from the freejoint qpos (yaw of the body's
        x axis projected on the floor)."""
        prev = self._qpos[self._wheel_qpos]  # a copy: robot_state must not advance it
        poses = np.empty((len(self._root_qpos), 3))
        robot_state(self._qpos, self._root_qpos, self._wheel_qpos, prev, poses,
                     np.empty((len(self._root_qpos), 2)))
        return poses

    @property
    def true_poses(self) -> np.ndarray:
        """(N, 3) true world [x, y, yaw] of the robots at the last reset / step, in
        ``possible_agents`` order: the fresh array whose rows are infos' ``true_pose``."""
        return self._poses

    def _measure(self, first: bool) -> tuple:
        """Localize and scan (the localizers and the lidars draw from their own generators:
        their order is free). Returns ``(poses, banks)``: ``poses`` (N, 3) the true poses (a
        fresh array, also ``true_poses``) and per lidar bank ``(members, ranges, buf, ids,
        counts)``: the robot indices, their noisy scans (n_rob, n_beams) float32 and beliefs
        (n_rob, 14) float32 [pose (3), pose_cov (9), odom (2)] clipped to the observation
        bounds (fresh arrays), and robot j's visible object ids ``ids[j, :counts[j]]``
        (``counts`` a list of ints)."""
        t, dt = self.t, self.control_period
        poses = np.empty((len(self._root_qpos), 3))  # fresh: infos hand out its rows
        robot_state(self._qpos, self._root_qpos, self._wheel_qpos, self._prev_wheels, poses,
                     self._dphi)
        self._poses = poses
        if not first:
            for loc, (tl, tr), (tx, ty, tyaw) in zip(self.localizers, self._dphi.tolist(),
                                                    poses.tolist()):
                loc.step_trusted(tl, tr, tx, ty, tyaw, t, dt)
        lo, hi, geom_object = self._belief_lo, self._belief_hi, self._geom_object
        n_obj, data = len(self._object_ids), self.data
        banks = []
        for bank, members, beliefs, counts in zip(self.lidar_banks, self._bank_members,
                                                  self._bank_beliefs, self._counts):
            ranges, geoms = bank.scan(data)
            n_rob = len(members)
            ids = np.empty((n_rob, n_obj), np.int64)
            buf = np.empty((n_rob, 14), np.float32)
            observe_bank(geoms, geom_object, ids, counts, beliefs, lo, hi, buf)
            banks.append((members, ranges, buf, ids, counts.tolist()))
        return poses, banks

    def _sense(self, first: bool) -> tuple[dict, dict, dict]:
        """:meth:`_measure`, assembled into obs, infos and rewards of the live agents."""
        t = self.t
        poses, banks = self._measure(first)
        obs, infos, rewards = {}, {}, {}
        agents = self.possible_agents  # all live until truncation
        objects = {"ids": self._object_ids, "pos": self._obj_pos, "vel": self._obj_vel}
        for members, ranges, buf, ids, counts in banks:
            for j, (i, c) in enumerate(zip(members, counts)):
                agent = agents[i]
                # per robot: pose, pose_cov, odom, views of one fresh float32 row
                row = buf[j]
                obs[agent] = {"scan": ranges[j], "pose": row[:3],
                              "pose_cov": row[3:12].reshape(3, 3), "odom": row[12:]}
                infos[agent] = {"t": t, "true_pose": poses[i], "objects": objects.copy(),
                                "visible": ids[j, :c]}
                rewards[agent] = float(c)
        if len(banks) > 1:  # keep the agents' order
            obs, infos, rewards = ({a: d[a] for a in agents} for d in (obs, infos, rewards))
        if self._reward is not None:
            values = self._reward([infos[a]["visible"] for a in agents], self.collisions())
            rewards = dict(zip(agents, values))
        if self._flat is not None:
            obs = {a: self._flat.flatten(o) for a, o in obs.items()}
        return obs, infos, rewards

    def collisions(self) -> np.ndarray:
        """(N,) bool: whether each robot touches a wall, an obstacle or another robot (a MuJoCo
        contact of its geoms with anything but the floor) or has a moving object's cylinder
        within its footprint (``ROBOT_BODY_RADIUS`` + the object's radius), now."""
        out = np.zeros(len(self.possible_agents), bool)
        gr, floor = self._geom_robot, self._floor
        for c in self.data.contact[:self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if floor in (g1, g2):
                continue
            for a, b in ((g1, g2), (g2, g1)):
                if gr[a] >= 0 and gr[b] != gr[a]:
                    out[gr[a]] = True
        if len(self._touch):
            d = np.linalg.norm(self._poses[:, None, :2] - self._obj_pos[None], axis=2)
            out |= (d < self._touch).any(axis=1)
        return out

    # ------------------------------------------------------------------ truth, render, close
    def state(self) -> np.ndarray:
        """Global truth as float32 (see ``state_space``): per robot [x, y, yaw, vx, vy, omega],
        per object [x, y, vx, vy], then t. RuntimeError before the first reset()."""
        self._require_reset()
        poses = self._true_poses()
        qv = self.data.qvel
        dof = self.scene.root_dof
        robot = np.column_stack([poses, qv[dof], qv[dof + 1], qv[dof + 5]])
        objs = np.column_stack([self._obj_pos, self._obj_vel])
        out = np.concatenate([robot.ravel(), objs.ravel(), [self.t]]).astype(np.float32)
        return np.clip(out, self.state_space.low, self.state_space.high)

    def render(self) -> np.ndarray | None:
        """The current top-down frame (H, W, 3) uint8 in "rgb_array" mode, else None."""
        if self.render_mode is None:
            return None
        return self.renderer.render(self.data)

    @property
    def renderer(self):
        """The :class:`~dkcf_env.world.render.TopDownRenderer` of render() (created on first use)."""
        if self._renderer is None:
            from dkcf_env.world.render import TopDownRenderer

            self._renderer = TopDownRenderer(self.scene, *DEFAULT_RENDER_SIZE)
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(scenario: str | Scenario = "paper", render_mode: str | None = None,
                 max_cycles: int | None = None, reward: str | RewardSpec = "visible",
                 obs_mode: str = "dict") -> DkcfTrackingEnv:
    """The parallel environment (see :class:`DkcfTrackingEnv`)."""
    return DkcfTrackingEnv(scenario=scenario, render_mode=render_mode, max_cycles=max_cycles,
                           reward=reward, obs_mode=obs_mode)


def env(scenario: str | Scenario = "paper", render_mode: str | None = None,
        max_cycles: int | None = None, reward: str | RewardSpec = "visible",
        obs_mode: str = "dict"):
    """The AEC version of :func:`parallel_env` (``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(scenario=scenario, render_mode=render_mode,
                                        max_cycles=max_cycles, reward=reward,
                                        obs_mode=obs_mode))
