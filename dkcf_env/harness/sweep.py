"""Monte Carlo sweeps: seeds x variants (x scenario overrides), locally or on a Ray cluster.

A sweep is a list of :class:`Trial` s. Each trial is run by a *trial function*
``trial_fn(trial) -> list[dict]`` (one row per (robot, view), see
:func:`dkcf_env.harness.rollout.run_episode`); the default, :func:`episode_trial`, simulates one episode.
The trial function must be an importable top-level callable, because it is sent to other
processes (or machines) by reference.

With the default trial function, trials that differ only in their tracker variant share one
simulation (:func:`group_by_simulation`): the world is simulated once, the first trial tracks its
scans and the others are replayed on that trial's recorded detections
(:func:`execute_shared_episodes`), which is exact (the explorer never sees tracks) and leaves
out the physics, lidar, explorer and detection of every extra variant.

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

Outputs (rebuilt from the trial files by :func:`assemble` after every run):
``trials.csv`` (one row per trial x robot x view), ``summary.md`` (the paper's Table I: per robot,
local and global view, mean / median / std / range per variant and the difference of means to
the first variant) and ``<metric>_boxplot*.png`` (paper Fig. 3).

One sweep at a time per ``out_dir``: a run removes stale temporary files left by a killed run.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import pickle
import re
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Row columns that identify a trial; they lead every ``trials.csv`` row.
TRIAL_COLUMNS = ("trial_id", "scenario", "variant", "seed", "seconds", "overrides")
#: Metric columns that come first (in this order) when present; any other keys follow, sorted.
METRIC_ORDER = (
    "mota", "motp", "idf1", "idsw", "fp", "fn", "gt", "gospa", "nees",
)  # fmt: skip
#: Order of views in tables and files; unknown views follow alphabetically.
VIEW_ORDER = ("local", "global")
TRIALS_DIR = "trials"
_TMP_PREFIX = ".tmp-"
_ID_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


# ---------------------------------------------------------------------------- trials
def _canonical_value(path: str, value: Any) -> Any:
    """A hashable, JSON-representable copy of an override value (lists become tuples)."""
    if isinstance(value, (np.generic,)):
        value = value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_canonical_value(path, v) for v in list(value))
    raise ValueError(
        f"Trial.overrides: value of {path!r} must be a number, string, bool, None or a sequence "
        f"of those, got {type(value).__name__}"
    )


def _jsonable(value: Any) -> Any:
    """Plain-Python copy of ``value`` (tuples -> lists, numpy scalars -> Python scalars)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class Trial:
    """One episode of a sweep.

    Attributes:
        scenario: scenario preset name (or whatever the trial function accepts), default "paper".
        variant: tracker variant name (see ``trackers.variants.variant_names()``).
        seed: episode seed, a non-negative int.
        seconds: episode length in simulated seconds; None = the scenario's own duration.
        overrides: ``((dotted.path, value), ...)`` scenario overrides, sorted by path; a mapping
            is accepted and converted. Values are numbers, strings, bools, None or tuples.
    """

    scenario: str = "paper"
    variant: str = "dkcf-adaptive"
    seed: int = 0
    seconds: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(f"Trial.scenario must be a non-empty string, got {self.scenario!r}")
        if not isinstance(self.variant, str) or not self.variant:
            raise ValueError(f"Trial.variant must be a non-empty string, got {self.variant!r}")
        seed = self.seed
        if isinstance(seed, np.integer):
            seed = int(seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"Trial.seed must be a non-negative int, got {self.seed!r}")
        object.__setattr__(self, "seed", seed)
        if self.seconds is not None:
            try:
                seconds = float(self.seconds)
            except (TypeError, ValueError):
                raise ValueError(f"Trial.seconds must be a number, got {self.seconds!r}") from None
            if not (math.isfinite(seconds) and seconds > 0):
                raise ValueError(f"Trial.seconds must be finite and > 0, got {self.seconds!r}")
            object.__setattr__(self, "seconds", seconds)
        items = self.overrides.items() if isinstance(self.overrides, Mapping) else self.overrides
        pairs = []
        for item in items:
            if not (isinstance(item, (tuple, list)) and len(item) == 2):
                raise ValueError(f"Trial.overrides: expected (path, value) pairs, got {item!r}")
            path, value = item
            if not isinstance(path, str) or not path:
                raise ValueError(f"Trial.overrides: path must be a non-empty string, got {path!r}")
            pairs.append((path, _canonical_value(path, value)))
        pairs.sort(key=lambda pv: pv[0])
        paths = [p for p, _ in pairs]
        if len(set(paths)) != len(paths):
            raise ValueError(f"Trial.overrides: duplicate path in {paths}")
        object.__setattr__(self, "overrides", tuple(pairs))

    def fields(self) -> dict[str, Any]:
        """The trial as plain JSON data (overrides as ``[[path, value], ...]``)."""
        return {
            "scenario": self.scenario,
            "variant": self.variant,
            "seed": self.seed,
            "seconds": self.seconds,
            "overrides": _jsonable(self.overrides),
        }

    @classmethod
    def from_fields(cls, fields: Mapping[str, Any]) -> Trial:
        """Inverse of :meth:`fields`."""
        return cls(
            scenario=fields["scenario"],
            variant=fields["variant"],
            seed=fields["seed"],
            seconds=fields["seconds"],
            overrides=tuple((p, v) for p, v in fields["overrides"]),
        )

    @property
    def overrides_json(self) -> str:
        """Canonical compact JSON of the overrides (``"{}"`` when none), sorted by path."""
        return json.dumps(dict(_jsonable(self.overrides)), separators=(",", ":"))

    @property
    def trial_id(self) -> str:
        """``<scenario>_<variant>_s<seed>_<hash>``: readable, file-name safe and stable.

        The hash is the first 12 hex digits of the SHA-256 of the canonical JSON of all fields,
        so it is the same in every process and Python version and differs whenever any field
        (including an override) differs.
        """
        canon = json.dumps(self.fields(), sort_keys=True, separators=(",", ":"))
        digest = hashlib.sha256(canon.encode()).hexdigest()[:12]
        scen = _ID_UNSAFE.sub("-", Path(self.scenario).stem or self.scenario)[:32]
        var = _ID_UNSAFE.sub("-", self.variant)[:32]
        return f"{scen}_{var}_s{self.seed}_{digest}"


