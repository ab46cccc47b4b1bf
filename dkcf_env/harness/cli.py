"""The ``dkcf`` command: ``dkcf run | sweep | summarize | scenarios | variants | render | bench``.

``dkcf run`` is the main job: the paper scenario, one episode per variant (local, dkcf,
dkcf-adaptive by default) on the same seed, a printed MOTA table, and figures plus recordings in
``runs/<scenario>/`` (or ``runs/<name>/``).

Researchers extend the bench from here: ``--scenario`` takes a preset or a TOML file
(``dkcf scenarios`` lists the presets, ``dkcf scenarios show NAME`` prints one as TOML),
``--variants-file`` registers a TOML file of variants (``dkcf variants`` lists them),
``--agent pkg.module:factory`` runs the variants' parts with another agent factory, and
``dkcf sweep --grid PATH=V1,V2`` sweeps a grid (``dkcf summarize DIR`` rebuilds a sweep's
outputs from its trial files).

Every argument is checked before any work starts, :func:`parse_args` (flag values, variant
names, the scenario with its overrides, the agent overrides of every variant, the size of a
sweep, output names): an invalid one prints one line naming the flag and the value and exits
with status 2, and no output folder is created. ``dkcf sweep`` exits with 1 when any trial
failed (their tracebacks are in their trial files) and 2 when the output folder is busy or
holds another grid.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from dkcf_env.harness.cli_extend import (  # noqa: F401 (format_table: re-exported)
    INPUT_ERRORS,
    check_extensions,
    check_listing,
    cmd_scenarios,
    cmd_variants,
    format_table,
    output_folder_problem,
    parse_value,
)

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
    "cold-start": "benchmarks.cold_start:cold_vs_warm",
}
#: Sections run only when named (minutes each: they compile every kernel from an empty cache).
OPT_IN_SECTIONS = ("cold-start",)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage block) and exit with status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        message = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int(text: str, least: int, what: str) -> int:
    try:
        value = int(text.strip())
    except (ValueError, AttributeError):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    return _int(text, 1, "a positive integer")


def _nonnegative_int(text: str) -> int:
    return _int(text, 0, "a non-negative integer")


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text!r}")
    return value


def _run_name(text: str) -> str:
    """A run name: one folder name inside --out-dir (no path separators, not . or ..)."""
    seps = {"/", "\\", os.sep, *([os.altsep] if os.altsep else [])}
    if not text or text in (".", "..") or "\0" in text or any(c in text for c in seps):
        raise argparse.ArgumentTypeError(f"expected a plain folder name (no path separators, "
                                         f"not '.' or '..'), got {text!r}")
    return text


def _video_path(text: str) -> str:
    if Path(text).suffix.lower() not in (".mp4", ".gif") or not Path(text).stem:
        raise argparse.ArgumentTypeError(f"expected a .mp4 or .gif file, got {text!r}")
    return text


def _csv_list(text: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list, got nothing")
    return items


def _variant_list(text: str) -> list[str]:
    """A comma list of variant names (checked against the registry in :func:`parse_args`,
    once ``--variants-file`` is loaded)."""
    items = _csv_list(text)
    if len(set(items)) != len(items):
        raise argparse.ArgumentTypeError(f"a variant is repeated in {text!r}")
    return items


def _variant(text: str) -> str:
    if "," in text:
        raise argparse.ArgumentTypeError(f"expected one variant, got {text!r}")
    return _variant_list(text)[0]


class _Override(tuple):
    """A parsed ``--override``: ``(path, value)`` that remembers its text for error messages."""

    text: str


def _override(text: str) -> tuple[str, object]:
    """``path=value`` with value parsed as JSON when it parses (numbers, true/false, lists)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"override {text!r} is not of the form path=value")
    key, raw = text.split("=", 1)
    if not key.strip():
        raise argparse.ArgumentTypeError(f"override {text!r} has an empty path")
    pair = _Override((key.strip(), parse_value(raw)))
    pair.text = text
    return pair


TABLE_COLUMNS = ("robot", "view", "variant", "mota", "motp", "idf1", "idsw", "fp", "fn", "gt",
                 "gospa", "nees")  # fmt: skip


