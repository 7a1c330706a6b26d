"""A simulated calibration run, end to end: record, readings, f, its budget, its bias.

:func:`calibrate_record` calibrates the meter on one record (a simulation or a synthetic
test record); :func:`calibrate_problem` simulates a profile first; :func:`compare_profiles`
calibrates several profiles of one problem the same way. Results are frozen dataclasses;
``summary()`` gives ``calibration.json``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.stats

from fcopt.calibration.budget import (BudgetComparison, GumBudget, MonteCarloResult, Quantity, budget_quantities,
                                      compare_budgets, gum_budget, monte_carlo, reduction_data)
from fcopt.calibration.instruments import Instruments, Readings, take_readings
from fcopt.calibration.meter import TurbineMeter
from fcopt.calibration.record import CalibrationRecord
from fcopt.calibration.reduction import (LEAKAGE_QUANTITIES, Corrections, ReductionData, ReductionFunction,
                                         TabulatedLeakVolume, reduce_numeric)
from fcopt.errors import InputError
from fcopt.problem import Problem
from fcopt.results import provenance, write_csv, write_json

Progress = Callable[[str], None]


@dataclass(frozen=True)
class Evaluation:
    """The data reduction of one set of readings."""

    readings: Readings
    data: ReductionData
    quantities: tuple[Quantity, ...]
    function: ReductionFunction
    outputs: dict

    @property
    def f(self) -> float:
        """The meter's error from these readings."""
        return self.outputs["f"]

    @property
    def x0(self) -> np.ndarray:
        """Estimates of the quantities."""
        return np.array([q.value for q in self.quantities])


def evaluate(readings: Readings, record: CalibrationRecord, meter: TurbineMeter, instruments: Instruments,
             corrections: Corrections) -> Evaluation:
    """Reduce one set of readings to f (and the intermediate results)."""
    data = reduction_data(readings, record, corrections)
    quantities = tuple(budget_quantities(readings, record, meter.pulses_per_m3, instruments, corrections, data))
    fun = ReductionFunction.build([q.name for q in quantities], data, corrections)
    outputs = fun.evaluate(np.array([q.value for q in quantities]))
    return Evaluation(readings=readings, data=data, quantities=quantities, function=fun, outputs=outputs)


def monte_carlo_function(ev: Evaluation, corrections: Corrections) -> ReductionFunction:
    """The data reduction with the leak volume tabulated over the sensor offset (fast to map)."""
    if corrections.leakage == "none":
        return ev.function
    offset_name = LEAKAGE_QUANTITIES[corrections.leakage][0]
    q = next(q for q in ev.quantities if q.name == offset_name)
    # +-12 u of a Gaussian holds every draw (probability outside: 4e-33)
    table = TabulatedLeakVolume(ev.data, corrections, q.value, max(12.0 * q.u, 1e-3))
    return ReductionFunction.build([q.name for q in ev.quantities], ev.data, corrections, leak=table)


@dataclass(frozen=True)
class Truth:
    """What the simulation knows and a rig does not, over the true measuring window.

    Attributes
    ----------
    meter_flow_m3_per_h : mean true flow through the meter (at the meter's state).
    meter_density_kg_per_m3 : mean density at the meter.
    indicated_flow_m3_per_h : mean indication of the rotor.
    meter_mass_kg : mass through the meter.
    swept_mass_kg, stored_mass_change_kg, leak_mass_kg, valve_mass_kg : its parts by the
        simulation (swept: volume-1 density at the end times the swept volume).
    mass_balance_residual : (meter mass - change of the upstream gas - leak - valve) / meter
        mass: the closure of the simulated record (integration accuracy).
    rotor_time_constant_s : the rotor's time constant at the mean flow.
    meter_flow_change : (last - first) meter flow in the window over the mean.
    """

    meter_flow_m3_per_h: float
    meter_density_kg_per_m3: float
    indicated_flow_m3_per_h: float
    meter_mass_kg: float
    swept_mass_kg: float
    stored_mass_change_kg: float
    leak_mass_kg: float
    valve_mass_kg: float
    mass_balance_residual: float
    rotor_time_constant_s: float
    meter_flow_change: float

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return dict(self.__dict__)


