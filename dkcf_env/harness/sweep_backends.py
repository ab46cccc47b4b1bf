"""Where a sweep's units of work run: in this process, on a local process pool, or on Ray.

A unit of work (a *job*) is a tuple of trials: one trial through a trial function, or, with
``trial_fn=None``, the trials of one shared simulation
(:func:`dkcf_env.harness.sweep_trials.execute_shared_episodes`). Every backend hands each
record to ``on_record`` as it arrives, in the driver process. Worker processes get
:func:`execute_job` and the trial function by reference (module path), so both must be
importable top-level callables.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import pickle
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dkcf_env.harness.sweep_trials import (
    Trial,
    execute_shared_episodes,
    execute_trial,
    failure_record,
)


def available_cpus() -> int:
    """Cores this process may run on (its affinity mask on Linux)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_picklable(trial_fn: Callable) -> None:
    """ValueError unless ``trial_fn`` pickles (by reference, as worker processes get it)."""
    try:
        pickle.dumps(trial_fn)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise ValueError(
            f"run_sweep: trial_fn {trial_fn!r} must be an importable top-level callable "
            f"(it is sent to worker processes by reference): {exc}"
        ) from None


def execute_job(trial_fn: Callable[[Trial], list[dict]] | None,
                job: Sequence[Trial]) -> list[dict]:
    """Records of one unit of work: ``job``'s trials through ``trial_fn`` one by one, or, with
    ``trial_fn=None``, one shared simulation (:func:`execute_shared_episodes`)."""
    if trial_fn is None:
        return execute_shared_episodes(job)
    return [execute_trial(trial_fn, t) for t in job]


def run_jobs(backend: str, trial_fn: Callable[[Trial], list[dict]] | None,
             jobs: Sequence[tuple[Trial, ...]], on_record: Callable[[dict], None],
             workers: int | None, address: str | None, start_method: str) -> None:
    """Run ``jobs`` on ``backend`` ("serial", "local" or "ray"), each record to ``on_record``;
    ``workers`` None means every usable core (local) or the cluster's CPUs (ray)."""
    if backend == "serial":
        _run_serial(trial_fn, jobs, on_record)
    elif backend == "local":
        _run_local(trial_fn, jobs, on_record, workers or available_cpus(), start_method)
    else:
        _run_ray(trial_fn, jobs, on_record, workers, address)


def _run_serial(trial_fn, jobs, on_record) -> None:
    for job in jobs:
        for rec in execute_job(trial_fn, job):
            on_record(rec)


def _pool_pass(trial_fn, jobs, on_record, workers, ctx) -> list[tuple[Trial, ...]]:
    """Run ``jobs`` in one process pool; return those lost to a dying worker (not recorded)."""
    lost: list[tuple[Trial, ...]] = []
    pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx)
    try:
        futures = {pool.submit(execute_job, trial_fn, job): job for job in jobs}
        for fut in cf.as_completed(futures):
            try:
                recs = fut.result()
            except cf.process.BrokenProcessPool:
                lost.append(futures[fut])
                continue
            except Exception as exc:  # noqa: BLE001 (e.g. a result that cannot be unpickled)
                recs = [failure_record(t, exc) for t in futures[fut]]
            for rec in recs:
                on_record(rec)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return lost


def _run_local(trial_fn, jobs, on_record, workers, start_method) -> None:
    ctx = multiprocessing.get_context(start_method)
    lost = _pool_pass(trial_fn, jobs, on_record, workers, ctx)
    # A worker that dies (segfault, os._exit, OOM kill) breaks the whole pool, and every
    # unfinished job is lost with it. Rerun those trial by trial, each in a fresh single-worker
    # pool, so the trial that kills its worker is identified and recorded as failed, and the
    # others (shared-simulation partners included) finish.
    for job in sorted(lost, key=jobs.index):
        for trial in job:
            if _pool_pass(trial_fn, [(trial,)], on_record, 1, ctx):
                on_record(failure_record(
                    trial, RuntimeError("the worker process died while running this trial")))


def _module_root(fn: Callable) -> str | None:
    """Folder that must be on ``sys.path`` for ``fn``'s module to import, or None."""
    top = getattr(fn, "__module__", "") or ""
    mod = sys.modules.get(top.split(".")[0])
    file = getattr(mod, "__file__", None)
    if not file:
        return None
    root = Path(file).resolve().parent
    if Path(file).name == "__init__.py":
        root = root.parent
    return str(root)


def _run_ray(trial_fn, jobs, on_record, workers, address) -> None:
    import ray

    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address is not None:
            ray.init(address=address, **kwargs)
        else:
            # A local cluster's workers do not inherit the driver's sys.path: make the trial
            # function's module importable there, as the spawn context does for the pool.
            env = {}
            root = _module_root(trial_fn if trial_fn is not None else execute_shared_episodes)
            if root is not None:
                old = os.environ.get("PYTHONPATH")
                env["PYTHONPATH"] = root if not old else root + os.pathsep + old
            ray.init(num_cpus=workers or available_cpus(), runtime_env={"env_vars": env}, **kwargs)
        started = True
    try:
        if workers is None:
            workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        remote = ray.remote(num_cpus=1, max_retries=0)(execute_job)
        fn_ref = ray.put(trial_fn)
        # Bounded submission: at most `workers` in flight, so an existing cluster is not flooded.
        queue = list(jobs)
        in_flight: dict[Any, tuple[Trial, ...]] = {}
        while queue or in_flight:
            while queue and len(in_flight) < workers:
                job = queue.pop(0)
                in_flight[remote.remote(fn_ref, job)] = job
            done, _ = ray.wait(list(in_flight), num_returns=1)
            job = in_flight.pop(done[0])
            try:
                recs = ray.get(done[0])
            except Exception as exc:  # noqa: BLE001 (worker crashed or task undeserialisable)
                if len(job) > 1:  # rerun its trials one by one: fail only the one at fault
                    queue[:0] = [(t,) for t in job]
                    continue
                recs = [failure_record(job[0], exc)]
            for rec in recs:
                on_record(rec)
    finally:
        if started:
            ray.shutdown()
