"""The transactional store of a study: one SQLite row per finished case.

The client writes each case in its own transaction as soon as it finishes, so a study killed
at any moment (SIGKILL of the command or of a worker) keeps every case that finished; the
next run with the same store skips them. SQLite's write-ahead log with ``synchronous=FULL``
makes every committed case durable, and a transaction cut short is rolled back when the
store is next opened.

Tables: ``cases`` (key, task, status, message, overrides, figures, series, timing, worker,
the run that computed it), ``runs`` (one row per invocation: command, study definition,
provenance, counts) and ``meta`` (the store format).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from fcopt.errors import InputError

STORE_FORMAT = "fcopt-study-store-1"
STORE_NAME = "study.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_utc TEXT NOT NULL,
    finished_utc TEXT,
    command TEXT NOT NULL,
    definition TEXT NOT NULL,
    provenance TEXT NOT NULL,
    n_cases INTEGER,
    n_reused INTEGER,
    n_computed INTEGER
);
CREATE TABLE IF NOT EXISTS cases (
    case_key TEXT PRIMARY KEY,
    task TEXT NOT NULL,
    status TEXT NOT NULL,
    message TEXT NOT NULL,
    overrides TEXT NOT NULL,
    figures TEXT NOT NULL,
    series BLOB,
    wall_time_s REAL,
    worker TEXT,
    run_id INTEGER,
    finished_utc TEXT NOT NULL
);
"""


def _lock(path: Path):
    """An exclusive advisory lock on ``path`` (the open file; closing it releases the lock)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX: no lock
        return None
    fh = open(path, "a+", encoding="utf-8")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise InputError(f"{path.parent}: the study is running in {holder}; wait for it or choose another --out") \
            from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"process {os.getpid()}")
    fh.flush()
    return fh


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def _json(value: Any) -> str:
    from fcopt.results import json_safe

    return json.dumps(json_safe(value), sort_keys=True, allow_nan=False)


@dataclass(frozen=True)
class StoredCase:
    """One row of the store.

    Attributes
    ----------
    key : the case key (:func:`fcopt.studies.cases.case_key`).
    task : the task's name.
    status : "ok", "unverified", "failed", "infeasible", "invalid", "error" or "crashed".
    message : why, for a status other than "ok".
    overrides : the case's overrides as a mapping.
    figures : the task's figures (empty for a case without a result).
    series : packed arrays (``.npz`` bytes) or None.
    wall_time_s : time the task took on its worker.
    worker : the worker's name.
    run_id : the invocation that computed it.
    finished_utc : when it was written.
    """

    key: str
    task: str
    status: str
    message: str
    overrides: Mapping[str, Any]
    figures: Mapping[str, Any]
    series: bytes | None
    wall_time_s: float | None
    worker: str | None
    run_id: int | None
    finished_utc: str


class StudyStore:
    """A study's SQLite store (``study.sqlite`` in the study's folder).

    Parameters
    ----------
    path : the file (created if missing, with its folder).
    exclusive : hold a lock (``study.sqlite.lock``, released by the OS however the process
        ends) so that a second run of the same study fails at once instead of computing the
        same cases again; readers pass False.
    """

    def __init__(self, path: str | Path, *, exclusive: bool = True):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = None
        if exclusive:
            self._lock = _lock(self.path.with_name(self.path.name + ".lock"))
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, timeout=30.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            row = self._db.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
        except sqlite3.DatabaseError as exc:
            raise InputError(f"{self.path}: not a study store ({exc})") from None
        if row is None:
            with self._transaction():
                self._db.execute("INSERT INTO meta (key, value) VALUES ('format', ?)", (STORE_FORMAT,))
        elif row[0] != STORE_FORMAT:
            raise InputError(f"{self.path}: study store of format {row[0]!r}; this fcopt reads {STORE_FORMAT!r}")

    def _transaction(self):
        db = self._db

        class _Tx:
            def __enter__(self):
                db.execute("BEGIN IMMEDIATE")

            def __exit__(self, exc_type, exc, tb):
                db.execute("COMMIT" if exc_type is None else "ROLLBACK")
                return False

        return _Tx()

    def close(self) -> None:
        """Close the connection (and release the lock)."""
        self._db.close()
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ---- runs ----------------------------------------------------------------------------
    def begin_run(self, command: str, definition: Mapping[str, Any], provenance: Mapping[str, Any]) -> int:
        """Record the start of an invocation; returns its ``run_id``."""
        with self._transaction():
            cur = self._db.execute("INSERT INTO runs (started_utc, command, definition, provenance) VALUES (?, ?, ?, ?)",
                                   (_now(), command, _json(definition), _json(provenance)))
        return int(cur.lastrowid)

    def end_run(self, run_id: int, *, n_cases: int, n_reused: int, n_computed: int) -> None:
        """Record the end of an invocation with its counts."""
        with self._transaction():
            self._db.execute("UPDATE runs SET finished_utc = ?, n_cases = ?, n_reused = ?, n_computed = ? "
                             "WHERE run_id = ?", (_now(), n_cases, n_reused, n_computed, run_id))

    def runs(self) -> list[dict]:
        """Every invocation recorded, oldest first."""
        cols = ("run_id", "started_utc", "finished_utc", "command", "definition", "provenance", "n_cases",
                "n_reused", "n_computed")
        out = []
        for row in self._db.execute(f"SELECT {', '.join(cols)} FROM runs ORDER BY run_id"):
            item = dict(zip(cols, row, strict=True))
            item["definition"] = json.loads(item["definition"])
            item["provenance"] = json.loads(item["provenance"])
            out.append(item)
        return out

    # ---- cases ---------------------------------------------------------------------------
    def write(self, key: str, *, task: str, status: str, message: str, overrides: Mapping[str, Any],
              figures: Mapping[str, Any], series: bytes | None = None, wall_time_s: float | None = None,
              worker: str | None = None, run_id: int | None = None) -> None:
        """Store one finished case in its own transaction (replacing an earlier row of its key)."""
        with self._transaction():
            self._db.execute(
                "INSERT OR REPLACE INTO cases (case_key, task, status, message, overrides, figures, series, "
                "wall_time_s, worker, run_id, finished_utc) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (key, task, status, message, _json(dict(overrides)), _json(dict(figures)), series, wall_time_s,
                 worker, run_id, _now()))

    def get(self, keys: Iterable[str], *, with_series: bool = True) -> dict[str, StoredCase]:
        """The stored rows among ``keys``."""
        keys = list(dict.fromkeys(keys))
        out: dict[str, StoredCase] = {}
        series_col = "series" if with_series else "NULL"
        for start in range(0, len(keys), 500):      # below SQLite's limit of bound parameters
            chunk = keys[start:start + 500]
            marks = ",".join("?" * len(chunk))
            for row in self._db.execute(
                    f"SELECT case_key, task, status, message, overrides, figures, {series_col}, wall_time_s, worker, "
                    f"run_id, finished_utc FROM cases WHERE case_key IN ({marks})", chunk):
                out[row[0]] = StoredCase(row[0], row[1], row[2], row[3], json.loads(row[4]), json.loads(row[5]),
                                         row[6], row[7], row[8], row[9], row[10])
        return out

    def keys(self) -> set[str]:
        """Keys of every stored case."""
        return {row[0] for row in self._db.execute("SELECT case_key FROM cases")}

    def count(self, statuses: Sequence[str] | None = None) -> int:
        """Number of stored cases (of the given statuses)."""
        if statuses is None:
            return int(self._db.execute("SELECT COUNT(*) FROM cases").fetchone()[0])
        marks = ",".join("?" * len(statuses))
        return int(self._db.execute(f"SELECT COUNT(*) FROM cases WHERE status IN ({marks})",
                                    tuple(statuses)).fetchone()[0])


__all__ = ["STORE_FORMAT", "STORE_NAME", "StoredCase", "StudyStore"]
