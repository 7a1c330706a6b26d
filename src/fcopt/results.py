"""Result objects, provenance, and writing results to a folder.

Results go to a new folder that is never overwritten: ``summary.json`` (figures, solver
statistics, provenance), CSV time series with units in the column names and ``#`` header
lines saying what produced them, and PNG plots (made by :mod:`fcopt.plots`).

A run claims its folder before any work (:meth:`ResultFolder.claim`): the folder is created
(``results/<problem>-<command>-<UTC time>-<hash>`` by default, the hash of the resolved
problem, the overrides and the command, a ``-2``, ``-3`` ... suffix if the name is taken)
and holds only the marker ``.fcopt-claim`` while the run works. The files are written into a
hidden sibling ``.<name>.partial-<id>`` which replaces the claimed folder in one rename when
everything is in place. A failed or interrupted run removes both; a folder with the marker
is a run still working or one that was killed, never a result.
"""

from __future__ import annotations

import csv
import datetime as _dt
import errno
import hashlib
import json
import math
import os
import platform
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fcopt.errors import FcoptError, InputError
from fcopt.problem import plain_name

#: Marker file of a claimed result folder that is still being computed.
CLAIM_MARKER = ".fcopt-claim"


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
        # the linear solver's threads (see fcopt/__init__.py): they can move the last digits
        "solver_threads": {v: os.environ.get(v, "") for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if problem is not None:
        info["problem_file"] = problem.source
        info["problem_sha256"] = problem.sha256
        info["resolved_problem_sha256"] = problem.resolved_sha256
        info["params"] = [m.to_dict() for m in problem.merged if m.kind == "params"]
        info["overrides"] = list(problem.overrides)
        info["override_changes"] = [c.to_dict() for m in problem.merged if m.kind == "set" for c in m.changes]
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


def write_csv(path: Path, columns: Mapping[str, Sequence[float]], comments: Sequence[str] = ()) -> None:
    """Write columns of equal length as CSV with a header (full double precision).

    ``comments`` are written first as ``# `` lines (every reader of fcopt's files skips them).
    """
    names = list(columns)
    # text columns (an object array, e.g. a window's limiting condition) are written as they are
    data = [np.asarray(columns[n], dtype=object) if np.asarray(columns[n]).dtype.kind in "OU"
            else np.asarray(columns[n], dtype=float) for n in names]
    n = {d.size for d in data}
    if len(n) != 1:
        raise ValueError("write_csv: columns of different length")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for row in zip(*data, strict=True):
            w.writerow([v if isinstance(v, str) else repr(float(v)) for v in row])


def csv_header(problem, command: str, *, run: str = "", lines: Sequence[str] = ()) -> tuple[str, ...]:
    """``#`` header lines of a result CSV: what produced it (without the leading ``# ``).

    fcopt version and command, the run (its result folder), the problem (file and resolved
    hashes), flow and gas, the ``--params`` fragments and ``--set`` overrides, then ``lines``.
    """
    import fcopt

    out = [f"fcopt {fcopt.__version__} {command}" + (f", run {run}" if run else "")]
    if problem is not None:
        out.append(f"problem: {problem.name} ({problem.source or 'in memory'}, file sha256 {problem.sha256[:16]}, "
                   f"resolved sha256 {problem.resolved_sha256[:16]})")
        gas = problem.gas
        out.append(f"flow: {problem.flow.flow_m3_per_h:g} m3/h ({gas.medium} at {gas.inlet_pressure_pa:g} Pa, "
                   f"{gas.inlet_temperature_k:g} K)")
        frags = problem.params_fragments
        out.append("params: " + ("; ".join(f"{m.path} (sha256 {m.sha256[:16]})" for m in frags) if frags else
                                 "none (nominal coefficients)"))
        if problem.overrides:
            out.append("overrides: " + ", ".join(problem.overrides))
    out.append(f"created: {_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')}")
    out.extend(lines)
    return tuple(out)


# ---- result folders ------------------------------------------------------------------------------

def utc_stamp() -> str:
    """The UTC time of a result folder's name, to the second (``20250101T120000Z``)."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def run_digest(*parts: Any) -> str:
    """Short hash (8 hex digits) of what identifies a run: resolved problem, overrides, command."""
    text = json.dumps([str(p) for p in parts], separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]


def default_out_dir(problem_name: str, command: str, root: Path | str = "results", digest: str = "") -> Path:
    """``<root>/<problem>-<command>-<UTC timestamp>[-<digest>]``, with a suffix if it exists.

    The name is only proposed here; :meth:`ResultFolder.claim` creates it atomically.
    """
    stamp = utc_stamp()
    base = Path(root) / "-".join(p for p in (plain_name(problem_name), plain_name(command), stamp, digest) if p)
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def check_out_dir(out_dir: Path) -> None:
    """Refuse to write into an existing non-empty folder (results are never overwritten)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        if (out_dir / CLAIM_MARKER).exists():
            raise InputError(f"--out {out_dir}: folder is claimed by another fcopt run (or one that was killed: "
                             f"it holds only {CLAIM_MARKER}); choose a new folder")
        raise InputError(f"--out {out_dir}: folder exists and is not empty; results are never overwritten, "
                         f"choose a new folder")


def _os_reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


_CLAIMS: dict[str, "ResultFolder"] = {}


@dataclass
class ResultFolder:
    """A result folder claimed at the start of a run and written completely or not at all.

    Use :meth:`claim`, then :meth:`commit` with a writer; as a context manager an exception
    (or Ctrl-C) before the commit releases the claim and leaves nothing behind.

    Attributes
    ----------
    path : the folder.
    created : True if the claim created it (else it existed and was empty).
    staging : the hidden sibling the files are written into.
    committed : True once the results are in place.
    """

    path: Path
    created: bool
    staging: Path
    committed: bool = field(default=False)

    @property
    def name(self) -> str:
        """The folder's name: the run's identifier in CSV headers."""
        return self.path.name

    @classmethod
    def claim(cls, path: Path | str | None = None, *, problem_name: str = "problem", command: str = "run",
              digest: str = "", root: Path | str = "results") -> "ResultFolder":
        """Claim ``path`` (new or empty), or a new default folder under ``root``.

        Raises :class:`InputError` (exit code 2) before any work if the folder exists and is
        not empty, or if it or its parent cannot be written.
        """
        if path is None:
            folder, created = cls._new_default(Path(root), problem_name, command, digest), True
        else:
            folder = Path(path)
            check_out_dir(folder)
            created = cls._mkdir(folder, parents=True)
        try:
            try:
                fd = os.open(folder / CLAIM_MARKER, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                raise InputError(f"--out {folder}: folder was claimed by another fcopt run meanwhile; "
                                 f"choose a new folder") from None
            except OSError as exc:
                raise InputError(f"{folder}: cannot write the result folder ({_os_reason(exc)})") from None
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(json.dumps({"pid": os.getpid(), "host": platform.node(), "command": command,
                                     "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(
                                         timespec="seconds")}) + "\n")
            staging = folder.parent / f".{folder.name}.partial-{secrets.token_hex(4)}"
            try:
                os.mkdir(staging)
            except OSError as exc:
                (folder / CLAIM_MARKER).unlink(missing_ok=True)
                raise InputError(f"{folder.parent}: cannot write next to the result folder, where its files are "
                                 f"put together ({_os_reason(exc)})") from None
        except BaseException:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise
        claim = cls(path=folder, created=created, staging=staging)
        _CLAIMS[str(folder.resolve())] = claim
        return claim

    @staticmethod
    def _mkdir(folder: Path, parents: bool) -> bool:
        """Create ``folder`` (mode from the umask); False if it existed (checked empty)."""
        if parents:
            try:
                folder.parent.mkdir(parents=True, exist_ok=True)
            except FileExistsError:
                raise InputError(f"{folder}: cannot create the result folder ({folder.parent} exists and is not "
                                 f"a folder)") from None
            except OSError as exc:
                raise InputError(f"{folder}: cannot create the result folder ({_os_reason(exc)})") from None
        try:
            os.mkdir(folder)
            return True
        except FileExistsError:
            check_out_dir(folder)       # a file, or filled meanwhile
            return False
        except OSError as exc:
            raise InputError(f"{folder}: cannot create the result folder ({_os_reason(exc)})") from None

    @classmethod
    def _new_default(cls, root: Path, problem_name: str, command: str, digest: str) -> Path:
        stamp = utc_stamp()
        base = "-".join(p for p in (plain_name(problem_name), plain_name(command), stamp, digest) if p)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{root}: cannot create the results folder ({_os_reason(exc)})") from None
        for k in range(1, 1000):
            folder = root / (base if k == 1 else f"{base}-{k}")
            try:
                os.mkdir(folder)    # atomic: of two runs asking for one name, one gets it
                return folder
            except FileExistsError:
                continue
            except OSError as exc:
                raise InputError(f"{folder}: cannot create the result folder ({_os_reason(exc)})") from None
        raise InputError(f"{root}: 999 result folders named {base}-*; choose --out")

    def commit(self, writer: Callable[[Path], None]) -> Path:
        """Run ``writer(folder)`` on the staging folder, then move the results into place."""
        if self.committed:
            raise FcoptError(f"{self.path}: results already written")
        try:
            writer(self.staging)
            (self.path / CLAIM_MARKER).unlink(missing_ok=True)
            try:
                os.replace(self.staging, self.path)     # replaces the empty claimed folder in one rename
            except OSError as exc:
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                    raise FcoptError(f"{self.path}: another program wrote into the claimed result folder; "
                                     f"the results are kept in {self.staging}") from None
                raise
            self.committed = True
        except BaseException:
            self.release()
            raise
        _CLAIMS.pop(str(self.path.resolve()), None)
        return self.path

    def release(self) -> None:
        """Give the claim up: remove the staging folder, the marker and a folder it created."""
        if self.committed:
            return
        shutil.rmtree(self.staging, ignore_errors=True)
        (self.path / CLAIM_MARKER).unlink(missing_ok=True)
        if self.created:
            try:
                self.path.rmdir()
            except OSError:
                pass
        _CLAIMS.pop(str(self.path.resolve()), None)

    def __enter__(self) -> "ResultFolder":
        return self

    def __exit__(self, *exc) -> bool:
        if not self.committed:
            self.release()
        return False


def write_result_folder(out_dir: Path, writer: Callable[[Path], None]) -> Path:
    """Run ``writer(folder)`` and put the complete folder at ``out_dir``.

    ``out_dir`` is the folder claimed at the start of the run, or a new or empty folder that
    is claimed now. If the writer fails, nothing is left behind.
    """
    claim = _CLAIMS.get(str(Path(out_dir).resolve()))
    if claim is None:
        claim = ResultFolder.claim(Path(out_dir))
    return claim.commit(writer)
