"""Speed of the env against the raw MuJoCo floor on the same model, measured in one run:
:func:`env_vs_floor` (whole episodes against the same floor: :mod:`benchmarks.pipeline`).

The floor is what any env over this world must do per control period: ``frame_skip`` calls of
``mj_step`` and one ``mj_multiRay`` per robot (same beams, same exclusions), with no action
parsing, sensor noise, localization, observation or info assembly. Both loops run on their own
MjData of the same MjModel with the same held command, interleaved in rounds so that machine
load affects both alike; each side's cost is its best round (like ``timeit``: other processes
only ever add time).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from dkcf_env.world.scenario import Scenario

__all__ = ["env_vs_floor"]


def _floor_loop(env, data: mujoco.MjData, periods: int, ctrl: np.ndarray | None = None) -> float:
    """Seconds for ``periods`` floor periods on ``data``: the wheel command held in data.ctrl,
    or, with ``ctrl`` (periods, nu), set from its row k at period k (the same commands an
    episode applied, so the floor runs the episode's own trajectory and contacts)."""
    model = env.model
    fs = env.frame_skip
    casts = []
    for lidar in env.lidars:
        n = lidar.spec.n_beams
        vec = np.zeros((n, 3))
        vec[:, 0], vec[:, 1] = np.cos(lidar.angles), np.sin(lidar.angles)
        casts.append((lidar.site, lidar.body, vec.reshape(-1), np.empty(n, np.int32),
                      np.empty(n), np.empty(3 * n), n, lidar.spec.range_max, lidar.geomgroup))
    rows = [None] * periods if ctrl is None else list(ctrl)
    t0 = time.perf_counter()
    for row in rows:
        if row is not None:
            data.ctrl[:] = row
        mujoco.mj_step(model, data, fs)  # frame_skip steps looped in C, as the env steps
        for site, body, vec, gid, dist, normal, n, rmax, group in casts:
            mujoco.mj_multiRay(model, data, data.site_xpos[site], vec, group, 1, body, gid, dist,
                               normal, n, rmax)
    return time.perf_counter() - t0


def env_vs_floor(seconds: float = 10.0, scenario: str | Scenario = "paper", rounds: int = 7,
                 seed: int = 0, verbose: bool = True) -> dict[str, float]:
    """Time ``env.step`` against the MuJoCo floor; print and return the numbers.

    Args:
        seconds: simulated seconds per round and side (rounded to control periods).
        scenario: preset name or Scenario.
        rounds: interleaved env/floor rounds; the best round of each is reported.
        seed: reset seed.
        verbose: print the summary lines.

    Returns:
        dict with ``env_steps_per_s``, ``env_ms_per_step``, ``floor_ms_per_step``, ``ratio``
        (env / floor cost per control period), ``realtime_factor`` (simulated s per wall s of
        the env) and ``periods`` (control periods per round).
    """
    from dkcf_env.world.env import parallel_env

    env = parallel_env(scenario=scenario)
    periods = max(1, round(seconds / env.control_period))
    env.max_cycles = 10 ** 9
    # A gentle arc keeps the robots moving without reaching a wall within a round.
    actions = {a: np.array([0.2, 0.15], dtype=np.float32) for a in env.possible_agents}
    env_times, floor_times = [], []
    try:
        for k in range(rounds):
            env.reset(seed=seed + k)
            floor_data = mujoco.MjData(env.model)
            mujoco.mj_forward(env.model, floor_data)
            env.step(actions)  # warm-up; also sets the wheel command
            floor_data.ctrl[:] = env.data.ctrl
            t0 = time.perf_counter()
            for _ in range(periods):
                env.step(actions)
            env_times.append(time.perf_counter() - t0)
            floor_times.append(_floor_loop(env, floor_data, periods))
    finally:
        env.close()
    env_s = min(env_times) / periods
    floor_s = min(floor_times) / periods
    out = {
        "env_steps_per_s": 1.0 / env_s,
        "env_ms_per_step": 1e3 * env_s,
        "floor_ms_per_step": 1e3 * floor_s,
        "ratio": env_s / floor_s,
        "realtime_factor": env.control_period / env_s,
        "periods": float(periods),
    }
    if verbose:
        name = scenario if isinstance(scenario, str) else scenario.name
        print(f"env[{name}]: {out['env_steps_per_s']:.0f} steps/s "
              f"({out['env_ms_per_step']:.3f} ms/step, {out['realtime_factor']:.0f}x real time, "
              f"frame_skip {env.frame_skip}, {len(env.possible_agents)} robots)")
        print(f"floor (mj_step x {env.frame_skip} + {len(env.possible_agents)} mj_multiRay): "
              f"{out['floor_ms_per_step']:.3f} ms/step")
        print(f"ratio env/floor: {out['ratio']:.3f} (target <= 1.3)")
    return out