def make_trials(
    seeds: Iterable[int],
    variants: Sequence[str],
    scenario: str = "paper",
    overrides_grid: Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Any]] | None = None,
    seconds: float | None = None,
) -> list[Trial]:
    """All trials of a sweep, in a fixed order (override set, then variant, then seed).

    ``overrides_grid`` is either a mapping ``{path: [values...]}`` (its Cartesian product) or a
    sequence of override mappings (one configuration each); None means no overrides.
    Duplicates (e.g. a repeated seed) raise ValueError.
    """
    seeds = list(seeds)
    variants = [variants] if isinstance(variants, str) else list(variants)
    if not seeds:
        raise ValueError("run_sweep: seeds is empty")
    if not variants:
        raise ValueError("run_sweep: variants is empty")
    if overrides_grid is None:
        configs: list[Mapping[str, Any]] = [{}]
    elif isinstance(overrides_grid, Mapping):
        paths = sorted(overrides_grid)
        for p in paths:
            vals = overrides_grid[p]
            if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or not vals:
                raise ValueError(
                    f"run_sweep: overrides_grid[{p!r}] must be a non-empty list of values"
                )
        configs = [
            dict(zip(paths, combo))
            for combo in itertools.product(*(overrides_grid[p] for p in paths))
        ]
    else:
        configs = list(overrides_grid)
        if not configs or not all(isinstance(c, Mapping) for c in configs):
            raise ValueError("run_sweep: overrides_grid must be a mapping or a list of mappings")
    trials = [
        Trial(scenario=scenario, variant=v, seed=s, seconds=seconds, overrides=tuple(c.items()))
        for c in configs
        for v in variants
        for s in seeds
    ]
    ids = [t.trial_id for t in trials]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(
            f"run_sweep: duplicate trials {dup[:5]} (repeated seed, variant or config)"
        )
    return trials


