"""Monte Carlo sweep harness: trials, resume after a real kill, failures, backends, outputs."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import signal
import statistics
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from dkcf_env.harness.sweep import run_sweep
from dkcf_env.harness.sweep_store import (
    TRIALS_DIR,
    load_records,
    records_to_rows,
    write_json_atomic,
)
from dkcf_env.harness.sweep_summary import summary_markdown
from dkcf_env.harness.sweep_trials import Trial, make_trials

TESTS_DIR = Path(__file__).resolve().parent
ROBOTS = ("robot_0", "robot_1")
VIEWS = ("local", "global")
LOG_ENV = "DKCF_TEST_SWEEP_LOG"  # file that every finished toy trial appends its id to
SLEEP_ENV = "DKCF_TEST_SWEEP_SLEEP"  # seconds each toy trial waits, to pace the kill test


# ----------------------------------------------------------------------------- trial functions
def toy_trial(trial: Trial) -> list[dict]:
    """Track a constant-velocity target with a numpy Kalman filter, per robot and view.

    A real, seeded computation whose result depends on the seed, the variant and the
    ``noise_std`` override; a negative ``noise_std`` makes numpy raise ValueError, a genuine
    failure. Appends the trial id to the file named by $DKCF_TEST_SWEEP_LOG when it finishes.
    """
    noise = float(dict(trial.overrides).get("noise_std", 0.3))
    rng = np.random.default_rng([trial.seed, zlib.crc32(trial.variant.encode())])
    n, dt = 60, 0.1
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]])
    Hm = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    truth = np.zeros((n, 4))
    truth[0] = [0.0, 1.0, 0.0, 0.5]
    for k in range(1, n):
        truth[k] = F @ truth[k - 1] + np.r_[0, rng.normal(0, 0.05), 0, rng.normal(0, 0.05)]
    rows = []
    for r_i, robot in enumerate(ROBOTS):
        z = truth[:, [0, 2]] + rng.normal(0.0, noise * (1 + r_i), size=(n, 2))
        for view in VIEWS:
            q = 0.05 if view == "local" else 0.2
            x, P = np.r_[z[0, 0], 0, z[0, 1], 0], np.eye(4)
            Q, R = q * np.eye(4), max(noise, 1e-3) ** 2 * np.eye(2)
            err = np.zeros(n)
            for k in range(n):
                x, P = F @ x, F @ P @ F.T + Q
                S = Hm @ P @ Hm.T + R
                K = P @ Hm.T @ np.linalg.inv(S)
                x, P = x + K @ (z[k] - Hm @ x), (np.eye(4) - K @ Hm) @ P
                err[k] = np.hypot(*(x[[0, 2]] - truth[k, [0, 2]]))
            rows.append(
                {
                    "robot": robot,
                    "view": view,
                    "mota": float(np.mean(err < 0.3)),
                    "gospa": float(np.sqrt(np.mean(err**2))),
                    "fn": int(np.sum(err >= 0.3)),
                }
            )
    if os.environ.get(SLEEP_ENV):
        time.sleep(float(os.environ[SLEEP_ENV]))
    if os.environ.get(LOG_ENV):
        with open(os.environ[LOG_ENV], "a") as fh:
            fh.write(trial.trial_id + "\n")
    return rows


def crashing_trial(trial: Trial) -> list[dict]:
    """Like :func:`toy_trial`, but seed 1 kills its worker process outright."""
    if trial.seed == 1:
        os._exit(3)
    return toy_trial(trial)


# ----------------------------------------------------------------------------- helpers
def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def trial_files(out: Path) -> list[Path]:
    return sorted((out / TRIALS_DIR).iterdir())


# ----------------------------------------------------------------------------- Trial
def test_trial_id_is_stable_across_processes_and_sensitive_to_every_field():
    t = Trial("paper", "dkcf", 7, 3, (("network.latency_mean", 0.3), ("lidar.noise", 0.01)))
    code = (
        "from dkcf_env.harness.sweep_trials import Trial;"
        "print(Trial('paper','dkcf',7,3.0,{'lidar.noise':0.01,'network.latency_mean':0.3})"
        ".trial_id)"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    other = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=False
    )
    assert other.returncode == 0, other.stderr
    assert other.stdout.strip() == t.trial_id
    assert t.trial_id.startswith("paper_dkcf_s7_")
    assert t.overrides == (("lidar.noise", 0.01), ("network.latency_mean", 0.3))
    variants = [
        Trial("paper", "dkcf-adaptive", 7, 3, t.overrides),
        Trial("paper", "dkcf", 8, 3, t.overrides),
        Trial("paper", "dkcf", 7, 4, t.overrides),
        Trial("paper", "dkcf", 7, None, t.overrides),
        Trial("other", "dkcf", 7, 3, t.overrides),
        Trial("paper", "dkcf", 7, 3, (("network.latency_mean", 0.31), ("lidar.noise", 0.01))),
        Trial("paper", "dkcf", 7, 3),
    ]
    ids = {v.trial_id for v in variants} | {t.trial_id}
    assert len(ids) == len(variants) + 1
    assert Trial.from_fields(json.loads(json.dumps(t.fields()))) == t


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"variant": ""}, "variant"),
        ({"seconds": 0}, "seconds"),
        ({"seconds": float("nan")}, "seconds"),
        ({"overrides": (("a", 1), ("a", 2))}, "overrides"),
        ({"overrides": (("a", object()),)}, "overrides"),
    ],
)
def test_trial_rejects_bad_fields(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Trial(**kwargs)


def test_make_trials_grid_and_list_forms():
    grid = make_trials([0, 1], ["a", "b"], overrides_grid={"x.y": [1, 2, 3], "p": [0.5, 0.7]})
    assert len(grid) == 2 * 2 * 3 * 2
    combos = {t.overrides for t in grid}
    assert combos == {(("p", p), ("x.y", x)) for p in (0.5, 0.7) for x in (1, 2, 3)}
    listed = make_trials([0], ["a"], overrides_grid=[{"x.y": 1}, {"x.y": 2, "p": 0.1}])
    assert [t.overrides for t in listed] == [(("x.y", 1),), (("p", 0.1), ("x.y", 2))]
    with pytest.raises(ValueError, match="duplicate"):
        make_trials([0, 0], ["a"])
    with pytest.raises(ValueError, match="seeds"):
        make_trials([], ["a"])
    with pytest.raises(ValueError, match="backend"):
        run_sweep([0], ["a"], "unused", backend="dask")


# ----------------------------------------------------------------------------- atomic files
def test_atomic_write_never_leaves_partial_files(tmp_path):
    target = tmp_path / "rec.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(TypeError):  # fails half-way through serialisation
        write_json_atomic(target, {"a": 2, "b": object()})
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.json"]
    with pytest.raises(TypeError):
        write_json_atomic(tmp_path / "new.json", [object()])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.json"]
    # what a kill in the middle of a write leaves behind is removed by the next run
    out = tmp_path / "sweep"
    (out / TRIALS_DIR).mkdir(parents=True)
    (out / TRIALS_DIR / ".tmp-killed.part").write_text('{"trial_id": "paper_a_s0')
    res = run_sweep([0], ["a"], out, backend="serial", trial_fn=toy_trial, progress=False)
    assert [p.name for p in trial_files(out)] == [f"{res.trials[0].trial_id}.json"]
    assert sorted(p.name for p in out.iterdir()) == [
        "mota_boxplot.png",
        "summary.md",
        TRIALS_DIR,
        "trials.csv",
    ]


# ----------------------------------------------------------------------------- resume after kill
def test_resume_after_killed_sweep_runs_every_trial_exactly_once(tmp_path, monkeypatch):
    out, log = tmp_path / "sweep", tmp_path / "log.txt"
    seeds, variants = list(range(6)), ["dkcf", "dkcf-adaptive"]
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(TESTS_DIR)!r})
        import test_sweep
        from dkcf_env.harness.sweep import run_sweep
        run_sweep({seeds!r}, {variants!r}, {str(out)!r}, backend="local", workers=2,
                  trial_fn=test_sweep.toy_trial, progress=False)
        """
    )
    env = {**os.environ, LOG_ENV: str(log), SLEEP_ENV: "0.4"}
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            tdir = out / TRIALS_DIR
            if tdir.is_dir() and len(list(tdir.glob("*.json"))) >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"sweep ended before it could be killed: {proc.stderr.read()}"
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool workers, no clean-up
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stderr.close()

    survivors = load_records(out)
    all_ids = {t.trial_id for t in make_trials(seeds, variants)}
    assert 3 <= len(survivors) < len(all_ids)
    assert all(rec["status"] == "ok" and len(rec["rows"]) == 4 for rec in survivors.values())
    # every trial file there is complete (a write cut short by the kill is only a .part file)
    for p in (out / TRIALS_DIR).glob("*.json"):
        assert json.loads(p.read_text())["trial_id"] == p.stem
    assert not (out / "trials.csv").exists()

    log.write_text("")
    monkeypatch.setenv(LOG_ENV, str(log))
    res = run_sweep(seeds, variants, out, workers=2, trial_fn=toy_trial, progress=False)
    rerun = log.read_text().split()
    assert sorted(rerun) == sorted(all_ids - set(survivors))  # each missing trial once
    assert res.n_skipped == len(survivors) and res.n_run == len(all_ids) - len(survivors)
    assert {p.stem for p in trial_files(out)} == all_ids  # no temp files left either
    rows = read_csv(res.csv_path)
    assert len(rows) == len(all_ids) * 4
    counts = {tid: sum(r["trial_id"] == tid for r in rows) for tid in all_ids}
    assert set(counts.values()) == {4}

    log.write_text("")
    again = run_sweep(seeds, variants, out, workers=2, trial_fn=toy_trial, progress=False)
    assert log.read_text() == "" and again.n_run == 0 and again.n_skipped == len(all_ids)
    assert again.csv_path.read_bytes() == res.csv_path.read_bytes()


