"""Cold start: the first ``dkcf run`` on a machine, compiling every kernel, against a warm one.

:func:`cold_vs_warm` times the ``dkcf run`` job (the paper scenario, one 120 s episode of each
paper variant, seed 0) in a fresh interpreter with an empty numba cache (a new temporary
``NUMBA_CACHE_DIR``, which numba and :mod:`trackers.numerics.jit` prefer to the ``__pycache__``
folders of the checkout, so nothing cached there is used), three ways: cold without the
warm-up (every kernel compiles in the one process, on first call), cold with
:func:`trackers.numerics.warmup.warm_up` first (as ``dkcf run`` does), and warm (the same
cache again). Interpreter start and imports are charged to each.

``python scripts/benchmarks/cold_start.py --record`` rewrites
``dkcf_env/harness/warmup_kernels.py`` from a cold run of the job: every kernel called from
Python, its argument types and its compile seconds (run it after changing which kernels the
job calls or their argument types; a stale list only costs time).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["cold_vs_warm", "record"]

ROOT = Path(__file__).resolve().parents[2]
JOB = ("from dkcf_env.harness.rollout import run_variants; "
       "run_variants('paper', ('local', 'dkcf', 'dkcf-adaptive'), 0, seconds={seconds})")
WARM = ("from trackers.numerics.warmup import warm_up; "
        "from dkcf_env.harness.warmup_kernels import KERNELS; "
        "warm_up('run', kernels=KERNELS['run']); ")


def _time(code: str, cache: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def cold_vs_warm(rounds: int = 1, seconds: float = 120.0, baseline: bool = True,
                 verbose: bool = True) -> dict[str, float]:
    """Wall seconds of the ``dkcf run`` job cold (empty cache) and warm, in fresh interpreters.

    Args:
        rounds: repetitions of each measurement (each cold one in a new empty cache).
        seconds: simulated length of each episode (120: ``dkcf run``'s).
        baseline: also time the cold job without the warm-up.
        verbose: print the summary lines.

    Returns:
        dict with ``cold_s`` (cold with the warm-up, mean), ``cold_no_warmup_s`` (when
        ``baseline``), ``warm_s`` (mean), ``ratio`` (cold / warm) and ``*_all`` lists of every
        round.
    """
    job = JOB.format(seconds=seconds)
    out: dict[str, list[float]] = {"cold_s": [], "warm_s": []}
    if baseline:
        out["cold_no_warmup_s"] = []
    for _ in range(rounds):
        if baseline:
            with tempfile.TemporaryDirectory(prefix="dkcf-cold-") as cache:
                out["cold_no_warmup_s"].append(_time(job, cache))
        with tempfile.TemporaryDirectory(prefix="dkcf-cold-") as cache:
            out["cold_s"].append(_time(WARM + job, cache))
            out["warm_s"].append(_time(WARM + job, cache))
    res: dict[str, float] = {k: statistics.mean(v) for k, v in out.items()}
    res.update({f"{k}_all": v for k, v in out.items()})  # type: ignore[misc]
    res["ratio"] = res["cold_s"] / res["warm_s"]
    if verbose:
        def fmt(key):
            vals = out[key]
            spread = f" (runs {', '.join(f'{v:.1f}' for v in vals)})" if len(vals) > 1 else ""
            return f"{res[key]:.1f} s{spread}"

        print(f"dkcf run job ({seconds:g} s episodes x 3 variants), fresh interpreter each, "
              f"{os.cpu_count()} cores:")
        if baseline:
            print(f"  cold, no warm-up     {fmt('cold_no_warmup_s')}")
        print(f"  cold, warm-up        {fmt('cold_s')}")
        print(f"  warm                 {fmt('warm_s')}")
        print(f"  cold / warm          {res['ratio']:.1f}x")
    return res


_PROBE = r"""
import gc, json, sys, time
from numba.core import event as ev
from numba.core.registry import CPUDispatcher
depth = [0]; cost = {}
class L(ev.Listener):
    def on_start(self, e):
        if depth[0] == 0: self.t = time.perf_counter()
        depth[0] += 1
    def on_end(self, e):
        depth[0] -= 1
        if depth[0] == 0:
            f = e.data['dispatcher'].py_func
            key = (f.__module__, f.__qualname__)
            cost[key] = cost.get(key, 0.0) + time.perf_counter() - self.t
ev.register('numba:compile', L())
exec(sys.argv[1])
from numba.core import types
names = {k: v for k, v in vars(types).items() if not k.startswith('_')}
names['bool'] = types.boolean
out = []
for d in gc.get_objects():
    if not isinstance(d, CPUDispatcher) or not d.overloads:
        continue
    f = d.py_func
    if not f.__module__.split('.')[0] in ('trackers', 'dkcf_env'):
        continue
    key = (f.__module__, f.__qualname__)
    if hasattr(d, '_dkcf_deferred') or not d._can_compile:
        sigs = None  # declared signatures: the warm-up compiles those
    else:
        sigs = []
        for s in d.overloads:
            try:
                ok = eval(repr(s), {'__builtins__': {}}, names) == s
            except Exception:
                ok = False
            if ok:
                sigs.append(repr(s))
        sigs.sort()
    out.append([key[0], key[1], round(cost.get(key, 0.0), 2), sigs])
print('RESULT' + json.dumps(sorted(out)))
"""


def record(seconds: float = 120.0, out: Path | None = None) -> Path:
    """Rewrite ``dkcf_env/harness/warmup_kernels.py`` from a cold run of the job; its path."""
    runs = []
    with tempfile.TemporaryDirectory(prefix="dkcf-record-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):  # cold: what compiling costs; warm: what is called from Python
            proc = subprocess.run([sys.executable, "-c", _PROBE, JOB.format(seconds=seconds)],
                                  cwd=ROOT, env=env, capture_output=True, text=True)
            if proc.returncode:
                raise RuntimeError(f"recording failed:\n{proc.stderr[-3000:]}")
            runs.append(json.loads(proc.stdout.split("RESULT", 1)[1]))
    cost = {(m, q): c for m, q, c, _ in runs[0]}
    rows = [[m, q, cost.get((m, q), 0.0), sigs] for m, q, _, sigs in runs[1]]
    kept = [r for r in rows if r[3] is None or r[3]]
    lines = ["# ruff: noqa: E501",
             "\"\"\"The kernels each command calls from Python, for",
             ":mod:`trackers.numerics.warmup`.",
             "",
             "Generated by ``python scripts/benchmarks/cold_start.py --record`` from a cold run of",
             "``dkcf run`` (do not edit by hand): (module, qualified name, compile seconds on the",
             "recording machine, argument types as numba reprs or None for a kernel compiled for",
             "its declared signatures). A stale list costs time only.\"\"\"",
             "",
             "KERNELS = {",
             "    \"run\": ("]
    for module, qualname, cost, sigs in kept:
        sig_text = ("None" if sigs is None
                    else "(" + "".join(f"\n            {s!r}," for s in sigs) + ")")
        lines.append(f"        ({module!r}, {qualname!r}, {cost}, {sig_text}),")
    lines += ["    ),", "}", ""]
    path = out or ROOT / "dkcf_env" / "harness" / "warmup_kernels.py"
    path.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {len(kept)} kernels to {path}")
    return path


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if "--record" in sys.argv[1:]:
        record()
    else:
        cold_vs_warm(rounds=int(sys.argv[1]) if len(sys.argv) > 1 else 1)
