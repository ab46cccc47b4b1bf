"""Where a sweep's units of work run: in this process, on a local process pool, or on Ray.

A unit of work (a *job*) is a tuple of trials: one trial through a trial function, or, with
``trial_fn=None``, the trials of one shared simulation
(:func:`dkcf_env.harness.sweep_trials.execute_shared_episodes`). Every backend hands each
record to ``on_record`` as it arrives, in the driver process. Worker processes get
:func:`execute_job` and the trial function by reference (module path), so both must be
importable top-level callables.

A ``timeout`` (seconds per trial) is enforced in the process that runs the trial (SIGALRM,
:func:`~dkcf_env.harness.sweep_trials.execute_trial`); on the process pool a worker still busy
:data:`KILL_GRACE_S` past its job's timeouts (stuck where the alarm cannot reach, e.g. in C
code) is killed, its job recorded as timed out and the pool replaced; serial and Ray rely on
the alarm alone.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dkcf_env.harness.sweep_trials import (
    Trial,
    TrialTimeout,
    execute_shared_episodes,
    execute_trial,
    failure_record,
)

#: Seconds a pool worker may run past its job's trial timeouts (its start-up included) before
#: the driver kills it.
KILL_GRACE_S = 10.0
#: Extra seconds allowed to the first job of each worker of a fresh pool: spawning a worker and
#: importing the packages (numpy, MuJoCo, numba's cached kernels) takes a few seconds, more on
#: a loaded machine, and must not count against a trial's own timeout.
WORKER_START_S = 30.0


def available_cpus() -> int:
    """Cores this process may run on (its affinity mask on Linux)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_picklable(trial_fn: Any, what: str = "") -> None:
    """ValueError unless ``trial_fn`` (or what ``what`` names) pickles (by reference, as
    worker processes get it)."""
    try:
        pickle.dumps(trial_fn)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        if what:
            raise ValueError(f"run_sweep: {what} must be sent to worker processes, so their "
                             f"factories must be importable top-level callables: {exc}") from None
        raise ValueError(
            f"run_sweep: trial_fn {trial_fn!r} must be an importable top-level callable "
            f"(it is sent to worker processes by reference): {exc}"
        ) from None


def user_variants(variants: Sequence[str]) -> dict[str, Any] | None:
    """``{name: VariantConfig}`` of the ``variants`` registered in this process beyond the
    built-ins (a variants file, :func:`trackers.variants.register_variant`, ``--agent``),
    which a fresh worker process does not know; None when there are none."""
    from trackers.variants import BUILTIN_VARIANTS, VARIANTS

    extra = {v: VARIANTS[v] for v in variants if v not in BUILTIN_VARIANTS and v in VARIANTS}
    return extra or None


def register_user_variants(registry: dict[str, Any] | None) -> None:
    """Register ``registry`` (from :func:`user_variants`) in this process where it differs."""
    if not registry:
        return
    from trackers.variants import VARIANTS, register_variant

    for name, cfg in registry.items():
        if VARIANTS.get(name) != cfg:
            register_variant(name, cfg, replace=True)


def unimportable_main(fn: Callable) -> bool:
    """True when ``fn`` lives in a ``__main__`` that a spawned process cannot import again (a
    script read from stdin, ``python -c``, most notebooks): workers could not unpickle it."""
    if getattr(fn, "__module__", None) != "__main__":
        return False
    file = getattr(sys.modules.get("__main__"), "__file__", None)
    return not file or not os.path.isfile(file)


def execute_job(trial_fn: Callable[[Trial], list[dict]] | None,
                job: Sequence[Trial], timeout: float | None = None,
                registry: dict[str, Any] | None = None) -> list[dict]:
    """Records of one unit of work: ``job``'s trials through ``trial_fn`` one by one, or, with
    ``trial_fn=None``, one shared simulation (:func:`execute_shared_episodes`); ``timeout``
    seconds per trial (None: none); ``registry``: user variants to register first
    (:func:`user_variants`)."""
    try:
        register_user_variants(registry)
    except Exception as exc:  # noqa: BLE001 (a variant that cannot register fails its trials)
        return [failure_record(t, exc) for t in job]
    if trial_fn is None:
        return execute_shared_episodes(job, timeout)
    return [execute_trial(trial_fn, t, timeout) for t in job]


def run_jobs(backend: str, trial_fn: Callable[[Trial], list[dict]] | None,
             jobs: Sequence[tuple[Trial, ...]], on_record: Callable[[dict], None],
             workers: int | None, address: str | None, start_method: str,
             timeout: float | None = None, registry: dict[str, Any] | None = None) -> None:
    """Run ``jobs`` on ``backend`` ("serial", "local" or "ray"), each record to ``on_record``;
    ``workers`` None means every usable core (local) or the cluster's CPUs (ray); ``timeout``
    seconds per trial (see the module docstring); ``registry``: the user variants every job
    registers before its first trial (:func:`user_variants`)."""
    if backend == "serial":
        for job in jobs:
            for rec in execute_job(trial_fn, job, timeout, registry):
                on_record(rec)
    elif backend == "local":
        _run_local(trial_fn, jobs, on_record, workers or available_cpus(), start_method, timeout,
                   registry)  # fmt: skip
    else:
        _run_ray(trial_fn, jobs, on_record, workers, address, timeout, registry)