# ----------------------------------------------------------------------------- failures
def test_failing_trials_are_recorded_and_the_others_finish(tmp_path):
    out = tmp_path / "sweep"
    grid = [{"noise_std": 0.2}, {"noise_std": -1.0}]  # numpy raises ValueError for scale < 0
    res = run_sweep(
        [0, 1], ["dkcf"], out, overrides_grid=grid, workers=2, trial_fn=toy_trial, progress=False
    )
    assert res.n_ok == 2 and len(res.failed) == 2
    for rec in res.failed:
        assert dict(map(tuple, rec["trial"]["overrides"]))["noise_std"] == -1.0
        assert rec["error"].startswith("ValueError")
        assert "Traceback" in rec["traceback"] and "toy_trial" in rec["traceback"]
        assert rec["rows"] == []
        on_disk = json.loads((out / TRIALS_DIR / f"{rec['trial_id']}.json").read_text())
        assert on_disk["status"] == "failed" and on_disk["traceback"] == rec["traceback"]
    rows = read_csv(res.csv_path)
    assert len(rows) == 2 * 4 and {r["overrides"] for r in rows} == {'{"noise_std":0.2}'}
    summary = res.summary_path.read_text()
    assert "## Failed trials" in summary
    assert all(rec["trial_id"] in summary for rec in res.failed)

    retried = run_sweep(
        [0, 1], ["dkcf"], out, overrides_grid=grid, workers=2, trial_fn=toy_trial, progress=False
    )
    assert retried.n_run == 2 and retried.n_skipped == 2 and len(retried.failed) == 2
    kept = run_sweep(
        [0, 1],
        ["dkcf"],
        out,
        overrides_grid=grid,
        backend="serial",
        trial_fn=toy_trial,
        progress=False,
        retry_failed=False,
    )
    assert kept.n_run == 0 and len(kept.failed) == 2


