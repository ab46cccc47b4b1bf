"""The extension points of the ``dkcf`` command line (see :mod:`dkcf_env.harness.cli`):
``--scenario`` as a preset or a TOML file, ``--variants-file``, ``--agent`` and the listings
``dkcf scenarios [show NAME]`` and ``dkcf variants``; the checks here run in
:func:`~dkcf_env.harness.cli.parse_args`, before any work starts."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

#: What checking a user's value may raise: reported as one line naming the flag, exit 2.
INPUT_ERRORS = (ValueError, TypeError, KeyError, IndexError)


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


def parse_value(raw: str) -> object:
    """An override value: JSON when it parses (numbers, true/false, null, lists), else the
    text itself."""
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, RecursionError):
        return raw


def _check_variant_names(names: Sequence[str], flag: str, fail) -> None:
    from trackers.variants import variant_names

    known = variant_names()
    unknown = [v for v in names if v not in known]
    if unknown:
        fail(f"argument {flag}: unknown variant(s) {', '.join(map(repr, unknown))} in "
             f"{','.join(names)!r}; known: {', '.join(known)}")


#: Variants files already loaded by this process: (resolved path, content) -> their names, so
#: that parsing the same arguments twice (tests, fuzzing) does not register them twice.
_LOADED_FILES: dict[tuple[str, bytes], list[str]] = {}


def load_variants_files(paths: Sequence[str]) -> list[str]:
    """Register the variants of each TOML file (:func:`trackers.variants.load_variants_file`)
    unless this process already did (same file, same content); their names. ValueError
    naming the file."""
    from trackers.variants import VARIANTS, load_variants_file

    names: list[str] = []
    for path in paths:
        try:
            key = (str(Path(path).resolve()), Path(path).read_bytes())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: cannot read the variants file: "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
        done = _LOADED_FILES.get(key)
        if done is None or not all(n in VARIANTS for n in done):
            done = _LOADED_FILES[key] = load_variants_file(path)
        names += done
    return names


def output_folder_problem(path: Path) -> str | None:
    """Why ``path`` cannot become an output folder (it, or the first of its parents that
    exists, is not a folder), or None: checked before any work starts."""
    for p in (path, *path.parents):
        if p.exists():
            return None if p.is_dir() else f"{str(p)!r} exists and is not a folder"
    return None


def register_agent_variants(variants: Sequence[str], spec: str, scenario) -> list[str]:
    """Register, for each of ``variants``, the variant with its parts and the agent factory
    ``spec`` instead of its own, named as ``run_episode(agent_factory=...)`` names it
    (:func:`trackers.variants.with_factory`: ``<variant>+module.qualname`` of the factory
    object); their names. Each is built once
    for the first robot of ``scenario`` (a :class:`Scenario`) first, so a factory that does
    not take the variant's parts fails here. ValueError naming the factory."""
    import dataclasses

    from dkcf_env.world.lidar import beam_angles
    from trackers.variants import (
        VARIANTS,
        import_factory,
        make_agent,
        register_variant,
        with_factory,
    )

    factory = import_factory(spec, "--agent")
    robot = scenario.robots[0]
    names = []
    for variant in variants:
        base = VARIANTS[variant]
        cfg, label = with_factory(variant, factory)
        cfg = dataclasses.replace(cfg, description=f"{base.description} (agent {spec})")
        try:
            make_agent(cfg, robot.name, beam_angles=beam_angles(robot.lidar),
                       range_max=robot.lidar.range_max, team=scenario.agents)
        except Exception as exc:  # noqa: BLE001 (whatever the factory raises, said in one line)
            raise ValueError(f"factory {spec!r} cannot build an agent with the parts of variant "
                             f"{variant!r}: {type(exc).__name__}: {exc}") from None
        names.append(register_variant(label, cfg, replace=True).name)
    return names