def record_truth(record: CalibrationRecord, readings: Readings, meter: TurbineMeter) -> Truth:
    """The true flows and masses of a record over its trigger window."""
    ts, te = readings.triggers.start_s, readings.triggers.end_s
    dt = te - ts
    q_mean = record.integral("meter_flow_m3_per_h", ts, te) / dt
    rho_mean = record.integral("meter_density_kg_per_m3", ts, te) / dt
    rotor = readings.rotor
    vi = np.interp([ts, te], rotor.t_s, rotor.indicated_volume_m3)
    m_in = record.integral("inflow_kg_per_s", ts, te)
    leak = record.integral("leak_kg_per_s", ts, te)
    valve = record.integral("valve_kg_per_s", ts, te)
    stored = record.at("upstream_gas_mass_kg", te) - record.at("upstream_gas_mass_kg", ts)
    area = record.bore_area_m2
    swept = record.at("volume1_density_kg_per_m3", te) * area * (record.at("s_m", te) - record.at("s_m", ts))
    q = record["meter_flow_m3_per_h"]
    return Truth(meter_flow_m3_per_h=q_mean, meter_density_kg_per_m3=rho_mean,
                 indicated_flow_m3_per_h=float(vi[1] - vi[0]) / dt * 3600.0, meter_mass_kg=m_in,
                 swept_mass_kg=float(swept), stored_mass_change_kg=float(stored - swept), leak_mass_kg=leak,
                 valve_mass_kg=valve, mass_balance_residual=(m_in - stored - leak - valve) / m_in,
                 rotor_time_constant_s=float(meter.time_constant_s(q_mean, rho_mean)),
                 meter_flow_change=float((record.at("meter_flow_m3_per_h", te) - record.at("meter_flow_m3_per_h", ts))
                                         / q_mean) if q.size else float("nan"))


@dataclass(frozen=True)
class Repeatability:
    """Spread of f over repeated runs with independent noise and rotor phase.

    Attributes
    ----------
    runs : number of runs.
    f : the value of f of each run.
    mean, std : their mean and standard deviation (ddof = 1).
    predicted : the budget's random part u_random (what the spread should be).
    ratio : std / predicted.
    ratio_interval_95 : where the ratio lies in 95 % of such experiments if the budget is
        right and f is Gaussian (chi-square with runs - 1 degrees of freedom).
    consistent : the ratio is inside that interval.
    mean_bias : mean of f - f_true, with ``mean_bias_u`` its standard error.
    rig_variation : what varied besides the instruments (empty: only the instruments).
    """

    runs: int
    f: np.ndarray = field(repr=False)
    mean: float = 0.0
    std: float = 0.0
    predicted: float = 0.0
    ratio: float = 0.0
    ratio_interval_95: tuple[float, float] = (0.0, 0.0)
    consistent: bool = False
    mean_bias: float = 0.0
    mean_bias_u: float = 0.0
    rig_variation: str = ""

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return {"runs": self.runs, "f": [float(v) for v in self.f], "mean": self.mean, "std": self.std,
                "predicted_u_random": self.predicted, "ratio": self.ratio,
                "ratio_interval_95": list(self.ratio_interval_95), "consistent": self.consistent,
                "mean_bias": self.mean_bias, "mean_bias_u": self.mean_bias_u, "rig_variation": self.rig_variation}