def test_a_trial_that_kills_its_worker_is_recorded_and_the_others_finish(tmp_path):
    res = run_sweep(
        [0, 1, 2], ["dkcf"], tmp_path, workers=2, trial_fn=crashing_trial, progress=False
    )
    assert [r["trial"]["seed"] for r in res.failed] == [1]
    assert "died" in res.failed[0]["error"]
    assert sorted({int(r["seed"]) for r in read_csv(res.csv_path)}) == [0, 2]


def test_unpicklable_trial_fn_is_refused(tmp_path):
    with pytest.raises(ValueError, match="trial_fn"):
        run_sweep([0], ["a"], tmp_path, trial_fn=lambda t: [], progress=False)


# ----------------------------------------------------------------------------- outputs
def test_outputs_match_the_trial_files_and_independent_statistics(tmp_path):
    seeds, variants = list(range(5)), ["dkcf", "dkcf-adaptive"]
    res = run_sweep(
        seeds,
        variants,
        tmp_path,
        backend="serial",
        trial_fn=toy_trial,
        progress=False,
        summary_metrics=("mota", "gospa"),
    )
    # trials.csv: every row of every trial file, floats exactly as computed
    rows = read_csv(res.csv_path)
    assert list(rows[0])[:8] == [
        "trial_id",
        "scenario",
        "variant",
        "seed",
        "seconds",
        "overrides",
        "robot",
        "view",
    ]
    direct = {(t.trial_id, r["robot"], r["view"]): r for t in res.trials for r in toy_trial(t)}
    assert len(rows) == len(direct) == len(seeds) * len(variants) * 4
    for row in rows:
        ref = direct[(row["trial_id"], row["robot"], row["view"])]
        assert float(row["mota"]) == ref["mota"] and float(row["gospa"]) == ref["gospa"]
        assert int(row["fn"]) == ref["fn"]
    # summary.md: Table I numbers from the statistics module, Delta mean vs the first variant
    table = {}
    for line in res.summary_path.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 6:
            table.setdefault(cells[0], []).append(cells[1:])
    for metric_index, metric in enumerate(("mota", "gospa")):
        for robot in ROBOTS:
            for view in VIEWS:
                means = {}
                for variant in variants:
                    vals = [
                        direct[(t.trial_id, robot, view)][metric]
                        for t in res.trials
                        if t.variant == variant
                    ]
                    means[variant] = statistics.fmean(vals)
                    label = f"{variant} ({view.capitalize()})"
                    robot_rows = table[label][metric_index * len(ROBOTS) + ROBOTS.index(robot)]
                    assert robot_rows == [
                        f"{statistics.fmean(vals):.3f}",
                        f"{statistics.median(vals):.3f}",
                        f"{statistics.stdev(vals):.3f}",
                        f"[{min(vals):.2f}, {max(vals):.2f}]",
                        str(len(vals)),
                    ]
                delta = table["&Delta; Mean (dkcf-adaptive &minus; dkcf)"]
                k = (metric_index * len(ROBOTS) + ROBOTS.index(robot)) * len(VIEWS)
                k += VIEWS.index(view)
                expected = f"{means['dkcf-adaptive'] - means['dkcf']:+.3f}"
                expected = "+0.000" if expected == "-0.000" else expected
                assert delta[k][0] == f"*{expected}*"
    assert [p.name for p in res.plot_paths] == ["mota_boxplot.png", "gospa_boxplot.png"]
    for p in res.plot_paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_results_do_not_depend_on_backend_or_worker_count(tmp_path):
    kw = {"seeds": [3, 1, 2], "variants": ["b", "a"], "trial_fn": toy_trial, "progress": False}
    serial = run_sweep(out_dir=tmp_path / "serial", backend="serial", **kw)
    one = run_sweep(out_dir=tmp_path / "one", backend="local", workers=1, **kw)
    two = run_sweep(out_dir=tmp_path / "two", backend="local", workers=2, **kw)
    for other in (one, two):
        assert other.csv_path.read_bytes() == serial.csv_path.read_bytes()
        assert other.summary_path.read_bytes() == serial.summary_path.read_bytes()
    rows = records_to_rows(load_records(tmp_path / "two").values())
    assert [(r["variant"], r["seed"]) for r in rows[::4]] == [
        ("a", 1),
        ("a", 2),
        ("a", 3),
        ("b", 1),
        ("b", 2),
        ("b", 3),
    ]
    assert summary_markdown(serial.rows, variants=["b", "a"]).count("(b &minus; a)") == 0
    assert summary_markdown(serial.rows, variants=["b", "a"]).count("(a &minus; b)") == 4