def resolve_scenario(text: str):
    """``(label, scenario)`` of a ``--scenario`` value: a preset name as is, or a TOML file
    read (:meth:`Scenario.from_toml`) and labelled by its stem. ValueError otherwise."""
    from dkcf_env.world.scenario import PRESETS, Scenario

    if text in PRESETS:
        return text, text
    path = Path(text)
    try:
        is_file = path.is_file()
    except (OSError, ValueError):
        is_file = False
    if not (is_file or path.suffix.lower() == ".toml"):
        raise ValueError(f"unknown scenario {text!r}: give a preset ({', '.join(PRESETS)}) or a "
                         f"scenario .toml file")
    if not is_file:
        raise ValueError(f"no scenario file {text!r}")
    try:
        scenario = Scenario.from_toml(path)
    except OSError as exc:
        raise ValueError(f"cannot read {text!r}: {exc.strerror or exc}") from None
    except INPUT_ERRORS as exc:
        message = str(exc)
        raise ValueError(message if str(path) in message else f"{text}: {message}") from None
    stem = path.stem if path.stem not in ("", ".", "..") else "scenario"
    return stem, scenario


def check_extensions(args: argparse.Namespace, fail) -> None:
    """``--variants-file`` (loaded), ``--scenario`` (resolved: ``args.world`` is the preset name
    or the Scenario, ``args.scenario_label`` its label), the variant names and ``--agent``
    (``args.variants`` / ``args.variant`` then name the derived variants)."""
    from dkcf_env.harness.rollout import make_scenario

    try:
        load_variants_files(args.variants_file or [])
    except ValueError as exc:
        fail(f"argument --variants-file: {exc}")
    try:
        args.scenario_label, args.world = resolve_scenario(args.scenario)
    except INPUT_ERRORS as exc:
        fail(f"argument --scenario: {exc}")
    if hasattr(args, "variants"):
        _check_variant_names(args.variants, "--variants", fail)
    else:
        _check_variant_names([args.variant], "--variant", fail)
    if args.agent is not None:
        variants = args.variants if hasattr(args, "variants") else [args.variant]
        try:
            derived = register_agent_variants(variants, args.agent, make_scenario(args.world))
        except ValueError as exc:
            fail(f"argument --agent: {exc}")
        if hasattr(args, "variants"):
            args.variants = derived
        else:
            args.variant = derived[0]


def check_listing(args: argparse.Namespace, fail) -> None:
    """``dkcf scenarios [show NAME]`` and ``dkcf variants``: the name, the variants files."""
    if args.command == "variants":
        try:
            load_variants_files(args.variants_file or [])
        except ValueError as exc:
            fail(f"argument --variants-file: {exc}")
        return
    if args.action is None and args.name is not None:
        fail(f"unexpected argument {args.name!r} (did you mean 'dkcf scenarios show "
             f"{args.name}'?)")
    if args.action == "show":
        if args.name is None:
            fail("argument name: 'dkcf scenarios show' needs a preset or a .toml file")
        try:
            args.scenario_label, args.world = resolve_scenario(args.name)
        except INPUT_ERRORS as exc:
            fail(f"argument name: {exc}")


# ------------------------------------------------------------------------------- listings
def _stripped(table: str) -> str:
    return "\n".join(line.rstrip() for line in table.splitlines())


def _first_paragraph(doc: str | None) -> str:
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def cmd_scenarios(args: argparse.Namespace) -> int:
    from dkcf_env.world.scenario import PRESETS

    if args.action == "show":
        from dkcf_env.harness.rollout import make_scenario

        print(make_scenario(args.world).to_toml(), end="")
        return 0
    rows = []
    for name, factory in PRESETS.items():
        sc = factory()
        rows.append({"scenario": name, "robots": len(sc.robots), "objects": len(sc.objects),
                     "seconds": f"{sc.seconds:g}", "description": _first_paragraph(
                         factory.__doc__)})  # fmt: skip
    print(_stripped(format_table(rows, ("scenario", "robots", "objects", "seconds",
                                        "description"))))  # fmt: skip
    print("\n'dkcf scenarios show NAME' prints one as TOML; --scenario takes a preset or a "
          "TOML file (base = \"paper\" starts from a preset)")
    return 0


def cmd_variants(args: argparse.Namespace) -> int:
    from trackers.variants import BUILTIN_VARIANTS, VARIANTS

    rows = [{"variant": name, "agent": getattr(cfg.factory, "__qualname__", repr(cfg.factory)),
             "kind": "built-in" if name in BUILTIN_VARIANTS else "user",
             "description": cfg.description} for name, cfg in VARIANTS.items()]  # fmt: skip
    print(_stripped(format_table(rows, ("variant", "kind", "agent", "description"))))
    return 0
