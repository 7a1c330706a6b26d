"""Rig logs: CSV files with units in the column names, read and checked once.

Four kinds (docs/logs.md): ``motor`` steady-state points of the linear motor, ``leakage``
points against dp or against the piston's flow sensor, ``turbine`` meter calibration points,
and ``run`` time series of a measuring run. Every problem found is a one-line
:class:`fcopt.errors.DataFileError` that names the file, the column and the row (rows are
numbered as the lines of the file, the header being row 1 when there are no comments):
missing columns, misspellings of a column the log lacks (with the closest known name),
fields that are not finite numbers, time that does not increase, and values whose
magnitude does not fit the unit in the header (a leak given in m3/s under
``leak_m3_per_h``, velocities in mm/s under ``v_m_per_s``), detected by plausibility ranges.

Other columns are ignored with a note; fcopt's own column names (every kind's and those of
``simulation.csv``) never count as misspellings. Spreadsheet exports read as they are
(trailing commas, empty rows, Latin-1 comment lines); other separators get a hint. In a run
log a time repeated on two rows with equal values is an event's left and right limits, as
``simulation.csv`` writes them; the first row is kept.

Comment lines start with ``#``. A comment ``# set: section.key = value`` states an operating
condition of the log (e.g. the nozzle flow of a run) that overrides the problem file for this
log only.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import math
import types
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fcopt.errors import DataFileError

LOG_KINDS: tuple[str, ...] = ("motor", "leakage", "turbine", "run")


@dataclass(frozen=True)
class ColumnSpec:
    """Declaration of one log column: unit, meaning and plausible magnitudes.

    Attributes
    ----------
    name : column name, unit included (``force_n``).
    unit : unit of the values.
    description : meaning.
    max_abs : largest plausible |value| of a single row (None: no limit).
    min_peak : the largest |value| of the column should reach at least this; a column that
        stays below is taken to be in a larger unit (None: no check).
    alternatives : (unit, factor) pairs: a value given in ``unit`` is ``factor`` times larger
        in this column's unit (m3/s under m3/h: factor 3600). Used to name the likely unit.
    """

    name: str
    unit: str
    description: str
    max_abs: float | None = None
    min_peak: float | None = None
    alternatives: tuple[tuple[str, float], ...] = ()


_U = ColumnSpec("u_v", "V", "inverter control voltage", 20.0, 0.05, (("mV", 1e-3),))
_V = ColumnSpec("v_m_per_s", "m/s", "piston velocity", 5.0, None, (("mm/s", 1e-3), ("cm/s", 1e-2)))
_S = ColumnSpec("s_m", "m", "piston position", 60.0, None, (("mm", 1e-3), ("cm", 1e-2)))
# dp of a few Pa is legitimate in a leakage log; a run starts from the held piston, whose
# check valve passes the flow at ~100 Pa, so there a dp that never reaches 5 Pa is in kPa
_DP = ColumnSpec("dp_pa", "Pa", "differential pressure p1 - p2 across the piston", 1e5)
_DP_RUN = ColumnSpec("dp_pa", "Pa", "differential pressure p1 - p2 across the piston", 1e5, 5.0,
                     (("kPa", 1e3), ("mbar", 100.0), ("hPa", 100.0)))
_LEAK = ColumnSpec("leak_m3_per_h", "m3/h", "leakage past the piston", 1e3, 1e-3,
                   (("m3/s", 3600.0), ("l/s", 3.6), ("l/min", 0.06), ("l/h", 1e-3)))
_SENSOR = ColumnSpec("sensor_v_m_per_s", "m/s", "velocity of the flow sensor in the piston", 50.0, 1e-3,
                     (("mm/s", 1e-3), ("cm/s", 1e-2)))

#: Known columns per log kind: (required, optional). At least one of each ``one_of`` group.
_KINDS: dict[str, dict] = {
    "motor": {
        "required": (_U, _V, ColumnSpec("force_n", "N", "linear-motor force", 1e5, 0.5, (("kN", 1e3),))),
        "optional": (ColumnSpec("i_a", "A", "motor current", 1e3, 0.01, (("mA", 1e-3),)),),
        "one_of": (),
    },
    "leakage": {
        "required": (_LEAK,),
        "optional": (_DP, _SENSOR, _V),
        "one_of": (("dp_pa", "sensor_v_m_per_s"),),
    },
    "turbine": {
        "required": (ColumnSpec("flow_true_m3_per_h", "m3/h", "true volume flow through the meter", 1e5, 0.5,
                                (("m3/s", 3600.0), ("l/s", 3.6), ("l/min", 0.06))),
                     ColumnSpec("density_kg_per_m3", "kg/m3", "gas density at the meter", 500.0, 0.05,
                                (("g/m3", 1e-3),))),
        "optional": (ColumnSpec("flow_indicated_m3_per_h", "m3/h", "volume flow indicated by the meter", 1e5, 0.5,
                                (("m3/s", 3600.0), ("l/s", 3.6), ("l/min", 0.06))),
                     ColumnSpec("meter_dp_pa", "Pa", "pressure loss across the meter (eq. 17)", 1e6)),
        "one_of": (("flow_indicated_m3_per_h", "meter_dp_pa"),),
    },
    "run": {
        "required": (ColumnSpec("t_s", "s", "time since release", 600.0, None, (("ms", 1e-3),)), _U, _S, _DP_RUN),
        "optional": (_V, _SENSOR, ColumnSpec("p1_pa", "Pa", "pressure in volume 1 at the piston", 2e7, 1e3,
                                             (("kPa", 1e3), ("bar", 1e5))),
                     ColumnSpec("p2_pa", "Pa", "pressure in volume 2 at the piston", 2e7, 1e3,
                                (("kPa", 1e3), ("bar", 1e5)))),
        "one_of": (),
    },
}


def column_specs(kind: str) -> tuple[tuple[ColumnSpec, ...], tuple[ColumnSpec, ...]]:
    """(required, optional) column declarations of a log kind."""
    _check_kind(kind)
    return _KINDS[kind]["required"], _KINDS[kind]["optional"]


def _check_kind(kind: str) -> None:
    if kind not in _KINDS:
        raise DataFileError(f"log kind {kind!r}: expected one of {', '.join(LOG_KINDS)}")


@dataclass(frozen=True)
class Log:
    """A checked rig log.

    Attributes
    ----------
    path : the file.
    kind : one of :data:`LOG_KINDS`.
    columns : name -> read-only array of values (known columns only).
    rows : file line number of each data row (for messages).
    overrides : ``section.key=value`` operating conditions from ``# set:`` comments.
    ignored_columns : header entries that are not columns of this kind (kept out).
    sha256 : hash of the file's bytes (provenance).
    notes : what the reader did that the user should know (ignored columns, merged event
        rows, a Latin-1 comment).
    """

    path: Path
    kind: str
    columns: Mapping[str, np.ndarray]
    rows: np.ndarray
    overrides: tuple[str, ...] = ()
    ignored_columns: tuple[str, ...] = ()
    sha256: str = field(default="", repr=False)
    notes: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def has(self, name: str) -> bool:
        """True if the log has column ``name``."""
        return name in self.columns

    @property
    def n_rows(self) -> int:
        """Number of data rows."""
        return int(self.rows.size)

    def describe(self) -> dict:
        """JSON-safe description (provenance of a fit)."""
        return {"path": str(self.path), "kind": self.kind, "rows": self.n_rows, "columns": list(self.columns),
                "overrides": list(self.overrides), "ignored_columns": list(self.ignored_columns),
                "notes": list(self.notes), "sha256": self.sha256}


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _parse_set(path: Path, line_no: int, text: str) -> str:
    body = text.split(":", 1)[1].strip()
    if "=" not in body or "." not in body.split("=", 1)[0]:
        raise DataFileError(f"{path}: row {line_no}: expected '# set: section.key = value', got {text.strip()!r}")
    key, value = body.split("=", 1)
    return f"{key.strip()}={value.strip()}"


#: Unit suffix of a column name per declared unit (``force_n``: quantity ``force``, unit N).
UNIT_SUFFIXES: Mapping[str, str] = types.MappingProxyType({
    "V": "v", "m/s": "m_per_s", "N": "n", "A": "a", "Pa": "pa", "m3/h": "m3_per_h", "kg/m3": "kg_per_m3",
    "s": "s", "m": "m",
})

#: A header entry this close (difflib ratio) to a missing required column is taken for a
#: misspelling of it; so is a quantity this close to a known one with the same unit suffix.
MISSPELLING_CUTOFF = 0.75

#: Two rows with the same time are an event's left and right limits when every logged
#: channel but the voltage agrees to this fraction of the channel's largest magnitude (the
#: channels of a run log are states of the plant, continuous across a valve event; a
#: sensor's noise is 1e-3 of the peak or more, so a second sample at the same time is not
#: taken for a limit).
EVENT_AGREEMENT = 1e-6


def fcopt_column_names() -> frozenset[str]:
    """Every column name fcopt documents: all log kinds and the simulation output."""
    from fcopt.simulate.run import CSV_COLUMNS

    names = {spec.name for kind in _KINDS.values() for group in ("required", "optional") for spec in kind[group]}
    return frozenset(names | set(CSV_COLUMNS))


def _split_name(spec: ColumnSpec) -> tuple[str, str]:
    """(quantity, unit suffix) of a column name: ``v_m_per_s`` -> (``v``, ``m_per_s``)."""
    suffix = UNIT_SUFFIXES.get(spec.unit, "")
    if suffix and spec.name.endswith("_" + suffix):
        return spec.name[: -len(suffix) - 1], suffix
    return spec.name, ""


#: Unit spellings a column name may end with instead of fcopt's (``dp_kpa``, ``v_mm_per_s``).
OTHER_UNITS: frozenset[str] = frozenset({
    "pa", "kpa", "mpa", "hpa", "mbar", "bar", "psi", "m", "mm", "cm", "um", "km", "s", "ms", "min", "h",
    "m_per_s", "mm_per_s", "cm_per_s", "m_per_min", "n", "kn", "a", "ma", "v", "mv", "m3_per_h", "m3_per_s",
    "l_per_s", "l_per_min", "l_per_h", "kg_per_m3", "g_per_m3",
})


def _is_unit(text: str, suffix: str) -> bool:
    """Whether ``text`` (what follows a quantity and '_') spells a unit, not a second word."""
    if text in OTHER_UNITS:
        return True
    single_token = "_" not in text.replace("_per_", "/")
    return single_token and difflib.SequenceMatcher(None, text, suffix).ratio() >= 0.6


def _misspelling_of(name: str, absent: Sequence[ColumnSpec], missing_required: Sequence[ColumnSpec]) -> str | None:
    """The known column ``name`` misspells, or None for a legitimate extra column.

    A misspelling is a name close to a *missing required* column (``forse_n``), the
    quantity of an absent column in another or a garbled unit (``v_m_per_sec``,
    ``dp_kpa``), a garbled quantity with an absent column's unit (``sensr_v_m_per_s``), or
    an absent column's name in another case (``I_A``). Names that add a word to a quantity
    or name another one (``i_b_a`` beside ``i_a``, ``p_pa`` beside ``p2_pa``,
    ``dp_sd_pa`` beside ``dp_pa``) are extra columns.
    """
    close = difflib.get_close_matches(name, [s.name for s in missing_required], n=1, cutoff=MISSPELLING_CUTOFF)
    if close:
        return close[0]
    lower = name.lower()
    for spec in absent:
        if lower == spec.name.lower():
            return spec.name
        quantity, suffix = _split_name(spec)
        if not suffix:
            continue
        if lower.startswith(quantity + "_") and _is_unit(lower[len(quantity) + 1:], suffix):
            return spec.name
        if lower.endswith("_" + suffix):
            other = lower[: -len(suffix) - 1]
            if difflib.SequenceMatcher(None, other, quantity).ratio() >= MISSPELLING_CUTOFF:
                return spec.name
    return None


def _decode(path: Path, raw: bytes) -> tuple[str, list[str]]:
    """The file's text and notes; UTF-8, or Latin-1 where only comment lines are not UTF-8."""
    try:
        return raw.decode("utf-8-sig"), []
    except UnicodeDecodeError as exc:
        first_bad = exc
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise DataFileError(f"{path}: not a UTF-8 text file (it starts with a UTF-16 byte-order mark; save it as "
                            f"'CSV UTF-8' or plain CSV)") from None
    text = raw.decode("latin-1")
    for no, line in enumerate(text.splitlines(), start=1):
        if not line.isascii() and not line.lstrip().startswith("#"):
            raise DataFileError(f"{path}: not a UTF-8 text file ({first_bad.reason} at byte {first_bad.start}; row "
                                f"{no} is not a comment)") from None
    return text, ["comment lines are not UTF-8: read as Latin-1 (ISO 8859-1)"]