@pytest.mark.ray
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_ray_backend_gives_identical_trials_csv(tmp_path):
    kw = {
        "seeds": [0, 1],
        "variants": ["dkcf", "dkcf-adaptive"],
        "trial_fn": toy_trial,
        "progress": False,
        "workers": 2,
    }
    local = run_sweep(out_dir=tmp_path / "local", backend="local", **kw)
    ray_res = run_sweep(out_dir=tmp_path / "ray", backend="ray", **kw)
    assert ray_res.n_run == 4 and not ray_res.failed
    assert ray_res.csv_path.read_bytes() == local.csv_path.read_bytes()
    assert ray_res.summary_path.read_bytes() == local.summary_path.read_bytes()
    import ray

    assert not ray.is_initialized()  # the sweep shut down the Ray instance it started

    # the default trial function's shared simulations (a job of several trials) on Ray
    kw = {"seeds": [1], "variants": ["dkcf", "local"], "seconds": 2, "progress": False,
          "workers": 1, "plots": False}
    local = run_sweep(out_dir=tmp_path / "local-real", backend="local", **kw)
    ray_res = run_sweep(out_dir=tmp_path / "ray-real", backend="ray", **kw)
    assert ray_res.n_run == 2 and not ray_res.failed, ray_res.describe()
    assert ray_res.csv_path.read_bytes() == local.csv_path.read_bytes()


