"""The comparison across configurations of a sweep's summary, against numpy and scipy on the
rows, and the figures of a grid (box plots named by configuration, the line plot)."""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest
from scipy import stats

from dkcf_env.harness import plots_sweep
from dkcf_env.harness.sweep import run_sweep
from dkcf_env.harness.sweep_summary import (
    config_labels,
    file_slugs,
    summary_markdown,
    swept_number,
)
from test_sweep import toy_trial

ROBOTS, VIEWS, VARIANTS = ("robot_0", "robot_1"), ("local", "global"), ("dkcf", "local")
LATENCIES = (0.05, 0.3, 0.6)


def grid_rows(missing_seed: int | None = 4) -> list[dict]:
    """Rows of 3 latency configurations x 2 variants x 6 seeds: MOTA falls with latency, IDF1
    and GOSPA random. The last configuration misses one seed (``missing_seed``) and has a NaN."""
    rng = np.random.default_rng(7)
    rows = []
    for c, lat in enumerate(LATENCIES):
        ov = json.dumps({"network.latency_mean": lat}, separators=(",", ":"))
        for var, seed, robot, view in itertools.product(VARIANTS, range(6), ROBOTS, VIEWS):
            if c == 2 and seed == missing_seed:
                continue
            mota = 0.8 - 0.3 * lat * (view == "global") + rng.normal(0, 0.05)
            if c == 2 and seed == 1 and robot == "robot_0" and view == "local" and var == "dkcf":
                mota = float("nan")
            rows.append({
                "trial_id": f"paper_{var}_s{seed}_{c}", "scenario": "paper", "variant": var,
                "seed": seed, "seconds": 10.0, "overrides": ov, "robot": robot, "view": view,
                "mota": mota, "idf1": rng.uniform(0.3, 0.9), "gospa": rng.uniform(50, 150),
            })  # fmt: skip
    return rows


def _fmt(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.3f}"


def _cell_float(text: str) -> float:
    return float(text.strip().strip("*"))


def comparison_table(md: str, metric: str) -> dict[tuple, list[str]]:
    """``{(robot, view, variant, config index): cells}`` of one metric's comparison table."""
    part = md.split(f"### {metric.upper()} across configurations", 1)[1].split("\n\n", 2)[1]
    out, robot = {}, None
    for line in part.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0].startswith("***"):
            robot = cells[0].strip("*")
            continue
        m = re.fullmatch(r"(\S+) \((\w+)\)", cells[0])
        c = int(re.match(r"C(\d+):", cells[1]).group(1)) - 1
        out[(robot, m.group(2).lower(), m.group(1), c)] = cells
    return out


def _t_ci(v: np.ndarray) -> tuple[float, float]:
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
    return float(lo), float(hi)


@pytest.mark.parametrize("metric", ["mota", "idf1", "gospa"])
def test_comparison_table_matches_an_independent_computation(metric):
    rows = grid_rows()
    md = summary_markdown(rows, ("mota",), None)
    table = comparison_table(md, metric)
    assert len(table) == len(ROBOTS) * len(VIEWS) * len(VARIANTS) * len(LATENCIES)
    for (robot, view, var, c), cells in table.items():
        sel = {r["seed"]: r[metric] for r in rows if (r["robot"], r["view"], r["variant"]) ==
               (robot, view, var) and r["overrides"].endswith(f":{LATENCIES[c]}}}")}  # fmt: skip
        v = np.array([x for x in sel.values() if np.isfinite(x)])
        assert cells[1] == f"C{c + 1}: network.latency_mean={LATENCIES[c]}"
        assert cells[2] == _fmt(np.mean(v)) and int(cells[4]) == len(v)
        lo, hi = _t_ci(v)
        assert cells[3] == f"[{_fmt(lo)}, {_fmt(hi)}]"
        if c == 0:
            assert cells[5:] == ["---", "---", ""]
            continue
        base = {r["seed"]: r[metric] for r in rows if (r["robot"], r["view"], r["variant"]) ==
                (robot, view, var) and r["overrides"].endswith(f":{LATENCIES[0]}}}")}  # fmt: skip
        seeds = [s for s in sorted(sel) if np.isfinite(sel[s]) and np.isfinite(base[s])]
        d = np.array([sel[s] - base[s] for s in seeds])
        assert int(cells[7]) == len(d) == (6 if c == 1 else (4 if len(v) == 4 else 5))
        assert _cell_float(cells[5]) == pytest.approx(np.mean(d), abs=5e-4)
        dlo, dhi = _t_ci(d)
        lo_t, hi_t = cells[6].strip("[]").split(", ")
        assert float(lo_t) == pytest.approx(dlo, abs=5e-4)
        assert float(hi_t) == pytest.approx(dhi, abs=5e-4)


