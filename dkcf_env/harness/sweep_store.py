"""A sweep's files: one atomically written JSON record per finished trial, and ``trials.csv``.

``out_dir/trials/<trial_id>.json`` holds a trial's record (see
:func:`dkcf_env.harness.sweep_trials.execute_trial`); every file is written through a
temporary sibling and ``os.replace``, so a reader (or a resumed sweep) sees a whole file or
none. ``trials.csv`` is rebuilt from the records in a canonical sorted order. Files are created
with the permissions the umask gives (``0o666 & ~umask``, as ``open`` does), not mkstemp's 0600.

One sweep at a time per folder: :func:`folder_lock` takes an exclusive ``flock`` on
``out_dir/.sweep.lock`` (which holds the holder's pid) for the whole run.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import io
import json
import os
import re
import secrets
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from dkcf_env.harness.sweep_trials import AGENT_OVERRIDES_COLUMN, TRIAL_COLUMNS, Trial

#: Metric columns that come first (in this order) when present; any other keys follow, sorted.
METRIC_ORDER = (
    "mota", "motp", "idf1", "idsw", "fp", "fn", "gt", "gospa", "nees",
)  # fmt: skip
#: Order of views in tables and files; unknown views follow alphabetically.
VIEW_ORDER = ("local", "global")
TRIALS_DIR = "trials"
#: Prefix of the temporary files of atomic writes (a sweep removes those left by a killed one).
TMP_PREFIX = ".tmp-"
#: The lock file of a folder a sweep is running in (removed when the sweep ends).
LOCK_NAME = ".sweep.lock"


class SweepFolderBusy(RuntimeError):
    """Another sweep holds the lock of the output folder."""


class SweepFolderConflict(ValueError):
    """The output folder holds another grid's trials, or outputs no sweep of it wrote."""


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON to exactly ``path``: a temporary sibling, fsync, then ``os.replace``.

    Readers see either the old file or the complete new one, never a partial file; if
    serialisation fails nothing is written and ``path`` is untouched.
    """
    return write_text_atomic(Path(path), json.dumps(obj, indent=1, sort_keys=True))


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to exactly ``path`` through a fsynced temporary sibling and os.replace."""
    fd, tmp = _create_temp(path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _create_temp(folder: Path) -> tuple[int, str]:
    """A new temporary file in ``folder``, created like ``open(..., "x")`` does (mode 0o666
    masked by the umask; mkstemp would make it 0600)."""
    for _ in range(100):
        tmp = os.path.join(folder, f"{TMP_PREFIX}{secrets.token_hex(8)}.part")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary file name", str(folder))


@contextlib.contextmanager
def folder_lock(out_dir: Path) -> Iterator[Path]:
    """Hold the exclusive lock of ``out_dir`` (which must exist) while the block runs.

    A non-blocking ``flock`` on ``out_dir/.sweep.lock``, which then holds this process's pid;
    the file is removed on exit. Raises :class:`SweepFolderBusy` naming the folder and the
    holder's pid when another sweep (of any process) holds it. The lock dies with its process,
    so a killed sweep never leaves the folder locked.
    """
    path = out_dir / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise SweepFolderBusy(
                f"another sweep is running in {out_dir} (pid {holder}, lock file {path}); "
                f"wait for it or use another output folder"
            ) from None
        try:  # the file may have been removed by the holder that just released it: retry
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)  # before the unlock: a waiter that opened it retries (see above)
        os.close(fd)


def trial_path(out_dir: str | os.PathLike, trial: Trial | str) -> Path:
    """``out_dir/trials/<trial_id>.json``."""
    tid = trial.trial_id if isinstance(trial, Trial) else trial
    return Path(out_dir) / TRIALS_DIR / f"{tid}.json"


def load_records(
    out_dir: str | os.PathLike, trials: Sequence[Trial] | None = None
) -> dict[str, dict]:
    """Trial records on disk, by trial id: those of ``trials`` (missing ones left out), or all.

    A file that cannot be parsed (which atomic writes never produce, but a hand edit might)
    is treated as missing, so the trial runs again.
    """
    tdir = Path(out_dir) / TRIALS_DIR
    if trials is None:
        paths = sorted(p for p in tdir.glob("*.json") if not p.name.startswith(TMP_PREFIX))
    else:
        paths = [trial_path(out_dir, t) for t in trials]
    records = {}
    for p in paths:
        try:
            with open(p, encoding="utf-8") as fh:
                rec = json.load(fh)
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(rec, dict) and rec.get("trial_id") == p.stem:
            records[p.stem] = rec
    return records


