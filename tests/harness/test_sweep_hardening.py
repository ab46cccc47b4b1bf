"""The sweep under bad input and faults: bounded grids, one sweep per folder, rows that JSON
cannot write, trials that never return, folders of another grid, file permissions, and trial
functions a spawned worker cannot import."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dkcf_env.harness import sweep_backends
from dkcf_env.harness.sweep import run_sweep
from dkcf_env.harness.sweep_store import (
    LOCK_NAME,
    TRIALS_DIR,
    SweepFolderBusy,
    SweepFolderConflict,
    load_records,
)
from dkcf_env.harness.sweep_trials import MAX_TRIALS, Trial

TESTS_DIR = Path(__file__).resolve().parent
REPO = TESTS_DIR.parents[1]
SLEEP_ENV = "DKCF_TEST_HARDENING_SLEEP"


# ----------------------------------------------------------------------------- trial functions
def quick_trial(trial: Trial) -> list[dict]:
    """Two rows that depend on the seed and variant; sleeps $DKCF_TEST_HARDENING_SLEEP s."""
    if os.environ.get(SLEEP_ENV):
        time.sleep(float(os.environ[SLEEP_ENV]))
    base = (trial.seed * 7 + len(trial.variant)) % 10 / 10
    return [{"robot": "robot_0", "view": v, "mota": base + i / 100}
            for i, v in enumerate(("local", "global"))]


def set_row_trial(trial: Trial) -> list[dict]:
    """Seed 1 returns a row JSON cannot write (a set)."""
    rows = quick_trial(trial)
    if trial.seed == 1:
        rows[0]["ids"] = {1, 2}
    return rows


def sleepy_trial(trial: Trial) -> list[dict]:
    """Seed 1 never returns (it sleeps, which the alarm interrupts)."""
    if trial.seed == 1:
        time.sleep(1000)
    return quick_trial(trial)


def deaf_trial(trial: Trial) -> list[dict]:
    """Seed 1 never returns and cannot be interrupted by the alarm (SIGALRM blocked)."""
    if trial.seed == 1:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        time.sleep(1000)
    return quick_trial(trial)


def _ok_seeds(res) -> list[int]:
    return sorted(r["trial"]["seed"] for r in res.records.values() if r["status"] == "ok")


# ----------------------------------------------------------------------------- 1: bounded grids
def test_a_huge_grid_is_refused_before_any_trial_is_built(tmp_path):
    """Run in a child with a 3 GiB address-space limit: building 10**9 trials (or even their
    seed list) cannot fit, so only a refusal made up front passes."""
    out = tmp_path / "huge"
    code = textwrap.dedent(f"""
        import resource, sys, time
        sys.path.insert(0, {str(TESTS_DIR)!r})
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        from dkcf_env.harness.sweep import run_sweep
        import test_sweep_hardening as t
        start = time.perf_counter()
        try:
            run_sweep(range(10**9), ["dkcf"], {str(out)!r}, trial_fn=t.quick_trial,
                      backend="serial", progress=False)
        except ValueError as exc:
            print("REFUSED", time.perf_counter() - start, exc)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.startswith("REFUSED"), res.stdout + res.stderr[-2000:]
    assert "1000000000" in res.stdout and f"MAX_TRIALS = {MAX_TRIALS}" in res.stdout
    assert float(res.stdout.split()[1]) < 5.0
    assert not out.exists()