def _pool_pass(trial_fn, jobs, on_record, workers, ctx,
               registry=None) -> list[tuple[Trial, ...]]:
    """Run ``jobs`` in one process pool; return those lost to a dying worker (not recorded)."""
    lost: list[tuple[Trial, ...]] = []
    pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx)
    try:
        futures = {pool.submit(execute_job, trial_fn, job, None, registry): job for job in jobs}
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


def _kill_workers(pool: cf.ProcessPoolExecutor) -> None:
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.kill()


def _timed_pass(trial_fn, jobs, on_record, workers, ctx, timeout,
                registry=None) -> list[tuple[Trial, ...]]:
    """:func:`_pool_pass` with a deadline per job: at most ``workers`` jobs in flight (so each
    starts when submitted), and a job still running :data:`KILL_GRACE_S` past its trials'
    timeouts (plus :data:`WORKER_START_S` for a fresh worker's first job) is recorded as timed
    out, its worker killed and the pool replaced (the other jobs
    in flight then run again). Returns the jobs lost to a worker that died on its own."""
    queue, lost = list(jobs), []
    while queue:
        pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(queue)), mp_context=ctx)
        in_flight: dict[cf.Future, tuple[tuple[Trial, ...], float]] = {}
        recycle = broken = False
        submitted = 0  # the first `workers` jobs of a pool also wait for their worker to start
        try:
            while (queue or in_flight) and not (recycle or broken):
                while queue and len(in_flight) < workers:
                    job = queue.pop(0)
                    deadline = (time.monotonic() + timeout * len(job) + KILL_GRACE_S
                                + (WORKER_START_S if submitted < workers else 0.0))
                    submitted += 1
                    fut = pool.submit(execute_job, trial_fn, job, timeout, registry)
                    in_flight[fut] = (job, deadline)
                wait_s = min(d for _, d in in_flight.values()) - time.monotonic()
                done, _ = cf.wait(in_flight, timeout=max(0.0, wait_s),
                                  return_when=cf.FIRST_COMPLETED)  # fmt: skip
                for fut in done:
                    job, _ = in_flight.pop(fut)
                    try:
                        recs = fut.result()
                    except cf.process.BrokenProcessPool:
                        lost.append(job)
                        broken = True
                        continue
                    except Exception as exc:  # noqa: BLE001 (e.g. a result that cannot be unpickled)
                        recs = [failure_record(t, exc) for t in job]
                    for rec in recs:
                        on_record(rec)
                now = time.monotonic()
                for fut, (job, deadline) in list(in_flight.items()):
                    if deadline <= now and not fut.done():
                        del in_flight[fut]
                        recycle = True
                        for t in job:
                            on_record(failure_record(t, TrialTimeout(
                                f"the trial ran past the trial timeout of {timeout:g} s and "
                                f"did not respond: its worker process was killed")))
        finally:
            if recycle or broken:
                _kill_workers(pool)
            pool.shutdown(wait=True, cancel_futures=True)
        again = []
        for fut, (job, _) in in_flight.items():  # unfinished when the pool went down
            exc = fut.exception() if fut.done() and not fut.cancelled() else None
            if fut.done() and not fut.cancelled() and exc is None:
                recs = fut.result()
            elif exc is not None and not isinstance(exc, cf.process.BrokenProcessPool):
                recs = [failure_record(t, exc) for t in job]
            else:  # lost with the pool: at fault only if a worker died on its own
                (lost if broken else again).append(job)
                continue
            for rec in recs:
                on_record(rec)
        queue[:0] = again
    return lost


def _run_local(trial_fn, jobs, on_record, workers, start_method, timeout=None,
               registry=None) -> None:
    ctx = multiprocessing.get_context(start_method)

    def one_pass(jobs, n_workers):
        if timeout is None:
            return _pool_pass(trial_fn, jobs, on_record, n_workers, ctx, registry)
        return _timed_pass(trial_fn, jobs, on_record, n_workers, ctx, timeout, registry)

    lost = one_pass(jobs, workers)
    # A worker that dies (segfault, os._exit, OOM kill) breaks the whole pool, and every
    # unfinished job is lost with it. Rerun those trial by trial, each in a fresh single-worker
    # pool, so the trial that kills its worker is identified and recorded as failed, and the
    # others (shared-simulation partners included) finish.
    for job in sorted(lost, key=jobs.index):
        for trial in job:
            if one_pass([(trial,)], 1):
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


def _run_ray(trial_fn, jobs, on_record, workers, address, timeout=None, registry=None) -> None:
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
                in_flight[remote.remote(fn_ref, job, timeout, registry)] = job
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
