"""A sweep's summary: statistics over seeds, the paper's Table I as Markdown, and the assembly
of every output (``trials.csv``, ``summary.md``, box plots) from the trial files.

A sweep of several configurations (scenario and/or agent override sets) also gets a
comparison of the configurations (means with 95% t intervals over seeds, and differences to the
first configuration paired by seed), box plots named by the swept values, and, when one path is
swept over numbers, a line plot of each summary metric against it. A sweep of one
configuration gets exactly the outputs it always had.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dkcf_env.harness.sweep_stats import CI_LEVEL, MeanCI, paired_difference, per_seed
from dkcf_env.harness.sweep_store import (
    TRIALS_DIR,
    load_records,
    natural_key,
    records_to_rows,
    rows_to_csv,
    view_key,
    write_text_atomic,
)
from dkcf_env.harness.sweep_trials import AGENT_OVERRIDES_COLUMN, Trial

#: Metrics of the comparison across configurations (those in the rows, then the summary's).
COMPARE_METRICS = ("mota", "idf1", "gospa")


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


def _groups(rows: Sequence[dict]) -> list[tuple[tuple[str, ...], list[dict]]]:
    """Rows grouped by configuration, in the order of ``trials.csv``: ``(scenario, overrides)``,
    plus the agent overrides as a third item for rows that have some."""
    out: dict[tuple[str, ...], list[dict]] = {}
    for r in rows:
        out.setdefault(_config_key(r), []).append(r)
    # the order of trials.csv: by agent overrides after the overrides ("{}" when none)
    return sorted(out.items(), key=lambda kv: (*kv[0][:2], kv[0][2] if len(kv[0]) > 2 else "{}"))


def _config_key(row: dict) -> tuple[str, ...]:
    key = (row["scenario"], row["overrides"])
    if row.get(AGENT_OVERRIDES_COLUMN, "{}") != "{}":
        key += (row[AGENT_OVERRIDES_COLUMN],)
    return key


def _config_values(key: tuple[str, ...]) -> dict:
    """``{"scenario": name, path: value, ...}`` of a configuration (scenario and agent paths)."""
    out = {"scenario": key[0], **json.loads(key[1])}
    if len(key) > 2:
        out.update(json.loads(key[2]))
    return out


def _value_text(value) -> str:
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def config_labels(keys: Sequence[tuple[str, ...]]) -> list[str]:
    """Readable names of configurations: ``path=value`` of every path whose value differs
    between them (``scenario=<name>`` first when the scenario does; ``path=default`` where a
    configuration leaves the path alone), joined by ", "."""
    vals = [_config_values(k) for k in keys]
    paths = sorted(set().union(*vals), key=lambda p: (p != "scenario", p))
    varying = [p for p in paths if len({json.dumps(v.get(p)) + str(p in v) for v in vals}) > 1]
    labels = [", ".join(f"{p}={_value_text(v[p]) if p in v else 'default'}" for p in varying)
              for v in vals]  # fmt: skip
    return [lab or f"configuration {i + 1}" for i, lab in enumerate(labels)]


def swept_number(keys: Sequence[tuple[str, ...]]) -> tuple[str, list[float]] | None:
    """``(path, value of each configuration)`` when exactly one path differs between the
    configurations and every one sets it to a number; None otherwise."""
    if len(keys) < 2:
        return None
    vals = [_config_values(k) for k in keys]
    paths = set().union(*vals)
    varying = [p for p in paths if len({json.dumps(v.get(p)) + str(p in v) for v in vals}) > 1]
    if len(varying) != 1 or varying[0] == "scenario":
        return None
    xs = [v.get(varying[0]) for v in vals]
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
               for x in xs):  # fmt: skip
        return None
    return varying[0], [float(x) for x in xs]


def file_slugs(labels: Sequence[str]) -> list[str]:
    """File-name parts of configuration labels: ``path_value`` pieces joined by ``__``, other
    characters than letters, digits and ``._+-`` as ``_``; a slug longer than 80 characters, or
    one that two labels share, gets the first 8 hex digits of its label's SHA-256."""
    slugs = [re.sub(r"[^A-Za-z0-9._+-]+", "_", lab.replace(", ", "__").replace("=", "_"))
             for lab in labels]  # fmt: skip
    out = []
    for lab, slug in zip(labels, slugs):
        if len(slug) > 80 or slugs.count(slug) > 1:
            slug = slug[:72].rstrip("_") + "_" + hashlib.sha256(lab.encode()).hexdigest()[:8]
        out.append(slug)
    return out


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
    for key, grows in _groups(rows):
        seeds = sorted({r["seed"] for r in grows})
        agents = f", agent overrides `{key[2]}`" if len(key) > 2 else ""
        lines.append(f"## Scenario `{key[0]}`, overrides `{key[1]}`{agents}, {len(seeds)} seeds")
        lines.append("")
        robots = sorted({r["robot"] for r in grows}, key=natural_key)
        views = sorted({r["view"] for r in grows}, key=view_key)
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
    groups = _groups(rows)
    if len(groups) > 1:
        present_metrics = [m for m in dict.fromkeys([*COMPARE_METRICS, *metrics])
                           if any(m in r for r in rows)]  # fmt: skip
        lines += comparison_markdown(groups, present_metrics, order)
    if failed:
        lines.append("## Failed trials")
        lines.append("")
        for rec in sorted(failed, key=lambda r: r["trial_id"]):
            err = (rec.get("error") or "").splitlines()[:1]
            lines.append(f"- `{rec['trial_id']}`: {err[0] if err else 'unknown error'}")
        lines.append("")
    return "\n".join(lines)


