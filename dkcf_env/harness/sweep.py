"""Monte Carlo sweeps: seeds x variants (x scenario and agent overrides), locally or on Ray.

:func:`run_sweep` is the entry point; the parts are modules of one job each:
:mod:`~dkcf_env.harness.sweep_trials` (what a trial is, the trials of a sweep, running them),
:mod:`~dkcf_env.harness.sweep_store` (the trial files and ``trials.csv``),
:mod:`~dkcf_env.harness.sweep_summary` (Table I, the assembly of the outputs) and
:mod:`~dkcf_env.harness.sweep_backends` (serial, process pool, Ray).

A sweep is a list of :class:`~dkcf_env.harness.sweep_trials.Trial` s. Each trial is run by a
*trial function* ``trial_fn(trial) -> list[dict]`` (one row per (robot, view), see
:func:`dkcf_env.harness.rollout.run_episode`); the default,
:func:`~dkcf_env.harness.sweep_trials.episode_trial`, simulates one episode. The trial function
must be an importable top-level callable, because it is sent to other processes (or machines)
by reference.

With the default trial function, trials that differ only in their tracker variant or agent
overrides share one simulation (:func:`~dkcf_env.harness.sweep_trials.group_by_simulation`):
the world is simulated once, the first trial of each detector configuration tracks its scans
and the others are replayed on that trial's recorded detections
(:func:`~dkcf_env.harness.sweep_trials.execute_shared_episodes`), which is exact (the explorer
never sees tracks) and leaves out the physics, lidar, explorer and detection of every extra
variant.

Guarantees:

* **One file per finished trial, written at once and atomically** (a temporary file in the same
  folder, then ``os.replace``) as ``out_dir/trials/<trial_id>.json``: the rows, the trial's
  fields, ``status`` ("ok" or "failed") and, for a failure, the error and its traceback. Files
  are written by the driver process as results arrive, so Ray workers need no shared disk, and
  killing the sweep at any moment loses no finished trial.
* **Resume**: rerunning the same sweep into the same ``out_dir`` skips every trial that has an
  "ok" file. Failed trials are *retried* by default (``retry_failed=True``): a failure is usually
  a bug that has since been fixed or a resource problem, and a retry that fails again just
  rewrites the failure record. Pass ``retry_failed=False`` to keep failures as they are.
* **A trial that raises does not stop the sweep**: it is recorded with its traceback, the other
  trials go on, and the summary lists it.
* **Determinism**: a trial's rows depend only on the trial (the trial function's promise), every
  row passes through the same JSON round trip whichever backend ran it, and the outputs are
  assembled from the per-trial files in a fixed sorted order; so ``backend="serial"``,
  ``"local"`` with any number of workers and ``"ray"`` write byte-identical ``trials.csv`` and
  ``summary.md``.

Outputs (rebuilt from the trial files by :func:`~dkcf_env.harness.sweep_summary.assemble` after
every run):
``trials.csv`` (one row per trial x robot x view), ``summary.md`` (the paper's Table I: per robot,
local and global view, mean / median / std / range per variant and the difference of means to
the first variant) and ``<metric>_boxplot*.png`` (paper Fig. 3).

* **One sweep at a time per ``out_dir``**: a sweep holds an exclusive lock on the folder
  (``flock`` on ``out_dir/.sweep.lock``, which names its pid, removed at the end); a second
  sweep into it raises :class:`~dkcf_env.harness.sweep_store.SweepFolderBusy` naming the folder
  and that pid before touching anything. Once it holds the lock, a run removes the stale
  temporary files of a killed run (whose lock died with it).
* **One grid per ``out_dir``**: ``trials.csv`` and ``summary.md`` describe the trials of the
  folder, so a sweep refuses (:class:`~dkcf_env.harness.sweep_store.SweepFolderConflict`, a
  ValueError, before any trial runs) a folder holding trial files of another grid, and a
  ``trials.csv`` or ``summary.md`` that no sweep of the folder's trial files wrote (see
  :func:`~dkcf_env.harness.sweep_store.foreign_outputs`). ``force=True`` allows both: the
  trials are added to the folder and the outputs are rebuilt from *every* trial file in it.
* **Bounded**: a sweep has at most :data:`~dkcf_env.harness.sweep_trials.MAX_TRIALS` trials;
  a larger grid is refused, naming its size, before any trial is built.
* **Timeouts**: with ``trial_timeout``, a trial still running after that many seconds fails
  with :class:`~dkcf_env.harness.sweep_trials.TrialTimeout` (see
  :mod:`~dkcf_env.harness.sweep_backends`: an alarm in the process running it, and on the
  process pool a worker that does not respond is killed and the pool replaced).
* Output files get the permissions of the umask (``0o666 & ~umask``), as the PNGs do.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dkcf_env.harness.sweep_backends import (
    check_picklable,
    run_jobs,
    unimportable_main,
    user_variants,
)
from dkcf_env.harness.sweep_store import (
    TMP_PREFIX,
    TRIALS_DIR,
    SweepFolderBusy,
    SweepFolderConflict,
    folder_lock,
    foreign_outputs,
    load_records,
    trial_path,
    write_json_atomic,
)
from dkcf_env.harness.sweep_summary import SweepResult, assemble
from dkcf_env.harness.sweep_trials import (
    MAX_TRIALS,
    Trial,
    TrialTimeout,
    episode_trial,
    failure_record,
    group_by_simulation,
    make_trials,
)

__all__ = ["MAX_TRIALS", "SweepFolderBusy", "SweepFolderConflict", "TrialTimeout", "run_sweep"]


def run_sweep(
    seeds: Iterable[int],
    variants: Sequence[str],
    out_dir: str | os.PathLike,
    scenario: Any = "paper",
    overrides_grid: Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Any]] | None = None,
    seconds: float | None = None,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    trial_fn: Callable[[Trial], list[dict]] | None = None,
    progress: bool = True,
    *,
    retry_failed: bool = True,
    summary_metrics: Sequence[str] = ("mota",),
    plots: bool = True,
    start_method: str = "spawn",
    share_simulation: bool = True,
    agent_overrides: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    trial_timeout: float | None = None,
    force: bool = False,
) -> SweepResult:
    """Run every trial of seeds x variants (x overrides) not yet finished in ``out_dir``.

    Args:
        seeds, variants, scenario, overrides_grid, seconds, agent_overrides: the trials, see
            :func:`~dkcf_env.harness.sweep_trials.make_trials` (``agent_overrides``: dotted
            paths of variant parts, e.g. ``{"detector.eps": 0.3}``, one mapping for every trial
            or a list of them). The first variant is the baseline of the summary's "Delta mean"
            lines. ``scenario``: a preset name, a TOML file's path or a
            :class:`~dkcf_env.world.scenario.Scenario` (the trials carry a non-preset one as
            TOML text, labelled by the file's stem or the scenario's name). Variants
            registered in this process beyond the built-ins (:func:`~trackers.variants.
            register_variant`, a variants file) are sent to the workers with the jobs and
            registered there, so their factories must be importable there.
        out_dir: output folder (created); trial files go to ``out_dir/trials``.
        backend: "local" (process pool, default), "ray", or "serial" (in this process, for
            debugging and profiling).
        workers: parallel trials; default all usable cores (local) / the cluster's CPUs (ray,
            existing cluster) / this machine's cores (ray, local cluster, which gets
            ``num_cpus=workers``).
        address: Ray cluster address (e.g. "auto" or "ray://host:10001"); None starts a local
            Ray instance, which is shut down at the end. An already initialised Ray is used as
            is and left running.
        trial_fn: importable top-level ``trial_fn(trial) -> list[dict]``; default
            :func:`~dkcf_env.harness.sweep_trials.episode_trial` (see ``share_simulation``).
        progress: show a tqdm progress bar (on stderr).
        retry_failed: rerun trials whose file records a failure (default True).
        summary_metrics: metrics tabulated in ``summary.md`` and box-plotted.
        plots: write the box-plot PNGs.
        start_method: multiprocessing start method of the local pool ("spawn" by default: no
            state inherited from the parent, same behaviour on every OS).
        share_simulation: with the default trial function, simulate each (scenario, seed,
            seconds, overrides) once and track every variant of it there, the first of each
            detector configuration on the scans and the others replayed on its recording
            (:func:`~dkcf_env.harness.sweep_trials.execute_shared_episodes`): the same rows as
            one episode per trial, bit for bit, for the cost of the extra variants' trackers
            only. Ignored with a custom ``trial_fn``. A shared group is one unit of work (its
            trials finish together).
        trial_timeout: seconds a trial may run (None: no limit); a trial past it is recorded as
            failed with :class:`~dkcf_env.harness.sweep_trials.TrialTimeout`. The alarm is
            SIGALRM, so ``backend="serial"`` needs the main thread, and there (and on Ray) a
            trial stuck in code that never returns to Python is not interrupted; the local
            pool then kills its worker ``KILL_GRACE_S`` later. With shared simulations the
            first trial of a group also spends the simulation's time.
        force: allow an ``out_dir`` holding other trial files or foreign outputs (see the
            module docstring); the outputs then cover every trial file there.

    A ``trial_fn`` defined in a ``__main__`` that a spawned worker cannot import (a script on
    stdin, ``python -c``, a notebook) cannot run on the ``"spawn"``/``"forkserver"`` pool:
    the trials then run serially in this process, with a RuntimeWarning saying so.

    Returns:
        :class:`~dkcf_env.harness.sweep_summary.SweepResult`. Raises ValueError for an invalid
        sweep definition (:class:`~dkcf_env.harness.sweep_store.SweepFolderConflict` for a
        folder of another grid) and SweepFolderBusy for a folder another sweep is running in;
        errors inside trials never propagate (see the module docstring).
    """
    if backend not in ("local", "ray", "serial"):
        raise ValueError(f"run_sweep: backend must be 'local', 'ray' or 'serial', got {backend!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):  # fmt: skip
        raise ValueError(f"run_sweep: workers must be a positive int, got {workers!r}")
    if start_method not in multiprocessing.get_all_start_methods():
        raise ValueError(f"run_sweep: start_method {start_method!r} is not available here")
    if trial_timeout is not None and (isinstance(trial_timeout, bool) or not isinstance(
            trial_timeout, (int, float)) or not math.isfinite(trial_timeout)
            or trial_timeout <= 0):  # fmt: skip
        raise ValueError(f"run_sweep: trial_timeout must be a finite number of seconds > 0, "
                         f"got {trial_timeout!r}")
    shared = trial_fn is None and share_simulation
    trial_fn = episode_trial if trial_fn is None else trial_fn
    if not callable(trial_fn):
        raise ValueError(f"run_sweep: trial_fn must be callable, got {trial_fn!r}")  # noqa: TRY004
    if backend == "local" and start_method != "fork" and not shared and unimportable_main(trial_fn):
        warnings.warn(
            f"run_sweep: trial_fn {trial_fn.__qualname__!r} is defined in a __main__ that worker "
            f"processes cannot import (a script on stdin, python -c, a notebook), so the "
            f"{start_method!r} pool could not run it: running the trials serially in this "
            f"process instead (define trial_fn in an importable module to run them in "
            f"parallel)", RuntimeWarning, stacklevel=2)  # fmt: skip
        backend = "serial"
    if (trial_timeout is not None and backend == "serial"
            and threading.current_thread() is not threading.main_thread()):  # fmt: skip
        raise ValueError("run_sweep: trial_timeout with backend='serial' needs the main thread "
                         "(it uses SIGALRM); use backend='local' here")
    variants = [variants] if isinstance(variants, str) else list(variants)
    trials = make_trials(seeds, variants, scenario, overrides_grid, seconds, agent_overrides)
    registry = user_variants(variants)
    if backend != "serial":
        check_picklable(trial_fn)
        check_picklable(registry, "the sweep's registered variants")

    out_dir = Path(out_dir)
    tdir = out_dir / TRIALS_DIR
    tdir.mkdir(parents=True, exist_ok=True)
    with folder_lock(out_dir):
        return _run_locked(out_dir, trials, variants, trial_fn if not shared else None, backend,
                           workers, address, start_method, trial_timeout, progress, retry_failed,
                           summary_metrics, plots, force, registry)  # fmt: skip


def _run_locked(out_dir: Path, trials: list[Trial], variants: list[str], job_fn, backend,
                workers, address, start_method, trial_timeout, progress, retry_failed,
                summary_metrics, plots, force, registry=None) -> SweepResult:
    """:func:`run_sweep` once the folder lock is held (``job_fn`` None: shared simulations)."""
    tdir = out_dir / TRIALS_DIR
    for folder in (out_dir, tdir):  # temporary files left by a sweep killed mid-write
        for stale in folder.glob(TMP_PREFIX + "*"):
            stale.unlink(missing_ok=True)
    grid = {t.trial_id for t in trials}
    others = sorted(p.stem for p in tdir.glob("*.json")
                    if not p.name.startswith(TMP_PREFIX) and p.stem not in grid)  # fmt: skip
    if others and not force:
        raise SweepFolderConflict(
            f"run_sweep: {out_dir} holds {len(others)} trial file(s) of another grid (e.g. "
            f"{others[0]}); its trials.csv and summary.md would cover this grid only. Use "
            f"another folder, or pass force=True (dkcf sweep --force) to add this grid: the "
            f"outputs then cover every trial file in the folder"
        )
    foreign = foreign_outputs(out_dir)
    if foreign and not force:
        raise SweepFolderConflict(
            f"run_sweep: {foreign[0]} was not written by a sweep of the trial files in "
            f"{out_dir} and would be overwritten; move it away, or pass force=True "
            f"(dkcf sweep --force) to overwrite it"
        )

    existing = load_records(out_dir, trials)
    done_ids = {tid for tid, rec in existing.items() if rec["status"] == "ok" or not retry_failed}
    pending = [t for t in trials if t.trial_id not in done_ids]

    from tqdm.auto import tqdm

    bar = tqdm(
        total=len(trials), initial=len(trials) - len(pending), disable=not progress,
        desc=f"sweep {out_dir.name}", unit="trial", dynamic_ncols=True,
    )  # fmt: skip
    n_failed = 0
    by_id = {t.trial_id: t for t in pending}

    def on_record(rec: dict) -> None:
        nonlocal n_failed
        try:
            write_json_atomic(trial_path(out_dir, rec["trial_id"]), rec)
        except (TypeError, ValueError) as exc:  # not JSON: fail this trial, not the sweep
            rec = failure_record(by_id[rec["trial_id"]], exc)
            write_json_atomic(trial_path(out_dir, rec["trial_id"]), rec)
        n_failed += rec["status"] != "ok"
        bar.update(1)
        if n_failed:
            bar.set_postfix(failed=n_failed)

    # units of work: one shared simulation per group, or one trial each
    jobs = group_by_simulation(pending) if job_fn is None else [(t,) for t in pending]
    try:
        if jobs:
            run_jobs(backend, job_fn, jobs, on_record, workers, address, start_method,
                     trial_timeout, registry)  # fmt: skip
    finally:
        bar.close()

    if others:  # force: the outputs cover the whole folder, this grid's variants first
        every = {Trial.from_fields(r["trial"]).variant for r in load_records(out_dir).values()}
        variants = variants + sorted(every - set(variants))
    records, rows, csv_path, summary_path, plot_paths = assemble(
        out_dir, None if others else trials, variants, summary_metrics, plots
    )
    return SweepResult(
        out_dir=out_dir,
        trials=tuple(trials),
        records=records,
        rows=rows,
        n_run=len(pending),
        n_skipped=len(trials) - len(pending),
        csv_path=csv_path,
        summary_path=summary_path,
        plot_paths=plot_paths,
    )