def test_grids_and_unsized_seed_iterables_are_bounded_too():
    """In a child with a 3 GiB address-space limit too (the old code would fill the memory)."""
    code = textwrap.dedent(f"""
        import resource, time
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        from dkcf_env.harness.sweep_trials import make_trials
        big = {{"a": list(range(1000)), "b": list(range(1000)), "c": list(range(1000))}}
        for seeds, variants, grid in (([0], ["dkcf"], big), (iter(range(10**12)), ["dkcf"], None),
                                      (range({MAX_TRIALS}), ["a", "b"], None)):
            start = time.perf_counter()
            try:
                make_trials(seeds, variants, overrides_grid=grid)
            except ValueError as exc:
                print(f"{{time.perf_counter() - start:.3f}}", exc)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert len(lines) == 3, res.stdout
    assert "1000000000 overrides_grid combinations" in lines[0]
    assert f"1000001 or more seeds exceed the limit of MAX_TRIALS = {MAX_TRIALS}" in lines[1]
    assert "2000000 trials (1000000 seeds x 2 variants" in lines[2]
    assert all(float(line.split()[0]) < 10 for line in lines)


# ----------------------------------------------------------------------------- 2: one sweep a folder
def test_a_second_sweep_into_a_busy_folder_is_refused_and_the_first_loses_nothing(tmp_path):
    out = tmp_path / "sweep"
    seeds = list(range(6))
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS_DIR)!r})
        import test_sweep_hardening as t
        from dkcf_env.harness.sweep import run_sweep
        res = run_sweep({seeds!r}, ["dkcf"], {str(out)!r}, backend="local", workers=2,
                        trial_fn=t.quick_trial, progress=False, plots=False)
        print(res.n_ok, len(res.failed))
    """)
    env = {**os.environ, SLEEP_ENV: "0.5"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        lock = out / LOCK_NAME
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if lock.is_file() and lock.read_text().strip() == str(proc.pid):
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()
        with pytest.raises(SweepFolderBusy) as exc:
            run_sweep(seeds, ["dkcf"], out, backend="serial", trial_fn=quick_trial,
                      progress=False, plots=False)  # fmt: skip
        assert str(out) in str(exc.value) and f"pid {proc.pid}" in str(exc.value)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr[-3000:]
    assert stdout.split() == ["6", "0"]
    assert not (out / LOCK_NAME).exists()
    assert sorted(p.name for p in out.iterdir()) == ["summary.md", TRIALS_DIR, "trials.csv"]
    again = run_sweep(seeds, ["dkcf"], out, backend="serial", trial_fn=quick_trial,
                      progress=False, plots=False)  # fmt: skip
    assert again.n_run == 0 and again.n_skipped == 6


# ----------------------------------------------------------------------------- 4: rows JSON cannot write
@pytest.mark.parametrize("backend", ["serial", "local"])
def test_a_row_json_cannot_write_fails_that_trial_only(tmp_path, backend):
    res = run_sweep([0, 1, 2], ["dkcf"], tmp_path, backend=backend, workers=2,
                    trial_fn=set_row_trial, progress=False, plots=False)  # fmt: skip
    assert _ok_seeds(res) == [0, 2]
    (failed,) = res.failed
    assert failed["trial"]["seed"] == 1 and failed["error"].startswith("TypeError")
    assert "JSON serializable" in failed["error"]
    on_disk = load_records(tmp_path)
    assert on_disk[failed["trial_id"]]["status"] == "failed"
    assert len(list(csv.DictReader(open(res.csv_path)))) == 2 * 2


# ----------------------------------------------------------------------------- 5: timeouts
@pytest.mark.parametrize("backend", ["serial", "local"])
def test_a_trial_past_its_timeout_fails_with_the_reason(tmp_path, backend):
    start = time.perf_counter()
    res = run_sweep([0, 1, 2], ["dkcf"], tmp_path, backend=backend, workers=2,
                    trial_fn=sleepy_trial, trial_timeout=1.5, progress=False, plots=False)
    assert time.perf_counter() - start < 60
    assert _ok_seeds(res) == [0, 2]
    (failed,) = res.failed
    assert failed["trial"]["seed"] == 1
    assert failed["error"].startswith("TrialTimeout") and "1.5 s" in failed["error"]


def test_a_worker_deaf_to_the_alarm_is_killed_and_the_others_finish(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_backends, "KILL_GRACE_S", 1.0)
    # a fresh worker's start-up does not count against the timeout (healthy first trials on a
    # loaded machine were killed with it): 8 s of it here, so the deaf trial goes at ~10 s
    monkeypatch.setattr(sweep_backends, "WORKER_START_S", 8.0)
    start = time.perf_counter()
    res = run_sweep([0, 1, 2, 3], ["dkcf"], tmp_path, backend="local", workers=2,
                    trial_fn=deaf_trial, trial_timeout=1.0, progress=False, plots=False)
    assert time.perf_counter() - start < 90
    assert _ok_seeds(res) == [0, 2, 3]
    (failed,) = res.failed
    assert failed["trial"]["seed"] == 1
    assert failed["error"].startswith("TrialTimeout") and "killed" in failed["error"]


def test_trial_timeout_is_validated(tmp_path):
    for bad in (0, -1.0, float("nan"), float("inf"), "3", True):
        with pytest.raises(ValueError, match="trial_timeout"):
            run_sweep([0], ["dkcf"], tmp_path / "x", trial_fn=quick_trial, trial_timeout=bad)
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- 6: one grid a folder
def test_a_folder_of_another_grid_is_refused_unless_forced(tmp_path):
    kw = dict(backend="serial", trial_fn=quick_trial, progress=False, plots=False)
    first = run_sweep([0, 1], ["dkcf"], tmp_path, **kw)
    csv_before = first.csv_path.read_bytes()
    with pytest.raises(SweepFolderConflict, match="2 trial file.*another grid.*force"):
        run_sweep([2], ["dkcf"], tmp_path, **kw)
    assert first.csv_path.read_bytes() == csv_before
    assert len(load_records(tmp_path)) == 2  # nothing ran
    # a resume of the same grid is no conflict
    assert run_sweep([0, 1], ["dkcf"], tmp_path, **kw).n_run == 0
    forced = run_sweep([2], ["local"], tmp_path, force=True, **kw)
    rows = list(csv.DictReader(open(forced.csv_path)))
    assert sorted({(r["variant"], int(r["seed"])) for r in rows}) == [
        ("dkcf", 0), ("dkcf", 1), ("local", 2)]
    summary = forced.summary_path.read_text()
    assert "3 finished trials" in summary and "variants: local, dkcf" in summary


def test_outputs_no_sweep_wrote_are_not_overwritten_silently(tmp_path):
    kw = dict(backend="serial", trial_fn=quick_trial, progress=False, plots=False)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "trials.csv").write_text("name,score\nalice,3\n")
    with pytest.raises(SweepFolderConflict, match=r"trials\.csv was not written by a sweep"):
        run_sweep([0], ["dkcf"], tmp_path / "a", **kw)
    assert (tmp_path / "a" / "trials.csv").read_text() == "name,score\nalice,3\n"
    run_sweep([0], ["dkcf"], tmp_path / "a", force=True, **kw)
    assert (tmp_path / "a" / "trials.csv").read_text().startswith("trial_id,")
    # a sweep's own table, edited by hand, is no longer the sweep's
    res = run_sweep([0], ["dkcf"], tmp_path / "b", **kw)
    res.csv_path.write_text(res.csv_path.read_text().replace("robot_0", "robot_9"))
    with pytest.raises(SweepFolderConflict, match="trials.csv"):
        run_sweep([0], ["dkcf"], tmp_path / "b", **kw)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "summary.md").write_text("my notes\n")
    with pytest.raises(SweepFolderConflict, match="summary.md"):
        run_sweep([0], ["dkcf"], tmp_path / "c", **kw)