def _ci_text(s: MeanCI, sign: bool = False) -> str:
    if s.n < 2 or not (math.isfinite(s.lo) and math.isfinite(s.hi)):
        return "n/a"
    return f"[{_fmt(s.lo, sign=sign)}, {_fmt(s.hi, sign=sign)}]"


def comparison_markdown(
    groups: Sequence[tuple[tuple[str, ...], list[dict]]],
    metrics: Sequence[str],
    variants: Sequence[str],
) -> list[str]:
    """Lines of the "Comparison across configurations" section of ``summary.md``.

    ``groups`` are ``(configuration key, rows)`` in ``trials.csv`` order (the first is the
    baseline). Per metric, robot, view and variant: each configuration's mean with its 95% t
    interval over seeds (n - 1 degrees of freedom; n counts finite values), and for every
    configuration after the first the mean of its per-seed differences to the first one
    (paired by seed: seeds both ran with a finite value) with that mean's t interval.
    """
    keys = [k for k, _ in groups]
    labels = config_labels(keys)
    level = f"{round(100 * CI_LEVEL)}%"
    lines = ["## Comparison across configurations", ""]
    lines.append("Configurations (C1 is the baseline of the paired differences):")
    lines.append("")
    for i, (key, grows) in enumerate(groups):
        agents = f", agent overrides `{key[2]}`" if len(key) > 2 else ""
        lines.append(f"- C{i + 1}: `{labels[i]}` (scenario `{key[0]}`, overrides `{key[1]}`"
                     f"{agents}; {len({r['seed'] for r in grows})} seeds)")  # fmt: skip
    lines.append("")
    lines.append(f"{level} CI: t interval of the mean over seeds. &Delta; vs C1: mean over the "
                 "seeds both configurations ran of the per-seed difference to C1 (paired by "
                 f"seed), with its {level} t interval; pairs counts those seeds.")  # fmt: skip
    lines.append("")
    robots = sorted({r["robot"] for _, g in groups for r in g}, key=natural_key)
    views = sorted({r["view"] for _, g in groups for r in g}, key=view_key)
    for metric in metrics:
        by: dict[tuple, list[tuple[int, float]]] = {}
        for ci, (_, grows) in enumerate(groups):
            for r in grows:
                by.setdefault((ci, r["robot"], r["view"], r["variant"]), []).append(
                    (r["seed"], r.get(metric)))
        lines.append(f"### {metric.upper()} across configurations")
        lines.append("")
        lines.append(f"| Variant (View) | Configuration | Mean | {level} CI | n "
                     f"| &Delta; vs C1 | {level} CI (&Delta;) | pairs |")  # fmt: skip
        lines.append("|---|---|---:|---|---:|---:|---|---:|")
        for robot in robots:
            lines.append(f"| ***{robot}*** | | | | | | | |")
            for view in views:
                for var in variants:
                    base = by.get((0, robot, view, var))
                    for ci in range(len(groups)):
                        vals = by.get((ci, robot, view, var))
                        if vals is None:
                            continue
                        s = MeanCI.of(v for _, v in vals)
                        cells = f"| {_fmt(s.mean)} | {_ci_text(s)} | {s.n} "
                        if ci == 0:
                            cells += "| --- | --- | |"
                        elif base is None:
                            cells += "| n/a | n/a | 0 |"
                        else:
                            d = paired_difference(per_seed(vals), per_seed(base))
                            cells += (f"| *{_fmt(d.mean, sign=True)}* | {_ci_text(d, sign=True)} "
                                      f"| {d.n} |")  # fmt: skip
                        lines.append(f"| {var} ({view.capitalize()}) | C{ci + 1}: {labels[ci]} "
                                     + cells)  # fmt: skip
        lines.append("")
    return lines


