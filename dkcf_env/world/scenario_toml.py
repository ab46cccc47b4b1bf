"""The TOML form of a :class:`~dkcf_env.world.scenario.Scenario`: a complete, commented document
that :meth:`Scenario.from_toml <dkcf_env.world.scenario.Scenario.from_toml>` reads back to an
equal scenario (``Scenario.to_toml`` calls :func:`scenario_to_toml`).

Written without a TOML-writing dependency (``tomllib`` only reads). Every field is written, in
the order of its dataclass, with a comment above it taken from the dataclass docstring (an
``Attributes:`` entry or the docstring under the field, see :func:`field_docs`). Floats are
written with ``repr`` so they round-trip exactly (``inf`` and ``-inf`` are TOML floats too),
tuples become arrays, nested dataclasses tables and tuples of dataclasses arrays of tables; an
empty tuple of dataclasses is written as ``key = []`` so that no field is left implicit.
The localization of a robot is always written as a full table of fields, never as a preset name.

This module imports the scenario's parts but not :mod:`dkcf_env.world.scenario` (which imports
it); the scenario itself is passed in.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import itertools
import math
import re
import textwrap
import typing
from typing import Any

__all__ = ["field_docs", "scenario_to_toml"]

#: Longest line of a comment (characters, "# " included).
_WIDTH = 96
#: Documentation of fields whose dataclass documents them only in its prose (class name ->
#: field -> text), merged under the docstrings' own entries.
_SUPPLEMENT = {
    "FixRegion": {
        bound: f"{label} bound of the region in m (world frame); -inf / inf allowed. Inside "
               f"when xmin <= x < xmax and ymin <= y < ymax."
        for bound, label in (("xmin", "Lower x"), ("ymin", "Lower y"), ("xmax", "Upper x"),
                             ("ymax", "Upper y"))
    },
}
_LOCALIZATION_NOTE = ('May also be written as localization = "accurate" or "drifting" (the '
                      'presets), or as this table with preset = "drifting" plus the fields '
                      'to change.')


# ---------------------------------------------------------------------------- field docs
def _plain(text: str) -> str:
    """Docstring markup to plain text: ``:role:`x``` -> x, double back quotes -> none, one
    line."""
    text = re.sub(r":[a-z]+:`~?([^`]*)`", r"\1", text)
    text = text.replace("``", "")
    return " ".join(text.split())


def _attributes_section(doc: str) -> dict[str, str]:
    """The ``Attributes:`` entries of a Google-style docstring (``a, b: text`` names both)."""
    out: dict[str, str] = {}
    lines = inspect.cleandoc(doc).splitlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.strip() == "Attributes:")
    except StopIteration:
        return out
    names: list[str] = []
    for line in lines[start + 1:]:
        if line.strip() and not line.startswith(" "):
            break  # the next paragraph of the docstring
        m = re.match(r"^ {4}([A-Za-z_][\w, ]*):\s(.*)$", line)
        if m:
            names = [n.strip() for n in m.group(1).split(",")]
            for n in names:
                out[n] = m.group(2)
        elif line.strip() and names:
            for n in names:
                out[n] += " " + line.strip()
    return out


def _attribute_docstrings(cls: type) -> dict[str, str]:
    """The string literals right under the fields of ``cls`` (attribute docstrings)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):  # pragma: no cover - no source (frozen install)
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out = {}
    for node, nxt in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            out[node.target.id] = nxt.value.value
    return out


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its documentation (plain text, one line) for dataclass ``cls``, in field
    order; a field without documentation maps to "" (a fresh dict on every call)."""
    return dict(_field_docs(cls))


@functools.cache
def _field_docs(cls: type) -> dict[str, str]:
    found = dict(_SUPPLEMENT.get(cls.__name__, {}))
    found.update(_attributes_section(cls.__doc__ or ""))
    found.update(_attribute_docstrings(cls))
    return {f.name: _plain(found.get(f.name, "")) for f in dataclasses.fields(cls) if f.init}


def _summary(cls: type) -> str:
    """The first paragraph of the class docstring, one line."""
    doc = inspect.cleandoc(cls.__doc__ or cls.__name__)
    return _plain(doc.split("\n\n")[0])


# ---------------------------------------------------------------------------- values
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
            "\r": "\\r"}


def _string(s: str) -> str:
    """A TOML basic string."""
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _scalar(hint: Any, value: Any, path: str) -> str:
    if hint is float:
        v = float(value)
        if math.isnan(v):
            raise ValueError(f"{path} is NaN, which no scenario field accepts")
        return repr(v)  # shortest exact form; 'inf' / '-inf' are TOML floats
    if hint is int:
        return str(int(value))
    if hint is str:
        return _string(value)
    if hint is bool:
        return "true" if value else "false"
    raise TypeError(f"{path}: no TOML form for the field type {hint!r}")


def _value(hint: Any, value: Any, path: str) -> str:
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        hints = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        return "[" + ", ".join(_scalar(h, v, f"{path}[{i}]")
                               for i, (h, v) in enumerate(zip(hints, value))) + "]"
    return _scalar(hint, value, path)


def _is_dataclass_type(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _item_type(hint: Any) -> type | None:
    """X for a ``tuple[X, ...]`` hint whose X is a dataclass, else None."""
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis and _is_dataclass_type(args[0]):
            return args[0]
    return None


# ---------------------------------------------------------------------------- the document
def _comment(text: str, out: list[str]) -> None:
    if text:
        out.extend(textwrap.wrap(text, _WIDTH, initial_indent="# ", subsequent_indent="# ",
                                 break_on_hyphens=False, break_long_words=False))


def _table(obj: Any, header: str | None, out: list[str], note: str = "") -> None:
    """Write dataclass ``obj``: its header (``[a.b]`` / ``[[a.b]]``, None at top level), the
    scalar and array fields, then its nested tables in field order."""
    cls = type(obj)
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    prefix = "" if header is None else header.strip("[]") + "."
    if header is not None:
        out.append("")
        _comment(f"{cls.__name__}: {_summary(cls)}", out)
        _comment(note, out)
        out.append(header)
    nested = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        hint, value = hints[f.name], getattr(obj, f.name)
        item = _item_type(hint)
        if _is_dataclass_type(hint) or (item is not None and value):
            nested.append((f.name, hint, value, item))
            continue
        _comment(docs[f.name], out)
        text = "[]" if item is not None else _value(hint, value, prefix + f.name)
        out.append(f"{f.name} = {text}")
    for name, hint, value, item in nested:
        note = _LOCALIZATION_NOTE if name == "localization" else ""
        if item is None:
            _table(value, f"[{prefix}{name}]", out, note=f"{docs[name]} {note}".strip())
        else:
            for element in value:
                _table(element, f"[[{prefix}{name}]]", out, note=docs[name])


def scenario_to_toml(scenario: Any) -> str:
    """The scenario as a complete, commented TOML document (see the module docstring)."""
    out = [
        f"# dkcf-env scenario {scenario.name!r}: load it with Scenario.from_toml(path).",
        "# Units: m, rad, s of simulated time; the arena is centred on the world origin, x east,",
        "# y north, z up. Every field is listed; a field left out takes its default, and",
        '# base = "<preset>" with an [overrides] table of dotted paths is also accepted',
        "# (docs/scenario_format.md).",
        "",
    ]
    _table(scenario, None, out)
    return "\n".join(out) + "\n"