# ----------------------------------------------------------------------------- 7: permissions
def test_output_files_respect_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        res = run_sweep([0, 1], ["dkcf"], tmp_path, backend="serial", trial_fn=quick_trial,
                        progress=False, plots=False)  # fmt: skip
    finally:
        os.umask(old)
    paths = [res.csv_path, res.summary_path, *(tmp_path / TRIALS_DIR).iterdir()]
    assert len(paths) == 4
    assert {oct(p.stat().st_mode & 0o777) for p in paths} == {"0o644"}


# ----------------------------------------------------------------------------- 8: __main__ on stdin
def test_a_trial_fn_of_a_script_on_stdin_runs_serially_with_a_warning(tmp_path):
    script = textwrap.dedent(f"""
        from dkcf_env.harness.sweep import run_sweep

        def my_trial(trial):
            return [{{"robot": "robot_0", "view": "local", "mota": trial.seed / 10}}]

        res = run_sweep([0, 1, 2], ["dkcf"], {str(tmp_path)!r}, backend="local", workers=2,
                        trial_fn=my_trial, progress=False, plots=False)
        print("OK", res.n_ok, len(res.failed))
    """)
    res = subprocess.run([sys.executable, "-"], input=script, capture_output=True, text=True,
                         timeout=120, cwd=tmp_path, check=False)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split() == ["OK", "3", "0"], res.stderr[-3000:]
    assert "RuntimeWarning" in res.stderr and "cannot import" in res.stderr
    assert "running the trials serially" in res.stderr
    assert (tmp_path / "trials.csv").read_text().count("\n") == 4