def _header_problem(path: Path, header_no: int, header_line: str, header: list[str]) -> None:
    """Refuse a header in another CSV dialect with a hint how to export it."""
    if len(header) != 1:
        return
    line = header_line
    for sep, name in (("\t", "tabs"), (";", "';'"), ("|", "'|'")):
        if sep in line:
            extra = " and '.' as the decimal point" if sep == ";" else ""
            raise DataFileError(f"{path}: row {header_no}: columns are separated by {name}; fcopt logs use ','"
                                f"{extra} (export as 'CSV, comma-separated')")
    if len(line.split()) > 1:
        raise DataFileError(f"{path}: row {header_no}: columns are separated by spaces; fcopt logs use ',' "
                            f"(export as 'CSV, comma-separated')")


def read_log(path: str | Path, kind: str) -> Log:
    """Read and check a log of the given kind.

    Parameters
    ----------
    path : CSV file with a header of column names (units in the names).
    kind : ``motor``, ``leakage``, ``turbine`` or ``run``.

    Raises
    ------
    DataFileError
        One line naming the file, the column and the row of the first problem.
    """
    _check_kind(kind)
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataFileError(f"{path}: log file not found") from None
    except OSError as exc:
        raise DataFileError(f"{path}: cannot read log file ({exc.strerror or exc})") from None
    text, notes = _decode(path, raw)
    sha256 = hashlib.sha256(raw).hexdigest()
    del raw                     # a large log: keep one copy of its text at a time
    required, optional = column_specs(kind)
    expected = ",".join(c.name for c in required)
    overrides: list[str] = []
    numbers: list[int] = []
    lines: list[str] = []
    all_lines = text.splitlines()
    del text
    for no, line in enumerate(all_lines, start=1):
        stripped = line.strip()
        if not stripped or not stripped.strip(","):
            continue    # blank, or an empty spreadsheet row (",,,")
        if stripped.startswith("#"):
            if stripped[1:].strip().lower().startswith("set:"):
                overrides.append(_parse_set(path, no, stripped[1:]))
            continue
        numbers.append(no)
        lines.append(line)
    del all_lines
    if not lines:
        raise DataFileError(f"{path}: empty log; expected a header line with the columns {expected}")
    header_no, header_line = numbers[0], lines[0]
    header = [h.strip() for h in next(csv.reader([header_line]))]
    _header_problem(path, header_no, header_line, header)
    while len(header) > 1 and not header[-1]:
        header.pop()    # trailing commas of a spreadsheet export
    seen: dict[str, int] = {}
    for i, name in enumerate(header):
        if not name:
            raise DataFileError(f"{path}: row {header_no}: column {i + 1} of the header has no name")
        if name in seen:
            raise DataFileError(f"{path}: row {header_no}: column {name!r} appears twice in the header")
        seen[name] = i
    known = {c.name: c for c in required + optional}
    missing_required = [c for c in required if c.name not in seen]
    for group in _KINDS[kind]["one_of"]:
        if not any(g in seen for g in group):
            missing_required += [known[g] for g in group]
    absent = [c for c in required + optional if c.name not in seen]
    own = fcopt_column_names()
    # A header entry that misspells a column the log lacks is an error, not an extra column:
    # a silently ignored column is a nasty bug. fcopt's own column names never are.
    for name in header:
        if name in known or name in own:
            continue
        meant = _misspelling_of(name, absent, missing_required)
        if meant is not None:
            spec = known[meant]
            raise DataFileError(f"{path}: row {header_no}: unknown column {name!r}; did you mean {meant!r} "
                                f"({spec.description}, {spec.unit})?")
    for spec in required:
        if spec.name not in seen:
            candidates = [h for h in header if h not in own]
            close = difflib.get_close_matches(spec.name, candidates, n=1, cutoff=0.5)
            hint = f"; found {close[0]!r}: misspelt or in another unit?" if close else ""
            raise DataFileError(f"{path}: missing column {spec.name!r} ({spec.description}, {spec.unit}); "
                                f"expected columns {expected}{hint}")
    for group in _KINDS[kind]["one_of"]:
        if not any(g in seen for g in group):
            raise DataFileError(f"{path}: missing column: a {kind} log needs {' or '.join(map(repr, group))} "
                                f"besides {expected}")
    ignored = tuple(n for n in header if n not in known)
    if ignored:
        notes.append(f"columns a {kind} log does not use, ignored: {', '.join(ignored)}")
    use = [n for n in header if n in known]
    data = _parse_rows(path, header, use, numbers[1:], lines[1:])
    if data is None:
        raise DataFileError(f"{path}: no data rows after the header")
    rows, columns = data
    for name in use:
        _check_plausible(path, known[name], columns[name], rows)
    if kind == "run":
        keep = _check_time(path, columns, rows)
        if keep is not None:
            notes.append(f"{int(keep.size - keep.sum())} time stamp(s) repeated on two rows with equal values, the "
                         f"left and right limits at an event (as in fcopt's simulation.csv): the first row of each "
                         f"pair is used (rows {', '.join(str(r) for r in rows[1:][~keep[1:]][:5])}"
                         f"{', ...' if (~keep).sum() > 5 else ''} dropped)")
            rows = rows[keep]
            columns = {n: v[keep] for n, v in columns.items()}
    if kind in ("motor", "run"):
        bad = np.flatnonzero(columns["u_v"] <= 0.0)
        if kind == "run":
            bad = bad[columns["t_s"][bad] >= 0.0]
        if bad.size:
            i = int(bad[0])
            raise DataFileError(f"{path}: row {rows[i]}, column u_v: {columns['u_v'][i]:g} V; the motor law "
                                f"(eq. 16) scales with 1/U and needs U > 0")
    rows = np.array(rows, dtype=int)
    rows.flags.writeable = False
    frozen = types.MappingProxyType({n: _frozen(v) for n, v in columns.items()})
    return Log(path=path, kind=kind, columns=frozen, rows=rows, overrides=tuple(overrides),
               ignored_columns=ignored, sha256=sha256, notes=tuple(notes))


