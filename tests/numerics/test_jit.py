"""The compile settings shared by every kernel: the exact fused multiply-add and the cache stamp
that covers a kernel's whole import closure (so editing a module recompiles the kernels that
have its code compiled into them)."""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from trackers.numerics import jit as jit_module
from trackers.numerics.jit import fma, import_closure, jit
from trackers.perception import detection


def test_fma_is_fused():
    """(1 + e)(1 - e) - 1 = -e^2 exactly with one rounding; unfused it rounds to 0."""
    fused = jit(lambda a, b, c: fma(a, b, c))
    e = 2.0**-30
    assert fused(1.0 + e, 1.0 - e, -1.0) == -(e * e)
    rng = np.random.default_rng(7)
    for a, b, c in rng.normal(size=(200, 3)):
        assert fused(a, b, c) == float(Fraction(a) * Fraction(b) + Fraction(c))


def _write(root: Path, rel: str, text: str) -> Path:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_import_closure_follows_project_imports_at_any_depth(tmp_path):
    a = _write(tmp_path, "trackers/a.py", "import numpy as np\nfrom trackers.b import g\n"
               "from trackers import d, e as ee  # modules of the package\n"
               "from trackers import (\n    f,\n    not_a_module,\n)\n")
    d = _write(tmp_path, "trackers/d.py", "")
    e = _write(tmp_path, "trackers/e.py", "")
    f = _write(tmp_path, "trackers/f.py", "")
    b = _write(tmp_path, "trackers/b.py", "from dkcf_env.c import h  # noqa\nimport os\n")
    c = _write(tmp_path, "dkcf_env/c.py", "import trackers.a\n")  # a cycle back to a
    _write(tmp_path, "trackers/unrelated.py", "x = 1\n")
    _write(tmp_path, "trackers/missing_ok.py", "from trackers.does_not_exist import y\n")
    assert import_closure(a) == sorted(p.resolve() for p in (a, b, c, d, e, f))
    assert import_closure(tmp_path / "trackers/missing_ok.py") == [
        (tmp_path / "trackers/missing_ok.py").resolve()]


def test_import_closure_follows_subpackages(tmp_path):
    """Dotted paths of any depth, modules named through their package, comma lists of plain
    imports; package ``__init__`` files hold no kernels and are not followed."""
    a = _write(tmp_path, "trackers/fusion/a.py",
               "from trackers.numerics.jit import jit\n"
               "from trackers.perception import kalman, tracker as tr\n"
               "import os, dkcf_env.world.lidar as lidar\n")
    _write(tmp_path, "trackers/__init__.py", "from trackers.unrelated import x\n")
    _write(tmp_path, "trackers/perception/__init__.py", "")
    jit_file = _write(tmp_path, "trackers/numerics/jit.py", "")
    kalman = _write(tmp_path, "trackers/perception/kalman.py", "")
    tracker = _write(tmp_path, "trackers/perception/tracker.py", "")
    lidar = _write(tmp_path, "dkcf_env/world/lidar.py", "")
    _write(tmp_path, "trackers/unrelated.py", "")
    assert import_closure(a) == sorted(p.resolve() for p in (a, jit_file, kalman, tracker, lidar))


def test_stamp_changes_when_any_file_of_the_closure_changes(tmp_path):
    a = _write(tmp_path, "trackers/a.py", "from trackers.b import g\n")
    b = _write(tmp_path, "trackers/b.py", "def g():\n    return 1\n")
    other = _write(tmp_path, "trackers/other.py", "z = 0\n")
    before = jit_module._closure_stamp(str(a))
    st = other.stat()
    os.utime(other, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert jit_module._closure_stamp(str(a)) == before  # not imported: no recompile
    st = b.stat()
    os.utime(b, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert jit_module._closure_stamp(str(a)) != before  # a dependency changed: recompile


def test_real_kernel_modules_stamp_their_dependencies():
    """detect_kernel compiles DBSCAN and the static-map filter into itself."""
    names = {p.name for p in import_closure(detection.__file__)}
    assert {"detection.py", "dbscan.py", "static_map.py", "jit.py"} <= names
    assert not [p for p in import_closure(detection.__file__) if p.parent.name == "fusion"]
    from trackers.fusion import agent as fusion

    assert {"consensus.py", "weights.py"} <= {p.name for p in import_closure(fusion.__file__)}


def test_project_locators_answer_only_for_project_files():
    from numba.core import caching

    assert caching.CacheImpl._locator_classes[:3] == list(jit_module._LOCATORS)
    loc = jit_module._LOCATORS[1]  # in-tree
    assert loc.from_function(detection.detect, detection.__file__) is not None
    assert loc.from_function(np.linalg.norm, np.linalg.__file__) is None


def _save_keys(args):
    """Save ``keys`` one by one into one cache file (a concurrent-writer test's process)."""
    path, keys = args
    cache = jit_module._LockedIndexDataCacheFile(path, "k", ("stamp",))
    for key in keys:
        cache.save(key, (key, "x" * 2000))


def test_concurrent_saves_of_different_signatures_keep_each_its_own_data(tmp_path):
    """numba names a new data file after the index it read, so two unlocked processes saving
    different keys at once can both write ``k.1.nbc``; locked, every key keeps its own data."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_save_keys, [(str(tmp_path), [f"a{i}" for i in range(40)]),
                              (str(tmp_path), [f"b{i}" for i in range(40)])])
    cache = jit_module._LockedIndexDataCacheFile(str(tmp_path), "k", ("stamp",))
    for key in [f"a{i}" for i in range(40)] + [f"b{i}" for i in range(40)]:
        assert cache.load(key) == (key, "x" * 2000)
    assert not list(tmp_path.glob("*.tmp.*"))


def test_eager_signatures_compile_at_decoration_and_close_the_kernel():
    from numba import types

    k = jit(signature_or_function=types.float64(types.float64))(lambda x: x + 1.0)
    assert len(k.overloads) == 1 and not k._can_compile
    assert k(1) == 2.0
    assert type(k._cache._cache_file) is jit_module._LockedIndexDataCacheFile