# ---------------------------------------------------------------------------- trial execution
def episode_trial(trial: Trial) -> list[dict]:
    """The default trial function: one episode of :func:`dkcf_env.harness.rollout.run_episode`.

    Returns its metric rows (one per (robot, view)). Imports the simulator lazily so that the
    sweep machinery itself stays light.
    """
    from dkcf_env.harness.rollout import run_episode

    result = run_episode(
        scenario=trial.scenario,
        variant=trial.variant,
        seed=trial.seed,
        seconds=trial.seconds,
        record=False,
        overrides=dict(trial.overrides) or None,
    )
    return list(result.metrics)


def simulation_key(trial: Trial) -> tuple:
    """Trials with equal keys see bit-identical episodes up to their trackers.

    The episode (scans, poses, network realisation) depends on the scenario, seed, length and
    overrides only (the explorer never sees tracks), and the recorded detections also on the
    variant's detector configuration; so one simulation serves every trial of a key, the
    others being exact :func:`dkcf_env.harness.rollout.replay` s of its recording. An unknown variant
    gets a key of its own (its trial then fails on its own, with the usual error).
    """
    from dkcf_env.harness.rollout import detection_key

    try:
        detector = detection_key(trial.variant)
    except ValueError:
        detector = f"unknown variant {trial.variant!r}"
    # overrides as canonical JSON: 1, 1.0 and True are different trials, and here too
    return (trial.scenario, trial.seconds, trial.overrides_json, trial.seed, detector)


def group_by_simulation(trials: Sequence[Trial]) -> list[tuple[Trial, ...]]:
    """``trials`` grouped by :func:`simulation_key`, groups and members in first-seen order."""
    groups: dict[tuple, list[Trial]] = {}
    for t in trials:
        groups.setdefault(simulation_key(t), []).append(t)
    return [tuple(g) for g in groups.values()]


def execute_shared_episodes(trials: Sequence[Trial]) -> list[dict]:
    """Records of trials sharing one :func:`simulation_key`: the world is simulated once
    (:func:`dkcf_env.harness.rollout.simulate`) and each trial's variant tracks it, the first trial on
    the simulation's scans (:func:`dkcf_env.harness.rollout.track`) and the others replayed on that
    trial's recorded detections (:func:`dkcf_env.harness.rollout.replay`). Each gets the rows of its
    own :func:`dkcf_env.harness.rollout.run_episode`, bit for bit, at the cost of its tracker only.

    Never raises for an error of a trial, and a trial fails only for its own reasons: a failed
    track or replay fails that trial alone (the next trial then tracks the scans itself); a
    failed simulation, which no tracker can cause, fails every trial with its error.
    """
    from dkcf_env.harness.rollout import detection_key, replay, simulate, track

    trials = list(trials)
    if not trials:
        return []
    if len({simulation_key(t) for t in trials}) != 1:
        raise ValueError("execute_shared_episodes: the trials do not share one simulation key")
    first = trials[0]
    state: dict[str, Any] = {}

    def simulation() -> Any:
        if "error" in state:  # the first failure's traceback, not one grown by every trial
            exc, tb = state["error"]
            raise exc.with_traceback(tb)
        if "simulation" not in state:
            try:
                state["simulation"] = simulate(first.scenario, first.seed, first.seconds,
                                               dict(first.overrides) or None)
            except Exception as exc:  # every trial of the group fails with it
                state["error"] = (exc, exc.__traceback__)
                raise
        return state["simulation"]

    def tracked(trial: Trial) -> list[dict]:
        base = state.get("recording")
        if base is not None:
            return list(replay(base, trial.variant).metrics)
        detection_key(trial.variant)  # an unknown variant fails before anything is simulated
        result = track(simulation(), trial.variant)
        state["recording"] = result.recording
        return list(result.metrics)

    return [execute_trial(tracked, t) for t in trials]