def _parse_rows(path: Path, header: list[str], use: list[str], numbers: list[int],
                lines: list[str]) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """Row numbers and the used columns as arrays; None without data rows.

    A fast path hands the lines to numpy; on anything it does not accept (or a value that
    is not finite) the rows are read one by one, which finds the first problem and names
    its row and column. Fields after the header's last column must be empty (trailing
    commas of a spreadsheet export).
    """
    if not lines:
        return None
    rows = np.asarray(numbers, dtype=int)
    n_fields = len(header)
    index = [header.index(n) for n in use]
    if not any('"' in line for line in lines):
        # (rstrip returns the line itself when there is nothing to strip: no copies)
        trimmed = [line.rstrip().rstrip(",") for line in lines]
        if all(t.count(",") == n_fields - 1 for t in trimmed):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    table = np.loadtxt(trimmed, delimiter=",", usecols=index, ndmin=2, dtype=float, comments=None)
            except ValueError:
                table = None
            del trimmed
            if table is not None and table.shape == (len(lines), len(index)) and np.isfinite(table).all():
                return rows, {n: np.ascontiguousarray(table[:, j]) for j, n in enumerate(use)}
    values: dict[str, list[float]] = {n: [] for n in use}
    for no, line in zip(numbers, lines, strict=True):
        fields = next(csv.reader([line]))
        while len(fields) > n_fields and not fields[-1].strip():
            fields.pop()
        if len(fields) != n_fields:
            raise DataFileError(f"{path}: row {no}: expected {n_fields} fields ({','.join(header)}), "
                                f"got {len(fields)}")
        for name, i in zip(use, index, strict=True):
            cell = fields[i].strip()
            if not cell:
                raise DataFileError(f"{path}: row {no}, column {name}: empty field")
            try:
                value = float(cell)
            except ValueError:
                raise DataFileError(f"{path}: row {no}, column {name}: not a number: {cell!r}") from None
            if not math.isfinite(value):
                raise DataFileError(f"{path}: row {no}, column {name}: expected a finite number, got {cell!r}")
            values[name].append(value)
    return rows, {n: np.asarray(v, dtype=float) for n, v in values.items()}