# ----------------------------------------------------------------------------- real episodes
def test_default_trial_fn_runs_real_episodes_end_to_end(tmp_path):
    """2 seeds x 2 variants of 3 s paper episodes, plus an invalid scenario override."""
    from dkcf_env.harness.rollout import run_episode

    seeds, variants = [0, 1], ["dkcf", "dkcf-adaptive"]
    res = run_sweep(seeds, variants, tmp_path / "ok", seconds=3, workers=2, progress=False)
    assert res.n_ok == 4 and not res.failed, res.describe()
    rows = read_csv(res.csv_path)
    assert len({r["trial_id"] for r in rows}) == 4
    # dkcf tracks the shared simulation; dkcf-adaptive is replayed on its recording: both
    # must be the numbers of the variant's own episode, exactly
    for variant in variants:
        direct = run_episode("paper", variant, seed=1, seconds=3, record=False).metrics
        mine = [r for r in rows if r["variant"] == variant and r["seed"] == "1"]
        assert [(r["robot"], r["view"]) for r in mine] == [(d["robot"], d["view"]) for d in direct]
        for r, d in zip(mine, direct):
            for key in ("mota", "motp", "idf1", "gospa", "nees"):
                if isinstance(d[key], float) and np.isnan(d[key]):
                    assert r[key] == "nan"
                else:
                    assert float(r[key]) == d[key], (variant, key)
            for key in ("idsw", "fp", "fn", "gt"):
                assert int(r[key]) == d[key]
    assert "### MOTA" in res.summary_path.read_text()

    bad = run_sweep(
        [0],
        ["dkcf"],
        tmp_path / "bad",
        seconds=3,
        backend="serial",
        overrides_grid=[{"network.latency_mean": -1.0}],
        progress=False,
    )
    assert bad.n_ok == 0 and len(bad.failed) == 1
    assert "ValueError" in bad.failed[0]["error"] and "latency_mean" in bad.failed[0]["error"]
    assert "with_overrides" in bad.failed[0]["traceback"]


def test_shared_simulation_equals_one_episode_per_trial(tmp_path):
    """Grouping by simulation changes the work, not the numbers: byte-identical outputs."""
    kw = {"seeds": [2], "variants": ["local", "dkcf", "dkcf-adaptive"], "seconds": 4,
          "progress": False, "backend": "serial", "plots": False}
    shared = run_sweep(out_dir=tmp_path / "shared", **kw)
    single = run_sweep(out_dir=tmp_path / "single", share_simulation=False, **kw)
    assert shared.n_ok == single.n_ok == 3
    assert shared.csv_path.read_bytes() == single.csv_path.read_bytes()
    assert shared.summary_path.read_bytes() == single.summary_path.read_bytes()


def test_simulation_groups_split_on_seed_length_and_scenario_overrides_only():
    from dkcf_env.harness.sweep_trials import group_by_simulation, simulation_key

    trials = make_trials([0, 1], ["dkcf", "dkcf-adaptive", "local"], seconds=5)
    groups = group_by_simulation(trials)
    assert [[(t.variant, t.seed) for t in g] for g in groups] == [
        [("dkcf", 0), ("dkcf-adaptive", 0), ("local", 0)],
        [("dkcf", 1), ("dkcf-adaptive", 1), ("local", 1)],
    ]
    a = Trial(variant="dkcf", seed=0, seconds=5)
    assert simulation_key(a) != simulation_key(Trial(variant="dkcf", seed=0, seconds=6))
    assert simulation_key(a) != simulation_key(
        Trial(variant="dkcf", seed=0, seconds=5, overrides={"network.latency_mean": 0.2}))
    # the world does not depend on the trackers: variants, their agent overrides (detector
    # ones included) and unknown variants (which fail before any simulation) share it
    for other in (Trial(variant="no-such-variant", seed=0, seconds=5),
                  Trial(variant="dkcf", seed=0, seconds=5, agent_overrides={"detector.eps": 0.3}),
                  Trial(variant="local", seed=0, seconds=5,
                        agent_overrides={"tracker.max_misses": 3})):
        assert simulation_key(other) == simulation_key(a)


