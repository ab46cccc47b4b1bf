"""The ``dkcf`` command: ``dkcf run | sweep | bench | render``.

``dkcf run`` is the main job: the paper scenario, one episode per variant (local, dkcf,
dkcf-adaptive by default) on the same seed, a printed MOTA table, and figures plus recordings in
``runs/<name>/``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

DEFAULT_VARIANTS = ("local", "dkcf", "dkcf-adaptive")

#: Benchmark sections of ``dkcf bench`` / ``scripts/bench_speed.py``: name -> "module:function"
#: of the ``benchmarks`` package in the source checkout's ``scripts/`` (see :func:`bench_scripts`).
BENCH_SECTIONS = {
    "env": "benchmarks.world:env_vs_floor",
    "detection": "benchmarks.detection:dbscan_vs_sklearn",
    "tracker": "benchmarks.tracker:tracker_vs_stonesoup",
    "scoring": "benchmarks.scoring:scoring_vs_motmetrics",
    "pipeline": "benchmarks.pipeline:pipeline_vs_floor",
    "sweep": "benchmarks.pipeline:sweep_shared_vs_per_trial",
}


def _csv_list(text: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list, got nothing")
    return items


def _override(text: str) -> tuple[str, object]:
    """``path=value`` with value parsed as JSON when it parses (numbers, true/false, lists)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"override {text!r} is not of the form path=value")
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


