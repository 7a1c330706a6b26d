"""Settings and results of a dynamic fit (:func:`fcopt.fit.dynamic.fit_dynamic`): the options,
the fitted valve switchings, per-run and overall results with their text report."""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from fcopt.errors import InputError
from fcopt.fit.core import FitResult
from fcopt.fit.report import studentized_text
from fcopt.fit.result import MAX_SUMMARY_OUTLIERS
from fcopt.fit.parameters import FittedParameter
from fcopt.fit.logs import Log
from fcopt.problem import Problem

#: Parameters fitted by default: the motor law's scale (alpha c, alpha held), its magnetising
#: current and synchronous velocity, the rolling resistance and the cable drag.
DEFAULT_PARAMETERS: tuple[str, ...] = (
    "motor.current_per_volt_a_per_v",
    "motor.magnetizing_current_a",
    "motor.sync_velocity_m_per_s_v",
    "piston.rolling_coefficient",
    "cable.mass_kg",
)

#: Candidates reported as held when not fitted.
RESISTANCE_KEYS: tuple[str, ...] = (
    "motor.alpha_n_s_v_per_m_a", "motor.current_per_volt_a_per_v", "motor.magnetizing_current_a",
    "motor.sync_velocity_m_per_s_v", "motor.friction_force_n", "motor.ramp_start_s", "motor.ramp_rise_time_s",
    "piston.rolling_coefficient", "cable.mass_kg", "cable.length_m",
)

#: Logged channels the fit can use, with the first-pass standard deviations.
CHANNELS: Mapping[str, float] = types.MappingProxyType({
    "s_m": 1e-4, "dp_pa": 1.0, "v_m_per_s": 2e-3, "p1_pa": 1.0, "p2_pa": 1.0, "sensor_v_m_per_s": 1e-3,
})
DEFAULT_CHANNELS: tuple[str, ...] = ("s_m", "dp_pa", "v_m_per_s")

#: Scale of the logistic valve-target step at a fitted switching time.
SWITCH_WIDTH_S = 5e-4
#: A switching time is fitted within this distance of its start value ...
SWITCH_RANGE_S = 0.1
#: ... and integrated with steps <= SWITCH_WIDTH_S within this distance (> range + 10 widths).
SWITCH_WINDOW_S = 0.11


@dataclass(frozen=True)
class DynamicOptions:
    """Settings of a dynamic fit.

    Attributes
    ----------
    rtol, atol : CVODES tolerances of the residuals (atol on the scaled states). 1e-8/1e-6
        leave 2.3 um in s and 0.08 Pa in dp against 1e-8/1e-7 (prototype-116), enough for
        one run but not for thousands of samples adding coherently: 1e-8/1e-7 by default.
    sensitivity_rtol, sensitivity_atol : tolerances of the forward sensitivities.
    max_order, max_num_steps : CVODES settings.
    sensitivity_seed : relative parameter change the forward sensitivities are seeded with.
    channels : logged outputs to fit (default: s_m, dp_pa and v_m_per_s where logged).
    sigma : standard deviation per channel; None estimates them from the residuals.
    valve : ``"logged"`` (hysteresis applied to the logged dp) or ``"smooth"`` (plant.f_smooth).
    estimate_start_position : fit each run's start position as well.
    t_max_s : fit only samples up to this time (default: the whole log).
    ftol, xtol, gtol : trf tolerances; 1e-8: the residuals are only as exact as the
        integration, and a relative step of 1e-8 is < 1e-3 standard errors of the best
        determined parameter (v_S, relative stderr 3e-5 in the twin experiment).
    max_nfev : budget of residual evaluations (default 40 per free parameter).
    """

    rtol: float = 1e-8
    atol: float = 1e-7
    sensitivity_rtol: float = 1e-8
    sensitivity_atol: float = 1e-6
    max_order: int = 2
    max_num_steps: int = 500000
    sensitivity_seed: float = 1e-3
    channels: tuple[str, ...] | None = None
    sigma: Mapping[str, float] | None = None
    valve: str = "logged"
    estimate_start_position: bool = False
    t_max_s: float | None = None
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-8
    max_nfev: int | None = None

    def __post_init__(self):
        if self.valve not in ("logged", "smooth"):
            raise InputError(f"valve: expected 'logged' or 'smooth', got {self.valve!r}")
        for name in ("rtol", "atol", "sensitivity_seed"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name}: expected a positive number, got {getattr(self, name)!r}")
        if self.channels is not None:
            for ch in self.channels:
                if ch not in CHANNELS:
                    raise InputError(f"channels: {ch!r} is not a fittable output; expected some of "
                                     f"{', '.join(CHANNELS)}")
        if self.sigma is not None:
            for ch, value in self.sigma.items():
                if ch not in CHANNELS:
                    raise InputError(f"sigma: {ch!r} is not a fittable output; expected some of {', '.join(CHANNELS)}")
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                    raise InputError(f"sigma: {ch}={value!r}: expected a positive standard deviation")