def _check_rows(rows: Any, trial: Trial) -> list[dict]:
    """Validate a trial function's result; ValueError names what is wrong.

    Rows may repeat trial columns (``run_episode`` labels its rows with variant and seed);
    those must agree with the trial and are dropped, since every CSV row leads with them.
    """
    expected = {**trial.fields(), "trial_id": trial.trial_id}
    if not isinstance(rows, (list, tuple)):
        raise ValueError(  # noqa: TRY004 (team rule: bad input raises ValueError)
            f"trial_fn must return a list of row dicts, got {type(rows).__name__}"
        )
    out = []
    seen = set()
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(  # noqa: TRY004 (team rule: bad input raises ValueError)
                f"trial_fn row {i} is a {type(row).__name__}, not a dict"
            )
        for key in ("robot", "view"):
            if key not in row:
                raise ValueError(f"trial_fn row {i} has no {key!r} key")
        for col in sorted(set(row) & set(TRIAL_COLUMNS)):
            if _jsonable(row[col]) != expected[col]:
                raise ValueError(
                    f"trial_fn row {i}: {col}={row[col]!r} disagrees with the trial's "
                    f"{expected[col]!r}"
                )
        row = {k: v for k, v in row.items() if k not in TRIAL_COLUMNS}
        key = (row["robot"], row["view"])
        if key in seen:
            raise ValueError(f"trial_fn returned two rows for robot {key[0]!r} view {key[1]!r}")
        seen.add(key)
        out.append(_jsonable(row))
    return out


def execute_trial(trial_fn: Callable[[Trial], list[dict]], trial: Trial) -> dict:
    """Run one trial and return its record; never raises for an error of the trial itself.

    The record is plain JSON data: ``trial_id``, ``trial`` (fields), ``status`` ("ok" |
    "failed"), ``rows``, ``error`` and ``traceback`` (None when ok) and ``wall_s`` (wall-clock
    seconds, informational only; it is not part of ``trials.csv``).
    """
    start = time.perf_counter()
    try:
        rows = _check_rows(trial_fn(trial), trial)
        status, error, tb = "ok", None, None
    except Exception as exc:  # noqa: BLE001 (a failing trial is data, not a reason to stop)
        rows, status = [], "failed"
        error = f"{type(exc).__name__}: {exc}"
        tb = traceback.format_exc()
    return {
        "trial_id": trial.trial_id,
        "trial": trial.fields(),
        "status": status,
        "rows": rows,
        "error": error,
        "traceback": tb,
        "wall_s": time.perf_counter() - start,
    }


def _failure_record(trial: Trial, exc: BaseException) -> dict:
    """Record for a trial whose worker died (the trial function never returned)."""
    return {
        "trial_id": trial.trial_id,
        "trial": trial.fields(),
        "status": "failed",
        "rows": [],
        "error": f"{type(exc).__name__}: {exc}",
        "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
        "wall_s": None,
    }


