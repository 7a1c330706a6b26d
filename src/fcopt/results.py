"""Result objects, provenance, and writing results to a folder.

Results go to a new folder (``results/<problem>-<command>-<timestamp>/`` by default) that is
never silently overwritten: ``summary.json`` (figures, solver statistics, provenance), CSV
time series with units in the column names, and PNG plots (made by :mod:`fcopt.plots`).
A folder is written completely or not at all: files go to a temporary sibling first, which is
renamed when everything is in place.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fcopt.errors import InputError


def provenance(problem=None, *, solver: Mapping[str, Any] | None = None,
               discretisation: Mapping[str, Any] | None = None, wall_time_s: float | None = None) -> dict:
    """Versions, input hash, settings and timing that make a result reproducible."""
    import casadi
    import scipy

    import fcopt

    info: dict[str, Any] = {
        "fcopt_version": fcopt.__version__,
        "casadi_version": casadi.__version__,
        "numpy_version": np.__version__,
        "scipy_version": scipy.__version__,
        "python_version": platform.python_version(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if problem is not None:
        info["problem_file"] = problem.source
        info["problem_sha256"] = problem.sha256
        info["overrides"] = list(problem.overrides)
    if solver is not None:
        info["solver"] = dict(solver)
    if discretisation is not None:
        info["discretisation"] = dict(discretisation)
    if wall_time_s is not None:
        info["wall_time_s"] = float(wall_time_s)
    return info


def json_safe(value: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats for JSON (NaN/inf -> null)."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write a JSON file (indented, JSON-safe)."""
    path.write_text(json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n", encoding="utf-8")


def write_csv(path: Path, columns: Mapping[str, Sequence[float]]) -> None:
    """Write columns of equal length as CSV with a header (full double precision)."""
    names = list(columns)
    data = [np.asarray(columns[n], dtype=float) for n in names]
    n = {d.size for d in data}
    if len(n) != 1:
        raise ValueError("write_csv: columns of different length")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*data):
            w.writerow([repr(float(v)) for v in row])


def default_out_dir(problem_name: str, command: str, root: Path | str = "results") -> Path:
    """``results/<problem>-<command>-<UTC timestamp>``, made unique if it exists."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / f"{problem_name}-{command}-{stamp}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def check_out_dir(out_dir: Path) -> None:
    """Refuse to write into an existing non-empty folder (results are never overwritten)."""
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(f"--out {out_dir}: folder exists and is not empty; results are never overwritten, "
                         f"choose a new folder")


def write_result_folder(out_dir: Path, writer: Callable[[Path], None]) -> Path:
    """Run ``writer(tmp_dir)`` and move the complete folder to ``out_dir``.

    If the writer fails, nothing is left behind and an existing folder is untouched.
    """
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        writer(tmp)
        if out_dir.exists():
            out_dir.rmdir()     # empty (checked above)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