@dataclass(frozen=True)
class CalibrationResult:
    """One simulated calibration of the meter.

    Attributes
    ----------
    record, meter, instruments, corrections : what was calibrated and how.
    seed : seed of the readings and the Monte Carlo draws.
    evaluation : readings and data reduction of the run.
    f, f_true, bias : the calibration result, the meter's true error at the run's mean flow
        and density (its curve), and their difference.
    exact : the same run read by exact instruments (same rotor phase): ``exact.f - f_true``
        is the error of the procedure itself under the run's dynamics.
    bias_parts : the procedure's error split into the rotor's dynamics (indication over true
        flow against the curve), the pulse timing (eq. 3 residual) and the prover's side
        (reduction of the prover volume against the true meter volume), from the exact run.
    truth : true flows and masses of the window.
    gum, monte_carlo, comparison : the uncertainty budget by both methods.
    corrections_report : size of each correction and its effect on f.
    repeatability : the spread over repeated runs (``--repeat``), or None.
    """

    record: CalibrationRecord
    meter: TurbineMeter
    instruments: Instruments
    corrections: Corrections
    seed: int
    evaluation: Evaluation
    f: float
    f_true: float
    bias: float
    exact: Evaluation
    bias_parts: dict
    truth: Truth
    gum: GumBudget
    monte_carlo: MonteCarloResult
    comparison: BudgetComparison
    corrections_report: dict
    repeatability: Repeatability | None
    wall_time_s: float
    problem: Problem | None = None
    label: str = ""
    measuring_time_s: float = float("nan")
    extra: dict = field(default_factory=dict)

    @property
    def u_f(self) -> float:
        """Standard uncertainty of f by the method the comparison recommends."""
        return self.monte_carlo.u_f if self.comparison.use == "Monte Carlo" else self.gum.u_f

    @property
    def U_f_95(self) -> float:
        """Expanded uncertainty (k = 2 for the GUM; the half-width of the 95 % interval for Monte Carlo)."""
        if self.comparison.use == "Monte Carlo":
            lo, hi = self.monte_carlo.interval_95
            return 0.5 * (hi - lo)
        return self.gum.U_f_95

    @property
    def procedure_bias(self) -> float:
        """f - f_true with exact instruments."""
        return self.exact.f - self.f_true

    def window(self) -> dict:
        """The measuring window as the triggers saw it."""
        r = self.evaluation.readings
        tr = r.triggers
        return {"start_s": tr.start_s, "end_s": tr.end_s, "duration_s": tr.duration_s,
                "start_position_m": tr.start_position_m, "end_position_m": tr.end_position_m,
                "stamped_start_s": r.t_start_s, "stamped_end_s": r.t_end_s,
                "read_start_position_m": r.s_start_m, "read_end_position_m": r.s_end_m}

    def pulses(self) -> dict:
        """Pulse figures of the run."""
        r = self.evaluation.readings
        return {"pulses_per_m3": self.meter.pulses_per_m3, "in_window": self.evaluation.data.pulses_in_window,
                "intervals_eq3": r.pulse_intervals, "first_after_start_s": r.first_pulse_s,
                "first_after_end_s": r.last_pulse_s, "rotor_phase": r.pulse_phase,
                "mean_frequency_hz": r.pulse_intervals / (r.last_pulse_s - r.first_pulse_s),
                "total_in_record": int(r.pulse_times_s.size)}

    def summary(self) -> dict:
        """The content of ``calibration.json``."""
        out = self.evaluation.outputs
        rows = [r.to_dict() for r in self.gum.rows]
        summary = {
            "command": "calibrate",
            "problem": self.problem.name if self.problem is not None else None,
            "profile": self.label or self.record.description,
            "f": self.f,
            "f_true": self.f_true,
            "bias": self.bias,
            "u_f": self.u_f,
            "U_f_95": self.U_f_95,
            "uncertainty_method": self.comparison.use,
            "procedure_bias": self.procedure_bias,
            "bias_parts": self.bias_parts,
            "bias_in_u": self.bias / self.u_f if self.u_f > 0 else None,
            "measuring_time_s": self.measuring_time_s,
            "budget": rows,
            "gum": {"f": self.gum.f, "u_f": self.gum.u_f, "coverage_factor": self.gum.coverage_factor,
                    "U_f_95": self.gum.U_f_95, "u_random": self.gum.u_random, "u_systematic": self.gum.u_systematic},
            "monte_carlo": self.monte_carlo.to_dict(),
            "comparison": self.comparison.to_dict(),
            "window": self.window(),
            "pulses": self.pulses(),
            "corrections": self.corrections_report,
            "reduction": {k: v for k, v in out.items()},
            "reduction_exact_instruments": dict(self.exact.outputs),
            "truth": self.truth.to_dict(),
            "meter": dict(self.meter.__dict__),
            "instruments": self.instruments.to_dict(),
            "repeatability": None if self.repeatability is None else self.repeatability.to_dict(),
            "seed": self.seed,
            **self.extra,
        }
        summary["provenance"] = provenance(
            self.problem, solver={"monte_carlo": "JCGM 101 adaptive procedure", "gum": "JCGM 100 eq. 10, exact "
                                  "sensitivities by algorithmic differentiation (CasADi)",
                                  "rotor": "exact exponential integrator of the linear rotor law per sample interval",
                                  "seed": self.seed},
            wall_time_s=self.wall_time_s) if self.problem is not None else {"wall_time_s": self.wall_time_s}
        return summary

    def budget_columns(self) -> dict:
        """Numeric columns of ``budget.csv`` (the text columns are written by :meth:`write_budget_csv`)."""
        rows = self.gum.rows
        return {"value": [r.value for r in rows], "u": [r.u for r in rows],
                "sensitivity": [r.sensitivity for r in rows],
                "contribution": [r.contribution for r in rows], "share": [r.share for r in rows]}

    def write_budget_csv(self, path: Path) -> None:
        """``budget.csv``: one row per quantity, largest contribution first."""
        import csv

        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["quantity", "unit", "value", "u", "distribution", "sensitivity", "contribution", "share",
                        "kind", "label", "source"])
            for r in self.gum.rows:
                w.writerow([r.quantity, r.unit, repr(r.value), repr(r.u), r.distribution, repr(r.sensitivity),
                            repr(r.contribution), repr(r.share), r.kind, r.label, r.source])

    def write(self, out_dir: Path) -> None:
        """``calibration.json``, ``budget.csv`` and ``pulses.csv`` into ``out_dir`` (which exists)."""
        out_dir = Path(out_dir)
        write_json(out_dir / "calibration.json", self.summary())
        self.write_budget_csv(out_dir / "budget.csv")
        write_csv(out_dir / "pulses.csv", {"t_s": self.evaluation.readings.pulse_times_s})


