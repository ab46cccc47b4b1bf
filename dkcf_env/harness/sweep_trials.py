"""Sweep trials: what one trial is, the trials of a sweep, and running them.

A :class:`Trial` is one episode of a sweep (scenario, variant, seed, length, scenario and agent
overrides), named by a stable :attr:`Trial.trial_id`. A *trial function*
``trial_fn(trial) -> list[dict]`` runs it (one row per (robot, view)); :func:`execute_trial`
turns its result or its error into the trial's record. With the default trial function,
trials that share a :func:`simulation_key` are run together by :func:`execute_shared_episodes`:
the world is simulated once and every trial's variant tracks it
(:func:`dkcf_env.harness.rollout.track_variants`).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import hashlib
import itertools
import json
import math
import os
import re
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence, Sized
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

from dkcf_env.harness.jsonable import jsonable

#: Row columns that identify a trial; they lead every ``trials.csv`` row.
TRIAL_COLUMNS = ("trial_id", "scenario", "variant", "seed", "seconds", "overrides")
#: The column of a trial's agent overrides: in ``trials.csv`` (after ``overrides``) only when
#: some trial of the sweep has agent overrides, so sweeps without any keep their layout.
AGENT_OVERRIDES_COLUMN = "agent_overrides"
_ID_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
#: The most trials one sweep may have: :func:`make_trials` refuses a larger grid (naming its
#: size) before building any trial, so no ``seeds`` value can exhaust the memory.
MAX_TRIALS = 1_000_000


class TrialTimeout(Exception):  # noqa: N818 (reads as the reason in a trial record)
    """A trial ran past the sweep's ``trial_timeout``."""


def _canonical_value(path: str, value: Any, name: str = "overrides") -> Any:
    """A hashable, JSON-representable copy of an override value (lists become tuples)."""
    if isinstance(value, (np.generic,)):
        value = value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_canonical_value(path, v, name) for v in list(value))
    raise ValueError(
        f"Trial.{name}: value of {path!r} must be a number, string, bool, None or a sequence "
        f"of those, got {type(value).__name__}"
    )