# ------------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    from dkcf_env.harness import plots
    from dkcf_env.harness.warmup_kernels import KERNELS
    from trackers.numerics.warmup import warm_up

    warm_up("run", kernels=KERNELS["run"])  # a cold cache: compile in parallel, say so
    from dkcf_env.harness.rollout import run_variants, split_overrides

    out = Path(args.out_dir) / args.name
    out.mkdir(parents=True, exist_ok=True)
    overrides, agent_overrides = split_overrides(dict(args.override or []))
    t0 = time.perf_counter()
    results = run_variants(args.world, args.variants, seed=args.seed, seconds=args.seconds,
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
        for receiver, senders in res.silent_senders.items():
            print(f"warning: {variant}: {receiver} accepted no message of "
                  f"{', '.join(senders)} (every one rejected: see agent_stats "
                  "messages_rejected_*); its fusion was local tracking", file=sys.stderr)
    rows.sort(key=lambda r: (r["robot"], r["view"] != "local", args.variants.index(r["variant"])))
    table = format_table(rows, TABLE_COLUMNS)
    print(table)
    (out / "metrics.json").write_text(json.dumps(rows, indent=1, default=float))
    (out / "metrics.txt").write_text(table + "\n")
    print(f"\nfigures and recordings written to {out}/")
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
    """Run the named benchmark sections (all but :data:`OPT_IN_SECTIONS` when empty); each
    prints its own lines.

    Every section is imported before any runs; without a source checkout or with a package
    missing this prints one line saying what to install and returns 2.
    """
    names = list(sections) or [n for n in BENCH_SECTIONS if n not in OPT_IN_SECTIONS]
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
    path = write_episode_video(args.out, scenario=args.world, variant=args.variant,
                               seed=args.seed, seconds=args.seconds, every=args.every,
                               overrides=overrides or None,
                               agent_overrides=agent_overrides or None,
                               progress=True)  # fmt: skip
    print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from dkcf_env.harness import cli_sweep

    p = _Parser(prog="dkcf", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser, seconds_default: float | None) -> None:
        sp.add_argument("--scenario", default="paper",
                        help="a preset (paper, empty, team4, team8: see 'dkcf scenarios') or a "
                             "scenario .toml file")
        sp.add_argument("--seconds", type=_seconds, default=seconds_default,
                        help="episode length in simulated seconds (default: the scenario's)")
        sp.add_argument("--override", type=_override, action="append", metavar="PATH=VALUE",
                        help="scenario or agent override, a dotted path: e.g. "
                             "network.latency_mean=0.3 or detector.eps=0.3 (a path starting "
                             "with a variant part, detector, tracker, aligner, consensus or "
                             "weights, changes the agents; repeatable)")
        sp.add_argument("--variants-file", action="append", metavar="TOML",
                        help="register the variants of a TOML file first (repeatable; see "
                             "'dkcf variants')")
        sp.add_argument("--agent", metavar="PKG.MODULE:FACTORY",
                        help="run each variant's parts with this agent factory (an agent "
                             "class); the variants are then named VARIANT+PKG.MODULE.FACTORY")

    r = sub.add_parser("run", help="the main job: one episode per variant, MOTA table, figures")
    common(r, None)
    r.add_argument("--variants", type=_variant_list, default=list(DEFAULT_VARIANTS))
    r.add_argument("--seed", type=_nonnegative_int, default=0)
    r.add_argument("--name", type=_run_name, default=None,
                   help="run name (a folder name): outputs go to OUT_DIR/NAME (default: the "
                        "preset's name or the TOML file's stem)")
    r.add_argument("--out-dir", default="runs")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sweep", help="Monte Carlo sweep over seeds x variants (x a grid) -> "
                                     "Table I")
    common(s, None)
    cli_sweep.add_sweep_arguments(s, _variant_list, _positive_int, _nonnegative_int, _seconds)

    m = sub.add_parser("summarize", help="rebuild a sweep folder's trials.csv, summary.md and "
                                         "plots from its trial files")
    cli_sweep.add_summarize_arguments(m, _variant_list)

    c = sub.add_parser("scenarios", help="list the scenario presets; 'show NAME' prints one "
                                         "as TOML")
    c.add_argument("action", nargs="?", choices=("show",), help="show NAME: print as TOML")
    c.add_argument("name", nargs="?", help="a preset or a scenario .toml file")
    c.set_defaults(func=cmd_scenarios)

    t = sub.add_parser("variants", help="list the registered tracker variants")
    t.add_argument("--variants-file", action="append", metavar="TOML",
                   help="register the variants of a TOML file first (repeatable)")
    t.set_defaults(func=cmd_variants)

    b = sub.add_parser("bench", help="speed benchmarks (ratios measured side by side; needs a "
                                     "source checkout installed with the dev extra)")
    b.add_argument("sections", nargs="*", help=f"any of {list(BENCH_SECTIONS)} (default all)")
    b.set_defaults(func=cmd_bench)

    v = sub.add_parser("render", help="write an episode video with track overlays")
    common(v, 20.0)
    v.add_argument("--variant", type=_variant, default="dkcf-adaptive")
    v.add_argument("--seed", type=_nonnegative_int, default=0)
    v.add_argument("--every", type=_positive_int, default=1,
                   help="render every k-th control period")
    v.add_argument("--out", type=_video_path, default="runs/episode.mp4",
                   help=".mp4 (needs imageio-ffmpeg) or .gif")
    v.set_defaults(func=cmd_render)
    p.commands = {"run": r, "sweep": s, "summarize": m, "scenarios": c,  # type: ignore[attr-defined]
                  "variants": t, "bench": b, "render": v}
    return p