@dataclass(frozen=True)
class ValveSwitch:
    """A switching of the check valve located in a logged dp trace."""

    time_s: float
    opens: bool


@dataclass(frozen=True, eq=False)
class RunFit:
    """One run of a dynamic fit: data, model at the start and at the fitted values.

    Attributes
    ----------
    log : the run log.
    t_s : times of the fitted samples.
    data : channel -> logged values at ``t_s`` (every logged channel the plant outputs).
    fitted, start : output name -> model values at ``t_s`` with fitted / start parameters
        (``s_m``, ``v_m_per_s``, ``dp_pa``, ``p1_pa``, ``p2_pa``, ``sensor_v_m_per_s``).
    channels : channels that entered the fit.
    rms : channel -> RMS of (model - data) at the fitted values.
    valve_open0 : the valve state of the initial steady state.
    switches : valve switchings, at their fitted times.
    switches_start : the same, as simulated with the start values (exact hysteresis).
    start_position_m : start position used (fitted if estimated).
    rows : file row number of each fitted sample.
    """

    log: Log
    t_s: np.ndarray
    data: Mapping[str, np.ndarray]
    fitted: Mapping[str, np.ndarray]
    start: Mapping[str, np.ndarray]
    channels: tuple[str, ...]
    rms: Mapping[str, float]
    valve_open0: float
    switches: tuple[ValveSwitch, ...]
    switches_start: tuple[ValveSwitch, ...]
    start_position_m: float
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)


