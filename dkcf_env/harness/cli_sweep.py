"""``dkcf sweep`` and ``dkcf summarize``: their arguments, checks and commands (see
:mod:`dkcf_env.harness.cli`, whose :func:`~dkcf_env.harness.cli.parse_args` calls the checks
here before any work starts), and the plain-text form of a sweep's ``summary.md`` for the
terminal (:func:`markdown_to_text`).

``--grid PATH=V1,V2,...`` (repeatable) sweeps every combination of the values: scenario paths
become ``overrides_grid`` and agent paths (a variant part first, see
:func:`dkcf_env.harness.rollout.split_overrides`) ``agent_overrides`` of
:func:`dkcf_env.harness.sweep.run_sweep`, which crosses the two; ``--override`` values hold in
every combination.
"""

from __future__ import annotations

import argparse
import html
import itertools
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

#: ``--grid`` combinations whose every combination is validated up front (beyond this, each
#: value is validated alone).
CHECK_ALL_COMBINATIONS = 256


class _Grid(tuple):
    """A parsed ``--grid``: ``(path, [values])`` that remembers its text."""

    text: str


def _grid(text: str) -> tuple[str, list[Any]]:
    """``path=v1,v2,...``; each value parsed as ``--override`` values are (JSON when it
    parses, else text), JSON lists whole (``robots.0.start=[0,0,0],[1,0,0]``)."""
    from dkcf_env.harness.cli_extend import parse_value

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"grid {text!r} is not of the form path=v1,v2,...")
    key, raw = text.split("=", 1)
    if not key.strip():
        raise argparse.ArgumentTypeError(f"grid {text!r} has an empty path")
    try:
        values = json.loads(f"[{raw}]")
    except (json.JSONDecodeError, RecursionError):
        values = [parse_value(v.strip()) for v in raw.split(",") if v.strip()]
    if not values:
        raise argparse.ArgumentTypeError(f"grid {text!r} has no values")
    pair = _Grid((key.strip(), values))
    pair.text = text
    return pair


def add_sweep_arguments(s: argparse.ArgumentParser, variant_list, positive_int, nonnegative_int,
                        seconds) -> None:
    s.add_argument("--grid", type=_grid, action="append", metavar="PATH=V1,V2",
                   help="sweep these values of a scenario or agent override path (repeatable: "
                        "every combination), e.g. --grid detector.eps=0.2,0.3 --grid "
                        "network.latency_mean=0.0,0.1")
    s.add_argument("--variants", type=variant_list, default=["dkcf", "dkcf-adaptive"])
    s.add_argument("--seeds", type=positive_int, default=100, help="number of seeds")
    s.add_argument("--first-seed", type=nonnegative_int, default=0)
    s.add_argument("--out", default="runs/sweep", help="output folder (resumable)")
    s.add_argument("--backend", choices=("local", "ray", "serial"), default="local")
    s.add_argument("--workers", type=positive_int, default=None)
    s.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    s.add_argument("--trial-timeout", type=seconds, default=None, metavar="SECONDS",
                   help="fail a trial still running after SECONDS (default: no limit)")
    s.add_argument("--force", action="store_true",
                   help="sweep into a folder holding another grid's trials or a trials.csv / "
                        "summary.md no sweep of it wrote: the outputs then cover every trial "
                        "file in the folder")
    s.set_defaults(func=cmd_sweep)


def add_summarize_arguments(m: argparse.ArgumentParser, variant_list) -> None:
    m.add_argument("folder", metavar="DIR", help="a sweep's output folder")
    m.add_argument("--variants", type=variant_list, default=None,
                   help="variant order, the first the baseline of the Delta lines (default: "
                        "the order of the folder's summary.md, then by name)")
    m.add_argument("--no-plots", action="store_true", help="leave the box plots out")
    m.set_defaults(func=cmd_summarize)


def _combinations(grids: Sequence[tuple[str, list]]) -> list[dict[str, Any]]:
    """Every combination of ``grids`` (path, values), in the order given; [] for none."""
    if not grids:
        return []
    paths = [p for p, _ in grids]
    return [dict(zip(paths, combo)) for combo in itertools.product(*(v for _, v in grids))]


def _same_number(value: Any) -> Any:
    """``value`` with whole floats as ints (``1.0`` and ``1`` are one grid value), recursively."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, list):
        return [_same_number(v) for v in value]
    if isinstance(value, dict):
        return {k: _same_number(v) for k, v in value.items()}
    return value


def check_sweep(args: argparse.Namespace, overrides: dict, agent_overrides: dict,
                variants: Sequence[str], fail: Callable[[str], None]) -> None:
    """The grid (paths, values, each checked as an override is), the sweep's size and
    ``--out``; sets ``args.overrides_grid`` and ``args.agent_grid`` (the lists of
    :func:`~dkcf_env.harness.sweep.run_sweep`, None when there is nothing to sweep)."""
    from dkcf_env.harness.cli_extend import INPUT_ERRORS, output_folder_problem
    from dkcf_env.harness.rollout import make_scenario, split_overrides
    from dkcf_env.harness.sweep_trials import MAX_TRIALS
    from trackers.variants import configure

    grids = list(args.grid or [])
    paths = [p for p, _ in grids]
    if len(set(paths)) != len(paths):
        fail(f"argument --grid: a path is given twice in {paths}")
    both = sorted(set(paths) & {k for k, _ in args.override or []})
    if both:
        fail(f"argument --grid: {both[0]!r} is also an --override")
    for pair in grids:
        canon = [json.dumps(_same_number(v), sort_keys=True) for v in pair[1]]
        if len(set(canon)) != len(canon):
            fail(f"argument --grid: a value is repeated in {pair.text!r}")
    n_sets = math.prod(len(v) for _, v in grids)
    n = args.seeds * len(variants) * n_sets
    if n > MAX_TRIALS:
        what = f" x {n_sets} grid combinations" if grids else ""
        fail(f"argument {'--grid' if grids else '--seeds'}: {args.seeds} seeds x "
             f"{len(variants)} variants{what} = {n} trials exceed the limit of {MAX_TRIALS} "
             f"trials per sweep")
    text = {p: pair.text for pair in grids for p in [pair[0]]}
    scen_grid, agent_grid = split_overrides(dict(grids))
    scen_sets = _combinations(list(scen_grid.items()))
    agent_sets = _combinations(list(agent_grid.items()))

    def check(apply, sets: list[dict], grid: dict) -> None:
        for path, values in grid.items():  # each value alone names its --grid
            for value in values:
                try:
                    apply({path: value})
                except INPUT_ERRORS as exc:
                    fail(f"argument --grid: {text[path]!r}: {path}={value!r}: {exc}")
        if len(sets) <= CHECK_ALL_COMBINATIONS:
            for combo in sets:
                try:
                    apply(combo)
                except INPUT_ERRORS as exc:
                    fail(f"argument --grid: the combination {combo}: {exc}")

    check(lambda o: make_scenario(args.world, args.seconds, {**overrides, **o}), scen_sets,
          scen_grid)  # fmt: skip
    for variant in variants:
        check(lambda o, v=variant: configure(v, {**agent_overrides, **o}), agent_sets,
              agent_grid)  # fmt: skip
    args.overrides_grid = ([{**overrides, **c} for c in scen_sets] if scen_sets
                           else [overrides] if overrides else None)  # fmt: skip
    args.agent_grid = ([{**agent_overrides, **c} for c in agent_sets] if agent_sets
                       else agent_overrides or None)  # fmt: skip
    problem = output_folder_problem(Path(args.out))
    if problem:
        fail(f"argument --out: {problem}")


def cmd_sweep(args: argparse.Namespace) -> int:
    from dkcf_env.harness.sweep import run_sweep
    from dkcf_env.harness.sweep_store import SweepFolderBusy, SweepFolderConflict

    seeds = range(args.first_seed, args.first_seed + args.seeds)
    scenario = args.world if isinstance(args.world, str) else args.scenario  # preset or path
    try:
        res = run_sweep(seeds, args.variants, args.out, scenario=scenario,
                        seconds=args.seconds, overrides_grid=args.overrides_grid,
                        backend=args.backend, workers=args.workers, address=args.address,
                        agent_overrides=args.agent_grid,
                        trial_timeout=args.trial_timeout, force=args.force)  # fmt: skip
    except (SweepFolderBusy, SweepFolderConflict) as exc:
        print(f"dkcf sweep: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_to_text(res.summary_path.read_text()))
    print(f"{res.n_run} trials run, {res.n_skipped} already done, {len(res.failed)} failed; "
          f"outputs in {res.out_dir}/ (trials.csv, summary.md, box plots)")
    if res.failed:
        from dkcf_env.harness.sweep_store import trial_path

        paths = sorted(str(trial_path(res.out_dir, r["trial_id"])) for r in res.failed)
        print(f"dkcf sweep: {len(res.failed)} of {len(res.records)} trials failed; the error and "
              f"traceback of each are in its trial file:", file=sys.stderr)
        for path in paths[:10]:
            print(f"  {path}", file=sys.stderr)
        if len(paths) > 10:
            print(f"  ... and {len(paths) - 10} more in {res.out_dir / 'trials'}/",
                  file=sys.stderr)  # fmt: skip
        return 1
    return 0


# ------------------------------------------------------------------------------- summarize
def check_summarize(args: argparse.Namespace, fail: Callable[[str], None]) -> None:
    from dkcf_env.harness.sweep_store import TMP_PREFIX, TRIALS_DIR

    folder = Path(args.folder)
    if not folder.is_dir():
        fail(f"argument DIR: {args.folder!r} is not a folder")
    tdir = folder / TRIALS_DIR
    if not tdir.is_dir() or not any(not p.name.startswith(TMP_PREFIX)
                                    for p in tdir.glob("*.json")):  # fmt: skip
        fail(f"argument DIR: {args.folder!r} holds no trial files ({TRIALS_DIR}/*.json)")


_VARIANTS_LINE = re.compile(r"^\d+ finished trials, \d+ failed; variants: (.*)\.$", re.M)


def _summary_order(folder: Path) -> list[str]:
    """The variant order of the folder's ``summary.md`` (a sweep's), or []."""
    try:
        text = (folder / "summary.md").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return []
    if not text.startswith("# Sweep summary\n"):
        return []
    match = _VARIANTS_LINE.search(text)
    return [v.strip() for v in match.group(1).split(",") if v.strip()] if match else []


def cmd_summarize(args: argparse.Namespace) -> int:
    from dkcf_env.harness.sweep_store import SweepFolderBusy, folder_lock, load_records
    from dkcf_env.harness.sweep_summary import assemble
    from dkcf_env.harness.sweep_trials import Trial

    folder = Path(args.folder)
    try:
        with folder_lock(folder):
            records = load_records(folder)
            present = {Trial.from_fields(r["trial"]).variant for r in records.values()}
            first = args.variants or _summary_order(folder)
            order = list(dict.fromkeys(v for v in first if v in present))
            order += sorted(present - set(order))
            records, rows, csv_path, summary_path, plot_paths = assemble(
                folder, None, order, plots=not args.no_plots)
    except SweepFolderBusy as exc:
        print(f"dkcf summarize: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_to_text(summary_path.read_text()))
    failed = sum(r["status"] != "ok" for r in records.values())
    print(f"{len(records)} trial files ({failed} failed): wrote {csv_path}, {summary_path}"
          + (f" and {len(plot_paths)} plot(s)" if plot_paths else ""))
    return 0


# ------------------------------------------------------------------------------- plain text
_ENTITIES = {"&Delta;": "Delta", "&minus;": "-", "&plusmn;": "+/-", "&times;": "x"}
_SEPARATOR_CELL = re.compile(r"^:?-+:?$")


def _plain(text: str) -> str:
    """Markdown inline text as plain text: no entities, emphasis or code marks."""
    for entity, plain in _ENTITIES.items():
        text = text.replace(entity, plain)
    text = html.unescape(text).replace("`", "")
    return re.sub(r"(?<![\w*])\*{1,3}([^*]+?)\*{1,3}(?![\w*])", r"\1", text)


def _table(lines: list[str]) -> list[str]:
    cells = [[_plain(c.strip()) for c in line.strip().strip("|").split("|")] for line in lines]
    right: list[bool] = []
    if len(cells) > 1 and all(_SEPARATOR_CELL.match(c) for c in cells[1]):
        right = [c.endswith(":") and not c.startswith(":") for c in cells[1]]
        cells = [cells[0]] + cells[2:]
    width = max(len(r) for r in cells)
    cells = [r + [""] * (width - len(r)) for r in cells]
    widths = [max(len(r[i]) for r in cells) for i in range(width)]
    right += [False] * (width - len(right))

    def line(row: list[str]) -> str:
        return "  ".join(c.rjust(w) if r else c.ljust(w)
                         for c, w, r in zip(row, widths, right)).rstrip()  # fmt: skip

    return [line(cells[0]), "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]]


def markdown_to_text(markdown: str) -> str:
    """A Markdown summary for the terminal: tables as aligned plain columns (numbers right
    aligned where the Markdown says so), headings underlined, no entities (``&Delta;`` is
    "Delta") or emphasis marks."""
    out: list[str] = []
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("|"):
            j = i
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            out += _table(lines[i:j])
            i = j
            continue
        heading = re.match(r"^(#{1,6})\s+(.*)$", line)
        if heading:
            title = _plain(heading.group(2)).strip()
            out.append(title)
            if len(heading.group(1)) <= 2:
                out.append(("=" if len(heading.group(1)) == 1 else "-") * len(title))
        else:
            out.append(_plain(line))
        i += 1
    return "\n".join(out)
