"""The package structure of docs/ARCHITECTURE.md, checked: the blocks import only downwards,
world modules load no tracking code beyond the numerics, no module imports itself back through
others, the installed packages import no dev-only package, and no module grows past ~600 lines.

Imports are read from the source (every ``import`` / ``from ... import`` of a project module,
at any depth of the file, including function-local ones; ``if TYPE_CHECKING:`` blocks are
annotations, not imports) and, for the world modules, measured
in a fresh interpreter through ``sys.modules``.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dkcf_env", "trackers")
MAX_LINES = 650

#: block -> blocks it may import (besides itself); the order of docs/ARCHITECTURE.md
ALLOWED = {
    "trackers.numerics": set(),
    "trackers.core": {"trackers.numerics"},  # trackers.tracks, trackers.protocol
    "trackers.perception": {"trackers.numerics", "trackers.core"},
    "trackers.fusion": {"trackers.numerics", "trackers.core", "trackers.perception"},
    "trackers.variants": {"trackers.numerics", "trackers.core", "trackers.perception",
                          "trackers.fusion"},
    "dkcf_env.world": {"trackers.numerics"},
    "dkcf_env.harness": {"trackers.numerics", "trackers.core", "trackers.perception",
                         "trackers.fusion", "trackers.variants", "dkcf_env.world"},
    "package": {"trackers.numerics", "trackers.core", "trackers.perception", "trackers.fusion",
                "trackers.variants", "dkcf_env.world", "dkcf_env.harness"},
}
#: packages of the ``dev`` extra only (``ray`` is the optional ``distributed`` extra, imported by
#: the Ray backend alone, when asked for)
DEV_ONLY = ("motmetrics", "stonesoup", "pytest", "hypothesis", "supersuit")


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _block(module: str) -> str:
    parts = module.split(".")
    if module in PACKAGES:
        return "package"
    if parts[0] == "trackers":
        if parts[1] in ("numerics", "perception", "fusion", "variants"):
            return f"trackers.{parts[1]}"
        return "trackers.core"
    return f"dkcf_env.{parts[1]}" if parts[1] in ("world", "harness") else "package"


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:`` (annotations only:
    never imported at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                todo.extend(child.orelse)
                continue
            todo.append(child)


def _imports(path: Path) -> set[str]:
    """Project modules (and top-level packages) ``path`` imports anywhere in its code at run
    time (function-local imports included, ``if TYPE_CHECKING:`` blocks not)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def _foreign_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


GRAPH = {m: _imports(p) - {m} for m, p in MODULES.items()}


def test_blocks_import_only_downwards():
    bad = []
    for module, deps in GRAPH.items():
        block = _block(module)
        for dep in deps:
            if dep in PACKAGES:
                continue  # the package itself (its __init__ is lazy and imports nothing)
            target = _block(dep)
            if target != block and target not in ALLOWED[block]:
                bad.append(f"{module} ({block}) imports {dep} ({target})")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    """No module reaches itself through the modules it imports (package __init__ files are
    lazy and left out: importing a package runs nothing of its modules)."""
    graph = {m: {d for d in deps if d not in PACKAGES} for m, deps in GRAPH.items()}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _block(m) == "dkcf_env.world"))
def test_world_module_loads_no_tracking_code(module):
    code = ("import json, sys, importlib; importlib.import_module(%r); "
            "print(json.dumps(sorted(sys.modules)))" % module)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    loaded = [m for m in json.loads(out) if m.split(".")[0] in PACKAGES]
    allowed = ("dkcf_env", "dkcf_env.world", "trackers", "trackers.numerics")
    bad = [m for m in loaded if not any(m == a or (m.startswith(a + ".") and a not in PACKAGES)
                                        for a in allowed)]
    assert not bad, f"import {module} loads {bad}"


def test_package_imports_are_cheap():
    """``import dkcf_env`` / ``import trackers`` load no submodule (PEP 562 lazy names)."""
    code = ("import json, sys; import dkcf_env, trackers; "
            "print(json.dumps(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('dkcf_env', 'trackers'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert json.loads(out) == ["dkcf_env", "trackers"]
    import dkcf_env
    import trackers

    assert callable(dkcf_env.parallel_env) and callable(trackers.make_agent)
    with pytest.raises(AttributeError):
        dkcf_env.not_a_name  # noqa: B018


def test_installed_packages_import_no_dev_only_dependency():
    bad = {m: sorted(_foreign_imports(p) & set(DEV_ONLY)) for m, p in MODULES.items()}
    assert not {m: v for m, v in bad.items() if v}


def test_no_module_over_the_size_limit():
    sizes = {m: len(p.read_text(encoding="utf-8").splitlines()) for m, p in MODULES.items()}
    assert not {m: n for m, n in sizes.items() if n > MAX_LINES}