def _bias_parts(exact: Evaluation, truth: Truth, f_true: float) -> dict:
    """Split the exact run's error (see :class:`CalibrationResult`).

    The prover's part is further split by the masses the reduction estimates against the
    simulation's: the swept gas, the change of the stored gas, the leakage, and the check
    valve's flow, which no instrument of the prover sees (each relative to the meter mass).
    """
    q_true = truth.meter_flow_m3_per_h / 3600.0
    q_ind = truth.indicated_flow_m3_per_h / 3600.0
    q_tm = exact.outputs["meter_flow_m3_per_s"]
    q_fc = exact.outputs["prover_flow_m3_per_s"]
    parts = {"meter_dynamics": q_ind / q_true - 1.0 - f_true, "pulse_timing": q_tm / q_ind - 1.0,
             "prover_reduction": q_true / q_fc - 1.0}
    out = exact.outputs
    m = truth.meter_mass_kg
    if "swept_mass_kg" in out:
        parts["prover_reduction_parts"] = {
            "swept_gas": (truth.swept_mass_kg - out["swept_mass_kg"]) / m,
            "stored_gas": (truth.stored_mass_change_kg - out["stored_mass_kg"]) / m,
            "leakage": (truth.leak_mass_kg - out["leak_mass_kg"]) / m,
            "check_valve": truth.valve_mass_kg / m,
        }
    parts["note"] = ("(1 + f) = (Q_TM/Q_ind) (Q_ind/Q_true) (Q_true/Q_FC): the three parts add up to the "
                     "procedure's bias to second order; the prover's parts are mass errors over the meter mass")
    return parts


def _corrections_report(readings: Readings, record: CalibrationRecord, meter: TurbineMeter, instruments: Instruments,
                        corrections: Corrections, ev: Evaluation) -> dict:
    """Each correction's size and what f would be without it."""
    out = ev.outputs
    report = {"applied": corrections.to_dict(), "description": corrections.describe()}

    def without(**change) -> float:
        return evaluate(readings, record, meter, instruments, replace(corrections, **change)).f

    f = ev.f
    r = readings
    counted = ev.data.pulses_in_window
    report["pulse_timing"] = {
        "applied": corrections.pulse_timing,
        "meter_time_s": (r.last_pulse_s - r.first_pulse_s), "prover_time_s": r.t_end_s - r.t_start_s,
        "pulse_intervals": r.pulse_intervals, "pulses_in_window": counted,
        "effect_on_f": f - without(pulse_timing=not corrections.pulse_timing) if corrections.pulse_timing else None}
    if corrections.leakage != "none":
        report["leakage"] = {"law": "eq. 4 (Δp sensor)" if corrections.leakage == "dp" else "eq. 5 (flow sensor)",
                             "leak_volume_m3": out["leak_volume_m3"],
                             "relative_to_swept_volume": out["leak_volume_m3"] / out["swept_volume_m3"],
                             "effect_on_f": f - without(leakage="none")}
    else:
        report["leakage"] = {"law": "none", "effect_on_f": None}
    if corrections.density:
        report["density"] = {"meter_density_kg_per_m3": out["meter_density_kg_per_m3"],
                             "cylinder_density_kg_per_m3": out["cylinder_density_kg_per_m3"],
                             "ratio_minus_1": out["cylinder_density_kg_per_m3"] / out["meter_density_kg_per_m3"] - 1,
                             "effect_on_f": f - without(density=False)}
        if corrections.stored_mass:
            report["stored_mass"] = {"stored_mass_change_kg": out["stored_mass_kg"],
                                     "relative_to_swept_mass": out["stored_mass_kg"] / out["swept_mass_kg"],
                                     "effect_on_f": f - without(stored_mass=False)}
    return report


