"""The instruments of a calibration: their uncertainties and one realisation of their readings.

:class:`Instruments` gathers ``[instruments]`` and the standard uncertainties of the leakage
coefficients (from ``--params fitted.toml`` when the fit gave them, else
``[instruments] leakage_u_rel``). :func:`take_readings` is one calibration run on a record:
trigger instants and pulse edges time-stamped by the counter, position readings with noise
and resolution, p and T read at the triggers and averaged over the window, the Δp and flow
sensor sampled on the record's time grid. Calibration errors of the instruments (offsets,
scale) are not drawn: they are the same in every run and enter the budget instead.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fcopt.calibration.meter import RotorResponse, TurbineMeter, pulse_times, quantise_times, rotor_response
from fcopt.calibration.record import CalibrationRecord, Triggers, trapezoid_weights, trigger_points
from fcopt.errors import InfeasibleError, InputError, ProblemFileError
from fcopt.problem import InstrumentsSection, Problem

#: Problem keys of the leakage coefficients and the name of their budget quantity.
LEAKAGE_KEYS: dict[str, str] = {
    "leakage.a_m3_per_s_sqrt_pa": "a",
    "leakage.b_m3_per_s": "b",
    "leakage.sensor_c_m_s": "c",
    "leakage.sensor_d_m2": "d",
}


@dataclass(frozen=True)
class Instruments:
    """Uncertainties of the calibration's instruments.

    Attributes
    ----------
    section : the ``[instruments]`` values.
    leakage_u : standard uncertainty of each leakage coefficient (``a``, ``b``, ``c``, ``d``)
        in its own unit.
    leakage_u_source : where each came from ("fitted.toml" or "[instruments] leakage_u_rel").
    """

    section: InstrumentsSection
    leakage_u: Mapping[str, float]
    leakage_u_source: Mapping[str, str]

    @classmethod
    def from_problem(cls, problem: Problem, fitted_stderr: Mapping[str, float] | None = None) -> "Instruments":
        """Instruments of ``problem``; ``fitted_stderr`` maps problem keys to standard errors."""
        fitted = dict(fitted_stderr or {})
        rel = problem.instruments.leakage_u_rel
        u, source = {}, {}
        for key, short in LEAKAGE_KEYS.items():
            if key in fitted and math.isfinite(fitted[key]):
                u[short], source[short] = float(fitted[key]), "fitted.toml"
            else:
                u[short], source[short] = rel * abs(float(problem.get(key))), "[instruments] leakage_u_rel"
        return cls(section=problem.instruments, leakage_u=u, leakage_u_source=source)

    @classmethod
    def exact(cls) -> "Instruments":
        """Instruments without any error, noise or resolution (tests)."""
        zero = {f.name: 0.0 for f in fields(InstrumentsSection)}
        return cls(section=InstrumentsSection(**zero), leakage_u={k: 0.0 for k in "abcd"},
                   leakage_u_source={k: "exact" for k in "abcd"})

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return {**asdict(self.section), "leakage_u": dict(self.leakage_u),
                "leakage_u_source": dict(self.leakage_u_source)}


_FITTED_LINE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*[^#]+#\s*\+-\s*([^\s]+)")


def fitted_standard_errors(paths: Sequence[str | Path]) -> dict[str, float]:
    """Standard errors written by ``fcopt fit`` beside each value of ``fitted.toml``.

    ``fitted.toml`` carries them as comments, ``key = value  # +- stderr unit (source)``;
    values without one (``+- n/a``) or fragments written by hand are skipped.
    """
    out: dict[str, float] = {}
    for path in paths:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ProblemFileError(f"{path}: cannot read parameter file ({exc})") from None
        section = None
        for line in text.splitlines():
            stripped = line.strip()
            head = re.match(r"^\[([A-Za-z_][A-Za-z0-9_]*)\]", stripped)
            if head:
                section = head.group(1)
                continue
            m = _FITTED_LINE.match(line)
            if m and section is not None:
                try:
                    value = float(m.group(2))
                except ValueError:
                    continue
                if math.isfinite(value) and value >= 0:
                    out[f"{section}.{m.group(1)}"] = value
    return out


@dataclass(frozen=True)
class Readings:
    """What the rig's instruments recorded in one calibration run.

    Attributes
    ----------
    triggers : the true trigger instants and positions.
    t_start_s, t_end_s : trigger instants as time-stamped by the counter.
    s_start_m, s_end_m : position readings at the triggers.
    pulse_times_s : all pulse edges of the run as time-stamped (ascending).
    pulse_phase : the rotor's angle at the start of the record, in pulses (drawn).
    first_pulse_s, last_pulse_s : first pulse after the start trigger and first after the end
        trigger (eq. 3).
    pulse_intervals : pulse intervals between them (= pulses counted in the window).
    meter_pressure_start_pa, meter_pressure_end_pa, meter_temperature_start_k,
    meter_temperature_end_k : meter p and T at the triggers.
    meter_pressure_mean_pa, meter_temperature_mean_k : means over the window.
    n_window_samples : readings averaged for the means.
    cylinder_pressure_start_pa, ..._end_pa, cylinder_temperature_start_k, ..._end_k : p and T of
        the gas in volume 1 at the triggers.
    dp_pa, flow_sensor_m_per_s : Δp and flow-sensor readings on the record's grid.
    weights_s : trapezoidal weights of those samples over the measured window.
    rotor : the rotor response the pulses came from (truth, for plots and checks).
    """

    triggers: Triggers
    t_start_s: float
    t_end_s: float
    s_start_m: float
    s_end_m: float
    pulse_times_s: np.ndarray
    pulse_phase: float
    first_pulse_s: float
    last_pulse_s: float
    pulse_intervals: int
    meter_pressure_start_pa: float
    meter_pressure_end_pa: float
    meter_temperature_start_k: float
    meter_temperature_end_k: float
    meter_pressure_mean_pa: float
    meter_temperature_mean_k: float
    n_window_samples: int
    cylinder_pressure_start_pa: float
    cylinder_pressure_end_pa: float
    cylinder_temperature_start_k: float
    cylinder_temperature_end_k: float
    dp_pa: np.ndarray
    flow_sensor_m_per_s: np.ndarray
    weights_s: np.ndarray
    rotor: object = field(repr=False, default=None)


def _quantise(value, resolution):
    if resolution <= 0:
        return value
    return np.round(np.asarray(value) / resolution) * resolution


def take_readings(record: CalibrationRecord, meter: TurbineMeter, instruments: Instruments,
                  rng: np.random.Generator, *, phase: float | None = None,
                  response: RotorResponse | None = None) -> Readings:
    """One calibration run on ``record``: draw the noise and the rotor's phase, read everything.

    Parameters
    ----------
    record : the simulated truth.
    meter : the meter under calibration (its rotor is integrated on the record's meter flow).
    instruments : resolutions and noise levels.
    rng : random generator of this run.
    phase : the rotor's angle at the start in pulses (default: drawn uniformly in [0, 1)).
    response : the rotor's response to the record, if already computed (it has no noise).
    """
    ins = instruments.section
    trig = trigger_points(record)
    if response is None:
        response = rotor_response(meter, record.t_s, record["meter_flow_m3_per_h"], record["meter_density_kg_per_m3"])
    phase = float(rng.uniform(0.0, 1.0)) if phase is None else float(phase)
    exact_pulses = pulse_times(response, meter.pulses_per_m3, phase)
    if exact_pulses.size > 1 and ins.counter_resolution_s >= 0.5 * float(np.min(np.diff(exact_pulses))):
        raise InputError(f"[instruments] counter_resolution_s: expected a value below half the shortest pulse "
                         f"period ({0.5 * float(np.min(np.diff(exact_pulses))):.3g} s), got "
                         f"{ins.counter_resolution_s:g} s")
    stamped = quantise_times(exact_pulses, ins.counter_resolution_s)

    def stamp(t):
        return float(quantise_times(t + rng.normal(0.0, ins.trigger_jitter_s) if ins.trigger_jitter_s > 0 else t,
                                    ins.counter_resolution_s))

    t_start, t_end = stamp(trig.start_s), stamp(trig.end_s)

    def noisy(value, sigma):
        return float(value + rng.normal(0.0, sigma)) if sigma > 0 else float(value)

    s_start = float(_quantise(noisy(record.at("s_m", trig.start_s), ins.position_noise_m), ins.position_resolution_m))
    s_end = float(_quantise(noisy(record.at("s_m", trig.end_s), ins.position_noise_m), ins.position_resolution_m))
    # eq. 3 counts from the first pulse after the start to the first after the end, as the
    # counter sees them: edges stamped after the stamped trigger instants
    name = record.description or "record"
    after_start = np.nonzero(stamped > t_start)[0]
    after_end = np.nonzero(stamped > t_end)[0]
    if after_start.size == 0 or after_end.size == 0:
        raise InfeasibleError(f"{name}: no meter pulse after the end trigger; the record ends too early "
                              f"(raise [simulation] duration_s or [turbine] pulses_per_m3)")
    i_first, i_last = int(after_start[0]), int(after_end[0])
    if i_last - i_first < 2:
        raise InfeasibleError(f"{name}: only {i_last - i_first} meter pulses in the measuring window; a "
                              f"calibration needs more (raise [turbine] pulses_per_m3)")
    p_sigma = ins.pressure_noise_rel
    inside = (record.t_s >= trig.start_s) & (record.t_s <= trig.end_s)
    n_inside = max(int(np.count_nonzero(inside)), 1)

    def mean_reading(name, sigma):
        values = record[name][inside] if np.any(inside) else np.array([record.at(name, trig.start_s)])
        return float(np.mean(values) + (rng.normal(0.0, sigma / math.sqrt(values.size)) if sigma > 0 else 0.0))

    pm_s, pm_e = (record.at("meter_pressure_pa", t) for t in (trig.start_s, trig.end_s))
    pc_s, pc_e = (record.at("volume1_pressure_pa", t) for t in (trig.start_s, trig.end_s))
    weights = trapezoid_weights(record.t_s, t_start, t_end)
    n = record.t_s.size
    dp = record["dp_pa"] + (rng.normal(0.0, ins.dp_noise_pa, n) if ins.dp_noise_pa > 0 else 0.0)
    flow = record["sensor_v_m_per_s"] + (rng.normal(0.0, ins.flow_sensor_noise_m_per_s, n)
                                         if ins.flow_sensor_noise_m_per_s > 0 else 0.0)
    return Readings(
        triggers=trig, t_start_s=t_start, t_end_s=t_end, s_start_m=s_start, s_end_m=s_end,
        pulse_times_s=stamped, pulse_phase=phase, first_pulse_s=float(stamped[i_first]),
        last_pulse_s=float(stamped[i_last]), pulse_intervals=i_last - i_first,
        meter_pressure_start_pa=noisy(pm_s, p_sigma * pm_s), meter_pressure_end_pa=noisy(pm_e, p_sigma * pm_e),
        meter_temperature_start_k=noisy(record.at("meter_temperature_k", trig.start_s), ins.temperature_noise_k),
        meter_temperature_end_k=noisy(record.at("meter_temperature_k", trig.end_s), ins.temperature_noise_k),
        meter_pressure_mean_pa=mean_reading("meter_pressure_pa", p_sigma * pm_s),
        meter_temperature_mean_k=mean_reading("meter_temperature_k", ins.temperature_noise_k),
        n_window_samples=n_inside,
        cylinder_pressure_start_pa=noisy(pc_s, p_sigma * pc_s), cylinder_pressure_end_pa=noisy(pc_e, p_sigma * pc_e),
        cylinder_temperature_start_k=noisy(record.at("volume1_temperature_k", trig.start_s), ins.temperature_noise_k),
        cylinder_temperature_end_k=noisy(record.at("volume1_temperature_k", trig.end_s), ins.temperature_noise_k),
        dp_pa=np.asarray(dp, dtype=float), flow_sensor_m_per_s=np.asarray(flow, dtype=float), weights_s=weights,
        rotor=response)
