"""The simulated truth of one run, as a calibration reads it, and where it is measured.

A :class:`CalibrationRecord` holds the time series the instruments of a calibration see
(piston position, differential pressure, the states at the meter and in the cylinder, the
meter flow) and the true mass flows a rig never shows (inflow, leakage, valve, the stored
gas), plus the geometry the data reduction needs. It is built from a simulation
(:meth:`CalibrationRecord.from_simulation`) or written by hand for tests with known answers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from fcopt.errors import InfeasibleError, InputError

#: Time series of a record: name -> plant output it is taken from.
SERIES: tuple[str, ...] = (
    "s_m", "v_m_per_s", "dp_pa", "sensor_v_m_per_s", "meter_flow_m3_per_h", "meter_pressure_pa",
    "meter_temperature_k", "meter_density_kg_per_m3", "inflow_kg_per_s", "upstream_gas_mass_kg",
    "volume1_pressure_pa", "volume1_temperature_k", "volume1_density_kg_per_m3", "leak_kg_per_s", "valve_kg_per_s",
)


@dataclass(frozen=True)
class Triggers:
    """Start and end of the measurement: the piston passing the trigger positions."""

    start_s: float
    end_s: float
    start_position_m: float
    end_position_m: float

    @property
    def duration_s(self) -> float:
        """True measuring time."""
        return self.end_s - self.start_s


@dataclass(frozen=True)
class CalibrationRecord:
    """Time series of one run and the rig geometry (see the module docstring).

    Attributes
    ----------
    t_s : strictly increasing times (at a valve event only the right limit is kept).
    series : name -> array for every name in :data:`SERIES`.
    window_start_s, window_end_s, window_start_position_m, window_end_position_m : the valid
        measuring window of the run (from :class:`fcopt.simulate.MeasuringWindow`).
    bore_diameter_m : cylinder bore.
    dead_length_m : gas length before s = 0 on the inlet side.
    pipe_volume_m3 : gas volume between the meter and the cylinder (feed pipe).
    medium : name of the gas model.
    leakage : the problem's leakage coefficients (``a``, ``b``, ``c``, ``d``) and the smoothing
        width of eq. (4) in the plant (``dp_width_pa``).
    description : what the record is (for reports).
    """

    t_s: np.ndarray
    series: dict
    window_start_s: float
    window_end_s: float
    window_start_position_m: float
    window_end_position_m: float
    bore_diameter_m: float
    dead_length_m: float
    pipe_volume_m3: float
    medium: str
    leakage: dict
    description: str = ""

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        if t.ndim != 1 or t.size < 3 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
            raise InputError("calibration record: t_s must be a finite, strictly increasing 1-D array of >= 3 times")
        missing = [n for n in SERIES if n not in self.series]
        if missing:
            raise InputError(f"calibration record: missing series {', '.join(missing)}")
        for name in SERIES:
            a = np.asarray(self.series[name], dtype=float)
            if a.shape != t.shape:
                raise InputError(f"calibration record: series {name} has shape {a.shape}, expected {t.shape}")
            if not np.all(np.isfinite(a)):
                raise InputError(f"calibration record: series {name} is not finite")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.series[name]

    @property
    def bore_area_m2(self) -> float:
        """Cross-section of the bore."""
        return math.pi / 4.0 * self.bore_diameter_m ** 2

    def at(self, name: str, t_s) -> np.ndarray | float:
        """A series interpolated linearly at time(s) ``t_s``."""
        out = np.interp(t_s, self.t_s, self.series[name])
        return float(out) if np.ndim(out) == 0 else out

    def integral(self, name: str, start_s: float, end_s: float) -> float:
        """Trapezoidal integral of a series over [start, end] (ends interpolated)."""
        return float(np.dot(trapezoid_weights(self.t_s, start_s, end_s), self.series[name]))

    @classmethod
    def from_simulation(cls, result) -> "CalibrationRecord":
        """The record of a :class:`fcopt.simulate.SimulationResult`."""
        tr = result.trajectory
        prob = result.problem
        t = np.asarray(tr.t_s, dtype=float)
        # keep the last sample of every repeated time (the right limit at an event)
        keep = np.append(np.diff(t) > 0, True)
        series = {name: np.asarray(tr[name], dtype=float)[keep] for name in SERIES}
        w = result.window
        return cls(t_s=t[keep], series=series, window_start_s=w.start_s, window_end_s=w.end_s,
                   window_start_position_m=w.start_position_m, window_end_position_m=w.end_position_m,
                   **rig_constants(prob), description=f"{prob.name}, {result.schedule.describe()}")

    def replace_series(self, **changes) -> "CalibrationRecord":
        """Copy with some series replaced (tests)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["series"] = {**self.series, **changes}
        return CalibrationRecord(**values)


def rig_constants(prob) -> dict:
    """The rig's numbers a record carries besides its series (geometry, gas, leakage law)."""
    up = prob.upstream
    return {"bore_diameter_m": prob.cylinder.diameter_m, "dead_length_m": prob.cylinder.dead_length_m,
            "pipe_volume_m3": math.pi / 4.0 * up.pipe_diameter_m ** 2 * up.pipe_length_m,
            "medium": prob.gas.medium,
            "leakage": {"a": prob.leakage.a_m3_per_s_sqrt_pa, "b": prob.leakage.b_m3_per_s,
                        "c": prob.leakage.sensor_c_m_s, "d": prob.leakage.sensor_d_m2,
                        "dp_width_pa": prob.smoothing.dp_width_pa}}


def trapezoid_weights(t_s: np.ndarray, start_s: float, end_s: float) -> np.ndarray:
    """Weights w with sum(w * y) = the trapezoidal integral of y(t) over [start, end].

    y is taken as linear between samples, so the partial intervals at the ends are exact for
    the linear interpolant.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.zeros(t.size)
    if not end_s > start_s:
        return w
    if start_s < t[0] or end_s > t[-1]:
        raise InputError(f"trapezoid_weights: [{start_s:g}, {end_s:g}] s is outside the record "
                         f"[{t[0]:g}, {t[-1]:g}] s")
    # points: start, the samples strictly inside, end; each value is a linear combination of
    # the two neighbouring samples
    inner = np.nonzero((t > start_s) & (t < end_s))[0]
    pts = np.concatenate([[start_s], t[inner], [end_s]])
    seg = np.diff(pts)
    coef = np.zeros(pts.size)
    coef[:-1] += 0.5 * seg
    coef[1:] += 0.5 * seg
    for k, tp in ((0, start_s), (pts.size - 1, end_s)):
        j = int(np.clip(np.searchsorted(t, tp, side="right") - 1, 0, t.size - 2))
        lam = (tp - t[j]) / (t[j + 1] - t[j])
        w[j] += coef[k] * (1.0 - lam)
        w[j + 1] += coef[k] * lam
    w[inner] += coef[1:-1]
    return w


def trigger_points(record: CalibrationRecord) -> Triggers:
    """Start and end triggers of the measurement in a record.

    The trigger positions are the edges of the run's valid measuring window (the piston
    positions where the window opens and closes), and the triggers fire when the piston
    passes them; the window is the single source of both, so a change of its definition
    (e.g. a fixed start position) carries over here.

    Raises
    ------
    InfeasibleError : the run has no measuring window.
    """
    start, end = record.window_start_s, record.window_end_s
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise InfeasibleError(f"{record.description or 'record'}: no measuring window (|dp| never within the band "
                              f"while the piston moves forward); nothing to calibrate")
    return Triggers(start_s=float(start), end_s=float(end), start_position_m=float(record.window_start_position_m),
                    end_position_m=float(record.window_end_position_m))