def _likely_unit(spec: ColumnSpec, peak: float) -> str:
    """Name the alternative unit that brings a column's peak into its plausible range."""
    for unit, factor in spec.alternatives:
        converted = peak * factor
        low_ok = spec.min_peak is None or converted >= spec.min_peak
        high_ok = spec.max_abs is None or converted <= spec.max_abs
        if low_ok and high_ok:
            return f": the values look like {unit} (x {factor:g} gives {converted:.4g} {spec.unit})"
    return ""


def _check_plausible(path: Path, spec: ColumnSpec, values: np.ndarray, rows: np.ndarray) -> None:
    mags = np.abs(values)
    if spec.max_abs is not None:
        over = np.flatnonzero(mags > spec.max_abs)
        if over.size:
            i = int(over[0])
            hint = _likely_unit(spec, float(mags.max()))
            raise DataFileError(f"{path}: row {rows[i]}, column {spec.name}: {values[i]:g} is implausibly large "
                                f"for {spec.unit} (expected |value| <= {spec.max_abs:g}){hint}; convert the "
                                f"values or fix the header")
    if spec.min_peak is not None:
        i = int(np.argmax(mags))
        if mags[i] < spec.min_peak:
            hint = _likely_unit(spec, float(mags[i]))
            raise DataFileError(f"{path}: row {rows[i]}, column {spec.name}: the largest |value|, {values[i]:g}, "
                                f"is implausibly small for {spec.unit} (expected at least {spec.min_peak:g}){hint}; "
                                f"convert the values or fix the header")