# ---------------------------------------------------------------------------- assembly
@dataclass(frozen=True)
class SweepResult:
    """What a sweep left in ``out_dir``.

    Attributes:
        out_dir: the output folder.
        trials: every trial of the sweep, in :func:`make_trials` order.
        records: ``{trial_id: record}`` for the trials that have a file (see
            :func:`dkcf_env.harness.sweep_trials.execute_trial` for the record
            layout).
        rows: ``trials.csv`` rows (dicts) of the finished trials, canonical order.
        n_run: trials executed by this call; n_skipped: trials found finished on disk.
        csv_path, summary_path: the written ``trials.csv`` and ``summary.md``.
        plot_paths: the PNGs written (box plots; for a sweep of one number, line plots).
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
    """(Re)build ``trials.csv``, ``summary.md`` and the figures from the trial files.

    Figures, per summary metric: one box plot per configuration (``<metric>_boxplot.png`` for
    a sweep of one configuration, else ``<metric>_boxplot_<swept values>.png``), and, when one
    path is swept over numbers, ``<metric>_vs_<path>.png`` (the mean against the value, with
    95% bands). ``trials`` restricts the outputs to those trials (default: every file in
    ``out_dir``). Returns ``(records, rows, csv_path, summary_path, plot_paths)``.
    """
    out_dir = Path(out_dir)
    records = load_records(out_dir, trials)
    ordered = [records[k] for k in sorted(records)]
    rows = records_to_rows(ordered)
    failed = [r for r in ordered if r["status"] != "ok"]
    csv_path = write_text_atomic(out_dir / "trials.csv", rows_to_csv(rows))
    summary_path = write_text_atomic(
        out_dir / "summary.md", summary_markdown(rows, summary_metrics, variants, failed)
    )
    plot_paths: list[Path] = []
    if plots and rows:
        plot_paths = _write_plots(out_dir, rows, summary_metrics, variants)
    return records, rows, csv_path, summary_path, tuple(plot_paths)


def _write_plots(out_dir: Path, rows, metrics, variants) -> list[Path]:
    from dkcf_env.harness import plots_sweep

    groups = _groups(rows)
    keys = [k for k, _ in groups]
    labels = config_labels(keys)
    slugs = file_slugs(labels)
    swept = swept_number(keys)
    paths: list[Path] = []
    for metric in metrics:
        for i, (key, grows) in enumerate(groups):
            n_seeds = len({r["seed"] for r in grows})
            if len(groups) > 1:
                path = out_dir / f"{metric}_boxplot_{slugs[i]}.png"
                title = f"{metric.upper()} over {n_seeds} seeds, {labels[i]}"
            else:
                path = out_dir / f"{metric}_boxplot.png"
                title = f"{metric.upper()} over {n_seeds} seeds, scenario {key[0]}"
                title += f", overrides {key[1]}" if key[1] != "{}" else ""
                title += f", agent overrides {key[2]}" if len(key) > 2 else ""
            paths.append(plots_sweep.metric_boxplot(grows, path, metric=metric,
                                                    variants=variants, title=title))
        if swept is not None and any(metric in r for r in rows):
            name, xs = swept
            x_of = dict(zip(keys, xs))
            paths.append(plots_sweep.metric_line(
                rows, out_dir / f"{metric}_vs_{file_slugs([name])[0]}.png",
                lambda r: x_of[_config_key(r)], metric=metric, variants=variants, xlabel=name,
                title=f"{metric.upper()} against {name} (mean over seeds, "
                      f"{round(100 * CI_LEVEL)}% t interval)",
            ))  # fmt: skip
    return paths
