"""A sweep's summary: statistics over seeds, the paper's Table I as Markdown, and the assembly
of every output (``trials.csv``, ``summary.md``, box plots) from the trial files.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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
        key = (r["scenario"], r["overrides"])
        if r.get(AGENT_OVERRIDES_COLUMN, "{}") != "{}":
            key += (r[AGENT_OVERRIDES_COLUMN],)
        out.setdefault(key, []).append(r)
    # the order of trials.csv: by agent overrides after the overrides ("{}" when none)
    return sorted(out.items(), key=lambda kv: (*kv[0][:2], kv[0][2] if len(kv[0]) > 2 else "{}"))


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
            :func:`dkcf_env.harness.sweep_trials.execute_trial` for the record
            layout).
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
    csv_path = write_text_atomic(out_dir / "trials.csv", rows_to_csv(rows))
    summary_path = write_text_atomic(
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
                title += f", agent overrides {key[2]}" if len(key) > 2 else ""
                plot_paths.append(
                    _plots.metric_boxplot(
                        grows, path, metric=metric, variants=variants, title=title
                    )
                )
    return records, rows, csv_path, summary_path, tuple(plot_paths)
