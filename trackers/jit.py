"""One place for how the per-scan kernels are compiled, cached and rounded.

The agents and the env run several hundred tiny array operations per control period (a
360-beam scan, a handful of tracks, 2x2 and 4x4 matrices). At that size numpy's per-call
overhead, not arithmetic, dominates, so the hot loops are compiled with numba instead.

Settings of :func:`jit`, and why:

* ``cache=True``: compiled machine code is stored on disk (``__pycache__`` beside the module,
  or numba's user-wide cache when that is not writable, or ``NUMBA_CACHE_DIR``) and reused by
  later processes (sweep workers, tests), so only the first run on a machine compiles.
* ``error_model="numpy"``: division by zero gives inf / nan as numpy does, instead of raising
  ``ZeroDivisionError``; callers validate their inputs and check results as before.
* ``fastmath`` stays off: IEEE arithmetic in source order keeps episodes bit-for-bit
  reproducible.
* ``nogil=True``: kernels hold no Python state, so threads may run them side by side.

Cache invalidation. numba checks only the source file of the function it caches, but a
kernel that calls a kernel of another module has that code compiled into it: editing
``dbscan.py`` would leave ``detection.detect_kernel``'s cached copy stale. :func:`jit`
therefore stamps each cached function with the modification times and sizes of its own file
and of every project module that file imports, directly or through others (read from its
``from trackers.x import ...``, ``from trackers import x`` and ``import trackers.x`` lines, and
the same for dkcf_env), so a change anywhere in a kernel's import closure recompiles it, and
nothing else is recompiled.

:func:`fma` is ``a * b + c`` rounded once, for kernels that must round as a BLAS product
with fused multiply-adds did, and as one exact operation on every machine.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

import numba
from numba.core import caching, types
from numba.extending import intrinsic

__all__ = ["fma", "import_closure", "jit"]

_PACKAGES = ("trackers", "dkcf_env")
_IMPORT = re.compile(r"^\s*(?:from\s+(trackers|dkcf_env)\.(\w+)\s+import\b"
                     r"|import\s+(trackers|dkcf_env)\.(\w+))", re.MULTILINE)
# ``from trackers import consensus, weights as w`` (or a parenthesised list): names that are
# modules of the package
_FROM_PACKAGE = re.compile(r"^\s*from\s+(trackers|dkcf_env)\s+import\s+"
                           r"(\([^)]*\)|[^\n]*)", re.MULTILINE)


def _module_file(root: Path, package: str, module: str) -> Path | None:
    """The source of ``package.module`` under ``root`` (the folder holding the packages)."""
    for candidate in (root / package / f"{module}.py", root / package / module / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


@functools.lru_cache(maxsize=512)
def _direct_imports(path: Path, mtime_ns: int, size: int) -> tuple[Path, ...]:
    """Project modules ``path`` imports (memoised per file version)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return ()
    root = path.parent.parent
    out = []
    named = []
    for m in _IMPORT.finditer(text):
        named.append((m.group(1), m.group(2)) if m.group(1) else (m.group(3), m.group(4)))
    for m in _FROM_PACKAGE.finditer(text):
        for item in m.group(2).strip("()").split("#")[0].split(","):
            name = item.split(" as ")[0].strip()
            if name.isidentifier():
                named.append((m.group(1), name))
    for package, module in named:
        found = _module_file(root, package, module)
        if found is not None:
            out.append(found.resolve())
    return tuple(out)


def import_closure(py_file: str | os.PathLike) -> list[Path]:
    """``py_file`` and every project module (trackers.*, dkcf_env.*) it imports at any depth,
    found beside it on disk; sorted, each once. Imports of other packages are ignored."""
    seen: set[Path] = set()
    todo = [Path(py_file).resolve()]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        try:
            st = path.stat()
        except OSError:
            continue
        todo.extend(_direct_imports(path, st.st_mtime_ns, st.st_size))
    return sorted(seen)


def _closure_stamp(py_file: str) -> tuple:
    """(path, mtime, size) of every file in ``py_file``'s import closure."""
    out = []
    for path in import_closure(py_file):
        try:
            st = path.stat()
        except OSError:
            continue
        out.append((str(path), st.st_mtime, st.st_size))
    return tuple(out)


class _ClosureStamp:
    """Mixin for numba's cache locators: the source stamp covers the import closure."""

    def get_source_stamp(self):
        return _closure_stamp(self._py_file)

    @classmethod
    def from_function(cls, py_func, py_file):
        if Path(py_file).resolve().parent.name not in _PACKAGES:
            return None  # not ours: numba's own locators handle it
        return super().from_function(py_func, py_file)


def _stamped(base: type) -> type:
    return type(f"Closure{base.__name__}", (_ClosureStamp, base), {})


_LOCATORS = tuple(_stamped(b) for b in (caching.UserProvidedCacheLocator,
                                        caching.InTreeCacheLocator,
                                        caching.UserWideCacheLocator))


def _install_locators() -> None:
    """Put the closure-stamped locators ahead of numba's own (once per process). They answer
    only for files of this project's packages, so other packages' caching is unchanged."""
    current = caching.CacheImpl._locator_classes
    names = {c.__name__ for c in current}
    if all(c.__name__ in names for c in _LOCATORS):
        return
    caching.CacheImpl._locator_classes = [*_LOCATORS, *current]


_install_locators()


def jit(func=None, **options):
    """``numba.njit`` with the project's settings; use as ``@jit`` or ``@jit(inline=...)``."""
    settings = {"cache": True, "error_model": "numpy", "fastmath": False, "nogil": True}
    settings.update(options)
    if func is None:
        return numba.njit(**settings)
    return numba.njit(**settings)(func)


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` with one rounding (LLVM's ``llvm.fma``; float64, compiled code only)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen
