"""Study results out: a table (one row per case) as CSV and Parquet.

Columns: ``case`` (index in the study), ``case_key``, ``status``, ``message``, the varied keys
(named as problem keys), the task's figures, ``wall_time_s``, ``worker``, ``run_id`` and
``reused``. Parquet keeps the types (numbers, text, booleans; missing values as nulls); CSV
writes floats at full precision and missing values as empty fields.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Sequence

from fcopt.studies.engine import StudyResult

_LEADING = ("case", "case_key", "status", "message")
_TRAILING = ("wall_time_s", "worker", "run_id", "reused")


def study_table(result: StudyResult, extra: Sequence[dict] | None = None) -> list[dict[str, Any]]:
    """Rows of the study: labels, varied keys, figures and timing, with the same columns each.

    ``extra`` adds per-case columns (e.g. a sensitivity's key and multiple), one dict per case.
    """
    rows, varied, figures, extras = [], [], [], []
    for i, c in enumerate(result.cases):
        for k, _ in c.case.overrides:
            if k not in varied:
                varied.append(k)
        for k in c.figures:
            if k not in figures:
                figures.append(k)
        if extra is not None:
            for k in extra[i]:
                if k not in extras:
                    extras.append(k)
    columns = list(_LEADING) + extras + varied + [f for f in figures if f not in varied] + list(_TRAILING)
    for i, c in enumerate(result.cases):
        over = dict(c.case.overrides)
        row = {"case": i, "case_key": c.key, "status": c.status, "message": c.message}
        if extra is not None:
            row.update(extra[i])
        row.update({k: over.get(k) for k in varied})
        row.update({k: c.figures.get(k) for k in figures if k not in varied})
        row.update({"wall_time_s": c.wall_time_s, "worker": c.worker, "run_id": c.run_id, "reused": c.reused})
        rows.append({k: _clean(row.get(k)) for k in columns})
    return rows


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _atomic(path: Path, write) -> Path:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_table_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write rows as CSV (replaced atomically)."""
    columns = list(rows[0]) if rows else list(_LEADING)

    def write(tmp: Path):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(columns)
            for row in rows:
                w.writerow(["" if row[k] is None else repr(row[k]) if isinstance(row[k], float) else row[k]
                            for k in columns])

    return _atomic(Path(path), write)


def write_table_parquet(rows: Sequence[dict], path: str | Path) -> Path:
    """Write rows as Parquet with pyarrow (replaced atomically).

    A column that mixes numbers and text (a figure that is text for some cases) is written
    as text.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(rows[0]) if rows else list(_LEADING)
    arrays = {}
    for k in columns:
        values = [row[k] for row in rows]
        try:
            arrays[k] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[k] = pa.array([None if v is None else str(v) for v in values], type=pa.string())
    table = pa.table(arrays)

    def write(tmp: Path):
        pq.write_table(table, tmp)

    return _atomic(Path(path), write)


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file (replaced atomically)."""
    return _atomic(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json_file(path: str | Path, data) -> Path:
    """Write a JSON file like :func:`fcopt.results.write_json` (replaced atomically)."""
    from fcopt.results import write_json

    return _atomic(Path(path), lambda tmp: write_json(tmp, data))


__all__ = ["study_table", "write_json_file", "write_table_csv", "write_table_parquet", "write_text"]