# ----------------------------------------------------------------------------- agent overrides
def test_trials_without_agent_overrides_keep_their_ids_fields_and_csv_layout(tmp_path):
    plain = Trial("paper", "dkcf", 7, 3.0, {"lidar.noise": 0.01})
    assert plain.trial_id == "paper_dkcf_s7_e4eea9bdaf01"  # the id of earlier versions
    assert "agent_overrides" not in plain.fields() and plain.agent_overrides_json == "{}"
    tuned = Trial("paper", "dkcf", 7, 3.0, {"lidar.noise": 0.01},
                  {"tracker.max_misses": 3, "detector.eps": np.float64(0.3)})
    assert tuned.agent_overrides == (("detector.eps", 0.3), ("tracker.max_misses", 3))
    assert tuned.agent_overrides_json == '{"detector.eps":0.3,"tracker.max_misses":3}'
    assert tuned.trial_id != plain.trial_id and tuned.trial_id.startswith("paper_dkcf_s7_")
    assert Trial.from_fields(json.loads(json.dumps(tuned.fields()))) == tuned
    with pytest.raises(ValueError, match="agent_overrides"):
        Trial(agent_overrides={"detector.static_map": object()})
    with pytest.raises(ValueError, match="agent_overrides"):
        Trial(agent_overrides=(("tracker.max_misses", 1), ("tracker.max_misses", 2)))

    trials = make_trials([0, 1], ["a", "b"], agent_overrides=[{}, {"tracker.max_misses": 3}])
    assert [(t.agent_overrides, t.variant, t.seed) for t in trials] == [
        (a, v, s) for a in ((), (("tracker.max_misses", 3),)) for v in "ab" for s in (0, 1)]
    one = make_trials([0], ["a"], agent_overrides={"detector.eps": 0.3})
    assert [t.agent_overrides for t in one] == [(("detector.eps", 0.3),)]

    kw = {"backend": "serial", "trial_fn": toy_trial, "progress": False, "plots": False}
    res = run_sweep([0, 1], ["dkcf"], tmp_path / "plain", **kw)
    header = res.csv_path.read_text().splitlines()[0].split(",")
    assert header[:8] == ["trial_id", "scenario", "variant", "seed", "seconds", "overrides",
                          "robot", "view"]
    assert "agent overrides" not in res.summary_path.read_text()
    mixed = run_sweep([0, 1], ["dkcf"], tmp_path / "mixed",
                      agent_overrides=[{}, {"tracker.max_misses": 3}], **kw)
    rows = read_csv(mixed.csv_path)
    assert list(rows[0])[5:8] == ["overrides", "agent_overrides", "robot"]
    # sorted as the overrides are, by canonical JSON ('{"' before '{}')
    assert [r["agent_overrides"] for r in rows] == ['{"tracker.max_misses":3}'] * 8 + ["{}"] * 8
    summary = mixed.summary_path.read_text()
    assert summary.count("## Scenario") == 2
    assert summary.index("agent overrides `{\"tracker.max_misses\":3}`") < summary.index(
        "## Scenario `paper`, overrides `{}`, 2 seeds")
    # the trials without agent overrides are the plain sweep's, row for row
    plain_rows = read_csv(res.csv_path)
    assert [{k: v for k, v in r.items() if k != "agent_overrides"} for r in rows[8:]] == plain_rows