def repeat_runs(record: CalibrationRecord, meter: TurbineMeter, instruments: Instruments, corrections: Corrections,
                runs: int, *, seed: int, f_true: float, predicted_u: float,
                progress: Progress | None = None) -> Repeatability:
    """``runs`` calibrations of one record with independent noise and rotor phase."""
    if runs < 2:
        raise InputError(f"--repeat {runs}: expected at least 2 runs")
    values = np.empty(runs)
    response = None
    for i in range(runs):
        rng = np.random.default_rng([seed, 1, i])
        readings = take_readings(record, meter, instruments, rng, response=response)
        response = readings.rotor
        data = reduction_data(readings, record, corrections)
        quantities = budget_quantities(readings, record, meter.pulses_per_m3, instruments, corrections, data)
        values[i] = reduce_numeric({q.name: q.value for q in quantities}, data, corrections)["f"]
        if progress is not None and (i + 1) % max(1, runs // 10) == 0:
            progress(f"repeat {i + 1}/{runs}")
    std = float(np.std(values, ddof=1))
    dof = runs - 1
    lo = math.sqrt(scipy.stats.chi2.ppf(0.025, dof) / dof)
    hi = math.sqrt(scipy.stats.chi2.ppf(0.975, dof) / dof)
    ratio = std / predicted_u if predicted_u > 0 else float("inf")
    return Repeatability(runs=runs, f=values, mean=float(np.mean(values)), std=std, predicted=predicted_u, ratio=ratio,
                         ratio_interval_95=(lo, hi), consistent=bool(lo <= ratio <= hi),
                         mean_bias=float(np.mean(values) - f_true), mean_bias_u=std / math.sqrt(runs),
                         rig_variation="none: only the instruments' noise and the rotor's phase vary (rig variation "
                                       "needs an [uncertainty] section, which this problem schema does not have)")


def calibrate_record(record: CalibrationRecord, meter: TurbineMeter, instruments: Instruments,
                     corrections: Corrections | None = None, *, seed: int = 0, repeat: int = 0,
                     mc_batch_size: int = 10000, mc_max_draws: int = 200000, phase: float | None = None,
                     problem: Problem | None = None, label: str = "", measuring_time_s: float = float("nan"),
                     progress: Progress | None = None) -> CalibrationResult:
    """Calibrate ``meter`` on ``record``: readings, f, f_true, bias, GUM and Monte Carlo budgets.

    Parameters
    ----------
    record : the simulated truth.
    meter : the meter under calibration.
    instruments : the instruments' uncertainties.
    corrections : which corrections the data reduction applies (default: all, eq. 4).
    seed : seed of this run's noise, rotor phase and Monte Carlo draws.
    repeat : if >= 2, also run that many calibrations with independent noise.
    mc_batch_size, mc_max_draws : the adaptive Monte Carlo procedure (JCGM 101 §7.9).
    phase : the rotor's phase at the start of the record (default: drawn).
    problem, label, measuring_time_s : for reports.
    """
    t0 = time.perf_counter()
    say = progress or (lambda message: None)
    corrections = corrections or Corrections()
    rng = np.random.default_rng([seed, 0])
    say("reading the instruments")
    readings = take_readings(record, meter, instruments, rng, phase=phase)
    ev = evaluate(readings, record, meter, instruments, corrections)
    exact_readings = take_readings(record, meter, Instruments.exact(), np.random.default_rng([seed, 0]),
                                   phase=readings.pulse_phase)
    exact = evaluate(exact_readings, record, meter, Instruments.exact(), corrections)
    truth = record_truth(record, readings, meter)
    f_true = float(meter.error(truth.meter_flow_m3_per_h, truth.meter_density_kg_per_m3))
    say("GUM budget")
    gum = gum_budget(ev.function, ev.quantities)
    say("Monte Carlo (JCGM 101)")
    mc = monte_carlo(monte_carlo_function(ev, corrections), ev.quantities, seed=int(np.random.default_rng(
        [seed, 2]).integers(2 ** 31)), batch_size=mc_batch_size, max_draws=mc_max_draws)
    comparison = compare_budgets(gum, mc, ev.function, ev.quantities)
    report = _corrections_report(readings, record, meter, instruments, corrections, ev)
    rep = None
    if repeat:
        say(f"{repeat} repeated runs")
        rep = repeat_runs(record, meter, instruments, corrections, repeat, seed=seed, f_true=f_true,
                          predicted_u=gum.u_random, progress=progress)
    return CalibrationResult(record=record, meter=meter, instruments=instruments, corrections=corrections, seed=seed,
                             evaluation=ev, f=ev.f, f_true=f_true, bias=ev.f - f_true, exact=exact,
                             bias_parts=_bias_parts(exact, truth, f_true), truth=truth, gum=gum, monte_carlo=mc,
                             comparison=comparison, corrections_report=report, repeatability=rep,
                             wall_time_s=time.perf_counter() - t0, problem=problem, label=label,
                             measuring_time_s=measuring_time_s)