def _canonical_pairs(name: str, items: Any) -> tuple[tuple[str, Any], ...]:
    """``((path, value), ...)`` sorted by path from a mapping or pairs; ValueError naming
    ``Trial.<name>`` for a bad pair, path or value, or a repeated path."""
    items = items.items() if isinstance(items, Mapping) else items
    pairs = []
    for item in items:
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise ValueError(f"Trial.{name}: expected (path, value) pairs, got {item!r}")
        path, value = item
        if not isinstance(path, str) or not path:
            raise ValueError(f"Trial.{name}: path must be a non-empty string, got {path!r}")
        pairs.append((path, _canonical_value(path, value, name)))
    pairs.sort(key=lambda pv: pv[0])
    paths = [p for p, _ in pairs]
    if len(set(paths)) != len(paths):
        raise ValueError(f"Trial.{name}: duplicate path in {paths}")
    return tuple(pairs)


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
        agent_overrides: the agents' overrides in the same form, dotted paths whose first
            segment is a variant part (``(("detector.eps", 0.3),)``, see
            :func:`trackers.variants.configure`). A trial without any has the fields, id and
            ``trials.csv`` rows of the trials of earlier versions, which had no such field.
        scenario_toml: the whole scenario as TOML text (:meth:`Scenario.to_toml`) for a
            scenario that is not a preset (a TOML file, a :class:`Scenario`); ``scenario`` is
            then its label (the file's stem or the scenario's name). Plain data, so a worker
            process or machine rebuilds the scenario from the trial alone
            (:meth:`world`). None for a preset: such trials keep the fields and ids of
            earlier versions.
    """

    scenario: str = "paper"
    variant: str = "dkcf-adaptive"
    seed: int = 0
    seconds: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    agent_overrides: tuple[tuple[str, Any], ...] = ()
    scenario_toml: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(f"Trial.scenario must be a non-empty string, got {self.scenario!r}")
        if self.scenario_toml is not None and not isinstance(self.scenario_toml, str):
            raise ValueError(f"Trial.scenario_toml must be TOML text or None, got "
                             f"{type(self.scenario_toml).__name__}")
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
        object.__setattr__(self, "overrides", _canonical_pairs("overrides", self.overrides))
        object.__setattr__(self, "agent_overrides",
                           _canonical_pairs("agent_overrides", self.agent_overrides))

    def fields(self) -> dict[str, Any]:
        """The trial as plain JSON data (overrides as ``[[path, value], ...]``; the key
        ``agent_overrides`` only when there are some, which keeps the ids of other trials)."""
        out = {
            "scenario": self.scenario,
            "variant": self.variant,
            "seed": self.seed,
            "seconds": self.seconds,
            "overrides": jsonable(self.overrides),
        }
        if self.agent_overrides:
            out[AGENT_OVERRIDES_COLUMN] = jsonable(self.agent_overrides)
        if self.scenario_toml is not None:
            out["scenario_toml"] = self.scenario_toml
        return out

    @classmethod
    def from_fields(cls, fields: Mapping[str, Any]) -> Trial:
        """Inverse of :meth:`fields`."""
        return cls(
            scenario=fields["scenario"],
            variant=fields["variant"],
            seed=fields["seed"],
            seconds=fields["seconds"],
            overrides=tuple((p, v) for p, v in fields["overrides"]),
            agent_overrides=tuple((p, v) for p, v in fields.get(AGENT_OVERRIDES_COLUMN, ())),
            scenario_toml=fields.get("scenario_toml"),
        )

    def world(self) -> Any:
        """What the rollout takes as its scenario: the preset name, or the
        :class:`~dkcf_env.world.scenario.Scenario` of :attr:`scenario_toml`."""
        return self.scenario if self.scenario_toml is None else _scenario_of(self.scenario_toml)

    @property
    def overrides_json(self) -> str:
        """Canonical compact JSON of the overrides (``"{}"`` when none), sorted by path."""
        return json.dumps(dict(jsonable(self.overrides)), separators=(",", ":"))

    @property
    def agent_overrides_json(self) -> str:
        """Canonical compact JSON of the agent overrides (``"{}"`` when none), sorted by path."""
        return json.dumps(dict(jsonable(self.agent_overrides)), separators=(",", ":"))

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


@functools.lru_cache(maxsize=8)
def _scenario_of(text: str) -> Any:
    """The Scenario of a complete TOML document (:meth:`Scenario.to_toml`); ValueError when
    it is not one."""
    from dkcf_env.world.scenario import Scenario

    try:
        return Scenario.from_dict(tomllib.loads(text))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"Trial.scenario_toml: invalid TOML: {exc}") from None


def resolve_sweep_scenario(scenario: Any) -> tuple[str, str | None]:
    """``(label, scenario_toml)`` of a sweep's ``scenario``: a preset name (or any other name
    a custom trial function takes) as is, with no TOML; a ``.toml`` path is read
    (:meth:`Scenario.from_toml`) and labelled by its stem; a :class:`Scenario` by its name.
    ValueError for a file that does not read as a scenario."""
    from dkcf_env.world.scenario import PRESETS, Scenario

    if isinstance(scenario, Scenario):
        return scenario.name or "scenario", scenario.to_toml()
    if isinstance(scenario, os.PathLike) or (isinstance(scenario, str) and scenario not in PRESETS
                                            and scenario.lower().endswith(".toml")):  # fmt: skip
        path = Path(scenario)
        try:
            sc = Scenario.from_toml(path)
        except OSError as exc:
            raise ValueError(f"run_sweep: cannot read the scenario file {str(path)!r}: "
                             f"{exc.strerror or exc}") from None
        return path.stem or "scenario", sc.to_toml()
    return scenario, None


def _override_sets(name: str, given: Any, grid: bool) -> list[Mapping[str, Any]]:
    """The override mappings of ``make_trials``'s ``name``: None -> one empty set; a sequence
    of mappings -> those; a mapping -> its Cartesian product when ``grid`` (``{path:
    [values...]}``), else that one set."""
    if given is None:
        return [{}]
    if isinstance(given, Mapping):
        if not grid:
            return [given]
        paths = sorted(given)
        for p in paths:
            vals = given[p]
            if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or not vals:
                raise ValueError(f"run_sweep: {name}[{p!r}] must be a non-empty list of values")
        _check_count(math.prod(len(given[p]) for p in paths), f"{name} combinations")
        return [dict(zip(paths, combo)) for combo in itertools.product(*(given[p] for p in paths))]
    configs = _bounded_list(name, given)
    if not configs or not all(isinstance(c, Mapping) for c in configs):
        raise ValueError(f"run_sweep: {name} must be a mapping or a list of mappings")
    return configs


def _check_count(n: int, what: str) -> None:
    if n > MAX_TRIALS:
        raise ValueError(f"run_sweep: {n} {what} exceed the limit of MAX_TRIALS = {MAX_TRIALS} "
                         f"trials per sweep; split the sweep")


def _bounded_list(name: str, values: Iterable) -> list:
    """``list(values)``, refused (ValueError naming the count) when longer than MAX_TRIALS; an
    unsized iterable is read no further than that."""
    if isinstance(values, Sized):
        _check_count(len(values), name)
        return list(values)
    out = list(itertools.islice(values, MAX_TRIALS + 1))
    _check_count(len(out), f"or more {name}")
    return out


def make_trials(
    seeds: Iterable[int],
    variants: Sequence[str],
    scenario: Any = "paper",
    overrides_grid: Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Any]] | None = None,
    seconds: float | None = None,
    agent_overrides: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
) -> list[Trial]:
    """All trials of a sweep, in a fixed order (override set, then agent override set, then
    variant, then seed).

    ``overrides_grid`` (scenario overrides) is either a mapping ``{path: [values...]}`` (its
    Cartesian product) or a sequence of override mappings (one configuration each); None means
    no overrides. ``agent_overrides`` (dotted paths of variant parts, e.g.
    ``{"detector.eps": 0.3}``) is one mapping given to every trial, or a sequence of them (one
    configuration each); None means none. ``scenario``: a preset name, a TOML file's path
    or a :class:`~dkcf_env.world.scenario.Scenario` (see :func:`resolve_sweep_scenario`: the
    trials then carry it as :attr:`Trial.scenario_toml`). Duplicates (e.g. a repeated seed) raise ValueError, and
    so does a sweep of more than :data:`MAX_TRIALS` trials (before any trial is built).
    """
    seeds = _bounded_list("seeds", seeds)
    variants = [variants] if isinstance(variants, str) else list(variants)
    if not seeds:
        raise ValueError("run_sweep: seeds is empty")
    if not variants:
        raise ValueError("run_sweep: variants is empty")
    label, toml = resolve_sweep_scenario(scenario)
    configs = _override_sets("overrides_grid", overrides_grid, grid=True)
    agent_configs = _override_sets("agent_overrides", agent_overrides, grid=False)
    n = len(configs) * len(agent_configs) * len(variants) * len(seeds)
    _check_count(n, f"trials ({len(seeds)} seeds x {len(variants)} variants x {len(configs)} "
                    f"override sets x {len(agent_configs)} agent override sets)")
    trials = [
        Trial(scenario=label, variant=v, seed=s, seconds=seconds, overrides=tuple(c.items()),
              agent_overrides=tuple(a.items()), scenario_toml=toml)
        for c in configs
        for a in agent_configs
        for v in variants
        for s in seeds
    ]
    counts = collections.Counter(t.trial_id for t in trials)
    if len(counts) != len(trials):
        dup = sorted(i for i, c in counts.items() if c > 1)
        raise ValueError(
            f"run_sweep: duplicate trials {dup[:5]} (repeated seed, variant or config)"
        )
    return trials


# ---------------------------------------------------------------------------- execution
def episode_trial(trial: Trial) -> list[dict]:
    """The default trial function: one episode of :func:`dkcf_env.harness.rollout.run_episode`.

    Returns its metric rows (one per (robot, view)). Imports the simulator lazily so that the
    sweep machinery itself stays light.
    """
    from dkcf_env.harness.rollout import run_episode

    result = run_episode(
        scenario=trial.world(),
        variant=trial.variant,
        seed=trial.seed,
        seconds=trial.seconds,
        record=False,
        overrides=dict(trial.overrides) or None,
        agent_overrides=dict(trial.agent_overrides) or None,
    )
    return list(result.metrics)


def simulation_key(trial: Trial) -> tuple:
    """Trials with equal keys see bit-identical episodes up to their trackers.

    The episode (scans, poses, network realisation) depends on the scenario, seed, length and
    scenario overrides only (the explorer never sees tracks): not on the variant nor its agent
    overrides, so one simulation serves every trial of a key
    (:func:`execute_shared_episodes`).
    """
    # overrides as canonical JSON: 1, 1.0 and True are different trials, and here too
    return (trial.scenario, trial.scenario_toml, trial.seconds, trial.overrides_json,
            trial.seed)


def group_by_simulation(trials: Sequence[Trial]) -> list[tuple[Trial, ...]]:
    """``trials`` grouped by :func:`simulation_key`, groups and members in first-seen order."""
    groups: dict[tuple, list[Trial]] = {}
    for t in trials:
        groups.setdefault(simulation_key(t), []).append(t)
    return [tuple(g) for g in groups.values()]


def execute_shared_episodes(trials: Sequence[Trial], timeout: float | None = None) -> list[dict]:
    """Records of trials sharing one :func:`simulation_key`: the world is simulated once
    (:func:`dkcf_env.harness.rollout.simulate`) and each trial's variant, with its agent
    overrides, tracks it (:func:`dkcf_env.harness.rollout.track_variants`: the first of each
    detector configuration on the scans, the others replayed on its recorded detections).
    Each gets the rows of its own :func:`dkcf_env.harness.rollout.run_episode`, bit for bit,
    at the cost of its tracker only.

    Never raises for an error of a trial, and a trial fails only for its own reasons: a bad
    variant or agent override fails that trial before anything is simulated; a failed track
    or replay fails that trial alone (the next trial then tracks the scans itself); a failed
    simulation, which no tracker can cause, fails every trial with its error. ``timeout``: see
    :func:`execute_trial` (the first trial's time includes the simulation).
    """
    from dkcf_env.harness import rollout

    trials = list(trials)
    if not trials:
        return []
    if len({simulation_key(t) for t in trials}) != 1:
        raise ValueError("execute_shared_episodes: the trials do not share one simulation key")
    first = trials[0]
    results = rollout.track_variants(
        lambda: rollout.simulate(first.world(), first.seed, first.seconds,
                                 dict(first.overrides) or None),
        [(t.variant, dict(t.agent_overrides) or None) for t in trials],
        record=False, isolate=True,
    )  # fmt: skip

    def tracked(trial: Trial) -> list[dict]:  # the trials in order, one result each
        result = next(results)
        if isinstance(result, BaseException):
            raise result
        return list(result.metrics)

    return [execute_trial(tracked, t, timeout) for t in trials]


def _check_rows(rows: Any, trial: Trial) -> list[dict]:
    """Validate a trial function's result; ValueError names what is wrong.

    Rows may repeat trial columns (``run_episode`` labels its rows with variant and seed);
    those must agree with the trial and are dropped, since every CSV row leads with them.
    """
    expected = {AGENT_OVERRIDES_COLUMN: [], **trial.fields(), "trial_id": trial.trial_id}
    columns = set(TRIAL_COLUMNS) | {AGENT_OVERRIDES_COLUMN}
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
        for col in sorted(set(row) & columns):
            if jsonable(row[col]) != expected[col]:
                raise ValueError(
                    f"trial_fn row {i}: {col}={row[col]!r} disagrees with the trial's "
                    f"{expected[col]!r}"
                )
        row = {k: v for k, v in row.items() if k not in columns}
        key = (row["robot"], row["view"])
        if key in seen:
            raise ValueError(f"trial_fn returned two rows for robot {key[0]!r} view {key[1]!r}")
        seen.add(key)
        out.append(jsonable(row))
    return out


@contextlib.contextmanager
def _alarm(timeout: float | None) -> Iterator[None]:
    """Raise :class:`TrialTimeout` in the block once it has run ``timeout`` seconds (SIGALRM:
    the main thread only; code that never returns to the interpreter is not interrupted)."""
    if timeout is None:
        yield
        return

    def on_alarm(signum: int, frame: Any) -> None:
        raise TrialTimeout(f"the trial ran past the trial timeout of {timeout:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        yield
    finally:
        try:
            signal.setitimer(signal.ITIMER_REAL, 0)
        finally:
            signal.signal(signal.SIGALRM, old)


def execute_trial(trial_fn: Callable[[Trial], list[dict]], trial: Trial,
                  timeout: float | None = None) -> dict:
    """Run one trial and return its record; never raises for an error of the trial itself.

    The record is plain JSON data: ``trial_id``, ``trial`` (fields), ``status`` ("ok" |
    "failed"), ``rows``, ``error`` and ``traceback`` (None when ok) and ``wall_s`` (wall-clock
    seconds, informational only; it is not part of ``trials.csv``). Rows that JSON cannot
    write (a set, an object) fail the trial. With ``timeout`` (seconds), a trial still running
    then is interrupted (SIGALRM, so this must run in a main thread) and fails with
    :class:`TrialTimeout`.
    """
    start = time.perf_counter()
    try:
        with _alarm(timeout):
            result = trial_fn(trial)
        rows = _check_rows(result, trial)
        json.dumps(rows, sort_keys=True)  # TypeError / ValueError here fail this trial only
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


def failure_record(trial: Trial, exc: BaseException) -> dict:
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
