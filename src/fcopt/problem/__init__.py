"""Problem files: TOML in, a validated, typed, frozen :class:`Problem` out.

One table per component, SI units, the unit in the key where it could be doubted. The schema
(:mod:`fcopt.problem.sections`) is the single source of truth: the loader validates against it, ``--set KEY=VALUE``
overrides go through it, and ``docs/problem-files.md`` is generated from it
(``python -m fcopt.problem > docs/problem-files.md``; a test keeps the two equal).

Every error names the file, the key and what was expected, in one line
(:class:`fcopt.errors.ProblemFileError`).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from fcopt.errors import ProblemFileError

from fcopt.problem.sections import (  # noqa: F401 - the schema is part of this module's interface
    BARE_BAND_LIMITS, BaselineSection, CableSection, CheckValveSection, CylinderSection, FeedbackSection,
    FlowSection, GasSection, GridSection, InstrumentsSection, InverterSection, LeakageSection, LimitsSection,
    MetaSection, MotorSection, PistonSection, REQUIRED, RobustSection, SECTIONS, SimulationSection, SmoothingSection,
    TurbineSection, UNCERTAIN_SECTIONS, UpstreamSection, schema_key)


@dataclass(frozen=True)
class StandardUncertainty:
    """The standard uncertainty of one rig coefficient, absolute or relative to its value.

    Attributes
    ----------
    key : the problem key (``"piston.rolling_coefficient"``).
    standard : absolute standard uncertainty in the key's unit (or None).
    relative : standard uncertainty relative to the key's value (or None); exactly one of
        ``standard`` and ``relative`` is set.
    reason : where the figure comes from.
    """

    key: str
    standard: float | None = None
    relative: float | None = None
    reason: str = ""

    def value(self, problem: "Problem") -> float:
        """The absolute standard uncertainty at ``problem``'s value of the key."""
        if self.standard is not None:
            return self.standard
        return self.relative * abs(float(problem.get(self.key)))

    def to_dict(self) -> dict[str, Any]:
        """TOML-/JSON-safe fields (``None`` omitted)."""
        out = {"standard": self.standard, "relative": self.relative, "reason": self.reason}
        return {k: v for k, v in out.items() if v not in (None, "")}


@dataclass(frozen=True)
class Correlation:
    """The correlation coefficient of two uncertain coefficients."""

    keys: tuple[str, str]
    coefficient: float
    reason: str = ""