def format_table(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """A fixed-width text table of ``rows`` (floats with 3 decimals)."""

    def cell(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    body = [[cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c)
              for i, c in enumerate(columns)]  # fmt: skip
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(v.ljust(w) for v, w in zip(b, widths)) for b in body]
    return "\n".join(out)


TABLE_COLUMNS = ("robot", "view", "variant", "mota", "motp", "idf1", "idsw", "fp", "fn", "gt",
                 "gospa", "nees")  # fmt: skip


# ------------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    from dkcf_env.harness import plots
    from dkcf_env.harness.rollout import run_variants, split_overrides

    out = Path(args.out_dir) / args.name
    out.mkdir(parents=True, exist_ok=True)
    overrides, agent_overrides = split_overrides(dict(args.override or []))
    t0 = time.perf_counter()
    results = run_variants(args.scenario, args.variants, seed=args.seed, seconds=args.seconds,
                           overrides=overrides, capture=lambda k, n: k == n - 1,
                           agent_overrides=agent_overrides)
    wall = time.perf_counter() - t0
    print(f"{len(results)} variants on one simulated episode (simulated once, tracked on its "
          f"scans once per detector, the others replayed on those detections) in {wall:.1f} s",
          file=sys.stderr)
    rows = []
    for variant, res in results.items():
        rec = res.recording
        rec.save(out / f"recording_{variant}.npz")
        plots.tracks_vs_truth(rec, out / f"tracks_{variant}.png")
        plots.error_over_time(rec, out / f"errors_{variant}.png")
        last = rec.n_frames - 1
        plots.scene_frame(res.frames[last], res.world_to_pixel, rec, last,
                          out / f"scene_{variant}.png")  # fmt: skip
        rows += res.metrics
    rows.sort(key=lambda r: (r["robot"], r["view"] != "local", args.variants.index(r["variant"])))
    table = format_table(rows, TABLE_COLUMNS)
    print(table)
    (out / "metrics.json").write_text(json.dumps(rows, indent=1, default=float))
    (out / "metrics.txt").write_text(table + "\n")
    print(f"\nfigures and recordings written to {out}/")
    return 0


# ------------------------------------------------------------------------------- sweep
def cmd_sweep(args: argparse.Namespace) -> int:
    from dkcf_env.harness.rollout import split_overrides
    from dkcf_env.harness.sweep import run_sweep

    seeds = range(args.first_seed, args.first_seed + args.seeds)
    overrides, agent_overrides = split_overrides(dict(args.override or []))
    res = run_sweep(seeds, args.variants, args.out, scenario=args.scenario, seconds=args.seconds,
                    overrides_grid=[overrides] if overrides else None, backend=args.backend,
                    workers=args.workers, address=args.address,
                    agent_overrides=agent_overrides or None)  # fmt: skip
    print((Path(args.out) / "summary.md").read_text())
    print(f"{res.n_run} trials run, {res.n_skipped} already done, {len(res.failed)} failed; "
          f"outputs in {res.out_dir}/ (trials.csv, summary.md, box plots)")
    return 0


# ------------------------------------------------------------------------------- bench
DEV_INSTALL = 'pip install -e ".[dev]"'


def bench_scripts() -> Path:
    """``scripts/`` of the source checkout the package runs from (an editable install), which
    holds the ``benchmarks`` package; a wheel install has none."""
    import dkcf_env

    return Path(dkcf_env.__file__).resolve().parents[1] / "scripts"


def load_benchmark(name: str):
    """The function of benchmark section ``name``, imported from ``bench_scripts()``.

    Raises FileNotFoundError without a source checkout, ModuleNotFoundError when a package
    the benchmark needs (a dev-only one: Stone Soup, py-motmetrics) is not installed.
    """
    scripts = bench_scripts()
    if not (scripts / "benchmarks" / "__init__.py").is_file():
        raise FileNotFoundError(str(scripts / "benchmarks"))
    if str(scripts) not in sys.path:
        sys.path.insert(0, str(scripts))
    module, func = BENCH_SECTIONS[name].split(":")
    return getattr(importlib.import_module(module), func)


def run_benchmarks(sections: Sequence[str]) -> int:
    """Run the named benchmark sections (all when empty); each prints its own lines.

    Every section is imported before any runs; without a source checkout or with a package
    missing this prints one line saying what to install and returns 2.
    """
    names = list(sections) or list(BENCH_SECTIONS)
    unknown = [n for n in names if n not in BENCH_SECTIONS]
    if unknown:
        print(f"unknown benchmark section(s) {unknown}; choose from {list(BENCH_SECTIONS)}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        funcs = [load_benchmark(name) for name in names]
    except FileNotFoundError as exc:
        print(f"dkcf bench needs a source checkout (no benchmarks at {exc.args[0]}): clone the "
              f"repository and install it with {DEV_INSTALL}", file=sys.stderr)  # fmt: skip
        return 2
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] in ("dkcf_env", "trackers", "benchmarks"):
            raise
        print(f"dkcf bench: the benchmarks need {exc.name!r}, which is not installed (a dev-only "
              f"package): {DEV_INSTALL}", file=sys.stderr)  # fmt: skip
        return 2
    for name, func in zip(names, funcs):
        print(f"== {name} ==", flush=True)
        func()
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    return run_benchmarks(args.sections)


# ------------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    from dkcf_env.harness.rollout import split_overrides
    from dkcf_env.harness.video import write_episode_video

    overrides, agent_overrides = split_overrides(dict(args.override or []))
    path = write_episode_video(args.out, scenario=args.scenario, variant=args.variant,
                               seed=args.seed, seconds=args.seconds, every=args.every,
                               overrides=overrides or None,
                               agent_overrides=agent_overrides or None)  # fmt: skip
    print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dkcf", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser, seconds_default: float | None) -> None:
        sp.add_argument("--scenario", default="paper", help="preset name (paper, empty)")
        sp.add_argument("--seconds", type=float, default=seconds_default,
                        help="episode length in simulated seconds (default: the scenario's)")
        sp.add_argument("--override", type=_override, action="append", metavar="PATH=VALUE",
                        help="scenario or agent override, a dotted path: e.g. "
                             "network.latency_mean=0.3 or detector.eps=0.3 (a path starting "
                             "with a variant part, detector, tracker, aligner, consensus or "
                             "weights, changes the agents; repeatable)")

    r = sub.add_parser("run", help="the main job: one episode per variant, MOTA table, figures")
    common(r, None)
    r.add_argument("--variants", type=_csv_list, default=list(DEFAULT_VARIANTS))
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--name", default="paper", help="run name: outputs go to OUT_DIR/NAME")
    r.add_argument("--out-dir", default="runs")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sweep", help="Monte Carlo sweep over seeds x variants -> Table I")
    common(s, None)
    s.add_argument("--variants", type=_csv_list, default=["dkcf", "dkcf-adaptive"])
    s.add_argument("--seeds", type=int, default=100, help="number of seeds")
    s.add_argument("--first-seed", type=int, default=0)
    s.add_argument("--out", default="runs/sweep", help="output folder (resumable)")
    s.add_argument("--backend", choices=("local", "ray", "serial"), default="local")
    s.add_argument("--workers", type=int, default=None)
    s.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    s.set_defaults(func=cmd_sweep)

    b = sub.add_parser("bench", help="speed benchmarks (ratios measured side by side; needs a "
                                     "source checkout installed with the dev extra)")
    b.add_argument("sections", nargs="*", help=f"any of {list(BENCH_SECTIONS)} (default all)")
    b.set_defaults(func=cmd_bench)

    v = sub.add_parser("render", help="write an episode video with track overlays")
    common(v, 20.0)
    v.add_argument("--variant", default="dkcf-adaptive")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--every", type=int, default=1, help="render every k-th control period")
    v.add_argument("--out", default="runs/episode.mp4", help=".mp4 (or .gif)")
    v.set_defaults(func=cmd_render)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