# ---------------------------------------------------------------------------- files
def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON to exactly ``path``: a temporary sibling, fsync, then ``os.replace``.

    Readers see either the old file or the complete new one, never a partial file; if
    serialisation fails nothing is written and ``path`` is untouched.
    """
    return _write_text_atomic(Path(path), json.dumps(obj, indent=1, sort_keys=True))


def _write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to exactly ``path`` through a fsynced temporary sibling and os.replace."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_TMP_PREFIX, suffix=".part")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def trial_path(out_dir: str | os.PathLike, trial: Trial | str) -> Path:
    """``out_dir/trials/<trial_id>.json``."""
    tid = trial.trial_id if isinstance(trial, Trial) else trial
    return Path(out_dir) / TRIALS_DIR / f"{tid}.json"


def load_records(
    out_dir: str | os.PathLike, trials: Sequence[Trial] | None = None
) -> dict[str, dict]:
    """Trial records on disk, by trial id: those of ``trials`` (missing ones left out), or all.

    A file that cannot be parsed (which atomic writes never produce, but a hand edit might)
    is treated as missing, so the trial runs again.
    """
    tdir = Path(out_dir) / TRIALS_DIR
    if trials is None:
        paths = sorted(p for p in tdir.glob("*.json") if not p.name.startswith(_TMP_PREFIX))
    else:
        paths = [trial_path(out_dir, t) for t in trials]
    records = {}
    for p in paths:
        try:
            with open(p, encoding="utf-8") as fh:
                rec = json.load(fh)
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(rec, dict) and rec.get("trial_id") == p.stem:
            records[p.stem] = rec
    return records


# ---------------------------------------------------------------------------- tables
def _natural_key(text: str) -> tuple:
    """Sort key in which ``robot_2`` comes before ``robot_10``."""
    return tuple(int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(text)))


def _view_key(view: str) -> tuple:
    return (VIEW_ORDER.index(view), "") if view in VIEW_ORDER else (len(VIEW_ORDER), view)


def records_to_rows(records: Iterable[dict]) -> list[dict]:
    """Flatten "ok" records to ``trials.csv`` rows in the canonical sorted order.

    Order: scenario, overrides, variant, seed, robot (natural order), view (local, global, ...).
    """
    rows = []
    for rec in records:
        if rec.get("status") != "ok":
            continue
        trial = Trial.from_fields(rec["trial"])
        lead = {
            "trial_id": rec["trial_id"],
            "scenario": trial.scenario,
            "variant": trial.variant,
            "seed": trial.seed,
            "seconds": trial.seconds,
            "overrides": trial.overrides_json,
        }
        for r in rec["rows"]:
            rows.append({**lead, **r})
    rows.sort(
        key=lambda r: (
            r["scenario"], r["overrides"], r["variant"], r["seed"],
            _natural_key(r["robot"]), _view_key(r["view"]), r["trial_id"],
        )
    )  # fmt: skip
    return rows


def _columns(rows: Sequence[dict]) -> list[str]:
    keys = set().union(*(r.keys() for r in rows)) if rows else set()
    lead = list(TRIAL_COLUMNS) + ["robot", "view"]
    known = [k for k in METRIC_ORDER if k in keys]
    rest = sorted(keys - set(lead) - set(known))
    return lead + known + rest


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form: same float, same text
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def rows_to_csv(rows: Sequence[dict]) -> str:
    """``trials.csv`` text: header from :func:`_columns`, missing cells empty, ``\\n`` endings."""
    cols = _columns(rows)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for r in rows:
        writer.writerow([_csv_cell(r.get(c)) for c in cols])
    return buf.getvalue()


@dataclass(frozen=True)
class Stats:
    """Summary of one group of values (finite values only; ``n_nonfinite`` counts the rest).

    ``std`` is the sample standard deviation (ddof = 1; 0 for a single value), as reported in
    the paper's Table I; ``lo``/``hi`` the range.
    """

    n: int
    mean: float
    median: float
    std: float
    lo: float
    hi: float
    n_nonfinite: int = 0

    @classmethod
    def of(cls, values: Sequence[float]) -> Stats:
        v = np.asarray([np.nan if x is None else x for x in values], dtype=np.float64)
        finite = v[np.isfinite(v)]
        bad = len(v) - len(finite)
        if len(finite) == 0:
            nan = float("nan")
            return cls(0, nan, nan, nan, nan, nan, bad)
        std = float(np.std(finite, ddof=1)) if len(finite) > 1 else 0.0
        return cls(
            len(finite), float(np.mean(finite)), float(np.median(finite)), std,
            float(np.min(finite)), float(np.max(finite)), bad,
        )  # fmt: skip


def _groups(rows: Sequence[dict]) -> list[tuple[tuple[str, str], list[dict]]]:
    """Rows grouped by (scenario, overrides), in sorted order."""
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        out.setdefault((r["scenario"], r["overrides"]), []).append(r)
    return sorted(out.items())


def summary_stats(
    rows: Sequence[dict], metric: str = "mota", variants: Sequence[str] | None = None
) -> dict[tuple[str, str, str], Stats]:
    """``{(robot, view, variant): Stats}`` of ``metric`` over seeds (rows of one configuration)."""
    values: dict[tuple[str, str, str], list] = {}
    for r in rows:
        if variants is not None and r["variant"] not in variants:
            continue
        values.setdefault((r["robot"], r["view"], r["variant"]), []).append(r.get(metric))
    return {k: Stats.of(v) for k, v in values.items()}


def _fmt(x: float, digits: int = 3, sign: bool = False) -> str:
    if not math.isfinite(x):
        return "n/a"
    text = f"{x:+.{digits}f}" if sign else f"{x:.{digits}f}"
    return text.replace("-", "+" if sign else "", 1) if float(text) == 0 else text  # no "-0.000"


def summary_markdown(
    rows: Sequence[dict],
    metrics: Sequence[str] = ("mota",),
    variants: Sequence[str] | None = None,
    failed: Sequence[dict] = (),
) -> str:
    """The paper's Table I as Markdown, one table per (configuration, metric).

    Per robot: for each view, one line per variant (mean, median, sample std, range, n) and,
    for every variant after the first, a "Delta mean" line (that variant minus the first; the
    first variant is the baseline, as "Standard" is in the paper). ``variants`` fixes the order
    (default: order of first appearance in sorted rows). Failed trials are listed at the end.
    """
    lines = ["# Sweep summary", ""]
    present = list(dict.fromkeys(r["variant"] for r in rows))
    order = [v for v in (variants or sorted(present)) if v in present]
    n_trials = len({r["trial_id"] for r in rows})
    lines.append(f"{n_trials} finished trials, {len(failed)} failed; variants: {', '.join(order)}.")
    lines.append("Std Dev is the sample standard deviation; n counts finite values.")
    lines.append("")
    for (scenario, overrides), grows in _groups(rows):
        seeds = sorted({r["seed"] for r in grows})
        lines.append(f"## Scenario `{scenario}`, overrides `{overrides}`, {len(seeds)} seeds")
        lines.append("")
        robots = sorted({r["robot"] for r in grows}, key=_natural_key)
        views = sorted({r["view"] for r in grows}, key=_view_key)
        for metric in metrics:
            stats = summary_stats(grows, metric, order)
            lines.append(f"### {metric.upper()}")
            lines.append("")
            lines.append("| Configuration | Mean | Median | Std Dev | Range | n |")
            lines.append("|---|---:|---:|---:|---|---:|")
            for robot in robots:
                lines.append(f"| ***{robot}*** | | | | | |")
                for view in views:
                    base = None
                    for i, var in enumerate(order):
                        s = stats.get((robot, view, var))
                        if s is None:
                            continue
                        rng = f"[{_fmt(s.lo, 2)}, {_fmt(s.hi, 2)}]" if s.n else "n/a"
                        lines.append(
                            f"| {var} ({view.capitalize()}) | {_fmt(s.mean)} | {_fmt(s.median)} "
                            f"| {_fmt(s.std)} | {rng} | {s.n} |"
                        )
                        if i == 0:
                            base = s
                        elif base is not None:
                            lines.append(
                                f"| &Delta; Mean ({var} &minus; {order[0]}) "
                                f"| *{_fmt(s.mean - base.mean, sign=True)}* | --- | --- | --- | |"
                            )
            lines.append("")
    if failed:
        lines.append("## Failed trials")
        lines.append("")
        for rec in sorted(failed, key=lambda r: r["trial_id"]):
            err = (rec.get("error") or "").splitlines()[:1]
            lines.append(f"- `{rec['trial_id']}`: {err[0] if err else 'unknown error'}")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- assembly
@dataclass(frozen=True)
class SweepResult:
    """What a sweep left in ``out_dir``.

    Attributes:
        out_dir: the output folder.
        trials: every trial of the sweep, in :func:`make_trials` order.
        records: ``{trial_id: record}`` for the trials that have a file (see
            :func:`execute_trial` for the record layout).
        rows: ``trials.csv`` rows (dicts) of the finished trials, canonical order.
        n_run: trials executed by this call; n_skipped: trials found finished on disk.
        csv_path, summary_path: the written ``trials.csv`` and ``summary.md``.
        plot_paths: the box-plot PNGs written.
    """

    out_dir: Path
    trials: tuple[Trial, ...] = field(repr=False)
    records: dict = field(repr=False)
    rows: list = field(repr=False)
    n_run: int
    n_skipped: int
    csv_path: Path
    summary_path: Path
    plot_paths: tuple[Path, ...]

    @property
    def failed(self) -> list[dict]:
        """Records of the trials whose last run failed."""
        return [r for r in self.records.values() if r["status"] != "ok"]

    @property
    def n_ok(self) -> int:
        return sum(r["status"] == "ok" for r in self.records.values())

    def describe(self) -> str:
        """One paragraph: counts, and where the outputs are."""
        lines = [
            (
                f"{len(self.trials)} trials: {self.n_ok} ok, {len(self.failed)} failed "
                f"({self.n_run} run now, {self.n_skipped} already finished)"
            ),
            f"trial files: {self.out_dir / TRIALS_DIR}/",
            f"table: {self.csv_path}   summary: {self.summary_path}",
        ]
        lines += [f"figure: {p}" for p in self.plot_paths]
        lines += [f"FAILED {r['trial_id']}: {r['error']}" for r in self.failed]
        return "\n".join(lines)


def assemble(
    out_dir: str | os.PathLike,
    trials: Sequence[Trial] | None = None,
    variants: Sequence[str] | None = None,
    summary_metrics: Sequence[str] = ("mota",),
    plots: bool = True,
) -> tuple[dict, list, Path, Path, tuple[Path, ...]]:
    """(Re)build ``trials.csv``, ``summary.md`` and the box plots from the trial files.

    ``trials`` restricts the outputs to those trials (default: every file in ``out_dir``).
    Returns ``(records, rows, csv_path, summary_path, plot_paths)``.
    """
    out_dir = Path(out_dir)
    records = load_records(out_dir, trials)
    ordered = [records[k] for k in sorted(records)]
    rows = records_to_rows(ordered)
    failed = [r for r in ordered if r["status"] != "ok"]
    csv_path = _write_text_atomic(out_dir / "trials.csv", rows_to_csv(rows))
    summary_path = _write_text_atomic(
        out_dir / "summary.md", summary_markdown(rows, summary_metrics, variants, failed)
    )
    plot_paths: list[Path] = []
    if plots and rows:
        from dkcf_env.harness import plots as _plots

        groups = _groups(rows)
        for metric in summary_metrics:
            for key, grows in groups:
                suffix = ""
                if len(groups) > 1:
                    suffix = "_" + hashlib.sha256("|".join(key).encode()).hexdigest()[:8]
                path = out_dir / f"{metric}_boxplot{suffix}.png"
                title = f"{metric.upper()} over {len({r['seed'] for r in grows})} seeds, "
                title += f"scenario {key[0]}" + (f", overrides {key[1]}" if key[1] != "{}" else "")
                plot_paths.append(
                    _plots.metric_boxplot(
                        grows, path, metric=metric, variants=variants, title=title
                    )
                )
    return records, rows, csv_path, summary_path, tuple(plot_paths)


# ---------------------------------------------------------------------------- backends
def available_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _check_picklable(trial_fn: Callable) -> None:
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
                recs = [_failure_record(t, exc) for t in futures[fut]]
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
                on_record(_failure_record(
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
                recs = [_failure_record(job[0], exc)]
            for rec in recs:
                on_record(rec)
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------- entry point
def run_sweep(
    seeds: Iterable[int],
    variants: Sequence[str],
    out_dir: str | os.PathLike,
    scenario: str = "paper",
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
) -> SweepResult:
    """Run every trial of seeds x variants (x overrides) not yet finished in ``out_dir``.

    Args:
        seeds, variants, scenario, overrides_grid, seconds: the trials, see :func:`make_trials`.
            The first variant is the baseline of the summary's "Delta mean" lines.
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
            :func:`episode_trial` (see ``share_simulation``).
        progress: show a tqdm progress bar (on stderr).
        retry_failed: rerun trials whose file records a failure (default True).
        summary_metrics: metrics tabulated in ``summary.md`` and box-plotted.
        plots: write the box-plot PNGs.
        start_method: multiprocessing start method of the local pool ("spawn" by default: no
            state inherited from the parent, same behaviour on every OS).
        share_simulation: with the default trial function, simulate each (scenario, seed,
            seconds, overrides, detector) once and replay the other variants on its recording
            (:func:`execute_shared_episodes`): the same rows as one episode per trial, bit for
            bit, for the cost of the extra variants' trackers only. Ignored with a custom
            ``trial_fn``. A shared group is one unit of work (its trials finish together).

    Returns:
        :class:`SweepResult`. Raises ValueError for an invalid sweep definition; errors inside
        trials never propagate (see the module docstring).
    """
    if backend not in ("local", "ray", "serial"):
        raise ValueError(f"run_sweep: backend must be 'local', 'ray' or 'serial', got {backend!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):  # fmt: skip
        raise ValueError(f"run_sweep: workers must be a positive int, got {workers!r}")
    if start_method not in multiprocessing.get_all_start_methods():
        raise ValueError(f"run_sweep: start_method {start_method!r} is not available here")
    shared = trial_fn is None and share_simulation
    trial_fn = episode_trial if trial_fn is None else trial_fn
    if not callable(trial_fn):
        raise ValueError(f"run_sweep: trial_fn must be callable, got {trial_fn!r}")  # noqa: TRY004
    variants = [variants] if isinstance(variants, str) else list(variants)
    trials = make_trials(seeds, variants, scenario, overrides_grid, seconds)
    if backend != "serial":
        _check_picklable(trial_fn)

    out_dir = Path(out_dir)
    tdir = out_dir / TRIALS_DIR
    tdir.mkdir(parents=True, exist_ok=True)
    for folder in (out_dir, tdir):  # temporary files left by a sweep killed mid-write
        for stale in folder.glob(_TMP_PREFIX + "*"):
            stale.unlink(missing_ok=True)

    existing = load_records(out_dir, trials)
    done_ids = {tid for tid, rec in existing.items() if rec["status"] == "ok" or not retry_failed}
    pending = [t for t in trials if t.trial_id not in done_ids]

    from tqdm.auto import tqdm

    bar = tqdm(
        total=len(trials), initial=len(trials) - len(pending), disable=not progress,
        desc=f"sweep {out_dir.name}", unit="trial", dynamic_ncols=True,
    )  # fmt: skip
    n_failed = 0

    def on_record(rec: dict) -> None:
        nonlocal n_failed
        write_json_atomic(trial_path(out_dir, rec["trial_id"]), rec)
        n_failed += rec["status"] != "ok"
        bar.update(1)
        if n_failed:
            bar.set_postfix(failed=n_failed)

    # units of work: one shared simulation per group, or one trial each
    jobs = group_by_simulation(pending) if shared else [(t,) for t in pending]
    job_fn = None if shared else trial_fn
    try:
        if jobs:
            if backend == "serial":
                _run_serial(job_fn, jobs, on_record)
            elif backend == "local":
                _run_local(job_fn, jobs, on_record, workers or available_cpus(), start_method)
            else:
                _run_ray(job_fn, jobs, on_record, workers, address)
    finally:
        bar.close()

    records, rows, csv_path, summary_path, plot_paths = assemble(
        out_dir, trials, variants, summary_metrics, plots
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