@dataclass(frozen=True)
class UncertaintySection:
    """Standard uncertainties and correlations of rig coefficients (``[uncertainty]``).

    Keys are problem keys in quotes, each a float key of a rig section; values are
    ``{standard = U}`` (absolute, the key's unit), ``{relative = R}`` (of the key's value)
    or a bare number (absolute), each with an optional ``reason``. Correlations go into
    ``[[uncertainty.correlation]]`` tables with ``keys = [A, B]`` and ``coefficient``.
    """

    entries: tuple[StandardUncertainty, ...] = ()
    correlations: tuple[Correlation, ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        """The uncertain keys, in file order."""
        return tuple(e.key for e in self.entries)

    def get(self, key: str) -> StandardUncertainty:
        """The entry of ``key`` (``KeyError`` if it has none)."""
        for e in self.entries:
            if e.key == key:
                return e
        raise KeyError(key)

    def standard_uncertainties(self, problem: "Problem", keys: Sequence[str] | None = None) -> dict[str, float]:
        """Absolute standard uncertainties at ``problem``'s values."""
        return {k: self.get(k).value(problem) for k in (self.keys if keys is None else keys)}

    def correlation_matrix(self, keys: Sequence[str] | None = None):
        """Correlation matrix (numpy) of ``keys`` (default: all, in file order)."""
        import numpy as np

        keys = list(self.keys if keys is None else keys)
        r = np.eye(len(keys))
        pos = {k: i for i, k in enumerate(keys)}
        for c in self.correlations:
            a, b = c.keys
            if a in pos and b in pos:
                r[pos[a], pos[b]] = r[pos[b], pos[a]] = c.coefficient
        return r

    def merged(self, other: "UncertaintySection") -> "UncertaintySection":
        """``other`` on top of this: its entries replace those of the same keys, and the
        correlations of replaced keys are replaced by ``other``'s."""
        replaced = set(other.keys)
        entries = tuple(e for e in self.entries if e.key not in replaced) + other.entries
        kept = tuple(c for c in self.correlations if not replaced.intersection(c.keys))
        return UncertaintySection(entries=entries, correlations=kept + other.correlations)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form for summaries."""
        return {"entries": {e.key: e.to_dict() for e in self.entries},
                "correlations": [{"keys": list(c.keys), "coefficient": c.coefficient, "reason": c.reason}
                                 for c in self.correlations]}


@dataclass(frozen=True)
class ValueChange:
    """One key changed by a ``--params`` fragment or a ``--set`` override.

    ``old`` is the value before the change (the problem file's, an earlier fragment's, or the
    schema default; None for a required key that was missing), ``new`` the value given.
    """

    key: str
    old: Any
    new: Any

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form."""
        return {"key": self.key, "old": self.old, "new": self.new}


@dataclass(frozen=True)
class MergedSource:
    """A source merged over the problem file: a ``--params`` fragment or the ``--set`` overrides.

    Attributes
    ----------
    kind : "params" or "set".
    path : the fragment's path ("--set" for overrides).
    sha256 : SHA-256 of the fragment file ("" for overrides).
    changes : every key it set, with the value before and after.
    """

    kind: str
    path: str
    sha256: str
    changes: tuple[ValueChange, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (for ``summary.json`` provenance)."""
        out: dict[str, Any] = {"path": self.path}
        if self.sha256:
            out["sha256"] = self.sha256
        out["changes"] = [c.to_dict() for c in self.changes]
        return out


#: A problem name must be a plain file name: it names the result folders.
_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,99}")


def plain_name(text: str) -> str:
    """``text`` made a plain file name: other characters become '-', leading '.'/'-' dropped."""
    cleaned = re.sub(r"[^A-Za-z0-9._+-]+", "-", text).lstrip(".-").rstrip("-")[:100]
    return cleaned or "problem"


def _check_name(sections: Mapping[str, Any], where: str) -> None:
    name = sections["meta"].name
    if name and not _PLAIN_NAME.fullmatch(name):
        raise ProblemFileError(f"{where}: [meta] name: expected a plain file name (letters, digits and . _ + -, "
                               f"starting with a letter or digit, at most 100 characters; it names the result "
                               f"folders), got {name!r}")


@dataclass(frozen=True)
class Problem:
    """A validated problem: one frozen section per component, plus where it came from."""

    meta: MetaSection
    gas: GasSection
    flow: FlowSection
    upstream: UpstreamSection
    cylinder: CylinderSection
    piston: PistonSection
    cable: CableSection
    motor: MotorSection
    leakage: LeakageSection
    check_valve: CheckValveSection
    turbine: TurbineSection
    instruments: InstrumentsSection
    inverter: InverterSection
    baseline: BaselineSection
    limits: LimitsSection
    grid: GridSection
    simulation: SimulationSection
    smoothing: SmoothingSection
    robust: RobustSection
    feedback: FeedbackSection
    uncertainty: UncertaintySection = UncertaintySection()
    source: str = ""
    sha256: str = ""
    overrides: tuple[str, ...] = ()
    merged: tuple["MergedSource", ...] = ()

    @property
    def name(self) -> str:
        """Problem name (``[meta] name``, else the file stem made a plain file name)."""
        return self.meta.name or (plain_name(Path(self.source).stem) if self.source else "problem")

    @property
    def resolved_sha256(self) -> str:
        """SHA-256 of every value after merging fragments and overrides (canonical JSON).

        Two problems with the same resolved hash are the same problem, whichever files and
        overrides they came from; ``sha256`` is the hash of the problem file alone.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @property
    def params_fragments(self) -> tuple["MergedSource", ...]:
        """The ``--params`` fragments merged into the problem, in order."""
        return tuple(m for m in self.merged if m.kind == "params")

    def get(self, dotted_key: str) -> Any:
        """Value of ``section.key``."""
        section, key = _split_key(dotted_key, self.source or "<problem>")
        return getattr(getattr(self, section), key)

    def replace(self, **dotted_values: Any) -> "Problem":
        """Copy with values changed, given as ``{"section.key": value}`` (validated)."""
        return with_values(self, dotted_values, origin="replace()")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """All values as a TOML-/JSON-safe nested dict."""
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}


def _split_key(dotted_key: str, origin: str) -> tuple[str, str]:
    parts = dotted_key.split(".")
    if len(parts) != 2:
        raise ProblemFileError(f"{origin}: key {dotted_key!r}: expected 'section.key', e.g. 'flow.flow_m3_per_h'")
    section, key = parts
    if section not in SECTIONS:
        raise ProblemFileError(f"{origin}: unknown section [{section}]{_suggest(section, SECTIONS)}")
    names = {f.name for f in dataclasses.fields(SECTIONS[section])}
    if key not in names:
        raise ProblemFileError(f"{origin}: unknown key [{section}] {key}{_suggest(key, names)}")
    return section, key


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _describe_range(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta["minimum"] is not None:
        parts.append(("> " if meta["exclusive_minimum"] else ">= ") + f"{meta['minimum']:g}")
    if meta["maximum"] is not None:
        parts.append(f"<= {meta['maximum']:g}")
    return " and ".join(parts)


def _convert(value: Any, f: dataclasses.Field, where: str) -> Any:
    """Check type and range of one value against its declaration."""
    meta = f.metadata
    kind = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str}[f.type]
    if kind is str:
        if not isinstance(value, str):
            raise ProblemFileError(f"{where}: expected a string, got {value!r}")
        if meta["choices"] and value not in meta["choices"]:
            raise ProblemFileError(f"{where}: expected one of {', '.join(meta['choices'])}; got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProblemFileError(f"{where}: expected a number, got {value!r}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ProblemFileError(f"{where}: expected an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ProblemFileError(f"{where}: expected a finite number, got {value!r}")
    lo, hi = meta["minimum"], meta["maximum"]
    bad = (lo is not None and (value <= lo if meta["exclusive_minimum"] else value < lo)) or (
        hi is not None and value > hi)
    if bad:
        unit = "" if meta["unit"] == "-" else f" {meta['unit']}"
        raise ProblemFileError(f"{where}: expected a value {_describe_range(meta)}{unit}, got {value!r}")
    return value


def _build(raw: Mapping[str, Any], origin: str,
           key_origins: Mapping[tuple[str, str], str] | None = None) -> dict[str, Any]:
    """Validate a raw nested mapping into section objects (no cross-checks yet).

    ``key_origins`` names the source of keys that did not come from ``origin`` (a
    ``--params`` fragment, a ``--set`` override), so an error blames the right one.
    """
    key_origins = key_origins or {}
    for section, table in raw.items():
        if section not in SECTIONS:
            raise ProblemFileError(f"{origin}: unknown section [{section}]{_suggest(section, SECTIONS)}")
        if not isinstance(table, dict):
            raise ProblemFileError(f"{origin}: [{section}] must be a table of keys, got {table!r}")
    sections = {}
    for section, cls in SECTIONS.items():
        table = raw.get(section, {})
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key in table:
            if key not in fields:
                raise ProblemFileError(f"{origin}: unknown key [{section}] {key}{_suggest(key, fields)}")
        values = {}
        for name, f in fields.items():
            where = f"{key_origins.get((section, name), origin)}: [{section}] {name}"
            if name in table:
                values[name] = _convert(table[name], f, where)
            elif f.default is dataclasses.MISSING:
                raise ProblemFileError(f"{where}: missing required key ({f.metadata['description']})")
        sections[section] = cls(**values)
    return sections


def _cross_check(s: Mapping[str, Any], origin: str) -> None:
    """Relations between keys that single-key ranges cannot express."""
    cyl = s["cylinder"]
    if cyl.start_position_m >= cyl.end_of_measurement_m:
        raise ProblemFileError(f"{origin}: [cylinder] start_position_m: expected a value below "
                               f"end_of_measurement_m = {cyl.end_of_measurement_m:g} m, got {cyl.start_position_m:g}")
    if cyl.end_of_measurement_m > cyl.stroke_m:
        raise ProblemFileError(f"{origin}: [cylinder] end_of_measurement_m: expected a value <= stroke_m = "
                               f"{cyl.stroke_m:g} m, got {cyl.end_of_measurement_m:g}")
    motor = s["motor"]
    current_at_min = motor.current_base_a + motor.current_per_volt_a_per_v * motor.law_min_voltage_v
    if motor.magnetizing_current_a >= current_at_min:
        raise ProblemFileError(f"{origin}: [motor] magnetizing_current_a: expected a value below the motor current "
                               f"at the law's lowest voltage ({current_at_min:g} A = current_base_a + "
                               f"current_per_volt_a_per_v x law_min_voltage_v), got {motor.magnetizing_current_a:g}")
    if motor.law_min_voltage_v >= motor.law_max_voltage_v:
        raise ProblemFileError(f"{origin}: [motor] law_min_voltage_v: expected a value below law_max_voltage_v = "
                               f"{motor.law_max_voltage_v:g} V, got {motor.law_min_voltage_v:g}")
    if motor.law_min_slip >= motor.law_max_slip:
        raise ProblemFileError(f"{origin}: [motor] law_min_slip: expected a value below law_max_slip = "
                               f"{motor.law_max_slip:g}, got {motor.law_min_slip:g}")
    if s["limits"].start_position_m >= cyl.end_of_measurement_m:
        raise ProblemFileError(f"{origin}: [limits] start_position_m: expected a value below [cylinder] "
                               f"end_of_measurement_m = {cyl.end_of_measurement_m:g} m, got "
                               f"{s['limits'].start_position_m:g}")
    valve = s["check_valve"]
    if valve.close_dp_pa >= valve.open_dp_pa:
        raise ProblemFileError(f"{origin}: [check_valve] close_dp_pa: expected a value below open_dp_pa = "
                               f"{valve.open_dp_pa:g} Pa, got {valve.close_dp_pa:g}")
    inv = s["inverter"]
    if inv.min_voltage_v >= inv.max_voltage_v:
        raise ProblemFileError(f"{origin}: [inverter] min_voltage_v: expected a value below max_voltage_v = "
                               f"{inv.max_voltage_v:g} V, got {inv.min_voltage_v:g}")
    u0 = s["baseline"].voltage_v
    if not inv.min_voltage_v <= u0 <= inv.max_voltage_v:
        raise ProblemFileError(f"{origin}: [baseline] voltage_v: expected a value within the inverter range "
                               f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V, got {u0:g}")


def check_uncertain_key(key: Any, where: str) -> str:
    """Check that ``key`` names a float key of a rig section."""
    if not isinstance(key, str) or "." not in key:
        raise ProblemFileError(f"{where} {key!r}: expected a quoted problem key 'section.key', "
                               f"e.g. \"piston.rolling_coefficient\"")
    section, name = _split_key(key, where)
    f = next(f for f in dataclasses.fields(SECTIONS[section]) if f.name == name)
    kind = f.type if isinstance(f.type, str) else f.type.__name__
    if section not in UNCERTAIN_SECTIONS or kind != "float":
        raise ProblemFileError(f"{where} {key!r}: expected a numeric rig coefficient (a float key of "
                               f"[{'], ['.join(UNCERTAIN_SECTIONS)}]), got a{'n' if kind == 'int' else ''} "
                               f"{kind} key of [{section}]")
    return key


def _positive(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ProblemFileError(f"{where}: expected a finite number > 0, got {value!r}")
    return float(value)


def _build_uncertainty(raw: Any, sections: Mapping[str, Any], origin: str) -> UncertaintySection:
    """Validate an ``[uncertainty]`` table against the built sections."""
    where = f"{origin}: [uncertainty]"
    if raw is None:
        return UncertaintySection()
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{where} must be a table of keys, got {raw!r}")
    entries: list[StandardUncertainty] = []
    for key, spec in raw.items():
        if key == "correlation":
            continue
        key = check_uncertain_key(key, where)
        here = f"{where} {key!r}"
        if isinstance(spec, (int, float)) and not isinstance(spec, bool):
            spec = {"standard": spec}
        if not isinstance(spec, dict):
            raise ProblemFileError(f"{here}: expected a number or a table {{standard = U}} or {{relative = R}}, "
                                   f"got {spec!r}")
        unknown = set(spec) - {"standard", "relative", "reason"}
        if unknown:
            word = sorted(unknown)[0]
            raise ProblemFileError(f"{here}: unknown field {word!r}{_suggest(word, ('standard', 'relative', 'reason'))}"
                                   f"; expected standard, relative and an optional reason")
        if ("standard" in spec) == ("relative" in spec):
            raise ProblemFileError(f"{here}: expected exactly one of 'standard' (absolute, in the key's unit) and "
                                   f"'relative' (of the key's value)")
        reason = spec.get("reason", "")
        if not isinstance(reason, str):
            raise ProblemFileError(f"{here}: reason: expected a string, got {reason!r}")
        section, name = key.split(".")
        value = getattr(sections[section], name)
        if "relative" in spec:
            relative = _positive(spec["relative"], f"{here}: relative")
            if value == 0:
                raise ProblemFileError(f"{here}: relative: the key's value is 0, so a relative uncertainty is 0; "
                                       f"give an absolute 'standard' instead")
            entries.append(StandardUncertainty(key, relative=relative, reason=reason))
        else:
            entries.append(StandardUncertainty(key, standard=_positive(spec["standard"], f"{here}: standard"),
                                               reason=reason))
    known = {e.key for e in entries}
    raw_corr = raw.get("correlation", [])
    if not isinstance(raw_corr, list):
        raise ProblemFileError(f"{where} correlation: expected [[uncertainty.correlation]] tables with keys = "
                               f"[A, B] and coefficient = r")
    correlations: list[Correlation] = []
    seen: set[frozenset] = set()
    for i, c in enumerate(raw_corr, start=1):
        here = f"{where} correlation {i}"
        if not isinstance(c, dict) or set(c) - {"keys", "coefficient", "reason"} or not {"keys", "coefficient"} <= set(c):
            raise ProblemFileError(f"{here}: expected a table with keys = [A, B], coefficient = r and an optional "
                                   f"reason, got {c!r}")
        keys = c["keys"]
        if not isinstance(keys, list) or len(keys) != 2 or keys[0] == keys[1]:
            raise ProblemFileError(f"{here}: keys: expected two different problem keys, got {keys!r}")
        for key in keys:
            if key not in known:
                raise ProblemFileError(f"{here}: keys: {key!r} has no standard uncertainty in [uncertainty]")
        r = c["coefficient"]
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not -1.0 <= r <= 1.0:
            raise ProblemFileError(f"{here}: coefficient: expected a number in [-1, 1], got {r!r}")
        pair = frozenset(keys)
        if pair in seen:
            raise ProblemFileError(f"{here}: keys: the pair {keys[0]}, {keys[1]} is correlated twice")
        seen.add(pair)
        reason = c.get("reason", "")
        if not isinstance(reason, str):
            raise ProblemFileError(f"{here}: reason: expected a string, got {reason!r}")
        correlations.append(Correlation((keys[0], keys[1]), float(r), reason))
    section = UncertaintySection(entries=tuple(entries), correlations=tuple(correlations))
    _check_correlations(section, where)
    return section


def _check_correlations(section: UncertaintySection, where: str) -> None:
    """The correlation matrix must be positive semi-definite (a covariance can be drawn from it)."""
    if not section.correlations:
        return
    import numpy as np

    keys = sorted({k for c in section.correlations for k in c.keys})
    eig = np.linalg.eigvalsh(section.correlation_matrix(keys))
    if eig[0] < -1e-10:   # rounding of coefficients given to a few digits stays far above this
        raise ProblemFileError(f"{where} correlation: the coefficients of {', '.join(keys)} do not form a valid "
                               f"correlation matrix (smallest eigenvalue {eig[0]:.3g} < 0)")


def _parse_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProblemFileError(f"{path}: problem file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProblemFileError(f"{path}: cannot read problem file ({exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: malformed TOML: {exc}") from None


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value`` (value as a TOML literal, else a bare string)."""
    from fcopt.keyvalue import parse_key_value

    return parse_key_value(text, option="--set", expected="KEY=VALUE, e.g. flow.flow_m3_per_h=90",
                           error=ProblemFileError)


def _merge(raw: dict[str, Any], dotted: Mapping[str, Any], origin: str) -> dict[str, Any]:
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for dotted_key, value in dotted.items():
        section, key = _split_key(dotted_key, origin)
        merged.setdefault(section, {})[key] = value
    return merged


def load_problem(path: str | Path, overrides: Sequence[str] = (),
                 params_files: Sequence[str | Path] = ()) -> Problem:
    """Read, merge and validate a problem file.

    Parameters
    ----------
    path : the TOML problem file.
    overrides : ``section.key=value`` strings (CLI ``--set``), applied last.
    params_files : TOML fragments (e.g. ``fitted.toml`` from ``fcopt fit``) merged in order
        before the overrides; each is validated against the same schema.

    Every merged source is recorded in ``Problem.merged`` (path, hash, keys changed with the
    values before and after), and an invalid value is blamed on the source that gave it.
    """
    path = Path(path)
    raw = _parse_toml(path)
    uncertainty_tables = [(raw.pop("uncertainty", None), str(path))]
    key_origins: dict[tuple[str, str], str] = {}
    merged: list[MergedSource] = []
    for frag in params_files:
        frag_path = Path(frag)
        frag_raw = _parse_toml(frag_path)
        if "uncertainty" in frag_raw:
            uncertainty_tables.append((frag_raw.pop("uncertainty"), str(frag_path)))
        flat = {}
        for section, table in frag_raw.items():
            if not isinstance(table, dict):
                raise ProblemFileError(f"{frag_path}: [{section}] must be a table of keys")
            for key, value in table.items():
                flat[f"{section}.{key}"] = value
        changes = _changes(raw, flat, str(frag_path))
        raw = _merge(raw, flat, str(frag_path))
        for c in changes:
            key_origins[tuple(c.key.split("."))] = str(frag_path)
        merged.append(MergedSource("params", str(frag_path), hashlib.sha256(frag_path.read_bytes()).hexdigest(),
                                   changes))
    parsed = {}
    for text in overrides:
        key, value = parse_override(text)
        _split_key(key, f"--set {text.strip()}")
        parsed[key] = value
        key_origins[tuple(key.split("."))] = f"--set {text.strip()}"
    if parsed:
        merged.append(MergedSource("set", "--set", "", _changes(raw, parsed, "--set")))
    raw = _merge(raw, parsed, "--set")
    origin = str(path)
    sections = _build(raw, origin, key_origins)
    try:
        _cross_check(sections, origin)
    except ProblemFileError as exc:
        raise ProblemFileError(_blame(str(exc), key_origins)) from None
    _check_name(sections, key_origins.get(("meta", "name"), origin))
    uncertainty = UncertaintySection()
    for table, where in uncertainty_tables:
        uncertainty = uncertainty.merged(_build_uncertainty(table, sections, where))
    _check_correlations(uncertainty, f"{origin}: [uncertainty]")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return Problem(**sections, uncertainty=uncertainty, source=str(path), sha256=digest, overrides=tuple(overrides),
                   merged=tuple(merged))


def _changes(raw: Mapping[str, Any], dotted: Mapping[str, Any], origin: str) -> tuple[ValueChange, ...]:
    """The keys ``dotted`` sets over ``raw``, with the values before (raw or schema default)."""
    out = []
    for dotted_key, value in dotted.items():
        section, key = _split_key(dotted_key, origin)
        table = raw.get(section, {})
        if isinstance(table, dict) and key in table:
            old = table[key]
        else:
            f = {f.name: f for f in dataclasses.fields(SECTIONS[section])}[key]
            old = None if f.default is dataclasses.MISSING else f.default
        out.append(ValueChange(dotted_key, old, value))
    return tuple(out)


def _blame(message: str, key_origins: Mapping[tuple[str, str], str]) -> str:
    """Add to a cross-check error which of the keys it names came from a fragment or --set."""
    blamed = [f"{key} from {src}" for (section, key), src in key_origins.items()
              if f"[{section}] {key}" in message or ("_" in key and re.search(rf"\b{re.escape(key)}\b", message))]
    return f"{message} ({'; '.join(blamed)})" if blamed else message


def with_values(problem: Problem, dotted_values: Mapping[str, Any], origin: str = "override") -> Problem:
    """Copy of ``problem`` with ``section.key`` values replaced and validated."""
    raw = _merge(problem.to_dict(), dotted_values, origin)
    sections = _build(raw, origin)
    _cross_check(sections, origin)
    _check_name(sections, origin)
    extra = tuple(f"{k}={v!r}" for k, v in dotted_values.items())
    return Problem(**sections, uncertainty=problem.uncertainty, source=problem.source, sha256=problem.sha256,
                   overrides=problem.overrides + extra, merged=problem.merged)


def schema_markdown() -> str:
    """The reference of every problem-file key, as Markdown (docs/problem-files.md)."""
    lines = [
        "# Problem files",
        "",
        "A problem file is TOML with one table per component. Units are SI; where a unit could be",
        "doubted it is part of the key. Unknown keys, wrong types and values outside the ranges",
        "below are errors that name the file and the key (exit code 2). Any key can be overridden",
        "from the command line with `--set section.key=value`, and fitted coefficients are merged",
        "with `--params fitted.toml`.",
        "",
        "This page is generated from the schema in `src/fcopt/problem/sections.py`",
        "(`python -m fcopt.problem > docs/problem-files.md`).",
        "",
    ]
    for section, cls in SECTIONS.items():
        lines += [f"## [{section}]", "", (cls.__doc__ or "").strip(), "",
                  "| key | unit | default | allowed | meaning |", "| --- | --- | --- | --- | --- |"]
        for f in dataclasses.fields(cls):
            meta = f.metadata
            default = "required" if f.default is dataclasses.MISSING else (
                f"`{f.default!r}`" if not isinstance(f.default, str) else f'`"{f.default}"`')
            allowed = ", ".join(f"`{c}`" for c in meta["choices"]) if meta["choices"] else _describe_range(meta)
            ftype = f.type if isinstance(f.type, str) else f.type.__name__
            lines.append(f"| `{f.name}` | {meta['unit']} | {default} | {ftype} {allowed} | {meta['description']} |")
        lines.append("")
    lines += ["## [uncertainty]", "",
              "Standard uncertainties and correlations of rig coefficients. Keys are problem keys in quotes; "
              "values are `{standard = U}` (absolute, in the key's unit), `{relative = R}` (of the key's value) "
              "or a bare number (absolute), each with an optional `reason`. Correlations are "
              "`[[uncertainty.correlation]]` tables with `keys = [A, B]`, `coefficient` and an optional `reason`.",
              "",
              "```toml",
              "[uncertainty]",
              '"motor.sync_velocity_m_per_s_v" = { relative = 0.005, reason = "inverter V/f scaling" }',
              '"piston.rolling_coefficient" = { standard = 0.005 }',
              '"leakage.a_m3_per_s_sqrt_pa" = { relative = 0.2 }',
              '"leakage.b_m3_per_s" = { relative = 0.3 }',
              "",
              "[[uncertainty.correlation]]",
              'keys = ["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s"]',
              "coefficient = -0.8",
              'reason = "one fit of a sqrt(dp) + b"',
              "```", "",
              "A key may be any float key of " + ", ".join(f"[{s}]" for s in UNCERTAIN_SECTIONS) + "; every "
              "correlated key needs a standard uncertainty, the coefficients must form a positive "
              "semi-definite matrix, and a relative uncertainty needs a non-zero value. An `[uncertainty]` table "
              "in a `--params` fragment replaces the entries (and correlations) of the keys it names. The section "
              "is used by `fcopt sensitivity` and the studies; it does not change a simulation.", ""]
    lines += ["Cross-checks: `start_position_m < end_of_measurement_m <= stroke_m`, "
              "`magnetizing_current_a` below the motor current at `law_min_voltage_v`, `law_min_voltage_v < law_max_voltage_v`, "
              "`law_min_slip < law_max_slip`, `[limits] start_position_m < end_of_measurement_m`, "
              "`close_dp_pa < open_dp_pa`, "
              "`min_voltage_v < max_voltage_v`, and the baseline voltage inside the inverter range.", ""]
    return "\n".join(lines)
