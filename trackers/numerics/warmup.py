"""Compile the kernels a command needs before it runs, in parallel, and say so.

A cold cache (fresh checkout, new numba, an edited module) means compiling a few dozen kernels
before the first result, most of a cold ``dkcf run``. :func:`warm_up` does it in worker
processes (two by default, each writing numba's on-disk cache; see :mod:`trackers.numerics.jit`
for why concurrent writes are safe) while saying on stderr what is happening; the command's
own process then loads every kernel from the cache. When the cache is warm it prints nothing
and costs importing numba and a stat of each listed module's import closure (the marker's
digest), a fraction of a second.

What a command needs is data: ``kernels`` (the harness's lists:
``dkcf_env.harness.warmup_kernels.KERNELS[job]``) lists each
kernel called from Python (module, name, the argument types it is called with, the seconds it
took to compile), recorded from a real run by ``python scripts/benchmarks/cold_start.py
--record``. A stale list costs time, never correctness: what it misses compiles on first call,
as without a warm-up. After a warm-up succeeds it leaves a marker, named by a digest of the
list, numba and Python versions and the import closures of the listed modules (their files'
sizes and modification times), in the cache folder; the marker is how a later run knows the
cache is warm without importing anything.

Workers are ``python -m trackers.numerics.warmup`` subprocesses (no multiprocessing: a caller's
unguarded ``__main__`` is never re-run); each is given kernels by longest-first balancing of
the recorded seconds and prints one line per kernel done, which :func:`warm_up` turns into
progress. Imports numpy/numba and the listed modules only, by name.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Sequence

__all__ = ["cache_root", "is_warm", "marker_path", "warm_up"]

_MESSAGE = "compiling the tracking kernels once (cached in {where})..."


def cache_root() -> Path | None:
    """The folder numba's cache (and the warm-up marker) lives in for this project: the
    ``NUMBA_CACHE_DIR`` when set, else ``__pycache__`` beside the sources when writable, else
    numba's user-wide cache folder (never None: the Optional return is kept for callers that
    treat a missing folder as "no marker")."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent / "__pycache__"
    try:
        here.mkdir(exist_ok=True)
        if os.access(here, os.W_OK):
            return here
    except OSError:
        pass
    from numba.misc.appdirs import AppDirs

    return Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)


def _entries(kernels: Sequence | None) -> list[tuple[str, str, float, tuple[str, ...] | None]]:
    """The kernel entries as tuples (the caller names them: this module knows no command; the
    harness keeps its lists in :mod:`dkcf_env.harness.warmup_kernels`)."""
    return [tuple(e) for e in (kernels or ())]


def _module_file(module: str) -> str | None:
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None else None


def _digest(job: str, entries) -> str:
    import numba

    from trackers.numerics.jit import import_closure

    files = sorted({f for m in {e[0] for e in entries} if (f := _module_file(m))})
    stamp = []
    for path in sorted({p for f in files for p in import_closure(f)}):
        try:
            st = path.stat()
        except OSError:
            continue
        stamp.append((str(path), st.st_mtime_ns, st.st_size))
    text = json.dumps([job, numba.__version__, sys.version, sys.executable, entries, stamp])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def marker_path(job: str = "run", kernels=None) -> Path | None:
    """The marker a successful warm-up of ``job`` leaves (None where no cache can be written)."""
    root = cache_root()
    if root is None:
        return None
    entries = _entries(kernels)
    return root / f"dkcf-warmup-{job}-{_digest(job, entries)}.done"


def is_warm(job: str = "run", kernels=None) -> bool:
    """Whether the last warm-up of ``job`` covered the current sources (the marker exists)."""
    marker = marker_path(job, kernels)
    return marker is not None and marker.exists()


def _split(entries, workers: int) -> list[list]:
    """Longest first, each to the least-loaded worker (recorded compile seconds)."""
    shares: list[list] = [[] for _ in range(workers)]
    load = [0.0] * workers
    for entry in sorted(entries, key=lambda e: -e[2]):
        i = load.index(min(load))
        shares[i].append(entry)
        load[i] += entry[2] + 0.05
    return [s for s in shares if s]


