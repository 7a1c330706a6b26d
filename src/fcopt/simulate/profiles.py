"""Control-voltage schedules for the inverter: constant, or a profile by time or by position.

A schedule turns into a CasADi expression of the clock ``t`` and the piston position ``s``
with a parameter vector ``q`` (the voltages), so one built integrator serves every profile
with the same knots: the shooting search re-simulates without rebuilding.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from fcopt.errors import DataFileError


@dataclass(frozen=True)
class ConstantVoltage:
    """A constant control voltage from release on (the inverter ramp shapes the current)."""

    voltage_v: float

    @property
    def kind(self) -> str:
        """Schedule kind, for summaries."""
        return "constant"

    def values(self) -> np.ndarray:
        """The parameter vector q of :meth:`expression`."""
        return np.array([self.voltage_v])

    def expression(self, t, s):
        """Return (u_expr, q_symbol) with u a CasADi expression of t, s and q."""
        q = ca.SX.sym("q_u", 1)
        return q[0] + 0.0 * t, q

    def describe(self) -> str:
        """One line for reports."""
        return f"constant {self.voltage_v:g} V"


@dataclass(frozen=True)
class VoltageProfile:
    """Piecewise-linear voltage over time (``by = "time"``) or piston position (``"position"``).

    Outside its knots the profile holds its first and last values.
    """

    by: str
    knots: tuple[float, ...]
    voltages_v: tuple[float, ...]
    source: str = ""

    @property
    def kind(self) -> str:
        """Schedule kind, for summaries."""
        return f"profile-by-{self.by}"

    def values(self) -> np.ndarray:
        """The parameter vector q of :meth:`expression`."""
        return np.asarray(self.voltages_v, dtype=float)

    def expression(self, t, s):
        """Return (u_expr, q_symbol): linear interpolation in t or s, held at the ends."""
        knots = list(self.knots)
        q = ca.SX.sym("q_u", len(knots))
        arg = t if self.by == "time" else s
        if len(knots) == 1:
            return q[0] + 0.0 * arg, q
        interp = ca.interpolant("voltage_profile", "linear", [knots], 1)
        clamped = ca.fmin(ca.fmax(arg, knots[0]), knots[-1])
        return interp(clamped, q), q

    def voltage_at(self, t_s: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        """Numeric evaluation (same interpolation as :meth:`expression`)."""
        arg = np.asarray(t_s if self.by == "time" else s_m, dtype=float)
        return np.interp(arg, self.knots, self.voltages_v)

    def describe(self) -> str:
        """One line for reports."""
        src = f" from {self.source}" if self.source else ""
        return f"profile by {self.by}, {len(self.knots)} points{src}"


_COLUMNS = {"time": "t_s", "position": "s_m"}


def read_voltage_profile(path: str | Path, *, min_voltage_v: float | None = None,
                         max_voltage_v: float | None = None) -> VoltageProfile:
    """Read a profile CSV with columns ``t_s,u_v`` (by time) or ``s_m,u_v`` (by position).

    Raises :class:`DataFileError` naming the file, the column and the row for a missing
    column, a non-number, NaN/inf, knots that do not strictly increase, or voltages outside
    the inverter range.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataFileError(f"{path}: voltage profile not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: cannot read voltage profile ({exc})") from None
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise DataFileError(f"{path}: empty voltage profile; expected a header t_s,u_v or s_m,u_v")
    header = [h.strip() for h in rows[0]]
    if "u_v" not in header:
        raise DataFileError(f"{path}: missing column 'u_v' (header: {','.join(header)}); expected t_s,u_v or s_m,u_v")
    by_cols = [by for by, col in _COLUMNS.items() if col in header]
    if len(by_cols) != 1:
        raise DataFileError(f"{path}: expected exactly one of the columns 't_s' (profile by time) or 's_m' "
                            f"(by position); header: {','.join(header)}")
    by = by_cols[0]
    col = _COLUMNS[by]
    i_knot, i_u = header.index(col), header.index("u_v")
    knots, volts = [], []
    for row_no, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise DataFileError(f"{path}: row {row_no}: expected {len(header)} fields, got {len(row)}")
        for name, i, dest in ((col, i_knot, knots), ("u_v", i_u, volts)):
            try:
                value = float(row[i])
            except ValueError:
                raise DataFileError(f"{path}: row {row_no}, column {name}: not a number: {row[i]!r}") from None
            if not math.isfinite(value):
                raise DataFileError(f"{path}: row {row_no}, column {name}: expected a finite number, got {row[i]!r}")
            dest.append(value)
        if len(knots) > 1 and knots[-1] <= knots[-2]:
            raise DataFileError(f"{path}: row {row_no}, column {col}: values must increase strictly "
                                f"({knots[-1]:g} after {knots[-2]:g})")
        u = volts[-1]
        if min_voltage_v is not None and u < min_voltage_v or max_voltage_v is not None and u > max_voltage_v:
            raise DataFileError(f"{path}: row {row_no}, column u_v: {u:g} V outside the inverter range "
                                f"[{min_voltage_v:g}, {max_voltage_v:g}] V")
    if not knots:
        raise DataFileError(f"{path}: no data rows after the header")
    return VoltageProfile(by=by, knots=tuple(knots), voltages_v=tuple(volts), source=str(path))