def test_one_configuration_has_no_comparison_and_labels_read_as_swept_values():
    rows = [r for r in grid_rows() if r["overrides"].endswith(":0.3}")]
    assert "across configurations" not in summary_markdown(rows)
    keys = [("paper", '{"a.b":1}'), ("paper", '{"a.b":2,"c":"x"}'),
            ("empty", '{"a.b":1}', '{"detector.eps":0.3}')]
    assert config_labels(keys) == [
        "scenario=paper, a.b=1, c=default, detector.eps=default",
        "scenario=paper, a.b=2, c=x, detector.eps=default",
        "scenario=empty, a.b=1, c=default, detector.eps=0.3",
    ]
    assert swept_number(keys) is None
    assert swept_number([("paper", '{"a.b":1}'), ("paper", '{"a.b":2.5}')]) == ("a.b", [1.0, 2.5])
    assert swept_number([("paper", '{"a.b":1}'), ("paper", '{"a.b":"x"}')]) is None
    # an agent path that one configuration leaves alone is no numeric sweep
    assert swept_number([("paper", '{"a":1}'), ("paper", '{"a":1}', '{"tracker.m":2}')]) is None
    assert swept_number([("paper", "{}", '{"tracker.m":3}'),
                         ("paper", "{}", '{"tracker.m":2}')]) == ("tracker.m", [3.0, 2.0])
    slugs = file_slugs(["a.b=1", "a.b=-0.5, c=x/y", "z" * 100, "a.b=1 "])
    assert slugs[:2] == ["a.b_1", "a.b_-0.5__c_x_y"] and len(slugs[2]) <= 81
    assert len(set(slugs)) == 4 and all(re.fullmatch(r"[A-Za-z0-9._+-]+", s) for s in slugs)


def test_a_grid_gets_named_box_plots_and_a_line_plot(tmp_path):
    grid = {"noise_std": [0.1, 0.3, 0.5]}
    res = run_sweep(range(3), ["dkcf", "local"], tmp_path / "g", overrides_grid=grid,
                    backend="serial", trial_fn=toy_trial, progress=False,
                    summary_metrics=("mota", "gospa"))  # fmt: skip
    names = [p.name for p in res.plot_paths]
    assert names == [
        "mota_boxplot_noise_std_0.1.png", "mota_boxplot_noise_std_0.3.png",
        "mota_boxplot_noise_std_0.5.png", "mota_vs_noise_std.png",
        "gospa_boxplot_noise_std_0.1.png", "gospa_boxplot_noise_std_0.3.png",
        "gospa_boxplot_noise_std_0.5.png", "gospa_vs_noise_std.png",
    ]  # fmt: skip
    assert all(p.exists() and p.read_bytes()[:4] == b"\x89PNG" for p in res.plot_paths)
    md = res.summary_path.read_text()
    assert "- C2: `noise_std=0.3`" in md and "### GOSPA across configurations" in md
    fig = plots_sweep.metric_boxplot_figure(res.rows, title="MOTA over 3 seeds, noise_std=0.3")
    assert fig.texts[0].get_text() == "MOTA over 3 seeds, noise_std=0.3"

    # the line plot: one line per (variant, view) per robot panel at the per-value means
    x_of = {json.dumps({"noise_std": x}, separators=(",", ":")): x for x in grid["noise_std"]}
    fig = plots_sweep.metric_line_figure(res.rows, lambda r: x_of[r["overrides"]])
    assert [ax.get_title() for ax in fig.axes] == ["robot_0", "robot_1"]
    assert len({ax.get_ylim() for ax in fig.axes}) == 1  # shared y
    for ax in fig.axes:
        lines = {ln.get_gid(): ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("line:")}
        assert len(lines) == 4 and ax.get_legend() is not None
        assert len([c for c in ax.collections if (c.get_gid() or "").startswith("band:")]) == 4
        for gid, ln in lines.items():
            _, var, robot, view = gid.split(":")
            assert robot == ax.get_title()
            want = [np.mean([r["mota"] for r in res.rows if (r["variant"], r["robot"], r["view"])
                             == (var, robot, view) and x_of[r["overrides"]] == x])
                    for x in grid["noise_std"]]  # fmt: skip
            np.testing.assert_allclose(ln.get_xdata(), grid["noise_std"])
            np.testing.assert_allclose(ln.get_ydata(), want, rtol=1e-12)
