"""Speed of whole episodes against the raw MuJoCo floor (:func:`pipeline_vs_floor`, the floor
of :mod:`benchmarks.world`), and of a real sweep with shared simulations against one simulation
per trial (:func:`sweep_shared_vs_per_trial`)."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from dkcf_env.world.scenario import Scenario

from .world import _floor_loop

__all__ = ["pipeline_vs_floor", "sweep_shared_vs_per_trial"]


def _explorer_loop(sc: Scenario, seed: int) -> tuple[mujoco.MjData, np.ndarray]:
    """The start state and the wheel commands of seed ``seed``'s episode, from one episode of
    env + explorers alone (untimed).

    Returns:
        (a copy of the MjData right after reset, (periods, nu) wheel commands the env applied
        each period); the explorer never sees tracks, so these are the commands and the start
        state of every variant's episode of this seed.
    """
    import copy

    from dkcf_env.world.env import parallel_env
    from dkcf_env.world.policies import make_explorers

    env = parallel_env(scenario=sc)
    try:
        obs, _ = env.reset(seed=seed)
        start = copy.copy(env.data)
        policies = make_explorers(env)
        explorers = [(a, policies[a]) for a in env.possible_agents]
        ctrl = []
        while env.agents:
            obs, *_ = env.unwrapped.step_trusted([p(obs[a]) for a, p in explorers])
            ctrl.append(env.data.ctrl.copy())
    finally:
        env.close()
    return start, np.array(ctrl)


def pipeline_vs_floor(seconds: float = 120.0, scenario: str | Scenario = "paper",
                      variant: str = "dkcf-adaptive", rounds: int = 5, seed: int = 0,
                      verbose: bool = True) -> dict[str, float]:
    """Time whole episodes against the MuJoCo floor of as many control periods, in one run.

    The pipeline is :func:`dkcf_env.harness.rollout.run_episode` with ``record=True``: env (physics,
    lidar, localization), explorer, one tracking agent per robot (detection, local tracker,
    messages, alignment, cross-robot association, consensus), network, recording, and the
    final scoring and env construction, all charged to the episode's control periods (so the
    per-period cost is an upper bound of the loop's). ``run_episode`` simulates the whole
    episode first and tracks it after (two phases, see :mod:`dkcf_env.harness.rollout`); both are
    timed, as one call. The floor (:func:`_floor_loop`) runs the
    same number of periods on the same model after each episode, so machine load affects both
    alike; each side's cost is its best round, medians are reported too.

    Args:
        seconds: simulated length of each episode (s; default 120, the sweep's episodes).
        scenario: preset name or Scenario.
        variant: tracker variant of every robot.
        rounds: episodes (seeds ``seed .. seed + rounds - 1``) and floor runs.
        seed: first episode seed.
        verbose: print the summary lines.

    Returns:
        dict with ``pipeline_ms_per_step`` (best round), ``pipeline_ms_per_step_median``,
        ``floor_ms_per_step``, ``ratio`` (best pipeline / best floor per period),
        ``ratio_median``, ``episode_s`` and ``episode_s_median`` (wall s of one episode),
        ``replay_s`` (best wall s of :func:`~dkcf_env.harness.rollout.replay` of the episode with the
        same variant: the agents, network, recording and scoring without the simulation),
        ``explorer_ratio`` (:func:`~dkcf_env.harness.rollout.simulate` alone, the episode's first
        phase: env, explorers and the recording of observations, no agents; per period /
        floor: the ratio the pipeline would have with agents that cost nothing),
        ``realtime_factor`` (simulated s per wall s, best round) and ``periods``.
    """
    from dkcf_env.harness.rollout import make_scenario, replay, run_episode, simulate
    from dkcf_env.world.env import parallel_env

    sc = make_scenario(scenario, seconds)
    env = parallel_env(scenario=sc)
    periods = sc.max_cycles
    pipe_times, floor_times, replay_times, explore_times = [], [], [], []
    # A 1 s episode first: it loads (or, on a fresh machine, compiles) the numba kernels, so
    # no round is charged for that.
    run_episode(make_scenario(scenario, 1.0), variant, seed=seed, record=False)
    try:
        for k in range(rounds):
            t0 = time.perf_counter()
            res = run_episode(sc, variant, seed=seed + k, record=True)
            pipe_times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            replay(res.recording, variant)
            replay_times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            simulate(sc, seed + k)
            explore_times.append(time.perf_counter() - t0)
            start, ctrl = _explorer_loop(sc, seed + k)
            floor_times.append(_floor_loop(env, start, len(ctrl), ctrl) * periods / len(ctrl))
    finally:
        env.close()
    pipe_best, pipe_med = min(pipe_times), float(np.median(pipe_times))
    floor_best, floor_med = min(floor_times), float(np.median(floor_times))
    out = {
        "pipeline_ms_per_step": 1e3 * pipe_best / periods,
        "pipeline_ms_per_step_median": 1e3 * pipe_med / periods,
        "floor_ms_per_step": 1e3 * floor_best / periods,
        "ratio": pipe_best / floor_best,
        "ratio_median": pipe_med / floor_med,
        "episode_s": pipe_best,
        "episode_s_median": pipe_med,
        "replay_s": min(replay_times),
        "explorer_ratio": min(explore_times) / floor_best,
        "realtime_factor": sc.physics.control_period * periods / pipe_best,
        "periods": float(periods),
    }
    if verbose:
        print(f"pipeline[{sc.name}, {variant}, {len(env.possible_agents)} robots]: "
              f"{out['pipeline_ms_per_step']:.3f} ms/step best, "
              f"{out['pipeline_ms_per_step_median']:.3f} median "
              f"({out['realtime_factor']:.0f}x real time)")
        print(f"episode of {sc.physics.control_period * periods:.0f} s ({periods} periods): "
              f"{out['episode_s']:.2f} s best, {out['episode_s_median']:.2f} s median of "
              f"{rounds}")
        print(f"replay of that episode (agents + network + recording + scoring, no "
              f"simulation): {out['replay_s']:.2f} s best")
        print(f"floor (mj_step x {env.frame_skip} + {len(env.possible_agents)} mj_multiRay): "
              f"{out['floor_ms_per_step']:.3f} ms/step")
        print(f"ratio pipeline/floor: {out['ratio']:.2f} best, {out['ratio_median']:.2f} median "
              "(target <= 2)")
        print(f"ratio (simulate: env + explorers, no agents)/floor: {out['explorer_ratio']:.2f} "
              "(the pipeline's ratio if tracking cost nothing)")
    return out


def sweep_shared_vs_per_trial(seeds: int = 4, seconds: float = 120.0,
                              variants: tuple[str, ...] = ("dkcf", "dkcf-adaptive"),
                              workers: int | None = None, full_seeds: int = 100,
                              verbose: bool = True) -> dict[str, float]:
    """Wall time of a real sweep (``seeds`` x ``variants`` of ``seconds`` paper episodes on the
    local backend) with shared simulations and with one simulation per trial, back to back,
    and the time of a ``full_seeds`` sweep extrapolated from the shared one (trials are
    independent, so the cost is linear in seeds).

    Returns:
        dict with ``shared_s``, ``per_trial_s``, ``speedup`` (per-trial / shared) and
        ``full_sweep_min`` (extrapolated minutes of the ``full_seeds`` sweep, shared).
    """
    import tempfile

    from dkcf_env.harness.sweep import run_sweep
    from dkcf_env.harness.sweep_backends import available_cpus

    workers = workers or available_cpus()
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, share in (("shared_s", True), ("per_trial_s", False)):
            t0 = time.perf_counter()
            res = run_sweep(range(seeds), list(variants), f"{tmp}/{label}", seconds=seconds,
                            workers=workers, progress=False, plots=False,
                            share_simulation=share)
            out[label] = time.perf_counter() - t0
            if res.failed:
                raise RuntimeError(f"benchmark sweep failed: {res.failed[0]['error']}")
    out["speedup"] = out["per_trial_s"] / out["shared_s"]
    out["full_sweep_min"] = out["shared_s"] * full_seeds / seeds / 60.0
    if verbose:
        print(f"sweep {seeds} seeds x {len(variants)} variants x {seconds:.0f} s on {workers} "
              f"workers: shared simulation {out['shared_s']:.1f} s, one per trial "
              f"{out['per_trial_s']:.1f} s, ratio {out['speedup']:.2f}x")
        print(f"sweep {full_seeds} seeds x {len(variants)} variants x {seconds:.0f} s "
              f"(extrapolated, shared): {out['full_sweep_min']:.1f} min (target: a few minutes)")
    return out