# ---------------------------------------------------------------------------- tables
def natural_key(text: str) -> tuple:
    """Sort key in which ``robot_2`` comes before ``robot_10``."""
    return tuple(int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(text)))


def view_key(view: str) -> tuple:
    """Sort key of views: :data:`VIEW_ORDER`, then the others alphabetically."""
    return (VIEW_ORDER.index(view), "") if view in VIEW_ORDER else (len(VIEW_ORDER), view)


def records_to_rows(records: Iterable[dict]) -> list[dict]:
    """Flatten "ok" records to ``trials.csv`` rows in the canonical sorted order.

    Order: scenario, overrides, agent overrides, variant, seed, robot (natural order), view
    (local, global, ...). Rows have an ``agent_overrides`` key (canonical JSON, ``"{}"`` when
    none) only when some trial of ``records`` has agent overrides.
    """
    ok = [(rec, Trial.from_fields(rec["trial"])) for rec in records if rec.get("status") == "ok"]
    with_agents = any(trial.agent_overrides for _, trial in ok)
    rows = []
    for rec, trial in ok:
        lead = {
            "trial_id": rec["trial_id"],
            "scenario": trial.scenario,
            "variant": trial.variant,
            "seed": trial.seed,
            "seconds": trial.seconds,
            "overrides": trial.overrides_json,
        }
        if with_agents:
            lead[AGENT_OVERRIDES_COLUMN] = trial.agent_overrides_json
        for r in rec["rows"]:
            rows.append({**lead, **r})
    rows.sort(
        key=lambda r: (
            r["scenario"], r["overrides"], r.get(AGENT_OVERRIDES_COLUMN, "{}"), r["variant"],
            r["seed"], natural_key(r["robot"]), view_key(r["view"]), r["trial_id"],
        )
    )  # fmt: skip
    return rows


def _columns(rows: Sequence[dict]) -> list[str]:
    keys = set().union(*(r.keys() for r in rows)) if rows else set()
    lead = list(TRIAL_COLUMNS) + ([AGENT_OVERRIDES_COLUMN] if AGENT_OVERRIDES_COLUMN in keys
                                  else []) + ["robot", "view"]
    known = [k for k in METRIC_ORDER if k in keys]
    rest = sorted(keys - set(lead) - set(known))
    return lead + known + rest


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form: same float, same text
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def rows_to_csv(rows: Sequence[dict]) -> str:
    """``trials.csv`` text: header from :func:`_columns`, missing cells empty, ``\\n`` endings."""
    cols = _columns(rows)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for r in rows:
        writer.writerow([_csv_cell(r.get(c)) for c in cols])
    return buf.getvalue()


# ---------------------------------------------------------------------------- ownership
def _csv_trial_ids(text: str) -> list[str] | None:
    """The trial ids of a ``trials.csv`` text, or None when it does not have our header."""
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader)
        if tuple(header[: len(TRIAL_COLUMNS)]) != TRIAL_COLUMNS:
            return None
        return sorted({row[0] for row in reader if row})
    except (csv.Error, StopIteration):
        return None


def foreign_outputs(out_dir: str | os.PathLike) -> list[Path]:
    """``trials.csv`` / ``summary.md`` of ``out_dir`` that no sweep of its trial files wrote.

    A sweep's ``trials.csv`` is a function of the trial files it lists, so it is ours exactly
    when rebuilding it from those files gives the same bytes (a hand-edited table, another
    tool's file, or one listing trials whose files are gone is not); a ``summary.md`` is ours
    when it starts with the summary's title.
    """
    out_dir = Path(out_dir)
    foreign = []
    path = out_dir / "trials.csv"
    if path.exists():
        try:
            text = path.read_bytes().decode("utf-8")
        except (OSError, UnicodeDecodeError):
            text = None
        ids = None if text is None else _csv_trial_ids(text)
        records = {} if ids is None else load_records(out_dir, ids)
        if ids is None or len(records) != len(ids) or text != rows_to_csv(
                records_to_rows(records[k] for k in sorted(records))):  # fmt: skip
            foreign.append(path)
    path = out_dir / "summary.md"
    if path.exists():
        with open(path, "rb") as fh:
            if not fh.read(64).startswith(b"# Sweep summary\n"):
                foreign.append(path)
    return foreign