def test_agent_overrides_share_one_simulation_and_equal_their_own_episodes(tmp_path, monkeypatch):
    """Three trials differing only in agent overrides are simulated once; one changes the
    detector (tracked on the scans itself), one only the tracker (replayed on the plain trial's
    detections); each has the rows of its own run_episode."""
    from dkcf_env.harness import rollout

    configs = [{}, {"detector.cylinder_radius": 0.2}, {"tracker.max_misses": 3}]
    direct = [rollout.run_episode("paper", "dkcf", seed=0, seconds=3, record=False,
                                  agent_overrides=c or None).metrics for c in configs]
    assert direct[0] != direct[1]  # the overrides do change the episode
    calls = []
    real_simulate = rollout.simulate

    def counted(*args, **kwargs):
        calls.append(args)
        return real_simulate(*args, **kwargs)

    monkeypatch.setattr(rollout, "simulate", counted)
    res = run_sweep([0], ["dkcf"], tmp_path, seconds=3, backend="serial", progress=False,
                    plots=False, agent_overrides=configs)
    assert res.n_ok == 3 and not res.failed, res.describe()
    assert len(calls) == 1
    rows = read_csv(res.csv_path)
    for config, metrics in zip(configs, direct):
        key = json.dumps(config, separators=(",", ":"))
        mine = [r for r in rows if r["agent_overrides"] == key]
        assert [(r["robot"], r["view"]) for r in mine] == [(d["robot"], d["view"]) for d in metrics]
        for r, d in zip(mine, metrics):
            for name in ("mota", "motp", "idf1", "gospa"):
                assert float(r[name]) == d[name] or (np.isnan(d[name]) and r[name] == "nan")
            for name in ("idsw", "fp", "fn", "gt"):
                assert int(r[name]) == d[name], (config, name)


def test_a_failed_shared_simulation_fails_each_trial_for_its_own_reason(tmp_path):
    res = run_sweep([0], ["dkcf", "dkcf-adaptive", "no-such-variant"], tmp_path, seconds=2,
                    overrides_grid=[{"network.latency_mean": -1.0}], backend="serial",
                    progress=False, plots=False)
    assert res.n_ok == 0 and len(res.failed) == 3
    known = [r for r in res.failed if r["trial"]["variant"] != "no-such-variant"]
    for rec in known:  # the group's simulation hit the bad override: every trial fails
        assert "latency_mean" in rec["error"], rec["trial"]["variant"]
        assert "with_overrides" in rec["traceback"]
    # each later trial shows the one failure, not a traceback grown by the trials before it
    lengths = sorted(len(r["traceback"].splitlines()) for r in known)
    assert lengths[-1] - lengths[0] <= 2, lengths
    # the unknown variant fails for its own reason, before any simulation
    (unknown,) = [r for r in res.failed if r["trial"]["variant"] == "no-such-variant"]
    assert "unknown variant 'no-such-variant'" in unknown["error"]

    # an unknown variant fails on its own; its seed's known variants still run
    res = run_sweep([0], ["no-such-variant", "local"], tmp_path / "unknown", seconds=2,
                    backend="serial", progress=False, plots=False)
    assert res.n_ok == 1 and len(res.failed) == 1
    assert "unknown variant 'no-such-variant'" in res.failed[0]["error"]


def test_a_variant_that_fails_does_not_fail_the_variants_sharing_its_simulation(
        tmp_path, monkeypatch):
    """A tracker fault injected into the 'ci' rule (tracked first on the shared simulation)
    fails the 'ci' trial only; 'dkcf' then tracks the scans itself and is exact."""
    import trackers.fusion.consensus
    from dkcf_env.harness.rollout import run_episode

    direct = run_episode("paper", "dkcf", seed=0, seconds=3, record=False).metrics

    def broken(*args, **kwargs):
        raise RuntimeError("injected fault in covariance intersection")

    monkeypatch.setattr(trackers.fusion.consensus, "covariance_intersection", broken)
    res = run_sweep([0], ["ci", "dkcf"], tmp_path, seconds=3, backend="serial",
                    progress=False, plots=False)
    assert [r["trial"]["variant"] for r in res.failed] == ["ci"]
    assert "injected fault" in res.failed[0]["error"]
    rows = [r for r in read_csv(res.csv_path) if r["variant"] == "dkcf"]
    assert [float(r["mota"]) for r in rows] == [d["mota"] for d in direct]

    # resuming retries the failed trial only (the fault is gone now)
    monkeypatch.undo()
    again = run_sweep([0], ["ci", "dkcf"], tmp_path, seconds=3, backend="serial",
                      progress=False, plots=False)
    assert again.n_run == 1 and again.n_ok == 2 and not again.failed


def test_an_unknown_variant_fails_without_simulating(monkeypatch):
    import dkcf_env.harness.rollout
    from dkcf_env.harness.sweep_trials import execute_shared_episodes

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated")

    monkeypatch.setattr(dkcf_env.harness.rollout, "simulate", no_simulation)
    (rec,) = execute_shared_episodes([Trial(variant="no-such-variant", seed=0, seconds=2)])
    assert rec["status"] == "failed" and "unknown variant 'no-such-variant'" in rec["error"]