def _check_time(path: Path, columns: Mapping[str, np.ndarray], rows: np.ndarray) -> np.ndarray | None:
    """Check that time increases; return a mask dropping the right limits of event pairs.

    A time repeated on two consecutive rows is accepted as the left and right limits at an
    event when every channel but t_s and u_v agrees (:data:`EVENT_AGREEMENT`); the mask
    keeps the first row of each pair. None when no time repeats.
    """
    t = columns["t_s"]
    if t.size < 2:
        raise DataFileError(f"{path}: row {rows[0]}: a run log needs at least two rows")
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0.0)
    same = np.flatnonzero(dt == 0.0)
    first_back = int(back[0]) if back.size else None
    tolerance = {n: EVENT_AGREEMENT * max(float(np.max(np.abs(v))), 1e-300) for n, v in columns.items()
                 if n not in ("t_s", "u_v")} if same.size else {}
    for j in same:
        i = int(j) + 1
        if first_back is not None and first_back < j:
            break
        if j > 0 and dt[j - 1] == 0.0:
            raise DataFileError(f"{path}: row {rows[i]}, column t_s: time {t[i]:g} s on three rows (from row "
                                f"{rows[i - 2]}); times must increase (an event repeats a time once)")
        differ = [n for n, tol in tolerance.items() if abs(columns[n][i] - columns[n][i - 1]) > tol]
        if differ:
            n = differ[0]
            raise DataFileError(f"{path}: row {rows[i]}, column t_s: duplicated time {t[i]:g} s (also at row "
                                f"{rows[i - 1]}) with different values ({n} {columns[n][i - 1]:g} and "
                                f"{columns[n][i]:g}); times must increase strictly (a time repeated with equal "
                                f"values is taken as an event's left and right limits)")
    if first_back is not None:
        i = first_back + 1
        raise DataFileError(f"{path}: row {rows[i]}, column t_s: time goes backwards ({t[i]:g} s after "
                            f"{t[i - 1]:g} s); times must increase strictly")
    if not same.size:
        return None
    keep = np.ones(t.size, dtype=bool)
    keep[same + 1] = False
    return keep


def read_logs(paths: Sequence[str | Path], kind: str) -> tuple[Log, ...]:
    """Read several logs of one kind (each checked as by :func:`read_log`)."""
    if not paths:
        raise DataFileError(f"no {kind} log given")
    return tuple(read_log(p, kind) for p in paths)


def write_log(path: str | Path, columns: Mapping[str, Sequence[float]], *, overrides: Sequence[str] = (),
              comments: Sequence[str] = ()) -> Path:
    """Write a log as CSV (full precision) with ``# set:`` lines for its operating conditions."""
    path = Path(path)
    names = list(columns)
    data = [np.asarray(columns[n], dtype=float) for n in names]
    if len({d.size for d in data}) != 1:
        raise DataFileError(f"{path}: columns of different length")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        for c in comments:
            fh.write(f"# {c}\n")
        for o in overrides:
            key, value = o.split("=", 1)
            fh.write(f"# set: {key.strip()} = {value.strip()}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for row in zip(*data, strict=True):
            w.writerow([repr(float(v)) for v in row])
    return path
