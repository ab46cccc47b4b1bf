"""A sweep's figures: box plots of a metric over seeds (paper Fig. 3) and, for a sweep of one
numeric value, the metric's mean against that value with 95% confidence bands.

Both take ``trials.csv`` rows (dicts, or a pandas DataFrame). :mod:`dkcf_env.harness.plots`
re-exports the box plots under their old names.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dkcf_env.harness.plots_style import (
    as_float,
    as_rows,
    natural_key,
    new_figure,
    robot_colors,
    save_png,
)
from dkcf_env.harness.sweep_stats import CI_LEVEL, MeanCI

VIEWS = ("local", "global")
#: Line style of each view in the line plots (other views: dotted).
VIEW_STYLE = {"local": "-", "global": "--"}


def _check_rows(rows: Any, who: str) -> list[Mapping[str, Any]]:
    rows = as_rows(rows)
    if not rows:
        raise ValueError(f"{who}: no rows")
    for i, r in enumerate(rows):
        for key in ("variant", "robot", "view"):
            if key not in r:
                raise ValueError(f"{who}: row {i} has no {key!r}")
    return rows


def _variant_order(rows, variants, who: str) -> list[str]:
    present = {r["variant"] for r in rows}
    order = [v for v in (variants or sorted(present)) if v in present]
    if not order:
        raise ValueError(f"{who}: none of the variants {list(variants)} is in the rows")
    return order


# ---------------------------------------------------------------------------- box plots
def metric_boxplot_figure(
    rows: Any,
    metric: str = "mota",
    variants: Sequence[str] | None = None,
    views: Sequence[str] = VIEWS,
    title: str | None = None,
    dpi: float = 100,
) -> Figure:
    """Box plots of ``metric`` over trials (paper Fig. 3): one panel per variant, side by side.

    ``rows`` are ``trials.csv`` rows (dicts with variant, robot, view and the metric; a pandas
    DataFrame works too). Each panel has one box per (robot, view), over the finite values,
    coloured by robot (the global view lighter) and named by its tick label; the panels share
    their y-axis. ``variants`` fixes the panel order (default sorted).
    """
    rows = _check_rows(rows, "metric_boxplot")
    order = _variant_order(rows, variants, "metric_boxplot")
    robots = sorted({r["robot"] for r in rows}, key=natural_key)
    colour = dict(zip(robots, robot_colors(len(robots))))
    views = [v for v in views if any(r["view"] == v for r in rows)]
    groups = [(robot, view) for robot in robots for view in views]

    fig = new_figure(max(4.0, 1.0 + 0.9 * len(groups)) * len(order), 4.5, dpi)
    axes = fig.subplots(1, len(order), squeeze=False, sharey=True)[0]
    for ax, variant in zip(axes, order):
        data, labels = [], []
        for robot, view in groups:
            vals = np.array(
                [as_float(r.get(metric)) for r in rows
                 if r["variant"] == variant and r["robot"] == robot and r["view"] == view],
                dtype=float,
            )  # fmt: skip
            data.append(vals[np.isfinite(vals)])
            labels.append(f"{robot}\n{view}")
        keep = [i for i, d in enumerate(data) if len(d)]
        if keep:
            bp = ax.boxplot(
                [data[i] for i in keep], positions=[i + 1 for i in keep],
                tick_labels=[labels[i] for i in keep], patch_artist=True, widths=0.6,
            )  # fmt: skip
            for i, box, med in zip(keep, bp["boxes"], bp["medians"]):
                robot, view = groups[i]
                box.set_facecolor(colour[robot])
                box.set_alpha(0.35 if view != "local" else 0.6)
                box.set_gid(f"box:{variant}:{robot}:{view}")
                med.set_gid(f"median:{variant}:{robot}:{view}")
                med.set_color("k")
        ax.set_xlim(0.3, len(groups) + 0.7)
        ax.set_title(variant)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel(metric.upper())
    fig.suptitle(title or f"{metric.upper()} over trials")
    fig.tight_layout()
    return fig


def metric_boxplot(rows: Any, path: str | os.PathLike, **kwargs: Any) -> Path:
    """Write :func:`metric_boxplot_figure` as PNG to ``path``; returns ``path``."""
    return save_png(metric_boxplot_figure(rows, **kwargs), path)


def mota_boxplot(rows: Any, path: str | os.PathLike, **kwargs: Any) -> Path:
    """MOTA box plots per variant and robot (paper Fig. 3) as PNG at ``path``."""
    return metric_boxplot(rows, path, metric="mota", **kwargs)


# ---------------------------------------------------------------------------- line plots
def metric_line_figure(
    rows: Any,
    x: str | Callable[[Mapping[str, Any]], float],
    metric: str = "mota",
    variants: Sequence[str] | None = None,
    views: Sequence[str] = VIEWS,
    xlabel: str | None = None,
    title: str | None = None,
    level: float = CI_LEVEL,
    dpi: float = 100,
) -> Figure:
    """Mean of ``metric`` against a swept number, with its t confidence band (default 95%).

    ``x`` is a row key or a function of a row giving the swept value (rows where it is None or
    not finite are left out). One panel per robot, the panels sharing their y-axis; in each,
    one line per (variant, view): colour by variant, solid for the local view and dashed for
    the global one, markers at the means, the band between the interval's ends (absent where a
    value has fewer than two seeds). Lines carry ``gid`` ``line:<variant>:<robot>:<view>``, bands
    ``band:<variant>:<robot>:<view>``; every panel has a legend.
    """
    rows = _check_rows(rows, "metric_line")
    order = _variant_order(rows, variants, "metric_line")
    x_of = (lambda r: r.get(x)) if isinstance(x, str) else x
    pts = []
    for r in rows:
        xv = x_of(r)
        xv = as_float(xv) if xv is not None and not isinstance(xv, bool) else float("nan")
        if np.isfinite(xv) and r["variant"] in order:
            pts.append((xv, r))
    if not pts:
        raise ValueError("metric_line: no row has a finite swept value")
    robots = sorted({r["robot"] for _, r in pts}, key=natural_key)
    views = [v for v in views if any(r["view"] == v for _, r in pts)]
    colour = dict(zip(order, ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b",
                              "#e377c2", "#17becf", "#bcbd22", "#7f7f7f") * (len(order) // 10 + 1)))
    xs = sorted({xv for xv, _ in pts})

    fig = new_figure(max(4.5, 1.6 + 0.6 * len(xs)) * len(robots), 4.2, dpi)
    axes = fig.subplots(1, len(robots), squeeze=False, sharey=True)[0]
    for ax, robot in zip(axes, robots):
        for variant in order:
            for view in views:
                stats = [
                    MeanCI.of([as_float(r.get(metric)) for xv, r in pts if xv == x0
                               and (r["variant"], r["robot"], r["view"]) == (variant, robot, view)],
                              level)
                    for x0 in xs
                ]  # fmt: skip
                keep = [i for i, s in enumerate(stats) if s.n]
                if not keep:
                    continue
                gx = np.array([xs[i] for i in keep])
                mean = np.array([stats[i].mean for i in keep])
                lo = np.array([stats[i].lo for i in keep])
                hi = np.array([stats[i].hi for i in keep])
                key = f"{variant}:{robot}:{view}"
                ax.plot(gx, mean, VIEW_STYLE.get(view, ":"), marker="o", ms=4, lw=1.6,
                        color=colour[variant], label=f"{variant} ({view})", gid=f"line:{key}")
                band = ax.fill_between(gx, lo, hi, color=colour[variant], alpha=0.10, lw=0)
                band.set_gid(f"band:{key}")
        ax.set_title(robot)
        ax.set_xlabel(xlabel or (x if isinstance(x, str) else "swept value"))
        ax.grid(True, alpha=0.3)
        handles = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("line:")]
        band_proxy = Line2D([], [], color="0.6", lw=6, alpha=0.4,
                            label=f"{round(100 * level)}% CI (t, over seeds)")
        ax.legend(handles=[*handles, band_proxy], fontsize=7, loc="best")
    axes[0].set_ylabel(f"{metric.upper()} (mean)")
    fig.suptitle(title or f"{metric.upper()} against {xlabel or 'the swept value'}")
    fig.tight_layout()
    return fig


def metric_line(rows: Any, path: str | os.PathLike, x: Any, **kwargs: Any) -> Path:
    """Write :func:`metric_line_figure` as PNG to ``path``; returns ``path``."""
    return save_png(metric_line_figure(rows, x, **kwargs), path)