def _check_semantics(args: argparse.Namespace, fail) -> None:
    """What the flags' types cannot check alone: the variants files, the scenario with its
    length and overrides, every variant (and ``--agent``) with the agent overrides, a sweep's
    grid and size and the output paths. ``fail(message)`` reports an error (and exits)."""
    from dkcf_env.harness.cli_sweep import check_sweep
    from dkcf_env.harness.rollout import make_scenario, split_overrides
    from trackers.variants import configure

    check_extensions(args, fail)
    try:
        make_scenario(args.world, None, None)
    except INPUT_ERRORS as exc:
        fail(f"argument --scenario: {exc}")
    if args.seconds is not None:
        try:
            make_scenario(args.world, args.seconds, None)
        except INPUT_ERRORS as exc:
            fail(f"argument --seconds: {args.seconds!r}: {exc}")
    pairs = list(args.override or [])
    paths = [k for k, _ in pairs]
    if len(set(paths)) != len(paths):
        fail(f"argument --override: a path is given twice in {paths}")
    text = {k: getattr(pair, "text", f"{k}={v}") for pair in pairs for k, v in [pair]}
    overrides, agent_overrides = split_overrides(dict(pairs))
    variants = args.variants if hasattr(args, "variants") else [args.variant]

    def check(apply, given: dict, what: str) -> None:
        """``apply(given)``, each override alone first, so an error names its override."""
        for key, value in given.items():
            try:
                apply({key: value})
            except INPUT_ERRORS as exc:
                fail(f"argument --override: {text[key]!r}{what}: {exc}")
        try:
            apply(given)
        except INPUT_ERRORS as exc:
            fail(f"argument --override: {', '.join(map(repr, text.values()))}{what}: {exc}")

    check(lambda o: make_scenario(args.world, args.seconds, o), overrides, "")
    for variant in variants:
        check(lambda o, v=variant: configure(v, o), agent_overrides, f" (variant {variant!r})")
    if args.command == "sweep":
        check_sweep(args, overrides, agent_overrides, variants, fail)
    elif args.command == "run":
        if args.name is None:
            try:
                args.name = _run_name(args.scenario_label)
            except argparse.ArgumentTypeError:
                fail(f"argument --scenario: {args.scenario!r} names no usable run folder; give "
                     f"--name")
        problem = output_folder_problem(Path(args.out_dir) / args.name)
        if problem:
            fail(f"argument --out-dir/--name: {problem}")
    else:
        if Path(args.out).is_dir():
            fail(f"argument --out: {args.out!r} is a folder")
        if Path(args.out).suffix.lower() == ".mp4":
            from dkcf_env.harness.video import MP4_HINT, has_mp4_encoder

            if not has_mp4_encoder():
                fail(f"argument --out: {args.out!r}: {MP4_HINT}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The validated arguments of ``dkcf`` (everything :func:`main` checks before any work);
    an invalid argument prints one line naming the flag and its value and raises
    ``SystemExit(2)``. Creates no file; registers the variants of ``--variants-file`` and
    ``--agent`` in this process (what the command then runs)."""
    from dkcf_env.harness.cli_sweep import check_summarize

    parser = build_parser()
    args = parser.parse_args(argv)
    fail = parser.commands[args.command].error
    if args.command in ("run", "sweep", "render"):
        _check_semantics(args, fail)
    elif args.command in ("scenarios", "variants"):
        check_listing(args, fail)
    elif args.command == "summarize":
        check_summarize(args, fail)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