#: Relative excess over the slew limit that counts as breaking it: a time profile written by
#: fcopt keeps the limit to the optimiser's tolerance; a position profile is checked on its
#: simulated u(t), whose samples re-time the knots by the simulated velocity (a few % off).
SLEW_TOLERANCE_TIME = 1e-6
SLEW_TOLERANCE_SIMULATED = 0.05


def profile_warnings(profile: VoltageProfile, *, slew_rate_v_per_s: float, start_position_m: float) -> tuple[str, ...]:
    """What the simulator assumes about a profile the rig's inverter would not follow as given.

    A profile by time that starts after t = 0 (by position: after the start position s0)
    holds its first value before its first knot; a profile by time faster than the inverter's
    slew limit is simulated as given. (A profile by position is checked after simulation,
    :func:`slew_warning`.)
    """
    k = np.asarray(profile.knots, dtype=float)
    u = np.asarray(profile.voltages_v, dtype=float)
    src = profile.source or "profile"
    out = []
    if profile.by == "time" and k[0] > 0.0:
        out.append(f"{src}: starts at t = {k[0]:g} s, after the release at t = 0; assumed: its first value "
                   f"{u[0]:g} V from t = 0")
    if profile.by == "position" and k[0] > start_position_m:
        out.append(f"{src}: starts at s = {k[0]:g} m, beyond the start position s0 = {start_position_m:g} m; "
                   f"assumed: its first value {u[0]:g} V from s0")
    if profile.by == "time" and k.size > 1:
        message = slew_warning(k, u, slew_rate_v_per_s, tolerance=SLEW_TOLERANCE_TIME, what=src)
        if message:
            out.append(message)
    return tuple(out)


def slew_warning(t_s, u_v, slew_rate_v_per_s: float, *, tolerance: float = SLEW_TOLERANCE_SIMULATED,
                 what: str = "profile") -> str:
    """A warning if u(t) changes faster than the slew limit anywhere ("" if it does not)."""
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(u_v, dtype=float)
    dt = np.diff(t)
    ok = dt > 1e-12                   # repeated time stamps at events carry no rate
    if not np.any(ok):
        return ""
    rate = np.zeros_like(dt)
    rate[ok] = np.abs(np.diff(u)[ok]) / dt[ok]
    bad = rate > slew_rate_v_per_s * (1.0 + tolerance)
    if not np.any(bad):
        return ""
    i = int(np.argmax(rate))
    more = int(np.count_nonzero(bad)) - 1
    return (f"{what}: changes from {u[i]:g} V to {u[i + 1]:g} V between t = {t[i]:g} s and {t[i + 1]:g} s "
            f"({rate[i]:.3g} V/s), faster than the inverter's slew limit [inverter] slew_rate_v_per_s = "
            f"{slew_rate_v_per_s:g} V/s" + (f" ({more} more such steps)" if more > 0 else "")
            + "; assumed: the voltage follows the profile as given (the rig's inverter would lag behind)")


def write_voltage_profile(path: str | Path, profile: VoltageProfile, comments=()) -> None:
    """Write a profile as CSV (``t_s,u_v`` or ``s_m,u_v``), full precision, after ``#`` comment lines."""
    col = _COLUMNS[profile.by]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([col, "u_v"])
        for k, u in zip(profile.knots, profile.voltages_v, strict=True):
            w.writerow([repr(float(k)), repr(float(u))])