@dataclass(frozen=True, eq=False)
class DynamicFit:
    """Result of :func:`fit_dynamic`.

    Attributes
    ----------
    problem : the problem (held values, structure).
    result : the least-squares result (second pass when sigma was estimated).
    parameters : fitted problem keys with standard errors.
    extra : per-run nuisance parameters (start positions), not problem keys.
    held : the other motor and resistance coefficients, at their problem values.
    sigma : standard deviation used per channel (estimated or given).
    sigma_estimated : whether sigma came from the residuals.
    runs : per-run data and model.
    notes : identifiability and other findings.
    timings : build, fit and per-evaluation times (s), evaluation counts.
    options : the settings.
    """

    problem: Problem
    result: FitResult
    parameters: tuple[FittedParameter, ...]
    extra: tuple[FittedParameter, ...]
    held: Mapping[str, float]
    sigma: Mapping[str, float]
    sigma_estimated: bool
    runs: tuple[RunFit, ...]
    notes: tuple[str, ...]
    timings: Mapping[str, float]
    options: DynamicOptions
    first_pass: FitResult | None = field(default=None, repr=False)

    name = "dynamic"

    @property
    def logs(self) -> tuple[Log, ...]:
        """The run logs."""
        return tuple(r.log for r in self.runs)

    def _sample(self, i: int):
        """(run, channel, sample) of residual i (runs, then channels, then samples)."""
        for run in self.runs:
            n = run.t_s.size * len(run.channels)
            if i < n:
                return run, run.channels[i // run.t_s.size], i % run.t_s.size
            i -= n
        raise IndexError(i)

    def _label(self, i: int) -> str:
        run, ch, k = self._sample(i)
        row = f"row {int(run.rows[k])}" if run.rows.size else f"sample {k}"
        return f"{run.log.path}: {row} ({ch} at {run.t_s[k]:.4g} s)"

    def outlier_rows(self, limit: int | None = None) -> list[dict]:
        """Samples the outlier test flags: ``log``, ``row`` (file row), ``channel``, ``t_s``,
        ``residual`` (model - log, in the channel's unit) and ``studentized``; the first
        ``limit`` only if given."""
        st = self.result.studentized
        out = []
        for i in st.outliers[:limit]:
            run, ch, k = self._sample(i)
            out.append({"log": str(run.log.path), "row": int(run.rows[k]) if run.rows.size else None, "channel": ch,
                        "t_s": float(run.t_s[k]), "residual": float(run.fitted[ch][k] - run.data[ch][k]),
                        "studentized": float(st.external[i])})
        return out

    @property
    def warnings(self) -> tuple[str, ...]:
        """One line naming the samples the outlier test flags (none: no warning)."""
        rows = self.outlier_rows(5)
        if not rows:
            return ()
        st = self.result.studentized
        shown = "; ".join(f"{r['log']}: row {r['row']} ({r['channel']} at {r['t_s']:.4g} s, model - log "
                          f"{r['residual']:.3g}, studentised {studentized_text(r['studentized'])})" for r in rows)
        n = len(st.outliers)
        more = f" and {n - 5} more" if n > 5 else ""
        dw = self.result.residual_stats.durbin_watson
        why = (f"; the residuals are serially correlated (Durbin-Watson {dw:.2f}), so model error shows here too"
               if math.isfinite(dw) and dw < 1.0 else "")
        return (f"dynamic: {n} outlier sample{'s' if n > 1 else ''} (|studentised residual| > "
                f"{st.threshold:.3g}, the Bonferroni {st.alpha:.0%} limit for {self.result.ndata} values): "
                f"{shown}{more}; check these rows{why}",)

    def identification(self) -> list[dict]:
        """Per fitted parameter: value, stderr, relative stderr and its strongest correlation."""
        rows = []
        res = self.result
        for p in self.parameters + self.extra:
            partner, r = None, float("nan")
            if res.correl is not None and p.name in res.correl and res.correl[p.name]:
                partner, r = max(res.correl[p.name].items(), key=lambda kv: abs(kv[1]))
            rows.append({"name": p.name, "value": p.value, "stderr": p.stderr,
                         "relative_stderr": p.relative_stderr, "max_correlation_with": partner,
                         "max_correlation": r})
        return rows

    def summary(self) -> dict:
        """JSON-safe summary."""
        return {
            "fit": "dynamic",
            "logs": [str(r.log.path) for r in self.runs],
            "parameters": {p.name: p.to_dict() for p in self.parameters},
            "extra": {p.name: p.to_dict() for p in self.extra},
            "held": dict(self.held),
            "sigma": dict(self.sigma),
            "sigma_estimated": self.sigma_estimated,
            "identification": self.identification(),
            "runs": [{"log": str(r.log.path), "samples": int(r.t_s.size), "channels": list(r.channels),
                      "rms": dict(r.rms), "valve_open0": r.valve_open0,
                      "valve_switches": [{"time_s": s.time_s, "start_s": g.time_s, "opens": s.opens}
                                         for s, g in zip(r.switches, r.switches_start, strict=True)],
                      "start_position_m": r.start_position_m} for r in self.runs],
            "notes": list(self.notes),
            "warnings": list(self.warnings),
            "outlier_rows": self.outlier_rows(MAX_SUMMARY_OUTLIERS),
            "timings": dict(self.timings),
            "options": {"rtol": self.options.rtol, "atol": self.options.atol, "max_order": self.options.max_order,
                        "sensitivity_seed": self.options.sensitivity_seed, "valve": self.options.valve,
                        "estimate_start_position": self.options.estimate_start_position,
                        "t_max_s": self.options.t_max_s},
            "result": self.result.summary(),
        }

    def report(self) -> str:
        """Readable report."""
        lines = [f"== dynamic fit of {len(self.runs)} run(s) through the plant model ==",
                 "sigma " + ("estimated from the residuals" if self.sigma_estimated else "given") + ": "
                 + ", ".join(f"{k} {v:.3g}" for k, v in self.sigma.items())]
        for r in self.runs:
            sw = ", ".join(f"{'opens' if s.opens else 'closes'} at {s.time_s:.4f} s" for s in r.switches) or "none"
            lines.append(f"run {r.log.path}: {r.t_s.size} samples, rms " + ", ".join(
                f"{k} {v:.3g}" for k, v in r.rms.items()) + f"; valve {'open' if r.valve_open0 else 'closed'} at "
                f"rest, switches: {sw}")
        lines.append(self.result.fit_report(labels=self._label))
        lines.append("[[Identification]]")
        for row in self.identification():
            partner = (f", strongest correlation {row['max_correlation']:+.3f} with {row['max_correlation_with']}"
                       if row["max_correlation_with"] else "")
            lines.append(f"    {row['name']} = {row['value']:.8g} +/- {row['stderr']:.3g} "
                         f"({row['relative_stderr']:.2%}){partner}")
        for key, value in self.held.items():
            lines.append(f"held: {key} = {value:.6g}")
        lines.append(f"time: {self.timings.get('total_s', float('nan')):.1f} s "
                     f"({self.timings.get('nfev', 0)} residual and {self.timings.get('njev', 0)} Jacobian evaluations)")
        for warning in self.warnings:
            lines.append(f"warning: {warning}")
        for note in self.notes:
            lines.append(f"note: {note}")
        return "\n".join(lines)