def warm_up(job: str = "run", workers: int | None = None, stream: IO[str] | None = None,
            force: bool = False, kernels: Sequence | None = None) -> int:
    """Compile the kernels ``job`` needs into the on-disk cache unless it is warm.

    Args:
        job: the command's name (the marker's name: one warm cache per command).
        workers: worker processes (default: 2, or 1 on a one-core machine).
        stream: where the message and progress go (default stderr).
        force: check every kernel even if the marker says the cache is warm.
        kernels: the entries to compile, ``(module, qualname, seconds, argument types or
            None)`` each (e.g. ``dkcf_env.harness.warmup_kernels.KERNELS["run"]``).

    Returns:
        the number of kernels the workers compiled or checked (0 when the cache was warm or
        the job lists none). Never raises for a worker's failure: what is missing then compiles
        on first call, as without a warm-up.
    """
    entries = _entries(kernels)
    marker = marker_path(job, entries)
    if not entries or (marker is not None and marker.exists() and not force):
        return 0
    stream = sys.stderr if stream is None else stream
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) > 1 else 1
    shares = _split(entries, max(1, workers))
    where = cache_root() or "numba's cache"
    print(_MESSAGE.format(where=where), file=stream, flush=True)
    tty = getattr(stream, "isatty", lambda: False)()
    start = time.perf_counter()
    done = [0]
    lock = threading.Lock()
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", "")
    root = str(Path(__file__).resolve().parents[2])  # the checkout / site dir holding trackers
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env["PYTHONPATH"]) if p)

    def progress(name: str) -> None:
        with lock:
            done[0] += 1
            if tty:
                line = f"  [{done[0]}/{len(entries)}] {time.perf_counter() - start:5.1f} s {name}"
                print("\r" + line[:100].ljust(100), end="", file=stream, flush=True)

    procs = []
    for share in shares:
        proc = subprocess.Popen(
            [sys.executable, "-m", "trackers.numerics.warmup", "--worker"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            text=True, env=env)
        proc.stdin.write(json.dumps(share))
        proc.stdin.close()
        procs.append(proc)

    skipped = []

    def read(proc) -> None:
        for line in proc.stdout:
            if line.startswith("skip "):
                skipped.append(line[5:].strip())
            elif line.startswith("done "):
                progress(line[5:].strip())

    readers = [threading.Thread(target=read, args=(p,), daemon=True) for p in procs]
    for t in readers:
        t.start()
    ok = True
    for proc, t in zip(procs, readers):
        ok &= proc.wait() == 0
        t.join()
    elapsed = time.perf_counter() - start
    end = "\r" if tty else ""
    ok = ok and not skipped  # a skipped kernel compiles on first use: no marker, try again
    status = ("" if ok else f" ({len(skipped)} skipped" if skipped else
              " (a worker failed") + ("" if ok else ": the rest compiles on first use)")
    print(f"{end}  compiled {done[0] - len(skipped)} of {len(entries)} kernels in "
          f"{elapsed:.1f} s "
          f"({len(shares)} processes){status}".ljust(100 if tty else 0), file=stream, flush=True)
    if ok and marker is not None:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{job}: {done[0]} kernels\n", encoding="utf-8")
        except OSError:
            pass
    return done[0]


def _resolve(module: str, qualname: str):
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _signature(text: str):
    from numba.core import types

    names = {k: v for k, v in vars(types).items() if not k.startswith("_")}
    names["bool"] = types.boolean
    return eval(text, {"__builtins__": {}}, names)  # noqa: S307 (our own recorded repr)


def _work(share: Sequence) -> None:
    """A worker: compile each (module, qualname, seconds, signatures) given, one line each."""
    from trackers.numerics import jit as jit_module

    jit_module.defer_eager_compilation()
    for module, qualname, _seconds, sigs in share:
        try:
            disp = _resolve(module, qualname)
            if not jit_module.finish_eager(disp):
                for text in sigs or ():
                    disp.compile(_signature(text))
        except Exception as exc:  # a stale entry: the command compiles it on first use
            print(f"skip {module}.{qualname}: {type(exc).__name__}: {exc}", flush=True)
        print(f"done {module}.{qualname}", flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        _work(json.loads(sys.stdin.read()))
    else:
        sys.exit("usage: python -m trackers.numerics.warmup --worker < entries.json")
