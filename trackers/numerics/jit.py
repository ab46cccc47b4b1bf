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
``from trackers.x.y import ...``, ``from trackers.x import y`` and ``import trackers.x.y``
lines, and the same for dkcf_env; package ``__init__`` files are not followed: they hold no
kernel code), so a change anywhere in a kernel's import closure recompiles it, and
nothing else is recompiled.

Processes compiling at once (sweep workers, :mod:`trackers.numerics.warmup`). numba writes each
cache file atomically (a temporary file, then ``os.replace``), but it updates a function's index
by read-modify-write and names a new data file after the index it read, so two processes
saving different signatures of one function at once may both write ``<name>.1.nbc`` and leave
an index entry pointing at the other signature's code. :func:`jit` therefore saves under an
exclusive ``flock`` of ``<index>.lock`` (where ``fcntl`` exists), and writes the data file before
the index entry that names it, so a reader never follows an entry to missing or foreign code.

Eager signatures (``@jit(signature_or_function=...)``) compile when the module is imported. In
a warm-up worker (:func:`defer_eager_compilation`) they compile on first use instead, exactly as
declared (the same cache entries), so a worker importing a module compiles only what it is
asked for.

:func:`fma` is ``a * b + c`` rounded once, for kernels that must round as a BLAS product
with fused multiply-adds did, and as one exact operation on every machine.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: numba's own (unlocked) saving
    fcntl = None

import numba
from numba.core import caching, types
from numba.extending import intrinsic

__all__ = ["defer_eager_compilation", "fma", "import_closure", "jit"]

_PACKAGES = ("trackers", "dkcf_env")
_DOTTED = r"((?:trackers|dkcf_env)(?:\.\w+)*)"
# ``from trackers.fusion.consensus import ...``, ``from trackers.fusion import consensus, weights
# as w`` (or a parenthesised list; names that are modules of the package count too)
_FROM = re.compile(r"^\s*from\s+" + _DOTTED + r"\s+import\s+(\([^)]*\)|[^\n]*)", re.MULTILINE)
# ``import trackers.fusion.consensus`` (``as`` names and comma lists too)
_IMPORT = re.compile(r"^\s*import\s+([^\n]*)", re.MULTILINE)


def _project_root(path: Path) -> Path | None:
    """The folder holding the project's top-level packages, for a file inside one of them
    (``root/trackers/fusion/agent.py`` -> ``root``); None for any other file."""
    for parent in path.parents:
        if parent.name in _PACKAGES:
            return parent.parent
    return None


def _module_file(root: Path, dotted: str) -> Path | None:
    """The source of module ``dotted`` (``trackers.fusion.consensus``) under ``root``."""
    base = root.joinpath(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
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
    root = _project_root(path)
    if root is None:
        return ()
    named = []
    for m in _FROM.finditer(text):
        named.append(m.group(1))
        for item in m.group(2).strip("()").split("#")[0].split(","):
            name = item.split(" as ")[0].strip()
            if name.isidentifier():
                named.append(f"{m.group(1)}.{name}")  # a module of the package, if it is one
    for m in _IMPORT.finditer(text):
        for item in m.group(1).split("#")[0].split(","):
            name = item.split(" as ")[0].strip()
            if name.split(".")[0] in _PACKAGES:
                named.append(name)
    out = []
    for dotted in named:
        found = _module_file(root, dotted)
        if found is not None and found.name != "__init__.py":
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
        if _project_root(Path(py_file).resolve()) is None:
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


class _LockedIndexDataCacheFile(caching.IndexDataCacheFile):
    """numba's index + data files, saved under an exclusive lock of the index, data first."""

    @contextlib.contextmanager
    def _locked(self):
        if fcntl is None:
            yield
            return
        os.makedirs(self._cache_path, exist_ok=True)
        with open(self._index_path + ".lock", "a+b") as lock:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock.fileno(), fcntl.LOCK_UN)

    def save(self, key, data):
        with self._locked():
            overloads = self._load_index()
            data_name = overloads.get(key)
            if data_name is None:
                existing = set(overloads.values())
                number = 1
                while self._data_name(number) in existing:
                    number += 1
                data_name = self._data_name(number)
            self._save_data(data_name, data)
            if overloads.get(key) != data_name:
                overloads[key] = data_name
                self._save_index(overloads)


_DEFER_EAGER = False


def defer_eager_compilation() -> None:
    """From now on in this process, a kernel declared with ``signature_or_function`` compiles
    its declared signatures when it is first compiled or called from compiled code, not when its
    module is imported (for warm-up workers: importing a module then compiles nothing)."""
    global _DEFER_EAGER
    _DEFER_EAGER = True


def finish_eager(disp) -> bool:
    """Compile a deferred kernel's declared signatures and close it to others, as ``numba.njit``
    does at import; True if ``disp`` was deferred and is now finished."""
    sigs = disp.__dict__.pop("_dkcf_deferred", None)
    if sigs is None:
        return False
    disp.__dict__.pop("get_call_template", None)
    from numba.core import typeinfer

    with typeinfer.register_dispatcher(disp):
        for sig in sigs:
            disp.compile(sig)
        disp.disable_compile()
    return True


def _deferred(disp, sigs):
    disp._dkcf_deferred = list(sigs) if isinstance(sigs, (list, tuple)) else [sigs]

    def get_call_template(args, kws):  # typed from compiled code: finish first, as at import
        finish_eager(disp)
        return type(disp).get_call_template(disp, args, kws)

    disp.get_call_template = get_call_template
    return disp


def _compiler(settings):
    """The decorator: ``numba.njit`` without the eager signatures, the locked cache file, then
    the declared signatures compiled and the kernel closed to others (what ``numba.njit`` does
    with them), now or, deferred, on first use."""
    settings = dict(settings)
    sigs = settings.pop("signature_or_function", None)

    def compile_(func):
        disp = numba.njit(**settings)(func)
        cache_file = getattr(getattr(disp, "_cache", None), "_cache_file", None)
        if type(cache_file) is caching.IndexDataCacheFile:
            cache_file.__class__ = _LockedIndexDataCacheFile
        if sigs is None:
            return disp
        _deferred(disp, sigs)
        if not _DEFER_EAGER:
            finish_eager(disp)
        return disp

    return compile_


def jit(func=None, **options):
    """``numba.njit`` with the project's settings; use as ``@jit`` or ``@jit(inline=...)``."""
    settings = {"cache": True, "error_model": "numpy", "fastmath": False, "nogil": True}
    settings.update(options)
    if func is None:
        return _compiler(settings)
    return _compiler(settings)(func)


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` with one rounding (LLVM's ``llvm.fma``; float64, compiled code only)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen
