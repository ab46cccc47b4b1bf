"""The warm-up: it compiles what it lists into the on-disk cache (a later process compiles
nothing), says so once, leaves the cache alone when warm, and its list names real kernels."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from dkcf_env.harness.warmup_kernels import KERNELS
from trackers.numerics import warmup

ROOT = Path(__file__).resolve().parents[2]

#: two small kernels: one compiled for recorded argument types, one eager (declared signature)
SMALL = [
    ["trackers.numerics.reductions", "argsort_stable", 0.5,
     ["(Array(float64, 1, 'C', False, aligned=True),)"]],
    ["trackers.perception.static_map", "distance_kernel", 0.6, None],
]


def _python(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


def test_warm_up_fills_the_cache_and_says_so_once(tmp_path):
    """After the warm-up, loading and calling the kernels in a new process is all cache hits,
    and a second warm-up prints nothing and starts no worker."""
    proc = _python(f"""
        import sys
        from trackers.numerics.warmup import warm_up
        print(warm_up("t", kernels={SMALL!r}))
    """, tmp_path)
    assert proc.stdout.split() == ["2"]
    assert proc.stderr.count("compiling the tracking kernels once") == 1, proc.stderr
    assert "compiled 2 of 2 kernels" in proc.stderr
    files = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    assert any(n.startswith("reductions.argsort_stable-") and n.endswith(".nbc") for n in files)
    assert any(n.startswith("static_map.distance_kernel-") for n in files)

    proc = _python(f"""
        import json
        import numpy as np
        from trackers.numerics.warmup import warm_up
        n = warm_up("t", kernels={SMALL!r})
        from trackers.numerics.reductions import argsort_stable
        from trackers.perception.static_map import distance_kernel
        argsort_stable(np.array([3.0, 1.0, 2.0]))
        stats = [(sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values()))
                 for d in (argsort_stable, distance_kernel)]
        print(json.dumps([n, stats]))
    """, tmp_path)
    n, stats = json.loads(proc.stdout)
    assert n == 0 and proc.stderr == ""  # warm: no message, no workers
    assert stats == [[1, 0], [1, 0]]  # every kernel loaded from the cache, none compiled
    # no new cache file for them (importing static_map compiles its other, unlisted kernels)
    ours = ("reductions.argsort_stable-", "static_map.distance_kernel-")
    after = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    assert [n for n in after if n.startswith(ours)] == [n for n in files if n.startswith(ours)]


def test_deferred_eager_kernels_compile_their_declared_signatures_on_demand(tmp_path):
    """In a warm-up worker importing a module compiles nothing; finishing a kernel compiles
    exactly its declared signatures and closes it, as ``numba.njit`` does at import."""
    proc = _python("""
        import json
        from trackers.numerics import jit
        jit.defer_eager_compilation()
        from trackers.perception import static_map
        k = static_map.distance_kernel
        before = len(k.overloads)
        declared = [str(s) for s in k._dkcf_deferred]
        assert jit.finish_eager(k) and not jit.finish_eager(k)
        print(json.dumps([before, len(k.overloads), len(declared), k._can_compile]))
    """, tmp_path)
    assert json.loads(proc.stdout) == [0, 1, 1, False]


def test_the_list_names_real_kernels_and_types(tmp_path):
    """Every entry of KERNELS resolves to a kernel and its argument types parse (a stale list
    would only cost time, but it should not be stale)."""
    entries = [list(e) for job in KERNELS.values() for e in job]
    assert entries
    proc = _python(f"""
        import json
        from trackers.numerics import jit
        jit.defer_eager_compilation()
        from trackers.numerics.warmup import _resolve, _signature
        out = []
        for module, name, _, sigs in {entries!r}:
            d = _resolve(module, name)
            assert hasattr(d, "overloads"), (module, name)
            assert (sigs is None) == hasattr(d, "_dkcf_deferred"), (module, name)
            out += [len(_signature(s)) for s in sigs or ()]
        print(json.dumps(out))
    """, tmp_path)
    assert all(n > 0 for n in json.loads(proc.stdout))


def test_split_balances_longest_first():
    entries = [("m", str(i), c, None) for i, c in enumerate((10.0, 9.0, 3.0, 3.0, 2.0, 1.0))]
    a, b = warmup._split(entries, 2)
    load = sorted(sum(e[2] for e in s) for s in (a, b))
    assert load == [14.0, 14.0]
    assert warmup._split(entries[:1], 2) == [[entries[0]]]
